"""Simulated-time runtime: master and slave in one process, stepped in lockstep.

The simulated clock advances in steps of the faster node's period; each node ticks every
``its period / that step`` steps (the arm slave at 1 kHz with a 500 Hz master: every step
and every other step). Each outgoing message goes through
the direction's :class:`netem.policy.LinkPolicy` (in simulated time) into a delay line and is
delivered to the peer at the first tick at or after its delivery time. A message sent at
tick k with zero delay arrives at tick k+1, as it would on a real link. The wall clock
the nodes see is the simulated clock, so message timestamps and measured delays are in
simulated seconds. A scripted human (``[human] source = "scripted"``) is evaluated on the
same clock and handed to the slave's ``human`` input as the ``teleop human`` process would
publish it. Deterministic for a given seed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from zenoh_teleop.common.bilateral.messages import Role
from zenoh_teleop.common.bilateral.stability import Verdict
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.node.base import EndpointNode, TelemetrySink
from zenoh_teleop.common.record.telemetry import TelemetryWriter
from zenoh_teleop.common.system.lifetime import interrupt_reason
from zenoh_teleop.netem.delay_line import DelayLine
from zenoh_teleop.netem.link_spec import link_specs
from zenoh_teleop.netem.policy import LinkCounters, LinkPolicy

ProgressCallback = Callable[[float, float], None]  # (sim time s, duration s)
# (role, scenario, sid, wall clock, telemetry sink) -> node; the application wires master/slave
NodeFactory = Callable[[Role, Scenario, str, Callable[[], float], TelemetrySink], EndpointNode]

_EPS_S = 1e-9  # delivery times are sums of floats; never miss a tick by rounding


@dataclass
class LockstepResult:
    """What a simulated-time run produced (telemetry lives in the files)."""

    sim_time_s: float
    wall_time_s: float
    verdicts: dict[str, Verdict]
    link: dict[str, LinkCounters]
    rejected: dict[str, int]
    frames_without_features: dict[str, int]
    telemetry_paths: dict[str, Path] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    interrupted: str = ""  # why the run stopped before its duration (Ctrl-C, SIGTERM), or ''

    @property
    def stable(self) -> bool:
        return all(v.stable for v in self.verdicts.values())

    @property
    def speed_x_realtime(self) -> float:
        return self.sim_time_s / max(self.wall_time_s, 1e-12)


def run_lockstep(
    scenario: Scenario,
    telemetry_dir: Path,
    node_factory: NodeFactory,
    sid: str = "sim",
    progress: ProgressCallback | None = None,
    stop_on_instability: bool = True,
    tick_times: list[float] | None = None,
    pictures_dir: Path | None = None,
) -> LockstepResult:
    """Run a scenario in simulated time, writing ``telemetry_dir/{master,slave}.msgpack``.

    ``tick_times``, if given, receives the wall time (s) of every lockstep iteration (both
    nodes' ticks and the link), for benchmarks; ``pictures_dir`` (a run folder) receives the
    rendered cameras' pictures (``plots/camera_<role>.png``).
    """
    sim_clock = _SimClock()
    paths = {role: telemetry_dir / f"{role}.msgpack" for role in ("master", "slave")}
    writers = {
        role: TelemetryWriter(
            paths[role],
            header={"role": role, "scenario": scenario.name, "runtime": "simtime", "sid": sid},
            flush_interval_s=1.0,
            clock=time.monotonic,
        )
        for role in paths
    }
    master = node_factory("master", scenario, sid, sim_clock, writers["master"].write)
    slave = node_factory("slave", scenario, sid, sim_clock, writers["slave"].write)
    seed = scenario.run.seed
    specs = link_specs(scenario)
    policies = {
        "m2s": LinkPolicy(specs["m2s"], seed * 2 + 1),
        "s2m": LinkPolicy(specs["s2m"], seed * 2 + 2),
    }
    lines: dict[str, DelayLine[bytes]] = {"m2s": DelayLine(), "s2m": DelayLine()}
    dt = min(master.dt_s, slave.dt_s)
    every_m = _ticks_per_step(master.dt_s, dt, "master")
    every_s = _ticks_per_step(slave.dt_s, dt, "slave")
    n_steps = round(scenario.run.duration_s / dt)
    human = _human_feed(scenario, slave)
    started = time.perf_counter()
    progress_every = max(1, round(1.0 / dt))
    interrupted = ""
    try:
        clock = time.perf_counter
        try:
            for k in range(n_steps):
                t0 = clock()
                now = k * dt
                sim_clock.now_s = now
                if human is not None:
                    human(now)
                slave_due, master_due = k % every_s == 0, k % every_m == 0
                if slave_due:
                    _deliver(lines["m2s"], slave, now)
                if master_due:
                    _deliver(lines["s2m"], master, now)
                    _send(policies["m2s"], lines["m2s"], master.tick(), now)
                    master.after_publish()
                if slave_due:
                    _send(policies["s2m"], lines["s2m"], slave.tick(), now)
                    slave.after_publish()
                if tick_times is not None:
                    tick_times.append(clock() - t0)
                if progress is not None and k % progress_every == 0:
                    progress(now, scenario.run.duration_s)
                if stop_on_instability and not (master.verdict.stable and slave.verdict.stable):
                    break
        except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: a partial, readable run
            interrupted = interrupt_reason(exc)
        sim_time = master.t_s
        if pictures_dir is not None:
            from zenoh_teleop.common.record.run_folder import write_camera_pictures

            for node in (master, slave):
                write_camera_pictures(pictures_dir, node.role, node.camera_snapshots)
    finally:
        for w in writers.values():
            w.close()
        master.close()
        slave.close()
    wall = time.perf_counter() - started
    nodes = {"master": master, "slave": slave}
    return LockstepResult(
        sim_time_s=sim_time,
        wall_time_s=wall,
        verdicts={r: n.verdict for r, n in nodes.items()},
        link={d: p.counters for d, p in policies.items()},
        rejected={r: n.decoder.rejected_total for r, n in nodes.items()},
        frames_without_features={r: n.counters.frames_without_features for r, n in nodes.items()},
        telemetry_paths=paths,
        warnings=sorted(set(master.warnings) | set(slave.warnings)),
        interrupted=interrupted,
    )


class _SimClock:
    """The wall clock of a simulated-time run: the lockstep's simulated time."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def _ticks_per_step(period_s: float, step_s: float, role: str) -> int:
    ratio = period_s / step_s
    if abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(
            f"{role}: control period {period_s} s is not a multiple of the lockstep's {step_s} s "
            "(make the control rates integer multiples of each other)"
        )
    return round(ratio)


def _human_feed(scenario: Scenario, slave: EndpointNode) -> Callable[[float], None] | None:
    """The scripted human, delivered to the slave's ``human`` input at simulated time."""
    handler = slave.side_inputs().get("human")
    if scenario.human.source != "scripted" or handler is None:
        return None
    from zenoh_teleop.common.arm.human_stream import ScriptedHumanSource

    source = ScriptedHumanSource(scenario.human)

    def feed(now_s: float) -> None:
        payload = source.due(now_s)
        if payload is not None:
            handler(payload, now_s)

    return feed


def _deliver(line: DelayLine[bytes], node: EndpointNode, now: float) -> None:
    for payload in line.pop_due(now + _EPS_S):
        node.deliver(payload, now)


def _send(policy: LinkPolicy, line: DelayLine[bytes], payload: bytes, now: float) -> None:
    for deliver_at in policy.route(now, len(payload)):
        line.push(deliver_at, payload)
