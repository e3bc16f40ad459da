"""``teleop bench``: performance figures as JSON, each with a baseline from the same run.

The machines are shared and noisy, so every figure comes with a baseline measured in the
same process right before it, and the ratio between the two is the number to compare
across runs.

``--sim``: simulated-time speed of ``paper-contact`` (two nodes, 1 kHz physics, 500 Hz
control, 30 Hz features) against the bare physics of the same two worlds, and where a node
tick's time goes (:mod:`.bench_tick`, from a second, instrumented run).
"""

from __future__ import annotations

import collections
import struct
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zenoh_teleop.common.app.bench_tick import tick_stages
from zenoh_teleop.common.app.launcher import teleop_command
from zenoh_teleop.common.app.roles import build_role
from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.common.math.stats import median_p99, median_p99_dict
from zenoh_teleop.common.node.teleop_node import initial_pose, target_points
from zenoh_teleop.common.runtime.lockstep import run_lockstep


def _percentiles_us(samples_s: list[float]) -> dict[str, float]:
    return median_p99_dict(samples_s, scale=1e6, suffix="_us")


def bench_physics_only(seconds: float) -> dict[str, Any]:
    """Two quadrotor worlds stepped with a constant wrench: the floor of the sim's cost.

    ``speed_x_realtime`` from the wall clock, ``cpu_speed_x_realtime`` from this process's
    CPU time (what one core spent, whatever else the machine ran meanwhile)."""
    from zenoh_teleop.common.sim.quadrotor import QuadrotorSpec, QuadrotorWorld

    scenario = load_scenario("paper-contact")
    spec = QuadrotorSpec(physics_hz=scenario.run.physics_hz)
    worlds = [
        QuadrotorWorld(spec, target_points(scenario), initial_pose(scenario, role))
        for role in ("master", "slave")
    ]
    substeps = round(scenario.run.physics_hz / scenario.run.control_hz)
    n = round(seconds * scenario.run.control_hz)
    zero = np.zeros(3)
    started, cpu_started = time.perf_counter(), time.process_time()
    for _ in range(n):
        for w in worlds:
            w.apply_body_wrench(zero, zero)
            w.step(substeps)
            w.relative_pose()
            w.body_velocity()
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    for w in worlds:
        w.close()
    return {
        "speed_x_realtime": seconds / wall,
        "cpu_speed_x_realtime": seconds / max(cpu, 1e-9),
        "wall_s": wall,
    }


def _sim_run(seconds: float) -> dict[str, Any]:
    """One uninstrumented simulated-time run of paper-contact (wall and CPU speed)."""
    scenario = load_scenario("paper-contact", duration_s=seconds)
    with tempfile.TemporaryDirectory() as tmp:
        tick_times: list[float] = []
        cpu_started = time.process_time()
        result = run_lockstep(scenario, Path(tmp), build_role, tick_times=tick_times)
        cpu = time.process_time() - cpu_started
    return {
        "speed_x_realtime": result.speed_x_realtime,
        "cpu_speed_x_realtime": result.sim_time_s / max(cpu, 1e-9),
        "sim_time_s": result.sim_time_s,
        "tick_times": tick_times,
    }


def bench_sim(seconds: float, repeats: int = 3) -> dict[str, Any]:
    """Simulated-time speed of paper-contact with everything in the loop, against the
    physics alone, measured ``repeats`` times each, interleaved (medians reported).

    ``ratio_to_physics_only`` is the median of the per-repeat ratios of CPU-time speeds:
    on a shared machine the wall clock also counts the time other processes took the core.
    """
    runs, floors = [], []
    for _ in range(repeats):
        floors.append(bench_physics_only(seconds))
        runs.append(_sim_run(seconds))
    ratios = [
        r["cpu_speed_x_realtime"] / f["cpu_speed_x_realtime"]
        for r, f in zip(runs, floors, strict=True)
    ]
    wall_ratios = [
        r["speed_x_realtime"] / f["speed_x_realtime"] for r, f in zip(runs, floors, strict=True)
    ]
    scenario = load_scenario("paper-contact", duration_s=seconds)
    stages = tick_stages(load_scenario("paper-contact", duration_s=min(seconds, 10.0)))

    def median_of(rows: list[dict[str, Any]], key: str) -> float:
        return float(np.median([r[key] for r in rows]))

    return {
        "scenario": scenario.name,
        "sim_seconds": runs[0]["sim_time_s"],
        "repeats": repeats,
        "speed_x_realtime": median_of(runs, "speed_x_realtime"),
        "cpu_speed_x_realtime": median_of(runs, "cpu_speed_x_realtime"),
        "physics_only_speed_x_realtime": median_of(floors, "speed_x_realtime"),
        "physics_only_cpu_speed_x_realtime": median_of(floors, "cpu_speed_x_realtime"),
        "ratio_to_physics_only": float(np.median(ratios)),
        "wall_ratio_to_physics_only": float(np.median(wall_ratios)),
        "tick_pair": _percentiles_us([t for r in runs for t in r["tick_times"]]),
        "tick_stages": stages,
        "control_hz": scenario.run.control_hz,
        "physics_hz": scenario.run.physics_hz,
        "camera_hz": scenario.camera.rate_hz,
    }


def _state_message(seq: int, t: float) -> Any:
    from zenoh_teleop.common.bilateral.messages import StateMessage

    v = np.array([0.1, -0.2, 2.5])
    return StateMessage(
        sid="bench",
        role="master",
        seq=seq,
        t=t,
        ts=seq * 0.002,
        p=v,
        zeta=v * 0.1,
        vel=v * 0.01,
        omega=v * 0.01,
        f=v,
        tau=v * 0.1,
        # what a node with the paper law on both channels sends besides its state
        extra={f"{ch}.{e}": (0.5, 0.25, 1.0) for ch in ("pos", "att") for e in ("e_in", "e_out")},
    )


def _paced(n: int, rate_hz: float, send: Any) -> None:
    from zenoh_teleop.common.runtime.rate import RateLoop

    loop = RateLoop(1.0 / rate_hz)
    for k in range(n):
        send(k)
        loop.wait()


@dataclass
class _Stream:
    """Per-message times (s) of one bench_transport stream: the whole latency and its parts,
    the sender's work until put returns, Zenoh's hand-over until the loop holds the payload,
    and the loop's work on it (decode and validate, or unpack)."""

    latency: list[float] = field(default_factory=list)
    send: list[float] = field(default_factory=list)
    zenoh: list[float] = field(default_factory=list)
    receive: list[float] = field(default_factory=list)

    def add(self, started: float, put: float, held: float, sent: float, done: float) -> None:
        """One message: send started, put returned, loop held the payload, the time the
        payload carries, loop done with it (s). A late one (sent before ``started``) is
        counted in the latency only."""
        self.latency.append(done - sent)
        if sent == started:
            self.send.append(put - started)
            self.zenoh.append(held - put)
            self.receive.append(done - held)

    def stats(self) -> dict[str, Any]:
        parts = ("latency", "send", "zenoh", "receive")
        return {name: _percentiles_us(getattr(self, name)) for name in parts}


class _Inbox:
    """A subscriber callback's payloads for the loop thread, as a node's mailbox hands them
    to its tick, with a wake-up for a loop that waits for the next one."""

    def __init__(self) -> None:
        self._payloads: collections.deque[bytes] = collections.deque()
        self._arrived = threading.Event()

    def on_sample(self, sample: Any) -> None:
        self._payloads.append(sample.payload.to_bytes())
        self._arrived.set()

    def take(self, timeout_s: float) -> list[bytes]:
        """Every waiting payload, oldest first, after waiting up to ``timeout_s`` (s) for one."""
        if not self._payloads:
            self._arrived.wait(timeout_s)
        self._arrived.clear()
        return [self._payloads.popleft() for _ in range(len(self._payloads))]


_VECTOR_FIELDS = ("p", "zeta", "vel", "omega", "f", "tau")
_SEND_TIME = struct.Struct("<d")  # the bare stream's payload starts with its send time (s)
_ARRIVAL_TIMEOUT_S = 0.02  # a DROP publisher may lose a put; the loop then goes on


def _bench_streams(
    a: Any,
    b: Any,
    n: int,
    rate_hz: float,
    fields: dict[str, Any],
    bare_payload: bytearray,
    project: _Stream,
    bare: _Stream,
) -> None:
    """The two streams of :func:`bench_transport` over the session pair ``a`` -> ``b``."""
    from zenoh_teleop.common.bilateral.messages import StateDecoder, StateEncoder, StateMessage
    from zenoh_teleop.common.transport.net import (
        declare_state_publisher,
        declare_state_subscriber,
        wait_matched,
    )

    encode = StateEncoder().encode  # as a node does: one encoder, its layouts compiled once
    decode = StateDecoder(sid="bench", role="master").decode
    clock = time.monotonic
    project_in, bare_in = _Inbox(), _Inbox()
    subs = [
        declare_state_subscriber(b, "bench/project", project_in.on_sample),
        declare_state_subscriber(b, "bench/bare", bare_in.on_sample),
    ]
    pub_project = declare_state_publisher(a, "bench/project")
    pub_bare = declare_state_publisher(a, "bench/bare")
    wait_matched(pub_project, 10.0)
    wait_matched(pub_bare, 10.0)

    sid, role, mode, extra, inc = (fields[k] for k in ("sid", "role", "mode", "extra", "inc"))
    p, zeta, vel, omega, f, tau = (fields[k] for k in _VECTOR_FIELDS)

    def send_project(k: int) -> None:
        # the message's t carries the monotonic send time (the decoder only rejects the future);
        # built positionally, as the endpoint builds it (keywords cost a NamedTuple ~2 µs more)
        started = clock()
        sent = StateMessage(
            sid, role, k, started, k * 0.002, p, zeta, vel, omega, f, tau, mode, extra, inc
        )
        pub_project.put(encode(sent))
        put = clock()
        for data in project_in.take(_ARRIVAL_TIMEOUT_S):
            held = clock()
            msg = decode(data, time.time())
            if msg is not None:
                project.add(started, put, held, msg.t, clock())

    def send_bare(k: int) -> None:
        started = clock()
        _SEND_TIME.pack_into(bare_payload, 0, started)
        pub_bare.put(bytes(bare_payload))
        put = clock()
        for data in bare_in.take(_ARRIVAL_TIMEOUT_S):
            held = clock()
            (sent,) = _SEND_TIME.unpack_from(data)
            bare.add(started, put, held, sent, clock())

    _paced(2 * n, rate_hz, lambda k: (send_project if (k // 50) % 2 == 0 else send_bare)(k))
    for sub in subs:
        sub.undeclare()


def bench_transport(n: int = 2000, rate_hz: float = 500.0) -> dict[str, Any]:
    """One-way latency of the node state path vs a bare Zenoh put of the same bytes.

    Two sessions in this process on loopback. Both streams are declared alike (REAL_TIME,
    DROP, express; the mailboxes' subscriber) and sent in alternating blocks of 50 at
    ``rate_hz``, so they see the same load. The loop thread sends, then waits for the
    payload and works on it, as a node's tick works on what its mailbox collected. A latency
    runs from the monotonic time taken first thing in the send to the one taken once the loop
    holds the sent time. Project: a StateMessage built from the prepared vectors (tuples, as
    a tick hands them) and coupling fields, encoded, put, received, decoded and validated.
    Bare: the send time packed into as many prepared bytes, put, received, unpacked.
    ``stages_us`` splits the latency.
    """
    from zenoh_teleop.common.bilateral.messages import encode
    from zenoh_teleop.common.transport.net import NetConfig, free_tcp_port, open_session

    # what a node's tick hands the encoder (three floats per vector); seq and times per message
    fields: dict[str, Any] = {
        k: tuple(map(float, v)) if k in _VECTOR_FIELDS else v
        for k, v in _fields(_state_message(0, 0.0)).items()
        if k not in ("seq", "t", "ts")
    }
    size = len(encode(_state_message(0, 0.0)))
    bare_payload = bytearray(size)
    project, bare = _Stream(), _Stream()

    port = free_tcp_port()
    a = open_session(NetConfig(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        b = open_session(NetConfig(connect=(f"tcp/127.0.0.1:{port}",)))
    except BaseException:
        a.close()
        raise
    try:
        _bench_streams(a, b, n, rate_hz, fields, bare_payload, project, bare)
    finally:  # an error must not leave Zenoh's threads holding the process open
        b.close()
        a.close()

    p_med, p_p99 = median_p99(project.latency, 1e6)
    b_med, b_p99 = median_p99(bare.latency, 1e6)
    return {
        "messages": n,
        "bytes": size,
        "project_median_us": p_med,
        "project_p99_us": p_p99,
        "bare_median_us": b_med,
        "bare_p99_us": b_p99,
        "overhead_median_us": p_med - b_med,
        "ratio_median": p_med / b_med,
        "project_received": len(project.latency),
        "bare_received": len(bare.latency),
        "stages_us": {"project": project.stats(), "bare": bare.stats()},
    }


_PAUSES = ("none", "sleep", "spin")


def _pause(kind: str, seconds: float) -> None:
    """``time.sleep`` ("sleep") or a busy wait on the clock ("spin") for ``seconds`` (s);
    any other kind is no pause."""
    if kind == "sleep":
        time.sleep(seconds)
    elif kind == "spin":
        until = time.perf_counter() + seconds
        while time.perf_counter() < until:
            pass


def bench_decode_after_pause(n: int = 1000, period_s: float = 0.002) -> dict[str, Any]:
    """Decode time (µs, median and p99) of one state message right after each of three
    pauses of ``period_s``: none (back to back), a sleep (what a real-time tick's decode
    follows), and a busy wait of the same length; ``n`` decodes per pause, in alternating
    blocks of 50 so the three see the same machine.

    The same bytes take the same path in all three, so what the sleep adds over the busy
    wait is the cost of resuming an idle CPU (on this VM probably its caches, lost while the
    vCPU was halted), not of the decoder's work. 50 untimed decodes come first.
    """
    from zenoh_teleop.common.bilateral.messages import StateDecoder, StateEncoder, StateMessage

    fields = _fields(_state_message(0, 0.0))
    encoder, decoder = StateEncoder(), StateDecoder(sid="bench", role="master")
    times: dict[str, list[float]] = {kind: [] for kind in _PAUSES}
    clock = time.perf_counter
    blocks = range(0, n, 50)
    schedule = [kind for b in blocks for kind in _PAUSES for _ in range(min(50, n - b))]
    for k, kind in enumerate(["warm-up"] * 50 + schedule):
        now = time.time()
        data = encoder.encode(StateMessage(**{**fields, "seq": k, "t": now, "ts": now}))
        _pause(kind, period_s)
        started = clock()
        decoded = decoder.decode(data, now)
        finished = clock()
        if decoded is None:
            raise RuntimeError(f"bench message {k} rejected: {decoder.last_rejection}")
        if kind in times:
            times[kind].append(finished - started)
    return {
        "messages_per_pause": n,
        "pause_s": period_s,
        **{f"after_{kind}": _percentiles_us(times[kind]) for kind in _PAUSES},
    }


def bench_link(seconds: float = 10.0, rate_hz: float = 500.0) -> dict[str, Any]:
    """Delay accuracy of a real ``teleop link`` process at 540/880 ms, 500 Hz both ways."""
    import os
    import signal
    import subprocess

    from zenoh_teleop.common.bilateral.messages import StateDecoder, StateMessage, encode
    from zenoh_teleop.common.transport.net import (
        LivelinessWatch,
        NetConfig,
        declare_state_publisher,
        free_tcp_port,
        net_state_key,
        open_session,
        state_key,
    )

    delays = {"m2s": 0.54, "s2m": 0.88}
    port = free_tcp_port()
    sid = "benchlink"
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            *teleop_command(),
            "link",
            "paper-experiment",
            "--sid",
            sid,
            "--out",
            tmp,
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--set",
            f"link.m2s_delay_s={delays['m2s']}",
            "--set",
            f"link.s2m_delay_s={delays['s2m']}",
        ]
        session = open_session(NetConfig(listen=(f"tcp/127.0.0.1:{port}",)), 1.42)
        proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )
        errors: dict[str, list[float]] = {"m2s": [], "s2m": []}
        try:
            with LivelinessWatch(session, sid) as watch:
                if not watch.wait_for({"link"}, 60.0):
                    raise RuntimeError("teleop link did not come up within 60 s")
            decoders = {
                d: StateDecoder(sid=sid, role=r) for d, r in (("m2s", "master"), ("s2m", "slave"))
            }

            def on_net(direction: str) -> Any:
                def cb(sample: Any) -> None:
                    now = time.time()
                    msg = decoders[direction].decode(sample.payload.to_bytes(), now)
                    if msg is not None:
                        errors[direction].append(now - msg.t - delays[direction])

                return cb

            subs = [
                session.declare_subscriber(net_state_key(sid, "master"), on_net("m2s")),
                session.declare_subscriber(net_state_key(sid, "slave"), on_net("s2m")),
            ]
            pubs = {
                r: declare_state_publisher(session, state_key(sid, r)) for r in ("master", "slave")
            }

            def send(k: int) -> None:
                for role, pub in pubs.items():
                    m = _state_message(k, time.time())
                    pub.put(encode(StateMessage(**{**_fields(m), "sid": sid, "role": role})))

            _paced(round(seconds * rate_hz), rate_hz, send)
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                time.sleep(0.05)  # let the last 0.88 s of held messages arrive
            for sub in subs:
                sub.undeclare()
        finally:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
            session.close()
    out: dict[str, Any] = {"seconds": seconds, "rate_hz": rate_hz}
    all_err = np.abs(np.concatenate([np.asarray(e) for e in errors.values()])) * 1e3
    for d, e in errors.items():
        a = np.abs(np.asarray(e)) * 1e3
        out[d] = {
            "received": int(a.size),
            "median_ms": float(np.median(a)),
            "p99_ms": float(np.percentile(a, 99)),
        }
    out["delay_err_ms"] = {
        "median": float(np.median(all_err)),
        "p99": float(np.percentile(all_err, 99)),
    }
    return out


def _fields(msg: Any) -> dict[str, Any]:
    return dict(msg._asdict())


def bench_bare_loop(seconds: float = 5.0, rate_hz: float = 500.0) -> dict[str, Any]:
    """A RateLoop doing nothing: what this machine's scheduler alone costs a 500 Hz loop.

    On the shared VMs used here even this loop sees wake-ups tens of ms late now and then,
    so it is the baseline the node loops are compared with.
    """
    from zenoh_teleop.common.runtime.rate import RateLoop
    from zenoh_teleop.common.runtime.realtime import tune_for_real_time

    tune_for_real_time()
    loop = RateLoop(1.0 / rate_hz)
    for _ in range(round(seconds * rate_hz)):
        loop.wait()
    st = loop.stats
    return {
        "rate_hz": st.achieved_rate_hz,
        "overrun_frac": st.overrun_frac,
        "lateness_median_ms": st.lateness_median_s * 1e3,
        "lateness_p99_ms": st.lateness_p99_s * 1e3,
        "lateness_max_ms": st.lateness_max_s * 1e3,
    }


def bench_camera_node(seconds: float = 10.0) -> dict[str, Any]:
    """Rendered-camera cost per frame, the camera worker's round trip, and the loop timing of
    ``teleop run`` with rendered cameras (160x120, 30 Hz) in camera workers, rendered inside
    the control tick, and with the analytic camera, one after the other in this run.

    ``overrun_frac`` sums up the three runs (worst node of each); ``worker_overrun_ratio``
    divides the worker's by the analytic run's (None when the analytic run had none).
    """
    from zenoh_teleop.common.sim.camera_worker import bench_worker
    from zenoh_teleop.common.sim.rendered_camera import bench_camera

    rendered = ["--set", "camera.mode=rendered", "--set", "camera.width=160"]
    rendered += ["--set", "camera.height=120"]
    runs = {
        "teleop_run_rendered_worker": bench_loop(
            seconds, [*rendered, "--set", "camera.worker=true"]
        ),
        "teleop_run_rendered_in_loop": bench_loop(
            seconds, [*rendered, "--set", "camera.worker=false"]
        ),
        "teleop_run_analytic": bench_loop(seconds, ["--set", "camera.mode=analytic"]),
    }
    overruns = {
        "worker": runs["teleop_run_rendered_worker"]["overrun_frac"],
        "in_loop": runs["teleop_run_rendered_in_loop"]["overrun_frac"],
        "analytic": runs["teleop_run_analytic"]["overrun_frac"],
    }
    return {
        **bench_camera(),
        "worker": bench_worker(),
        **runs,
        "overrun_frac": overruns,
        "worker_overrun_ratio": overruns["worker"] / overruns["analytic"]
        if overruns["analytic"] > 0
        else None,
    }


def bench_loop(
    seconds: float = 20.0, extra_args: list[str] | None = None, baseline_hz: float = 500.0
) -> dict[str, Any]:
    """Loop timing of a full ``teleop run`` (master, slave and link processes; the default
    scenario unless ``extra_args`` names one), with a bare loop at ``baseline_hz`` after it."""
    import json
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [
            *teleop_command(),
            "run",
            "--duration",
            str(seconds),
            "--quiet",
            "--no-plots",
            "--out",
            str(out),
            *(extra_args or []),
        ]
        subprocess.run(cmd, check=False, capture_output=True, timeout=seconds * 4 + 120)
        summary = json.loads((out / "summary.json").read_text())
    loop = summary.get("loop", {})
    rates = [v.get("rate_hz", float("nan")) for v in loop.values()]
    overruns = [v.get("overrun_frac", float("nan")) for v in loop.values()]
    baseline = bench_bare_loop(rate_hz=baseline_hz)
    worst = float(np.nanmax(overruns)) if overruns else float("nan")
    return {
        "seconds": seconds,
        "rate_hz": float(np.nanmin(rates)) if rates else float("nan"),
        "overrun_frac": worst,
        "per_node": loop,
        "stable": summary.get("stable"),
        "baseline_bare_loop": baseline,
        "overrun_ratio_to_bare_loop": worst / baseline["overrun_frac"]
        if baseline["overrun_frac"] > 0
        else None,
    }


def bench_arm(seconds: float = 15.0) -> dict[str, Any]:
    """The arm slave's cost: its tick in a tight loop (controller + world, EKF update), and
    the loop timing of a real-time ``teleop run arm-contact`` (master, 1 kHz arm slave and
    link processes) with a bare 1 kHz loop measured right after it as the baseline."""
    from zenoh_teleop.slave.arm_task import bench_arm_tick

    run = bench_loop(seconds, ["arm-contact"], baseline_hz=1000.0)
    slave = run["per_node"].get("slave", {})
    bare = run["baseline_bare_loop"]["overrun_frac"]
    return {
        "tick": bench_arm_tick(),
        "tick_stages": tick_stages(load_scenario("arm-contact", duration_s=5.0)),
        "teleop_run_arm_contact": run,
        "slave_rate_hz": slave.get("rate_hz"),
        "slave_overrun_frac": slave.get("overrun_frac"),
        "slave_overrun_ratio_to_bare_loop": slave["overrun_frac"] / bare
        if slave and bare > 0
        else None,
    }


def run_benchmarks(
    sim: bool = False,
    transport: bool = False,
    sweep: bool = False,
    camera: bool = False,
    arm: bool = False,
    seconds: float = 20.0,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """Run the selected benchmarks (all when none is selected); ``scheduler``: the sweep
    benchmark runs on that Dask scheduler's workers against a local pool instead."""
    if scheduler is not None and not sweep:
        from zenoh_teleop.common.app.sweep import SweepError

        raise SweepError("--scheduler: only with --sweep")
    everything = not (sim or transport or sweep or camera or arm)
    report: dict[str, Any] = {}
    if sim or everything:
        report["sim"] = bench_sim(seconds)
    if transport or everything:
        report["transport"] = bench_transport()
        report["decode_after_pause"] = bench_decode_after_pause()
        report["link"] = bench_link()
        report["loop"] = bench_loop(seconds)
    if camera or everything:
        report["camera"] = bench_camera_node()
    if arm or everything:
        report["arm"] = bench_arm(min(seconds, 15.0))
    if scheduler is not None:
        from zenoh_teleop.common.app.sweep_dask import bench_cluster_sweep

        report["sweep_cluster"] = bench_cluster_sweep(scheduler)
    elif sweep or everything:
        from zenoh_teleop.common.app.sweep import bench_sweep

        report["sweep"] = bench_sweep()
    return report
