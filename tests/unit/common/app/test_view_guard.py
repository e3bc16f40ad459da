"""The live view's Zenoh callbacks never raise: a message that fails is counted and dropped."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.app.view import LiveView
from zenoh_teleop.common.vision.image_message import ImageMessage, encode_image_message


class _Session:
    def __init__(self) -> None:
        self.handlers: dict[str, Any] = {}

    def declare_subscriber(self, key: str, handler: Any) -> Any:
        self.handlers[key] = handler

        class _Sub:
            def undeclare(self) -> None:
                pass

        return _Sub()


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(data)


class _Channels:
    def camera_frame(self, msg: ImageMessage, log_ns: int) -> None:
        raise IndexError("index 100 is out of bounds for axis 0 with size 16")


def test_a_callback_that_fails_counts_and_drops_the_message(
    capsys: pytest.CaptureFixture[str],
) -> None:
    session = _Session()
    view = LiveView(session, "s1", _Channels())  # type: ignore[arg-type]
    key = next(k for k in session.handlers if k.endswith("master/image"))
    frame = ImageMessage(
        "master", 1.0, 0.0, 64, 48, np.eye(4), np.array([100]), np.zeros((1, 2)), b""
    )
    for _ in range(3):
        session.handlers[key](_Sample(key, encode_image_message(frame)))  # never raises
    assert view.counters.dropped == 3 and view.counters.images == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "IndexError" in err[0], err  # the first of a kind is logged
    view.close()
