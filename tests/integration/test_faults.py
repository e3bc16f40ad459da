"""Process faults against real master, slave and link processes over Zenoh on loopback.

Each test starts the three ``teleop`` processes (``conftest.NodeRig``), waits until both nodes
have been ``engaged`` for a while, injects one fault, ends it, and checks from the telemetry
(rows at 100 Hz; ``wall`` is ``time.time()`` in s, the clock the test stamps faults with):

* the slave is in ``hold`` within the supervisor's detection bound of the fault (``Fault``),
  plus a margin, plus however late the slave processed its last peer state (a process the
  shared machine stalls at the fault counts its peer timeout from when it runs again);
* in hold its speed |v| stays under ``safety.max_speed_mps`` (+ margin) and it stays near the
  pose where it entered hold;
* after the fault it goes ``hold -> align -> engaged`` and stays engaged;
* no |f_ctrl| sample of any node process exceeds its ``safety.max_force_n``, ever.

Faults: the master frozen (SIGSTOP 3 s: shorter than the 3.34 s Zenoh lease, so its liveliness
token stays and only staleness tells); the link killed (SIGKILL) and restarted; the master
killed and restarted (its ``seq`` restarts at 0); a partition of the direct master-slave
session (the master, a client, reaches the slave only through ``teleop link --tcp``;
blackhole 3 s, then heal).
"""

from __future__ import annotations

import json
import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pytest

from zenoh_teleop.common.bilateral.safety import default_peer_timeout_s
from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.common.record.telemetry import TelemetryLog
from zenoh_teleop.common.runtime.waiting import wait_until

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import NodeRig, RigFactory

MAX_SPEED_MPS = 1.0
MAX_FORCE_N = 60.0
# The slave's own force limit is set low enough to be reached: tracking needs < 2 N, but
# re-engaging towards a master that moved on during the fault asked for up to ~5 N (measured),
# so "never above the limit" is checked while the limiter is actually working.
SLAVE_MAX_FORCE_N = 3.0
OVERRIDES = (
    "camera.mode=analytic",
    f"safety.max_speed_mps={MAX_SPEED_MPS}",
    f"safety.max_force_n={MAX_FORCE_N}",
)
SLAVE_OVERRIDES = (f"safety.max_force_n={SLAVE_MAX_FORCE_N}",)
# Long enough never to end on its own: every test stops the processes itself.
SCENARIO_ARGS = (
    "paper-experiment",
    *(a for o in OVERRIDES for a in ("--set", o)),
    "--duration",
    "300",
)
ROLE_ARGS = {"slave": tuple(a for o in SLAVE_OVERRIDES for a in ("--set", o))}
SCENARIO = load_scenario("paper-experiment", OVERRIDES)
M2S_S = SCENARIO.link.m2s_delay_s
DWELL_S = SCENARIO.safety.reengage_dwell_s  # fresh state lasts this long in hold before align
# 10 periods + 0.5 x 0.88 s + 0.25 s = 0.71 s (both nodes use the larger one-way delay)
PEER_TIMEOUT_S = default_peer_timeout_s(
    SCENARIO.run.control_hz, max(M2S_S, SCENARIO.link.s2m_delay_s)
)
RAMP_S = SCENARIO.safety.ramp_s

ENGAGED_BEFORE_FAULT_S = 1.5
ENGAGED_AFTER_RECOVERY_S = 1.5
FAULT_S = 3.0  # length of the freeze and of the partition
# On top of a detection bound: telemetry rows every 10 ms, the liveliness poll at 50 Hz
# (20 ms), the relay's and the proxy's delivery lateness (ms), and 500 Hz loops on this shared
# 2-core VM that wake tens of ms late now and then (p99 lateness up to ~45 ms in these runs,
# bench_bare_loop alike). Measured, fault to hold (bound): SIGSTOP 832-926 ms (836), link
# kill 242-305 ms (296), partition 290-315 ms (296), master kill 12-53 ms (liveliness).
DETECT_MARGIN_S = 0.25
SPEED_MARGIN_MPS = 0.05
# In hold the slave holds its hold-entry pose with 20 N/m and 10 N s/m while the coupling
# fades out over 0.5 s; entering at its tracking speed (< 0.35 m/s) it moved <= 8 cm (measured).
HOLD_DRIFT_M = 0.15
STARTUP_S = 60.0
RACE_M2S_S = 2.0
RECOVERY_S = 40.0


@dataclass(frozen=True)
class Fault:
    """A fault: ``inject(rig)`` returns (wall time it started, wall time it ended), in s.

    ``detect_bound_s``: the supervisor's own bound on the time from the fault to the slave's
    hold. ``topology``: ``NodeRig``'s (relay, or the nodes direct through the TCP proxy).
    """

    name: str
    inject: Callable[[NodeRig], tuple[float, float]]
    detect_bound_s: float
    topology: str = "relay"


def transitions(log: TelemetryLog) -> list[tuple[str, float]]:
    """(mode, wall time of its first row) for each change of mode, the first row included."""
    mode, wall = log.columns["mode"], log.columns["wall"]
    out = [(str(mode[0]), float(wall[0]))]
    for i in np.flatnonzero(mode[1:] != mode[:-1]) + 1:
        out.append((str(mode[i]), float(wall[i])))
    return out


def norms(log: TelemetryLog, key: str) -> np.ndarray:
    """Row-wise Euclidean norm of a 3-vector column."""
    return np.linalg.norm(np.asarray(log.columns[key], dtype=float), axis=1)


def run_from(mask: np.ndarray, start: int) -> np.ndarray:
    """The contiguous run of True in ``mask`` that begins at index ``start``, as a mask."""
    rest = mask[start:]
    end = len(mask) if rest.all() else start + int(np.argmin(rest))
    out = np.zeros(len(mask), dtype=bool)
    out[start:end] = True
    return out


def event_wall(log: TelemetryLog, name: str) -> float:
    return float(next(e["wall"] for e in log.events if e["name"] == name))


# --- the faults ---------------------------------------------------------------------------


def freeze_master(rig: NodeRig) -> tuple[float, float]:
    t0 = rig.signal("master", signal.SIGSTOP)
    time.sleep(FAULT_S)  # the fault's length itself, not a wait for something
    return t0, rig.signal("master", signal.SIGCONT)


def kill_and_restart(role: str, down_s: float) -> Callable[[NodeRig], tuple[float, float]]:
    """SIGKILL ``role``; ``down_s`` (s) later start it again with the same command."""

    def inject(rig: NodeRig) -> tuple[float, float]:
        t0 = rig.signal(role, signal.SIGKILL)
        rig.procs[role].wait(10.0)
        time.sleep(max(0.0, t0 + down_s - time.time()))  # the outage's length itself
        rig.start(role)
        return t0, time.time()

    return inject


def partition(rig: NodeRig) -> tuple[float, float]:
    # The proxy answers once the blackhole is on, so the fault starts at the answer; the
    # command itself took up to 0.3 s when the machine was loaded.
    rig.blackhole(True)
    t0 = time.time()
    time.sleep(FAULT_S)  # the partition's length itself
    rig.blackhole(False)
    return t0, time.time()


FAULTS = [
    # The link still delivers what the master sent before it froze, for one m2s delay.
    Fault("sigstop_master", freeze_master, M2S_S + PEER_TIMEOUT_S),
    # The link's delay line dies with it: nothing more reaches the slave.
    Fault("kill_link", kill_and_restart("link", 0.0), PEER_TIMEOUT_S),
    # The master's liveliness token goes with its sockets (staleness would take m2s longer).
    # Down for 1 s, longer than m2s, so its last states are all in when it comes back (a
    # restart within m2s: the test below).
    Fault("kill_master", kill_and_restart("master", 1.0), PEER_TIMEOUT_S),
    # Nothing crosses the proxy from the blackhole on (bytes in flight are held).
    Fault("tcp_partition", partition, PEER_TIMEOUT_S, topology="proxy"),
]


@pytest.mark.integration
@pytest.mark.timeout(150)
@pytest.mark.parametrize("fault", FAULTS, ids=[f.name for f in FAULTS])
def test_slave_holds_during_a_fault_and_reengages_after(fault: Fault, node_rig: RigFactory) -> None:
    started = time.monotonic()
    rig = node_rig(SCENARIO_ARGS, fault.topology, ROLE_ARGS)
    rig.start_all()
    rig.wait_engaged(ENGAGED_BEFORE_FAULT_S, STARTUP_S)
    t_fault, t_end = fault.inject(rig)
    rig.wait_engaged(ENGAGED_AFTER_RECOVERY_S, RECOVERY_S, after=t_end)
    codes = rig.stop_all()
    assert codes == {"master": 0, "slave": 0, "link": 0}, codes

    slave = rig.log("slave")
    assert slave is not None and not slave.truncated
    logs, limits = {"slave": slave}, {"slave": SLAVE_MAX_FORCE_N}
    for n in range(len(rig.outs["master"])):  # every master process, the restarted one too
        master = rig.log("master", n)
        assert master is not None
        logs[f"master{n}"], limits[f"master{n}"] = master, MAX_FORCE_N
    report = rig.report("slave")

    after = [(m, t) for m, t in transitions(slave) if t > t_fault]
    modes = [m for m, _ in after]
    mode, wall = slave.columns["mode"], slave.columns["wall"]
    in_hold = (mode == "hold") & (wall > t_fault)
    assert in_hold.any(), after
    entry = int(np.flatnonzero(in_hold)[0])
    hold_latency = float(wall[entry]) - t_fault
    # How late the last peer state was processed: its delay beyond the link's. A slave (or
    # link) process stalled at the fault handles what it had received before only once it
    # runs again, and the peer timeout counts from then.
    late_s = max(0.0, float(slave.columns["peer_delay_s"][entry]) - M2S_S)
    hold_speed = float(norms(slave, "v")[in_hold].max())
    p = np.asarray(slave.columns["p_co"], dtype=float)
    drift = float(np.linalg.norm(p[run_from(in_hold, entry)] - p[entry], axis=1).max())
    t_align = next((t for m, t in after if m == "align" and t >= t_end - 0.05), math.inf)
    t_engaged = after[-1][1]
    reengaging = (wall >= t_align) & (wall <= t_engaged + 1.0)
    max_force = {name: float(norms(log, "f_ctrl").max()) for name, log in logs.items()}
    figures = {
        "fault_s": round(t_end - t_fault, 2),
        "hold_after_ms": round(1e3 * hold_latency),
        "last_state_late_ms": round(1e3 * late_s),
        "bound_ms": round(1e3 * fault.detect_bound_s),
        "align_after_s": round(t_align - t_fault, 2),
        "engaged_after_s": round(t_engaged - t_fault, 2),
        "max_speed_in_hold_mps": round(hold_speed, 3),
        "hold_drift_cm": round(100 * drift, 1),
        "reengaging_max_f_ctrl_n": round(float(norms(slave, "f_ctrl")[reengaging].max()), 2),
        "reengaging_limited_frac": round(float(np.mean(slave.columns["limited"][reengaging])), 2),
        "max_f_ctrl_n": {k: round(v, 2) for k, v in max_force.items()},
        "modes": [(m, round(t - t_fault, 2)) for m, t in after],
        "rejections": report.get("rejections"),
        "slave_loop": {k: report["loop"][k] for k in ("rate_hz", "overrun_frac")},
        "wall_s": round(time.monotonic() - started, 1),
    }
    t_new_master = t_new_align = math.nan
    if fault.name == "kill_master":
        t_new_master = event_wall(logs[f"master{len(rig.outs['master']) - 1}"], "engaged")
        t_new_align = next((t for m, t in after if m == "align" and t > t_new_master), math.inf)
        figures["new_master_engaged_after_s"] = round(t_new_master - t_fault, 2)
        figures["align_after_new_master_s"] = round(t_new_align - t_new_master, 2)
    print(f"\n[{fault.name}] {json.dumps(figures)}")

    # in hold at the latest this long after the fault (it may have been in hold already,
    # from a stall of the machine just before it)
    assert hold_latency - late_s <= fault.detect_bound_s + DETECT_MARGIN_S, figures
    assert hold_speed <= MAX_SPEED_MPS + SPEED_MARGIN_MPS, figures
    assert drift <= HOLD_DRIFT_M, figures
    # Holds after the first one are the shared machine stalling a loop or the link for more
    # than the peer timeout (seen: 0.37-0.55 s stalls of every process at once), or, after
    # the master's restart, the dead master's last states still in the link (dropped as
    # another incarnation, see the test below); each ends in align -> engaged too, which the
    # last two modes show.
    assert modes[-2:] == ["align", "engaged"], figures
    assert t_align < t_engaged, figures  # an align after the fault ended led to engaged
    for name, f in max_force.items():
        assert f <= limits[name] * (1 + 1e-9), (name, figures)
    assert report["final_mode"] == "engaged", report
    # The genuine stream lost nothing (the dead master's last states, arriving while no
    # token is alive, are still its incarnation's: accepted, and the slave holds anyway).
    assert report["rejections"] == {}, figures
    if fault.name == "kill_master":
        # seq restarted at 0 and was accepted at once: align one m2s delay and the re-engage
        # dwell after the new master engaged (then the ramp, which a stall may interrupt)
        assert t_new_align - t_new_master <= M2S_S + DWELL_S + DETECT_MARGIN_S, figures
    # a hold shorter than the 10 ms between rows counts in the report but may show in no row
    assert report["link_losses"] >= modes.count("hold"), (report["link_losses"], figures)


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_master_restarted_within_the_link_delay_is_accepted_at_once(
    node_rig: RigFactory,
) -> None:
    # The race window is the m2s delay; 2 s (not 0.54 s) makes "restarted within it" certain
    # even when the loaded machine takes a second to start a process.
    rig = node_rig((*SCENARIO_ARGS, "--set", f"link.m2s_delay_s={RACE_M2S_S}"), "relay", ROLE_ARGS)
    rig.start_all()
    rig.wait_engaged(ENGAGED_BEFORE_FAULT_S, STARTUP_S)
    t_kill = rig.signal("master", signal.SIGKILL)
    rig.procs["master"].wait(10.0)
    # Connecting to its peers itself, the new master is seen at once (within ~0.35 s) instead
    # of at the peers' next reconnection attempt (their backoff put it after 0.7 s).
    rig.start("master", "--connect", rig.endpoint("slave"), "--connect", rig.endpoint("link"))

    def new_master_engaged() -> bool:
        rig.assert_running("master", "slave", "link")
        log = rig.log("master")
        return log is not None and any(e["name"] == "engaged" for e in log.events)

    wait_until(new_master_engaged, STARTUP_S, "the new master to engage")
    master = rig.log("master")
    assert master is not None
    t_new = event_wall(master, "engaged")
    # The new master's first states reach the slave one m2s delay after it engaged, then the
    # ramp, which counts loop ticks (up to 1.9 s of wall time for 1 s on this loaded machine).
    t_settled = t_new + RACE_M2S_S + 2 * RAMP_S + DETECT_MARGIN_S

    def slave_past(wall_s: float) -> bool:
        rig.assert_running("master", "slave", "link")
        log = rig.log("slave")
        return log is not None and log.n_rows > 0 and log.columns["wall"][-1] >= wall_s

    wait_until(lambda: slave_past(t_settled + ENGAGED_AFTER_RECOVERY_S), RECOVERY_S, "the slave")
    rig.stop_all()
    slave = rig.log("slave")
    assert slave is not None
    if t_new - t_kill >= RACE_M2S_S:
        pytest.skip(f"restart took {t_new - t_kill:.2f} s >= m2s: no states were in flight")
    mode, wall = slave.columns["mode"], slave.columns["wall"]
    settled = wall >= t_settled
    figures = {
        "new_master_engaged_after_kill_s": round(t_new - t_kill, 2),
        "modes": [(m, round(t - t_kill, 2)) for m, t in transitions(slave) if t > t_kill],
        "not_engaged_after_settling": int(np.sum(mode[settled] != "engaged")),
        "rejections": rig.report("slave")["rejections"],
    }
    print(f"\n[restart within m2s] {json.dumps(figures)}")
    # The dead master's states still in the link were dropped as another incarnation (the
    # new token names the new one), and none of the new master's was dropped as stale.
    assert figures["rejections"].get("other_incarnation", 0) > 0, figures
    assert figures["rejections"].get("stale_seq", 0) == 0, figures
    assert figures["not_engaged_after_settling"] == 0, figures


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_without_auto_reengage_the_slave_waits_for_the_operators_engage(
    node_rig: RigFactory,
) -> None:
    rig = node_rig((*SCENARIO_ARGS, "--set", "safety.auto_reengage=false"), "relay", ROLE_ARGS)
    rig.start_all()
    # at start the nodes ramp up from align on their own: only a *loss* needs the operator
    rig.wait_engaged(ENGAGED_BEFORE_FAULT_S, STARTUP_S)
    t_fault, t_end = kill_and_restart("link", 0.0)(rig)

    def slave_seen_past(wall_s: float) -> bool:
        rig.assert_running("master", "slave", "link")
        log = rig.log("slave")
        return log is not None and log.n_rows > 0 and log.columns["wall"][-1] >= wall_s

    # Fresh master states arrive again one m2s after the new link is up; the slave must
    # still hold well after that (4 s also covers the link's startup on a loaded machine).
    wait_until(lambda: slave_seen_past(t_end + 4.0), RECOVERY_S, "the slave's telemetry")
    slave = rig.log("slave")
    assert slave is not None
    mode, wall = slave.columns["mode"], slave.columns["wall"]
    held = wall > t_fault + PEER_TIMEOUT_S + DETECT_MARGIN_S
    assert (mode[held] == "hold").all(), transitions(slave)
    received = slave.columns["peer_delay_s"][wall > t_end + 3.0]
    assert np.all(np.abs(received - M2S_S) < 0.2), "the new link did not deliver"

    t_engage = time.time()
    # both nodes lost the link and both wait (the master's force feedback stays faded out)
    connect = ("--connect", rig.endpoint("slave"), "--connect", rig.endpoint("master"))
    sent = rig.cli.run("engage", "--sid", rig.sid, *connect, timeout_s=30.0)
    assert sent.wait(1.0) == 0, sent.stderr()
    rig.wait_engaged(ENGAGED_AFTER_RECOVERY_S, RECOVERY_S, after=t_engage)
    rig.stop_all()
    slave = rig.log("slave")
    assert slave is not None
    after = [m for m, t in transitions(slave) if t > t_engage]
    assert after[:2] == ["align", "engaged"], after
    for role in ("master", "slave"):
        log = rig.log(role)
        assert log is not None
        assert [e["cmd"] for e in log.events if e["name"] == "command"] == ["engage"], role
        assert rig.report(role)["engage_requests"] == 1, role
    assert float(norms(slave, "f_ctrl").max()) <= SLAVE_MAX_FORCE_N * (1 + 1e-9)
