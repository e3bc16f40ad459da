"""The slave as paper B's arm: teleoperated interaction control with force reflection.

The arm (``common.sim.arm``) touches a compliant surface whose pose it estimates with the EKF
(``common.arm.pose_ekf``: vision, and in contact the force sensor's normal and the tip position);
a tracked human may stand next to it (``[human]``, skeleton avoidance). Per control period
(``[arm] control_hz``, 1 kHz) :class:`common.arm.controller.ArmController` turns a reference
and an extra wrench into joint torques. Teleoperation enters through that extra wrench:

* The impedance's spring is off (``[arm] K_p = 0``): its compliant frame c is an admittance
  ``M_p Δp̈ + D_p Δṗ = h + f_coupling`` driven by the measured contact force ``h`` and the
  bilateral coupling force, and the arm's inner loop tracks c. So the compliant frame is the
  "slave robot" the coupling laws see, with mass ``M_p`` and local damping ``D_p``; at rest
  ``f_coupling = -h``, and the delay-robust coupling reflects ``h`` to the operator.
* Channel coordinates (those of ``common.bilateral.control``, ``q = -p_co``) of the compliant frame:
  ``q = q_0 + s R_map (p_c^o - p_home^o)``, with ``p_c^o`` the compliant frame's position in
  the *estimated* object frame, ``p_home^o = [arm] tool_home_o``, ``s = [arm] motion_scale``,
  ``R_map`` the half turn about x (so the master's "towards its target", +q_z, presses the tool
  into the surface, -z_o) and ``q_0 = -[initial] master_p_co`` (both sides start coupled at
  rest). Forces map with the transpose so power is preserved:
  ``f_w = s R_wo R_mapᵀ f_q`` and ``f_q = R_map R_ow f_w / s``.
* The tool's orientation is not teleoperated: it holds its start orientation relative to the
  estimated surface (rotational impedance ``K_o``); the node reports ``[initial]
  slave_zeta_co`` as its attitude, so the master keeps its own.

The supervisor's hold works unchanged: in ``hold`` the endpoint's hold spring-damper (not the
coupling) drives the compliant frame. Telemetry rows carry the channel columns every node has
and the arm's own (tool and compliant positions, contact wrench, normal force, the EKF's
plane errors, human distance, timings).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from zenoh_teleop.common.arm.arm_view_message import ArmViewMessage, encode_arm_view
from zenoh_teleop.common.arm.controller import (
    ArmCommand,
    ArmController,
    ArmControllerSpec,
    ArmSensing,
    ArmSensingInfo,
    PlanFrame,
)
from zenoh_teleop.common.arm.ft_sensor import FtNoise
from zenoh_teleop.common.arm.human_stream import HumanInput
from zenoh_teleop.common.arm.impedance import ImpedanceGains
from zenoh_teleop.common.arm.skeleton import AvoidanceSpec
from zenoh_teleop.common.arm.trajectory import FrameState
from zenoh_teleop.common.bilateral.control import RobotState
from zenoh_teleop.common.bilateral.endpoint import CouplingEndpoint
from zenoh_teleop.common.bilateral.models import Wrench
from zenoh_teleop.common.config import ConfigError, Scenario
from zenoh_teleop.common.math.geometry import Array, Floats, as_vec3, rotx
from zenoh_teleop.common.math.quaternion import Rows3x3, quat_from_matrix
from zenoh_teleop.common.math.sampling import DueGate
from zenoh_teleop.common.node.base import (
    CameraSnapshot,
    EndpointNode,
    NodeCounters,
    TelemetrySink,
)

if TYPE_CHECKING:
    from zenoh_teleop.common.sim.arm import ArmWorldSpec

R_MAP = rotx(math.pi)  # object-frame displacement -> channel coordinates (see the docstring)
Rows3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
_R_MAP: Rows3 = tuple(tuple(row) for row in R_MAP.tolist())  # type: ignore[assignment]


_ZEROS = (0.0, 0.0, 0.0)  # the arm's attitude channel: no angular velocity, no torque


def _rotation_rows(g: Array) -> Rows3:
    """The rotation of a 4x4 pose as three row tuples of floats."""
    (r00, r01, r02, _), (r10, r11, r12, _), (r20, r21, r22, _), _ = g.tolist()
    return (r00, r01, r02), (r10, r11, r12), (r20, r21, r22)


def _rows3(R: Rows3x3) -> Rows3:
    """A row-major 3x3 as three row tuples."""
    return R[0:3], R[3:6], R[6:9]


def _apply(R: Rows3, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``R v`` on floats."""
    (a, b, c), (d, e, f), (g, h, i) = R
    return a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z


def _transpose_apply(R: Rows3, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``Rᵀ v`` on floats."""
    (a, b, c), (d, e, f), (g, h, i) = R
    return a * x + d * y + g * z, b * x + e * y + h * z, c * x + f * y + i * z


def arm_world_spec(scenario: Scenario) -> ArmWorldSpec:
    """The :class:`zenoh_teleop.common.sim.arm.ArmWorldSpec` of ``[arm]`` (imports PyBullet)."""
    from dataclasses import replace

    from zenoh_teleop.common.sim.arm import ArmSpecError, ArmWorldSpec, CameraSpec, SurfaceSpec

    arm = scenario.arm
    try:
        return ArmWorldSpec(
            physics_hz=scenario.run.physics_hz,
            base_position_m=arm.base_position_m,
            surface=replace(
                SurfaceSpec(),
                position_m=arm.surface_position_m,
                rotvec_rad=arm.surface_rotvec_rad,
                stiffness_npm=arm.surface_stiffness_npm,
                damping_nspm=arm.surface_damping_nspm,
            ),
            camera=replace(
                CameraSpec(),
                position_m=arm.camera_position_m,
                look_at_m=arm.camera_look_at_m,
                pixel_noise_px=arm.camera_pixel_noise_px,
                pose_error_translation_m=arm.camera_error_translation_m,
                pose_error_rotvec_rad=arm.camera_error_rotvec_rad,
                focal_error_rel=arm.camera_error_focal_rel,
            ),
            ft_noise=FtNoise(arm.ft_force_noise_n, arm.ft_torque_noise_nm),
        )
    except ArmSpecError as exc:
        raise ConfigError(f"arm: {exc}") from exc


def arm_controller_spec(scenario: Scenario) -> ArmControllerSpec:
    """The controller of ``[arm]`` and ``[avoidance]``."""
    arm, av = scenario.arm, scenario.avoidance
    avoidance = (
        AvoidanceSpec(d_ref_m=av.d_ref_m, gain_per_s=av.gain_per_s, damping_m=av.damping_m)
        if av.enabled
        else None
    )
    return ArmControllerSpec(
        control_hz=arm.control_hz,
        camera_hz=arm.camera_hz,
        impedance=ImpedanceGains(
            M_p=arm.M_p, D_p=arm.D_p, K_p=arm.K_p, M_o=arm.M_o, D_o=arm.D_o, K_o=arm.K_o
        ),
        estimator=arm.estimator,  # type: ignore[arg-type]
        contact_stiffness_npm=arm.surface_stiffness_npm,
        avoidance=avoidance,
    )


class ArmWorldLike(ArmSensing, Protocol):
    """What this node needs of a world (``zenoh_teleop.common.sim.arm.ArmWorld`` has it)."""

    @property
    def time_s(self) -> float: ...

    def surface_pose(self) -> Array: ...

    def link_positions(self) -> Array: ...

    def settle(self) -> None: ...

    def set_joint_torques(self, tau: Array) -> None: ...

    def step(self, n: int = 1) -> None: ...

    def close(self) -> None: ...


class ArmSlaveNode(EndpointNode):
    """The slave node with paper B's arm. Owns its world; call :meth:`close` when done."""

    def __init__(
        self,
        sid: str,
        scenario: Scenario,
        world: ArmWorldLike,
        wall_clock: Callable[[], float],
        telemetry: TelemetrySink | None = None,
    ) -> None:
        arm, run = scenario.arm, scenario.run
        if run.physics_hz / arm.control_hz != round(run.physics_hz / arm.control_hz):
            raise ConfigError(
                f"arm.control_hz = {arm.control_hz}: run.physics_hz = {run.physics_hz} must be "
                "an integer multiple of it"
            )
        self.role, self.peer_role = "slave", "master"
        self.scenario = scenario
        self.world = world
        self._wall = wall_clock
        self._telemetry = telemetry
        self.dt_s = 1.0 / arm.control_hz
        self.substeps = round(run.physics_hz / arm.control_hz)
        self.telemetry_period_s = 1.0 / run.telemetry_hz
        self._next_row_s = 0.0
        self._scale = arm.motion_scale
        self._home_o = np.array(arm.tool_home_o, dtype=float)
        self._q0 = -np.array(scenario.initial.master_p_co, dtype=float)
        zx, zy, zz = (float(z) for z in scenario.initial.slave_zeta_co)
        self._zeta = (zx, zy, zz)
        w = self.world
        # Before its first step the F/T sensor has no sample, which after the tool-weight
        # compensation reads as a 2.9 N contact (it moved the EKF by cm): settle first.
        w.settle()
        self._t0_s = w.time_s  # node time starts after that settling step
        g_wo0 = w.surface_pose()  # the setup's nominal surface pose: the EKF's prior
        self._surface_true = (_rotation_rows(g_wo0), tuple(g_wo0[:3, 3].tolist()))
        rng = np.random.default_rng([run.seed, 3])
        self.controller = ArmController(
            arm_controller_spec(scenario), ArmSensingInfo.from_sensing(w), g_wo0, rng
        )
        # hold the start orientation relative to the surface; start at home
        R_ot = g_wo0[:3, :3].T @ w.tool_pose()[:3, :3]
        self.reference = FrameState(self._home_o, quat_from_matrix(R_ot))
        self.human = HumanInput()
        self.counters = NodeCounters()
        self.camera_snapshots: list[CameraSnapshot] = []
        self._own = self._channel_state(self.controller.estimate.plan, None)
        M_p, M_o = arm.M_p, arm.M_o
        self.endpoint = CouplingEndpoint(
            "slave",
            sid,
            scenario,
            M_p[0] / self._scale**2,
            (M_o[0], M_o[1], M_o[2]),
            arm.control_hz,
            wall_clock,
            self._own,
        )
        self.endpoint.torque_used = False  # the tool's orientation is not teleoperated
        self.last_command: ArmCommand | None = None
        self._view_gate: DueGate | None = None
        self._external = Wrench(np.zeros(3), np.zeros(3))

    @property
    def t_s(self) -> float:
        """Node time (s): physics time since the settling step."""
        return self.world.time_s - self._t0_s

    @property
    def status_p_co(self) -> Floats:
        return self._own.p_co

    def report_extra(self) -> dict[str, object]:
        h = self.human
        return {
            "human": {"accepted": h.accepted, "rejected": h.rejected, "last_error": h.last_error},
            "contacts_gated": self.controller.contacts_gated,
        }

    def side_inputs(self) -> Mapping[str, Callable[[object, float], object]]:
        """Streams besides the peer's state this node takes (``teleop/<sid>/<name>``)."""
        return {"human": self.human.deliver}

    def stream_view(self, stream_hz: float) -> None:
        """Put the arm's frames for viewers on ``slave/arm`` at ``stream_hz`` (Hz of the node's
        clock; :mod:`zenoh_teleop.common.arm.arm_view_message`)."""
        self._view_gate = DueGate(stream_hz)

    def side_outputs(self) -> Mapping[str, Callable[[], bytes | None]]:
        return {} if self._view_gate is None else {"slave/arm": self._view_payload}

    def _view_payload(self) -> bytes | None:
        cmd, gate = self.last_command, self._view_gate
        if cmd is None or gate is None or not gate.take(self.t_s):
            return None
        w = self.world
        return encode_arm_view(
            ArmViewMessage(
                t_wall_s=self._wall(),
                t_sim_s=self.t_s,
                g_w_tool=w.tool_pose(),
                g_w_surface_est=cmd.g_wo,
                g_w_surface_true=w.surface_pose(),
                links_p_w=w.link_positions(),
            )
        )

    def _channel_state(self, plan: PlanFrame, cmd: ArmCommand | None) -> RobotState:
        """Channel coordinates of the compliant frame in the ``plan``'s object frame (the home
        pose before the first tick): ``q = q_0 + s R_map (R_ow (p_c - o) - p_home)``,
        ``q̇ = s R_map R_ow v_c``."""
        R_wo = _rows3(plan.R)
        if cmd is None:
            (px, py, pz), (vx, vy, vz) = self._home_o.tolist(), (0.0, 0.0, 0.0)
        else:
            compliant = cmd.compliant.floats
            (cx, cy, cz), (ox, oy, oz) = compliant.p, plan.o
            px, py, pz = _transpose_apply(R_wo, cx - ox, cy - oy, cz - oz)
            vx, vy, vz = _transpose_apply(R_wo, *compliant.v)
        s = self._scale
        hx, hy, hz = self._home_o.tolist()
        dx, dy, dz = _apply(_R_MAP, px - hx, py - hy, pz - hz)
        q0x, q0y, q0z = self._q0.tolist()
        wx, wy, wz = _apply(_R_MAP, vx, vy, vz)
        p_co = (-(q0x + s * dx), -(q0y + s * dy), -(q0z + s * dz))
        return RobotState(p_co, self._zeta, (s * wx, s * wy, s * wz), _ZEROS)

    def tick(self) -> bytes:
        """One control period; returns the encoded outgoing state message."""
        t = self.t_s
        own = self._own
        control = self.endpoint.control(own, self.dt_s)
        R_wo = _rows3(self.controller.estimate.plan.R)  # the plan's, before this step
        s = self._scale
        # f_w = s R_wo R_mapᵀ f_q
        fx, fy, fz = _apply(R_wo, *_transpose_apply(_R_MAP, *as_vec3(control.force)))
        extra = (s * fx, s * fy, s * fz, 0.0, 0.0, 0.0)
        cmd = self.controller.step(t, self.world, self.reference, extra, self.human.capsules())
        self.world.set_joint_torques(cmd.tau)
        self.world.step(self.substeps)
        self.last_command = cmd
        if cmd.ekf_updated:
            self.counters.frames += 1
            ekf = self.controller.ekf
            if ekf is not None and ekf.innovation_stats.features_used == 0:
                self.counters.frames_without_features += 1
        self.counters.ticks += 1
        # f_q = R_map R_ow h / s
        hx, hy, hz = _apply(_R_MAP, *_transpose_apply(R_wo, *cmd.h_w[:3].tolist()))
        self._external = Wrench((hx / s, hy / s, hz / s), _ZEROS)
        self._own = self._channel_state(cmd.plan, cmd)
        self.endpoint.check_stability(t, own)
        if self._telemetry is not None and t + 1e-9 >= self._next_row_s:
            self._next_row_s += self.telemetry_period_s
            self._telemetry(self._row(t, own, cmd))
        return self.endpoint.message(t, own, self._external)

    def _row(self, t: float, own: RobotState, cmd: ArmCommand) -> dict[str, object]:
        R_true, (ox, oy, oz) = self._surface_true  # the surface is static
        nx, ny, nz = R_true[0][2], R_true[1][2], R_true[2][2]
        tool = self.world.tool_pose()[:3, 3].tolist()
        px, py, pz = _transpose_apply(R_true, tool[0] - ox, tool[1] - oy, tool[2] - oz)
        hx, hy, hz = self._home_o.tolist()
        dx, dy, dz = _apply(_R_MAP, px - hx, py - hy, pz - hz)
        (q0x, q0y, q0z), s = self._q0.tolist(), self._scale
        (_, _, ex, ox_est), (_, _, ey, oy_est), (_, _, ez, oz_est), _ = cmd.g_wo.tolist()
        fx, fy, fz, mx, my, mz = cmd.h_w.tolist()
        cos_normal = ex * nx + ey * ny + ez * nz
        av = cmd.avoidance
        ekf = self.controller.ekf
        return {
            "t": t,
            "wall": self._wall(),
            "p_co": [float(x) for x in own.p_co],
            "zeta_co": [float(x) for x in own.zeta_co],
            "p_co_true": [-(q0x + s * dx), -(q0y + s * dy), -(q0z + s * dz)],
            "zeta_co_true": list(self._zeta),
            "f_ext": [float(x) for x in self._external.force],
            "tau_ext": [0.0, 0.0, 0.0],
            "n_features": ekf.innovation_stats.features_used if ekf is not None else 0,
            "tool_p_w": tool,
            "compliant_p_w": cmd.compliant.p.tolist(),
            "f_contact_w": [fx, fy, fz],
            "m_contact_w": [mx, my, mz],
            "normal_force_n": fx * nx + fy * ny + fz * nz,
            "in_contact": int(cmd.in_contact),
            "surface_offset_err_m": nx * (ox_est - ox) + ny * (oy_est - oy) + nz * (oz_est - oz),
            "surface_normal_err_rad": math.acos(max(-1.0, min(1.0, cos_normal))),
            "human_distance_m": av.min_distance_m,
            "avoidance_active": int(av.active),
            "human_stale": int(self.human.stale(self._wall())),
            "step_us": cmd.step_us,
            "ekf_us": math.nan if cmd.ekf_us is None else cmd.ekf_us,
            **self.endpoint.telemetry_columns(own),
        }

    def close(self) -> None:
        self.world.close()


def build_arm_slave(
    scenario: Scenario,
    sid: str,
    wall_clock: Callable[[], float],
    telemetry: TelemetrySink | None = None,
    image_stream: Any = None,
) -> ArmSlaveNode:
    """The arm slave of a scenario with ``[robot] slave = "arm"``; with an ``image_stream``
    (real time: its ``stream_hz``) it also streams its frames for viewers."""
    from zenoh_teleop.common.sim.arm import ArmWorld

    spec = arm_world_spec(scenario)
    world = ArmWorld(spec, np.random.default_rng([scenario.run.seed, 4]))
    try:
        node = ArmSlaveNode(sid, scenario, world, wall_clock, telemetry)
        if image_stream is not None and image_stream.stream_hz > 0:
            node.stream_view(image_stream.stream_hz)
        return node
    except Exception:
        world.close()
        raise
