"""Loading a scenario: shipped names or TOML files, ``--set`` overrides, validation."""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from zenoh_teleop.common.config import input_limits
from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.config.sections import SECTIONS, Scenario


def build_scenario(data: Mapping[str, Any], name: str = "custom") -> Scenario:
    """Validate a scenario mapping (as parsed from TOML) into a :class:`Scenario`."""
    by_name = {s.name: s for s in SECTIONS}
    for key, value in data.items():
        if key in ("name", "description"):
            continue
        if key not in by_name:
            raise ConfigError(f"{key}: unknown section; known: {', '.join(sorted(by_name))}")
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: must be a table")
    try:
        sections = {s.name: s.from_table(data.get(s.name, {})) for s in SECTIONS}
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
