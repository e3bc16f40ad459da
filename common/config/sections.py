"""The scenario's sections (one frozen dataclass per TOML table) and :class:`Scenario`.

Units are SI; matrices are given as diagonals (a list of 3, or 6 for the observer gain) or as
one scalar for all axes. Each field's range and meaning are in its ``num_field``/``choice_field``.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.config.fields import (
    Section,
    Vec3,
    Vec6,
    choice_field,
    coerce,
    num_field,
    to_plain,
)


@dataclass(frozen=True)
class RunConfig(Section):
    name: ClassVar[str] = "run"
    duration_s: float = num_field(0.01, 86400.0, "simulated duration of the run (s)", 60.0)
    control_hz: float = num_field(10.0, 5000.0, "control rate of each node (Hz)", 500.0)
    physics_hz: float = num_field(100.0, 20000.0, "physics rate of each world (Hz)", 1000.0)
    telemetry_hz: float = num_field(1.0, 1000.0, "telemetry rows per second per node", 100.0)
    seed: int = num_field(0, 2**31 - 1, "seed of every random source (noise, link)", 0)
    steady_window_s: float = num_field(
        0.1, 600.0, "window at the end averaged as steady state", 1.0
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"run.physics_hz = {self.physics_hz}: must be an integer multiple of "
                f"run.control_hz = {self.control_hz}"
            )


@dataclass(frozen=True)
class RobotConfig(Section):
    name: ClassVar[str] = "robot"
    mass_kg: float = num_field(1e-3, 1e4, "mass of each robot (kg)", 1.0)
    inertia: Vec3 = num_field(1e-5, 1e4, "diagonal body inertia (kg m^2)", (1.0, 1.0, 1.0))
    slave: str = choice_field(
        ("quadrotor", "arm"),
        "the slave robot: paper A's eye-in-hand quadrotor, or paper B's torque-controlled arm "
        "(sections [arm], [avoidance], [human])",
        "quadrotor",
    )


@dataclass(frozen=True)
class CameraConfig(Section):
    name: ClassVar[str] = "camera"
    mode: str = choice_field(
        ("analytic", "rendered"),
        "features from projecting the target's points (analytic) or from rendered images with "
        "ArUco detection (rendered)",
        "analytic",
    )
    rate_hz: float = num_field(1.0, 1000.0, "feature (frame) rate (Hz)", 30.0)
    noise_px: float = num_field(0.0, 50.0, "std of Gaussian noise on feature points (px)", 0.0)
    width: int = num_field(16, 4096, "image width (px)", 160)
    height: int = num_field(16, 4096, "image height (px)", 120)
    vertical_fov_deg: float = num_field(5.0, 170.0, "vertical field of view (deg)", 70.0)
    image_noise_std: float = num_field(0.0, 255.0, "rendered: grey-level noise std (0-255)", 0.0)
    distortion: tuple[float, float, float, float, float] = num_field(
        -10.0, 10.0, "rendered: lens distortion k1, k2, p1, p2, k3 (OpenCV)", (0.0,) * 5
    )
    calibration_error_focal: float = num_field(
        -0.5, 0.5, "relative focal-length error of the intrinsics given to the observer", 0.0
    )
    calibration_error_principal_px: tuple[float, float] = num_field(
        -100.0, 100.0, "principal-point error (du, dv) given to the observer (px)", (0.0, 0.0)
    )
    snapshots: int = num_field(0, 16, "rendered: camera frames saved to plots/camera_<role>.png", 4)
    stream_hz: float = num_field(
        0.0, 60.0, "viewer stream teleop/<sid>/<role>/image (Hz; 0 = off)", 10.0
    )
    worker: bool = field(
        default=True,
        metadata={
            "doc": "rendered: render and detect in a camera process beside the control loop "
            "(frames one period late, like a real camera); false renders inside the tick"
        },
    )


@dataclass(frozen=True)
class TargetConfig(Section):
    name: ClassVar[str] = "target"
    points_m: tuple[tuple[float, ...], ...] = num_field(
        -10.0,
        10.0,
        "analytic camera: feature points [x, y] in the target plane (m)",
        (
            (-0.4, -0.4),
            (0.4, -0.4),
            (0.4, 0.4),
            (-0.4, 0.4),
            (-0.2, -0.1),
            (0.2, -0.1),
            (0.2, 0.1),
            (-0.2, 0.1),
        ),
        rows=2,
    )
    marker_dictionary: str = field(
        default="DICT_4X4_50", metadata={"doc": "rendered camera: ArUco dictionary"}
    )
    marker_ids: tuple[int, ...] = num_field(
        0, 1000, "rendered camera: marker ids", (0, 1, 2, 3), int_list=True
    )
    marker_centers_m: tuple[tuple[float, ...], ...] = num_field(
        -10.0,
        10.0,
        "rendered camera: marker centres [x, y] (m), one per id",
        ((-0.3, -0.3), (0.3, -0.3), (0.3, 0.3), (-0.3, 0.3)),
        rows=2,
    )
    marker_size_m: float = num_field(0.01, 10.0, "rendered camera: marker side (m)", 0.45)

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.points_m) < 4:
            raise ConfigError(f"target.points_m has {len(self.points_m)} points: need at least 4")
        if len(self.marker_ids) != len(self.marker_centers_m):
            raise ConfigError(
                f"target.marker_ids has {len(self.marker_ids)} ids but target.marker_centers_m "
                f"{len(self.marker_centers_m)} centres: give one centre per id"
            )


@dataclass(frozen=True)
class ObserverConfig(Section):
    name: ClassVar[str] = "observer"
    K_e: Vec6 = num_field(0.0, 1e4, "observer gain diag K_e (1/s)", (20.0,) * 6)
    initial_error_p: Vec3 = num_field(
        -10.0, 10.0, "initial estimate minus truth, position (m)", (0.0,) * 3
    )
    initial_error_zeta: Vec3 = num_field(
        -1.0, 1.0, "initial estimate error, rotation vector (rad)", (0.0,) * 3
    )
    min_points: int = num_field(4, 1000, "fewest points for a correction", 4)
    velocity: str = choice_field(
        ("recovered", "measured"),
        "velocities for the controller: recovered from the estimate's rate (eqs. 18-19, 53) "
        "or the camera's measured body velocity (odometry/IMU)",
        "recovered",
    )


@dataclass(frozen=True)
class ControlConfig(Section):
    name: ClassVar[str] = "control"
    law: str = choice_field(
        ("paper", "damping", "wave", "popc"),
        "bilateral coupling: the published law, P+d damping injection, wave variables, or "
        "time-domain passivity (common/coupling)",
        "paper",
    )
    attitude: str = choice_field(
        ("bilateral", "coordination"),
        "attitude law: bilateral (eqs. 16-17) or coordination (eqs. 38-39)",
        "bilateral",
    )
    K_p: Vec3 = num_field(0.0, 1e6, "position coupling stiffness (N/m)", (30.0,) * 3)
    K_v: Vec3 = num_field(0.0, 1e6, "position coupling damping (N s/m)", (10.0,) * 3)
    K_zeta: Vec3 = num_field(0.0, 1e6, "attitude coupling stiffness (N m/rad)", (5.0,) * 3)
    K_omega: Vec3 = num_field(
        0.0,
        1e6,
        "attitude damping (N m s/rad): relative (bilateral) or local (coordination)",
        (10.0,) * 3,
    )
    K_r: Vec3 = num_field(0.0, 1e6, "attitude coordination gain (N m)", (25.0,) * 3)
    damping_m: Vec3 = num_field(0.0, 1e6, "master local damping, both channels (SI)", (0.0,) * 3)
    damping_s: Vec3 = num_field(0.0, 1e6, "slave local damping, both channels (SI)", (0.0,) * 3)
    wave_b: Vec3 = num_field(1e-6, 1e6, "wave impedance, position channel (N s/m)", (10.0,) * 3)
    wave_b_rot: Vec3 = num_field(
        1e-6, 1e6, "wave impedance, attitude channel (N m s/rad)", (10.0,) * 3
    )
    drift_gain: Vec3 = num_field(0.0, 1e3, "wave position-drift correction rate (1/s)", (0.5,) * 3)
    popc_share: float = num_field(
        0.0, 1.0, "popc: share of a port's input energy granted to the peer's port", 0.5
    )
    popc_damping: Vec3 = num_field(
        0.0, 1e6, "popc: local damping of each port added to damping_m/s (SI)", (3.0,) * 3
    )
    damping_margin: float = num_field(
        1.0, 100.0, "damping law with damping_m/s = 0: this factor times its delay bound", 1.05
    )


@dataclass(frozen=True)
class EnvironmentConfig(Section):
    name: ClassVar[str] = "environment"
    K_sp: Vec3 = num_field(0.0, 1e7, "environment stiffness (N/m)", (10.0,) * 3)
    B_sp: Vec3 = num_field(0.0, 1e6, "environment damping (N s/m)", (0.0, 0.0, 1.0))
    K_sr: Vec3 = num_field(0.0, 1e7, "environment rotational stiffness (N m/rad)", (10.0,) * 3)
    B_sr: Vec3 = num_field(0.0, 1e6, "environment rotational damping (N m s/rad)", (0.0, 0.0, 1.0))
    rest_p_co: Vec3 | None = field(
        default=None,
        metadata={"lo": -100.0, "hi": 100.0, "doc": "contact rest position (m); default: initial"},
    )
    rest_zeta_co: Vec3 | None = field(
        default=None,
        metadata={"lo": -4.0, "hi": 4.0, "doc": "contact rest rotation vector; default: initial"},
    )

    @classmethod
    def from_table(cls, table: Mapping[str, Any], base: Any = None) -> Any:
        # rest_* default to None (= the slave's initial pose); coerce them as 3-vectors.
        table = dict(table)
        rest = {k: table.pop(k) for k in ("rest_p_co", "rest_zeta_co") if k in table}
        out = super().from_table(table, base)
        meta = {f.name: f.metadata for f in fields(cls)}
        values = {
            k: coerce(f"environment.{k}", v, (0.0, 0.0, 0.0), meta[k]) for k, v in rest.items()
        }
        return replace(out, **values)


@dataclass(frozen=True)
class OperatorConfig(Section):
    name: ClassVar[str] = "operator"
    profile: str = choice_field(
        ("constant", "step", "ramp", "sine", "piecewise", "live", "replay"),
        "time profile of the wrench; live: from teleop/<sid>/operator/input; replay: replay_file",
        "constant",
    )
    f_op: Vec3 = num_field(-1e4, 1e4, "operator force in the master body frame (N)", (0.0,) * 3)
    tau_op: Vec3 = num_field(
        -1e3, 1e3, "operator torque in the master body frame (N m)", (0.0,) * 3
    )
    start_s: float = num_field(0.0, 86400.0, "step/ramp start time (s)", 0.0)
    ramp_s: float = num_field(1e-3, 86400.0, "ramp duration (s)", 1.0)
    freq_hz: float = num_field(0.0, 100.0, "sine frequency (Hz)", 0.1)
    stop_s: float = num_field(0.0, 1e9, "the operator lets go at this time (s)", 1e9)
    points: tuple[tuple[float, ...], ...] = num_field(
        -1e4, 1e5, "piecewise-linear [t, fx, fy, fz, tx, ty, tz] rows", (), rows=7
    )
    # live operator input (profile = "live"; see common/bilateral/operator_wire.py)
    source: str = field(
        default="any", metadata={"doc": "accept input only from this src name ('any': all)"}
    )
    input_timeout_s: float = num_field(
        0.01, 10.0, "deadman: no fresh input this long -> zero (s)", 0.3
    )
    deadman_ramp_s: float = num_field(0.0, 10.0, "ramp to zero ending at input_timeout_s (s)", 0.1)
    max_force_n: float = num_field(0.0, 1e4, "limit of the applied operator force norm (N)", 20.0)
    max_torque_nm: float = num_field(
        0.0, 1e3, "limit of the applied operator torque norm (N m)", 5.0
    )
    scale: float = num_field(0.0, 100.0, "gain from the input wrench to the applied one", 1.0)
    axis_mask: Vec6 = num_field(
        0.0, 1.0, "factors on [fx, fy, fz, tx, ty, tz] of the input", (1.0,) * 6
    )
    replay_file: str = field(
        default="", metadata={"doc": "profile replay: a `teleop operator --record` file"}
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.profile == "piecewise":
            if len(self.points) < 1:
                raise ConfigError("operator.points: piecewise profile needs at least one row")
            times = [row[0] for row in self.points]
            if any(b <= a for a, b in itertools.pairwise(times)):
                raise ConfigError(f"operator.points: times {times} must increase strictly")
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", self.source):
            raise ConfigError(
                f"operator.source = {self.source!r}: must be 1..32 chars of [A-Za-z0-9_-]"
            )
        if self.profile == "replay" and not self.replay_file:
            raise ConfigError("operator.replay_file: profile replay needs a recording file")
        if self.deadman_ramp_s > self.input_timeout_s:
            raise ConfigError(
                f"operator.deadman_ramp_s = {self.deadman_ramp_s!r}: must be in "
                f"[0, input_timeout_s = {self.input_timeout_s!r}]"
            )


@dataclass(frozen=True)
class LinkConfig(Section):
    name: ClassVar[str] = "link"
    m2s_delay_s: float = num_field(0.0, 60.0, "master->slave one-way delay (s)", 0.0)
    s2m_delay_s: float = num_field(0.0, 60.0, "slave->master one-way delay (s)", 0.0)
    jitter_s: float = num_field(0.0, 10.0, "delay jitter, both directions (s)", 0.0)
    jitter_distribution: str = choice_field(
        ("uniform", "normal", "pareto", "paretonormal"), "jitter distribution (netem's)", "normal"
    )
    loss: float = num_field(0.0, 1.0, "Bernoulli loss probability, both directions", 0.0)
    duplicate: float = num_field(0.0, 1.0, "duplication probability, both directions", 0.0)


@dataclass(frozen=True)
class InitialConfig(Section):
    name: ClassVar[str] = "initial"
    master_p_co: Vec3 = num_field(
        -100.0, 100.0, "master's target position in camera (m)", (0.0, 0.0, 2.0)
    )
    master_zeta_co: Vec3 = num_field(-4.0, 4.0, "master's target rotation vector (rad)", (0.0,) * 3)
    slave_p_co: Vec3 = num_field(
        -100.0, 100.0, "slave's target position in camera (m)", (0.0, 0.0, 2.0)
    )
    slave_zeta_co: Vec3 = num_field(-4.0, 4.0, "slave's target rotation vector (rad)", (0.0,) * 3)


@dataclass(frozen=True)
class StabilityConfig(Section):
    name: ClassVar[str] = "stability"
    max_error_m: float = num_field(
        0.01, 1e4, "master-slave position gap declared divergent (m)", 20.0
    )
    max_speed_mps: float = num_field(0.01, 1e4, "robot speed declared divergent (m/s)", 20.0)
    window_s: float = num_field(0.1, 600.0, "window of the energy-growth test (s)", 4.0)
    growth_factor: float = num_field(1.01, 1e6, "energy growth per window called unstable", 2.0)
    growth_windows: int = num_field(1, 1000, "consecutive growing windows called unstable", 3)
    energy_floor_j: float = num_field(
        0.0, 1e6, "energies below this never count as growth (J)", 1e-3
    )
    settle_energy_j: float = num_field(
        0.0, 1e6, "settled: last window's peak kinetic energy at most this (J)", 1e-5
    )
    settle_gap_m: float = num_field(
        0.0, 1e4, "settled: master-slave gap moves at most this in the last window (m)", 1e-2
    )


@dataclass(frozen=True)
class SafetyConfig(Section):
    name: ClassVar[str] = "safety"
    peer_timeout_s: float = num_field(
        0.0, 60.0, "no fresh peer state for this long -> hold (s); 0 = derived from the link", 0.0
    )
    fade_s: float = num_field(0.01, 60.0, "coupling fade-out time on entering hold (s)", 0.5)
    ramp_s: float = num_field(0.01, 60.0, "coupling ramp-in time on re-engaging (s)", 1.0)
    auto_reengage: bool = field(
        default=True, metadata={"doc": "re-engage when fresh state returns (else on request)"}
    )
    reengage_dwell_s: float = num_field(
        0.0, 10.0, "fresh peer state must last this long in hold before re-engaging (s)", 0.2
    )
    rebase_speed_mps: float = num_field(
        1e-3, 100.0, "after a loss, the coupling closes the gap at most this fast (m/s)", 0.25
    )
    rebase_angular_speed_radps: float = num_field(
        1e-3, 100.0, "after a loss, the attitude gap closes at most this fast (rad/s)", 0.5
    )
    hold_stiffness: Vec3 = num_field(
        0.0,
        1e6,
        "spring holding the pose in hold: slave always, master after a link loss (N/m, N m/rad)",
        (20.0,) * 3,
    )
    hold_damping: Vec3 = num_field(0.0, 1e6, "damping while in hold, both sides (SI)", (10.0,) * 3)
    max_force_n: float = num_field(0.0, 1e6, "limit on the commanded force norm (N)", 1000.0)
    max_torque_nm: float = num_field(0.0, 1e6, "limit on the commanded torque norm (N m)", 200.0)
    max_speed_mps: float = num_field(0.0, 1e4, "speed beyond which the robot is braked (m/s)", 50.0)
    max_angular_speed_radps: float = num_field(
        0.0, 1e4, "angular speed beyond which the robot is braked (rad/s)", 50.0
    )


@dataclass(frozen=True)
class ArmConfig(Section):
    """Paper B's slave arm (used when ``robot.slave = "arm"``); frames in common.sim.arm."""

    name: ClassVar[str] = "arm"
    control_hz: float = num_field(100.0, 5000.0, "the arm node's control rate (Hz)", 1000.0)
    camera_hz: float = num_field(1.0, 200.0, "eye-to-hand camera and EKF update rate (Hz)", 26.0)
    estimator: str = choice_field(
        ("fused", "vision"),
        "object pose EKF with vision + force + joint measurements in contact, or vision only",
        "fused",
    )
    base_position_m: Vec3 = num_field(-5.0, 5.0, "arm base position in the world (m)", (0.0,) * 3)
    surface_position_m: Vec3 = num_field(
        -5.0, 5.0, "surface top-face centre in the world (m)", (0.55, 0.0, 0.20)
    )
    surface_rotvec_rad: Vec3 = num_field(-math.pi, math.pi, "surface orientation (rad)", (0.0,) * 3)
    surface_stiffness_npm: float = num_field(1e2, 1e7, "surface contact stiffness (N/m)", 46000.0)
    surface_damping_nspm: float = num_field(0.0, 1e5, "surface contact damping (N s/m)", 300.0)
    ft_force_noise_n: float = num_field(0.0, 100.0, "F/T force noise std (N)", 0.2)
    ft_torque_noise_nm: float = num_field(0.0, 10.0, "F/T torque noise std (N m)", 0.01)
    camera_position_m: Vec3 = num_field(
        -10.0, 10.0, "fixed (eye-to-hand) camera position (m, world)", (1.25, -0.45, 0.85)
    )
    camera_look_at_m: Vec3 = num_field(
        -10.0, 10.0, "point the camera looks at (m, world)", (0.55, 0.0, 0.20)
    )
    camera_pixel_noise_px: float = num_field(0.0, 50.0, "landmark pixel noise std (px)", 0.5)
    camera_error_translation_m: Vec3 = num_field(
        -1.0, 1.0, "camera pose error told to the EKF: translation in camera axes (m)", (0.0,) * 3
    )
    camera_error_rotvec_rad: Vec3 = num_field(
        -0.5, 0.5, "camera pose error told to the EKF: rotation vector (rad)", (0.0,) * 3
    )
    camera_error_focal_rel: float = num_field(
        -0.5, 0.5, "relative focal-length error told to the EKF", 0.0
    )
    M_p: Vec3 = num_field(1e-3, 1e5, "translational impedance mass (kg)", (40.0,) * 3)
    D_p: Vec3 = num_field(1e-3, 1e6, "translational impedance damping (N s/m)", (26.3,) * 3)
    K_p: Vec3 = num_field(
        0.0, 1e7, "translational impedance stiffness (N/m); 0 when teleoperated", (0.0,) * 3
    )
    M_o: Vec3 = num_field(1e-4, 1e4, "rotational impedance inertia (kg m^2)", (15.0,) * 3)
    D_o: Vec3 = num_field(1e-4, 1e5, "rotational impedance damping (N m s/rad)", (17.4,) * 3)
    K_o: Vec3 = num_field(0.0, 1e5, "rotational impedance stiffness (N m/rad)", (3.0,) * 3)
    tool_home_o: Vec3 = num_field(
        -2.0,
        2.0,
        "tool tip start point in the object frame (m; z = height above)",
        (0.0, 0.0, 0.05),
    )
    motion_scale: float = num_field(
        0.01, 100.0, "tool displacement per master displacement (position scaling)", 1.0
    )
    task: str = choice_field(
        ("teleop", "press"),
        "teleoperated over the link, or paper B's autonomous press task alone",
        "teleop",
    )
    press_depth_m: float = num_field(
        0.0, 0.2, "press task: reference depth past the estimated surface (m)", 0.005
    )
    estimate_error_m: Vec3 = num_field(
        -0.5, 0.5, "press task: initial EKF estimate offset from the true surface (m)", (0.0,) * 3
    )
    estimate_error_rotvec_rad: Vec3 = num_field(
        -1.0, 1.0, "press task: initial EKF estimate rotation error (rad)", (0.0,) * 3
    )


@dataclass(frozen=True)
class AvoidanceConfig(Section):
    """Skeleton collision avoidance on the slave arm (paper B, Section 2.1)."""

    name: ClassVar[str] = "avoidance"
    enabled: bool = field(default=False, metadata={"doc": "repel the arm from the tracked human"})
    d_ref_m: float = num_field(0.01, 5.0, "protective distance d_ref (m)", 0.25)
    gain_per_s: float = num_field(0.0, 100.0, "repulsion gain K of v = K (d_ref - d) (1/s)", 0.5)
    damping_m: float = num_field(0.0, 1.0, "damped least squares factor (m)", 0.05)


@dataclass(frozen=True)
class HumanConfig(Section):
    """The tracked human next to the slave arm: a stream on teleop/<sid>/human (world frame)."""

    name: ClassVar[str] = "human"
    source: str = choice_field(
        ("none", "scripted"),
        "none, or a scripted forearm published by its own process (a tracker would replace it)",
        "none",
    )
    rate_hz: float = num_field(1.0, 1000.0, "skeleton messages per second", 30.0)
    centre_m: Vec3 = num_field(-10.0, 10.0, "scripted forearm centre (m, world)", (0.0, 1.0, 0.5))
    length_m: float = num_field(0.0, 5.0, "scripted forearm length along world x (m)", 0.6)
    radius_m: float = num_field(0.0, 2.0, "scripted forearm capsule radius (m)", 0.05)
    slide_axis: str = choice_field(("none", "x", "y"), "scripted forearm slides along", "none")
    slide_speed_mps: float = num_field(-10.0, 10.0, "scripted slide speed (m/s)", 0.0)
    start_s: float = num_field(0.0, 86400.0, "scripted slide start (s)", 0.0)
    stop_s: float = num_field(0.0, 86400.0, "scripted slide stop (s)", 0.0)


SECTIONS: tuple[type[Section], ...] = (
    RunConfig,
    RobotConfig,
    CameraConfig,
    TargetConfig,
    ObserverConfig,
    ControlConfig,
    EnvironmentConfig,
    OperatorConfig,
    LinkConfig,
    InitialConfig,
    StabilityConfig,
    SafetyConfig,
    ArmConfig,
    AvoidanceConfig,
    HumanConfig,
)


@dataclass(frozen=True)
class Scenario:
    """A fully resolved configuration: one frozen section per TOML table."""

    name: str
    description: str
    run: RunConfig
    robot: RobotConfig
    camera: CameraConfig
    target: TargetConfig
    observer: ObserverConfig
    control: ControlConfig
    environment: EnvironmentConfig
    operator: OperatorConfig
    link: LinkConfig
    initial: InitialConfig
    stability: StabilityConfig
    safety: SafetyConfig
    arm: ArmConfig
    avoidance: AvoidanceConfig
    human: HumanConfig

    def to_toml_dict(self) -> dict[str, Any]:
        """Plain dict of every key (defaults included), for the run's ``config.toml``."""
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        for section in SECTIONS:
            obj = getattr(self, section.name)
            table = {}
            for f in fields(obj):
                value = getattr(obj, f.name)
                if value is None:
                    continue
                table[f.name] = to_plain(value)
            out[section.name] = table
        return out
