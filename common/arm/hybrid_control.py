"""Hybrid force/motion control on an estimated surface (paper B, Section 5.1, eqs. 19-20).

The surface frame "s" comes from the EKF's object estimate (:func:`surface_rotation`); its
``z_s`` axis is the surface's *outward* normal. The selection matrices (:func:`selection_matrices`)
are the surface axes in world components, split into force-controlled columns ``S_f`` (default:
the normal, a frictionless point contact) and motion-controlled columns ``S_v`` (the rest:
sliding along the surface and all rotations); ``S_fᵀ S_v = 0``. On them:

* motion, eq. 19 on the constrained coordinates ``r = S_vᵀ (pose)``:
  ``a_r = S_vᵀ a_d + K_Dr S_vᵀ (V_d - V_t) + K_Pr S_vᵀ e`` with ``e`` the pose error of
  :func:`zenoh_teleop.common.arm.motion_control.pose_error`;
* force, eq. 20 (PI on the contact force ``λ``):
  ``h_λ = λ_d + K_Pλ (λ_d - λ) + K_Iλ ∫ (λ_d - λ) dt``, output clamped to ``force_limit_N`` with
  conditional integration and the integral term clamped to ``integral_limit_N`` (anti-windup);
* active damping ``a_f = -K_Vλ S_fᵀ V_t`` of the motion along the force directions: the paper's
  law assumes a rigid surface; against a compliant one (46000 N/m) the undamped contact
  oscillation would otherwise be driven unstable by the integral action. With the inner loop
  exact, the normal dynamics are ``Λ ẍ + Λ K_Vλ ẋ + λ = h_λ``, ``λ = K_e x``, stable for
  ``K_Vλ (1 + K_Pλ) > K_Iλ``.

The output is a :class:`common.arm.motion_control.TaskCommand`: ``accel = S_v a_r + S_f a_f`` and
the
actuator wrench ``-S_f h_λ``, which :func:`common.arm.motion_control.task_torque` turns into
``τ = B J⁺(accel - J̇q̇) + n + Jᵀ wrench`` (the paper's ``τ = B α + n + J_φᵀ S_f h_λ`` with our
sign). Sign: ``λ = S_fᵀ h`` with ``h`` the wrench the environment exerts on the tool, so
``λ > 0`` while pressing on the surface, and ``λ_d`` is the desired pressing force (N).
The object is assumed static (``Ṡ_v ṙ`` dropped), as in the paper's analysis.

Units SI; world frame "0"; pure numpy; the PI integral is the only state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zenoh_teleop.common.arm.motion_control import (
    ArmState,
    InverseDynamicsConfig,
    Mask6,
    TaskCommand,
    Vec6,
    pose_error,
    task_torque,
)
from zenoh_teleop.common.arm.trajectory import FrameState, all_finite
from zenoh_teleop.common.math.checks import is_finite_real
from zenoh_teleop.common.math.geometry import Array


class HybridControlError(ValueError):
    """A hybrid-control gain, frame or input is out of its allowed range."""


def surface_rotation(
    R_wo: Array, outward_normal_o: Array | tuple[float, float, float] = (0.0, 0.0, -1.0)
) -> Array:
    """``R_ws`` of a surface frame with ``z_s`` = the outward normal, from the object rotation.

    ``outward_normal_o`` is the normal in object coordinates (paper B moves along ``+z_o`` into
    the surface, hence the default ``-z_o``). ``x_s`` is the object's ``x`` (or ``y`` if that is
    along the normal) projected on the surface.
    """
    R = np.asarray(R_wo, dtype=float)
    n_o = np.asarray(outward_normal_o, dtype=float)
    norm = float(np.linalg.norm(n_o))
    if R.shape != (3, 3) or not all_finite(R) or n_o.shape != (3,) or not norm > 0.0:
        raise HybridControlError(
            f"R_wo of shape {R.shape}, outward_normal_o={outward_normal_o!r}: "
            "need a finite 3x3 rotation and a non-zero 3-vector"
        )
    z = R @ (n_o / norm)
    x = np.zeros(3)
    for k in (0, 1):
        x = R[:, k] - float(R[:, k] @ z) * z
        if float(np.linalg.norm(x)) > 1e-3:
            break
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def selection_matrices(R_ws: Array, force_axes: Mask6) -> tuple[Array, Array]:
    """``(S_f, S_v)``: surface axes ``[linear x y z; angular x y z]`` in world twist components.

    ``force_axes`` marks the force-controlled surface axes; ``S_f`` is 6 x m_f, ``S_v`` 6 x (6 -
    m_f), both with orthonormal columns.
    """
    R = np.asarray(R_ws, dtype=float)
    frame = np.zeros((6, 6))
    frame[:3, :3] = R
    frame[3:, 3:] = R
    mask = np.array(force_axes, dtype=bool)
    return frame[:, mask], frame[:, ~mask]


def _check_vec6(name: str, value: object) -> None:
    if not (
        isinstance(value, tuple)
        and len(value) == 6
        and all(is_finite_real(x) and x > 0.0 for x in value)
    ):
        raise HybridControlError(f"{name}={value!r}: must be 6 finite numbers > 0")


@dataclass(frozen=True)
class HybridGains:
    """Gains of the hybrid law (module docstring), SI units.

    ``K_P_motion`` (1/s²), ``K_D_motion`` (1/s): per surface axis ``[x y z; rx ry rz]``, only
    the motion-controlled ones are used. ``K_P_force`` (dimensionless, >= 0), ``K_I_force``
    (1/s, >= 0), ``K_V_force`` (1/s, > 0, active damping along the force axes).
    ``force_limit_N`` (> 0) bounds each ``h_λ``; ``integral_limit_N`` (> 0) bounds each
    ``K_Iλ ∫``. ``force_axes``: force-controlled surface axes (default: the normal).
    """

    K_P_motion: Vec6 = (2500.0, 2500.0, 2500.0, 2500.0, 2500.0, 2500.0)
    K_D_motion: Vec6 = (100.0, 100.0, 100.0, 100.0, 100.0, 100.0)
    K_P_force: float = 0.2
    K_I_force: float = 20.0
    K_V_force: float = 150.0
    force_limit_N: float = 120.0
    integral_limit_N: float = 60.0
    force_axes: Mask6 = (False, False, True, False, False, False)

    def __post_init__(self) -> None:
        _check_vec6("K_P_motion", self.K_P_motion)
        _check_vec6("K_D_motion", self.K_D_motion)
        for name in ("K_P_force", "K_I_force"):
            value = getattr(self, name)
            if not is_finite_real(value) or value < 0.0:
                raise HybridControlError(f"{name}={value!r}: must be a finite number >= 0")
        for name in ("K_V_force", "force_limit_N", "integral_limit_N"):
            value = getattr(self, name)
            if not is_finite_real(value) or not value > 0.0:
                raise HybridControlError(f"{name}={value!r}: must be a finite number > 0")
        axes = self.force_axes
        if not (
            isinstance(axes, tuple)
            and len(axes) == 6
            and all(isinstance(a, bool) for a in axes)
            and any(axes)
            and not all(axes)
        ):
            raise HybridControlError(
                f"force_axes={axes!r}: must be 6 booleans with 1 to 5 of them True"
            )


class ForcePI:
    """Eq. 20: ``h_λ = λ_d + K_P (λ_d - λ) + K_I ∫(λ_d - λ)`` per force coordinate, anti-windup.

    The output is clamped to ``±force_limit_N``; the integral does not grow while the output
    is saturated in the direction the error pushes, and ``K_I ∫`` is clamped to
    ``±integral_limit_N``. ``integral`` (N·s) is the state.
    """

    def __init__(self, gains: HybridGains) -> None:
        self.gains = gains
        self.integral = np.zeros(int(sum(gains.force_axes)))

    def reset(self) -> None:
        """Empty the integrator (e.g. when contact is (re)established)."""
        self.integral = np.zeros_like(self.integral)

    def _output(self, lambda_d: Array, error: Array, integral: Array) -> Array:
        g = self.gains
        return lambda_d + g.K_P_force * error + g.K_I_force * integral

    def update(self, dt_s: float, lambda_d: Array, lambda_measured: Array) -> Array:
        """Advance by ``dt_s`` (s); the force command ``h_λ`` (N) for desired/measured ``λ``."""
        if not is_finite_real(dt_s) or not dt_s > 0.0:
            raise HybridControlError(f"dt_s={dt_s!r}: must be a finite number > 0")
        g = self.gains
        error = lambda_d - lambda_measured
        candidate = self.integral + error * dt_s
        if g.K_I_force > 0.0:
            bound = g.integral_limit_N / g.K_I_force
            candidate = np.clip(candidate, -bound, bound)
        raw = self._output(lambda_d, error, candidate)
        saturated = np.abs(raw) > g.force_limit_N
        winding = saturated & (np.sign(raw) == np.sign(error))
        self.integral = np.where(winding, self.integral, candidate)
        out: Array = np.clip(
            self._output(lambda_d, error, self.integral), -g.force_limit_N, g.force_limit_N
        )
        return out


class HybridForceMotionController:
    """Eqs. 19-20 on a surface frame, as a :class:`TaskCommand` (see module docstring)."""

    def __init__(self, gains: HybridGains, config: InverseDynamicsConfig) -> None:
        self.gains = gains
        self.config = config
        self.force_pi = ForcePI(gains)
        mask = np.array(gains.force_axes, dtype=bool)
        self._K_P = np.array(gains.K_P_motion)[~mask]
        self._K_D = np.array(gains.K_D_motion)[~mask]

    def reset(self) -> None:
        """Empty the force integrator."""
        self.force_pi.reset()

    def command(
        self,
        dt_s: float,
        R_ws: Array,
        reference: FrameState,
        arm: ArmState,
        wrench: Array,
        lambda_d: Array | float,
    ) -> TaskCommand:
        """Advance the force PI by ``dt_s`` (s) and return the operational-space command.

        ``R_ws``: surface frame (``z_s`` outward normal); ``reference``: planned tool frame (only
        its motion-controlled components are used); ``wrench``: ``[f; μ]`` the environment
        exerts on the tool (world, tool point); ``lambda_d``: desired force(s) along the
        force axes (N, > 0 presses).
        """
        R = np.asarray(R_ws, dtype=float)
        if R.shape != (3, 3) or not float(((R.T @ R - np.eye(3)) ** 2).sum()) < 1e-10:
            raise HybridControlError(f"R_ws of shape {R.shape}: must be a 3x3 rotation matrix")
        h = np.asarray(wrench, dtype=float)
        if h.shape != (6,) or not all_finite(h):
            raise HybridControlError(f"wrench of shape {h.shape}: must be 6 finite numbers")
        S_f, S_v = selection_matrices(R, self.gains.force_axes)
        lam_d = np.broadcast_to(np.asarray(lambda_d, dtype=float), (S_f.shape[1],))
        if not all_finite(lam_d):
            raise HybridControlError(f"lambda_d={lambda_d!r}: must be finite")

        twist_t = arm.tool_twist()
        e_r = S_v.T @ pose_error(reference, arm.p_t, arm.q_t)
        e_r_dot = S_v.T @ (reference.twist() - twist_t)
        a_r = S_v.T @ reference.twist_rate() + self._K_D * e_r_dot + self._K_P * e_r
        a_f = -self.gains.K_V_force * (S_f.T @ twist_t)

        h_lambda = self.force_pi.update(dt_s, lam_d, S_f.T @ h)
        return TaskCommand(accel=S_v @ a_r + S_f @ a_f, wrench=-(S_f @ h_lambda))

    def torque(
        self,
        dt_s: float,
        R_ws: Array,
        reference: FrameState,
        arm: ArmState,
        wrench: Array,
        lambda_d: Array | float,
    ) -> Array:
        """:meth:`command` through :func:`common.arm.motion_control.task_torque` (joint torques)."""
        cmd = self.command(dt_s, R_ws, reference, arm, wrench, lambda_d)
        return task_torque(arm, cmd, self.config)
