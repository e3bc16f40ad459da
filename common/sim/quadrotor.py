"""One node's PyBullet world: a static target and paper A's 4-DOF quadrotor carrying the camera.

Frames (see :mod:`zenoh_teleop.common.math.geometry` for the pose conventions):

* World Σw = the PyBullet world, z up. Gravity is 0: paper A's robots are gravity-compensated.
* Target Σo: static, at the world origin with ``R_wo = Rx(π)``, so its z axis points down,
  away from the camera hovering above it. Feature points lie in its x-y plane (m).
* Body Σc = camera frame (OpenCV: z = optical axis). ``R_wc = Rx(π) Rz(ψ)``: at every ψ the
  camera looks straight down. Hence ``R_co = Rz(-ψ)`` and a positive ψ (positive body-z torque)
  turns the body about world -z.

The robot is a fixed-base multibody chain prismatic-x → prismatic-y → prismatic-z → revolute
→ body, so it has exactly paper A's degrees of freedom (translation along world x, y, z and
rotation about world z). The three intermediate links are massless (PyBullet's Featherstone
solver handles that: the mass felt by every prismatic joint equals ``mass_kg`` exactly, measured
to 1e-15 relative), and default link/joint damping and the 100 m/s (rad/s) joint velocity clamp
are removed, so the simulated dynamics are exactly ``m a_w = F_w`` and ``I_zz ψ̈ = τ_z``
(semi-implicit Euler with step ``1/physics_hz``). Joints are driven with TORQUE_CONTROL every
physics step. Units: SI (m, s, kg, N, N m, rad).

State is read from ``getJointStates`` of the four joints and turned into poses in closed form
(cheaper than ``getLinkState``; the link frame of the body link equals the camera frame, so a
renderer may also use ``getLinkState(robot_id, CAMERA_LINK)``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.checks import is_finite_real
from zenoh_teleop.common.math.geometry import (
    Array,
    Floats,
    RigidMotion,
    inverse,
    make_pose,
    rotz,
    rt_matrix,
)
from zenoh_teleop.common.sim.quiet import silenced_c_output
from zenoh_teleop.common.sim.world import BulletWorld

with silenced_c_output():  # PyBullet prints a build banner when imported
    import pybullet

CAMERA_LINK = 3  # index of the body (= camera) link in the robot multibody
_JOINTS = (0, 1, 2, 3)  # prismatic x, y, z, revolute about body z (= world -z)
_ROTATION_TOL = 1e-6  # accepted deviation of g_co_initial's rotation from a pure z rotation
_PLANE_TOL = 1e-9  # accepted |z| of target points off the object's x-y plane (m)
_MAX_JOINT_VELOCITY = 1e6  # replaces Bullet's default clamp of 100 m/s (rad/s)
_PLATE_MARGIN_M = 0.02  # plate border beyond the outermost feature point (m)
_PLATE_HALF_THICKNESS_M = 0.0005
# The plate's camera-facing side lies this far behind the feature plane (object +z is away
# from the camera), so markers a renderer draws on the plane are never hidden by the plate.
_PLATE_BEHIND_M = 0.001
# Quadrotor visual (m), all at body z < 0, i.e. behind the optical centre, so the eye-in-hand
# camera never sees its own airframe.
_FRAME_HALF_EXTENTS = (0.08, 0.08, 0.015)
_FRAME_CENTRE_Z = -0.02
_ROTOR_OFFSET = 0.12
_ROTOR_RADIUS = 0.05
_ROTOR_LENGTH = 0.008
_ROTOR_CENTRE_Z = -0.04


class QuadrotorSpecError(ConfigError):
    """A :class:`QuadrotorSpec` field is out of range."""


class QuadrotorPoseError(ValueError):
    """A pose or point set given to :class:`QuadrotorWorld` cannot be realised."""


@dataclass(frozen=True)
class QuadrotorSpec:
    """Rigid-body parameters of the robot and the physics rate.

    ``inertia_kgm2`` is the diagonal inertia in the body (camera) frame; only its z entry
    matters for the 4-DOF motion, the others are kept for completeness.
    """

    mass_kg: float = 1.0
    inertia_kgm2: tuple[float, float, float] = (1.0, 1.0, 1.0)
    physics_hz: float = 1000.0

    def __post_init__(self) -> None:
        _check_positive("mass_kg", self.mass_kg)
        inertia = self.inertia_kgm2
        if isinstance(inertia, str | bytes) or not isinstance(inertia, Sequence):
            raise QuadrotorSpecError(
                f"inertia_kgm2 must be a sequence of 3 numbers (kg m^2), got {inertia!r}"
            )
        if len(inertia) != 3:
            raise QuadrotorSpecError(
                f"inertia_kgm2 must have 3 entries (diagonal, kg m^2), got {len(inertia)}: "
                f"{inertia!r}"
            )
        for i, value in enumerate(inertia):
            _check_positive(f"inertia_kgm2[{i}]", value)
        # Configs loaded from TOML hand over lists; keep the field hashable and typed.
        object.__setattr__(self, "inertia_kgm2", tuple(float(v) for v in inertia))
        hz = self.physics_hz
        if not is_finite_real(hz) or not 100.0 <= float(hz) <= 20000.0:
            raise QuadrotorSpecError(f"physics_hz must be in [100, 20000] Hz, got {hz!r}")


def _check_positive(name: str, value: object) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value <= 0.0
    ):
        raise QuadrotorSpecError(f"{name} must be finite and > 0, got {value!r}")


def _yaw_of_z_rotation(g_co: Array) -> float:
    """Angle (rad) of ``g_co``'s rotation, which must be a proper rotation about z."""
    if g_co.shape != (4, 4) or not np.all(np.isfinite(g_co)):
        raise QuadrotorPoseError(
            f"g_co_initial must be a finite 4x4 matrix, got shape {g_co.shape}"
        )
    if np.max(np.abs(g_co[3] - [0.0, 0.0, 0.0, 1.0])) > _ROTATION_TOL:
        raise QuadrotorPoseError(f"g_co_initial's last row must be [0 0 0 1], got {g_co[3]}")
    R = g_co[:3, :3]
    angle = math.atan2(R[1, 0], R[0, 0])
    deviation = float(np.max(np.abs(R - rotz(angle))))
    if deviation > _ROTATION_TOL:
        raise QuadrotorPoseError(
            "g_co_initial's rotation must be a rotation about z (the robot only yaws about "
            f"world z); it deviates from Rz({angle:.6g}) by {deviation:.3g} > {_ROTATION_TOL}"
        )
    return angle


class QuadrotorWorld(BulletWorld):
    """A PyBullet DIRECT world with one target and one 4-DOF camera-carrying quadrotor.

    Each instance owns its own physics client, so several worlds coexist in one process.
    Usable as a context manager; :meth:`close` is idempotent.
    """

    def __init__(self, spec: QuadrotorSpec, target_points_o: Array, g_co_initial: Array) -> None:
        points = np.array(target_points_o, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 1:
            raise QuadrotorPoseError(
                f"target_points_o must be (n, 3) with n >= 1, got {points.shape}"
            )
        if not np.all(np.isfinite(points)):
            raise QuadrotorPoseError("target_points_o must be finite")
        if np.max(np.abs(points[:, 2])) > _PLANE_TOL:
            raise QuadrotorPoseError(
                "target_points_o must lie in the object's x-y plane (|z| <= "
                f"{_PLANE_TOL} m), got max |z| = {np.max(np.abs(points[:, 2])):.3g} m"
            )
        g_co0 = np.array(g_co_initial, dtype=float)
        _yaw_of_z_rotation(g_co0)

        self._spec = spec
        self._points_o = points
        self._points_o.setflags(write=False)
        super().__init__(spec.physics_hz)
        self._build(lambda: self._setup(g_co0))

    def _setup(self, g_co0: Array) -> None:
        c = self._client
        cid = c._client  # BulletClient exposes its client id only through this attribute
        c.setGravity(0.0, 0.0, 0.0)
        c.setPhysicsEngineParameter(fixedTimeStep=self._dt, numSubSteps=0)
        self._target_id = self._create_target()
        self._robot_id = self._create_robot()

        self._g_wo = self._read_object_pose()
        g_wc0 = self._g_wo @ inverse(g_co0)
        psi0 = math.atan2(-g_wc0[1, 0], g_wc0[0, 0])  # R_wc = Rx(π) Rz(ψ) = [[c,-s,0],[-s,-c,0],…]
        for joint, q in zip(_JOINTS, (*g_wc0[:3, 3], psi0), strict=True):
            c.resetJointState(self._robot_id, joint, float(q), 0.0)

        # Bind the hot-path calls once: BulletClient builds a functools.partial per attribute
        # access, which roughly doubles the cost of a 3 µs call.
        self._step_sim = functools.partial(pybullet.stepSimulation, physicsClientId=cid)
        self._set_motors = functools.partial(
            pybullet.setJointMotorControlArray,
            self._robot_id,
            _JOINTS,
            pybullet.TORQUE_CONTROL,
            physicsClientId=cid,
        )
        self._joint_states = functools.partial(
            pybullet.getJointStates, self._robot_id, _JOINTS, physicsClientId=cid
        )
        self._yaw_state = functools.partial(
            pybullet.getJointState, self._robot_id, CAMERA_LINK, physicsClientId=cid
        )
        self._force_b = (0.0, 0.0, 0.0)
        self._joint_forces = [0.0, 0.0, 0.0, 0.0]
        self._rotate_force = False  # True while the held force has body x/y components
        self._wrench_zero = True
        self._q: Sequence[float] | None = None  # cached joint positions/velocities, None = stale
        self._qd: Sequence[float] = ()

    def _create_target(self) -> int:
        c = self._client
        half_xy = np.max(np.abs(self._points_o[:, :2]), axis=0) + _PLATE_MARGIN_M
        plate = c.createVisualShape(
            pybullet.GEOM_BOX,
            halfExtents=[float(half_xy[0]), float(half_xy[1]), _PLATE_HALF_THICKNESS_M],
            visualFramePosition=[0.0, 0.0, _PLATE_BEHIND_M + _PLATE_HALF_THICKNESS_M],
            rgbaColor=[0.92, 0.92, 0.92, 1.0],
        )
        return int(
            c.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=-1,
                baseVisualShapeIndex=plate,
                basePosition=[0.0, 0.0, 0.0],
                baseOrientation=c.getQuaternionFromEuler([math.pi, 0.0, 0.0]),
            )
        )

    def _create_robot(self) -> int:
        c = self._client
        spec = self._spec
        r = _ROTOR_OFFSET
        rotor_positions = [[r, r, _ROTOR_CENTRE_Z], [-r, r, _ROTOR_CENTRE_Z],
                           [-r, -r, _ROTOR_CENTRE_Z], [r, -r, _ROTOR_CENTRE_Z]]  # fmt: skip
        body_visual = c.createVisualShapeArray(
            shapeTypes=[pybullet.GEOM_BOX] + [pybullet.GEOM_CYLINDER] * 4,
            halfExtents=[list(_FRAME_HALF_EXTENTS)] + [[0.0, 0.0, 0.0]] * 4,
            radii=[0.0] + [_ROTOR_RADIUS] * 4,
            lengths=[0.0] + [_ROTOR_LENGTH] * 4,
            rgbaColors=[[0.2, 0.2, 0.25, 1.0]] + [[0.8, 0.3, 0.1, 1.0]] * 4,
            visualFramePositions=[[0.0, 0.0, _FRAME_CENTRE_Z], *rotor_positions],
        )
        identity = [0.0, 0.0, 0.0, 1.0]
        # The revolute joint frame carries Rx(π), so the body link frame is the camera frame
        # R_wc = Rx(π) Rz(q) and the joint coordinate q is ψ itself.
        flip = list(c.getQuaternionFromEuler([math.pi, 0.0, 0.0]))
        robot = int(
            c.createMultiBody(
                baseMass=0.0,  # fixed base
                baseCollisionShapeIndex=-1,
                baseVisualShapeIndex=-1,
                linkMasses=[0.0, 0.0, 0.0, float(spec.mass_kg)],
                linkCollisionShapeIndices=[-1] * 4,
                linkVisualShapeIndices=[-1, -1, -1, body_visual],
                linkPositions=[[0.0, 0.0, 0.0]] * 4,
                linkOrientations=[identity, identity, identity, flip],
                linkInertialFramePositions=[[0.0, 0.0, 0.0]] * 4,
                linkInertialFrameOrientations=[identity] * 4,
                linkParentIndices=[0, 1, 2, 3],
                linkJointTypes=[pybullet.JOINT_PRISMATIC] * 3 + [pybullet.JOINT_REVOLUTE],
                linkJointAxis=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]],
            )
        )
        for link in (-1, *_JOINTS):
            c.changeDynamics(
                robot,
                link,
                linearDamping=0.0,
                angularDamping=0.0,
                jointDamping=0.0,
                maxJointVelocity=_MAX_JOINT_VELOCITY,
            )
        # Without collision shapes the body gets zero inertia; set it explicitly.
        c.changeDynamics(robot, CAMERA_LINK, localInertiaDiagonal=list(spec.inertia_kgm2))
        c.setJointMotorControlArray(
            robot, list(_JOINTS), pybullet.VELOCITY_CONTROL, forces=[0.0] * 4
        )
        return robot

    def _read_object_pose(self) -> Array:
        c = self._client
        pos, orn = c.getBasePositionAndOrientation(self._target_id)
        R = np.array(c.getMatrixFromQuaternion(orn), dtype=float).reshape(3, 3)
        return make_pose(R, np.array(pos, dtype=float))

    # ------------------------------------------------------------------ state

    def _state(self) -> tuple[Sequence[float], Sequence[float]]:
        """Joint positions [x, y, z, ψ] (m, rad) and velocities, read once per step."""
        if self._q is None:
            if self._closed:
                raise RuntimeError("QuadrotorWorld is closed")
            # (position, velocity, reaction wrench, motor torque) per joint, transposed
            self._q, self._qd, _, _ = zip(*self._joint_states(), strict=True)
        return self._q, self._qd

    @property
    def spec(self) -> QuadrotorSpec:
        """The robot's parameters."""
        return self._spec

    @property
    def target_points_o(self) -> Array:
        """Target feature points in the object frame (n, 3), m (read-only)."""
        return self._points_o

    @property
    def robot_id(self) -> int:
        """Body id of the robot; its link :data:`CAMERA_LINK` frame is the camera frame."""
        return self._robot_id

    @property
    def target_id(self) -> int:
        """Body id of the target; its base frame is Σo."""
        return self._target_id

    def camera_pose_world(self) -> Array:
        """``g_wc`` (4x4): camera (body) pose in the world."""
        q, _ = self._state()
        c, s = math.cos(q[3]), math.sin(q[3])
        return np.array(
            [[c, -s, 0.0, q[0]], [-s, -c, 0.0, q[1]], [0.0, 0.0, -1.0, q[2]], [0.0, 0.0, 0.0, 1.0]]
        )

    def object_pose_world(self) -> Array:
        """``g_wo`` (4x4): target pose in the world (constant)."""
        return self._g_wo.copy()

    def relative_pose(self) -> Array:
        """True ``g_co = inverse(g_wc) @ g_wo`` (4x4); its rotation is ``Rz(-ψ)``."""
        return rt_matrix(self.relative_motion())

    def relative_motion(self) -> RigidMotion:
        """:meth:`relative_pose` as rotation rows and translation (m), floats: the tick's path."""
        q, _ = self._state()
        c, s = math.cos(q[3]), math.sin(q[3])
        # R_co = R_wcᵀ R_wo = Rz(-ψ); p_co = -R_wcᵀ p_wc (the target sits at the origin).
        x, y, z = q[0], q[1], q[2]
        return ((c, s, 0.0), (-s, c, 0.0), (0.0, 0.0, 1.0)), (-(c * x - s * y), s * x + c * y, z)

    def body_velocity(self) -> tuple[float, float, float, float, float, float]:
        """``V^b_wc = [v; ω]`` in the camera frame, six floats, m/s and rad/s."""
        q, qd = self._state()
        c, s = math.cos(q[3]), math.sin(q[3])
        vx, vy, vz = qd[0], qd[1], qd[2]
        return (c * vx - s * vy, -s * vx - c * vy, -vz, 0.0, 0.0, qd[3])

    # ---------------------------------------------------------------- actuation

    def apply_body_wrench(self, force_b: Floats, torque_b: Floats) -> None:
        """Hold a body-frame force (N) and torque (N m) on the body until changed.

        The force stays fixed to the body: each physics step maps it to the world frame with
        the current yaw and applies it on the three prismatic joints. Of the torque only the
        body-z component drives the yaw joint; torques about body x and y (horizontal axes)
        cannot be realised by the 4 DOF and are dropped, as a real quadrotor's attitude loop
        would reject them.
        """
        if (
            type(force_b) is tuple
            and type(torque_b) is tuple
            and len(force_b) == len(torque_b) == 3
        ):
            fx, fy, fz = force_b
            tx, ty, tz = torque_b
        else:
            f = np.asarray(force_b, dtype=float)
            t = np.asarray(torque_b, dtype=float)
            if f.shape != (3,) or t.shape != (3,):
                raise ValueError(
                    f"force_b and torque_b must have shape (3,), got {f.shape} and {t.shape}"
                )
            fx, fy, fz = f.tolist()
            tx, ty, tz = t.tolist()
        try:
            finite = all(map(math.isfinite, (fx, fy, fz, tx, ty, tz)))
        except TypeError:  # not numbers
            finite = False
        if not finite:
            raise ValueError(
                f"force_b and torque_b must be 3 finite numbers each, got {force_b!r} and "
                f"{torque_b!r}"
            )
        self._force_b = (fx, fy, fz)
        self._rotate_force = fx != 0.0 or fy != 0.0
        # Body z is world -z at every yaw, so fz and τz need no per-step rotation.
        self._joint_forces = [0.0, 0.0, -fz, tz]
        self._wrench_zero = not self._rotate_force and fz == 0.0 and tz == 0.0

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps (each ``dt_s``) with the held wrench."""
        if n < 0:
            raise ValueError(f"n must be >= 0 steps, got {n}")
        if self._closed:
            raise RuntimeError("QuadrotorWorld is closed")
        forces = self._joint_forces
        fx, fy, _ = self._force_b
        read = self._q  # the joint positions read since the last step, if any
        for k in range(n):
            if self._rotate_force:
                psi = read[3] if k == 0 and read is not None else self._yaw_state()[0]
                c, s = math.cos(psi), math.sin(psi)
                forces[0] = c * fx - s * fy
                forces[1] = -s * fx - c * fy
            if not self._wrench_zero:
                # TORQUE_CONTROL forces are cleared after every stepSimulation.
                self._set_motors(forces=forces)
            self._step_sim()
        self._steps += n
        if n:
            self._q = None

    # ---------------------------------------------------------------- lifecycle

    def _on_close(self) -> None:
        self._q = None
