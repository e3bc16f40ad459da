"""Tests of common.app.sweep_dask and common.app.sweep_jobqueue: options, environment check, job
scripts,
and sweeps through an in-process Dask cluster with a fake point runner (exact and fast; real
scheduler and worker processes are in tests/integration/test_sweep_dask.py)."""

from __future__ import annotations

import argparse
import io
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.app.sweep import (
    PointTask,
    SweepError,
    add_sweep_arguments,
    build_plan,
    run_sweep,
)
from zenoh_teleop.common.app.sweep_dask import (
    DaskPointExecutor,
    check_cluster_options,
    code_digest,
    command_args,
    environment,
    mismatch,
    worker_gap_s,
)
from zenoh_teleop.common.app.sweep_jobqueue import job_options

SCENARIO = "paper-contact"
GRID = ("control.attitude=bilateral,coordination", "link.m2s_delay_s=0:0.4:0.2")


def parse(*extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_sweep_arguments(parser)
    return parser.parse_args([SCENARIO, "--grid", GRID[0], *extra])


# --------------------------------------------------------------------------- options


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--scheduler", "tcp://h:1", "--cluster", "slurm"), "--scheduler and --cluster: give one"),
        (("--scheduler", "not an address"), "--scheduler 'not an address': expected an address"),
        (("--scheduler", "tcp://h:1", "--workers", "2"), "--workers: only for the local pool"),
        (("--scheduler", "tcp://h:1", "--keep-runs"), "--keep-runs: only for the local pool"),
        (("--jobs", "3"), "--jobs: only with --cluster"),
        (("--job-script",), "--job-script: only with --cluster"),
        (("--cluster", "slurm", "--cores", "0"), "--cores 0: must be an integer in 1..10000"),
        (("--cluster", "pbs", "--memory", "lots"), "--memory 'lots': expected a size"),
        (("--cluster", "sge", "--walltime", "2h"), "--walltime '2h': expected [D-]HH:MM:SS"),
    ],
)
def test_bad_cluster_options_name_the_option(extra: tuple[str, ...], message: str) -> None:
    with pytest.raises(SweepError) as err:
        check_cluster_options(parse(*extra))
    assert message in str(err.value)


def test_local_sweep_needs_no_dask() -> None:
    assert check_cluster_options(parse()) is False
    assert command_args(parse()) == []


def test_job_options_defaults_and_command_words() -> None:
    args = parse("--cluster", "slurm", "--jobs", "4", "--memory", "16GB")
    assert job_options(args) == {"jobs": 4, "cores": 1, "memory": "16GB", "walltime": "01:00:00"}
    words = command_args(args)
    assert words[:2] == ["--cluster", "slurm"] and words[words.index("--jobs") + 1] == "4"
    scheduler = parse("--scheduler", "tcp://10.0.0.5:8786")
    assert command_args(scheduler) == ["--scheduler", "tcp://10.0.0.5:8786"]


# --------------------------------------------------------------------------- environment


def test_mismatch_names_the_first_differing_entry() -> None:
    here = {"zenoh-teleop": "0.1.0", "code": "abc", "python": "3.11.7"}
    assert mismatch(here, dict(here)) is None
    assert mismatch(here, {**here, "code": "def", "python": "3.12.0"}) == "code def there, abc here"
    assert mismatch(here, {"python": "3.11.7"}) == "zenoh-teleop not reported there, 0.1.0 here"


def test_environment_reports_versions_and_the_code_digest() -> None:
    env = environment()
    assert list(env)[:2] == ["zenoh-teleop", "numpy"]
    assert env["code"] == code_digest() and len(env["code"]) == 16
    assert env["python"].count(".") == 2


def test_code_digest_follows_every_source_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pkg = tmp_path / "fakepkg_sweep_dask"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "m.py").write_text("x = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    first = code_digest(("fakepkg_sweep_dask",))
    (pkg / "sub" / "notes.txt").write_text("not code")
    assert code_digest(("fakepkg_sweep_dask",)) == first
    (pkg / "sub" / "m.py").write_text("x = 2\n")
    assert code_digest(("fakepkg_sweep_dask",)) != first
    assert code_digest(("no_such_package_here",)) != first


def test_worker_gap_is_the_mean_pause_between_a_workers_consecutive_points() -> None:
    spans = [
        {"worker": "a", "started": 0.0, "finished": 10.0},
        {"worker": "b", "started": 0.2, "finished": 30.0},  # b ran one point: no gap
        {"worker": "a", "started": 20.5, "finished": 30.0},
        {"worker": "a", "started": 10.25, "finished": 20.0},  # out of order on purpose
    ]
    assert worker_gap_s(spans) == pytest.approx((0.25 + 0.5) / 2)
    assert np.isnan(worker_gap_s(spans[:2]))


# --------------------------------------------------------------------------- job scripts


@pytest.mark.parametrize(
    ("system", "expected"),
    [
        ("slurm", ["#SBATCH --cpus-per-task=4", "#SBATCH --mem=8G", "#SBATCH -t 02:00:00"]),
        ("pbs", ["#PBS -l walltime=02:00:00", "#PBS -A lab1"]),
        ("sge", ["#$ -l h_rt=02:00:00"]),
    ],
)
def test_job_script_runs_one_thread_workers_per_core(
    system: str, expected: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("dask_jobqueue", reason="the 'cluster' extra is not installed")
    from zenoh_teleop.common.app.sweep import run_sweep_command

    argv = ["--cluster", system, "--cores", "4", "--memory", "8GB", "--walltime", "02:00:00"]
    assert run_sweep_command(parse(*argv, "--account", "lab1", "--job-script")) == 0
    script = capsys.readouterr().out
    for line in expected:
        assert line in script.splitlines(), script
    assert "lab1" in script
    worker = next(x for x in script.splitlines() if "distributed.cli.dask_worker" in x)
    assert "--nthreads 1" in worker and "--nworkers 4" in worker, worker


# --------------------------------------------------------------------------- in-process Dask


def fake_runner(task: PointTask) -> dict[str, Any]:
    """Metrics from the point's config; the 0.2 s delay raises (a crashing point)."""
    delay = task.scenario.link.m2s_delay_s
    if delay == 0.2:
        raise RuntimeError("simulated crash")
    assert not task.work_dir.exists() and task.keep_dir is None
    return {"stable": True, "duration_s": 2.0, "tracking_rmse_m": 0.1 + delay, "wall_s": 0.0}


@pytest.fixture(scope="module")
def dask_client() -> Iterator[Any]:
    distributed = pytest.importorskip("distributed", reason="the 'cluster' extra is not installed")
    with distributed.Client(
        processes=False, n_workers=2, threads_per_worker=1, dashboard_address=None
    ) as client:
        yield client


def test_a_raising_point_is_failed_and_the_sweep_goes_on(dask_client: Any, tmp_path: Path) -> None:
    plan = build_plan(SCENARIO, GRID, duration_s=2.0)
    executor = DaskPointExecutor(dask_client, environment(), {"kind": "dask", "scheduler": "x"})
    stream = io.StringIO()
    report = run_sweep(
        plan, tmp_path, workers=2, runner=fake_runner, executor=executor, stream=stream
    )
    assert (report.computed, len(report.failed), report.status) == (4, 2, "failed")
    workers = set(dask_client.nthreads())
    for failure in report.failed:
        assert "simulated crash" in failure["error"] and failure["ran_on"]["worker"] in workers
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["executor"]["kind"] == "dask" and "environment" in data["executor"]
    assert {r["ran_on"]["worker"] for r in data["rows"]} <= workers
    assert all(0 <= r["ran_on"]["finished"] - r["ran_on"]["started"] < 60 for r in data["rows"])
    lines = (tmp_path / "ran_on.jsonl").read_text().splitlines()
    assert sorted(json.loads(x)["point_id"] for x in lines) == sorted(
        r["point_id"] for r in data["rows"]
    )
    assert "4/6 points, 0 running, 0 left, 0 unstable, 2 failed" in stream.getvalue()


def test_a_worker_with_other_versions_fails_its_points(dask_client: Any, tmp_path: Path) -> None:
    plan = build_plan(SCENARIO, GRID[:1], duration_s=2.0)
    expected = {**environment(), "zenoh-teleop": "9.9.9"}
    executor = DaskPointExecutor(dask_client, expected, {"kind": "dask"})
    report = run_sweep(
        plan, tmp_path, workers=2, runner=fake_runner, executor=executor, show_progress=False
    )
    assert report.computed == 0 and len(report.failed) == 2
    assert "WorkerMismatch" in report.failed[0]["error"]
    assert "zenoh-teleop 0.1.0 there, 9.9.9 here" in report.failed[0]["error"]
