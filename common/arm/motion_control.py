"""Inner motion loop of a torque-controlled arm: operational-space inverse dynamics.

The tool frame "t" is made to track a reference frame (paper B's compliant frame "c", from
:mod:`zenoh_teleop.common.arm.impedance`) with

    q̈* = J⁺ (a* - J̇q̇) + (I - J⁺J) k_null (q̇_ref - q̇)
    τ  = B(q) q̈* + n(q, q̇) + Jᵀ w*

where ``a*`` is the commanded operational-space acceleration and ``w*`` a wrench the actuators
add at the tool (both in a :class:`TaskCommand`). For motion tracking (:func:`tracking_command`)
``a* = a_c + K_D ė + K_P e``, ``e = [p_c - p_t; 2 R_t ε]`` with ``ε`` the vector part of
``q_t⁻¹ ⊗ q_c`` (:func:`common.math.quaternion.quat_error`): ``2ε`` is the rotation vector to first
order, so ``K_P``/``K_D`` tune rotation like translation. The hybrid force/motion law
(:mod:`common.arm.hybrid_control`) builds its own :class:`TaskCommand` and uses the same
:func:`task_torque`.

Everything the caller's model or simulator knows is passed in as arrays (:class:`ArmState`):
``B`` (n x n, kg·m² etc.), ``J`` (6 x n) mapping ``q̇`` to the world twist ``[v; ω]`` of the
tool point, ``J̇q̇`` (6), ``n(q, q̇)`` (n: Coriolis, centrifugal, friction, gravity torques) and
the tool pose. Dynamics convention: ``B q̈ + n = τ + Jᵀ h`` with ``h`` the wrench the
environment exerts on the tool. Passing the measured ``h`` as ``wrench_measured`` cancels it
(``w* = -h``; Siciliano et al.'s inverse dynamics with contact-force compensation), so the tool
tracks the compliant frame whatever the contact force; without it the loop adds its own
stiffness ``Λ K_P`` in series with the impedance.

``InverseDynamicsConfig.axes`` selects which world rows of the twist are controlled (e.g.
``x, y, ω_z`` for a planar arm); the others are dropped from ``J`` before inversion. Near
singular configurations the pseudo-inverse is damped per singular value (:func:`damped_pinv`).

Avoidance hook (paper B's skeleton algorithm): a repulsive velocity enters either as a
Cartesian offset ``v_offset`` added to the reference twist (a constant offset displaces the tool
by ``K_P⁻¹ K_D v_offset`` at rest), or as a joint-velocity reference ``q̇_ref`` followed in the
null space of the task (needs ``null_damping > 0``); both enter the torque linearly, so a
continuous repulsive velocity gives a continuous torque.

Away from singularities (every singular value of ``J`` above the damping threshold) the damped
pseudo-inverse equals ``Jᵀ (J Jᵀ)⁻¹``, which :func:`task_torque` applies through a Cholesky
solve; near them it takes the SVD of :func:`damped_pinv` (the same law either way, a few µs
instead of tens at 1 kHz).

Units SI; world frame "0"; numpy and SciPy's LAPACK wrappers, no state.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from zenoh_teleop.common.arm.trajectory import FrameState, all_finite, unchecked_instance, unit
from zenoh_teleop.common.math.checks import is_finite_real
from zenoh_teleop.common.math.geometry import Array
from zenoh_teleop.common.math.quaternion import (
    quat_error,
    quat_error_tuple,
    quat_rotation_tuple,
    quat_to_matrix,
)

Vec6 = tuple[float, float, float, float, float, float]
Mask6 = tuple[bool, bool, bool, bool, bool, bool]


class MotionControlError(ValueError):
    """A motion-control gain, arm array or command is out of its allowed range."""


def _array(name: str, value: object, shape: tuple[int, ...]) -> Array:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape or not all_finite(arr):
        raise MotionControlError(
            f"{name} of shape {arr.shape}: must be a finite array of shape {shape}"
        )
    return arr


@dataclass(frozen=True, eq=False)
class ArmState:
    """The arm at one instant, as the caller's model computes it (see module docstring).

    ``qdot`` (n, rad/s or m/s), ``B`` (n x n), ``J`` (6 x n, world twist ``[v; ω]`` of the tool
    point), ``jdot_qdot`` (6, ``J̇ q̇``), ``n`` (n, ``n(q, q̇)`` in N·m or N), tool position
    ``p_t`` (m, world) and orientation ``q_t`` (unit quaternion of ``R_0t``).
    """

    qdot: Array
    B: Array
    J: Array
    jdot_qdot: Array
    n: Array
    p_t: Array
    q_t: Array

    def __post_init__(self) -> None:
        qdot = np.asarray(self.qdot, dtype=float).reshape(-1)
        dof = qdot.shape[0]
        if dof == 0:
            raise MotionControlError("qdot=[]: need at least 1 joint")
        shapes = {
            "qdot": (dof,), "B": (dof, dof), "J": (6, dof), "jdot_qdot": (6,), "n": (dof,),
            "p_t": (3,), "q_t": (4,),
        }  # fmt: skip
        for name, shape in shapes.items():
            object.__setattr__(self, name, _array(name, getattr(self, name), shape))
        if abs(math.sqrt(float(self.q_t @ self.q_t)) - 1.0) > 1e-6:
            raise MotionControlError(f"q_t={self.q_t!r}: must be a unit quaternion")
        object.__setattr__(self, "q_t", unit(self.q_t))

    @classmethod
    def unchecked(
        cls, qdot: Array, B: Array, J: Array, jdot_qdot: Array, n: Array, p_t: Array, q_t: Array
    ) -> ArmState:
        """Build without validation, for float arrays of the right shapes and a unit ``q_t``
        straight from a model or simulator (hot loops; the caller checks the result)."""
        return unchecked_instance(
            cls, qdot=qdot, B=B, J=J, jdot_qdot=jdot_qdot, n=n, p_t=p_t, q_t=q_t
        )

    @property
    def dof(self) -> int:
        """Number of joints n."""
        return int(self.qdot.shape[0])

    def tool_twist(self) -> Array:
        """World twist of the tool ``J q̇`` (m/s, rad/s)."""
        return self.J @ self.qdot


@dataclass(frozen=True, eq=False)
class TaskCommand:
    """Operational-space command: acceleration ``accel`` = ``[a; α]`` (m/s², rad/s²) and the
    wrench ``wrench`` = ``[f; μ]`` (N, N·m) the actuators add at the tool, both world frame."""

    accel: Array
    wrench: Array = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        object.__setattr__(self, "accel", _array("accel", self.accel, (6,)))
        object.__setattr__(self, "wrench", _array("wrench", self.wrench, (6,)))


@dataclass(frozen=True)
class InverseDynamicsConfig:
    """How :func:`task_torque` inverts the task.

    ``axes``: controlled world rows of ``[v; ω]``. ``null_damping`` (1/s, >= 0): joint-space
    damping ``k_null`` in the task's null space. ``singular_threshold`` (> 0, units of ``J``'s
    singular values) below which a singular value is damped, up to ``max_damping`` (> 0).
    """

    axes: Mask6 = (True, True, True, True, True, True)
    null_damping: float = 0.0
    singular_threshold: float = 0.05
    max_damping: float = 0.05

    def __post_init__(self) -> None:
        if not (
            isinstance(self.axes, tuple)
            and len(self.axes) == 6
            and all(isinstance(a, bool) for a in self.axes)
            and any(self.axes)
        ):
            raise MotionControlError(f"axes={self.axes!r}: must be 6 booleans, at least one True")
        if not is_finite_real(self.null_damping) or self.null_damping < 0.0:
            raise MotionControlError(
                f"null_damping={self.null_damping!r}: must be a finite number >= 0"
            )
        for name in ("singular_threshold", "max_damping"):
            value = getattr(self, name)
            if not is_finite_real(value) or not value > 0.0:
                raise MotionControlError(f"{name}={value!r}: must be a finite number > 0")

    @functools.cached_property
    def row_mask(self) -> NDArray[np.bool_] | None:
        """Boolean mask of :attr:`axes`, or None when all six rows are controlled."""
        return None if all(self.axes) else np.array(self.axes)

    @functools.cached_property
    def threshold_shift(self) -> Array:
        """``singular_threshold² I`` of the controlled rows' size (read-only)."""
        shift = self.singular_threshold**2 * np.eye(sum(self.axes))
        shift.setflags(write=False)
        return shift


@dataclass(frozen=True)
class TrackingGains:
    """Diagonal PD gains of the tracking law: ``K_P`` (1/s²) and ``K_D`` (1/s), each > 0,
    ordered like the twist ``[v; ω]``. Defaults: 50 rad/s, critically damped."""

    K_P: Vec6 = (2500.0, 2500.0, 2500.0, 2500.0, 2500.0, 2500.0)
    K_D: Vec6 = (100.0, 100.0, 100.0, 100.0, 100.0, 100.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (
                isinstance(value, tuple)
                and len(value) == 6
                and all(is_finite_real(x) and x > 0.0 for x in value)
            ):
                raise MotionControlError(f"{f.name}={value!r}: must be 6 finite numbers > 0")


def damped_pinv(J: Array, singular_threshold: float, max_damping: float) -> Array:
    """Pseudo-inverse of ``J`` with per-singular-value damping.

    ``σ / (σ² + λ²)`` with ``λ² = max_damping² (1 - (σ/singular_threshold)²)`` for
    ``σ < singular_threshold`` (0 above): the exact pseudo-inverse away from singularities,
    bounded by ``1/(2 λ)`` near them, continuous in ``J``, and 0 on exactly null directions.
    """
    U, sigma, Vt = np.linalg.svd(np.asarray(J, dtype=float), full_matrices=False)
    lam2 = np.where(
        sigma < singular_threshold,
        max_damping**2 * (1.0 - (sigma / singular_threshold) ** 2),
        0.0,
    )
    denom = sigma**2 + lam2
    inv = np.divide(sigma, denom, out=np.zeros_like(sigma), where=denom > 0.0)
    return (Vt.T * inv) @ U.T


def pose_error(reference: FrameState, p_t: Array, q_t: Array) -> Array:
    """``[p_ref - p_t; 2 R_t ε]`` (m, rad to first order), world frame (see module docstring)."""
    R_t = quat_to_matrix(q_t)
    return np.concatenate([reference.p - p_t, 2.0 * (R_t @ quat_error(reference.q, q_t))])


def _pinv_apply(J: Array, b: Array, config: InverseDynamicsConfig) -> Array:
    """``damped_pinv(J, config.singular_threshold, config.max_damping) @ b``.

    When every singular value of ``J`` exceeds the threshold no damping applies and the damped
    pseudo-inverse is ``Jᵀ (J Jᵀ)⁻¹``: a Cholesky factorisation of ``J Jᵀ - threshold² I``
    succeeds exactly then, and two LAPACK calls (about 1 µs each) replace the SVD. Otherwise
    (near a singularity, or more rows than joints) the SVD of :func:`damped_pinv` is used.
    """
    A = J @ J.T
    if (
        A.shape == config.threshold_shift.shape
        and lapack.dpotrf(A - config.threshold_shift)[1] == 0
    ):
        _, x, info = lapack.dposv(A, b)
        if info == 0:
            solved: Array = J.T @ x
            return solved
    out: Array = damped_pinv(J, config.singular_threshold, config.max_damping) @ b
    return out


def task_torque(
    arm: ArmState,
    command: TaskCommand,
    config: InverseDynamicsConfig,
    qdot_ref: Array | None = None,
) -> Array:
    """Joint torques ``τ`` (n) realising ``command`` (module docstring; ``q̇_ref`` rad/s)."""
    ref = None
    if config.null_damping > 0.0 and qdot_ref is not None:
        ref = _array("qdot_ref", qdot_ref, (arm.dof,))
    return _task_torque(arm, command, config, ref)


def _task_torque(
    arm: ArmState, command: TaskCommand, config: InverseDynamicsConfig, ref: Array | None
) -> Array:
    """:func:`task_torque` for a checked ``q̇_ref`` (or None)."""
    qdd = _joint_acceleration(arm, command.accel - arm.jdot_qdot, config, ref)
    out: Array = arm.B @ qdd + arm.n + arm.J.T @ command.wrench
    return out


def _joint_acceleration(
    arm: ArmState, b: Array, config: InverseDynamicsConfig, ref: Array | None
) -> Array:
    """``q̈*`` for ``b = a* - J̇q̇`` (module docstring)."""
    # q̈* = J⁺ b + (I - J⁺J) y = y + J⁺ (b - J y) with y = k_null (q̇_ref - q̇): one solve
    rows = config.row_mask
    J = arm.J if rows is None else arm.J[rows]
    if rows is not None:
        b = b[rows]
    if config.null_damping > 0.0:
        k = config.null_damping
        y = arm.qdot * -k if ref is None else k * (ref - arm.qdot)
        qdd: Array = y + _pinv_apply(J, b - J @ y, config)
        return qdd
    return _pinv_apply(J, b, config)


def _tracking_accel(
    reference: FrameState, arm: ArmState, gains: TrackingGains, v_offset: Array | None
) -> list[float]:
    """``a_ref + K_D ė + K_P e`` of :func:`tracking_command`, on floats (hot loop)."""
    ref = reference.floats
    pcx, pcy, pcz = ref.p
    ptx, pty, ptz = arm.p_t.tolist()
    q_t = arm.q_t.tolist()
    ex, ey, ez = quat_error_tuple(ref.q, q_t)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rotation_tuple(q_t)
    e = (
        pcx - ptx, pcy - pty, pcz - ptz,
        2.0 * (r00 * ex + r01 * ey + r02 * ez),
        2.0 * (r10 * ex + r11 * ey + r12 * ez),
        2.0 * (r20 * ex + r21 * ey + r22 * ez),
    )  # fmt: skip
    twist_ref: Sequence[float] = ref.v + ref.omega
    if v_offset is not None:
        twist_ref = [a + b for a, b in zip(twist_ref, v_offset.tolist(), strict=True)]
    twist = (arm.J @ arm.qdot).tolist()
    rate = ref.a + ref.alpha
    return [
        r + kd * (tr - tw) + kp * ei
        for r, kd, tr, tw, kp, ei in zip(
            rate, gains.K_D, twist_ref, twist, gains.K_P, e, strict=True
        )
    ]


def tracking_command(
    reference: FrameState,
    arm: ArmState,
    gains: TrackingGains,
    v_offset: Array | None = None,
    wrench_measured: Array | None = None,
) -> TaskCommand:
    """``a* = a_ref + K_D ė + K_P e`` and ``w* = -h`` (if ``wrench_measured`` = h is given).

    ``v_offset`` (6, m/s and rad/s, world) is added to the reference twist (avoidance hook).
    """
    offset = None if v_offset is None else _array("v_offset", v_offset, (6,))
    accel = np.array(_tracking_accel(reference, arm, gains, offset))
    wrench = np.zeros(6) if wrench_measured is None else -_array("wrench", wrench_measured, (6,))
    return TaskCommand(accel=accel, wrench=wrench)


class CartesianMotionController:
    """:func:`tracking_command` followed by :func:`task_torque`, with fixed gains."""

    def __init__(self, gains: TrackingGains, config: InverseDynamicsConfig) -> None:
        self.gains = gains
        self.config = config

    def torque(
        self,
        reference: FrameState,
        arm: ArmState,
        *,
        v_offset: Array | None = None,
        qdot_ref: Array | None = None,
        wrench_measured: Array | None = None,
    ) -> Array:
        """Joint torques (n) that make the tool track ``reference`` (see module docstring)."""
        cmd = tracking_command(reference, arm, self.gains, v_offset, wrench_measured)
        return task_torque(arm, cmd, self.config, qdot_ref)

    def torque_unchecked(
        self, reference: FrameState, arm: ArmState, qdot_ref: Array | None, wrench_measured: Array
    ) -> Array:
        """:meth:`torque` without validating the arrays (all float, of the arm's shapes): the
        per-tick path of a caller that checks the torque it gets (non-finite in, non-finite
        out)."""
        accel = _tracking_accel(reference, arm, self.gains, None)
        b = np.array([a - j for a, j in zip(accel, arm.jdot_qdot.tolist(), strict=True)])
        ref = qdot_ref if self.config.null_damping > 0.0 else None
        qdd = _joint_acceleration(arm, b, self.config, ref)
        out: Array = arm.B @ qdd + arm.n - arm.J.T @ wrench_measured  # w* = -h
        return out
