"""The master node: operator model + master robot + its camera + VMO + controller."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.node.teleop_node import TelemetrySink, TeleopNode, build_node
from zenoh_teleop.master.operator_input import OperatorInput


def build_master(
    scenario: Scenario,
    sid: str,
    wall_clock: Callable[[], float],
    telemetry: TelemetrySink | None = None,
    image_stream: Any = None,
) -> TeleopNode:
    """The master node of a scenario, driven by the scripted operator of ``[operator]``, or
    by the live one (``profile = "live"``, :mod:`zenoh_teleop.master.live_master`)."""
    if scenario.operator.profile == "live":
        from zenoh_teleop.common.bilateral.live_operator import LiveOperator
        from zenoh_teleop.master.live_master import LiveMasterNode

        live = LiveOperator(scenario.operator, sid, wall_clock)
        return build_node(
            "master", sid, scenario, live, wall_clock, telemetry, LiveMasterNode, image_stream
        )
    if scenario.operator.profile == "replay":
        from pathlib import Path

        from zenoh_teleop.master.operator_devices import RecordedOperator, load_recording

        recorded = RecordedOperator(
            load_recording(Path(scenario.operator.replay_file)), scenario.operator
        )
        return build_node(
            "master", sid, scenario, recorded, wall_clock, telemetry, image_stream=image_stream
        )
    scripted = OperatorInput(scenario.operator)
    return build_node(
        "master", sid, scenario, scripted, wall_clock, telemetry, image_stream=image_stream
    )
