"""A camera's frames for viewers: JPEG + detected points at ``stream_hz``, off the control tick.

:class:`FrameStreamer` runs where the image is (the camera worker process): it decides whether
a frame is due (every ``1/stream_hz`` s of the frames' own clock, so a simulated-time run
streams the same frames every time), encodes the grey image as JPEG (OpenCV) and hands an
:mod:`common.vision.image_message` payload to a sink. The sink comes from an
:class:`ImageStream`, a picklable description opened in the process that streams (the
transport layer provides the Zenoh one). Units: s, px.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from zenoh_teleop.common.math.sampling import DueGate
from zenoh_teleop.common.vision.camera import FeatureFrame
from zenoh_teleop.common.vision.image_message import ImageMessage, encode_image_message

JPEG_QUALITY = 80  # 160x120 grey: ≈ 4 kB a frame, encoded in ≈ 0.1 ms


class ImageSink(Protocol):
    def put(self, payload: bytes) -> None: ...

    def close(self) -> None: ...


class ImageStream(Protocol):
    """Picklable: handed to a worker process, opened there."""

    @property
    def stream_hz(self) -> float: ...

    @property
    def role(self) -> str: ...

    @property
    def record_path(self) -> str | None: ...

    def open(self) -> ImageSink: ...


class RecordingSink:
    """Puts to ``inner`` and appends each payload to the file at ``path`` (the payloads are
    msgpack maps, so the file is a msgpack stream; flushed per frame, ≈ 4 kB at 10 Hz)."""

    def __init__(self, inner: ImageSink, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.inner = inner
        self.path = path
        self._file: Any = open(path, "ab")  # noqa: SIM115 - owned until close()

    def put(self, payload: bytes) -> None:
        if self._file is not None:
            try:
                self._file.write(payload)
                self._file.flush()
            except OSError as exc:  # a full disk: the run's own handling sees it, not the camera
                print(f"image stream: recording stopped ({exc})", file=sys.stderr, flush=True)
                self._drop_file()
        self.inner.put(payload)

    def _drop_file(self) -> None:
        file, self._file = self._file, None
        with contextlib.suppress(OSError):
            file.close()

    def close(self) -> None:
        try:
            if self._file is not None:
                self._drop_file()
        finally:
            self.inner.close()


def encode_jpeg(image: NDArray[np.uint8], quality: int = JPEG_QUALITY) -> bytes:
    """JPEG bytes of a grey (H, W) or BGR (H, W, 3) image."""
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {image.shape}")
    return bytes(data.tobytes())


class FrameStreamer:
    """Publishes every frame that is due (``offer``); frames in between are skipped.

    ``stream_hz`` > 0 (Hz of the frames' clock ``t_s``); ``wall_clock`` stamps ``t`` (s).
    """

    def __init__(
        self,
        sink: ImageSink,
        role: str,
        stream_hz: float,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.sink = sink
        self.role = role
        self._gate = DueGate(stream_hz)
        self._wall = wall_clock
        self.sent = 0

    def due(self, t_s: float) -> bool:
        return self._gate.due(t_s)

    def offer(
        self,
        t_s: float,
        g_co_true: NDArray[np.float64],
        frame: FeatureFrame,
        image: NDArray[np.uint8] | None,
        size_px: tuple[int, int],
    ) -> bool:
        """Stream this frame if it is due; ``image`` None streams the points alone (analytic
        camera), ``size_px`` = (width, height). Returns whether it was sent."""
        if not self._gate.take(t_s):
            return False
        jpeg = encode_jpeg(image) if image is not None and image.size else b""
        message = ImageMessage(
            role=self.role,
            t_wall_s=self._wall(),
            t_sim_s=t_s,
            width_px=size_px[0],
            height_px=size_px[1],
            g_co_true=g_co_true,
            ids=frame.ids,
            pixels_px=frame.pixels,
            jpeg=jpeg,
        )
        self.sink.put(encode_image_message(message))
        self.sent += 1
        return True

    def close(self) -> None:
        self.sink.close()
