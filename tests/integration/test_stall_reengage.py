"""Re-engaging after a stalled link acts on current data (issue 14, defect 2).

``kill -STOP`` of the link for 3 s during a default run, then ``kill -CONT``: both nodes hold,
the backlog the link releases is older than the link's delay and is dropped (counted), the
master holds its pose instead of drifting, and each node goes hold -> align -> engaged once
(no flapping) with a bounded force and speed at re-engagement (read from the telemetry).
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

from common.telemetry import TelemetryFormatError, read_telemetry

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


def wait_until(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.1)


def last_row_t(path: Path) -> float:
    try:
        t = read_telemetry(path).columns.get("t")
    except (OSError, TelemetryFormatError):
        return -math.inf
    return float(t[-1]) if t is not None and t.size else -math.inf


def mode_runs(modes: Any) -> list[str]:
    """The sequence of modes with repeats collapsed."""
    out: list[str] = []
    for m in modes:
        if not out or out[-1] != m:
            out.append(str(m))
    return out


def reengagement(run_dir: Path, role: str) -> dict[str, Any]:
    log = read_telemetry(run_dir / "telemetry" / f"{role}.msgpack")
    modes = np.asarray(log.columns["mode"])
    hold = np.flatnonzero(modes == "hold")
    assert hold.size, f"{role} never held"
    after = slice(hold[0], None)
    f = np.linalg.norm(np.asarray(log.columns["f_ctrl"], dtype=float)[after], axis=1)
    v = np.linalg.norm(np.asarray(log.columns["v"], dtype=float)[after], axis=1)
    p = np.asarray(log.columns["p_co"], dtype=float)
    held = p[hold[0] : hold[-1] + 1]
    return {
        "modes": mode_runs(modes[hold[0] - 1 :]),
        "peak_force_n": float(f.max()),
        "peak_speed_mps": float(v.max()),
        "drift_in_hold_m": float(np.linalg.norm(held - held[0], axis=1).max()),
    }


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_stalled_link_reengages_on_current_data(teleop_cli: TeleopCli) -> None:
    run_dir = teleop_cli.cwd / "run"
    proc = teleop_cli.start("run", "--duration", "25", "--out", "run", "--quiet", "--no-plots")
    tele = run_dir / "telemetry"

    def engaged() -> bool:
        assert proc.poll() is None, ("launcher exited early", proc.stderr()[-2000:])
        return all(last_row_t(tele / f"{r}.msgpack") >= STALL_AT_S for r in NODES)

    wait_until(engaged, 120.0, f"both nodes past t={STALL_AT_S} s")
    (link_pid,) = [
        p for p, argv in proc.children().items() if argv[1:4] == ["-m", "common.cli", "link"]
    ]
    os.kill(link_pid, signal.SIGSTOP)
    stopped = time.monotonic()
    try:
        while time.monotonic() - stopped < STALL_S:  # the stall itself is the experiment
            time.sleep(0.05)
    finally:
        os.kill(link_pid, signal.SIGCONT)
    assert proc.wait(180.0) == 0, proc.stderr()[-2000:]

    report = {role: reengagement(run_dir, role) for role in NODES}
    node_reports = {r: json.loads((tele / f"{r}.json").read_text()) for r in NODES}
    print(json.dumps(report))  # the README's figures (pytest -s)
    for role in NODES:
        assert report[role]["modes"] == ["engaged", "hold", "align", "engaged"], report[role]
    assert report["slave"]["peak_force_n"] <= MAX_REENGAGE_FORCE_N, report
    assert report["slave"]["peak_speed_mps"] <= MAX_REENGAGE_SPEED_MPS, report
    assert report["master"]["drift_in_hold_m"] < 0.5, report
    dropped = sum(node_reports[r]["counters"]["stale_backlog"] for r in NODES)
    assert dropped > 0, node_reports  # the backlog was there, and was counted
