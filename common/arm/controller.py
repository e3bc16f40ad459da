"""Per-tick controller of paper B's slave arm: estimation, interaction control and avoidance.

One :meth:`ArmController.step` per control period (1 kHz) composes the pure pieces:

1. **Contact wrench** ``h`` (the wrench the environment exerts on the tool, world axes, about
   the tool tip): the wrist F/T sample minus the tool's weight
   (:func:`common.arm.ft_sensor.compensate_tool_weight`), moved from the sensor origin to the tip.
   Contact is declared when ``|f| > contact_threshold_n`` and left when it drops below half of
   it (hysteresis: the noise cannot chatter the flag).
2. **Object pose** at the camera rate (a frame is due every ``1/camera_hz`` s of ``t_s``): the
   EKF of :mod:`common.arm.pose_ekf` predicts over the time since its last update and fuses the
   landmark pixels of the world's camera, seen through the camera calibration the controller
   is told; with ``estimator="fused"`` and in contact also the contact normal ``h/|h|`` and the
   tip position from the kinematics, unless the measured normal is further than
   ``contact_gate_rad`` from the predicted one (an outlier gate). The tip of a compliant
   surface sinks into it by ``|f|/K_e``; with ``contact_stiffness_npm`` set, the tip is moved
   back by that much along the normal before it enters the filter (without it the filter
   estimates the *pressed* surface, which makes the impedance behave as against a rigid one:
   steady force ``K_p`` x depth).
   ``estimator="fixed"`` keeps ``g_wo_initial`` (a known object; the nominal runs).
   The plan is mapped through a first-order smoothing of the estimate (time constant
   ``plan_smoothing_s``) so the 26 Hz updates do not step the reference.
3. **Reference**: an :class:`~common.arm.trajectory.ObjectFramePlan` sampled at ``t_s`` through the
   (smoothed) estimate, or, for teleoperation, a :class:`~common.arm.trajectory.FrameState` given in
   the object frame that the caller updates. Plus the avoidance offset (below).
4. **Law**: ``"impedance"``: the compliant frame of :class:`~common.arm.impedance.ImpedanceFilter`
   under ``h + wrench_extra`` tracked by the operational-space loop of
   :mod:`common.arm.motion_control` with the measured ``h`` compensated (so the loop's own stiffness
   does not add in series). ``h`` enters both at every tick, in contact or not: its free-space
   content (sensor noise, the tool's inertial wrench) is small, and gating it on the contact
   flag would step the torque at the first touch. With ``K_p = 0`` and the bilateral coupling
   force as ``wrench_extra`` the compliant frame is an admittance the coupling drives: at rest
   in contact ``h = -wrench_extra``. ``"hybrid"``: the same impedance path in free space; in
   contact the hybrid force/motion law (eqs. 19-20, :mod:`common.arm.hybrid_control`) on the
   estimated surface with the commanded normal force ``normal_force_n``, blended in (and out)
   linearly over ``hybrid_blend_s``, so the torque is continuous across the switch.
5. **Skeleton avoidance** (:mod:`zenoh_teleop.common.arm.skeleton`): for every robot capsule
   (``world.link_capsules()``, the tool last) its closest human capsule and the repulsive
   velocity ``v_i = K (d_ref - d_i) n_i`` of its closest point. These are mapped to one joint
   velocity ``q̇_rep = Σ_i J_iᵀ (J_i J_iᵀ + λ² I)⁻¹ v_i`` (per-link inverse kinematics,
   :func:`~common.arm.skeleton.joint_velocity_for_repulsion`, ``J_i`` the point Jacobian of the
   capsule's link). The robot follows ``q̇_rep`` in two parts: the tool-tip velocity it implies,
   ``u = J_v q̇_rep``, deforms the reference path through an offset ``x`` (world, m) with

       ẋ = u - k_ret (1 - a) x,     a = clip((d_ref - d_min) / d_blend, 0, 1),

   and the rest of ``q̇_rep`` enters as the null-space velocity reference of the motion loop.
   Inside the protective sphere deeper than ``d_blend`` (``a = 1``) the offset only grows
   with the repulsion; outside it (``a = 0``) it returns to the plan exponentially at
   ``k_ret`` (1/s). ``u`` and ``q̇_rep`` are scaled together to at most
   ``avoidance_max_speed_m_s``. Every term is continuous in the distances (``v_i = 0`` at
   ``d_ref``), so no torque jumps when a link enters or leaves ``d_ref``. A 6-D task on a
   7-joint arm leaves a 1-D null space (the elbow's self-motion): the wrist and tool can only
   be moved away through the offset, which is why all links' repulsion feeds ``u``.

Frames: world "w" = the arm's world (PyBullet's, z up); object "o" with its outward surface
normal ``surface_normal_o``; tool tip "t"; camera "c" (OpenCV axes). Units SI (m, s, rad, N,
N·m; timings in µs). Orientations are scalar-first unit quaternions.

Cost: the step runs at 1 kHz next to the physics in one Python process, so its 3- and 4-vector
algebra is done on floats (a numpy call costs more than the arithmetic at that size), the
world's readings are not re-validated (a non-finite one surfaces as a non-finite torque, then
reported by :class:`~common.arm.motion_control.ArmState`'s validation), and the filter's work
for a frame is spread over four ticks (:meth:`ObjectEstimate.work_ahead`: prediction two ticks
before, linearisation the tick before, the update at the frame, its covariance the tick after),
so no tick carries the whole filter.

Pure: numpy (and SciPy's LAPACK through the filter and the motion loop); no simulator, no clock
(the step timer is injectable).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from zenoh_teleop.common.arm.ft_sensor import STANDARD_GRAVITY_W, ToolLoad, compensate_tool_weight
from zenoh_teleop.common.arm.hybrid_control import (
    HybridForceMotionController,
    HybridGains,
    surface_rotation,
)
from zenoh_teleop.common.arm.impedance import ImpedanceFilter, ImpedanceGains
from zenoh_teleop.common.arm.motion_control import (
    ArmState,
    CartesianMotionController,
    InverseDynamicsConfig,
    TrackingGains,
    task_torque,
)
from zenoh_teleop.common.arm.pose_ekf import (
    ContactMeasurement,
    ObjectPoseEkf,
    PoseEkfSpec,
    pose_from_state,
    state_from_pose,
)
from zenoh_teleop.common.arm.skeleton import (
    AvoidanceSpec,
    Capsule,
    closest_proximities,
    joint_velocity_for_repulsion,
    repulsive_velocity,
)
from zenoh_teleop.common.arm.trajectory import (
    FrameFloats,
    FrameState,
    ObjectFramePlan,
    all_finite,
    unchecked_instance,
    unit,
)
from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.checks import in_range, is_finite_real, range_text
from zenoh_teleop.common.math.geometry import Array, as_vec3, cross
from zenoh_teleop.common.math.quaternion import (
    Quat,
    Rows3x3,
    Vec3,
    quat_from_matrix,
    quat_multiply_tuple,
    quat_rotation_tuple,
    unit_tuple,
)
from zenoh_teleop.common.vision.camera import PinholeCamera

Estimator = Literal["vision", "fused", "fixed"]
_ZERO3 = (0.0, 0.0, 0.0)
Law = Literal["impedance", "hybrid"]
ESTIMATORS: tuple[str, ...] = ("vision", "fused", "fixed")
LAWS: tuple[str, ...] = ("impedance", "hybrid")


class ArmControllerSpecError(ConfigError):
    """An :class:`ArmControllerSpec` or :class:`ArmSensingInfo` field is out of range."""


class ArmControllerError(ValueError):
    """Invalid arguments to :class:`ArmController` (shapes, reference type): a caller bug."""


def _check_number(name: str, value: object, lo: float, hi: float, lo_open: bool = False) -> None:
    if not (is_finite_real(value) and in_range(float(value), lo, hi, lo_open)):
        raise ArmControllerSpecError(
            f"{name}={value!r}: must be a number in {range_text(lo, hi, lo_open)}"
        )


def _check_type(name: str, value: object, kind: type) -> None:
    if not isinstance(value, kind):
        raise ArmControllerSpecError(f"{name}={value!r}: must be a {kind.__name__}")


@dataclass(frozen=True)
class ArmControllerSpec:
    """Rates, gains and modes of :class:`ArmController` (see the module docstring).

    ``control_hz`` (Hz, [100, 20000]) fixes the step ``dt``; ``camera_hz`` (Hz, (0,
    control_hz]) the EKF rate. ``estimator``: ``"vision" | "fused" | "fixed"``. ``law``:
    ``"impedance" | "hybrid"``. ``contact_threshold_n`` (N, (0, 1000]). ``contact_stiffness_npm``
    (N/m, [100, 1e8] or None = rigid): the surface stiffness the fused filter assumes;
    ``contact_gate_rad`` (rad, (0, π]): a contact measurement whose normal is further than this
    from the predicted one is not fused (impacts, friction, a start-up reading).
    ``plan_smoothing_s`` (s, [0, 10]; 0 = none). ``normal_force_n`` (N, [0, 1000]): the hybrid
    law's pressing force; ``hybrid_blend_s`` (s, (0, 10]). ``avoidance`` (None = off),
    ``avoidance_return_per_s`` (1/s, [0, 100]), ``avoidance_blend_m`` (m, (0, 1]),
    ``avoidance_max_speed_m_s`` (m/s, (0, 10]).
    """

    control_hz: float = 1000.0
    camera_hz: float = 26.0
    impedance: ImpedanceGains = field(default_factory=ImpedanceGains)
    tracking: TrackingGains = field(default_factory=TrackingGains)
    inverse_dynamics: InverseDynamicsConfig = field(
        default_factory=lambda: InverseDynamicsConfig(null_damping=10.0)
    )
    estimator: Estimator = "vision"
    ekf: PoseEkfSpec = field(default_factory=PoseEkfSpec)
    contact_threshold_n: float = 2.0
    contact_stiffness_npm: float | None = None
    contact_gate_rad: float = 0.5
    plan_smoothing_s: float = 0.2
    law: Law = "impedance"
    hybrid: HybridGains = field(default_factory=HybridGains)
    normal_force_n: float = 40.0
    hybrid_blend_s: float = 0.2
    avoidance: AvoidanceSpec | None = None
    avoidance_return_per_s: float = 1.0
    avoidance_blend_m: float = 0.02
    avoidance_max_speed_m_s: float = 0.25

    def __post_init__(self) -> None:
        _check_number("control_hz", self.control_hz, 100.0, 20000.0)
        _check_number("camera_hz", self.camera_hz, 0.0, float(self.control_hz), lo_open=True)
        _check_type("impedance", self.impedance, ImpedanceGains)
        _check_type("tracking", self.tracking, TrackingGains)
        _check_type("inverse_dynamics", self.inverse_dynamics, InverseDynamicsConfig)
        _check_type("ekf", self.ekf, PoseEkfSpec)
        _check_type("hybrid", self.hybrid, HybridGains)
        if self.estimator not in ESTIMATORS:
            raise ArmControllerSpecError(
                f"estimator={self.estimator!r}: must be one of {', '.join(ESTIMATORS)}"
            )
        if self.law not in LAWS:
            raise ArmControllerSpecError(f"law={self.law!r}: must be one of {', '.join(LAWS)}")
        _check_number("contact_threshold_n", self.contact_threshold_n, 0.0, 1000.0, lo_open=True)
        if self.contact_stiffness_npm is not None:
            _check_number("contact_stiffness_npm", self.contact_stiffness_npm, 100.0, 1e8)
        _check_number("contact_gate_rad", self.contact_gate_rad, 0.0, math.pi, lo_open=True)
        _check_number("plan_smoothing_s", self.plan_smoothing_s, 0.0, 10.0)
        _check_number("normal_force_n", self.normal_force_n, 0.0, 1000.0)
        _check_number("hybrid_blend_s", self.hybrid_blend_s, 0.0, 10.0, lo_open=True)
        if self.avoidance is not None:
            _check_type("avoidance", self.avoidance, AvoidanceSpec)
        _check_number("avoidance_return_per_s", self.avoidance_return_per_s, 0.0, 100.0)
        _check_number("avoidance_blend_m", self.avoidance_blend_m, 0.0, 1.0, lo_open=True)
        _check_number(
            "avoidance_max_speed_m_s", self.avoidance_max_speed_m_s, 0.0, 10.0, lo_open=True
        )

    @property
    def dt_s(self) -> float:
        """Control period (s)."""
        return 1.0 / self.control_hz


class ArmSensing(Protocol):
    """What the controller reads from an arm world (:class:`common.sim.arm.ArmWorld` has it).

    State reads refer to the last completed physics step; shapes and frames as in
    :mod:`zenoh_teleop.common.sim.arm`.
    """

    def joint_positions(self) -> Array: ...
    def joint_velocities(self) -> Array: ...
    def mass_matrix(self) -> Array: ...
    def tool_jacobian(self) -> Array: ...
    def jdot_qdot(self) -> Array: ...
    def bias_torques(self) -> Array: ...
    def tool_pose(self) -> Array: ...
    def tool_quaternion(self) -> Array: ...
    def tool_twist(self) -> Array: ...
    def ft_raw(self) -> Array: ...
    def sensor_pose(self) -> Array: ...
    def landmark_features(self, rng: np.random.Generator) -> tuple[Array, NDArray[np.intp]]: ...
    def link_capsules(self) -> list[tuple[Array, Array, float]]: ...
    def capsule_links(self) -> tuple[int, ...]: ...
    def point_jacobian(self, link_index: int, point_w: Sequence[float] | Array) -> Array: ...
    def camera_pose_told(self) -> Array: ...

    @property
    def camera_told(self) -> PinholeCamera: ...
    @property
    def landmarks_o(self) -> Array: ...
    @property
    def tool_load(self) -> ToolLoad: ...
    @property
    def gravity_w(self) -> Array: ...
    @property
    def joint_damping_nms(self) -> float: ...


@dataclass(frozen=True, eq=False)
class ArmSensingInfo:
    """The static knowledge the controller is given about its world.

    ``camera`` and ``g_wc``: the *told* camera intrinsics and pose; ``landmarks_o`` (n, 3) m;
    ``tool_load`` for weight compensation; ``gravity_w`` (3,) m/s²; ``joint_damping_nms``
    (N·m·s/rad) compensated as part of ``n(q, q̇)``; ``surface_normal_o`` the contacted plane's
    outward unit normal in the object frame (through the object origin).
    """

    camera: PinholeCamera
    g_wc: Array
    landmarks_o: Array
    tool_load: ToolLoad
    gravity_w: Array = field(default_factory=lambda: np.array(STANDARD_GRAVITY_W))
    joint_damping_nms: float = 0.0
    surface_normal_o: Array = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    def __post_init__(self) -> None:
        _check_type("camera", self.camera, PinholeCamera)
        _check_type("tool_load", self.tool_load, ToolLoad)
        g = np.array(self.g_wc, dtype=float)
        if g.shape != (4, 4) or not np.all(np.isfinite(g)):
            raise ArmControllerSpecError(f"g_wc of shape {g.shape}: must be a finite 4x4 pose")
        lm = np.array(self.landmarks_o, dtype=float)
        if lm.ndim != 2 or lm.shape[1] != 3 or lm.shape[0] < 1 or not np.all(np.isfinite(lm)):
            raise ArmControllerSpecError(f"landmarks_o of shape {lm.shape}: must be finite (n, 3)")
        grav = np.array(self.gravity_w, dtype=float).reshape(-1)
        if grav.shape != (3,) or not np.all(np.isfinite(grav)):
            raise ArmControllerSpecError(f"gravity_w={self.gravity_w!r}: must be 3 finite numbers")
        _check_number("joint_damping_nms", self.joint_damping_nms, 0.0, 100.0)
        n = np.array(self.surface_normal_o, dtype=float).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or not float(np.linalg.norm(n)) > 1e-9:
            raise ArmControllerSpecError(
                f"surface_normal_o={self.surface_normal_o!r}: must be a finite non-zero 3-vector"
            )
        object.__setattr__(self, "g_wc", g)
        object.__setattr__(self, "landmarks_o", lm)
        object.__setattr__(self, "gravity_w", grav)
        object.__setattr__(self, "joint_damping_nms", float(self.joint_damping_nms))
        object.__setattr__(self, "surface_normal_o", n / np.linalg.norm(n))

    @classmethod
    def from_sensing(
        cls, world: ArmSensing, surface_normal_o: Sequence[float] = (0, 0, 1)
    ) -> ArmSensingInfo:
        """What ``world`` tells: its told camera and pose, landmarks, tool load, gravity and
        joint damping."""
        return cls(
            camera=world.camera_told,
            g_wc=world.camera_pose_told(),
            landmarks_o=world.landmarks_o,
            tool_load=world.tool_load,
            gravity_w=world.gravity_w,
            joint_damping_nms=world.joint_damping_nms,
            surface_normal_o=np.asarray(surface_normal_o, dtype=float),
        )


# ------------------------------------------------------------------------ pure helpers


def contact_wrench_world(
    ft_raw: Array, g_ws: Array, g_wt: Array, load: ToolLoad, gravity_w: Array
) -> Array:
    """Weight-compensated contact wrench ``h = [f; μ]`` (6,): exerted by the environment on the
    tool, world axes, moment about the tool tip ``g_wt``'s origin (N, N·m)."""
    R_ws = g_ws[:3, :3]
    h_s = compensate_tool_weight(ft_raw, R_ws, load, gravity_w)
    f = R_ws @ h_s[:3]
    mu_sensor = R_ws @ h_s[3:]
    # about the tip: μ_t = μ_s + (p_s - p_t) × f
    mu_tip = mu_sensor + cross(g_ws[:3, 3] - g_wt[:3, 3], f)
    return np.concatenate([f, mu_tip])


class ContactWrench:
    """:func:`contact_wrench_world` for one tool load and gravity, on floats and without the
    input validation (the controller's per-tick path; its inputs come from the world)."""

    def __init__(self, load: ToolLoad, gravity_w: Array) -> None:
        m = load.mass_kg
        gx, gy, gz = (float(v) for v in gravity_w)
        self._weight_w = (m * gx, m * gy, m * gz)  # the tool's weight m g, world (N)
        cx, cy, cz = (float(v) for v in load.com_s_m)
        self._com_s = (cx, cy, cz)

    def __call__(self, ft_raw: Array, g_ws: Array, g_wt: Array) -> Array:
        """``h`` (6,) of the raw sample ``ft_raw`` at the sensor pose ``g_ws``, tip ``g_wt``."""
        (r00, r01, r02, psx), (r10, r11, r12, psy), (r20, r21, r22, psz), _ = g_ws.tolist()
        ptx, pty, ptz = g_wt[:3, 3].tolist()
        gx, gy, gz = self._weight_w
        cx, cy, cz = self._com_s
        # the weight as a sensor reading: f_g = R_wsᵀ m g, moment c × f_g
        f0 = r00 * gx + r10 * gy + r20 * gz
        f1 = r01 * gx + r11 * gy + r21 * gz
        f2 = r02 * gx + r12 * gy + r22 * gz
        w0, w1, w2, w3, w4, w5 = ft_raw.tolist()
        h0, h1, h2 = w0 - f0, w1 - f1, w2 - f2
        h3, h4, h5 = w3 - (cy * f2 - cz * f1), w4 - (cz * f0 - cx * f2), w5 - (cx * f1 - cy * f0)
        fx = r00 * h0 + r01 * h1 + r02 * h2
        fy = r10 * h0 + r11 * h1 + r12 * h2
        fz = r20 * h0 + r21 * h1 + r22 * h2
        dx, dy, dz = psx - ptx, psy - pty, psz - ptz
        return np.array(
            [
                fx, fy, fz,
                (r00 * h3 + r01 * h4 + r02 * h5) + (dy * fz - dz * fy),
                (r10 * h3 + r11 * h4 + r12 * h5) + (dz * fx - dx * fz),
                (r20 * h3 + r21 * h4 + r22 * h5) + (dx * fy - dy * fx),
            ]
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class PlanFrame:
    """The smoothed object estimate a plan is mapped through, on floats: rotation ``R_wo``
    (rows), origin ``o`` (m, world) and unit quaternion ``q_wo``; :attr:`g` is its 4x4 pose."""

    R: Rows3x3
    o: Vec3
    q: Quat

    @classmethod
    def of_pose(cls, g: Array, q: Array) -> PlanFrame:
        """From a pose (4x4) and its rotation's quaternion."""
        (r00, r01, r02, ox), (r10, r11, r12, oy), (r20, r21, r22, oz), _ = g.tolist()
        qw, qx, qy, qz = q.tolist()
        return cls((r00, r01, r02, r10, r11, r12, r20, r21, r22), (ox, oy, oz), (qw, qx, qy, qz))

    @functools.cached_property
    def g(self) -> Array:
        """``g_wo`` (4x4, read-only)."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self.R
        ox, oy, oz = self.o
        g = np.array(
            [[r00, r01, r02, ox], [r10, r11, r12, oy], [r20, r21, r22, oz], [0.0, 0.0, 0.0, 1.0]]
        )
        g.setflags(write=False)
        return g


def _rotate(R: Rows3x3, v: Vec3) -> Vec3:
    """``R v`` on floats (``R`` row-major)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    x, y, z = v
    return r00 * x + r01 * y + r02 * z, r10 * x + r11 * y + r12 * z, r20 * x + r21 * y + r22 * z


def frame_to_world(state_o: FrameState, frame: PlanFrame) -> FrameState:
    """A frame given in the (static) object frame, expressed in the world through ``frame``."""
    f, R = state_o.floats, frame.R
    px, py, pz = _rotate(R, f.p)
    ox, oy, oz = frame.o
    return FrameState.of_floats(
        FrameFloats(
            (px + ox, py + oy, pz + oz),
            unit_tuple(quat_multiply_tuple(frame.q, f.q)),
            _rotate(R, f.v),
            _rotate(R, f.omega),
            _rotate(R, f.a),
            _rotate(R, f.alpha),
        )
    )


def plan_sample_to_world(plan: ObjectFramePlan, t_s: float, frame: PlanFrame) -> FrameState:
    """``plan.sample(t_s, g_wo)`` with ``g_wo`` = ``frame`` (no matrix logarithm)."""
    p, v, a = (as_vec3(x) for x in plan.path.sample(t_s))
    R = frame.R
    px, py, pz = _rotate(R, p)
    ox, oy, oz = frame.o
    return FrameState.of_floats(
        FrameFloats(
            (px + ox, py + oy, pz + oz),
            unit_tuple(quat_multiply_tuple(frame.q, plan.q_ot.tolist())),
            _rotate(R, v),
            _ZERO3,
            _rotate(R, a),
            _ZERO3,
        )
    )


def object_to_world(state_o: FrameState, g_wo: Array, q_wo: Array | None = None) -> FrameState:
    """A frame given in the (static) object frame, expressed in the world through ``g_wo``
    (``q_wo``: its rotation's quaternion, if the caller has it)."""
    q = quat_from_matrix(g_wo[:3, :3]) if q_wo is None else q_wo
    return frame_to_world(state_o, PlanFrame.of_pose(g_wo, q))


def plan_to_world(plan: ObjectFramePlan, t_s: float, g_wo: Array, q_wo: Array) -> FrameState:
    """``plan.sample(t_s, g_wo)`` for a caller that has ``q_wo`` (no matrix logarithm)."""
    return plan_sample_to_world(plan, t_s, PlanFrame.of_pose(g_wo, q_wo))


class ContactDetector:
    """``|f| > threshold`` enters contact, ``|f| < threshold/2`` leaves it (hysteresis)."""

    def __init__(self, threshold_n: float) -> None:
        self.threshold_n = float(threshold_n)
        self.in_contact = False

    def update(self, force_w: Array | Sequence[float]) -> bool:
        """New flag for the force (3,) N on the tool."""
        fx, fy, fz = force_w[0], force_w[1], force_w[2]
        norm = math.sqrt(float(fx * fx + fy * fy + fz * fz))
        if self.in_contact:
            self.in_contact = norm >= 0.5 * self.threshold_n
        else:
            self.in_contact = norm > self.threshold_n
        return self.in_contact


class ObjectEstimate:
    """The EKF (or a fixed pose) run at the camera rate, and its smoothed copy for planning."""

    def __init__(
        self,
        spec: ArmControllerSpec,
        info: ArmSensingInfo,
        g_wo_initial: Array,
        rng: np.random.Generator,
    ) -> None:
        g = np.array(g_wo_initial, dtype=float)
        if g.shape != (4, 4) or not np.all(np.isfinite(g)):
            raise ArmControllerError(f"g_wo_initial of shape {g.shape}: must be a finite 4x4 pose")
        self.spec = spec
        self.info = info
        self._rng = rng
        self.ekf: ObjectPoseEkf | None = None
        if spec.estimator != "fixed":
            self.ekf = ObjectPoseEkf(
                spec.ekf, info.landmarks_o, info.surface_normal_o, info.camera, info.g_wc,
                state_from_pose(g),
            )  # fmt: skip
        w0 = state_from_pose(g)
        self._g_wo = pose_from_state(w0)  # re-orthonormalised
        self._g_wo.setflags(write=False)  # handed out in every command
        self._q_wo = unit(w0[3:7])
        self._plan = PlanFrame.of_pose(self._g_wo, self._q_wo)
        self._settled = True  # the planning copy equals the estimate
        self._period = 1.0 / spec.camera_hz
        self._t_next = -math.inf
        self._t_last: float | None = None
        self.updates = 0

    @property
    def g_wo(self) -> Array:
        """Latest estimate ``g_wo`` (4x4)."""
        return self._g_wo

    @property
    def plan(self) -> PlanFrame:
        """Smoothed estimate the plan is mapped through."""
        return self._plan

    @property
    def g_plan(self) -> Array:
        """Smoothed estimate the plan is mapped through (4x4)."""
        return self._plan.g

    @property
    def q_plan(self) -> Array:
        """Unit quaternion of :attr:`g_plan`'s rotation."""
        return np.array(self._plan.q)

    def due(self, t_s: float) -> bool:
        """True when a camera frame is due at ``t_s``."""
        return self.ekf is not None and t_s >= self._t_next

    def prepare(self, t_s: float) -> bool:
        """Before the tick at ``t_s`` that fuses a frame: do its prediction now
        (:meth:`ObjectPoseEkf.prepare`, which leaves the filter as it is). True if it did."""
        if self.ekf is None or self._t_last is None or not t_s > self._t_last:
            return False
        self.ekf.prepare(t_s - self._t_last)
        return True

    def work_ahead(self, t_s: float, dt_s: float) -> bool:
        """At a tick ``t_s`` without a frame (ticks ``dt_s`` apart): the filter's work that can
        be done before or after a frame, one piece per tick. Two ticks before a frame its
        prediction, the tick before the linearisation at the predicted state
        (:meth:`ObjectPoseEkf.prepare_prediction`, :meth:`~ObjectPoseEkf.prepare_linearization`),
        the tick after it the update's covariance (:meth:`~ObjectPoseEkf.finish_update`); the
        filter is left as it is, so the results are those of doing it all at the frame. True
        if it did something."""
        ekf = self.ekf
        if ekf is None or self._t_last is None:
            return False
        if self.due(t_s + dt_s):
            if ekf.prepare_linearization():
                return True
            return self.prepare(t_s + dt_s)
        if self.due(t_s + 2.0 * dt_s) and t_s + 2.0 * dt_s > self._t_last:
            ekf.prepare_prediction(t_s + 2.0 * dt_s - self._t_last)
            return True
        return ekf.finish_update()

    def update(self, t_s: float, world: ArmSensing, contact: ContactMeasurement | None) -> None:
        """Predict to ``t_s`` and fuse the frame (and ``contact`` if given)."""
        assert self.ekf is not None
        if self._t_last is not None and t_s > self._t_last:
            self.ekf.predict(t_s - self._t_last)
        self._t_last = t_s
        # deadline-based: frames stay on the camera's grid whatever the control jitter
        self._t_next = t_s + self._period if self._t_next == -math.inf else self._t_next
        while self._t_next <= t_s:
            self._t_next += self._period
        pixels, ids = world.landmark_features(self._rng)
        self.ekf.update(pixels, ids, contact if self.spec.estimator == "fused" else None)
        ox, oy, oz, qw, qx, qy, qz = self.ekf.state[0:7].tolist()
        q = unit_tuple((qw, qx, qy, qz))
        # pose_from_state, on floats
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rotation_tuple(q)
        self._g_wo = np.array(
            [[r00, r01, r02, ox], [r10, r11, r12, oy], [r20, r21, r22, oz], [0.0, 0.0, 0.0, 1.0]]
        )
        self._g_wo.setflags(write=False)  # handed out in every command
        self._q_wo = np.array(q)
        self._settled = False
        self.updates += 1

    def smooth(self, dt_s: float) -> None:
        """Advance the planning copy one control period towards the estimate."""
        if self._settled:
            return
        tau = self.spec.plan_smoothing_s
        alpha = 1.0 if tau <= 0.0 else min(1.0, dt_s / tau)
        # on floats: this runs every tick between camera frames
        tw, tx, ty, tz = self._q_wo.tolist()
        qw, qx, qy, qz = self._plan.q
        if tw * qw + tx * qx + ty * qy + tz * qz < 0.0:
            tw, tx, ty, tz = -tw, -tx, -ty, -tz
        ox, oy, oz = self._g_wo[:3, 3].tolist()
        px, py, pz = self._plan.o
        px, py, pz = px + alpha * (ox - px), py + alpha * (oy - py), pz + alpha * (oz - pz)
        q = unit_tuple(
            (qw + alpha * (tw - qw), qx + alpha * (tx - qx), qy + alpha * (ty - qy),
             qz + alpha * (tz - qz))
        )  # fmt: skip
        # once within 1e-12 of the estimate (a fixed pose, or between rare updates) the copy
        # snaps to it and stops changing until the next update
        dp2 = (ox - px) ** 2 + (oy - py) ** 2 + (oz - pz) ** 2
        dq2 = (tw - q[0]) ** 2 + (tx - q[1]) ** 2 + (ty - q[2]) ** 2 + (tz - q[3]) ** 2
        if dp2 < 1e-24 and dq2 < 1e-24:
            px, py, pz, q = ox, oy, oz, (tw, tx, ty, tz)
            self._settled = True
        self._plan = PlanFrame(quat_rotation_tuple(q), (px, py, pz), q)


@dataclass(frozen=True, eq=False)
class AvoidanceInfo:
    """Skeleton avoidance at one tick: ``min_distance_m`` (robot-human surface distance, inf
    without a human), ``active`` (some point inside ``d_ref``), the path ``offset_m`` (3,) and
    its rate ``offset_rate_m_s`` (3,), world."""

    min_distance_m: float
    active: bool
    offset_m: Array
    offset_rate_m_s: Array


def _read_only_zeros() -> Array:
    z = np.zeros(3)
    z.setflags(write=False)
    return z


# no human and no offset to return from: the info of every such tick
_NO_AVOIDANCE = AvoidanceInfo(math.inf, False, _read_only_zeros(), _read_only_zeros())


class AvoidanceOffset:
    """The reference-path offset and null-space velocity of the module docstring (step 5)."""

    def __init__(self, spec: ArmControllerSpec, dof: int) -> None:
        self.spec = spec
        self.dof = dof
        self.offset = np.zeros(3)
        self.rate = np.zeros(3)
        self._moving = False

    def step(
        self, dt_s: float, world: ArmSensing, J_tool: Array, human: Sequence[Capsule]
    ) -> tuple[Array | None, AvoidanceInfo]:
        """Advance the offset by ``dt_s``; the joint-velocity reference (or None) and info."""
        if not human and not self._moving:
            # nothing to avoid and nothing to return from: offset and rate stay zero
            return None, _NO_AVOIDANCE
        av = self.spec.avoidance
        d_min = math.inf
        qdot_rep: Array | None = None
        u = np.zeros(3)
        active = False
        if human:  # distances are monitored even with avoidance off
            robot = [Capsule.of_reading(a, b, r) for a, b, r in world.link_capsules()]
            links = world.capsule_links()
            proximities = closest_proximities(robot, human)
            d_min = min(prox.distance_m for prox in proximities)
        if av is not None and human:
            jacobians: list[Array] = []
            velocities: list[Array] = []
            for prox in proximities:
                v = repulsive_velocity(prox, av.d_ref_m, av.gain_per_s)
                if v.any():
                    jacobians.append(
                        world.point_jacobian(links[prox.robot_index], prox.robot_point)
                    )
                    velocities.append(v)
            if velocities:
                active = True
                qdot_rep = joint_velocity_for_repulsion(
                    jacobians, velocities, av.damping_m, n_joints=self.dof
                )
                u = J_tool[:3] @ qdot_rep
                speed = math.sqrt(float(u @ u))
                limit = self.spec.avoidance_max_speed_m_s
                if speed > limit:  # one factor for both parts keeps them consistent
                    qdot_rep = qdot_rep * (limit / speed)
                    u = u * (limit / speed)
        if av is not None:
            a = min(1.0, max(0.0, (av.d_ref_m - d_min) / self.spec.avoidance_blend_m))
        else:
            a = 0.0
        self.rate = u - self.spec.avoidance_return_per_s * (1.0 - a) * self.offset
        self.offset = self.offset + dt_s * self.rate
        self._moving = bool(self.offset.any() or self.rate.any())
        info = AvoidanceInfo(d_min, active, self.offset.copy(), self.rate.copy())
        return qdot_rep, info

    @property
    def moving(self) -> bool:
        """True while the offset or its rate is non-zero (the plan is being deformed)."""
        return self._moving


# ------------------------------------------------------------------------ the controller


@dataclass(frozen=True, eq=False)
class ArmCommand:
    """Output of one :meth:`ArmController.step` (world frame, SI units).

    ``tau`` (7,) N·m to hold over the next physics step; ``planned`` the reference frame
    (avoidance offset included) and ``compliant`` the impedance's compliant frame; ``h_w`` the
    compensated contact wrench (env on tool, about the tip); ``in_contact``; ``g_wo`` the latest
    object estimate and ``plan`` its smoothed copy the plan used (:attr:`g_wo_plan` as 4x4);
    ``avoidance``; ``hybrid_weight`` (0 = impedance torque, 1 = hybrid); ``ekf_updated``;
    ``step_us`` (this step's compute time) and ``ekf_us`` (None without a frame: the filter's
    work since the previous frame, spread over the ticks around the frames by
    :meth:`ObjectEstimate.work_ahead`: this frame's prediction, linearisation and update and
    the previous update's covariance).
    """

    tau: Array
    planned: FrameState
    compliant: FrameState
    h_w: Array
    in_contact: bool
    g_wo: Array
    plan: PlanFrame
    avoidance: AvoidanceInfo
    hybrid_weight: float
    ekf_updated: bool
    step_us: float
    ekf_us: float | None

    @property
    def g_wo_plan(self) -> Array:
        """The smoothed estimate the plan used (4x4)."""
        return self.plan.g


Reference = ObjectFramePlan | FrameState


class ArmController:
    """Per-tick controller of the slave arm (module docstring). ``rng`` draws the camera's
    pixel noise through ``world.landmark_features``; ``timer`` returns nanoseconds.

    Loop per control period: ``cmd = ctl.step(t, world, reference, ...)``, then
    ``world.set_joint_torques(cmd.tau)`` and ``world.step()``; the world's readings must be
    those of the last physics step (step the world once before the first call, or the F/T
    sensor has no sample yet).
    """

    def __init__(
        self,
        spec: ArmControllerSpec,
        info: ArmSensingInfo,
        g_wo_initial: Array,
        rng: np.random.Generator,
        *,
        dof: int = 7,
        timer: Callable[[], int] = time.perf_counter_ns,
    ) -> None:
        _check_type("spec", spec, ArmControllerSpec)
        _check_type("info", info, ArmSensingInfo)
        self.spec = spec
        self.info = info
        self.dof = int(dof)
        self._timer = timer
        self.estimate = ObjectEstimate(spec, info, g_wo_initial, rng)
        self.impedance = ImpedanceFilter(spec.impedance)
        self.motion = CartesianMotionController(spec.tracking, spec.inverse_dynamics)
        self.hybrid = HybridForceMotionController(spec.hybrid, spec.inverse_dynamics)
        self.contact = ContactDetector(spec.contact_threshold_n)
        self.avoidance = AvoidanceOffset(spec, self.dof)
        self._hybrid_weight = 0.0
        self.contacts_gated = 0  # contact measurements refused by the normal gate
        self._dt = spec.dt_s
        self._wrench = ContactWrench(info.tool_load, info.gravity_w)
        self._prepare_us = 0.0  # EKF work of the ticks without a frame since the last one (µs)

    @property
    def ekf(self) -> ObjectPoseEkf | None:
        """The pose filter (None with ``estimator="fixed"``)."""
        return self.estimate.ekf

    def _planned(self, t_s: float, reference: Reference) -> FrameState:
        frame = self.estimate.plan
        if isinstance(reference, ObjectFramePlan):
            return plan_sample_to_world(reference, t_s, frame)
        if isinstance(reference, FrameState):
            return frame_to_world(reference, frame)
        raise ArmControllerError(
            f"reference={reference!r}: must be an ObjectFramePlan or a FrameState (object frame)"
        )

    def _contact_measurement(self, h_w: Array, tip_w: Array) -> ContactMeasurement | None:
        fx, fy, fz = h_w[:3].tolist()
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        nx, ny, nz = (self.estimate.g_wo[:3, :3] @ self.info.surface_normal_o).tolist()
        gate = math.cos(self.spec.contact_gate_rad)
        if not norm > 0.0 or fx * nx + fy * ny + fz * nz < norm * gate:
            self.contacts_gated += 1
            return None
        k_e = self.spec.contact_stiffness_npm
        if k_e is not None:
            # the tip sank |f|/K_e into the surface along the normal f/|f|: undo it
            px, py, pz = tip_w.tolist()
            tip_w = np.array([px + fx / k_e, py + fy / k_e, pz + fz / k_e])
        return ContactMeasurement(force_w=np.array([fx, fy, fz]), tip_w=tip_w.copy())

    def step(
        self,
        t_s: float,
        world: ArmSensing,
        reference: Reference,
        wrench_extra: Array | Sequence[float] | None = None,
        human: Sequence[Capsule] = (),
    ) -> ArmCommand:
        """One control period at time ``t_s`` (s): read ``world``, estimate, control.

        ``reference``: a plan in the object frame sampled at ``t_s``, or a frame in the object
        frame. ``wrench_extra`` (6,): added to the contact wrench in the impedance (N, N·m,
        world, on the tool about the tip). ``human``: the tracked human's capsules (world).
        """
        t0 = self._timer()
        spec = self.spec
        dt = self._dt
        g_wt = world.tool_pose()
        h_w = self._wrench(world.ft_raw(), world.sensor_pose(), g_wt)
        in_contact = self.contact.update(h_w[:3].tolist())

        ekf_us: float | None = None
        est = self.estimate
        if est.due(t_s):
            t_e = self._timer()
            contact = self._contact_measurement(h_w, g_wt[:3, 3]) if in_contact else None
            est.update(t_s, world, contact)
            ekf_us = (self._timer() - t_e) * 1e-3 + self._prepare_us
            self._prepare_us = 0.0
        est.smooth(dt)
        plan = est.plan

        J = world.tool_jacobian()
        qdot = world.joint_velocities()
        avoidance = self.avoidance
        qdot_ref, av_info = avoidance.step(dt, world, J, human)
        planned = self._planned(t_s, reference)
        if avoidance.moving:
            planned = FrameState.unchecked(
                planned.p + avoidance.offset, planned.q, planned.v + avoidance.rate,
                planned.omega, planned.a, planned.alpha,
            )  # fmt: skip

        # the world's arrays have the model's shapes; a bad reading shows up as a non-finite
        # torque, and is then reported by the validating constructor below
        B, jdot_qdot = world.mass_matrix(), world.jdot_qdot()
        n = world.bias_torques() + self.info.joint_damping_nms * qdot
        q_t = world.tool_quaternion()
        arm = ArmState.unchecked(qdot, B, J, jdot_qdot, n, g_wt[:3, 3], q_t)
        compliant = self.impedance.step(dt, planned, h_w, wrench_extra)
        tau = self.motion.torque_unchecked(compliant, arm, qdot_ref, h_w)

        if spec.law == "hybrid":
            tau = self._blend_hybrid(dt, tau, in_contact, planned, arm, h_w, plan.g, qdot_ref)
        if not all_finite(tau):
            ArmState(qdot, B, J, jdot_qdot, n, g_wt[:3, 3], q_t)  # names a bad world reading
            raise ArmControllerError(f"tau={tau!r}: the control law gave a non-finite torque")

        if ekf_us is None:
            # spread the filter's work for a frame over the ticks around it, so no tick carries
            # it all (the results are the same; its cost counts in the next frame's ekf_us)
            t_p = self._timer()
            if est.work_ahead(t_s, dt):
                self._prepare_us += (self._timer() - t_p) * 1e-3

        step_us = (self._timer() - t0) * 1e-3
        return unchecked_instance(  # every field, as ArmCommand(...) would set them
            ArmCommand,
            tau=tau,
            planned=planned,
            compliant=compliant,
            h_w=h_w,
            in_contact=in_contact,
            g_wo=est.g_wo,
            plan=plan,
            avoidance=av_info,
            hybrid_weight=self._hybrid_weight,
            ekf_updated=ekf_us is not None,
            step_us=step_us,
            ekf_us=ekf_us,
        )

    def _blend_hybrid(
        self,
        dt: float,
        tau_impedance: Array,
        in_contact: bool,
        planned: FrameState,
        arm: ArmState,
        h_w: Array,
        g_plan: Array,
        qdot_ref: Array | None,
    ) -> Array:
        """``(1 - β) τ_impedance + β τ_hybrid`` with β ramping towards the contact flag."""
        rate = dt / self.spec.hybrid_blend_s
        previous = self._hybrid_weight
        target = 1.0 if in_contact else 0.0
        beta = min(previous + rate, target) if target > previous else max(previous - rate, target)
        self._hybrid_weight = beta
        if beta <= 0.0:
            return tau_impedance
        if previous <= 0.0:
            self.hybrid.reset()  # a fresh contact starts from an empty integral
        R_ws = surface_rotation(g_plan[:3, :3], self.info.surface_normal_o)
        cmd = self.hybrid.command(dt, R_ws, planned, arm, h_w, self.spec.normal_force_n)
        tau_hybrid = task_torque(arm, cmd, self.spec.inverse_dynamics, qdot_ref)
        out: Array = (1.0 - beta) * tau_impedance + beta * tau_hybrid
        return out
