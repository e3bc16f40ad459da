"""Real-time runtime: one node (master or slave) as its own OS process over Zenoh.

Lifecycle: draw this process's incarnation, open the session, declare the publisher, the
peer and command mailboxes and the liveliness token ``teleop/<sid>/alive/<role>/<inc>``;
wait (with a deadline) for the peer's token, and for the link's when the link is emulated;
engage; run ``tick`` paced by a deadline-based
:class:`RateLoop` until the scenario's duration or SIGINT/SIGTERM; shut down cleanly
(telemetry closed, token undeclared, session closed) and write a node report
``telemetry/<role>.json`` with loop, message and delay statistics.

With link emulation (the default of ``teleop run``) a node subscribes to
``teleop/<sid>/net/<peer>/state``, what the link relay republishes; on a real network it
subscribes to the peer's own ``teleop/<sid>/<peer>/state``.

Every message carries the sender's wall time (``time.time()``), so the one-way delay of each
accepted message is measured at the receiver. Across hosts whose clocks differ, each node
also estimates the peer's clock offset (:mod:`common.transport.clock_sync`, a background
thread) and reports the delays corrected by it beside the raw ones.
Twice a second a node publishes a small JSON status on ``teleop/<sid>/status/<role>`` for the
launcher's progress line.

The peer's liveliness is read at 50 Hz: its token's incarnation is the only one whose
messages the decoder accepts (a restarted peer is followed at once, its dead predecessor's
states still in the link are dropped), and a missing token holds the node. Operator commands
(``teleop engage``) arrive on ``teleop/<sid>/cmd/<role>``. Dropped messages and commands are
logged on stderr (the node's log) at most once a second.
"""

from __future__ import annotations

import ctypes
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from zenoh_teleop.common.bilateral.messages import Role, new_incarnation, peer_of
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.math.clock_offset import AppliedOffset, corrected_delay_s
from zenoh_teleop.common.math.reservoir import Reservoir
from zenoh_teleop.common.node.base import EndpointNode
from zenoh_teleop.common.record.telemetry import TelemetryWriter
from zenoh_teleop.common.runtime.rate import RateLoop
from zenoh_teleop.common.transport.clock_sync import ClockServer, ClockSync, clock_offset_from_env
from zenoh_teleop.common.transport.commands import RateLimitedLog, decode_command
from zenoh_teleop.common.transport.net import (
    LivelinessWatch,
    Mailbox,
    NetConfig,
    command_key,
    declare_alive,
    declare_state_publisher,
    net_state_key,
    open_session,
    state_key,
)

NodeBuilder = Callable[..., EndpointNode]


_PR_SET_TIMERSLACK = 29  # linux/prctl.h
LIVELINESS_PERIOD_S = 0.02  # how often the loop reads the peer's token (s): 50 Hz at any rate


def tune_for_real_time(slack_ns: int = 1000) -> bool:
    """Process settings for a 500 Hz loop: Linux timer slack (default 50 µs) lowered to
    ``slack_ns``, which halves the median wake-up lateness at no CPU cost (measured here).

    The GIL switch interval is left at Python's 5 ms: 0.5 ms was tried and cut the achieved
    loop rate of ``teleop run`` from 472 to 387 Hz on these machines (more GIL hand-offs
    between the loop and the Zenoh callback threads). Returns whether the slack was set.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return bool(libc.prctl(_PR_SET_TIMERSLACK, slack_ns, 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False


def status_key(sid: str, role: str) -> str:
    """Low-rate JSON status of a process: ``teleop/<sid>/status/<role>``."""
    return f"teleop/{sid}/status/{role}"


@dataclass(frozen=True)
class NodeProcessOptions:
    """How one node process joins a session."""

    role: Role
    sid: str
    out_dir: Path
    net: NetConfig = field(default_factory=NetConfig)
    via_link: bool = True
    peer_wait_s: float = 60.0
    status_hz: float = 2.0
    stream_hz: float = 0.0  # the camera's viewer stream ([camera] stream_hz; 0 = off)


class StopFlag(threading.Event):
    """An Event set by SIGINT/SIGTERM once :meth:`install` ran; loops check it once per period."""

    def __init__(self) -> None:
        super().__init__()
        self.signal_name = ""  # the first stopping signal's name
        self._signalled = False

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)

    def _handler(self, signum: int, _frame: FrameType | None) -> None:
        # Only the first signal sets the Event. A later one (the parent-death SIGTERM and the
        # parent-watch's own, Ctrl-C twice) can interrupt this very handler inside set(),
        # which holds the Event's lock: setting again there would wait on that lock forever.
        if self._signalled:
            return
        self._signalled = True
        self.signal_name = signal.Signals(signum).name
        self.set()


def _delay_stats_ms(delays_s: Reservoir) -> dict[str, float]:
    return delays_s.stats(scale=1e3)


def _image_stream(opts: NodeProcessOptions) -> dict[str, Any]:
    """The builder's ``image_stream`` keyword: the camera's viewer stream, if ``stream_hz`` > 0
    (kept off the builder's call for builders that take none)."""
    if opts.stream_hz <= 0.0:
        return {}
    from zenoh_teleop.common.transport.image_stream import ZenohImageStream, worker_net

    return {
        "image_stream": ZenohImageStream(
            worker_net(opts.net),
            opts.sid,
            opts.role,
            opts.stream_hz,
            str(opts.out_dir / "images" / f"{opts.role}.msgpack"),
        )
    }


def wall_clock(offset_s: float) -> Callable[[], float]:
    """``time.time`` shifted by ``offset_s`` (s): a node's wall clock (0 but in tests)."""
    if offset_s == 0.0:
        return time.time
    return lambda: time.time() + offset_s


def run_node_process(
    scenario: Scenario, opts: NodeProcessOptions, build: NodeBuilder, stop: StopFlag
) -> int:
    """Run one node until done; returns the process exit status (an :class:`ExitCode`).

    Whatever happens, the telemetry is closed and ``telemetry/<role>.json`` says how the
    node ended (``exit``), so an aborted run is readable.
    """
    role, sid = opts.role, opts.sid
    peer_role = peer_of(role)
    tune_for_real_time()
    round_trip = scenario.link.m2s_delay_s + scenario.link.s2m_delay_s
    wall = wall_clock(clock_offset_from_env())
    report: dict[str, Any] = {"role": role, "sid": sid, "exit": "starting"}
    writer = TelemetryWriter(
        opts.out_dir / "telemetry" / f"{role}.msgpack",
        header={"role": role, "scenario": scenario.name, "runtime": "realtime", "sid": sid},
    )
    node: EndpointNode | None = None
    record = LoopRecord()
    incarnation = new_incarnation()
    report["incarnation"] = incarnation
    try:
        with ExitStack() as stack:
            session = open_session(opts.net, round_trip)
            stack.callback(session.close)
            peer_key = net_state_key(sid, peer_role) if opts.via_link else state_key(sid, peer_role)
            io = _NodeIo(
                publisher=declare_state_publisher(session, state_key(sid, role)),
                status_pub=session.declare_publisher(status_key(sid, role)),
                mailbox=stack.enter_context(Mailbox(session, peer_key, clock=wall)),
                commands=stack.enter_context(Mailbox(session, command_key(sid, role), 16)),
                watch=stack.enter_context(LivelinessWatch(session, sid)),
                writer=writer,
                wall=wall,
            )
            stack.callback(ClockServer(session, sid, role, wall).close)
            io.clock = ClockSync(session, sid, peer_role, wall)
            stack.callback(io.clock.close)
            token = declare_alive(session, sid, role, incarnation)
            stack.callback(token.undeclare)
            needed: set[str] = {peer_role, "link"} if opts.via_link else {peer_role}
            if role == "slave" and scenario.human.source != "none":
                needed.add("human")  # the arm must know where the human is before it moves
            writer.event("waiting", wall=wall(), needed=sorted(needed))
            if not _wait_for_roles(io.watch, needed, opts.peer_wait_s, stop):
                if stop.is_set():
                    report["exit"] = f"stopped by {stop.signal_name or 'request'} before engaging"
                    return ExitCode.OK
                missing = sorted(needed - io.watch.alive())
                report["exit"] = (
                    f"no peer: {', '.join(missing)} not alive after {opts.peer_wait_s} s"
                )
                return ExitCode.NO_PEER
            io.mailbox.drain()  # anything that arrived before engagement is stale
            node = build(role, scenario, sid, wall, writer.write, **_image_stream(opts))
            node.incarnation = incarnation
            stack.callback(node.close)
            for name, handler in node.side_inputs().items():
                box = stack.enter_context(Mailbox(session, f"teleop/{sid}/{name}", 64, wall))
                io.side_inputs.append((box, handler))
            for name, produce in node.side_outputs().items():
                pub = declare_state_publisher(session, f"teleop/{sid}/{name}")
                io.side_outputs.append((pub, produce))
            writer.event("engaged", wall=wall(), t=0.0, incarnation=incarnation)
            record.io = io
            status, reason = _loop(scenario, node, io, stop, opts, record)
            report["exit"] = reason
            writer.event("finished", wall=wall(), t=node.t_s, reason=reason)
            return status
    except Exception as exc:
        report["exit"] = f"error: {type(exc).__name__}: {exc}"
        raise
    finally:
        report.update(record.report())
        if node is not None:
            report.update(_node_report(node))
            from zenoh_teleop.common.record.run_folder import write_camera_pictures

            write_camera_pictures(opts.out_dir, role, node.camera_snapshots)
        _write_json(opts.out_dir / "telemetry" / f"{role}.json", report)
        writer.close()


def _wait_for_roles(
    watch: LivelinessWatch, roles: set[str], timeout_s: float, stop: StopFlag
) -> bool:
    deadline = time.monotonic() + timeout_s
    while not stop.is_set():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        if watch.wait_for(roles, min(left, 0.2)):
            return True
    return False


@dataclass
class _NodeIo:
    """What a node process talks to: its publishers, mailboxes, liveliness watch, telemetry."""

    publisher: Any
    status_pub: Any
    mailbox: Mailbox
    commands: Mailbox
    watch: LivelinessWatch
    writer: TelemetryWriter
    wall: Callable[[], float] = time.time
    clock: ClockSync | None = None
    applied_offset: AppliedOffset = field(default_factory=AppliedOffset)
    rejection_log: RateLimitedLog = field(default_factory=lambda: RateLimitedLog("messages"))
    command_log: RateLimitedLog = field(default_factory=lambda: RateLimitedLog("commands"))
    bad_commands: dict[str, int] = field(default_factory=dict)
    engage_requests: int = 0
    side_inputs: list[tuple[Mailbox, Callable[[object, float], object]]] = field(
        default_factory=list
    )
    side_outputs: list[tuple[Any, Callable[[], bytes | None]]] = field(default_factory=list)


def _follow_peer(node: EndpointNode, watch: LivelinessWatch) -> None:
    """Peer alive iff it holds a token; accept only the incarnation that token names.

    A new incarnation (a restarted peer) restarts the seq filter and forgets the old one's
    state, so the supervisor re-engages on the new process's first state, not on its dead
    predecessor's last ones still in the link.
    """
    inc = watch.live_incarnation(node.peer_role)
    if inc is not None and node.decoder.expect_incarnation(inc):
        node.endpoint.forget_peer()
    node.peer_alive = inc is not None


def _handle_commands(node: EndpointNode, io: _NodeIo) -> None:
    for payload, _ in io.commands.drain():
        name, reason, detail = decode_command(payload)
        if name is None:
            io.bad_commands[reason] = io.bad_commands.get(reason, 0) + 1
            line = io.command_log.line(time.monotonic(), io.bad_commands, f"{reason}: {detail}")
            if line is not None:
                print(f"teleop {node.role}: {line}", file=sys.stderr, flush=True)
            continue
        io.engage_requests += 1
        io.writer.event("command", wall=io.wall(), t=node.t_s, cmd=name, mode=node.supervisor.mode)
        node.supervisor.request_engage()


def _log_rejections(node: EndpointNode, io: _NodeIo) -> None:
    last = node.decoder.last_rejection
    if last is None:
        return
    line = io.rejection_log.line(time.monotonic(), node.decoder.rejections, f"{last[0]}: {last[1]}")
    if line is not None:
        print(f"teleop {node.role}: {line}", file=sys.stderr, flush=True)


def _loop(
    scenario: Scenario,
    node: EndpointNode,
    io: _NodeIo,
    stop: StopFlag,
    opts: NodeProcessOptions,
    record: LoopRecord,
) -> tuple[int, str]:
    duration = scenario.run.duration_s
    rate = record.rate = RateLoop(node.dt_s)
    delays = record.delays_s  # bounded whatever the duration
    work, frame_work = record.work_s, record.frame_tick_work_s
    counters = node.counters
    offset_s = math.nan  # the peer's clock minus ours, refreshed with the status
    status_period = 1.0 / opts.status_hz
    next_status = next_liveliness = time.monotonic()
    _follow_peer(node, io.watch)
    while True:
        started, frames = time.monotonic(), counters.frames
        if started >= next_liveliness:  # a dead peer holds the slave at once
            next_liveliness = time.monotonic() + LIVELINESS_PERIOD_S
            _follow_peer(node, io.watch)
            _handle_commands(node, io)
            _log_rejections(node, io)
        if stop.is_set():
            return ExitCode.OK, f"stopped by {stop.signal_name or 'request'}"
        if node.t_s >= duration - 1e-9:
            return ExitCode.OK, "completed"
        for box, handler in io.side_inputs:
            for payload, received_wall in box.drain():
                handler(payload, received_wall)
        for payload, received_wall in io.mailbox.drain():
            msg = node.deliver(payload, received_wall)
            if msg is not None:
                measured = received_wall - msg.t
                delays.add(measured)
                if not math.isnan(offset_s):  # an estimate exists
                    record.corrected_delays_s.add(corrected_delay_s(measured, offset_s))
        io.publisher.put(node.tick())
        for pub, produce in io.side_outputs:
            extra_payload = produce()
            if extra_payload is not None:
                pub.put(extra_payload)
        node.after_publish()
        if not node.verdict.stable:
            return (
                ExitCode.UNSTABLE,
                f"unstable: {node.verdict.reason} at t={node.verdict.t_s:.2f} s",
            )
        now = time.monotonic()
        if now >= next_status:
            next_status = now + status_period
            io.status_pub.put(json.dumps(_status(node, delays)).encode())
            offset_s = _log_clock(node, io, offset_s)
            if not math.isnan(offset_s):
                node.endpoint.peer_clock_offset_s = offset_s
        spent = time.monotonic() - started
        work.add(spent)
        if counters.frames != frames:
            frame_work.add(spent)
        rate.wait()


def _log_clock(node: EndpointNode, io: _NodeIo, offset_s: float) -> float:
    """A telemetry event with the clock offset estimate and the offset applied after the gate
    (common.math.clock_offset.AppliedOffset); returns the applied offset (s), or the last."""
    est = io.clock.estimate() if io.clock is not None else None
    if est is None:
        return offset_s
    applied = io.applied_offset.update(est)
    io.writer.event(
        "clock",
        wall=io.wall(),
        t=node.t_s,
        offset_s=est.offset_s,
        uncertainty_s=est.uncertainty_s,
        applied_offset_s=applied,
    )
    return applied


def _status(node: EndpointNode, delays: Reservoir) -> dict[str, Any]:
    return {
        "role": node.role,
        "t": node.t_s,
        "p_co": [float(x) for x in node.status_p_co],
        "peer_delay_ms": delays.last * 1e3 if delays else None,
        "received": node.endpoint.counters.received,
        "mode": node.supervisor.mode,
        "coupling_gain": node.supervisor.alpha,  # α: 0 in hold, ramping in align, 1 engaged
        "rejected": node.decoder.rejected_total,
        **node.status_extra(),
    }


def _node_report(node: EndpointNode) -> dict[str, Any]:
    return {
        "t_end_s": node.t_s,
        "counters": {**asdict(node.counters), **asdict(node.endpoint.counters)},
        "rejections": node.decoder.rejections,
        "rejected_total": node.decoder.rejected_total,
        "stable": node.verdict.stable,
        "instability": node.verdict.reason,
        "link_losses": node.supervisor.losses,
        "warnings": node.warnings,
        "final_mode": node.supervisor.mode,
        "peer_incarnation": node.decoder.expected_incarnation,
        **node.report_extra(),
    }


def _write_json(path: Path, report: dict[str, Any]) -> None:
    from zenoh_teleop.common.record.json_file import write_json

    write_json(path, report)


@dataclass
class LoopRecord:
    """What the control loop measured; :meth:`report` turns it into plain report values."""

    rate: RateLoop | None = None
    io: _NodeIo | None = None
    delays_s: Reservoir = field(default_factory=Reservoir)  # peer delay per accepted message (s)
    # the same, corrected by the clock offset estimate once there is one (s)
    corrected_delays_s: Reservoir = field(default_factory=Reservoir)
    # a loop iteration's own time (s, wake-up to sleep): every tick, and those taking a frame
    work_s: Reservoir = field(default_factory=Reservoir)
    frame_tick_work_s: Reservoir = field(default_factory=Reservoir)

    def report(self) -> dict[str, Any]:
        out: dict[str, Any] = {"peer_delay_ms": _delay_stats_ms(self.delays_s)}
        if self.corrected_delays_s:
            out["peer_delay_corrected_ms"] = _delay_stats_ms(self.corrected_delays_s)
        if self.io is not None and self.io.clock is not None:
            gate = self.io.applied_offset
            out["clock"] = {
                **self.io.clock.report(),
                "applied_offset_s": None if math.isnan(gate.offset_s) else gate.offset_s,
                "estimates_refused": gate.refused,
                "estimates_slewed": gate.slewed,
            }
        if self.io is not None:
            out["engage_requests"] = self.io.engage_requests
            out["bad_commands"] = self.io.bad_commands
            out["side_input_overflow"] = sum(box.dropped_overflow for box, _ in self.io.side_inputs)
        if self.rate is not None:
            st = self.rate.stats
            out["loop"] = {
                "rate_hz": st.achieved_rate_hz,
                "overrun_frac": st.overrun_frac,
                "ticks": st.ticks,
                "overruns": st.overruns,
                "lateness_median_ms": st.lateness_median_s * 1e3,
                "lateness_p99_ms": st.lateness_p99_s * 1e3,
                "work_ms": self.work_s.stats(scale=1e3),
                "frame_tick_work_ms": self.frame_tick_work_s.stats(scale=1e3),
            }
        return out
