"""``teleop sweep --scheduler``: real ``dask scheduler`` and ``dask worker`` processes on loopback.

The scheduler binds port 0 and tells its address through ``--scheduler-file``; each Dask
process runs in a session of its own, killed (the whole group) on teardown. The sweeps are
``teleop sweep`` processes (the ``teleop_cli`` fixture). The 2 x 3 grid of 2 s paper-contact
points is the one of ``test_sweep_cli.py``. Every wait polls a condition against a deadline.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from zenoh_teleop.common.app.sweep import build_plan
from zenoh_teleop.common.runtime.waiting import wait_until

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import TeleopCli

distributed = pytest.importorskip("distributed", reason="the 'cluster' extra is not installed")

SCENARIO = "paper-contact"
GRID = ("control.attitude=bilateral,coordination", "link.m2s_delay_s=0:0.4:0.2")
N_POINTS = 6
START_TIMEOUT_S = 60.0  # interpreter, Dask and (first point) pybullet imports under load
SWEEP_TIMEOUT_S = 150.0
DASK = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
DASK_WORKER = [sys.executable, "-m", "distributed.cli.dask_worker"]


class DaskProcesses:
    """A scheduler and workers, each ``dask`` process in its own session under ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.address = ""

    def _start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> None:
        with open(self.root / f"{name}.log", "wb") as log:
            self.procs[name] = subprocess.Popen(
                argv,
                cwd=self.root,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env=env,
            )

    def start_scheduler(self) -> str:
        info = self.root / "scheduler.json"
        argv = [*DASK, "--host", "127.0.0.1", "--port", "0", "--no-dashboard"]
        argv += ["--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(info)]
        self._start("scheduler", argv)

        def ready() -> bool:
            assert self.procs["scheduler"].poll() is None, self.log("scheduler")
            return info.exists() and bool(info.read_text().strip())

        wait_until(ready, START_TIMEOUT_S, "the scheduler file")
        self.address = json.loads(info.read_text())["address"]
        return self.address

    def start_worker(self, name: str, pythonpath: Path | None = None) -> None:
        env = dict(os.environ)
        if pythonpath is not None:
            env["PYTHONPATH"] = f"{pythonpath}{os.pathsep}{env.get('PYTHONPATH', '')}"
        argv = [*DASK_WORKER, self.address, "--name", name, "--nthreads", "1"]
        argv += ["--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "30"]
        self._start(name, [*argv, "--local-directory", str(self.root / name)], env)

    def client(self) -> Any:
        return distributed.Client(self.address, timeout=START_TIMEOUT_S, set_as_default=False)

    def wait_workers(self, n: int) -> None:
        with self.client() as client:
            client.wait_for_workers(n, timeout=START_TIMEOUT_S)

    def kill(self, name: str) -> None:
        """SIGKILL the process group of ``name`` (a worker's nanny and its worker process)."""
        proc = self.procs[name]
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()

    def log(self, name: str) -> str:
        return (self.root / f"{name}.log").read_text(errors="replace")[-3000:]

    def close(self) -> None:
        for name in reversed(list(self.procs)):
            self.kill(name)


@pytest.fixture
def dask_procs(tmp_path: Path) -> Iterator[DaskProcesses]:
    procs = DaskProcesses(tmp_path)
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture
def two_workers(dask_procs: DaskProcesses) -> DaskProcesses:
    """A scheduler and two one-thread workers ``w1``, ``w2``, both registered."""
    dask_procs.start_scheduler()
    for name in ("w1", "w2"):
        dask_procs.start_worker(name)
    dask_procs.wait_workers(2)
    return dask_procs


def sweep_args(out: str, *extra: str, duration_s: float = 2.0) -> list[str]:
    args = ["sweep", SCENARIO, "--duration", str(duration_s), "--out", out, "--no-plots"]
    for g in GRID:
        args += ["--grid", g]
    return [*args, *extra]


def csv_rows(path: Path) -> list[dict[str, str]]:
    """Complete rows of ``path`` (a running sweep may be mid-line); [] if absent."""
    if not path.exists():
        return []
    text = path.read_text()
    return list(csv.DictReader(text[: text.rfind("\n") + 1].splitlines()))


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_cluster_sweep_rows_equal_the_local_sweep(
    two_workers: DaskProcesses, teleop_cli: TeleopCli, tmp_path: Path
) -> None:
    remote = teleop_cli.run(
        *sweep_args("dask", "--scheduler", two_workers.address), timeout_s=SWEEP_TIMEOUT_S
    )
    assert remote.popen.returncode == 0, remote.stderr()[-3000:]
    local = teleop_cli.run(*sweep_args("local", "--workers", "2"), timeout_s=SWEEP_TIMEOUT_S)
    assert local.popen.returncode == 0, local.stderr()[-3000:]

    def by_id(folder: str) -> dict[str, dict[str, str]]:
        rows = csv_rows(tmp_path / folder / "sweep.csv")
        assert len(rows) == N_POINTS
        return {r["point_id"]: {k: v for k, v in r.items() if k != "wall_s"} for r in rows}

    # every column but the wall time, as text: equal to the last printed digit
    assert by_id("dask") == by_id("local")
    plan = build_plan(SCENARIO, GRID, duration_s=2.0)
    assert set(by_id("dask")) == {p.point_id for p in plan.points}
    data = json.loads((tmp_path / "dask" / "sweep.json").read_text())
    assert data["status"] == "complete" and data["executor"]["kind"] == "dask"
    workers = data["executor"]["workers"]
    assert sorted(w["name"] for w in workers.values()) == ["w1", "w2"]
    assert all(r["ran_on"]["worker"] in workers for r in data["rows"])
    assert "--scheduler" in data["command"]
    assert not list((tmp_path / "w1").rglob("teleop-point-*"))  # worker scratch removed
    assert "Traceback" not in remote.stderr()


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_a_worker_killed_mid_sweep_leaves_one_row_per_point(
    two_workers: DaskProcesses, teleop_cli: TeleopCli, tmp_path: Path
) -> None:
    sweep = teleop_cli.start(
        *sweep_args("dask", "--scheduler", two_workers.address, duration_s=3.0)
    )
    path = tmp_path / "dask" / "sweep.csv"
    with two_workers.client() as client:
        names = {a: w["name"] for a, w in client.scheduler_info()["workers"].items()}
        w2 = next(a for a, n in names.items() if n == "w2")

        def w2_busy_mid_sweep() -> bool:
            assert sweep.poll() is None, sweep.stderr()[-3000:]
            rows = len(csv_rows(path))
            return 1 <= rows < N_POINTS and bool(client.processing([w2]).get(w2))

        wait_until(w2_busy_mid_sweep, START_TIMEOUT_S, "w2 running a point mid-sweep")
        two_workers.kill("w2")
    done_at_kill = len(csv_rows(path))
    assert sweep.wait(SWEEP_TIMEOUT_S) == 0, sweep.stderr()[-3000:]
    rows = csv_rows(path)
    plan = build_plan(SCENARIO, GRID, duration_s=3.0)
    assert sorted(r["point_id"] for r in rows) == sorted(p.point_id for p in plan.points)
    data = json.loads((tmp_path / "dask" / "sweep.json").read_text())
    assert data["status"] == "complete" and data["failed"] == []
    ran_on = [r["ran_on"]["name"] for r in data["rows"]]
    assert ran_on.count("w2") <= done_at_kill < N_POINTS, ran_on  # w2's last point reran on w1


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_a_killed_client_reruns_only_the_missing_points(
    two_workers: DaskProcesses, teleop_cli: TeleopCli, tmp_path: Path
) -> None:
    args = sweep_args("dask", "--scheduler", two_workers.address)
    path = tmp_path / "dask" / "sweep.csv"
    first = teleop_cli.start(*args)

    def two_rows() -> bool:
        assert first.poll() is None, first.stderr()[-3000:]
        return len(csv_rows(path)) >= 2

    wait_until(two_rows, START_TIMEOUT_S, "2 rows in sweep.csv")
    first.kill_tree()
    before = csv_rows(path)
    assert 2 <= len(before) < N_POINTS, "the kill came after the sweep had finished"
    second = teleop_cli.run(*args, timeout_s=SWEEP_TIMEOUT_S)
    assert second.popen.returncode == 0, second.stderr()[-3000:]
    rows = csv_rows(path)
    assert rows[: len(before)] == before and len({r["point_id"] for r in rows}) == N_POINTS
    data = json.loads((tmp_path / "dask" / "sweep.json").read_text())
    assert (data["computed"], data["skipped"]) == (N_POINTS - len(before), len(before))
    assert all(r["ran_on"]["worker"] is not None for r in data["rows"])  # also the first run's


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_a_worker_of_another_version_is_refused_in_one_line(
    dask_procs: DaskProcesses, teleop_cli: TeleopCli, tmp_path: Path
) -> None:
    # a worker that finds another zenoh-teleop distribution first on its path
    other = tmp_path / "other-version"
    meta = other / "zenoh_teleop-9.9.9.dist-info"
    meta.mkdir(parents=True)
    (meta / "METADATA").write_text("Metadata-Version: 2.1\nName: zenoh-teleop\nVersion: 9.9.9\n")
    dask_procs.start_scheduler()
    dask_procs.start_worker("old", pythonpath=other)
    dask_procs.wait_workers(1)
    proc = teleop_cli.run(*sweep_args("dask", "--scheduler", dask_procs.address), timeout_s=60)
    assert proc.popen.returncode == 2
    lines = proc.stderr_lines()
    assert len(lines) == 1, lines
    assert "zenoh-teleop 9.9.9 there, 0.1.0 here" in lines[0], lines
    assert not (tmp_path / "dask" / "sweep.csv").exists()


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_without_the_cluster_extra_one_line_and_exit_2(tmp_path: Path) -> None:
    hide = (
        "import sys; sys.modules['distributed'] = None; "
        "from zenoh_teleop.common.app.cli import main; "
    )
    argv = [sys.executable, "-c", hide + "sys.exit(main(sys.argv[1:]))"]
    proc = subprocess.run(
        [*argv, *sweep_args("x", "--scheduler", "tcp://127.0.0.1:8786")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "pip install 'zenoh-teleop[cluster]'" in lines[0], proc.stderr
