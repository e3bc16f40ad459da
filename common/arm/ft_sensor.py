"""Wrist force/torque sensor model: bias and noise, tool-weight compensation, contact normal.

A wrench is ``h = [f; μ]`` (N, N·m), 6 entries, force first. Frames follow
:mod:`common.math.geometry`: the sensor frame "s" sits at the sensor's measuring origin; ``R_ws``
maps sensor coordinates to world coordinates. Moments are about the origin of the frame the
wrench is expressed in, unless a function says otherwise.

Sign convention (the same as :mod:`common.arm.impedance` and :mod:`common.arm.hybrid_control`): the
sensor reports the wrench that the *tool exerts on the sensor*. Statically this is the sum of
the tool's weight and the wrench the environment exerts on the tool, so after
:func:`compensate_tool_weight` what remains is the contact wrench on the tool. When the tool
accelerates the reading also holds its inertial wrench ``-m a`` (not compensated here).

Pure numpy; no simulator, no clock.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from zenoh_teleop.common.math.checks import is_finite_real
from zenoh_teleop.common.math.geometry import Array, Vec3, cross

Vec6 = tuple[float, float, float, float, float, float]

STANDARD_GRAVITY_W: Vec3 = (0.0, 0.0, -9.81)  # world z up (m/s²)


class FtSensorError(ValueError):
    """A sensor-model parameter or an input wrench is out of its allowed range."""


def _tuple(name: str, value: object, size: int, bound: float) -> tuple[float, ...]:
    """``value`` as a tuple of ``size`` finite floats with ``|x| <= bound``."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise FtSensorError(f"{name}={value!r}: must be a sequence of {size} numbers")
    items = [v.item() if isinstance(v, np.generic) else v for v in value]
    if len(items) != size or not all(is_finite_real(v) for v in items):
        raise FtSensorError(f"{name}={value!r}: must be {size} finite numbers")
    out = tuple(float(v) for v in items)
    if any(abs(v) > bound for v in out):
        raise FtSensorError(f"{name}={value!r}: every entry must be in [-{bound}, {bound}]")
    return out


def _nonneg(name: str, value: object, hi: float) -> float:
    if isinstance(value, np.generic):
        value = value.item()
    if not isinstance(value, int | float) or not is_finite_real(value) or not 0 <= value <= hi:
        raise FtSensorError(f"{name}={value!r}: must be a finite number in [0, {hi}]")
    return float(value)


def _vector(name: str, value: object, size: int) -> Array:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise FtSensorError(f"{name} of shape {arr.shape}: must be finite with shape ({size},)")
    return arr


@dataclass(frozen=True)
class FtNoise:
    """Additive sensor errors: a constant ``bias`` (6, N and N·m) and white Gaussian noise of
    standard deviation ``force_std_n`` on each force axis and ``torque_std_nm`` on each moment
    axis. All zero means an ideal sensor."""

    force_std_n: float = 0.0
    torque_std_nm: float = 0.0
    bias: Vec6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "force_std_n", _nonneg("force_std_n", self.force_std_n, 100.0))
        object.__setattr__(
            self, "torque_std_nm", _nonneg("torque_std_nm", self.torque_std_nm, 10.0)
        )
        object.__setattr__(self, "bias", _tuple("bias", self.bias, 6, 1000.0))

    def apply(self, wrench: Array, rng: np.random.Generator) -> Array:
        """``wrench + bias + noise`` (6,). Draws 6 normals from ``rng`` only if a std is > 0."""
        h = _vector("wrench", wrench, 6) + self._bias
        if self._std is not None:
            h += self._std * rng.standard_normal(6)
        return h

    def sample(self, wrench: Sequence[float], rng: np.random.Generator) -> list[float]:
        """:meth:`apply` on 6 floats, unchecked (a simulator's reading, every tick)."""
        if self._std is None:
            return [w + b for w, b in zip(wrench, self.bias, strict=True)]
        noise = rng.standard_normal(6).tolist()
        stds = (self.force_std_n,) * 3 + (self.torque_std_nm,) * 3
        return [(w + b) + s * n for w, b, s, n in zip(wrench, self.bias, stds, noise, strict=True)]

    @functools.cached_property
    def _bias(self) -> Array:
        return np.array(self.bias)

    @functools.cached_property
    def _std(self) -> Array | None:
        if self.force_std_n == 0.0 and self.torque_std_nm == 0.0:
            return None
        return np.repeat([self.force_std_n, self.torque_std_nm], 3)


@dataclass(frozen=True)
class ToolLoad:
    """The rigid tool beyond the sensor: mass ``mass_kg`` and centre of mass ``com_s_m``
    (3, sensor frame, m)."""

    mass_kg: float
    com_s_m: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass_kg", _nonneg("mass_kg", self.mass_kg, 100.0))
        object.__setattr__(self, "com_s_m", _tuple("com_s_m", self.com_s_m, 3, 5.0))


def _rotation(R_ws: Array) -> Array:
    R = np.asarray(R_ws, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise FtSensorError(f"R_ws of shape {R.shape}: must be a finite 3x3 rotation")
    if float(np.max(np.abs(R.T @ R - np.eye(3)))) > 1e-6:
        raise FtSensorError("R_ws must be a rotation matrix (R^T R = I within 1e-6)")
    return R


def tool_weight_wrench(
    R_ws: Array, load: ToolLoad, gravity_w: Sequence[float] | Array = STANDARD_GRAVITY_W
) -> Array:
    """The tool's weight as a sensor reading (6,): ``[R_wsᵀ m g; c × R_wsᵀ m g]``, sensor
    frame, moment about the sensor origin. ``gravity_w`` is the gravity vector (world, m/s²)."""
    f = _rotation(R_ws).T @ (load.mass_kg * _vector("gravity_w", gravity_w, 3))
    return np.concatenate([f, cross(np.asarray(load.com_s_m), f)])


def compensate_tool_weight(
    wrench_s: Array,
    R_ws: Array,
    load: ToolLoad,
    gravity_w: Sequence[float] | Array = STANDARD_GRAVITY_W,
) -> Array:
    """Sensor reading (6, sensor frame) minus the tool's weight: the wrench the environment
    exerts on the tool, sensor frame, moment about the sensor origin (static tool)."""
    return _vector("wrench_s", wrench_s, 6) - tool_weight_wrench(R_ws, load, gravity_w)


def transform_wrench(wrench_a: Array, g_ab: Array) -> Array:
    """A wrench given in frame a (moment about a's origin) expressed in frame b (moment about
    b's origin); ``g_ab`` is b's pose in a. E.g. sensor to world: ``g_ab = inverse(g_ws)``."""
    h = _vector("wrench_a", wrench_a, 6)
    g = np.asarray(g_ab, dtype=float)
    if g.shape != (4, 4) or not np.all(np.isfinite(g)):
        raise FtSensorError(f"g_ab of shape {g.shape}: must be a finite 4x4 pose")
    R, p = g[:3, :3], g[:3, 3]
    f = h[:3]
    # moment about b's origin, still in a's axes: μ_b = μ_a + (o_a - o_b) × f = μ_a - p × f
    mu = h[3:] - cross(p, f)
    return np.concatenate([R.T @ f, R.T @ mu])


def contact_normal(force: Array, threshold_n: float) -> Array | None:
    """Unit contact normal ``f / |f|`` (paper B, ``n_h = h/‖h‖``), or None while ``|f|`` is
    at most ``threshold_n`` (N): below it the direction is mostly noise. With the contact
    force on the tool, the normal points out of the touched surface."""
    f = _vector("force", force, 3)
    if not is_finite_real(threshold_n) or threshold_n < 0.0:
        raise FtSensorError(f"threshold_n={threshold_n!r}: must be a finite number >= 0")
    norm = math.sqrt(float(f @ f))
    if norm <= threshold_n or norm == 0.0:
        return None
    return f / norm
