"""Re-engaging after a stalled link acts on current data (issue 14, defect 2).

``kill -STOP`` of the link for 3 s during a default run, then ``kill -CONT``: both nodes hold,
the backlog the link releases is older than the link's delay and is dropped (counted), the
master holds its pose instead of drifting, and each node goes hold -> align -> engaged once
(no flapping) with a bounded force and speed at re-engagement (read from the telemetry).
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.record.telemetry import (
    last_row_time_s,
    read_telemetry,
)
from zenoh_teleop.common.runtime.waiting import wait_until

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import TeleopCli

NODES = ("master", "slave")
STALL_S = 3.0
STALL_AT_S = 6.0  # both nodes engaged for a while before the stall (sim time of their logs)
# Re-engagement bounds. Before the fix (issue 14): 29.5 N and 1.69 m/s at the slave against
# 0.54 N / 0.27 m/s before the stall in the same run; the default run's operator moves the
# master at up to ~0.3 m/s, so 0.6 m/s and 5 N still catch the old jump with wide margins.
MAX_REENGAGE_FORCE_N = 5.0
MAX_REENGAGE_SPEED_MPS = 0.6
# The operator pushes (8 N sine) against the master's hold spring (20 N/m): <= 0.4 m. Only
# damped (before the fix), it drifted 1.6 m in a 3 s stall.
MAX_MASTER_DRIFT_M = 0.45


def runs_of(modes: Any) -> list[tuple[str, int, int]]:
    """(mode, first row, last row) of each run of equal modes."""
    out: list[tuple[str, int, int]] = []
    for i, m in enumerate(modes):
        if out and out[-1][0] == m:
            out[-1] = (str(m), out[-1][1], i)
        else:
            out.append((str(m), i, i))
    return out


def reengagement(run_dir: Path, role: str) -> dict[str, Any]:
    """Figures of the stall's hold (the longest one) and of the re-engagement after it:
    modes from 2 s before to 3 s after, peak control force and speed from the hold on, the
    pose's drift in hold, and the same peaks over the 3 s before the stall (wall seconds)."""
    log = read_telemetry(run_dir / "telemetry" / f"{role}.msgpack")
    # wall time: the supervisor's clock (a loaded machine runs the loops slower than real time)
    modes, t = np.asarray(log.columns["mode"]), np.asarray(log.columns["wall"], dtype=float)
    runs = runs_of(modes)
    k = max(
        (i for i, r in enumerate(runs) if r[0] == "hold"), key=lambda i: runs[i][2] - runs[i][1]
    )
    start, end = runs[k][1], runs[k][2]
    engaged_at = next((r[1] for r in runs[k + 1 :] if r[0] == "engaged"), len(modes) - 1)
    window = (t >= t[start] - 2.0) & (t <= t[engaged_at] + 3.0)
    after = slice(start, int(np.searchsorted(t, t[engaged_at] + 3.0)))
    before = (t >= t[start] - 3.0) & (t < t[start])
    f = np.linalg.norm(np.asarray(log.columns["f_ctrl"], dtype=float), axis=1)
    v = np.linalg.norm(np.asarray(log.columns["v"], dtype=float), axis=1)
    p = np.asarray(log.columns["p_co"], dtype=float)
    return {
        "modes": [r[0] for r in runs_of(modes[window])],
        "hold_s": round(float(t[end] - t[start]), 2),
        "peak_force_n": round(float(f[after].max()), 2),
        "peak_speed_mps": round(float(v[after].max()), 3),
        "before_force_n": round(float(f[before].max()), 2),
        "before_speed_mps": round(float(v[before].max()), 3),
        "drift_in_hold_m": round(
            float(np.linalg.norm(p[start : end + 1] - p[start], axis=1).max()), 3
        ),
    }


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_stalled_link_reengages_on_current_data(teleop_cli: TeleopCli) -> None:
    run_dir = teleop_cli.cwd / "run"
    proc = teleop_cli.start("run", "--duration", "25", "--out", "run", "--quiet", "--no-plots")
    tele = run_dir / "telemetry"

    def engaged() -> bool:
        assert proc.poll() is None, ("launcher exited early", proc.stderr()[-2000:])
        return all(last_row_time_s(tele / f"{r}.msgpack") >= STALL_AT_S for r in NODES)

    wait_until(engaged, 120.0, f"both nodes past t={STALL_AT_S} s")
    (link_pid,) = [
        p
        for p, argv in proc.children().items()
        if argv[1:5] == ["-P", "-m", "zenoh_teleop.common.app.cli", "link"]
    ]
    os.kill(link_pid, signal.SIGSTOP)
    stopped = time.monotonic()
    try:
        while time.monotonic() - stopped < STALL_S:  # the stall itself is the experiment
            time.sleep(0.05)
    finally:
        os.kill(link_pid, signal.SIGCONT)
    assert proc.wait(180.0) in (ExitCode.OK, ExitCode.UNDETERMINED), proc.stderr()[-2000:]

    report = {role: reengagement(run_dir, role) for role in NODES}
    node_reports = {r: json.loads((tele / f"{r}.json").read_text()) for r in NODES}
    print(json.dumps(report))  # the README's figures (pytest -s)
    for role in NODES:
        assert report[role]["modes"] == ["engaged", "hold", "align", "engaged"], report[role]
    assert report["slave"]["peak_force_n"] <= MAX_REENGAGE_FORCE_N, report
    assert report["slave"]["peak_speed_mps"] <= MAX_REENGAGE_SPEED_MPS, report
    assert report["master"]["drift_in_hold_m"] < MAX_MASTER_DRIFT_M, report
    dropped = sum(node_reports[r]["counters"]["stale_backlog"] for r in NODES)
    assert dropped > 0, node_reports  # the backlog was there, and was counted
