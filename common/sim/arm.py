"""Paper B's slave arm world in PyBullet: a torque-controlled 7-DOF arm with a wrist F/T sensor
pressing a rigid tool on a compliant planar surface, seen by a fixed (eye-to-hand) camera.

Frames (poses follow :mod:`zenoh_teleop.common.math.geometry`; units SI: m, s, kg, N, N·m, rad, px):

* World "w" = PyBullet's world, z up, gravity ``-gravity_mps2`` along z. The arm's base stands
  upright at ``base_position_m``, turned by ``base_yaw_rad`` about z. (PyBullet's inverse
  dynamics takes gravity in the base frame, so a tilted base is not offered.)
* Sensor "s" = tool link frame: origin on the flange of link 7, z along the tool towards its
  tip (see :mod:`common.sim.arm_assets`). Tool tip "t": the same axes, origin at the tip apex,
  ``tool.length_m`` along z_s. The tip's collision shape is a sphere of radius
  ``tool.tip_radius_m`` whose apex is the tip, so the contact point is the tip exactly when the
  tool is normal to the surface, and lies ``r (1 - cos θ)`` below it when tilted by θ.
* Surface / object "o": origin at the centre of the box's top face, z_o its outward normal;
  the landmarks lie in z_o = 0. Camera "c": fixed, OpenCV axes, pose ``g_wc``.

Dynamics in joint space (measured here, see the tests): ``M(q) q̈ + n(q, q̇) + D q̇ = τ + Jᵀ h``
with ``M`` = :meth:`ArmWorld.mass_matrix`, ``n`` = :meth:`ArmWorld.bias_torques` (gravity,
Coriolis, centrifugal; from ``calculateInverseDynamics`` at zero acceleration, including the
tool), ``D = joint_damping_nms · I`` (explicit, as the URDF's ``<dynamics damping>``; PyBullet
applies it, its inverse dynamics does not include it), ``J`` = :meth:`ArmWorld.tool_jacobian`
and ``h`` the wrench the environment exerts on the tool (world, about the tip). Bullet's default
link damping (quadratic in velocity) is removed. Joint limits of the URDF are enforced by
PyBullet; torques are not clamped. The last joint is light (M₇₇ ≈ 1.0e-3 kg·m² with the tool):
explicit damping on it must stay below ≈ 2 I/dt ≈ 2 N·m·s/rad at 1 kHz.

Contact: the surface's ``changeDynamics(contactStiffness=k, contactDamping=d)``, with
PyBullet's ``contactSlop`` set to 0. Measured at 500-2000 Hz, k in [1e4, 1e5] N/m, 10-80 N:
the static normal force is ``F = k δ`` (δ the penetration) with the slope equal to k within
0.01 %, so the configured 46000 N/m is reproduced as is. (With PyBullet's default slop of
1e-5 m the law is ``F = k (δ - 10 µm)``.) In transients the force fits ``k δ + d δ̇`` with d
within ≈ ±45 N·s/m of the configured damping at 1 kHz (the implicit contact solver adds
damping of the order of ``k dt``).

F/T sensor: ``enableJointForceTorqueSensor`` on the fixed tool joint. PyBullet reports the
wrench of link 7 on the tool about the tool's centre of mass; :meth:`ArmWorld.ft_raw` turns it
into the wrench the tool exerts on the sensor, sensor frame, about the sensor origin (the
convention of :mod:`common.arm.ft_sensor`), adds bias and noise, and holds one sample per step.

Precision note: ``getLinkState``'s ``worldLinkFramePosition`` is rounded to float32 in PyBullet
3.2.7; poses here are built from the (double) centre-of-mass frame instead. PyBullet's
``calculateJacobian`` takes the point in the link frame (not the inertial frame) and returns
the Jacobian in base axes; both are handled here and checked by finite differences in the tests.
"""

from __future__ import annotations

import functools
import itertools
import math
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from zenoh_teleop.common.arm.ft_sensor import FtNoise, ToolLoad
from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.checks import in_range, is_finite_real
from zenoh_teleop.common.math.geometry import Array, Vec3, cross, inverse, make_pose, rotz, so3_exp
from zenoh_teleop.common.math.quaternion import (
    Rows3x3,
    quat_from_rotvec,
    quat_from_xyzw,
    quat_rotation_tuple,
    quat_to_matrix,
    quat_to_xyzw,
    unit_tuple,
)
from zenoh_teleop.common.sim.arm_assets import (
    IIWA_RELATIVE_PATH,
    arm_urdf_text,
    tool_urdf_block,
)
from zenoh_teleop.common.sim.quiet import silenced_c_output
from zenoh_teleop.common.sim.world import BulletWorld
from zenoh_teleop.common.vision.camera import PinholeCamera

with silenced_c_output():  # PyBullet prints a build banner when imported
    import pybullet
    import pybullet_data

Vec2 = tuple[float, float]
_flat = itertools.chain.from_iterable  # PyBullet's nested tuples, row-major, into np.fromiter


ROBOTS = ("kuka_iiwa",)
DOF = 7
TOOL_LINK = 7  # link index of the tool; joint 7 is the fixed sensor joint
ARM_JOINTS = tuple(range(DOF))
IIWA_JOINT_LIMITS_RAD = (2.96705972839, 2.09439510239, 2.96705972839, 2.09439510239,
                         2.96705972839, 2.09439510239, 3.05432619099)  # fmt: skip
# q1 = q3 = q5 = q7 = 0 (arm in the world x-z plane): tool pointing straight down with its tip
# 0.05 m above the default surface centre, at (0.55, 0, 0.25) m (to 1e-9 m).
DEFAULT_INITIAL_JOINTS = (0.0, 0.573010512, 0.0, -1.6316791705, 0.0, 0.936902971, 0.0)
# Link capsules (see ArmWorld.link_capsules): each segment joins two points on joint axes, and
# only joints turning about the segment's own axis lie inside it, so the distance of every mesh
# vertex from its segment is the same in every configuration. The radii are the largest such
# distances over the visual meshes of the links listed, rounded up to 1 mm.
_CAPSULE_RADII_M = (0.151, 0.133, 0.115, 0.093)  # links 0-1, 2-3, 4-5, 6-7
_CAPSULE_LINK_POINTS = (-1, 1, 3, 5)  # segment k starts at the origin of this link (-1 = base)
# The link each capsule of ArmWorld.link_capsules is fixed to (its points lie on the axes of the
# joints inside it, so any link between its ends gives the same point velocity): for Jacobians.
CAPSULE_LINKS = (0, 2, 4, 6, TOOL_LINK)


class ArmSpecError(ConfigError):
    """An arm-world specification field is out of its allowed range."""


# ------------------------------------------------------------------------- validation


def _number(name: str, value: object, lo: float, hi: float) -> float:
    if isinstance(value, np.generic):
        value = value.item()
    if not (is_finite_real(value) and in_range(value, lo, hi)):
        raise ArmSpecError(f"{name}={value!r}: must be a finite number in [{lo}, {hi}]")
    return float(value)


def _numbers(name: str, value: object, size: int, lo: float, hi: float) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ArmSpecError(f"{name}={value!r}: must be a sequence of {size} numbers")
    items = list(value)
    if len(items) != size:
        raise ArmSpecError(f"{name}={value!r}: must have {size} entries, got {len(items)}")
    return tuple(_number(f"{name}[{i}]", v, lo, hi) for i, v in enumerate(items))


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


def default_landmarks_o() -> tuple[Vec3, ...]:
    """Paper B's 8 landmarks: corners of two concentric rectangles, 0.20 x 0.16 m and
    0.10 x 0.06 m, in the surface plane z_o = 0 (m). Different aspect ratios keep the
    pose unambiguous even without point ids."""
    outer = [(0.10, 0.08), (-0.10, 0.08), (-0.10, -0.08), (0.10, -0.08)]
    inner = [(0.05, 0.03), (-0.05, 0.03), (-0.05, -0.03), (0.05, -0.03)]
    return tuple((x, y, 0.0) for x, y in outer + inner)


@dataclass(frozen=True)
class ToolSpec:
    """Rigid tool on the fixed sensor joint: tip apex ``length_m`` from the flange along z_s,
    ``mass_kg`` with its centre of mass ``com_m`` from the flange on the axis, shaft radius and
    tip sphere radius (m)."""

    length_m: float = 0.10
    mass_kg: float = 0.3
    com_m: float = 0.05
    shaft_radius_m: float = 0.0125
    tip_radius_m: float = 0.005

    def __post_init__(self) -> None:
        _set(self, "length_m", _number("tool.length_m", self.length_m, 0.02, 0.5))
        _set(self, "mass_kg", _number("tool.mass_kg", self.mass_kg, 0.01, 5.0))
        _set(self, "com_m", _number("tool.com_m", self.com_m, 0.0, self.length_m))
        _set(self, "shaft_radius_m", _number("tool.shaft_radius_m", self.shaft_radius_m,
                                             0.001, 0.05))  # fmt: skip
        _set(self, "tip_radius_m", _number("tool.tip_radius_m", self.tip_radius_m,
                                           0.001, min(0.05, 0.5 * self.length_m)))  # fmt: skip

    def load(self) -> ToolLoad:
        """Mass and centre of mass (sensor frame) for tool-weight compensation."""
        return ToolLoad(mass_kg=self.mass_kg, com_s_m=(0.0, 0.0, self.com_m))


@dataclass(frozen=True)
class SurfaceSpec:
    """Static box whose top face is the contact plane.

    ``position_m`` (world) is the centre of the top face = origin of "o"; ``rotvec_rad`` the
    rotation vector of ``R_wo``; ``half_extents_m`` the box's half sizes along x_o, y_o, z_o
    (it extends below z_o = 0). Contact ``stiffness_npm`` (N/m) and ``damping_nspm`` (N·s/m),
    Coulomb ``friction`` coefficient (0: the paper's frictionless contact). ``landmarks_o``
    (n >= 4 points, z_o = 0, on the top face); ``show_landmarks`` adds small dark visual discs.
    """

    position_m: Vec3 = (0.55, 0.0, 0.20)
    rotvec_rad: Vec3 = (0.0, 0.0, 0.0)
    half_extents_m: Vec3 = (0.25, 0.20, 0.02)
    stiffness_npm: float = 46000.0
    damping_nspm: float = 300.0
    friction: float = 0.0
    landmarks_o: tuple[Vec3, ...] = field(default_factory=default_landmarks_o)
    show_landmarks: bool = True

    def __post_init__(self) -> None:
        _set(self, "position_m", _numbers("surface.position_m", self.position_m, 3, -5.0, 5.0))
        _set(self, "rotvec_rad", _numbers("surface.rotvec_rad", self.rotvec_rad, 3,
                                          -math.pi, math.pi))  # fmt: skip
        _set(self, "half_extents_m", _numbers("surface.half_extents_m", self.half_extents_m, 3,
                                              0.005, 2.0))  # fmt: skip
        _set(self, "stiffness_npm", _number("surface.stiffness_npm", self.stiffness_npm,
                                            100.0, 1e7))  # fmt: skip
        _set(self, "damping_nspm", _number("surface.damping_nspm", self.damping_nspm, 0.0, 1e5))
        _set(self, "friction", _number("surface.friction", self.friction, 0.0, 2.0))
        if not isinstance(self.show_landmarks, bool):
            raise ArmSpecError(
                f"surface.show_landmarks={self.show_landmarks!r}: must be true or false"
            )
        points = self.landmarks_o
        if isinstance(points, str | bytes) or not isinstance(points, Sequence) or len(points) < 4:
            raise ArmSpecError(f"surface.landmarks_o={points!r}: must be at least 4 points")
        hx, hy, _ = self.half_extents_m
        checked = []
        for i, pt in enumerate(points):
            x, y, z = _numbers(f"surface.landmarks_o[{i}]", pt, 3, -2.0, 2.0)
            if z != 0.0 or abs(x) > hx or abs(y) > hy:
                raise ArmSpecError(
                    f"surface.landmarks_o[{i}]={pt!r}: must lie on the top face, z = 0 and "
                    f"|x| <= {hx}, |y| <= {hy} m"
                )
            checked.append((x, y, z))
        _set(self, "landmarks_o", tuple(checked))

    def pose(self) -> Array:
        """``g_wo`` (4x4)."""
        return make_pose(so3_exp(np.array(self.rotvec_rad)), np.array(self.position_m))


def look_at_pose(eye_w: Array, target_w: Array) -> Array:
    """Camera pose ``g_wc`` (OpenCV axes) at ``eye_w`` with its optical axis z_c through
    ``target_w``; x_c is horizontal (perpendicular to world z), so y_c points down-ish. For a
    view straight down or up, x_c is world x instead."""
    eye = np.asarray(eye_w, dtype=float)
    z = np.asarray(target_w, dtype=float) - eye
    dist = float(np.linalg.norm(z))
    if not math.isfinite(dist) or dist < 1e-6:
        raise ArmSpecError(f"look_at_pose: target {target_w!r} must differ from eye {eye_w!r}")
    z = z / dist
    x = cross(z, np.array([0.0, 0.0, 1.0]))
    norm_x = float(np.linalg.norm(x))
    if norm_x < 1e-6:
        x, norm_x = np.array([1.0, 0.0, 0.0]) - z[0] * z, math.sqrt(1.0 - z[0] * z[0])
    x = x / norm_x
    R = np.column_stack([x, cross(z, x), z])
    return make_pose(R, eye)


@dataclass(frozen=True)
class CameraSpec:
    """Fixed eye-to-hand pinhole camera and the calibration the estimator is told.

    True intrinsics: ``width_px`` x ``height_px``, square pixels, ``vertical_fov_deg``,
    centred principal point. True pose: at ``position_m`` looking at ``look_at_m`` (world, see
    :func:`look_at_pose`). ``pixel_noise_px``: std of Gaussian noise on every landmark pixel.
    Calibration error (what the estimator is told, :meth:`told_pose`, :meth:`told_camera`):
    ``g_wc_told = g_wc exp([pose_error_translation_m; pose_error_rotvec_rad])`` — translation and
    rotation vector in the camera frame —, focal lengths scaled by ``1 + focal_error_rel``,
    principal point shifted by ``principal_error_px`` (du, dv).
    """

    width_px: int = 640
    height_px: int = 480
    vertical_fov_deg: float = 45.0
    position_m: Vec3 = (1.25, -0.45, 0.85)
    look_at_m: Vec3 = (0.55, 0.0, 0.20)
    pixel_noise_px: float = 0.5
    pose_error_translation_m: Vec3 = (0.0, 0.0, 0.0)
    pose_error_rotvec_rad: Vec3 = (0.0, 0.0, 0.0)
    focal_error_rel: float = 0.0
    principal_error_px: Vec2 = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 16 <= value <= 8192:
                raise ArmSpecError(f"camera.{name}={value!r}: must be an integer in [16, 8192]")
        _set(self, "vertical_fov_deg", _number("camera.vertical_fov_deg",
                                               self.vertical_fov_deg, 1.0, 170.0))  # fmt: skip
        _set(self, "position_m", _numbers("camera.position_m", self.position_m, 3, -10.0, 10.0))
        _set(self, "look_at_m", _numbers("camera.look_at_m", self.look_at_m, 3, -10.0, 10.0))
        if math.dist(self.position_m, self.look_at_m) < 0.01:
            raise ArmSpecError(
                f"camera.look_at_m={self.look_at_m!r}: must be >= 0.01 m from "
                f"camera.position_m={self.position_m!r}"
            )
        _set(self, "pixel_noise_px", _number("camera.pixel_noise_px", self.pixel_noise_px,
                                             0.0, 50.0))  # fmt: skip
        _set(self, "pose_error_translation_m", _numbers("camera.pose_error_translation_m",
             self.pose_error_translation_m, 3, -1.0, 1.0))  # fmt: skip
        _set(self, "pose_error_rotvec_rad", _numbers("camera.pose_error_rotvec_rad",
             self.pose_error_rotvec_rad, 3, -0.5, 0.5))  # fmt: skip
        _set(self, "focal_error_rel", _number("camera.focal_error_rel", self.focal_error_rel,
                                              -0.5, 0.5))  # fmt: skip
        _set(self, "principal_error_px", _numbers("camera.principal_error_px",
             self.principal_error_px, 2, -500.0, 500.0))  # fmt: skip

    def true_camera(self) -> PinholeCamera:
        """The camera's real intrinsics."""
        return PinholeCamera.from_fov(self.width_px, self.height_px, self.vertical_fov_deg)

    def told_camera(self) -> PinholeCamera:
        """The intrinsics the estimator is told."""
        du, dv = self.principal_error_px
        return self.true_camera().with_calibration_error(self.focal_error_rel, (du, dv))

    def true_pose(self) -> Array:
        """Real ``g_wc`` (4x4)."""
        return look_at_pose(np.array(self.position_m), np.array(self.look_at_m))

    def told_pose(self) -> Array:
        """``g_wc`` as the estimator is told it (4x4)."""
        error = make_pose(
            so3_exp(np.array(self.pose_error_rotvec_rad)), np.array(self.pose_error_translation_m)
        )
        return self.true_pose() @ error


def _default_ft_noise() -> FtNoise:
    return FtNoise(force_std_n=0.05, torque_std_nm=0.002)


@dataclass(frozen=True)
class ArmWorldSpec:
    """Everything that defines an arm world (see the module docstring for frames).

    ``physics_hz``: physics rate; ``robot``: one of :data:`ROBOTS`; ``initial_joints_rad`` (7)
    within the iiwa's joint limits; ``joint_damping_nms``: viscous damping of every joint
    (the URDF's 0.5 by default); ``ft_noise``: sensor bias and noise (N, N·m).
    """

    physics_hz: float = 1000.0
    robot: str = "kuka_iiwa"
    base_position_m: Vec3 = (0.0, 0.0, 0.0)
    base_yaw_rad: float = 0.0
    initial_joints_rad: tuple[float, ...] = DEFAULT_INITIAL_JOINTS
    joint_damping_nms: float = 0.5
    gravity_mps2: float = 9.81
    tool: ToolSpec = field(default_factory=ToolSpec)
    surface: SurfaceSpec = field(default_factory=SurfaceSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    ft_noise: FtNoise = field(default_factory=_default_ft_noise)

    def __post_init__(self) -> None:
        _set(self, "physics_hz", _number("physics_hz", self.physics_hz, 100.0, 20000.0))
        if self.robot not in ROBOTS:
            raise ArmSpecError(f"robot={self.robot!r}: must be one of {', '.join(ROBOTS)}")
        _set(self, "base_position_m", _numbers("base_position_m", self.base_position_m, 3,
                                               -5.0, 5.0))  # fmt: skip
        _set(self, "base_yaw_rad", _number("base_yaw_rad", self.base_yaw_rad, -math.pi, math.pi))
        q = _numbers("initial_joints_rad", self.initial_joints_rad, DOF, -math.pi, math.pi)
        for i, (qi, limit) in enumerate(zip(q, IIWA_JOINT_LIMITS_RAD, strict=True)):
            if abs(qi) > limit:
                raise ArmSpecError(
                    f"initial_joints_rad[{i}]={qi!r}: must be in [-{limit}, {limit}] rad "
                    "(iiwa joint limit)"
                )
        _set(self, "initial_joints_rad", q)
        _set(self, "joint_damping_nms", _number("joint_damping_nms", self.joint_damping_nms,
                                                0.0, 100.0))  # fmt: skip
        _set(self, "gravity_mps2", _number("gravity_mps2", self.gravity_mps2, 0.0, 20.0))
        for name, kind in (("tool", ToolSpec), ("surface", SurfaceSpec), ("camera", CameraSpec),
                           ("ft_noise", FtNoise)):  # fmt: skip
            if not isinstance(getattr(self, name), kind):
                raise ArmSpecError(f"{name}={getattr(self, name)!r}: must be a {kind.__name__}")

    @property
    def gravity_w(self) -> Array:
        """Gravity vector in the world (m/s²)."""
        return np.array([0.0, 0.0, -self.gravity_mps2])


@dataclass(frozen=True, eq=False)
class ContactState:
    """True tool-surface contact after the last step (for tests and telemetry, not control).

    ``normal_force_n`` sums the contact points' normal forces (N, >= 0); ``penetration_m`` is
    the deepest penetration (m, >= 0); ``point_w`` the deepest contact point on the surface
    (world, m) or None; ``normal_w`` the surface's outward normal (world);
    ``other_links_touching`` counts robot links other than the tool touching the surface.
    """

    in_contact: bool
    normal_force_n: float
    penetration_m: float
    point_w: Array | None
    normal_w: Array
    other_links_touching: int


class ArmWorld(BulletWorld):
    """A PyBullet DIRECT world with the arm, its tool and F/T sensor, the surface and the camera.

    Each instance owns its own physics client. Usable as a context manager; :meth:`close` is
    idempotent. State reads are cached until the next :meth:`step` or :meth:`reset_joints`;
    returned arrays are read-only.
    """

    def __init__(self, spec: ArmWorldSpec, ft_rng: np.random.Generator) -> None:
        self._spec = spec
        self._ft_rng = ft_rng
        self._tool_load = spec.tool.load()
        self._g_wo = spec.surface.pose()
        self._landmarks_o = np.array(spec.surface.landmarks_o, dtype=float)
        self._landmarks_o.setflags(write=False)
        self._camera_true = spec.camera.true_camera()
        self._camera_told = spec.camera.told_camera()
        self._g_wc_true = spec.camera.true_pose()
        self._g_wc_told = spec.camera.told_pose()
        self._g_co_true = inverse(self._g_wc_true) @ self._g_wo
        self._true_features: tuple[Array, NDArray[np.intp]] | None = None
        self._R_wb = rotz(spec.base_yaw_rad)  # base axes → world axes, for PyBullet's Jacobian
        self._arrays: dict[str, Array] = {}  # per-state cache, cleared by step and reset
        self._qlists: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        self._com: tuple[Vec3, Rows3x3] | None = None
        self._q_ws: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # with _com
        self._ft: list[float] | None = None  # ft_exact of this step, floats
        self._sensor_reaction: Sequence[float] | None = None  # read with the joints
        self._com_to_tip = spec.tool.length_m - spec.tool.com_m  # along z_s (m)
        self._tau = [0.0] * DOF
        super().__init__(spec.physics_hz)
        self._build(self._setup)

    # ------------------------------------------------------------------ construction

    def _setup(self) -> None:
        c = self._client
        cid = c._client  # BulletClient exposes its client id only through this attribute
        spec = self._spec
        c.setGravity(0.0, 0.0, -spec.gravity_mps2)
        # contactSlop = 0: Bullet's default 1e-5 m slop would offset the contact spring law
        c.setPhysicsEngineParameter(fixedTimeStep=self._dt, numSubSteps=0, contactSlop=0.0)
        self._robot_id = self._load_robot()
        self._surface_id = self._create_surface()
        if spec.surface.show_landmarks:
            self._create_landmark_markers()
        self.reset_joints(spec.initial_joints_rad)

        # Bind the hot-path calls once: BulletClient builds a functools.partial per attribute
        # access, which roughly doubles the cost of a few-µs call.
        rob = self._robot_id
        joints = list(ARM_JOINTS)
        self._step_sim = functools.partial(pybullet.stepSimulation, physicsClientId=cid)
        self._set_motors = functools.partial(
            pybullet.setJointMotorControlArray, rob, joints, pybullet.TORQUE_CONTROL,
            physicsClientId=cid,
        )  # fmt: skip
        # the arm's joints and the fixed sensor joint (its reaction is the F/T reading)
        self._joint_states = functools.partial(
            pybullet.getJointStates, rob, [*joints, TOOL_LINK], physicsClientId=cid
        )
        self._link_state = functools.partial(
            pybullet.getLinkState, rob, TOOL_LINK, computeForwardKinematics=1, physicsClientId=cid
        )
        self._link_velocity_state = functools.partial(
            pybullet.getLinkState, rob, TOOL_LINK, computeLinkVelocity=1,
            computeForwardKinematics=1, physicsClientId=cid,
        )  # fmt: skip
        self._jacobian = functools.partial(
            pybullet.calculateJacobian, rob, TOOL_LINK, [0.0, 0.0, spec.tool.length_m],
            physicsClientId=cid,
        )  # fmt: skip
        self._mass = functools.partial(pybullet.calculateMassMatrix, rob, physicsClientId=cid)
        self._inv_dyn = functools.partial(
            pybullet.calculateInverseDynamics, rob, physicsClientId=cid
        )
        self._zeros = [0.0] * DOF

    def _load_robot(self) -> int:
        c = self._client
        spec = self._spec
        data = Path(pybullet_data.getDataPath())
        iiwa = data / IIWA_RELATIVE_PATH
        tool = spec.tool
        text = arm_urdf_text(
            iiwa.read_text(),
            iiwa.parent / "meshes",
            tool_urdf_block(tool.length_m, tool.mass_kg, tool.com_m, tool.shaft_radius_m,
                            tool.tip_radius_m),
        )  # fmt: skip
        # loadURDF reads a file; the generated text lives only for the duration of the load.
        with tempfile.TemporaryDirectory(prefix="arm-urdf-") as tmp:
            path = Path(tmp) / "iiwa_with_tool.urdf"
            path.write_text(text)
            robot = int(
                c.loadURDF(
                    str(path),
                    basePosition=list(spec.base_position_m),
                    baseOrientation=c.getQuaternionFromEuler([0.0, 0.0, spec.base_yaw_rad]),
                    useFixedBase=True,
                    # without this flag PyBullet replaces the URDF inertias by its own estimates
                    flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
                )
            )
        if c.getNumJoints(robot) != DOF + 1:
            raise RuntimeError(f"arm URDF: expected {DOF + 1} joints, got {c.getNumJoints(robot)}")
        for link in range(-1, DOF + 1):
            c.changeDynamics(robot, link, linearDamping=0.0, angularDamping=0.0)
        for joint in ARM_JOINTS:
            c.changeDynamics(robot, joint, jointDamping=spec.joint_damping_nms)
        # The default velocity motors would hold the joints; zero force frees them for torques.
        c.setJointMotorControlArray(
            robot, list(ARM_JOINTS), pybullet.VELOCITY_CONTROL, forces=[0.0] * DOF
        )
        c.enableJointForceTorqueSensor(robot, TOOL_LINK, True)
        return robot

    def _create_surface(self) -> int:
        c = self._client
        s = self._spec.surface
        half = list(s.half_extents_m)
        below = [0.0, 0.0, -half[2]]  # the box's top face is the body frame's x-y plane
        collision = c.createCollisionShape(
            pybullet.GEOM_BOX, halfExtents=half, collisionFramePosition=below
        )
        visual = c.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=half, visualFramePosition=below,
            rgbaColor=[0.85, 0.75, 0.6, 1.0],
        )  # fmt: skip
        body = int(
            c.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=collision,
                baseVisualShapeIndex=visual,
                basePosition=list(s.position_m),
                baseOrientation=quat_to_xyzw(
                    quat_from_rotvec(np.asarray(self._spec.surface.rotvec_rad))
                ),
            )
        )
        c.changeDynamics(
            body,
            -1,
            contactStiffness=s.stiffness_npm,
            contactDamping=s.damping_nspm,
            lateralFriction=s.friction,
            spinningFriction=0.0,
            rollingFriction=0.0,
            restitution=0.0,
        )
        return body

    def _create_landmark_markers(self) -> int:
        c = self._client
        n = self._landmarks_o.shape[0]
        visual = c.createVisualShapeArray(
            shapeTypes=[pybullet.GEOM_CYLINDER] * n,
            radii=[0.006] * n,
            lengths=[0.0004] * n,
            rgbaColors=[[0.05, 0.05, 0.05, 1.0]] * n,
            visualFramePositions=[[x, y, 0.0003] for x, y, _ in self._landmarks_o.tolist()],
        )
        return int(
            c.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=-1,
                baseVisualShapeIndex=visual,
                basePosition=list(self._spec.surface.position_m),
                baseOrientation=quat_to_xyzw(
                    quat_from_rotvec(np.asarray(self._spec.surface.rotvec_rad))
                ),
            )
        )

    # ------------------------------------------------------------------ properties

    @property
    def spec(self) -> ArmWorldSpec:
        """The world's specification."""
        return self._spec

    @property
    def robot_id(self) -> int:
        """Body id of the arm; link :data:`TOOL_LINK` is the tool."""
        return self._robot_id

    @property
    def surface_id(self) -> int:
        """Body id of the surface box; its base frame is "o"."""
        return self._surface_id

    @property
    def tool_load(self) -> ToolLoad:
        """Tool mass and centre of mass in the sensor frame (for weight compensation)."""
        return self._tool_load

    @property
    def landmarks_o(self) -> Array:
        """Landmark points (n, 3) in the surface frame, m (read-only)."""
        return self._landmarks_o

    @property
    def camera_true(self) -> PinholeCamera:
        """The camera's real intrinsics."""
        return self._camera_true

    @property
    def camera_told(self) -> PinholeCamera:
        """The intrinsics the estimator is told."""
        return self._camera_told

    def camera_pose_true(self) -> Array:
        """Real ``g_wc`` (4x4)."""
        return self._g_wc_true.copy()

    def camera_pose_told(self) -> Array:
        """``g_wc`` the estimator is told (4x4)."""
        return self._g_wc_told.copy()

    def surface_pose(self) -> Array:
        """True ``g_wo`` (4x4)."""
        return self._g_wo.copy()

    # ------------------------------------------------------------------ state

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("ArmWorld is closed")

    def _invalidate(self) -> None:
        self._arrays.clear()
        self._qlists = None
        self._sensor_reaction = None
        self._com = None
        self._ft = None

    def _memo(self, key: str, compute: Callable[[], Array]) -> Array:
        """The cached read-only result of ``compute`` for the current state."""
        value = self._arrays.get(key)
        if value is None:
            value = compute()
            value.setflags(write=False)
            self._arrays[key] = value
        return value

    def _filled(self, key: str, fill: Callable[[], object]) -> Array:
        """The cached array ``key``; ``fill`` computes it with its siblings when missing."""
        value = self._arrays.get(key)
        if value is None:
            fill()
            value = self._arrays[key]
        return value

    def _joint_lists(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Joint angles and rates of the current state as floats: one PyBullet read per step
        (:meth:`_read_joints`)."""
        if self._qlists is None:
            self._read_joints()
            assert self._qlists is not None
        return self._qlists

    def _read_joints(self) -> None:
        """The arm's joint angles and rates and the sensor joint's reaction, in one read."""
        self._check_open()
        *arm, sensor = self._joint_states()
        q, qd, *_ = zip(*arm, strict=True)
        self._qlists = (q, qd)
        self._sensor_reaction = sensor[2]

    def link_positions(self) -> Array:
        """World positions (DOF + 1, 3) of the link frames, base side first (m; for viewers:
        a PyBullet query, not cached)."""
        self._check_open()
        states = self._client.getLinkStates(self._robot_id, list(range(DOF + 1)))
        return np.array([s[4] for s in states], dtype=float)

    def joint_positions(self) -> Array:
        """Joint angles q (7,), rad."""
        return self._memo("q", lambda: np.array(self._joint_lists()[0]))

    def joint_velocities(self) -> Array:
        """Joint rates q̇ (7,), rad/s."""
        return self._memo("qd", lambda: np.array(self._joint_lists()[1]))

    def reset_joints(
        self, q: Sequence[float] | Array, qd: Sequence[float] | Array | None = None
    ) -> None:
        """Teleport the arm to joint angles ``q`` (rad) and rates ``qd`` (rad/s, default 0).

        The held torques are kept; the F/T reading keeps its last value until the next step.
        """
        self._check_open()
        qv = _joint_vector("q", q)
        qdv = np.zeros(DOF) if qd is None else _joint_vector("qd", qd)
        for joint, (qi, qdi) in enumerate(zip(qv.tolist(), qdv.tolist(), strict=True)):
            self._client.resetJointState(self._robot_id, joint, qi, qdi)
        keep: tuple[str, ...] = ("ft_exact", "ft_raw")
        ft = {key: self._arrays[key] for key in keep if key in self._arrays}
        ft_floats = self._ft
        self._invalidate()
        self._arrays.update(ft)
        self._ft = ft_floats

    def set_joint_torques(self, tau: Sequence[float] | Array) -> None:
        """Hold joint torques ``tau`` (7,), N·m, applied at every physics step until changed."""
        arr = np.asarray(tau, dtype=float)
        values: list[float] = arr.tolist()
        if arr.shape != (DOF,) or not all(map(math.isfinite, values)):
            _joint_vector("tau", tau)  # raises, naming the problem
        self._tau = values

    def settle(self) -> None:
        """One physics step holding the arm against gravity (``τ = n(q, 0)``).

        The F/T sensor has no sample before the first step (:meth:`ft_exact` is zero, which
        after the tool-weight compensation reads as a contact of the tool's weight); a
        controller should read the sensor only after this.
        """
        self.set_joint_torques(self.gravity_torques())
        self.step()

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps (each ``dt_s``) with the held torques."""
        if n < 0:
            raise ValueError(f"n must be >= 0 steps, got {n}")
        self._check_open()
        tau = self._tau
        for _ in range(n):
            self._set_motors(forces=tau)  # TORQUE_CONTROL forces are cleared by every step
            self._step_sim()
        self._steps += n
        if n:
            self._invalidate()

    def _tool_com_frame(self) -> tuple[Vec3, Rows3x3]:
        """World position of the tool's centre of mass and ``R_ws`` (row-major), as floats."""
        if self._com is None:
            self._check_open()
            ls = self._link_state()
            x, y, z = ls[0]
            self._q_ws = quat_from_xyzw(ls[1])
            self._com = ((x, y, z), quat_rotation_tuple(self._q_ws))
        return self._com

    def _tool_poses(self) -> Array:
        """``g_ws`` and ``g_wt`` (each read-only) from one centre-of-mass read; ``g_ws``."""
        (x, y, z), (r00, r01, r02, r10, r11, r12, r20, r21, r22) = self._tool_com_frame()
        a, b = -self._tool_load.com_s_m[2], self._com_to_tip  # sensor and tip along z_s
        poses = np.fromiter(
            (
                r00, r01, r02, x + a * r02, r10, r11, r12, y + a * r12,
                r20, r21, r22, z + a * r22, 0.0, 0.0, 0.0, 1.0,
                r00, r01, r02, x + b * r02, r10, r11, r12, y + b * r12,
                r20, r21, r22, z + b * r22, 0.0, 0.0, 0.0, 1.0,
            ),
            float,
            32,
        ).reshape(2, 4, 4)  # fmt: skip
        poses.setflags(write=False)
        self._arrays["g_ws"], self._arrays["g_wt"] = poses[0], poses[1]
        return poses[0]

    def sensor_pose(self) -> Array:
        """``g_ws`` (4x4): pose of the sensor (tool link) frame on the flange."""
        return self._memo("g_ws", self._tool_poses)

    def tool_pose(self) -> Array:
        """``g_wt`` (4x4): pose of the tool-tip frame (sensor axes, origin at the tip apex)."""
        return self._filled("g_wt", self._tool_poses)

    def tool_quaternion(self) -> Array:
        """Unit quaternion (scalar first, ``w >= 0``) of the tool's rotation ``R_wt = R_ws``:
        PyBullet's own, the one :meth:`tool_pose`'s rotation is built from."""

        def compute() -> Array:
            self._tool_com_frame()
            w, x, y, z = unit_tuple(self._q_ws)
            return np.array((w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z))

        return self._memo("q_wt", compute)

    def tool_twist(self) -> Array:
        """Twist ``[v; ω]`` (6,) of the tool tip, world frame (m/s, rad/s), from the simulator's
        link velocities."""

        def compute() -> Array:
            self._check_open()
            ls = self._link_velocity_state()
            R = quat_to_matrix(quat_from_xyzw(ls[1]))
            w = np.array(ls[7])
            return np.concatenate([np.array(ls[6]) + cross(w, self._com_to_tip * R[:, 2]), w])

        return self._memo("twist", compute)

    def _to_world_axes(self, J: Array) -> Array:
        """Jacobians (..., 6, 7) from PyBullet's base axes to world axes, in place."""
        if self._spec.base_yaw_rad != 0.0:
            J[..., :3, :] = self._R_wb @ J[..., :3, :]
            J[..., 3:, :] = self._R_wb @ J[..., 3:, :]
        return J

    def _jacobian_at(self, q: Sequence[float]) -> Array:
        lin, ang = self._jacobian(q, self._zeros, self._zeros)
        return self._to_world_axes(np.array([*lin, *ang]))

    def tool_jacobian(self) -> Array:
        """``J`` (6 x 7): ``[v; ω] = J q̇`` of the tool tip, world frame."""
        return self._filled("J", self._jacobians)

    def jdot_qdot(self) -> Array:
        """``J̇ q̇`` (6,): the tip's acceleration ``[a; α]`` at ``q̈ = 0`` (world, m/s², rad/s²).

        Central difference of the Jacobian along q̇: ``(J(q + ε q̇) - J(q - ε q̇)) q̇ / 2ε`` with
        ``ε |q̇|_∞ = 1e-5 rad`` (truncation and round-off both near 1e-10 |q̇|²); two extra
        ``calculateJacobian`` calls. PyBullet's own Jacobian ignores the velocities it is given.
        """
        return self._filled("jdqd", self._jacobians)

    def _jacobians(self) -> Array:
        """``J`` and ``J̇ q̇`` together (a controller reads both every tick), cached; ``J``."""
        q, qd = self._joint_lists()
        zeros = self._zeros
        speed = max(map(abs, qd))
        if speed == 0.0:
            J = self._jacobian_at(q)
            jdqd = np.zeros(6)
        else:
            eps = 1e-5 / speed
            qp = [a + eps * b for a, b in zip(q, qd, strict=True)]
            qm = [a - eps * b for a, b in zip(q, qd, strict=True)]
            # one array: J(q), J(q + ε q̇), J(q - ε q̇)
            rows = _flat(_flat(_flat(self._jacobian(x, zeros, zeros) for x in (q, qp, qm))))
            Js = self._to_world_axes(np.fromiter(rows, float, 3 * 6 * DOF).reshape(3, 6, DOF))
            J = Js[0]
            jdqd = (Js[1] - Js[2]) @ self.joint_velocities() / (2.0 * eps)
        J.setflags(write=False)
        jdqd.setflags(write=False)
        self._arrays["J"], self._arrays["jdqd"] = J, jdqd
        return J

    def mass_matrix(self) -> Array:
        """Joint-space inertia ``M(q)`` (7 x 7, kg·m²), tool included."""
        return self._memo(
            "M",
            lambda: np.fromiter(
                _flat(self._mass(self._joint_lists()[0])), float, DOF * DOF
            ).reshape(DOF, DOF),
        )

    def bias_torques(self) -> Array:
        """``n(q, q̇)`` (7,), N·m: gravity + Coriolis + centrifugal torques, i.e. the inverse
        dynamics at ``q̈ = 0`` (tool included; the joint damping ``D q̇`` is not)."""
        return self._memo("n", lambda: np.array(self._inv_dyn(*self._joint_lists(), self._zeros)))

    def gravity_torques(self) -> Array:
        """``n(q, 0)`` (7,), N·m: the torques that hold the arm still."""
        return self._memo(
            "g", lambda: np.array(self._inv_dyn(self._joint_lists()[0], self._zeros, self._zeros))
        )

    def ft_exact(self) -> Array:
        """Noise- and bias-free sensor reading (6,) of the last step (zero before the first):
        the wrench the tool exerts on the sensor, sensor frame, moment about the sensor origin."""

        return self._memo("ft_exact", lambda: np.array(self._ft_exact_floats()))

    def _ft_exact_floats(self) -> list[float]:
        """:meth:`ft_exact` as floats (read once per step)."""
        if self._ft is None:
            self._check_open()
            # link 7 on the tool, sensor axes, about the tool's centre of mass c = (0, 0, c_z):
            # about the sensor origin its moment is μ + c × f; the sensor feels the opposite
            if self._sensor_reaction is None:
                self._read_joints()
            fx, fy, fz, mx, my, mz = self._sensor_reaction  # type: ignore[misc]
            cz = self._tool_load.com_s_m[2]
            self._ft = [-fx, -fy, -fz, cz * fy - mx, -my - cz * fx, -mz]
        return self._ft

    def ft_raw(self) -> Array:
        """The F/T sensor's sample of the last step (6,): :meth:`ft_exact` plus the spec's bias
        and noise (one draw per step; repeated calls within a step return the same sample)."""
        return self._memo(
            "ft_raw",
            lambda: np.array(self._spec.ft_noise.sample(self._ft_exact_floats(), self._ft_rng)),
        )

    def contact_state(self) -> ContactState:
        """True tool-surface contact of the last step (for tests and telemetry only)."""
        self._check_open()
        points = self._client.getContactPoints(bodyA=self._robot_id, bodyB=self._surface_id)
        tool = [p for p in points if p[3] == TOOL_LINK]
        others = {p[3] for p in points if p[3] != TOOL_LINK}
        normal_w = self._g_wo[:3, 2].copy()
        if not tool:
            return ContactState(False, 0.0, 0.0, None, normal_w, len(others))
        deepest = min(tool, key=lambda p: p[8])
        return ContactState(
            in_contact=True,
            normal_force_n=float(sum(p[9] for p in tool)),
            penetration_m=max(0.0, -float(deepest[8])),
            point_w=np.array(deepest[6]),
            normal_w=normal_w,
            other_links_touching=len(others),
        )

    def landmark_features(self, rng: np.random.Generator) -> tuple[Array, NDArray[np.intp]]:
        """Landmark pixels seen by the TRUE camera: ``(pixels (k, 2), ids (k,))`` of the points
        in front of the camera and inside the image, with Gaussian noise of std
        ``camera.pixel_noise_px``. No occlusion test (the arm does not hide landmarks)."""
        if self._true_features is None:  # camera and surface are fixed: project once
            cam = self._camera_true
            visible = cam.in_view(self._g_co_true, self._landmarks_o)
            ids = np.flatnonzero(visible)
            pixels = cam.project(self._g_co_true, self._landmarks_o[ids])
            pixels.setflags(write=False)
            ids.setflags(write=False)
            self._true_features = (pixels, ids)
        pixels, ids = self._true_features
        noise = self._spec.camera.pixel_noise_px
        # fresh arrays: the caller owns what it is handed
        if noise > 0.0 and ids.size:
            pixels = pixels + rng.normal(0.0, noise, size=pixels.shape)
        else:
            pixels = pixels.copy()
        return pixels, ids.copy()

    def link_capsules(self) -> list[tuple[Array, Array, float]]:
        """Capsules ``(a, b, radius)`` (world, m) enclosing the arm and the tool, base to tip.

        Segments join points on consecutive joint-axis intersections: base origin → joint 2
        (radius 0.151, links 0-1), joint 2 → joint 4 (0.133, links 2-3), joint 4 → joint 6
        (0.115, links 4-5), joint 6 → flange (0.093, links 6-7), flange → tip (the tool's
        shaft or tip radius, whichever is larger). Each radius is the largest distance of a
        visual-mesh vertex from its segment, which does not depend on the configuration; the
        capsules therefore always enclose the meshes, conservatively by up to ≈ 4 cm around
        the joint housings.
        """
        self._check_open()
        states = self._client.getLinkStates(
            self._robot_id, [i for i in _CAPSULE_LINK_POINTS if i >= 0], computeForwardKinematics=1
        )
        # one array: base, the link frames (float32-rounded, ample here), flange, tip
        points = np.array(
            [
                self._spec.base_position_m,
                *(s[4] for s in states),
                self.sensor_pose()[:3, 3],
                self.tool_pose()[:3, 3],
            ]
        )
        capsules = [(points[k], points[k + 1], r) for k, r in enumerate(_CAPSULE_RADII_M)]
        tool = self._spec.tool
        capsules.append((points[4], points[5], max(tool.shaft_radius_m, tool.tip_radius_m)))
        return capsules

    def capsule_links(self) -> tuple[int, ...]:
        """Link index (for :meth:`point_jacobian`) of each capsule of :meth:`link_capsules`."""
        return CAPSULE_LINKS

    def point_jacobian(self, link_index: int, point_w: Sequence[float] | Array) -> Array:
        """``J_p`` (3 x 7): world velocity ``J_p q̇`` (m/s) of the point ``point_w`` (world, m)
        moving rigidly with link ``link_index`` (0..7; 7 = tool), at the current joints."""
        self._check_open()
        if isinstance(link_index, bool) or not isinstance(link_index, int | np.integer):
            raise ValueError(f"link_index={link_index!r}: must be an integer in [0, {TOOL_LINK}]")
        if not 0 <= int(link_index) <= TOOL_LINK:
            raise ValueError(f"link_index={link_index!r}: must be an integer in [0, {TOOL_LINK}]")
        p = np.asarray(point_w, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"point_w of shape {p.shape}: must be 3 finite numbers (m)")
        c = self._client
        ls = c.getLinkState(self._robot_id, int(link_index), computeForwardKinematics=1)
        # the link frame from the (double) centre-of-mass frame and the local inertial frame:
        # p_link = R_lc R_wcᵀ (p - c) + p_lc
        R_wc = quat_to_matrix(quat_from_xyzw(ls[1]))
        R_lc = quat_to_matrix(quat_from_xyzw(ls[3]))
        local = R_lc @ (R_wc.T @ (p - np.array(ls[0]))) + np.array(ls[2])
        lin, _ = c.calculateJacobian(
            self._robot_id, int(link_index), local.tolist(), self._joint_lists()[0],
            self._zeros, self._zeros,
        )  # fmt: skip
        J = np.array(lin)
        if self._spec.base_yaw_rad != 0.0:  # PyBullet returns base axes
            J = self._R_wb @ J
        return J

    @property
    def gravity_w(self) -> Array:
        """Gravity vector in the world (m/s²)."""
        return self._spec.gravity_w

    @property
    def joint_damping_nms(self) -> float:
        """Viscous damping ``D`` of every joint (N·m·s/rad), applied by the simulator."""
        return self._spec.joint_damping_nms

    # ------------------------------------------------------------------ lifecycle

    def _on_close(self) -> None:
        self._invalidate()


def _joint_vector(name: str, value: object) -> Array:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (DOF,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} of shape {arr.shape}: must be finite with shape ({DOF},)")
    return arr
