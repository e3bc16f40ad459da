"""Hostile input on the slave's state key while master, slave and link run normally.

A separate Zenoh session (this test's) publishes more than 10,000 malformed or hostile
messages on ``teleop/<sid>/net/master/state``, the key the slave listens to, interleaved with
the genuine stream the link relays there: random bytes, truncated, too deeply nested or
oversized msgpack, other top-level types, every kind of wrong field (version, missing,
unknown, type, length, NaN/Inf, absurd magnitudes, session, role, mode), timestamps from the
future, and replays of genuine states with an old ``seq``. They go out in bursts at the
publisher's full speed (a flood of several thousand messages per second on average).

Every hostile message that could be mistaken for a state carries ``seq = 2**62``: had the
slave accepted one, the genuine stream would be "stale" from then on and the slave would
drop into hold. Checked:

* the slave's report counts every hostile message under the reason it was built to trigger;
  the genuine stream loses nothing (no other rejection);
* the slave never acted on them: every peer state it used during the flood is one the master
  sent (same position as the master's own log at the send time, delay ~0.54 s), it stays
  engaged, and its control force stays within its limit;
* its loop timing: overrun fraction compared with the master's in the same run (same work,
  no flood) and with a bare ``RateLoop`` (``common.app.bench.bench_bare_loop``) run beside it.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import msgpack
import numpy as np
import pytest
import zenoh

from zenoh_teleop.common.bilateral.messages import Rejection
from zenoh_teleop.common.record.telemetry import TelemetryLog
from zenoh_teleop.common.runtime.realtime import status_key
from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.transport.net import NetConfig, net_state_key, open_session, wait_matched

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import RigFactory

MAX_FORCE_N = 60.0
SCENARIO_ARGS = (
    "paper-experiment",
    "--set",
    "camera.mode=analytic",
    "--set",
    "safety.max_speed_mps=1.0",
    "--set",
    f"safety.max_force_n={MAX_FORCE_N}",
    "--duration",
    "300",
)
M2S_S = 0.54
HUGE_SEQ = 2**62  # above any genuine seq: accepting one would shut the genuine stream out
MAX_BYTES = 4096  # PhysicalBounds.max_bytes (the default the node's decoder uses)
SEED = 20240611
BURST = 200  # messages per burst, sent back to back (the mailbox holds 1024)
BURST_PERIOD_S = 0.08  # 2,500 messages/s on average, i.e. 5x the genuine 500 Hz stream
CAPTURE_S = 1.0
BARE_LOOP_S = 5.0
# Genuine states reach the slave 0.54 s after they were sent; up to ~1 s under load (p99
# 0.96 s measured in the fault tests). A replay would show seconds, a future stamp < 0.
DELAY_RANGE_S = (M2S_S - 0.01, M2S_S + 0.6)
SAME_STATE_M = 0.005  # master rows are 10 ms apart; it moves < 0.35 m/s: < 2 mm between rows
# The slave's control force while it tracks this scenario: <= 0.4 N measured here, <= 2.2 N
# even while re-engaging after faults (test_faults); a state it acted on would show above.
TRACKING_FORCE_N = 2.0
# Share of the slave's rows during the flood in ``engaged`` (genuine late states may cause a
# short hold, see the test); measured 1.0.
MIN_ENGAGED_FRAC = 0.9
# Loop overruns. Master and slave do the same work at the same time on the same machine, so
# the master's overrun fraction is the no-flood reference; measured slave - master: +0.4,
# +0.4, +4.7 points (13.4/13.0, 15.1/14.7, 14.7/10.0 %). A flood the slave could not absorb
# (say 1 ms of work per message, 200 ms per burst) would overrun most ticks of each burst:
# > 50 %. The bare loop beside them overran 2.0-2.4 %: the node loops' own cost on this
# machine is ~10 points over it, the bound adds the flood's allowance on top.
OVERRUN_OVER_MASTER = 0.10
OVERRUN_OVER_BARE = 0.30

Factory = Callable[[np.random.Generator, dict[str, Any], int], bytes]


def pack(obj: object) -> bytes:
    data: bytes = msgpack.packb(obj)
    return data


def mutate(base: dict[str, Any], **changes: object) -> bytes:
    """The base state with ``seq = HUGE_SEQ`` and ``changes`` applied (None removes a key)."""
    msg = {**base, "seq": HUGE_SEQ}
    for key, value in changes.items():
        if value is None:
            msg.pop(key, None)
        else:
            msg[key] = value
    return pack(msg)


def unpackable(data: bytes) -> bool:
    try:
        msgpack.unpackb(data)
    except Exception:
        return False
    return True


def random_garbage(rng: np.random.Generator, _base: dict[str, Any], _i: int) -> bytes:
    while True:  # random bytes that happen to be valid msgpack would be another category
        data = rng.bytes(int(rng.integers(1, 300)))
        if not unpackable(data):
            return data


def truncated(rng: np.random.Generator, base: dict[str, Any], _i: int) -> bytes:
    full = mutate(base)
    return full[: int(rng.integers(1, len(full)))]


def too_deep(rng: np.random.Generator, _base: dict[str, Any], _i: int) -> bytes:
    return b"\x91" * int(rng.integers(1100, 3000)) + b"\xc0"  # msgpack's stack holds 1024


def huge_claim(rng: np.random.Generator, _base: dict[str, Any], _i: int) -> bytes:
    header = (b"\xdd", b"\xdf", b"\xdb", b"\xc6")[int(rng.integers(4))]  # array/map/str/bin 2^32
    return header + b"\xff\xff\xff\xff" + rng.bytes(int(rng.integers(0, 16)))


def not_a_map(rng: np.random.Generator, base: dict[str, Any], i: int) -> bytes:
    choices: list[object] = [list(base.values()), "state", i, 1.5, None, True, b"\x00" * 8]
    return pack(choices[i % len(choices)])


def too_large(rng: np.random.Generator, base: dict[str, Any], _i: int) -> bytes:
    return mutate(base, pad=rng.bytes(int(rng.integers(MAX_BYTES, 2 * MAX_BYTES))))


def pick(options: list[dict[str, object]]) -> Factory:
    """A factory cycling through field changes."""
    return lambda _rng, base, i: mutate(base, **options[i % len(options)])


nan, inf = math.nan, math.inf
CATEGORIES: dict[str, tuple[Rejection, int, Factory]] = {
    "random bytes": (Rejection.NOT_MSGPACK, 4000, random_garbage),
    "truncated msgpack": (Rejection.NOT_MSGPACK, 1200, truncated),
    "nested too deep": (Rejection.NOT_MSGPACK, 400, too_deep),
    "length claims of 2^32": (Rejection.NOT_MSGPACK, 400, huge_claim),
    "not a map": (Rejection.NOT_A_MAP, 800, not_a_map),
    "too large": (Rejection.TOO_LARGE, 400, too_large),
    "unknown version": (
        Rejection.UNKNOWN_VERSION,
        800,
        pick([{"v": 1}, {"v": 3}, {"v": 0}, {"v": -1}]),
    ),
    "missing field": (
        Rejection.MISSING_FIELD,
        800,
        pick([{k: None} for k in ("v", "sid", "seq", "t", "p", "tau", "mode")]),
    ),
    "unknown field": (Rejection.UNKNOWN_FIELD, 800, pick([{"cmd": "fly"}, {"y": 1}])),
    "wrong type": (
        Rejection.WRONG_TYPE,
        1200,
        pick(
            [
                {"v": "1"},
                {"sid": 7},
                {"role": ["master"]},
                {"mode": 1},
                {"seq": 1.5},
                {"seq": True},
                {"inc": 2.0},
                {"t": "now"},
                {"ts": False},
                {"p": "up"},
                {"vel": [0.0, True, 0.0]},
                {"f": {"x": 1.0}},
                {"x": [1.0]},
                {"x": {"k": "v"}},
            ]
        ),
    ),
    "wrong length": (
        Rejection.WRONG_LENGTH,
        800,
        pick([{"p": [0.0, 2.5]}, {"zeta": [0.0] * 4}, {"omega": []}, {"f": [1.0] * 64}]),
    ),
    "NaN or Inf": (
        Rejection.NOT_FINITE,
        1200,
        pick(
            [
                {"p": [nan, 0.0, 2.5]},
                {"zeta": [0.0, inf, 0.0]},
                {"vel": [-inf, 0.0, 0.0]},
                {"f": [0.0, 0.0, nan]},
                {"t": nan},
                {"ts": inf},
                {"x": {"k": nan}},
            ]
        ),
    ),
    "absurd magnitude": (
        Rejection.OUT_OF_BOUNDS,
        1200,
        pick(
            [
                {"p": [0.0, 0.0, 1e12]},
                {"zeta": [10.0, 0.0, 0.0]},
                {"vel": [0.0, 1e3, 0.0]},
                {"omega": [1e3, 0.0, 0.0]},
                {"f": [1e9, 0.0, 0.0]},
                {"tau": [0.0, 0.0, -1e7]},
                {"seq": -1},
                {"seq": 2**64 - 1},
                {"inc": 0},
                {"t": -5.0},
                {"x": {"k": 1e300}},
            ]
        ),
    ),
    "wrong session": (
        Rejection.WRONG_SESSION,
        1000,
        pick([{"sid": "intruder"}, {"sid": ""}, {"sid": "x" * 100}]),
    ),
    "wrong role": (
        Rejection.WRONG_ROLE,
        800,
        pick([{"role": "slave"}, {"role": "link"}, {"role": "MASTER"}]),
    ),
    "bad mode": (Rejection.BAD_MODE, 800, pick([{"mode": "panic"}, {"mode": ""}])),
    # a forged or dead process: valid in every field but not the live incarnation
    "other incarnation": (Rejection.OTHER_INCARNATION, 800, pick([{"inc": 1}, {"inc": 2**63 - 1}])),
    # future timestamps and replays depend on the run: see hostile_messages
}
N_FUTURE = 1000
N_REPLAY = 4000


class StateCapture:
    """Genuine raw states seen on the slave's key (Zenoh callback thread; appends only)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._lock = threading.Lock()
        self.payloads: list[bytes] = []
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.payloads.append(sample.payload.to_bytes())

    def close(self) -> list[bytes]:
        self._sub.undeclare()
        with self._lock:
            return list(self.payloads)


class SlaveStatus:
    """The slave's latest low-rate JSON status (``rejected`` total, ``mode``, ``t``)."""

    def __init__(self, session: zenoh.Session, sid: str) -> None:
        self._lock = threading.Lock()
        self.latest: dict[str, Any] = {}
        self._sub = session.declare_subscriber(status_key(sid, "slave"), self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        data = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.latest = data

    def get(self, key: str, default: Any) -> Any:
        with self._lock:
            return self.latest.get(key, default)

    def close(self) -> None:
        self._sub.undeclare()


def hostile_messages(
    rng: np.random.Generator, genuine: list[bytes], now_wall_s: float
) -> list[tuple[Rejection, bytes]]:
    """Every hostile message with the reason the slave must reject it for, shuffled."""
    base = msgpack.unpackb(genuine[-1])
    out: list[tuple[Rejection, bytes]] = []
    for reason, count, factory in CATEGORIES.values():
        out += [(reason, factory(rng, base, i)) for i in range(count)]
    for _ in range(N_FUTURE):  # valid but for a time far beyond the 5 s clock-skew allowance
        out.append((Rejection.FUTURE_TIMESTAMP, mutate(base, t=now_wall_s + rng.uniform(60, 1e6))))
    old = genuine[: len(genuine) // 2]  # the slave has accepted newer ones since
    out += [(Rejection.STALE_SEQ, old[int(k)]) for k in rng.integers(0, len(old), N_REPLAY)]
    for reason, payload in out:
        assert reason is Rejection.TOO_LARGE or len(payload) <= MAX_BYTES, (reason, len(payload))
    order = rng.permutation(len(out))
    return [out[int(k)] for k in order]


def flood(publisher: zenoh.Publisher, payloads: list[bytes]) -> float:
    """Publish in back-to-back bursts of BURST every BURST_PERIOD_S; returns the duration (s)."""
    started = time.monotonic()
    for k in range(0, len(payloads), BURST):
        for payload in payloads[k : k + BURST]:
            publisher.put(payload)
        next_burst = started + (k // BURST + 1) * BURST_PERIOD_S
        time.sleep(max(0.0, next_burst - time.monotonic()))  # the flood's pacing itself
    return time.monotonic() - started


def start_bare_loop(seconds: float) -> subprocess.Popen[bytes]:
    code = (
        "import json; from zenoh_teleop.common.app.bench import bench_bare_loop; "
        f"print(json.dumps(bench_bare_loop({seconds})))"
    )
    return subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stdin=subprocess.DEVNULL
    )


def genuine_mismatch_m(slave: TelemetryLog, master: TelemetryLog, rows: np.ndarray) -> np.ndarray:
    """Per slave row: distance (m) from the peer position it used to the nearest position in
    the master's own log near the send time.

    The send time is ``wall - peer_delay_s`` minus how long the state had been the newest
    when the row was written (< 2 ms normally, up to a stall of the master, ~0.2 s), so the
    master's rows from 0.5 s before up to one row period after are searched.
    """
    m_wall = master.columns["wall"]
    m_p = np.asarray(master.columns["p_co"], dtype=float)
    s_wall = slave.columns["wall"][rows]
    sent = s_wall - slave.columns["peer_delay_s"][rows]
    peer_p = np.asarray(slave.columns["peer_p_co"], dtype=float)[rows]
    out = np.empty(len(s_wall))
    for i, t in enumerate(sent):
        near = (m_wall >= t - 0.5) & (m_wall <= t + 0.011)
        out[i] = np.linalg.norm(m_p[near] - peer_p[i], axis=1).min() if near.any() else np.inf
    return out


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_slave_rejects_a_flood_of_hostile_messages_and_keeps_tracking(
    node_rig: RigFactory,
) -> None:
    started = time.monotonic()
    rng = np.random.default_rng(SEED)
    rig = node_rig(SCENARIO_ARGS)
    rig.start_all()
    rig.wait_engaged(1.0, 60.0)
    key = net_state_key(rig.sid, "master")
    bare_loop: subprocess.Popen[bytes] | None = None
    session = open_session(NetConfig(connect=(rig.endpoint("slave"),)))
    try:
        status = SlaveStatus(session, rig.sid)
        capture = StateCapture(session, key)
        assert wait_until(lambda: len(capture.payloads) >= 200, 10.0), "no genuine states seen"
        time.sleep(CAPTURE_S)  # how much genuine history the replays draw from
        genuine = capture.close()
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_matched(publisher, 10.0), "the slave's subscriber was not matched"
        hostile = hostile_messages(rng, genuine, time.time())
        expected = Counter(reason.value for reason, _ in hostile)
        rejected_before = status.get("rejected", 0)
        bare_loop = start_bare_loop(BARE_LOOP_S)
        t_flood = time.time()
        flood_s = flood(publisher, [payload for _, payload in hostile])
        t_flood_end = time.time()
        processed = wait_until(
            lambda: status.get("rejected", 0) >= rejected_before + len(hostile), 10.0
        )
        bare_out, _ = bare_loop.communicate(timeout=30.0)
        publisher.undeclare()
        status.close()
    finally:
        session.close()
        if bare_loop is not None and bare_loop.poll() is None:
            bare_loop.kill()
            bare_loop.wait()
    # let the slave run on for a moment, so a late effect of the flood would show
    rig.wait_engaged(1.0, 10.0, after=t_flood_end)
    codes = rig.stop_all()
    assert codes == {"master": 0, "slave": 0, "link": 0}, codes

    report, loop_m = rig.report("slave"), rig.report("master")["loop"]
    slave, master = rig.log("slave"), rig.log("master")
    assert slave is not None and master is not None
    wall, mode = slave.columns["wall"], slave.columns["mode"]
    during = (wall >= t_flood) & (wall <= t_flood_end + 1.0)
    before = (wall < t_flood) & (mode == "engaged")
    delay = slave.columns["peer_delay_s"][during]
    mismatch = genuine_mismatch_m(slave, master, during)
    force = np.linalg.norm(np.asarray(slave.columns["f_ctrl"], dtype=float), axis=1)
    loop_s, bare = report["loop"], json.loads(bare_out)
    figures = {
        "hostile": len(hostile),
        "flood_s": round(flood_s, 2),
        "rate_per_s": round(len(hostile) / flood_s),
        "rejections": report["rejections"],
        "peer_delay_ms": [round(1e3 * delay.min(), 1), round(1e3 * delay.max(), 1)],
        "max_mismatch_mm": round(1e3 * float(mismatch.max()), 2),
        "max_f_ctrl_n": {
            "before": round(float(force[before].max()), 2),
            "during": round(float(force[during].max()), 2),
        },
        "overrun_frac": {
            "slave": loop_s["overrun_frac"],
            "master": loop_m["overrun_frac"],
            "bare": bare["overrun_frac"],
        },
        "rate_hz": {"slave": loop_s["rate_hz"], "master": loop_m["rate_hz"]},
        "lateness_p99_ms": {
            "slave": loop_s["lateness_p99_ms"],
            "master": loop_m["lateness_p99_ms"],
            "bare": bare["lateness_p99_ms"],
        },
        "flood_share_of_slave_loop": round(flood_s / (loop_s["ticks"] / 500.0), 2),
        "engaged_frac_during": round(float(np.mean(mode[during] == "engaged")), 3),
        "link_losses": report["link_losses"],
        "wall_s": round(time.monotonic() - started, 1),
    }
    print(f"\n[fuzz] {json.dumps(figures)}")

    assert rejected_before == 0, rejected_before
    assert processed, (report["rejected_total"], len(hostile))
    assert report["rejections"] == dict(expected), (report["rejections"], dict(expected))
    assert report["final_mode"] == "engaged", report
    # the log says what was dropped, at most once a second (+1: the line right after the flood)
    dropped_lines = [ln for ln in rig.procs["slave"].stderr_lines() if "dropped" in ln]
    assert 1 <= len(dropped_lines) <= math.ceil(t_flood_end - t_flood) + 2, dropped_lines
    assert during.sum() > 100 * flood_s * 0.5, figures  # rows kept coming (100 Hz)
    # Every hostile message was rejected (the counts above), so a hold can only be genuine
    # states arriving late: this machine stalls every process for 0.3-0.5 s now and then,
    # longer than the 0.296 s peer timeout. Such a hold is short (fade 0.5 s, ramp 1 s).
    assert figures["engaged_frac_during"] >= MIN_ENGAGED_FRAC, figures
    assert DELAY_RANGE_S[0] <= delay.min() and delay.max() <= DELAY_RANGE_S[1], figures
    assert mismatch.max() <= SAME_STATE_M, figures
    assert force.max() <= MAX_FORCE_N, figures
    assert force[during].max() <= TRACKING_FORCE_N, figures
    assert loop_s["overrun_frac"] <= loop_m["overrun_frac"] + OVERRUN_OVER_MASTER, figures
    assert loop_s["overrun_frac"] <= bare["overrun_frac"] + OVERRUN_OVER_BARE, figures
