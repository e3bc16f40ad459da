"""Scenario configuration: typed, validated, frozen sections loaded from TOML.

A scenario file sets any of the keys of :mod:`.sections`; everything else keeps its default.
Overrides (``--set section.key=value``) are TOML values applied on top (:mod:`.loader`). Units
are SI; matrices are given as diagonals (a list of 3, or 6 for the observer gain) or as one
scalar for all axes. Fields and their range checks are in :mod:`.fields`.

Every error is a :class:`ConfigError` naming the key, the value and what is allowed, so the
CLI can print one line and exit non-zero.
"""

from zenoh_teleop.common.config import input_limits
from zenoh_teleop.common.config.errors import ConfigError, ExitCode
from zenoh_teleop.common.config.fields import Section, Vec3, Vec6
from zenoh_teleop.common.config.loader import (
    apply_overrides,
    build_scenario,
    list_scenarios,
    load_scenario,
    load_scenario_data,
    parse_override,
)
from zenoh_teleop.common.config.sections import (
    ArmConfig,
    AvoidanceConfig,
    CameraConfig,
    ControlConfig,
    EnvironmentConfig,
    HumanConfig,
    InitialConfig,
    LinkConfig,
    ObserverConfig,
    OperatorConfig,
    RobotConfig,
    RunConfig,
    SafetyConfig,
    Scenario,
    StabilityConfig,
    TargetConfig,
)

__all__ = [
    "ArmConfig",
    "AvoidanceConfig",
    "CameraConfig",
    "ConfigError",
    "ControlConfig",
    "EnvironmentConfig",
    "ExitCode",
    "HumanConfig",
    "InitialConfig",
    "LinkConfig",
    "ObserverConfig",
    "OperatorConfig",
    "RobotConfig",
    "RunConfig",
    "SafetyConfig",
    "Scenario",
    "Section",
    "StabilityConfig",
    "TargetConfig",
    "Vec3",
    "Vec6",
    "apply_overrides",
    "build_scenario",
    "input_limits",
    "list_scenarios",
    "load_scenario",
    "load_scenario_data",
    "parse_override",
]
