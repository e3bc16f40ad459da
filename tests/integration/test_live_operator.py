"""Live teleoperation over real Zenoh: operator input in, force feedback out, deadman, bad input.

Master, slave and link run as ``teleop`` processes (``[operator] profile = "live"``). An operator
process (a small publisher, a child of this test in its own process group) puts a +z body-frame
force on ``teleop/<sid>/operator/input`` at 100 Hz; then it is killed with SIGKILL during the
push; then 10,000 hostile input messages are flooded at the master. From the master's and the
slave's telemetry and the feedback stream received by the test:

* the master applies the (clamped) operator force and moves; the slave follows later;
* every feedback message equals the coupling force of the master's telemetry row of the same
  tick (to 1e-9 N), and feedback comes once per master tick;
* the operator force is zero from ``input_timeout_s`` + one tick after the kill on, and a new
  operator process (another incarnation) ramps it in again without a jump;
* every hostile message is rejected and counted by reason; the applied operator force never
  exceeds ``max_force_n``.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

import msgpack
import numpy as np
import pytest
import zenoh

from zenoh_teleop.common.bilateral.operator_wire import (
    OperatorInputMessage,
    decode_feedback,
    encode_input,
)
from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.transport.net import NetConfig, open_session, wait_matched
from zenoh_teleop.master.operator_devices import Reading, Recorder

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import RigFactory

MAX_FORCE_N = 8.0
OVERRIDES = (
    "camera.mode=analytic",
    "operator.profile=live",
    f"operator.max_force_n={MAX_FORCE_N}",
)
SCENARIO_ARGS = (
    "paper-experiment",
    *(a for o in OVERRIDES for a in ("--set", o)),
    "--duration",
    "300",
)
SCENARIO = load_scenario("paper-experiment", OVERRIDES)
TIMEOUT_S = SCENARIO.operator.input_timeout_s
DT_S = 1.0 / SCENARIO.run.control_hz
PUSH_N = 20.0  # what the operator sends along +z; the master clamps it to MAX_FORCE_N

# the operator process: puts (0, 0, PUSH_N) N at 100 Hz until killed
OPERATOR_SCRIPT = """
import sys, time
from zenoh_teleop.common.bilateral.messages import new_incarnation
from zenoh_teleop.common.bilateral.operator_wire import OperatorInputMessage, encode_input
from zenoh_teleop.common.transport.net import NetConfig, declare_state_publisher, open_session
from zenoh_teleop.common.transport.net import wait_matched
endpoint, sid, fz = sys.argv[1], sys.argv[2], float(sys.argv[3])
session = open_session(NetConfig(connect=(endpoint,)))
pub = declare_state_publisher(session, f"teleop/{sid}/operator/input")
assert wait_matched(pub, 30.0)
inc, seq = new_incarnation(), 0
while True:
    msg = OperatorInputMessage(sid, "test", inc, seq, time.time(), (0.0, 0.0, fz), (0.0, 0.0, 0.0))
    pub.put(encode_input(msg))
    seq += 1
    time.sleep(0.01)
"""


def hostile_inputs(sid: str, now: float) -> list[tuple[str, bytes]]:
    """10,000 bad input messages, each with the reason it must be rejected for."""

    def msg(**kw: object) -> bytes:
        base: dict[str, object] = dict(
            sid=sid, src="evil", inc=99, seq=0, t=now, f=(0.0, 0.0, 5.0), tau=(0.0, 0.0, 0.0)
        )
        base.update(kw)
        return encode_input(OperatorInputMessage(**base))  # type: ignore[arg-type]

    good = msgpack.unpackb(msg())
    kinds: list[tuple[str, bytes]] = [
        ("not_msgpack", b"\xc1\xc1\xc1"),
        ("not_a_map", msgpack.packb([1, 2])),
        ("bad_version", msgpack.packb({**good, "v": 7})),
        ("bad_schema", msgpack.packb({**good, "kind": "x"})),
        ("wrong_sid", msg(sid="intruder")),
        ("not_finite", msg(f=(math.nan, 0.0, 0.0))),
        ("not_finite", msg(tau=(0.0, 0.0, math.inf))),
        ("out_of_bounds", msg(f=(0.0, 0.0, 1e6))),
        ("stale", msg(t=now - 3600.0)),
        ("future", msg(t=now + 3600.0)),
    ]
    return [kinds[i % len(kinds)] for i in range(10_000)]


def start_operator(endpoint: str, sid: str) -> subprocess.Popen[bytes]:
    """The operator process (its own process group, so a kill -9 takes only it)."""
    return subprocess.Popen(
        [sys.executable, "-P", "-c", OPERATOR_SCRIPT, endpoint, sid, str(PUSH_N)],
        start_new_session=True,
    )


def first_crossing(t: np.ndarray, x: np.ndarray, level: float) -> float:
    hit = np.flatnonzero(np.abs(x) >= level)
    return float(t[hit[0]]) if hit.size else math.inf


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_live_operator_push_feedback_deadman_and_flood(node_rig: RigFactory) -> None:
    rig = node_rig(SCENARIO_ARGS)
    rig.start_all()
    rig.wait_engaged(1.0, 60.0)
    feedback: list[bytes] = []
    lock = threading.Lock()

    def on_feedback(sample: object) -> None:
        payload = sample.payload.to_bytes()  # type: ignore[attr-defined]
        with lock:
            feedback.append(payload)

    session = open_session(NetConfig(connect=(rig.endpoint("master"),)))
    operator: subprocess.Popen[bytes] | None = None
    second: subprocess.Popen[bytes] | None = None
    try:
        sub = session.declare_subscriber(f"teleop/{rig.sid}/operator/feedback", on_feedback)
        wait_until(lambda: len(feedback) > 100, 20.0, "feedback from the master")
        t_push = time.time()
        operator = start_operator(rig.endpoint("master"), rig.sid)

        def pushed_for(seconds: float) -> bool:
            rig.assert_running("master", "slave", "link")
            log = rig.log("master")
            if log is None or log.n_rows == 0:
                return False
            on = np.flatnonzero(np.asarray(log.columns["f_ext"])[:, 2] >= MAX_FORCE_N - 1e-9)
            return bool(on.size and log.columns["wall"][-1] - log.columns["wall"][on[0]] >= seconds)

        wait_until(lambda: pushed_for(4.0), 40.0, "4 s of operator push on the master")
        t_kill = time.time()
        os.killpg(operator.pid, signal.SIGKILL)
        operator.wait(10.0)

        def master_wall_after(t: float) -> bool:
            log = rig.log("master")
            return log is not None and log.n_rows > 0 and log.columns["wall"][-1] > t

        wait_until(lambda: master_wall_after(t_kill + 1.0), 20.0, "the master 1 s after the kill")
        # the flood: 10,000 hostile inputs
        pub = session.declare_publisher(
            f"teleop/{rig.sid}/operator/input", congestion_control=zenoh.CongestionControl.BLOCK
        )
        assert wait_matched(pub, 10.0)
        hostile = hostile_inputs(rig.sid, time.time())
        t_flood = time.time()
        for _, payload in hostile:
            pub.put(payload)
        t_flood_end = time.time()
        wait_until(lambda: master_wall_after(t_flood_end + 1.0), 20.0, "the master after the flood")
        # a new operator process (new incarnation) connects during the push: no force jump
        t_again = time.time()
        second = start_operator(rig.endpoint("master"), rig.sid)
        wait_until(lambda: master_wall_after(t_again + 3.0), 30.0, "the second operator's push")
        sub.undeclare()
    finally:
        session.close()
        for proc in (operator, second):
            if proc is not None and proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10.0)
    codes = rig.stop_all()
    assert codes == {"master": 0, "slave": 0, "link": 0}, codes

    master, slave = rig.log("master"), rig.log("slave")
    assert master is not None and slave is not None
    report = rig.report("master")
    m_wall = master.columns["wall"]
    f_ext = np.asarray(master.columns["f_ext"], dtype=float)
    # 1. the applied operator force never exceeds the limit, and is the clamped push while live
    assert float(np.linalg.norm(f_ext, axis=1).max()) <= MAX_FORCE_N + 1e-9
    # 2. the master moves along the push and the slave follows one m2s delay or more later
    s_wall = slave.columns["wall"]
    m_z = np.asarray(master.columns["p_co_true"], dtype=float)[:, 2]
    s_z = np.asarray(slave.columns["p_co_true"], dtype=float)[:, 2]
    m_base = float(np.median(m_z[m_wall < t_push]))
    s_base = float(np.median(s_z[s_wall < t_push]))
    level = 0.02  # m
    t_master = first_crossing(m_wall[m_wall >= t_push], m_z[m_wall >= t_push] - m_base, level)
    t_slave = first_crossing(s_wall[s_wall >= t_push], s_z[s_wall >= t_push] - s_base, level)
    during = (m_wall > t_push) & (m_wall < t_kill)
    moved_m = float(m_z[during][-1] - m_base)
    moved_s = float(s_z[(s_wall > t_push) & (s_wall < t_kill)][-1] - s_base)
    figures = {
        "moved_master_m": round(moved_m, 3),
        "moved_slave_m": round(moved_s, 3),
        "slave_lag_s": round(t_slave - t_master, 3),
    }
    assert abs(moved_m) > level and np.sign(moved_s) == np.sign(moved_m), figures
    assert SCENARIO.link.m2s_delay_s - 0.05 <= t_slave - t_master < 5.0, figures
    # 3. deadman: zero from input_timeout_s + one tick after the kill
    after = m_wall >= t_kill + TIMEOUT_S + DT_S
    dead = after & (m_wall < t_again)
    assert dead.any() and not f_ext[dead].any(), figures
    states = master.columns["op_state"][dead]
    assert set(states) == {"deadman"}, set(states)
    # the second operator's force ramps in: the gain rises at most 1/deadman_ramp_s per second of
    # the wall clock it is evaluated on (the row's own `wall` is read later in the tick), and
    # the applied force is that gain times the clamped push
    again = (m_wall >= t_again) & (m_wall <= t_again + 3.0)  # before it is killed at the end
    fz = f_ext[again, 2]
    gain = np.asarray(master.columns["op_gain"], dtype=float)[again]
    gain_wall = np.asarray(master.columns["op_gain_wall"], dtype=float)[again]
    ramp_s = SCENARIO.operator.deadman_ramp_s
    rate = np.diff(gain) / np.diff(gain_wall)  # the wall clock of one process: increasing
    figures["reconnect_max_gain_rate_per_s"] = round(float(rate.max()), 3)
    assert fz[-1] == pytest.approx(MAX_FORCE_N) and gain[-1] == 1.0, figures
    assert gain[0] < 0.5 and float(rate.max()) <= (1.0 + 1e-9) / ramp_s, figures
    assert fz == pytest.approx(gain * MAX_FORCE_N, abs=1e-9), figures
    # 4. feedback: the tick's coupling force (to 1e-9 N), one message per master tick
    decoded = [decode_feedback(p, rig.sid) for p in feedback]
    assert all(fb is not None for fb in decoded)
    fbs = [fb for fb in decoded if fb is not None]
    rows = {round(float(t), 9): i for i, t in enumerate(master.columns["t"])}
    f_ctrl = np.asarray(master.columns["f_ctrl"], dtype=float)
    matched = 0
    for fb in fbs:
        i = rows.get(round(fb.ts, 9))
        if i is not None:
            matched += 1
            np.testing.assert_allclose(fb.f, f_ctrl[i], rtol=0, atol=1e-9)
            np.testing.assert_allclose(fb.f_op, f_ext[i], rtol=0, atol=1e-9)
    seqs = np.array([fb.seq for fb in fbs])
    walls = np.array([fb.t for fb in fbs])
    assert matched > 500, figures
    # both directions' measured delays: the master's own and the slave's, relayed in its states
    for name, nominal in (
        ("d_m2s", SCENARIO.link.m2s_delay_s),
        ("d_s2m", SCENARIO.link.s2m_delay_s),
    ):
        delays = [getattr(fb, name) for fb in fbs if getattr(fb, name) is not None]
        figures[f"feedback_{name}_median_s"] = round(float(np.median(delays)), 4)
        assert len(delays) > 0.5 * len(fbs), figures
        assert abs(float(np.median(delays)) - nominal) < 0.03, figures
    assert np.all(np.diff(seqs) >= 1), "feedback out of order"
    # received per master tick, before the flood (the flood may crowd out some feedback)
    quiet = walls < t_flood
    got = int(quiet.sum())
    ticks = int(seqs[quiet][-1] - seqs[quiet][0] + 1)
    figures.update(feedback=len(fbs), matched_rows=matched, quiet_per_tick=got / ticks)
    figures["all_per_tick"] = len(fbs) / int(seqs[-1] - seqs[0] + 1)
    assert got / ticks >= 0.98, figures
    op = report["operator"]
    assert op["feedback_sent"] == report["counters"]["ticks"], (op, report["counters"])
    # 5. the flood: every hostile message rejected and counted by reason
    expected = Counter(reason for reason, _ in hostile)
    overflow = report["side_input_overflow"]
    figures.update(rejections=op["rejections"], overflow=overflow, flood_s=t_flood_end - t_flood)
    for reason, n in expected.items():
        assert op["rejections"].get(reason, 0) + overflow >= n, figures
    assert op["rejected_total"] + overflow >= len(hostile), figures
    print("figures:", figures)


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_teleop_master_with_a_replayed_operator_on_its_host(
    node_rig: RigFactory, tmp_path: Path
) -> None:
    """``teleop master --operator replay``: the node as a child, the backend in the foreground;
    the master applies the recording, and the end of the replay stops the node (exit 0)."""
    recording = tmp_path / "push.msgpack"
    rec = Recorder(recording, "keyboard", 0.0)
    for k in range(2600):  # 100 Hz: 20 s of nothing (the session starts), 3 s of -4 N, 3 s of 0
        t = 0.01 * k
        rec.add(t, Reading((0.0, 0.0, -4.0 if 20.0 <= t < 23.0 else 0.0)))
    rec.close()
    rig = node_rig(SCENARIO_ARGS)
    master = rig.start("master", "--operator", "replay", "--operator-file", str(recording))
    rig.start("slave")
    rig.start("link")
    assert master.wait(90.0) == 0, master.stderr()[-2000:]
    codes = rig.stop_all()
    assert codes["master"] == 0, codes
    log = rig.log("master")
    assert log is not None
    f_z = np.asarray(log.columns["f_ext"], dtype=float)[:, 2]
    assert np.isclose(f_z, -4.0).sum() >= 100, "the replayed push never reached the master"
    assert f_z.min() >= -4.0 - 1e-9
    assert "node exited with 0" in master.stdout()
