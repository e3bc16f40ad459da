"""Data model of the tracked-human stream: a timestamped set of capsules, its wire codec, and
a scripted stand-in for a tracker (the arm of paper B, section 6.2).

Frames and units: capsule endpoints in the world frame (m), radii in m, times in s (the
tracker's clock). The skeleton algorithm in :mod:`common.arm.skeleton` consumes the capsules.

Wire format (schema version 1), a msgpack-compatible map::

    {"v": 1, "t": <float s>, "seg": [{"n": <name>, "a": [x, y, z], "b": [x, y, z], "r": <m>}, ...]}

:meth:`HumanSkeleton.from_wire` validates everything (types, finite numbers, |coordinate| <=
:data:`MAX_COORD_M`, radius in [0, :data:`MAX_RADIUS_M`], at most :data:`MAX_SEGMENTS`
segments, unique names) and raises only :class:`HumanSkeletonError`, whatever it is given.

Pure: numpy only (through :mod:`zenoh_teleop.common.arm.skeleton`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

from zenoh_teleop.common.arm.skeleton import Capsule

WIRE_VERSION: Final = 1
MAX_SEGMENTS: Final = 32
MAX_COORD_M: Final = 100.0
MAX_RADIUS_M: Final = 2.0
MAX_ABS_TIME_S: Final = 1e12  # admits wall-clock epochs, rejects absurd values
MAX_NAME_LEN: Final = 32
_DETAIL_CHARS: Final = 60  # keeps an error message short whatever the sender put in
_TOP_KEYS: Final = frozenset({"v", "t", "seg"})
_SEG_KEYS: Final = frozenset({"n", "a", "b", "r"})


class HumanSkeletonError(ValueError):
    """A human skeleton, its wire form or a scripted human is invalid; ``field`` names where."""

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail}")
        self.field = field


def _short(value: object) -> str:
    try:
        text = repr(value)
    except Exception:  # a hostile object's __repr__ must not escape either
        text = f"<{type(value).__name__}>"
    return text if len(text) <= _DETAIL_CHARS else text[: _DETAIL_CHARS - 3] + "..."


def _number(field: str, value: object, lo: float, hi: float, unit: str) -> float:
    """A real number in [lo, hi]; bool is rejected, huge ints are rejected before float()."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise HumanSkeletonError(field, f"expected a number, got {_short(value)}")
    if isinstance(value, int) and not -(2**53) <= value <= 2**53:
        raise HumanSkeletonError(field, f"{_short(value)} is outside [{lo}, {hi}] {unit}")
    x = float(value)
    if not (math.isfinite(x) and lo <= x <= hi):
        raise HumanSkeletonError(field, f"{_short(value)} is outside [{lo}, {hi}] {unit}")
    return x


def _point(field: str, value: object) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise HumanSkeletonError(field, f"expected a list of 3 numbers, got {_short(value)}")
    x, y, z = (
        _number(f"{field}[{k}]", e, -MAX_COORD_M, MAX_COORD_M, "m") for k, e in enumerate(value)
    )
    return x, y, z


def _name(field: str, value: object) -> str:
    if not isinstance(value, str) or not 1 <= len(value) <= MAX_NAME_LEN:
        raise HumanSkeletonError(
            field, f"expected a str of 1..{MAX_NAME_LEN} chars, got {_short(value)}"
        )
    return value


def _check_capsule(field: str, cap: object) -> None:
    if not isinstance(cap, Capsule):
        raise HumanSkeletonError(field, f"expected a Capsule, got {_short(cap)}")
    _name(f"{field}.name", cap.name)
    _point(f"{field}.a", tuple(cap.a.tolist()))
    _point(f"{field}.b", tuple(cap.b.tolist()))
    _number(f"{field}.radius_m", cap.radius_m, 0.0, MAX_RADIUS_M, "m")


@dataclass(frozen=True)
class HumanSkeleton:
    """The tracked human at time ``t_s`` (s): named capsules in the world frame (m).

    Typical segment names: ``upper_arm``, ``forearm``, ``torso``, ``head``. Names are unique,
    1..32 chars; at most 32 segments; coordinates within 100 m; radii in [0, 2] m.
    """

    t_s: float
    segments: tuple[Capsule, ...]

    def __post_init__(self) -> None:
        t = _number("t_s", self.t_s, -MAX_ABS_TIME_S, MAX_ABS_TIME_S, "s")
        if not isinstance(self.segments, tuple):
            raise HumanSkeletonError("segments", f"expected a tuple, got {_short(self.segments)}")
        if len(self.segments) > MAX_SEGMENTS:
            raise HumanSkeletonError(
                "segments", f"{len(self.segments)} segments, allowed <= {MAX_SEGMENTS}"
            )
        seen: set[str] = set()
        for k, cap in enumerate(self.segments):
            _check_capsule(f"segments[{k}]", cap)
            if cap.name in seen:
                raise HumanSkeletonError(f"segments[{k}].name", f"duplicate name {cap.name!r}")
            seen.add(cap.name)
        object.__setattr__(self, "t_s", t)

    def segment(self, name: str) -> Capsule:
        """The segment called ``name`` (KeyError if absent)."""
        for cap in self.segments:
            if cap.name == name:
                return cap
        raise KeyError(name)

    def to_wire(self) -> dict[str, object]:
        """The msgpack-compatible map of the module docstring."""
        return {
            "v": WIRE_VERSION,
            "t": self.t_s,
            "seg": [
                {"n": c.name, "a": c.a.tolist(), "b": c.b.tolist(), "r": c.radius_m}
                for c in self.segments
            ],
        }

    @classmethod
    def from_wire(cls, data: object) -> HumanSkeleton:
        """Decode and validate a wire map; raises only :class:`HumanSkeletonError`."""
        try:
            return cls._decode(data)
        except HumanSkeletonError:
            raise
        except Exception as exc:  # a net for inputs no check foresaw: the contract is one type
            raise HumanSkeletonError("message", f"undecodable ({type(exc).__name__})") from exc

    @classmethod
    def _decode(cls, data: object) -> HumanSkeleton:
        if not isinstance(data, Mapping):
            raise HumanSkeletonError("message", f"expected a map, got {_short(data)}")
        keys = list(data.keys())
        unknown = [k for k in keys if k not in _TOP_KEYS]
        if unknown:
            raise HumanSkeletonError("message", f"unknown key {_short(unknown[0])}")
        for key in ("v", "t", "seg"):
            if key not in data:
                raise HumanSkeletonError(key, "missing")
        version = data["v"]
        if type(version) is not int or version != WIRE_VERSION:
            raise HumanSkeletonError("v", f"unsupported version {_short(version)}")
        t = _number("t", data["t"], -MAX_ABS_TIME_S, MAX_ABS_TIME_S, "s")
        raw = data["seg"]
        if not isinstance(raw, list | tuple):
            raise HumanSkeletonError("seg", f"expected a list, got {_short(raw)}")
        if len(raw) > MAX_SEGMENTS:
            raise HumanSkeletonError("seg", f"{len(raw)} segments, allowed <= {MAX_SEGMENTS}")
        caps: list[Capsule] = []
        seen: set[str] = set()
        for k, seg in enumerate(raw):
            where = f"seg[{k}]"
            if not isinstance(seg, Mapping):
                raise HumanSkeletonError(where, f"expected a map, got {_short(seg)}")
            bad = [key for key in seg if key not in _SEG_KEYS]
            if bad:
                raise HumanSkeletonError(where, f"unknown key {_short(bad[0])}")
            for key in ("n", "a", "b", "r"):
                if key not in seg:
                    raise HumanSkeletonError(f"{where}.{key}", "missing")
            name = _name(f"{where}.n", seg["n"])
            if name in seen:
                raise HumanSkeletonError(f"{where}.n", f"duplicate name {name!r}")
            seen.add(name)
            a = _point(f"{where}.a", seg["a"])
            b = _point(f"{where}.b", seg["b"])
            r = _number(f"{where}.r", seg["r"], 0.0, MAX_RADIUS_M, "m")
            caps.append(Capsule(np.array(a), np.array(b), r, name))
        return cls(t, tuple(caps))


@dataclass(frozen=True)
class ScriptedHuman:
    """A scripted arm segment, paper B's case: parallel to x, centred at ``centre_m``.

    Default centre (0, 1, 0.5) m as in the paper. The segment (``length_m`` long, radius
    ``radius_m``) rests until ``start_s``, then slides along world ``slide_axis`` ("x" or "y")
    at ``slide_speed_m_s`` (signed, m/s) until ``stop_s``, and rests there afterwards. With
    ``slide_axis=None`` (or zero speed) it never moves.
    """

    length_m: float = 0.6
    radius_m: float = 0.05
    centre_m: tuple[float, float, float] = (0.0, 1.0, 0.5)
    slide_axis: Literal["x", "y"] | None = None
    slide_speed_m_s: float = 0.0
    start_s: float = 0.0
    stop_s: float = 0.0
    name: str = "forearm"

    def __post_init__(self) -> None:
        _number("length_m", self.length_m, 0.0, 2 * MAX_COORD_M, "m")
        _number("radius_m", self.radius_m, 0.0, MAX_RADIUS_M, "m")
        object.__setattr__(self, "centre_m", _point("centre_m", self.centre_m))
        if self.slide_axis not in (None, "x", "y"):
            raise HumanSkeletonError(
                "slide_axis", f"{_short(self.slide_axis)} is not one of None, 'x', 'y'"
            )
        _number("slide_speed_m_s", self.slide_speed_m_s, -10.0, 10.0, "m/s")
        _number("start_s", self.start_s, -MAX_ABS_TIME_S, MAX_ABS_TIME_S, "s")
        _number("stop_s", self.stop_s, self.start_s, MAX_ABS_TIME_S, "s")
        _name("name", self.name)
        # Both resting poses must be representable, so skeleton_at never fails on bounds.
        for t in (self.start_s, self.stop_s):
            for k, p in enumerate(self._endpoints(t)):
                for axis, x in zip("xyz", p, strict=True):
                    if not abs(x) <= MAX_COORD_M:
                        raise HumanSkeletonError(
                            "centre_m",
                            f"endpoint {k} {axis} = {x:.3g} m at t = {t:.3g} s is outside "
                            f"[-{MAX_COORD_M}, {MAX_COORD_M}] m",
                        )

    def _endpoints(self, t_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        cx, cy, cz = self.centre_m
        if self.slide_axis is not None:
            moved = self.slide_speed_m_s * (min(max(t_s, self.start_s), self.stop_s) - self.start_s)
            if self.slide_axis == "x":
                cx += moved
            else:
                cy += moved
        half = 0.5 * self.length_m
        return (cx - half, cy, cz), (cx + half, cy, cz)

    def skeleton_at(self, t_s: float) -> HumanSkeleton:
        """The arm at time ``t_s`` (s); HumanSkeletonError if ``t_s`` is not a finite time."""
        t = _number("t_s", t_s, -MAX_ABS_TIME_S, MAX_ABS_TIME_S, "s")
        a, b = self._endpoints(t)
        return HumanSkeleton(t, (Capsule(np.array(a), np.array(b), self.radius_m, self.name),))
