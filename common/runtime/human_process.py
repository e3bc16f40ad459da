"""The ``teleop human`` process: a scripted human tracker publishing the human's skeleton.

It stands in for a real tracker (camera + pose estimation) beside the slave arm: it declares
the liveliness token ``teleop/<sid>/alive/human/<inc>`` and publishes
:class:`common.arm.human_stream.ScriptedHumanSource` messages on ``teleop/<sid>/human`` at
``[human] rate_hz``, on its own clock (seconds since it started), until SIGINT/SIGTERM. A real
tracker replaces it by publishing the same messages (``zenoh_teleop.common.arm.human``'s wire form).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import zenoh

from zenoh_teleop.common.arm.human_stream import ScriptedHumanSource
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.runtime.rate import RateLoop
from zenoh_teleop.common.transport.net import declare_alive, human_key


def run_human_process(
    scenario: Scenario, session: zenoh.Session, sid: str, report_path: Path, stop: object
) -> int:
    """Publish until ``stop`` (an Event) is set; writes a small JSON report; returns 0."""
    source = ScriptedHumanSource(scenario.human)
    publisher = session.declare_publisher(
        human_key(sid), priority=zenoh.Priority.REAL_TIME, express=True
    )
    token = declare_alive(session, sid, "human")
    rate = RateLoop(source.period_s)
    started = time.monotonic()
    try:
        while not stop.is_set():  # type: ignore[attr-defined]
            payload = source.due(time.monotonic() - started)
            if payload is not None:
                publisher.put(payload)
            rate.wait()
    finally:
        token.undeclare()
        publisher.undeclare()
        report_path.parent.mkdir(parents=True, exist_ok=True)
        report = {"sid": sid, "exit": "stopped", "sent": source.sent}
        report_path.write_text(json.dumps(report, indent=2) + "\n")
    return ExitCode.OK
