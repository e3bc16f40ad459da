"""``teleop sweep`` with real worker processes: killed, interrupted and resumed sweeps.

A 2 x 3 grid (attitude law x master->slave delay) of 2 s points of paper-contact. The sweep
runs as ``python -c`` in its own session (the subcommand is wired into ``teleop`` by the
CLI), so the test can kill it like a user would: SIGKILL of the sweep process alone (its
workers must notice and quit) or Ctrl-C to the whole process group. Every wait polls a
condition against a deadline.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from zenoh_teleop.common.app.sweep import add_sweep_arguments, build_plan, run_sweep_command
from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.runtime.waiting import wait_until

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import ProcessTable

SCENARIO = "paper-contact"
GRID = ("control.attitude=bilateral,coordination", "link.m2s_delay_s=0:0.4:0.2")
DURATION_S = 2.0
N_POINTS = 6
SWEEP_SCRIPT = """
import argparse, sys
from zenoh_teleop.common.app.sweep import add_sweep_arguments, run_sweep_command
parser = argparse.ArgumentParser()
add_sweep_arguments(parser)
try:
    sys.exit(run_sweep_command(parser.parse_args(sys.argv[1:])))
except KeyboardInterrupt:
    sys.exit(130)
"""
START_TIMEOUT_S = 60.0  # interpreter, numpy and pybullet imports in each spawned worker
EXIT_TIMEOUT_S = 15.0


def sweep_argv(out: Path, workers: int) -> list[str]:
    argv = [SCENARIO, "--duration", str(DURATION_S), "--out", str(out), "--workers", str(workers)]
    for g in GRID:
        argv += ["--grid", g]
    return argv


def complete_rows(out: Path) -> list[dict[str, str]]:
    """Rows of sweep.csv whose line is complete (a running sweep may be mid-write)."""
    path = out / "sweep.csv"
    if not path.exists():
        return []
    text = path.read_text()
    reader = csv.DictReader(text[: text.rfind("\n") + 1].splitlines())
    return list(reader)


@pytest.fixture
def start_sweep(tmp_path: Path) -> Iterator[Callable[[Path, int], subprocess.Popen[bytes]]]:
    """Starts the sweep script in a session of its own; kills what is left on teardown."""
    started: list[subprocess.Popen[bytes]] = []

    def start(out: Path, workers: int) -> subprocess.Popen[bytes]:
        n = len(started)
        with (
            open(tmp_path / f"sweep{n}.out", "wb") as o,
            open(tmp_path / f"sweep{n}.err", "wb") as e,
        ):
            proc = subprocess.Popen(
                [sys.executable, "-c", SWEEP_SCRIPT, *sweep_argv(out, workers)],
                cwd=tmp_path,
                stdin=subprocess.DEVNULL,
                stdout=o,
                stderr=e,
                start_new_session=True,
            )
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def resume_in_process(out: Path, workers: int) -> int:
    parser = argparse.ArgumentParser()
    add_sweep_arguments(parser)
    return run_sweep_command(parser.parse_args([*sweep_argv(out, workers), "--quiet"]))


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_killed_sweep_resumes_with_only_the_missing_points(
    tmp_path: Path,
    start_sweep: Callable[[Path, int], subprocess.Popen[bytes]],
    proc_table: ProcessTable,
) -> None:
    out = tmp_path / "sweep"
    # one worker: points finish one at a time, so the kill lands mid-sweep
    proc = start_sweep(out, 1)
    wait_until(lambda: len(complete_rows(out)) >= 2, START_TIMEOUT_S, "2 rows in sweep.csv")
    workers = proc_table.live_children(proc.pid)
    assert workers, "the sweep runs its points in child processes"
    proc.send_signal(signal.SIGKILL)  # the sweep process alone, not its workers
    proc.wait()
    done_before = complete_rows(out)
    assert 2 <= len(done_before) < N_POINTS, "the kill came after the sweep had finished"
    # orphaned workers notice their parent is gone and quit instead of idling for ever
    wait_until(
        lambda: not any(proc_table.is_running(p) for p in workers),
        EXIT_TIMEOUT_S,
        "workers to exit",
    )

    assert resume_in_process(out, workers=2) == 0

    rows = complete_rows(out)
    ids = [r["point_id"] for r in rows]
    plan = build_plan(SCENARIO, GRID, duration_s=DURATION_S)
    assert len(rows) == N_POINTS and len(set(ids)) == N_POINTS
    assert set(ids) == {p.point_id for p in plan.points}
    assert rows[: len(done_before)] == done_before  # old rows untouched, new ones appended
    data = json.loads((out / "sweep.json").read_text())
    assert data["status"] == "complete"
    assert data["computed"] == N_POINTS - len(done_before)
    assert data["skipped"] == len(done_before)
    assert data["workers"] == 2
    # 2 s points: too short to be stable, none detected unstable
    assert len(data["rows"]) == N_POINTS
    assert all(r["verdict"] == "undetermined" for r in data["rows"])
    assert all(abs(r["duration_s"] - DURATION_S) < 0.05 for r in data["rows"])
    assert data["sim_s_computed"] == pytest.approx(data["computed"] * DURATION_S, rel=0.02)
    for name in ("stability_bilateral.png", "stability_coordination.png"):
        assert (out / "plots" / name).stat().st_size > 0
    assert not (out / ".work").exists()  # the killed run's scratch folders are gone


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_ctrl_c_stops_the_sweep_and_its_workers_quietly(
    tmp_path: Path,
    start_sweep: Callable[[Path, int], subprocess.Popen[bytes]],
    proc_table: ProcessTable,
) -> None:
    out = tmp_path / "sweep"
    proc = start_sweep(out, 2)
    wait_until(lambda: len(complete_rows(out)) >= 1, START_TIMEOUT_S, "a row in sweep.csv")
    workers = proc_table.live_children(proc.pid)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal does on Ctrl-C
    status = proc.wait(timeout=EXIT_TIMEOUT_S)
    rows = complete_rows(out)
    if len(rows) == N_POINTS:
        pytest.skip("the sweep finished before Ctrl-C arrived")
    stderr = (tmp_path / "sweep0.err").read_text()
    assert status == ExitCode.INTERRUPTED, stderr
    wait_until(
        lambda: not any(proc_table.is_running(p) for p in workers),
        EXIT_TIMEOUT_S,
        "workers to exit",
    )
    data = json.loads((out / "sweep.json").read_text())
    assert data["status"] == "interrupted", data
    assert data["computed"] == len(rows) and len(data["rows"]) == len(rows)
    assert data["failed"] == [], data["failed"]  # stopped by Ctrl-C is not failed
    assert "Traceback" not in stderr, stderr
