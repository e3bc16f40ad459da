"""Every value the config accepts for ``[arm]`` and ``[avoidance]`` builds the arm's specs.

The config checks a key against its range and names the key; a spec built from it must not
then reject a value the config let through (its error would name a field the user never
wrote). Each numeric key is set to its config bound, alone, and the specs are built.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import pytest

from zenoh_teleop.common.config import ArmConfig, AvoidanceConfig, load_scenario
from zenoh_teleop.slave.arm_node import arm_controller_spec, arm_world_spec


def _bound_settings() -> list[tuple[str, Any]]:
    out = []
    for section, cls in (("arm", ArmConfig), ("avoidance", AvoidanceConfig)):
        for f in fields(cls):
            meta = f.metadata
            if "lo" not in meta:
                continue
            default = getattr(cls(), f.name)
            for bound in (meta["lo"], meta["hi"]):
                value = [bound] * len(default) if isinstance(default, tuple) else bound
                out.append((f"{section}.{f.name}", value))
    return out


@pytest.mark.parametrize(("key", "value"), _bound_settings())
def test_a_value_at_the_config_bound_builds_the_arm_specs(key: str, value: Any) -> None:
    scenario = load_scenario("arm-contact", overrides=[f"{key}={value!r}".replace("'", '"')])
    arm_world_spec(scenario)
    arm_controller_spec(scenario)
