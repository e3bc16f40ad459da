"""Nothing left behind (issue 14, defect 1): however the launcher ends, no process of its run
survives it, and a stopped run still has its summary.

Real ``teleop run`` processes over Zenoh on loopback; every wait is a condition polled against
a deadline; process ids are read from /proc before the launcher is signalled.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.record.telemetry import (
    last_row_time_s,
)
from zenoh_teleop.common.runtime.waiting import wait_until

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import CliProcess, ProcessTable, TeleopCli

NODES = ("master", "slave")
ENGAGED_S = 2.0  # both nodes' telemetry past this sim time: the run is fully up
ALL_GONE_S = 5.0  # the bound: no process of the run alive 5 s after kill -9


def start_and_engage(cli: TeleopCli, *extra: str) -> CliProcess:
    """``teleop run`` of the default scenario (rendered cameras in worker processes)."""
    proc = cli.start("run", "--duration", "60", "--out", "run", "--quiet", "--no-plots", *extra)
    tele = cli.cwd / "run" / "telemetry"

    def engaged() -> bool:
        assert proc.poll() is None, ("launcher exited early", proc.stderr()[-2000:])
        return all(last_row_time_s(tele / f"{r}.msgpack") >= ENGAGED_S for r in NODES)

    wait_until(engaged, 90.0, f"both nodes' telemetry past t={ENGAGED_S} s")
    return proc


def summary_of(run_dir: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    return data


@pytest.mark.integration
@pytest.mark.timeout(180)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_or_sighup_stops_the_run_like_ctrl_c(
    teleop_cli: TeleopCli, proc_table: ProcessTable, sig: signal.Signals
) -> None:
    proc = start_and_engage(teleop_cli)
    run_pids = proc_table.descendants(proc.pid)
    assert len(run_pids) >= 3, run_pids  # master, slave, link (+ camera workers)
    signalled = time.monotonic()
    os.kill(proc.pid, sig)
    rc = proc.wait(40.0)
    print(f"\n[lifetime] {sig.name}: launcher exited {time.monotonic() - signalled:.2f} s later")
    assert rc == ExitCode.ABORTED, (rc, proc.stderr()[-2000:])
    assert "Traceback" not in proc.stderr()
    summary = summary_of(teleop_cli.cwd / "run")
    assert summary["aborted"] == f"stopped by {sig.name}", summary["aborted"]
    for role in (*NODES, "link"):  # stopped by the launcher, cleanly
        assert summary["processes"][role]["exit_code"] == 0, summary["processes"]
    alive = [p for p in run_pids if proc_table.is_running(p)]
    assert not alive, alive


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_kill_9_of_the_launcher_leaves_no_process_of_the_run(
    teleop_cli: TeleopCli, proc_table: ProcessTable
) -> None:
    proc = start_and_engage(teleop_cli)
    run_pids = proc_table.descendants(proc.pid)
    roles = {" ".join(proc_table_cmd(p)[4:5]) for p in run_pids}
    assert {"master", "slave", "link"} <= roles, roles
    killed = time.monotonic()
    os.kill(proc.pid, signal.SIGKILL)
    proc.popen.wait()
    wait_until(lambda: not any(map(proc_table.is_running, run_pids)), ALL_GONE_S, poll_s=0.05)
    alive = {p: proc_table_cmd(p) for p in run_pids if proc_table.is_running(p)}
    gone_s = time.monotonic() - killed
    print(
        f"\n[lifetime] kill -9: {len(run_pids)} processes of the run, all gone {gone_s:.2f} s later"
    )
    assert not alive, f"alive {ALL_GONE_S} s after kill -9 of the launcher: {alive}"


def proc_table_cmd(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


@pytest.mark.integration
@pytest.mark.timeout(180)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupting_a_sim_time_run_writes_a_partial_summary_and_plots(
    teleop_cli: TeleopCli, sig: signal.Signals
) -> None:
    run_dir = teleop_cli.cwd / "sim"
    proc = teleop_cli.start(
        "run", "paper-contact", "--sim-time", "--duration", "600", "--out", "sim", "--quiet"
    )

    def running() -> bool:
        assert proc.poll() is None, ("exited early", proc.stderr()[-2000:])
        return last_row_time_s(run_dir / "telemetry" / "master.msgpack") >= 1.0

    wait_until(running, 90.0, "simulated time past 1 s")
    os.kill(proc.pid, sig)
    rc = proc.wait(60.0)
    assert rc == ExitCode.ABORTED, (rc, proc.stderr()[-2000:])
    assert "Traceback" not in proc.stderr()
    summary = summary_of(run_dir)
    expected = "interrupted by the user (Ctrl-C)" if sig == signal.SIGINT else "stopped by SIGTERM"
    assert summary["aborted"] == expected
    assert summary["stable"] is False and summary["runtime"] == "simtime"
    assert 1.0 <= summary["duration_s"] < 600.0, summary["duration_s"]
    for name in ("poses.png", "forces.png", "link_delay.png"):
        assert (run_dir / "plots" / name).stat().st_size > 0
