"""Wire schema of a camera's viewer stream on ``teleop/<sid>/<role>/image`` (msgpack, v1).

One message per streamed frame (``[camera] stream_hz``), for viewers only: nothing in the
control loop reads it. A msgpack map:

=========  ==================================================================  ========
key        meaning                                                             unit
=========  ==================================================================  ========
``v``      schema version, = :data:`IMAGE_SCHEMA`
``role``   ``"master"`` | ``"slave"``
``t``      sender wall time when the frame was taken (Unix)                    s
``ts``     sender simulated time of the frame                                  s
``w, h``   image size                                                          px
``g``      [16] true ``g_co`` of the frame, row-major 4x4 (object -> camera)   m
``ids``    [k] indices of the detected target points
``px``     [2k] their pixel coordinates, (u, v) pairs, OpenCV image axes       px
``jpeg``   JPEG of the grey image (rendered cameras), or empty bytes (analytic)
=========  ==================================================================  ========

:func:`decode_image_message` validates types, lengths and finiteness and never raises: a
bad message gives None and the caller counts it. Pure: numpy and msgpack only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import msgpack
import numpy as np
from numpy.typing import NDArray

IMAGE_SCHEMA: Final = 1
MAX_POINTS: Final = 4096
MAX_IMAGE_SIDE_PX: Final = 4096
MAX_JPEG_BYTES: Final = 8 << 20
_ROLES: Final = ("master", "slave")


@dataclass(frozen=True)
class ImageMessage:
    """One streamed camera frame (see the module docstring for units and frames)."""

    role: str
    t_wall_s: float
    t_sim_s: float
    width_px: int
    height_px: int
    g_co_true: NDArray[np.float64]  # (4, 4) object -> camera
    ids: NDArray[np.int64]  # (k,)
    pixels_px: NDArray[np.float64]  # (k, 2)
    jpeg: bytes


def encode_image_message(msg: ImageMessage) -> bytes:
    """The msgpack bytes of ``msg``."""
    return msgpack.packb(
        {
            "v": IMAGE_SCHEMA,
            "role": msg.role,
            "t": float(msg.t_wall_s),
            "ts": float(msg.t_sim_s),
            "w": int(msg.width_px),
            "h": int(msg.height_px),
            "g": np.asarray(msg.g_co_true, dtype=float).reshape(16).tolist(),
            "ids": np.asarray(msg.ids, dtype=np.int64).reshape(-1).tolist(),
            "px": np.asarray(msg.pixels_px, dtype=float).reshape(-1).tolist(),
            "jpeg": bytes(msg.jpeg),
        }
    )


def _finite_floats(value: object, n: int | None) -> list[float] | None:
    if not isinstance(value, list) or (n is not None and len(value) != n):
        return None
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
        return None
    floats = [float(x) for x in value]
    return floats if all(math.isfinite(x) for x in floats) else None


def decode_image_message(data: bytes) -> ImageMessage | None:
    """The message in ``data``, or None if it is not a valid v1 image message."""
    try:
        obj = msgpack.unpackb(data, raw=False)
    except (ValueError, msgpack.UnpackException):
        return None
    if not isinstance(obj, dict) or obj.get("v") != IMAGE_SCHEMA or obj.get("role") not in _ROLES:
        return None
    t, ts, w, h = obj.get("t"), obj.get("ts"), obj.get("w"), obj.get("h")
    times = _finite_floats([t, ts], 2)
    if times is None:
        return None
    if not all(isinstance(s, int) and 0 < s <= MAX_IMAGE_SIDE_PX for s in (w, h)):
        return None
    g = _finite_floats(obj.get("g"), 16)
    ids = obj.get("ids")
    if g is None or not isinstance(ids, list) or len(ids) > MAX_POINTS:
        return None
    if not all(isinstance(i, int) and 0 <= i < MAX_POINTS for i in ids):
        return None
    px = _finite_floats(obj.get("px"), 2 * len(ids))
    jpeg = obj.get("jpeg")
    if px is None or not isinstance(jpeg, bytes) or len(jpeg) > MAX_JPEG_BYTES:
        return None
    return ImageMessage(
        role=str(obj["role"]),
        t_wall_s=times[0],
        t_sim_s=times[1],
        width_px=int(w),  # type: ignore[arg-type]
        height_px=int(h),  # type: ignore[arg-type]
        g_co_true=np.array(g, dtype=float).reshape(4, 4),
        ids=np.array(ids, dtype=np.int64),
        pixels_px=np.array(px, dtype=float).reshape(-1, 2),
        jpeg=jpeg,
    )
