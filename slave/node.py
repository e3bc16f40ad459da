"""The slave node: environment + slave robot + its camera + VMO + controller."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.node.teleop_node import TelemetrySink, TeleopNode, build_node
from zenoh_teleop.slave.environment_contact import EnvironmentContact


def build_slave(
    scenario: Scenario,
    sid: str,
    wall_clock: Callable[[], float],
    telemetry: TelemetrySink | None = None,
    image_stream: Any = None,
) -> TeleopNode:
    """The slave node of a scenario, in contact with the environment of ``[environment]``."""
    contact = EnvironmentContact(scenario)
    return build_node(
        "slave", sid, scenario, contact, wall_clock, telemetry, image_stream=image_stream
    )
