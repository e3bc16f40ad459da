"""Scenario configuration: typed, validated, frozen sections loaded from TOML.

A scenario file sets any of the keys below; everything else keeps its default. Overrides
(``--set section.key=value``) are TOML values applied on top. Units are SI; matrices are given
as diagonals (a list of 3, or 6 for the observer gain) or as one scalar for all axes.

Every error is a :class:`ConfigError` naming the key, the value and what is allowed, so the
CLI can print one line and exit non-zero.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

from zenoh_teleop.common.config import input_limits

# re-exported: the error root every layer raises, and the exit codes of the commands
from zenoh_teleop.common.config.errors import ConfigError as ConfigError
from zenoh_teleop.common.config.errors import ExitCode as ExitCode
from zenoh_teleop.common.math.checks import in_range, range_text

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]


def _num(lo: float, hi: float, doc: str, default: Any = MISSING, **kw: Any) -> Any:
    """Dataclass field with an allowed closed range [lo, hi] and a one-line description."""
    kwargs: dict[str, Any] = {"metadata": {"lo": lo, "hi": hi, "doc": doc, **kw}}
    if isinstance(default, tuple | list):
        value = tuple(default)
        kwargs["default_factory"] = lambda: value
    else:
        kwargs["default"] = default
    return field(**kwargs)


def _choice(options: Sequence[str], doc: str, default: str) -> Any:
    return field(default=default, metadata={"choices": tuple(options), "doc": doc})


def _check_number(key: str, value: float, meta: Mapping[str, Any]) -> None:
    lo, hi = meta["lo"], meta["hi"]
    if not in_range(value, lo, hi):
        raise ConfigError(f"{key} = {value!r}: must be a finite number in {range_text(lo, hi)}")


def _coerce(key: str, raw: Any, default: Any, meta: Mapping[str, Any]) -> Any:
    """Convert a TOML value to the type of ``default`` and check it against ``meta``."""
    try:
        input_limits.check_plain(key, raw)
    except input_limits.InputError as exc:
        allowed = f"; allowed [{meta['lo']}, {meta['hi']}]" if "lo" in meta else ""
        raise ConfigError(f"{exc}{allowed}") from None
    if "choices" in meta:
        if not isinstance(raw, str) or raw not in meta["choices"]:
            raise ConfigError(f"{key} = {raw!r}: must be one of {', '.join(meta['choices'])}")
        return raw
    if isinstance(default, bool):
        if not isinstance(raw, bool):
            raise ConfigError(f"{key} = {raw!r}: must be true or false")
        return raw
    if isinstance(default, tuple) and meta.get("int_list"):
        if (
            not isinstance(raw, list)
            or not raw
            or not all(isinstance(x, int) and not isinstance(x, bool) for x in raw)
        ):
            raise ConfigError(f"{key} = {raw!r}: must be a non-empty list of integers")
        for x in raw:
            _check_number(key, x, meta)
        return tuple(raw)
    if isinstance(default, tuple) and meta.get("rows"):
        if not isinstance(raw, list) or not all(
            isinstance(r, list) and len(r) == meta["rows"] for r in raw
        ):
            raise ConfigError(f"{key} = {raw!r}: must be a list of [{meta['rows']} numbers] rows")
        rows = []
        for row in raw:
            vals = []
            for x in row:
                if isinstance(x, bool) or not isinstance(x, int | float):
                    raise ConfigError(f"{key} = {raw!r}: entries must be numbers")
                _check_number(key, float(x), meta)
                vals.append(float(x))
            rows.append(tuple(vals))
        return tuple(rows)
    if isinstance(default, tuple):
        n = len(default)
        if isinstance(raw, bool):
            raise ConfigError(f"{key} = {raw!r}: must be a number or a list of {n} numbers")
        if isinstance(raw, int | float):
            values = [float(raw)] * n
        elif isinstance(raw, list) and len(raw) == n:
            values = []
            for x in raw:
                if isinstance(x, bool) or not isinstance(x, int | float):
                    raise ConfigError(f"{key} = {raw!r}: entries must be numbers")
                values.append(float(x))
        else:
            raise ConfigError(f"{key} = {raw!r}: must be a number or a list of {n} numbers")
        for x in values:
            _check_number(key, x, meta)
        return tuple(values)
    if isinstance(default, int) and not meta.get("real"):
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(
                f"{key} = {raw!r}: must be an integer in [{meta['lo']}, {meta['hi']}]"
            )
        _check_number(key, raw, meta)
        return raw
    if isinstance(default, float | int) or default is None:
        if raw is None and default is None:
            return None
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ConfigError(f"{key} = {raw!r}: must be a number in [{meta['lo']}, {meta['hi']}]")
        _check_number(key, float(raw), meta)
        return float(raw)
    if isinstance(default, str):
        if not isinstance(raw, str):
            raise ConfigError(f"{key} = {raw!r}: must be a string")
        return raw
    raise ConfigError(f"{key}: unsupported type")  # pragma: no cover - guards new field types


def _default_of(f: Any) -> Any:
    if f.default is not MISSING:
        return f.default
    return f.default_factory()


class Section:
    """Base of a config section: builds itself from a TOML table with validation.

    Validation lives in ``__post_init__``, so a section built directly (or by
    ``dataclasses.replace``) is checked exactly like one loaded from TOML.
    """

    name: ClassVar[str]

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if value is None and _default_of(f) is None:
                continue
            default = _default_of(f)
            if default is None:  # optional vectors (rest pose): checked as 3-vectors
                default = (0.0, 0.0, 0.0)
            _coerce(f"{self.name}.{f.name}", _to_plain(value), default, f.metadata)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], base: Any = None) -> Any:
        known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
        for key in table:
            if key not in known:
                raise ConfigError(
                    f"{cls.name}.{key}: unknown key; known keys: {', '.join(sorted(known))}"
                )
        start: Any = base if base is not None else cls()
        values = {
            key: _coerce(f"{cls.name}.{key}", raw, _default_of(known[key]), known[key].metadata)
            for key, raw in table.items()
        }
        return replace(start, **values)


@dataclass(frozen=True)
class RunConfig(Section):
    name: ClassVar[str] = "run"
    duration_s: float = _num(0.01, 86400.0, "simulated duration of the run (s)", 60.0)
    control_hz: float = _num(10.0, 5000.0, "control rate of each node (Hz)", 500.0)
    physics_hz: float = _num(100.0, 20000.0, "physics rate of each world (Hz)", 1000.0)
    telemetry_hz: float = _num(1.0, 1000.0, "telemetry rows per second per node", 100.0)
    seed: int = _num(0, 2**31 - 1, "seed of every random source (noise, link)", 0)
    steady_window_s: float = _num(0.1, 600.0, "window at the end averaged as steady state", 1.0)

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
    mass_kg: float = _num(1e-3, 1e4, "mass of each robot (kg)", 1.0)
    inertia: Vec3 = _num(1e-5, 1e4, "diagonal body inertia (kg m^2)", (1.0, 1.0, 1.0))
    slave: str = _choice(
        ("quadrotor", "arm"),
        "the slave robot: paper A's eye-in-hand quadrotor, or paper B's torque-controlled arm "
        "(sections [arm], [avoidance], [human])",
        "quadrotor",
    )


@dataclass(frozen=True)
class CameraConfig(Section):
    name: ClassVar[str] = "camera"
    mode: str = _choice(
        ("analytic", "rendered"),
        "features from projecting the target's points (analytic) or from rendered images with "
        "ArUco detection (rendered)",
        "analytic",
    )
    rate_hz: float = _num(1.0, 1000.0, "feature (frame) rate (Hz)", 30.0)
    noise_px: float = _num(0.0, 50.0, "std of Gaussian noise on feature points (px)", 0.0)
    width: int = _num(16, 4096, "image width (px)", 160)
    height: int = _num(16, 4096, "image height (px)", 120)
    vertical_fov_deg: float = _num(5.0, 170.0, "vertical field of view (deg)", 70.0)
    image_noise_std: float = _num(0.0, 255.0, "rendered: grey-level noise std (0-255)", 0.0)
    distortion: tuple[float, float, float, float, float] = _num(
        -10.0, 10.0, "rendered: lens distortion k1, k2, p1, p2, k3 (OpenCV)", (0.0,) * 5
    )
    calibration_error_focal: float = _num(
        -0.5, 0.5, "relative focal-length error of the intrinsics given to the observer", 0.0
    )
    calibration_error_principal_px: tuple[float, float] = _num(
        -100.0, 100.0, "principal-point error (du, dv) given to the observer (px)", (0.0, 0.0)
    )
    snapshots: int = _num(0, 16, "rendered: camera frames saved to plots/camera_<role>.png", 4)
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
    points_m: tuple[tuple[float, ...], ...] = _num(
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
    marker_ids: tuple[int, ...] = _num(
        0, 1000, "rendered camera: marker ids", (0, 1, 2, 3), int_list=True
    )
    marker_centers_m: tuple[tuple[float, ...], ...] = _num(
        -10.0,
        10.0,
        "rendered camera: marker centres [x, y] (m), one per id",
        ((-0.3, -0.3), (0.3, -0.3), (0.3, 0.3), (-0.3, 0.3)),
        rows=2,
    )
    marker_size_m: float = _num(0.01, 10.0, "rendered camera: marker side (m)", 0.45)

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
    K_e: Vec6 = _num(0.0, 1e4, "observer gain diag K_e (1/s)", (20.0,) * 6)
    initial_error_p: Vec3 = _num(
        -10.0, 10.0, "initial estimate minus truth, position (m)", (0.0,) * 3
    )
    initial_error_zeta: Vec3 = _num(
        -1.0, 1.0, "initial estimate error, rotation vector (rad)", (0.0,) * 3
    )
    min_points: int = _num(4, 1000, "fewest points for a correction", 4)
    velocity: str = _choice(
        ("recovered", "measured"),
        "velocities for the controller: recovered from the estimate's rate (eqs. 18-19, 53) "
        "or the camera's measured body velocity (odometry/IMU)",
        "recovered",
    )


@dataclass(frozen=True)
class ControlConfig(Section):
    name: ClassVar[str] = "control"
    law: str = _choice(
        ("paper", "damping", "wave", "popc"),
        "bilateral coupling: the published law, P+d damping injection, wave variables, or "
        "time-domain passivity (common/coupling)",
        "paper",
    )
    attitude: str = _choice(
        ("bilateral", "coordination"),
        "attitude law: bilateral (eqs. 16-17) or coordination (eqs. 38-39)",
        "bilateral",
    )
    K_p: Vec3 = _num(0.0, 1e6, "position coupling stiffness (N/m)", (30.0,) * 3)
    K_v: Vec3 = _num(0.0, 1e6, "position coupling damping (N s/m)", (10.0,) * 3)
    K_zeta: Vec3 = _num(0.0, 1e6, "attitude coupling stiffness (N m/rad)", (5.0,) * 3)
    K_omega: Vec3 = _num(
        0.0,
        1e6,
        "attitude damping (N m s/rad): relative (bilateral) or local (coordination)",
        (10.0,) * 3,
    )
    K_r: Vec3 = _num(0.0, 1e6, "attitude coordination gain (N m)", (25.0,) * 3)
    damping_m: Vec3 = _num(0.0, 1e6, "master local damping, both channels (SI)", (0.0,) * 3)
    damping_s: Vec3 = _num(0.0, 1e6, "slave local damping, both channels (SI)", (0.0,) * 3)
    wave_b: Vec3 = _num(1e-6, 1e6, "wave impedance, position channel (N s/m)", (10.0,) * 3)
    wave_b_rot: Vec3 = _num(1e-6, 1e6, "wave impedance, attitude channel (N m s/rad)", (10.0,) * 3)
    drift_gain: Vec3 = _num(0.0, 1e3, "wave position-drift correction rate (1/s)", (0.5,) * 3)
    popc_share: float = _num(
        0.0, 1.0, "popc: share of a port's input energy granted to the peer's port", 0.5
    )
    popc_damping: Vec3 = _num(
        0.0, 1e6, "popc: local damping of each port added to damping_m/s (SI)", (3.0,) * 3
    )
    damping_margin: float = _num(
        1.0, 100.0, "damping law with damping_m/s = 0: this factor times its delay bound", 1.05
    )


@dataclass(frozen=True)
class EnvironmentConfig(Section):
    name: ClassVar[str] = "environment"
    K_sp: Vec3 = _num(0.0, 1e7, "environment stiffness (N/m)", (10.0,) * 3)
    B_sp: Vec3 = _num(0.0, 1e6, "environment damping (N s/m)", (0.0, 0.0, 1.0))
    K_sr: Vec3 = _num(0.0, 1e7, "environment rotational stiffness (N m/rad)", (10.0,) * 3)
    B_sr: Vec3 = _num(0.0, 1e6, "environment rotational damping (N m s/rad)", (0.0, 0.0, 1.0))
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
            k: _coerce(f"environment.{k}", v, (0.0, 0.0, 0.0), meta[k]) for k, v in rest.items()
        }
        return replace(out, **values)


@dataclass(frozen=True)
class OperatorConfig(Section):
    name: ClassVar[str] = "operator"
    profile: str = _choice(
        ("constant", "step", "ramp", "sine", "piecewise", "live", "replay"),
        "time profile of the wrench; live: from teleop/<sid>/operator/input; replay: replay_file",
        "constant",
    )
    f_op: Vec3 = _num(-1e4, 1e4, "operator force in the master body frame (N)", (0.0,) * 3)
    tau_op: Vec3 = _num(-1e3, 1e3, "operator torque in the master body frame (N m)", (0.0,) * 3)
    start_s: float = _num(0.0, 86400.0, "step/ramp start time (s)", 0.0)
    ramp_s: float = _num(1e-3, 86400.0, "ramp duration (s)", 1.0)
    freq_hz: float = _num(0.0, 100.0, "sine frequency (Hz)", 0.1)
    stop_s: float = _num(0.0, 1e9, "the operator lets go at this time (s)", 1e9)
    points: tuple[tuple[float, ...], ...] = _num(
        -1e4, 1e5, "piecewise-linear [t, fx, fy, fz, tx, ty, tz] rows", (), rows=7
    )
    # live operator input (profile = "live"; see common/bilateral/operator_wire.py)
    source: str = field(
        default="any", metadata={"doc": "accept input only from this src name ('any': all)"}
    )
    input_timeout_s: float = _num(0.01, 10.0, "deadman: no fresh input this long -> zero (s)", 0.3)
    deadman_ramp_s: float = _num(0.0, 10.0, "ramp to zero ending at input_timeout_s (s)", 0.1)
    max_force_n: float = _num(0.0, 1e4, "limit of the applied operator force norm (N)", 20.0)
    max_torque_nm: float = _num(0.0, 1e3, "limit of the applied operator torque norm (N m)", 5.0)
    scale: float = _num(0.0, 100.0, "gain from the input wrench to the applied one", 1.0)
    axis_mask: Vec6 = _num(0.0, 1.0, "factors on [fx, fy, fz, tx, ty, tz] of the input", (1.0,) * 6)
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
    m2s_delay_s: float = _num(0.0, 60.0, "master->slave one-way delay (s)", 0.0)
    s2m_delay_s: float = _num(0.0, 60.0, "slave->master one-way delay (s)", 0.0)
    jitter_s: float = _num(0.0, 10.0, "delay jitter, both directions (s)", 0.0)
    jitter_distribution: str = _choice(
        ("uniform", "normal", "pareto", "paretonormal"), "jitter distribution (netem's)", "normal"
    )
    loss: float = _num(0.0, 1.0, "Bernoulli loss probability, both directions", 0.0)
    duplicate: float = _num(0.0, 1.0, "duplication probability, both directions", 0.0)


@dataclass(frozen=True)
class InitialConfig(Section):
    name: ClassVar[str] = "initial"
    master_p_co: Vec3 = _num(
        -100.0, 100.0, "master's target position in camera (m)", (0.0, 0.0, 2.0)
    )
    master_zeta_co: Vec3 = _num(-4.0, 4.0, "master's target rotation vector (rad)", (0.0,) * 3)
    slave_p_co: Vec3 = _num(-100.0, 100.0, "slave's target position in camera (m)", (0.0, 0.0, 2.0))
    slave_zeta_co: Vec3 = _num(-4.0, 4.0, "slave's target rotation vector (rad)", (0.0,) * 3)


@dataclass(frozen=True)
class StabilityConfig(Section):
    name: ClassVar[str] = "stability"
    max_error_m: float = _num(0.01, 1e4, "master-slave position gap declared divergent (m)", 20.0)
    max_speed_mps: float = _num(0.01, 1e4, "robot speed declared divergent (m/s)", 20.0)
    window_s: float = _num(0.1, 600.0, "window of the energy-growth test (s)", 4.0)
    growth_factor: float = _num(1.01, 1e6, "energy growth per window called unstable", 2.0)
    growth_windows: int = _num(1, 1000, "consecutive growing windows called unstable", 3)
    energy_floor_j: float = _num(0.0, 1e6, "energies below this never count as growth (J)", 1e-3)
    settle_energy_j: float = _num(
        0.0, 1e6, "settled: last window's peak kinetic energy at most this (J)", 1e-5
    )
    settle_gap_m: float = _num(
        0.0, 1e4, "settled: master-slave gap moves at most this in the last window (m)", 1e-2
    )


@dataclass(frozen=True)
class SafetyConfig(Section):
    name: ClassVar[str] = "safety"
    peer_timeout_s: float = _num(
        0.0, 60.0, "no fresh peer state for this long -> hold (s); 0 = derived from the link", 0.0
    )
    fade_s: float = _num(0.01, 60.0, "coupling fade-out time on entering hold (s)", 0.5)
    ramp_s: float = _num(0.01, 60.0, "coupling ramp-in time on re-engaging (s)", 1.0)
    auto_reengage: bool = field(
        default=True, metadata={"doc": "re-engage when fresh state returns (else on request)"}
    )
    reengage_dwell_s: float = _num(
        0.0, 10.0, "fresh peer state must last this long in hold before re-engaging (s)", 0.2
    )
    rebase_speed_mps: float = _num(
        1e-3, 100.0, "after a loss, the coupling closes the gap at most this fast (m/s)", 0.25
    )
    rebase_angular_speed_radps: float = _num(
        1e-3, 100.0, "after a loss, the attitude gap closes at most this fast (rad/s)", 0.5
    )
    hold_stiffness: Vec3 = _num(
        0.0,
        1e6,
        "spring holding the pose in hold: slave always, master after a link loss (N/m, N m/rad)",
        (20.0,) * 3,
    )
    hold_damping: Vec3 = _num(0.0, 1e6, "damping while in hold, both sides (SI)", (10.0,) * 3)
    max_force_n: float = _num(0.0, 1e6, "limit on the commanded force norm (N)", 1000.0)
    max_torque_nm: float = _num(0.0, 1e6, "limit on the commanded torque norm (N m)", 200.0)
    max_speed_mps: float = _num(0.0, 1e4, "speed beyond which the robot is braked (m/s)", 50.0)
    max_angular_speed_radps: float = _num(
        0.0, 1e4, "angular speed beyond which the robot is braked (rad/s)", 50.0
    )


@dataclass(frozen=True)
class ArmConfig(Section):
    """Paper B's slave arm (used when ``robot.slave = "arm"``); frames in common.sim.arm."""

    name: ClassVar[str] = "arm"
    control_hz: float = _num(100.0, 5000.0, "the arm node's control rate (Hz)", 1000.0)
    camera_hz: float = _num(1.0, 200.0, "eye-to-hand camera and EKF update rate (Hz)", 26.0)
    estimator: str = _choice(
        ("fused", "vision"),
        "object pose EKF with vision + force + joint measurements in contact, or vision only",
        "fused",
    )
    base_position_m: Vec3 = _num(-5.0, 5.0, "arm base position in the world (m)", (0.0,) * 3)
    surface_position_m: Vec3 = _num(
        -5.0, 5.0, "surface top-face centre in the world (m)", (0.55, 0.0, 0.20)
    )
    surface_rotvec_rad: Vec3 = _num(-math.pi, math.pi, "surface orientation (rad)", (0.0,) * 3)
    surface_stiffness_npm: float = _num(1e2, 1e7, "surface contact stiffness (N/m)", 46000.0)
    surface_damping_nspm: float = _num(0.0, 1e5, "surface contact damping (N s/m)", 300.0)
    ft_force_noise_n: float = _num(0.0, 100.0, "F/T force noise std (N)", 0.2)
    ft_torque_noise_nm: float = _num(0.0, 10.0, "F/T torque noise std (N m)", 0.01)
    camera_position_m: Vec3 = _num(
        -10.0, 10.0, "fixed (eye-to-hand) camera position (m, world)", (1.25, -0.45, 0.85)
    )
    camera_look_at_m: Vec3 = _num(
        -10.0, 10.0, "point the camera looks at (m, world)", (0.55, 0.0, 0.20)
    )
    camera_pixel_noise_px: float = _num(0.0, 50.0, "landmark pixel noise std (px)", 0.5)
    camera_error_translation_m: Vec3 = _num(
        -1.0, 1.0, "camera pose error told to the EKF: translation in camera axes (m)", (0.0,) * 3
    )
    camera_error_rotvec_rad: Vec3 = _num(
        -0.5, 0.5, "camera pose error told to the EKF: rotation vector (rad)", (0.0,) * 3
    )
    camera_error_focal_rel: float = _num(
        -0.5, 0.5, "relative focal-length error told to the EKF", 0.0
    )
    M_p: Vec3 = _num(1e-3, 1e5, "translational impedance mass (kg)", (40.0,) * 3)
    D_p: Vec3 = _num(1e-3, 1e6, "translational impedance damping (N s/m)", (26.3,) * 3)
    K_p: Vec3 = _num(
        0.0, 1e7, "translational impedance stiffness (N/m); 0 when teleoperated", (0.0,) * 3
    )
    M_o: Vec3 = _num(1e-4, 1e4, "rotational impedance inertia (kg m^2)", (15.0,) * 3)
    D_o: Vec3 = _num(1e-4, 1e5, "rotational impedance damping (N m s/rad)", (17.4,) * 3)
    K_o: Vec3 = _num(0.0, 1e5, "rotational impedance stiffness (N m/rad)", (3.0,) * 3)
    tool_home_o: Vec3 = _num(
        -2.0,
        2.0,
        "tool tip start point in the object frame (m; z = height above)",
        (0.0, 0.0, 0.05),
    )
    motion_scale: float = _num(
        0.01, 100.0, "tool displacement per master displacement (position scaling)", 1.0
    )
    task: str = _choice(
        ("teleop", "press"),
        "teleoperated over the link, or paper B's autonomous press task alone",
        "teleop",
    )
    press_depth_m: float = _num(
        0.0, 0.2, "press task: reference depth past the estimated surface (m)", 0.005
    )
    estimate_error_m: Vec3 = _num(
        -0.5, 0.5, "press task: initial EKF estimate offset from the true surface (m)", (0.0,) * 3
    )
    estimate_error_rotvec_rad: Vec3 = _num(
        -1.0, 1.0, "press task: initial EKF estimate rotation error (rad)", (0.0,) * 3
    )


@dataclass(frozen=True)
class AvoidanceConfig(Section):
    """Skeleton collision avoidance on the slave arm (paper B, Section 2.1)."""

    name: ClassVar[str] = "avoidance"
    enabled: bool = field(default=False, metadata={"doc": "repel the arm from the tracked human"})
    d_ref_m: float = _num(0.01, 5.0, "protective distance d_ref (m)", 0.25)
    gain_per_s: float = _num(0.0, 100.0, "repulsion gain K of v = K (d_ref - d) (1/s)", 0.5)
    damping_m: float = _num(0.0, 1.0, "damped least squares factor (m)", 0.05)


@dataclass(frozen=True)
class HumanConfig(Section):
    """The tracked human next to the slave arm: a stream on teleop/<sid>/human (world frame)."""

    name: ClassVar[str] = "human"
    source: str = _choice(
        ("none", "scripted"),
        "none, or a scripted forearm published by its own process (a tracker would replace it)",
        "none",
    )
    rate_hz: float = _num(1.0, 1000.0, "skeleton messages per second", 30.0)
    centre_m: Vec3 = _num(-10.0, 10.0, "scripted forearm centre (m, world)", (0.0, 1.0, 0.5))
    length_m: float = _num(0.0, 5.0, "scripted forearm length along world x (m)", 0.6)
    radius_m: float = _num(0.0, 2.0, "scripted forearm capsule radius (m)", 0.05)
    slide_axis: str = _choice(("none", "x", "y"), "scripted forearm slides along", "none")
    slide_speed_mps: float = _num(-10.0, 10.0, "scripted slide speed (m/s)", 0.0)
    start_s: float = _num(0.0, 86400.0, "scripted slide start (s)", 0.0)
    stop_s: float = _num(0.0, 86400.0, "scripted slide stop (s)", 0.0)


_SECTIONS: tuple[type[Section], ...] = (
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
        for section in _SECTIONS:
            obj = getattr(self, section.name)
            table = {}
            for f in fields(obj):
                value = getattr(obj, f.name)
                if value is None:
                    continue
                table[f.name] = _to_plain(value)
            out[section.name] = table
        return out


def _to_plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_to_plain(v) for v in value]
    return value


def build_scenario(data: Mapping[str, Any], name: str = "custom") -> Scenario:
    """Validate a scenario mapping (as parsed from TOML) into a :class:`Scenario`."""
    by_name = {s.name: s for s in _SECTIONS}
    for key, value in data.items():
        if key in ("name", "description"):
            continue
        if key not in by_name:
            raise ConfigError(f"{key}: unknown section; known: {', '.join(sorted(by_name))}")
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: must be a table")
    try:
        sections = {s.name: s.from_table(data.get(s.name, {})) for s in _SECTIONS}
    except TypeError as exc:  # pragma: no cover - defensive: dataclass misuse
        raise ConfigError(str(exc)) from exc
    try:
        checked_name = input_limits.check_scenario_name(data.get("name", name))
    except input_limits.InputError as exc:
        raise ConfigError(str(exc)) from None
    return Scenario(
        name=checked_name,
        description=str(data.get("description", "")),
        **sections,
    )


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped as package data."""
    folder = resources.files(__package__) / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario_data(name_or_path: str) -> dict[str, Any]:
    """Parse a shipped scenario by name, or a TOML file by path."""
    path = Path(name_or_path)
    if name_or_path.endswith(".toml") or path.exists():
        if not path.is_file():
            raise ConfigError(f"scenario file {name_or_path!r} does not exist")
        text = _guarded(input_limits.read_scenario_text, path)
        default_name = input_limits.safe_name(path.stem)
    else:
        resource = resources.files(__package__) / "scenarios" / f"{name_or_path}.toml"
        if not resource.is_file():
            raise ConfigError(f"unknown scenario {name_or_path!r}{_did_you_mean(name_or_path)}")
        text = resource.read_text()
        default_name = name_or_path
    data = _guarded(input_limits.parse_toml, text, f"scenario {name_or_path!r}")
    data.setdefault("name", default_name)
    return data


def _did_you_mean(name: str) -> str:
    import difflib

    shipped = list_scenarios()
    close = difflib.get_close_matches(name, shipped, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"{hint}; shipped: {', '.join(shipped)}"


def _guarded(check: Any, *args: Any) -> Any:
    """``check(*args)`` with its :class:`~common.config.input_limits.InputError` as a
    ConfigError."""
    try:
        return check(*args)
    except input_limits.InputError as exc:
        raise ConfigError(str(exc)) from None


def parse_override(text: str) -> tuple[str, str, Any]:
    """Parse ``section.key=value`` with a TOML value, e.g. ``operator.f_op=[-5, 5, 10]``."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    lhs, rhs = text.split("=", 1)
    parts = lhs.strip().split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set {text!r}: the key must be section.key")
    # a bare word is taken as a string (e.g. control.attitude=bilateral)
    value = _guarded(input_limits.parse_set_value, lhs.strip(), rhs.strip())
    return parts[0], parts[1], value


def apply_overrides(
    data: Mapping[str, Any], overrides: Sequence[tuple[str, str, Any]]
) -> dict[str, Any]:
    """Copy of ``data`` with the overrides written into their sections."""
    out: dict[str, Any] = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in data.items()}
    for section, key, value in overrides:
        table = out.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{section}: not a section")
        table[key] = value
    return out


def load_scenario(
    name_or_path: str,
    overrides: Sequence[str] = (),
    duration_s: float | None = None,
) -> Scenario:
    """Load a scenario, apply ``--set`` overrides and an optional duration, and validate."""
    data = load_scenario_data(name_or_path)
    parsed = [parse_override(o) for o in overrides]
    if duration_s is not None:
        parsed.append(("run", "duration_s", duration_s))
    return build_scenario(apply_overrides(data, parsed), name=str(data["name"]))
