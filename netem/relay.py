"""``teleop link``: a Zenoh relay that emulates the Internet link between master and slave.

It subscribes to each node's state key ``teleop/<sid>/<role>/state``, asks the direction's
seeded :class:`LinkPolicy` when (and how often) each message is delivered, holds it in a
timer heap and republishes it on ``teleop/<sid>/net/<role>/state`` at that time. One
delivery thread sleeps on a condition variable until the earliest due message (no polling);
subscriber callbacks only route and push.

The clock is ``time.monotonic``. The relay measures its own timing error (actual publish time
minus planned delivery time) per direction and writes it, with the policy counters, to
``telemetry/link.json`` on exit.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, Protocol

import zenoh

from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.math.reservoir import Reservoir
from zenoh_teleop.common.record.json_file import write_json
from zenoh_teleop.common.transport.net import declare_alive, net_state_key, state_key
from zenoh_teleop.netem.delay_line import DelayLine
from zenoh_teleop.netem.policy import LinkDirectionSpec, LinkPolicy


class _Waitable(Protocol):
    """Anything with ``wait()`` that returns when the process should stop (an Event)."""

    def wait(self, timeout: float | None = None) -> bool: ...


DIRECTIONS = {"m2s": "master", "s2m": "slave"}  # direction -> the role whose state it carries


class LinkRelay:
    """Both directions of the emulated link on one Zenoh session."""

    def __init__(
        self,
        session: zenoh.Session,
        sid: str,
        specs: Mapping[str, LinkDirectionSpec],
        seed: int,
    ) -> None:
        self._session = session
        self._cond = threading.Condition()
        self._stopping = False
        self._line: DelayLine[tuple[str, bytes, float]] = DelayLine()
        self._policies = {
            d: LinkPolicy(specs[d], seed * 2 + i + 1) for i, d in enumerate(DIRECTIONS)
        }
        # bounded: a reservoir per direction, whatever the run's length (issue 14)
        self._errors_s = {d: Reservoir(seed=i) for i, d in enumerate(DIRECTIONS)}
        # BLOCK, not the nodes' DROP: the delivery thread may wait a little, but a message the
        # policy delivered must not vanish in the relay's own send queue (seen under CPU load).
        self._publishers = {
            d: session.declare_publisher(
                net_state_key(sid, role),
                priority=zenoh.Priority.REAL_TIME,
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,
            )
            for d, role in DIRECTIONS.items()
        }
        self._thread = threading.Thread(
            target=self._deliver_forever, name="link-delivery", daemon=True
        )
        self._thread.start()
        self._subscribers = [
            session.declare_subscriber(state_key(sid, role), self._callback(d))
            for d, role in DIRECTIONS.items()
        ]
        self._token = declare_alive(session, sid, "link")

    def _callback(self, direction: str) -> Any:
        policy = self._policies[direction]

        def on_sample(sample: zenoh.Sample) -> None:
            now = time.monotonic()
            payload = sample.payload.to_bytes()
            with self._cond:
                times = policy.route(now, len(payload))
                for t in times:
                    self._line.push(t, (direction, payload, t))
                if times:
                    self._cond.notify()

        return on_sample

    def _deliver_forever(self) -> None:
        while True:
            with self._cond:
                while not self._stopping:
                    due = self._line.next_due_s()
                    now = time.monotonic()
                    if due is not None and due <= now:
                        break
                    self._cond.wait(None if due is None else due - now)
                if self._stopping:
                    return
                batch = self._line.pop_due(time.monotonic())
            for direction, payload, planned in batch:
                self._publishers[direction].put(payload)
                self._errors_s[direction].add(time.monotonic() - planned)

    def stats(self) -> dict[str, Any]:
        """Counters and timing error per direction (ms)."""
        out: dict[str, Any] = {}
        for d, policy in self._policies.items():
            err = self._errors_s[d].stats(scale=1e3)
            out[d] = {
                "spec": asdict(policy.spec),
                "counters": asdict(policy.counters),
                "dropped": policy.counters.dropped,
                "timing_error_ms": {k: err[k] for k in ("median", "p99", "max")},
            }
        return out

    def close(self) -> None:
        """Stop delivering (messages still held are dropped), undeclare everything."""
        with self._cond:
            self._stopping = True
            self._cond.notify()
        self._thread.join(timeout=2.0)
        for sub in self._subscribers:
            sub.undeclare()
        self._token.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()

    def __enter__(self) -> LinkRelay:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def write_link_report(path: Path, report: Mapping[str, Any]) -> None:
    """Write ``link.json`` atomically (strict JSON)."""
    write_json(path, report)


def run_link_process(
    session: zenoh.Session,
    sid: str,
    specs: Mapping[str, LinkDirectionSpec],
    seed: int,
    report_path: Path,
    stop: _Waitable,
) -> int:
    """Relay until ``stop`` is set, then write the link report; returns exit status 0."""
    started = time.time()
    with LinkRelay(session, sid, specs, seed) as relay:
        stop.wait()
        report = {
            "sid": sid,
            "exit": "stopped",
            "started_wall_s": started,
            "stopped_wall_s": time.time(),
            **relay.stats(),
        }
    write_link_report(report_path, report)
    return ExitCode.OK
