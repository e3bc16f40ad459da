"""Planned tool motion for paper B's contact task: trapezoidal straight lines, holds, frames.

Paper B (Section 6.1) plans the task *in the object frame* "o" and maps it to the world (base)
frame "0" with the *current estimate* of the object pose at every sample, so the plan follows
the EKF's estimate as it improves. Here:

* :class:`TrapezoidalSegment` is a straight line with a trapezoidal speed profile (triangular
  when the line is too short to reach the cruise speed); :class:`Hold` rests at a point.
* :class:`PiecewisePath` chains them in time; :class:`ObjectFramePlan` adds a constant tool
  orientation in the object frame and maps samples to the world through a given ``g_wo``
  (4x4, maps object coordinates to world coordinates, as in :mod:`common.math.geometry`).
* :func:`press_task_plan` builds the paper's task from :class:`PressTaskConfig`: approach a
  stand-off point above the estimated surface, go ``depth_m`` into it along the inward normal,
  hold, and go back the same way.
* :class:`FrameState` is the pose, twist and twist rate of a frame in the world; the
  impedance filter and the motion controllers take and return it.

Units SI (m, s, rad). Orientations are scalar-first unit quaternions
(:mod:`common.math.quaternion`);
angular velocities and accelerations are world-frame vectors. The world samples treat the
estimate ``g_wo`` as constant over a sample (its rate is not differentiated): the EKF's estimate
changes slowly, and the compliant frame and the motion loop absorb its small steps.
"""

from __future__ import annotations

import bisect
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol, TypeVar

import numpy as np

from zenoh_teleop.common.math.checks import is_finite_real
from zenoh_teleop.common.math.geometry import Array, Vec3, make_pose
from zenoh_teleop.common.math.quaternion import quat_from_matrix, quat_multiply, quat_to_matrix

_ZERO3 = (0.0, 0.0, 0.0)
_T = TypeVar("_T")


class TrajectoryError(ValueError):
    """A trajectory or frame-state argument is out of its allowed range."""


def unchecked_instance(cls: type[_T], **fields: object) -> _T:
    """An instance of the (frozen, slot-less) dataclass ``cls`` with ``fields`` set as given:
    no ``__init__``, no validation (hot loops, for values computed from checked ones)."""
    obj = object.__new__(cls)
    obj.__dict__.update(fields)
    return obj


def all_finite(arr: Array) -> bool:
    """True if every entry of ``arr`` is finite (faster than numpy reductions on small arrays)."""
    return all(map(math.isfinite, arr.ravel().tolist()))


def unit(q: Array) -> Array:
    """``q / |q|`` without numpy's norm (hot loops); ``q`` must be non-zero."""
    return q / math.sqrt(float(q @ q))


def _vector(name: str, value: object, size: int) -> Array:
    """``value`` as a finite float vector of length ``size``, or TrajectoryError naming it."""
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{name}={value!r}: must be {size} finite numbers") from exc
    if arr.shape != (size,) or not all_finite(arr):
        raise TrajectoryError(f"{name}={value!r}: must be {size} finite numbers")
    return arr


def _positive(name: str, value: float) -> float:
    if not is_finite_real(value) or not value > 0.0:
        raise TrajectoryError(f"{name}={value!r}: must be a finite number > 0")
    return float(value)


def _non_negative(name: str, value: float) -> float:
    if not is_finite_real(value) or not value >= 0.0:
        raise TrajectoryError(f"{name}={value!r}: must be a finite number >= 0")
    return float(value)


def _unit_quaternion(name: str, value: object) -> Array:
    q = _vector(name, value, 4)
    if abs(math.sqrt(float(q @ q)) - 1.0) > 1e-6:
        raise TrajectoryError(f"{name}={value!r}: must be a unit quaternion (|q| within 1e-6 of 1)")
    return unit(q)


class FrameFloats(NamedTuple):
    """A :class:`FrameState`'s vectors as floats (the per-tick laws compute on these)."""

    p: Vec3
    q: tuple[float, float, float, float]
    v: Vec3
    omega: Vec3
    a: Vec3
    alpha: Vec3


@dataclass(frozen=True, eq=False)
class FrameState:
    """Pose, twist and twist rate of a frame ``x`` in the world frame "0".

    ``p`` (m) and ``q`` (unit quaternion of ``R_0x``) give the pose; ``v`` (m/s) and ``omega``
    (rad/s) the twist, ``a`` (m/s²) and ``alpha`` (rad/s²) its time derivative, all world
    vectors (``v``, ``a`` of the frame's origin).
    """

    p: Array
    q: Array
    v: Array = field(default_factory=lambda: np.zeros(3))
    omega: Array = field(default_factory=lambda: np.zeros(3))
    a: Array = field(default_factory=lambda: np.zeros(3))
    alpha: Array = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("p", "v", "omega", "a", "alpha"):
            object.__setattr__(self, name, _vector(name, getattr(self, name), 3))
        object.__setattr__(self, "q", _unit_quaternion("q", self.q))

    @classmethod
    def unchecked(
        cls, p: Array, q: Array, v: Array, omega: Array, a: Array, alpha: Array
    ) -> FrameState:
        """Build without validation: for results computed from validated inputs (hot loops)."""
        return unchecked_instance(cls, p=p, q=q, v=v, omega=omega, a=a, alpha=alpha)

    @classmethod
    def of_floats(cls, f: FrameFloats) -> FrameState:
        """Build without validation from floats (kept as :attr:`floats`): hot loops."""
        rows = np.array([f.p, f.v, f.omega, f.a, f.alpha])  # each row a contiguous vector
        return unchecked_instance(
            cls, p=rows[0], q=np.array(f.q), v=rows[1], omega=rows[2], a=rows[3], alpha=rows[4],
            floats=f,
        )  # fmt: skip

    @functools.cached_property
    def floats(self) -> FrameFloats:
        """The vectors as floats (computed once; read-only by convention, as the arrays)."""
        p, q, v, omega, a, alpha = (
            x.tolist() for x in (self.p, self.q, self.v, self.omega, self.a, self.alpha)
        )
        return FrameFloats(tuple(p), tuple(q), tuple(v), tuple(omega), tuple(a), tuple(alpha))

    @property
    def R(self) -> Array:
        """Rotation matrix ``R_0x``."""
        return quat_to_matrix(self.q)

    def pose(self) -> Array:
        """4x4 pose ``g_0x``."""
        return make_pose(self.R, self.p)

    def twist(self) -> Array:
        """World twist ``[v; ω]`` (m/s, rad/s)."""
        return np.concatenate([self.v, self.omega])

    def twist_rate(self) -> Array:
        """Time derivative of :meth:`twist` ``[a; α]`` (m/s², rad/s²)."""
        return np.concatenate([self.a, self.alpha])


class Phase(Protocol):
    """One piece of a path: a duration and ``sample(t) -> (p, v, a)`` for local time ``t``."""

    @property
    def duration_s(self) -> float: ...

    def sample(self, t_s: float) -> tuple[Array, Array, Array]: ...


class TrapezoidalSegment:
    """Straight line ``start -> goal`` (m) with a trapezoidal speed profile.

    Accelerates at ``accel`` (m/s²) to ``cruise_speed`` (m/s), cruises, and decelerates to rest
    at ``goal``; if the line is shorter than ``cruise_speed²/accel`` the profile is triangular
    with peak speed ``sqrt(accel * length)``. ``sample`` clamps time to ``[0, duration_s]``.
    """

    def __init__(self, start: object, goal: object, cruise_speed: float, accel: float) -> None:
        self.start = _vector("start", start, 3)
        self.goal = _vector("goal", goal, 3)
        self.cruise_speed = _positive("cruise_speed", cruise_speed)
        self.accel = _positive("accel", accel)
        delta = self.goal - self.start
        self.length_m = float(np.linalg.norm(delta))
        self.direction = delta / self.length_m if self.length_m > 0.0 else np.zeros(3)
        self.peak_speed = min(self.cruise_speed, math.sqrt(self.accel * self.length_m))
        self._t_acc = self.peak_speed / self.accel
        self._s_acc = 0.5 * self.accel * self._t_acc**2
        self._t_cruise = (
            (self.length_m - 2.0 * self._s_acc) / self.peak_speed if self.length_m > 0.0 else 0.0
        )

    @property
    def duration_s(self) -> float:
        """Total time from rest at ``start`` to rest at ``goal`` (s)."""
        return 2.0 * self._t_acc + self._t_cruise

    def _arc(self, t_s: float) -> tuple[float, float, float]:
        """Distance along the line (m), speed (m/s) and its rate (m/s²) at time ``t_s``."""
        t_dec = self._t_acc + self._t_cruise
        if t_s <= 0.0:
            return 0.0, 0.0, 0.0
        if t_s < self._t_acc:
            return 0.5 * self.accel * t_s * t_s, self.accel * t_s, self.accel
        if t_s < t_dec:
            return self._s_acc + self.peak_speed * (t_s - self._t_acc), self.peak_speed, 0.0
        if t_s < self.duration_s:
            left = self.duration_s - t_s
            return self.length_m - 0.5 * self.accel * left * left, self.accel * left, -self.accel
        return self.length_m, 0.0, 0.0

    def sample(self, t_s: float) -> tuple[Array, Array, Array]:
        """Position (m), velocity (m/s) and acceleration (m/s²) at ``t_s`` (s from the start)."""
        s, ds, dds = self._arc(float(t_s))
        u = self.direction
        return self.start + s * u, ds * u, dds * u


class Hold:
    """Rest at ``position`` (m) for ``duration_s`` (s)."""

    def __init__(self, position: object, duration_s: float) -> None:
        self.position = _vector("position", position, 3)
        self._duration_s = _non_negative("duration_s", duration_s)

    @property
    def duration_s(self) -> float:
        """How long the hold lasts (s)."""
        return self._duration_s

    def sample(self, t_s: float) -> tuple[Array, Array, Array]:
        """The held position with zero velocity and acceleration."""
        return self.position.copy(), np.zeros(3), np.zeros(3)


class PiecewisePath:
    """Phases played one after another; before 0 the first start, after the end the last goal.

    ``names`` (one per phase) label the phases for logs and tests (:meth:`phase_at`).
    """

    def __init__(self, phases: Sequence[Phase], names: Sequence[str] | None = None) -> None:
        if len(phases) == 0:
            raise TrajectoryError("phases=[]: need at least 1 phase")
        if names is not None and len(names) != len(phases):
            raise TrajectoryError(f"names={list(names)!r}: need one name per phase ({len(phases)})")
        self.phases = tuple(phases)
        self.names = tuple(names) if names is not None else tuple(map(str, range(len(phases))))
        self._starts = np.concatenate([[0.0], np.cumsum([ph.duration_s for ph in self.phases])])
        self._start_list: list[float] = self._starts.tolist()  # bisect beats numpy per sample

    @property
    def duration_s(self) -> float:
        """Sum of the phase durations (s)."""
        return float(self._starts[-1])

    def _index(self, t_s: float) -> int:
        i = bisect.bisect_right(self._start_list, t_s) - 1
        return min(max(i, 0), len(self.phases) - 1)

    def phase_at(self, t_s: float) -> str:
        """Name of the phase running at ``t_s`` (the last one after the end)."""
        return self.names[self._index(float(t_s))]

    def phase_start_s(self, name: str) -> float:
        """Start time (s) of the first phase called ``name``."""
        if name not in self.names:
            raise TrajectoryError(f"name={name!r}: not one of the phases {self.names}")
        return float(self._starts[self.names.index(name)])

    def sample(self, t_s: float) -> tuple[Array, Array, Array]:
        """Position (m), velocity (m/s), acceleration (m/s²) at ``t_s`` (s from the start)."""
        i = self._index(float(t_s))
        return self.phases[i].sample(float(t_s) - float(self._starts[i]))


class ObjectFramePlan:
    """A tool-point path and a constant tool orientation, both in the object frame "o".

    ``q_ot`` is the tool orientation relative to the object (unit quaternion of ``R_ot``).
    """

    def __init__(self, path: PiecewisePath, q_ot: object = (1.0, 0.0, 0.0, 0.0)) -> None:
        self.path = path
        self.q_ot = _unit_quaternion("q_ot", q_ot)
        self._last_g: bytes = b""
        self._last_q_wt = self.q_ot

    @property
    def duration_s(self) -> float:
        """Length of the plan (s)."""
        return self.path.duration_s

    def sample(self, t_s: float, g_wo: Array) -> FrameState:
        """Planned tool frame in the world at ``t_s`` through the estimated object pose ``g_wo``."""
        g = np.asarray(g_wo, dtype=float)
        if g.shape != (4, 4) or not all_finite(g):
            raise TrajectoryError(f"g_wo of shape {g.shape}: must be a finite 4x4 pose")
        R_wo, p_wo = g[:3, :3], g[:3, 3]
        key = g.tobytes()
        if key != self._last_g:  # the estimate changes at the camera rate, not every sample
            self._last_q_wt = unit(quat_multiply(quat_from_matrix(R_wo), self.q_ot))
            self._last_g = key
        p, v, a = self.path.sample(t_s)
        zero = np.zeros(3)
        return FrameState.unchecked(
            R_wo @ p + p_wo, self._last_q_wt, R_wo @ v, zero, R_wo @ a, zero
        )


@dataclass(frozen=True)
class PressTaskConfig:
    """Paper B's contact task (Section 6.1), all positions and directions in the object frame.

    The tool point starts at ``start_o``, approaches at ``approach_speed`` a stand-off point
    ``standoff_m`` before the surface point ``contact_o`` along ``inward_o`` (unit direction
    into the surface; the paper's ``z_o``), goes at ``press_speed`` to ``depth_m`` past the
    surface (the paper's ``ᵒp_d = [0 0 0.005]`` m), holds ``hold_s``, and goes back the same
    way (press speed to the stand-off, approach speed to the start). ``accel`` (m/s²) is the
    ramp of every trapezoid. ``q_ot`` is the held tool orientation relative to the object.
    """

    start_o: tuple[float, float, float] = (0.0, 0.0, -0.05)
    contact_o: tuple[float, float, float] = _ZERO3
    inward_o: tuple[float, float, float] = (0.0, 0.0, 1.0)
    depth_m: float = 0.005
    standoff_m: float = 0.01
    approach_speed: float = 0.05
    press_speed: float = 0.01
    accel: float = 0.05
    hold_s: float = 2.0
    q_ot: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _vector("start_o", self.start_o, 3)
        _vector("contact_o", self.contact_o, 3)
        inward = _vector("inward_o", self.inward_o, 3)
        if abs(float(np.linalg.norm(inward)) - 1.0) > 1e-6:
            raise TrajectoryError(f"inward_o={self.inward_o!r}: must be a unit vector")
        _non_negative("depth_m", self.depth_m)
        _non_negative("standoff_m", self.standoff_m)
        _positive("approach_speed", self.approach_speed)
        _positive("press_speed", self.press_speed)
        _positive("accel", self.accel)
        _non_negative("hold_s", self.hold_s)
        _unit_quaternion("q_ot", self.q_ot)

    def standoff_point(self) -> Array:
        """Where the slow press starts (object frame, m)."""
        return np.asarray(self.contact_o) - self.standoff_m * np.asarray(self.inward_o)

    def goal_point(self) -> Array:
        """The held point ``depth_m`` past the surface (object frame, m)."""
        return np.asarray(self.contact_o) + self.depth_m * np.asarray(self.inward_o)


def press_task_plan(cfg: PressTaskConfig) -> ObjectFramePlan:
    """Phases ``approach, press, hold, release, retreat`` of :class:`PressTaskConfig`."""
    start = np.asarray(cfg.start_o, dtype=float)
    standoff, goal = cfg.standoff_point(), cfg.goal_point()
    phases: list[Phase] = [
        TrapezoidalSegment(start, standoff, cfg.approach_speed, cfg.accel),
        TrapezoidalSegment(standoff, goal, cfg.press_speed, cfg.accel),
        Hold(goal, cfg.hold_s),
        TrapezoidalSegment(goal, standoff, cfg.press_speed, cfg.accel),
        TrapezoidalSegment(standoff, start, cfg.approach_speed, cfg.accel),
    ]
    names = ("approach", "press", "hold", "release", "retreat")
    return ObjectFramePlan(PiecewisePath(phases, names), cfg.q_ot)
