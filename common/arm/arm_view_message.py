"""Wire schema of the arm slave's viewer stream on ``teleop/<sid>/slave/arm`` (msgpack, v1).

For viewers only (``teleop view``), at ``[camera] stream_hz``. All poses are 4x4 row-major
in the arm's world frame (m): ``tool`` the tool tip ``g_wt``, ``surf`` the estimated surface
frame ``g_wo`` (the EKF's), ``surf_true`` the true one; ``links`` the link frames' origins
(k, 3), base side first; ``t`` sender wall time (s, Unix), ``ts`` simulated time (s).
:func:`decode_arm_view` validates and never raises (None for a bad message). Pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import msgpack
import numpy as np
from numpy.typing import NDArray

ARM_VIEW_SCHEMA: Final = 1
MAX_LINKS: Final = 32
_POSES: Final = ("tool", "surf", "surf_true")


@dataclass(frozen=True)
class ArmViewMessage:
    t_wall_s: float
    t_sim_s: float
    g_w_tool: NDArray[np.float64]
    g_w_surface_est: NDArray[np.float64]
    g_w_surface_true: NDArray[np.float64]
    links_p_w: NDArray[np.float64]  # (k, 3)


def encode_arm_view(msg: ArmViewMessage) -> bytes:
    def flat(g: NDArray[np.float64]) -> list[float]:
        return np.asarray(g, dtype=float).reshape(-1).tolist()

    return msgpack.packb(
        {
            "v": ARM_VIEW_SCHEMA,
            "t": float(msg.t_wall_s),
            "ts": float(msg.t_sim_s),
            "tool": flat(msg.g_w_tool),
            "surf": flat(msg.g_w_surface_est),
            "surf_true": flat(msg.g_w_surface_true),
            "links": flat(msg.links_p_w),
        }
    )


def _floats(value: object, n: int | None = None) -> list[float] | None:
    if not isinstance(value, list) or (n is not None and len(value) != n):
        return None
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
        return None
    out = [float(x) for x in value]
    return out if all(math.isfinite(x) for x in out) else None


def decode_arm_view(data: bytes) -> ArmViewMessage | None:
    """The message in ``data``, or None if it is not a valid v1 arm view message."""
    try:
        obj = msgpack.unpackb(data, raw=False)
    except (ValueError, msgpack.UnpackException):
        return None
    if not isinstance(obj, dict) or obj.get("v") != ARM_VIEW_SCHEMA:
        return None
    times = _floats([obj.get("t"), obj.get("ts")], 2)
    poses = [_floats(obj.get(k), 16) for k in _POSES]
    links = _floats(obj.get("links"))
    if times is None or links is None or any(p is None for p in poses):
        return None
    if len(links) % 3 or len(links) > 3 * MAX_LINKS:
        return None
    g = [np.array(p, dtype=float).reshape(4, 4) for p in poses if p is not None]
    return ArmViewMessage(times[0], times[1], g[0], g[1], g[2], np.array(links).reshape(-1, 3))
