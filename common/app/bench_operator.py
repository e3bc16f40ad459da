"""``teleop bench --operator``: input-to-applied latency and feedback rate of live teleoperation.

A real-time ``teleop run paper-experiment`` (analytic camera, ``operator.profile=live``) runs in
child processes; this process joins its session and, once the master is engaged, puts operator
inputs at ``rate_hz`` for ``seconds``, each with a unique force ``f_z`` (a few mN, far below
every limit), and reads the master's feedback. The latency of an input is the master's wall time
of the first tick whose applied operator force (``f_op``) is that input's (the feedback's ``t``)
minus the input's send time: put -> Zenoh -> mailbox -> the next tick applies it (same host, one
clock). The baseline, in the same run and interleaved with the inputs, is a bare Zenoh put ->
subscriber callback of the same payload size between two other sessions of this process. The
feedback rate is counted per second of master time (one per tick = ``control_hz``) and per wall
second, next to the master's own loop rate (ticks per wall second) from the run's summary.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from zenoh_teleop.common.app.launcher import teleop_command
from zenoh_teleop.common.bilateral.messages import new_incarnation
from zenoh_teleop.common.bilateral.operator_wire import (
    OperatorInputMessage,
    decode_feedback,
    encode_input,
)
from zenoh_teleop.common.math.stats import median_p99_dict
from zenoh_teleop.common.runtime.rate import RateLoop
from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.transport.net import (
    LivelinessWatch,
    NetConfig,
    declare_state_publisher,
    free_tcp_port,
    open_session,
    wait_matched,
)

WARMUP_INPUTS = 60  # the deadman ramps the first inputs in over deadman_ramp_s (0.1 s)


def bench_operator(seconds: float = 10.0, rate_hz: float = 100.0) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [
            *teleop_command(),
            "run",
            "paper-experiment",
            "--set",
            "camera.mode=analytic",
            "--set",
            "operator.profile=live",
            "--duration",
            str(seconds + 20.0),
            "--quiet",
            "--no-plots",
            "--out",
            str(out),
        ]
        proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )
        try:
            result = _measure(out, seconds, rate_hz)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
            proc.wait(60.0)
        summary = json.loads((out / "summary.json").read_text())
    loop = summary.get("loop", {}).get("master", {})
    result["master_loop_rate_hz"] = loop.get("rate_hz")
    return result


def _measure(out: Path, seconds: float, rate_hz: float) -> dict[str, Any]:
    wait_until(lambda: (out / "session.json").is_file(), 60.0, "the run's session.json")
    info = json.loads((out / "session.json").read_text())
    sid, endpoints = info["sid"], tuple(info["endpoints"].values())
    session = open_session(NetConfig(connect=endpoints))
    port = free_tcp_port()
    bare_a = open_session(NetConfig(listen=(f"tcp/127.0.0.1:{port}",)))
    bare_b = open_session(NetConfig(connect=(f"tcp/127.0.0.1:{port}",)))
    lock = threading.Lock()
    feedback: list[tuple[float, float, float, int]] = []  # (t, ts, f_op z, seq)
    bare: list[float] = []

    def on_feedback(sample: Any) -> None:
        fb = decode_feedback(sample.payload.to_bytes(), sid)
        if fb is not None:
            with lock:
                feedback.append((fb.t, fb.ts, fb.f_op[2], fb.seq))

    def on_bare(sample: Any) -> None:
        data = sample.payload.to_bytes()
        sent = float(np.frombuffer(data[:8], dtype=np.float64)[0])
        bare.append(time.time() - sent)

    subs = [
        session.declare_subscriber(f"teleop/{sid}/operator/feedback", on_feedback),
        bare_b.declare_subscriber("bench/operator-bare", on_bare),
    ]
    try:
        watch = LivelinessWatch(session, sid)
        wait_until(lambda: watch.wait_for({"master", "slave", "link"}, 0.2), 90.0, "the run")
        wait_until(lambda: len(feedback) > 100, 60.0, "feedback from the master")
        pub = declare_state_publisher(session, f"teleop/{sid}/operator/input")
        pub_bare = declare_state_publisher(bare_a, "bench/operator-bare")
        wait_matched(pub, 10.0)
        wait_matched(pub_bare, 10.0)
        inc = new_incarnation()
        n = int(seconds * rate_hz)
        sent: dict[float, float] = {}
        size = len(
            encode_input(OperatorInputMessage(sid, "bench", inc, 0, 0.0, (0, 0, 0), (0,) * 3))
        )
        filler = bytes(size - 8)
        loop = RateLoop(1.0 / rate_hz)
        for k in range(n):
            fz = round(1e-3 * (k + 1), 6)  # unique per input, N
            t = time.time()
            pub.put(
                encode_input(OperatorInputMessage(sid, "bench", inc, k, t, (0, 0, fz), (0,) * 3))
            )
            if k >= WARMUP_INPUTS:
                sent[fz] = t
            pub_bare.put(np.float64(time.time()).tobytes() + filler)
            loop.wait()
        n_fb = len(feedback)
        wait_until(lambda: len(feedback) > n_fb + 50, 10.0)
        watch.close()
    finally:
        for sub in subs:
            sub.undeclare()
        bare_b.close()
        bare_a.close()
        session.close()
    with lock:
        rows = list(feedback)
    applied: dict[float, float] = {}
    for t, _ts, fz, _seq in rows:
        key = round(fz, 6)
        if key in sent and key not in applied:
            applied[key] = t - sent[key]
    lat = list(applied.values())
    window = [r for r in rows if r[0] >= min(sent.values()) and r[0] <= max(sent.values())]
    ts = [r[1] for r in window]
    rate = (len(window) - 1) / (max(ts) - min(ts)) if len(ts) > 1 else float("nan")
    lat_ms, bare_ms = median_p99_dict(lat, scale=1e3), median_p99_dict(bare, scale=1e3)
    return {
        "inputs": len(sent),
        "applied": len(applied),
        "input_to_applied_ms": lat_ms,
        "bare_zenoh_put_get_ms": bare_ms,
        "over_bare_ms": {k: lat_ms[k] - bare_ms[k] for k in lat_ms},
        "feedback_per_master_s": rate,  # per second of master time: 1 per tick = control_hz
        "feedback_per_wall_s": (len(window) - 1) / (window[-1][0] - window[0][0])
        if len(window) > 1
        else float("nan"),
        "feedback_messages": len(window),
    }
