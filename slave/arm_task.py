"""Standalone (non-teleoperated) tasks of paper B's slave arm: the press task, straight tool
paths past a scripted human, and their time series and timing statistics.

:func:`run_arm_task` closes the loop ``ArmController.step -> ArmWorld.set_joint_torques ->
ArmWorld.step`` at the world's physics rate for a plan in the object frame;
:func:`run_press_task` builds paper B's press task (Section 6.1) for the arm world: the tool
starts where it is, rests ``settle_s`` while the EKF converges, then approaches the surface
centre, presses ``depth_m`` along the *estimated* inward normal with the trapezoidal profile,
holds and retreats (:func:`common.arm.trajectory.press_task_plan`). :func:`line_plan_world` makes
a world-frame straight path (the avoidance case).

Frames: world "w" of :mod:`common.sim.arm` (z up), object "o" = the surface frame, z_o its
outward normal, so the press goes along ``-z_o``; the tool is held normal to the surface
(tool z = ``-z_o``). Recorded series are sampled every control tick, before the physics step
the command is applied to. Units SI; timings in µs (wall clock of this process).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from zenoh_teleop.common.arm.controller import (
    ArmController,
    ArmControllerSpec,
    ArmSensingInfo,
    Reference,
)
from zenoh_teleop.common.arm.ft_sensor import FtNoise
from zenoh_teleop.common.arm.human import ScriptedHuman
from zenoh_teleop.common.arm.impedance import ImpedanceGains
from zenoh_teleop.common.arm.skeleton import Capsule
from zenoh_teleop.common.arm.trajectory import (
    FrameState,
    Hold,
    ObjectFramePlan,
    Phase,
    PiecewisePath,
    PressTaskConfig,
    TrapezoidalSegment,
    press_task_plan,
)
from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.geometry import Array, inverse, make_pose, so3_exp, so3_log
from zenoh_teleop.common.math.quaternion import quat_from_matrix
from zenoh_teleop.common.math.stats import median_p99_dict
from zenoh_teleop.common.sim.arm import ArmWorld, ArmWorldSpec

# tool z along -z_o, tool x along -x_o: a half turn about y_o (the arm world's home pose)
TOOL_NORMAL_Q_OT = (0.0, 0.0, 1.0, 0.0)


class ArmTaskError(ConfigError):
    """A task argument is out of its allowed range."""


def _percentiles(values: Sequence[float] | Array) -> dict[str, float]:
    arr = np.asarray(values, dtype=float)
    peak = float(arr.max()) if arr.size else math.nan
    return {**median_p99_dict(arr), "max": peak, "n": int(arr.size)}


@dataclass(frozen=True, eq=False)
class ArmTaskResult:
    """Time series of one run, one row per control tick (world frame, SI units).

    ``normal_force_n``: the measured contact force's component along the TRUE outward normal
    (> 0 while pressing);
    ``contact_moment_nm`` (n, 3): measured moment about the tip (N·m); ``tool_p``,
    ``planned_p``, ``compliant_p`` (n, 3) m; ``depth_m``: tip depth below the true surface;
    ``planned_depth_m``: the reference's depth below it; ``plane_offset_error_m``: height of
    the estimated plane above the true one at the tool tip (along the true normal);
    ``plane_normal_error_rad``; ``estimate_position_error_m`` and
    ``estimate_rotation_error_rad``: distance of the estimated object origin and angle of the
    estimated rotation from the true ones; ``min_human_distance_m`` (inf without a human);
    ``avoidance_active``; ``in_contact``; ``hybrid_weight``; ``tau`` (n, 7) N·m;
    ``step_us`` controller, ``world_us`` physics step, ``ekf_us`` one entry per EKF update.
    ``phases``: start time (s) of each plan phase.
    """

    t: Array
    normal_force_n: Array
    contact_moment_nm: Array
    tool_p: Array
    planned_p: Array
    compliant_p: Array
    depth_m: Array
    planned_depth_m: Array
    plane_offset_error_m: Array
    plane_normal_error_rad: Array
    estimate_position_error_m: Array
    estimate_rotation_error_rad: Array
    min_human_distance_m: Array
    avoidance_active: Array
    in_contact: Array
    hybrid_weight: Array
    tau: Array
    step_us: Array
    world_us: Array
    ekf_us: Array
    phases: dict[str, float] = field(default_factory=dict)

    def window(self, t0: float, t1: float) -> NDArray[np.bool_]:
        """Boolean mask of the ticks with ``t0 <= t < t1``."""
        mask: NDArray[np.bool_] = (self.t >= t0) & (self.t < t1)
        return mask

    def mean(self, name: str, t0: float, t1: float) -> float:
        """Mean of the scalar series ``name`` over ``[t0, t1)`` s (the norm of the mean for a
        vector series)."""
        values = getattr(self, name)[self.window(t0, t1)]
        m = np.mean(values, axis=0)
        return float(np.linalg.norm(m)) if values.ndim > 1 else float(m)

    def timing_stats(self) -> dict[str, dict[str, float]]:
        """Median, p99 and max (µs) of the controller step, the physics step, both, and the
        EKF update."""
        return {
            "controller_step_us": _percentiles(self.step_us),
            "world_step_us": _percentiles(self.world_us),
            "tick_us": _percentiles(self.step_us + self.world_us),
            "ekf_update_us": _percentiles(self.ekf_us),
        }


def offset_pose(g: Array, translation_m: Sequence[float], rotvec_rad: Sequence[float]) -> Array:
    """``g`` moved by a world translation and turned by a world rotation vector about its own
    origin (an initial estimate error)."""
    R = so3_exp(np.asarray(rotvec_rad, dtype=float)) @ g[:3, :3]
    return make_pose(R, g[:3, 3] + np.asarray(translation_m, dtype=float))


def arm_press_config(**overrides: object) -> PressTaskConfig:
    """Paper B's press task in the arm world's surface frame: start 5 cm above the surface
    centre, 1 cm stand-off, 5 mm deep along ``-z_o``, 0.05 / 0.01 m/s, 0.05 m/s², hold 2 s,
    tool normal to the surface. Keyword overrides go to :class:`PressTaskConfig`."""
    kwargs: dict[str, object] = {
        "start_o": (0.0, 0.0, 0.05),
        "contact_o": (0.0, 0.0, 0.0),
        "inward_o": (0.0, 0.0, -1.0),
        "q_ot": TOOL_NORMAL_Q_OT,
    }
    kwargs.update(overrides)
    return PressTaskConfig(**kwargs)  # type: ignore[arg-type]


def press_plan(cfg: PressTaskConfig, settle_s: float, step_press: bool = False) -> ObjectFramePlan:
    """:func:`press_task_plan` after a ``settle`` hold at ``start_o``; with ``step_press`` the
    press is a step from the stand-off to the goal instead of the trapezoid (to show the
    impact spike the ramp avoids)."""
    base = press_task_plan(cfg)
    phases: list[Phase] = [Hold(cfg.start_o, settle_s), *base.path.phases]
    names = ["settle", *base.path.names]
    if step_press:
        k = names.index("press")
        goal = cfg.goal_point()
        phases[k] = Hold(goal, 0.0)
        # hold at the goal for the press phase's former duration: same timeline, a step
        phases[k + 1] = Hold(goal, base.path.phases[1].duration_s + cfg.hold_s)
    return ObjectFramePlan(PiecewisePath(phases, names), cfg.q_ot)


def line_plan_world(
    start_w: Sequence[float],
    goal_w: Sequence[float],
    speed_m_s: float,
    accel_m_s2: float,
    g_wo: Array,
    R_wt: Array,
    settle_s: float = 0.2,
    hold_s: float = 1.0,
) -> ObjectFramePlan:
    """A straight tool path between world points, held orientation ``R_wt``, as a plan in the
    object frame of ``g_wo`` (phases ``settle, move, hold``)."""
    g_ow = inverse(g_wo)
    a = g_ow[:3, :3] @ np.asarray(start_w, dtype=float) + g_ow[:3, 3]
    b = g_ow[:3, :3] @ np.asarray(goal_w, dtype=float) + g_ow[:3, 3]
    path = PiecewisePath(
        [Hold(a, settle_s), TrapezoidalSegment(a, b, speed_m_s, accel_m_s2), Hold(b, hold_s)],
        ["settle", "move", "hold"],
    )
    return ObjectFramePlan(path, quat_from_matrix(g_ow[:3, :3] @ R_wt))


def run_arm_task(
    world_spec: ArmWorldSpec,
    controller_spec: ArmControllerSpec,
    plan: ObjectFramePlan,
    *,
    duration_s: float | None = None,
    seed: int = 0,
    g_wo_initial: Array | None = None,
    human: ScriptedHuman | None = None,
    reference: Reference | None = None,
    wrench_extra: Array | None = None,
) -> ArmTaskResult:
    """Run ``plan`` for ``duration_s`` (default: the plan's length); with ``reference`` (an
    object-frame frame, e.g. a teleop target) and ``wrench_extra`` that is tracked instead, the
    plan then only fixes the default duration and the phase times.

    ``g_wo_initial``: the controller's initial object estimate (default: the true surface
    pose). ``seed`` seeds the F/T noise and the pixel noise.
    """
    if world_spec.physics_hz != controller_spec.control_hz:
        raise ArmTaskError(
            f"controller control_hz={controller_spec.control_hz} must equal the world's "
            f"physics_hz={world_spec.physics_hz}"
        )
    length = plan.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(length) and 0.0 < length <= 3600.0):
        raise ArmTaskError(f"duration_s={duration_s!r}: must be in (0, 3600] s")
    rng = np.random.default_rng(seed)
    with ArmWorld(world_spec, np.random.default_rng(rng.integers(2**63))) as world:
        g_true = world.surface_pose()
        n_true = g_true[:3, 2]
        d_true = float(n_true @ g_true[:3, 3])
        g0 = g_true if g_wo_initial is None else np.asarray(g_wo_initial, dtype=float)
        info = ArmSensingInfo.from_sensing(world)
        ctl = ArmController(controller_spec, info, g0, np.random.default_rng(rng.integers(2**63)))
        world.settle()  # the F/T sensor has no sample before the first step
        dt = world.dt_s
        n = round(length / dt)
        rec = _Recorder(n)
        static_human: tuple[Capsule, ...] = ()
        moving = human is not None and human.slide_axis is not None and human.slide_speed_m_s
        if human is not None and not moving:
            static_human = human.skeleton_at(0.0).segments
        ref: Reference = plan if reference is None else reference
        timer = time.perf_counter_ns
        for k in range(n):
            t = k * dt
            caps = human.skeleton_at(t).segments if moving and human is not None else static_human
            cmd = ctl.step(t, world, ref, wrench_extra=wrench_extra, human=caps)
            p_tip = world.tool_pose()[:3, 3].copy()  # the state the command was computed from
            world.set_joint_torques(cmd.tau)
            t1 = timer()
            world.step()
            world_us = (timer() - t1) * 1e-3
            below = p_tip - (float(n_true @ p_tip) - d_true) * n_true  # on the true plane
            R_est = cmd.g_wo[:3, :3]
            n_est = R_est @ info.surface_normal_o
            d_est = float(n_est @ cmd.g_wo[:3, 3])
            rec.row(
                k,
                t=t,
                normal_force_n=float(n_true @ cmd.h_w[:3]),
                contact_moment_nm=cmd.h_w[3:],
                tool_p=p_tip,
                planned_p=cmd.planned.p,
                compliant_p=cmd.compliant.p,
                depth_m=d_true - float(n_true @ p_tip),
                planned_depth_m=d_true - float(n_true @ cmd.planned.p),
                plane_offset_error_m=(d_est - float(n_est @ below)) / float(n_est @ n_true),
                plane_normal_error_rad=math.acos(min(1.0, float(n_est @ n_true))),
                estimate_position_error_m=float(np.linalg.norm(cmd.g_wo[:3, 3] - g_true[:3, 3])),
                estimate_rotation_error_rad=float(
                    np.linalg.norm(so3_log(g_true[:3, :3].T @ cmd.g_wo[:3, :3]))
                ),
                min_human_distance_m=cmd.avoidance.min_distance_m,
                avoidance_active=cmd.avoidance.active,
                in_contact=cmd.in_contact,
                hybrid_weight=cmd.hybrid_weight,
                tau=cmd.tau,
                step_us=cmd.step_us,
                world_us=world_us,
            )
            if cmd.ekf_us is not None:
                rec.ekf.append(cmd.ekf_us)
    phases = {name: plan.path.phase_start_s(name) for name in plan.path.names}
    return rec.result(phases)


def run_press_task(
    world_spec: ArmWorldSpec,
    controller_spec: ArmControllerSpec,
    task: PressTaskConfig | None = None,
    *,
    seed: int = 0,
    settle_s: float = 0.5,
    estimate_error_m: Sequence[float] = (0.0, 0.0, 0.0),
    estimate_error_rotvec_rad: Sequence[float] = (0.0, 0.0, 0.0),
    until: str | None = "release",
    step_press: bool = False,
    human: ScriptedHuman | None = None,
) -> ArmTaskResult:
    """Paper B's press task (module docstring) from the world's initial arm pose.

    ``task`` defaults to :func:`arm_press_config` with ``start_o`` replaced by the tool's
    initial position seen through the initial estimate (so the reference starts on the tool).
    The initial estimate is the true surface pose offset by ``estimate_error_*``. The run
    stops at the start of phase ``until`` (None: the whole plan).
    """
    with ArmWorld(world_spec, np.random.default_rng(0)) as probe:
        g_true = probe.surface_pose()
        p_tool = probe.tool_pose()[:3, 3].copy()
    g0 = offset_pose(g_true, estimate_error_m, estimate_error_rotvec_rad)
    if task is None:
        g_ow = inverse(g0)
        start = g_ow[:3, :3] @ p_tool + g_ow[:3, 3]
        task = arm_press_config(start_o=tuple(float(x) for x in start))
    plan = press_plan(task, settle_s, step_press=step_press)
    duration = plan.duration_s if until is None else plan.path.phase_start_s(until)
    return run_arm_task(
        world_spec,
        controller_spec,
        plan,
        duration_s=duration,
        seed=seed,
        g_wo_initial=g0,
        human=human,
    )


def bench_arm_tick(
    seconds: float = 5.0, *, seed: int = 0, push_n: float = 30.0, warmup_ticks: int = 100
) -> dict[str, Any]:
    """Per-tick cost of the slave arm node's control path, ``ArmController.step`` followed by
    ``ArmWorld.step``, in a tight (unpaced) loop of ``seconds`` of simulated time at 1 kHz.

    The setup is that of the teleoperated ``arm-contact`` scenario: translational spring off
    (``K_p = 0``, the compliant frame an admittance), fused EKF at 26 Hz with the surface's
    46000 N/m, the node's F/T noise (0.2 N, 0.01 N·m), the reference held 2 cm above the
    surface centre in the estimated object frame, and a ``wrench_extra`` (the coupling force)
    of ``push_n`` N into the surface ramped in over 0.5 s, so frames fuse contact rows too.

    Returns timings in µs (median, p99, max, n; the first ``warmup_ticks`` ticks left out):
    ``controller_step_us``, ``world_step_us``, ``tick_us`` (their sum), ``ekf_update_us``
    (``ArmCommand.ekf_us``: the EKF's predict + update per frame, the predict being done the
    tick before), ``ekf_tick_us`` (ticks that fuse a frame) and ``prepare_tick_us`` (the
    ticks before them); ``over_1000us_fraction`` of ticks whose tick time exceeds the 1 ms
    period; ``frames`` fused and ``contact_frames`` among them with contact rows.
    """
    if not (math.isfinite(seconds) and 0.0 < seconds <= 600.0):
        raise ArmTaskError(f"seconds={seconds!r}: must be in (0, 600] s")
    world_spec = ArmWorldSpec(ft_noise=FtNoise(force_std_n=0.2, torque_std_nm=0.01))
    controller_spec = ArmControllerSpec(
        impedance=ImpedanceGains(K_p=(0.0, 0.0, 0.0)),
        estimator="fused",
        contact_stiffness_npm=world_spec.surface.stiffness_npm,
    )
    rng = np.random.default_rng(seed)
    timer = time.perf_counter_ns
    with ArmWorld(world_spec, np.random.default_rng(rng.integers(2**63))) as world:
        world.settle()  # as the node: before the F/T sensor is read
        g_wo = world.surface_pose()
        info = ArmSensingInfo.from_sensing(world)
        ctl = ArmController(controller_spec, info, g_wo, np.random.default_rng(rng.integers(2**63)))
        q_ot = quat_from_matrix(g_wo[:3, :3].T @ world.tool_pose()[:3, :3])
        reference = FrameState(np.array([0.0, 0.0, 0.02]), q_ot)
        n = round(seconds * controller_spec.control_hz)
        dt = world.dt_s
        step_us, world_us = np.zeros(n), np.zeros(n)
        frame_ticks: list[int] = []
        ekf_us: list[float] = []
        contact_frames = 0
        extra = np.zeros(6)
        for k in range(n):
            extra[2] = -push_n * min(1.0, k * dt / 0.5)
            t0 = timer()
            cmd = ctl.step(k * dt, world, reference, extra)
            t1 = timer()
            world.set_joint_torques(cmd.tau)
            world.step()
            t2 = timer()
            step_us[k], world_us[k] = (t1 - t0) * 1e-3, (t2 - t1) * 1e-3
            if cmd.ekf_us is not None:
                frame_ticks.append(k)
                ekf_us.append(cmd.ekf_us)
                ekf = ctl.ekf
                contact_frames += int(ekf is not None and ekf.innovation_stats.contact_used)
    tick_us = step_us + world_us
    keep = np.arange(n) >= warmup_ticks
    frames = np.array([k for k in frame_ticks if k >= warmup_ticks], dtype=int)
    before = frames[frames > warmup_ticks] - 1
    return {
        "controller_step_us": _percentiles(step_us[keep]),
        "world_step_us": _percentiles(world_us[keep]),
        "tick_us": _percentiles(tick_us[keep]),
        "ekf_update_us": _percentiles(
            [us for k, us in zip(frame_ticks, ekf_us, strict=True) if k >= warmup_ticks]
        ),
        "ekf_tick_us": _percentiles(tick_us[frames]),
        "prepare_tick_us": _percentiles(tick_us[before]),
        "over_1000us_fraction": float(np.mean(tick_us[keep] > 1000.0)) if keep.any() else 0.0,
        "frames": len(frame_ticks),
        "contact_frames": contact_frames,
    }


class _Recorder:
    """Preallocated per-tick arrays of :class:`ArmTaskResult`."""

    _VECTORS: ClassVar[dict[str, int]] = {
        "tool_p": 3,
        "planned_p": 3,
        "compliant_p": 3,
        "contact_moment_nm": 3,
        "tau": 7,
    }
    _FLAGS: ClassVar[tuple[str, ...]] = ("avoidance_active", "in_contact")

    def __init__(self, n: int) -> None:
        self.n = n
        self.data: dict[str, Array] = {}
        for name in (
            "t", "normal_force_n", "depth_m", "planned_depth_m",
            "plane_offset_error_m", "plane_normal_error_rad", "estimate_position_error_m",
            "estimate_rotation_error_rad", "min_human_distance_m",
            "hybrid_weight", "step_us", "world_us",
        ):  # fmt: skip
            self.data[name] = np.zeros(n)
        for name, size in self._VECTORS.items():
            self.data[name] = np.zeros((n, size))
        for name in self._FLAGS:
            self.data[name] = np.zeros(n, dtype=bool)
        self.ekf: list[float] = []

    def row(self, k: int, **values: Any) -> None:
        for name, value in values.items():
            self.data[name][k] = value

    def result(self, phases: dict[str, float]) -> ArmTaskResult:
        return ArmTaskResult(ekf_us=np.array(self.ekf), phases=phases, **self.data)
