"""The camera viewer stream's wire schema and the streamer's rate."""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zenoh_teleop.common.sim.frame_stream import FrameStreamer
from zenoh_teleop.common.vision.camera import FeatureFrame
from zenoh_teleop.common.vision.image_message import (
    ImageMessage,
    decode_image_message,
    encode_image_message,
)


def _message(n: int = 4, jpeg: bytes = b"\xff\xd8jpeg") -> ImageMessage:
    return ImageMessage(
        role="slave",
        t_wall_s=1.7e9,
        t_sim_s=3.25,
        width_px=160,
        height_px=120,
        g_co_true=np.eye(4),
        ids=np.arange(n, dtype=np.int64),
        pixels_px=np.arange(2 * n, dtype=float).reshape(n, 2),
        jpeg=jpeg,
    )


def test_round_trip() -> None:
    msg = _message()
    back = decode_image_message(encode_image_message(msg))
    assert back is not None
    assert (back.role, back.t_sim_s, back.width_px, back.height_px) == ("slave", 3.25, 160, 120)
    np.testing.assert_array_equal(back.pixels_px, msg.pixels_px)
    np.testing.assert_array_equal(back.ids, msg.ids)
    assert back.jpeg == msg.jpeg


@pytest.mark.parametrize(
    ("key", "value"),
    [("v", 2), ("role", "link"), ("w", 0), ("t", float("nan")), ("g", [0.0] * 15), ("px", [1.0])],
)
def test_a_bad_field_gives_none(key: str, value: object) -> None:
    obj = msgpack.unpackb(encode_image_message(_message()))
    obj[key] = value
    assert decode_image_message(msgpack.packb(obj)) is None


@given(st.binary(max_size=200))
def test_garbage_never_raises(data: bytes) -> None:
    assert decode_image_message(data) is None  # never raises; random bytes are no message


class _Sink:
    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.payloads.append(payload)

    def close(self) -> None:
        pass


def test_streamer_sends_at_stream_hz_of_the_frames_clock() -> None:
    sink = _Sink()
    streamer = FrameStreamer(sink, "master", 10.0, wall_clock=lambda: 0.0)
    frame = FeatureFrame(np.arange(4), np.zeros((4, 2)), 0.0)
    image = np.zeros((120, 160), dtype=np.uint8)
    for k in range(300):  # 10 s of 30 Hz frames
        streamer.offer(k / 30.0, np.eye(4), frame, image, (160, 120))
    assert len(sink.payloads) == pytest.approx(100, abs=2)
    decoded = decode_image_message(sink.payloads[0])
    assert decoded is not None and decoded.jpeg[:2] == b"\xff\xd8"


def test_a_full_disk_stops_the_recording_not_the_stream(tmp_path: Path) -> None:
    from zenoh_teleop.common.sim.frame_stream import RecordingSink

    inner = _Sink()
    sink = RecordingSink(inner, tmp_path / "images" / "master.msgpack")
    sink.put(b"one")

    class _FullFile:
        def write(self, data: bytes) -> int:
            raise OSError(28, "No space left on device")

        def flush(self) -> None: ...

        def close(self) -> None: ...

    sink._file = _FullFile()
    sink.put(b"two")  # recording stops, publishing goes on
    sink.put(b"three")
    sink.close()
    assert inner.payloads == [b"one", b"two", b"three"]
    assert (tmp_path / "images" / "master.msgpack").read_bytes() == b"one"
