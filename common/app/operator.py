"""``teleop operator``: the operator's device process of a live session.

Every period (``--rate``, default 100 Hz) it reads the backend (``zenoh_teleop.master.
operator_devices``), puts the wrench on ``teleop/<sid>/operator/input``
(``common.bilateral.operator_wire``, master body frame, N and N m), optionally records it, and
shows the backend the newest ``teleop/<sid>/operator/feedback`` of the master (which carries
the measured delays of both directions). It holds a
liveliness token ``teleop/<sid>/alive/operator/<inc>``. It ends on the backend's quit (exit 0),
SIGINT/SIGTERM (exit 0), or when ``stop`` is set, and writes nothing else: the master's
telemetry keeps what it applied.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from zenoh_teleop.common.bilateral.messages import new_incarnation
from zenoh_teleop.common.bilateral.operator_wire import (
    OperatorFeedback,
    OperatorInputMessage,
    decode_feedback,
    encode_input,
)
from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.runtime.rate import RateLoop
from zenoh_teleop.common.transport.net import Mailbox, declare_alive, declare_state_publisher
from zenoh_teleop.master.operator_devices import OperatorBackend, Recorder


def input_key(sid: str) -> str:
    return f"teleop/{sid}/operator/input"


def feedback_key(sid: str) -> str:
    return f"teleop/{sid}/operator/feedback"


@dataclass
class OperatorStats:
    sent: int = 0
    feedback: int = 0
    last_feedback: OperatorFeedback | None = None
    reason: str = ""


def run_operator(
    session: Any,
    sid: str,
    backend: OperatorBackend,
    stop: Any,
    rate_hz: float = 100.0,
    src: str | None = None,
    record: Path | None = None,
) -> tuple[int, OperatorStats]:
    """Run the device loop until the backend quits or ``stop`` (an Event) is set."""
    stats = OperatorStats()
    src = src or backend.name
    inc = new_incarnation()
    publisher = declare_state_publisher(session, input_key(sid))
    token = declare_alive(session, sid, "operator", inc)
    recorder: Recorder | None = None
    with Mailbox(session, feedback_key(sid), 4, time.time) as box:
        backend.open()
        try:
            t0_mono, t0_wall = time.monotonic(), time.time()
            if record is not None:
                recorder = Recorder(record, src, t0_wall)
            rate = RateLoop(1.0 / rate_hz)
            while not stop.is_set():
                t = time.monotonic() - t0_mono
                reading = backend.read(t)
                if reading.quit:
                    stats.reason = "quit"
                    break
                msg = OperatorInputMessage(
                    sid, src, inc, stats.sent, time.time(), reading.f, reading.tau
                )
                publisher.put(encode_input(msg))
                stats.sent += 1
                if recorder is not None:
                    recorder.add(t, reading)
                for payload, _ in box.drain():
                    fb = decode_feedback(payload, sid)
                    if fb is not None:
                        stats.feedback += 1
                        stats.last_feedback = fb
                backend.render(reading, stats.last_feedback)
                rate.wait()
            else:
                stats.reason = "stopped"
        finally:
            backend.close()
            if recorder is not None:
                recorder.close()
            token.undeclare()
            publisher.undeclare()
    return ExitCode.OK, stats
