"""Suite-wide settings.

Hypothesis' per-example deadline is off: these machines are shared, and a property test
that fails because the machine was busy says nothing about the code.
"""

from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import settings

settings.register_profile("teleop", deadline=None)
settings.load_profile("teleop")


def _protobuf_class(schema_name: str, file_descriptor_set: bytes) -> Any:
    """The message class of ``schema_name`` in a serialized FileDescriptorSet (the schema
    data foxglove-sdk puts in MCAP files and, base64-encoded, in WebSocket advertisements)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


@pytest.fixture(scope="session")
def protobuf_class() -> Callable[[str, bytes], Any]:
    """Decoder factory for foxglove schemas: ``protobuf_class(name, descriptor_set_bytes)``."""
    pytest.importorskip("google.protobuf")
    return _protobuf_class
