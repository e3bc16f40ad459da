"""Application wiring: the one place that knows which package builds which node."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from zenoh_teleop.common.bilateral.messages import Role
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.node.base import EndpointNode, TelemetrySink


def build_role(
    role: Role,
    scenario: Scenario,
    sid: str,
    wall_clock: Callable[[], float],
    telemetry: TelemetrySink | None = None,
    image_stream: Any = None,
) -> EndpointNode:
    """Build the master or the slave node of a scenario (``[robot] slave``: quadrotor or arm).

    ``image_stream``: where the nodes' cameras stream for viewers (real time; the arm slave
    streams its frames at its rate)."""
    if role == "master":
        from zenoh_teleop.master.node import build_master

        return build_master(scenario, sid, wall_clock, telemetry, image_stream)
    if role == "slave" and scenario.robot.slave == "arm":
        from zenoh_teleop.slave.arm_node import build_arm_slave

        return build_arm_slave(scenario, sid, wall_clock, telemetry, image_stream)
    if role == "slave":
        from zenoh_teleop.slave.node import build_slave

        return build_slave(scenario, sid, wall_clock, telemetry, image_stream)
    raise ValueError(f"role={role!r}: must be 'master' or 'slave'")
