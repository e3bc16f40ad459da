"""``teleop sweep``: parameter sweeps of a scenario in simulated time, in parallel, resumable.

A sweep is the Cartesian product of grid axes, one config key per ``--grid``:

* ``key=a:b:step`` — a closed range (``b`` is included within float tolerance); integers if
  ``a``, ``b`` and ``step`` are all integers, floats otherwise (printed to 12 significant
  digits, so ``0:1:0.1`` gives 0.3, not 0.30000000000000004).
* ``key=v1,v2,...`` — TOML values or bare words (``control.attitude=bilateral,coordination``).
* ``key=[1, 2, 3]`` — one TOML array value; ``key=[1, 2, 3],[4, 5, 6]`` gives two.

Keys are real config keys (``section.key``), one per axis; coupled keys (two keys moving
together) are not supported. Every point is resolved and validated before any run starts.

Each point runs in a worker process (``spawn`` context: the parent never creates a PyBullet
client, and a forked copy of one is not safe). Results go to ``DIR/sweep.csv``, one row per
point, appended and flushed as points finish; at the end ``DIR/sweep.json`` holds the rows
(typed) and the sweep's metadata. A point's ``point_id`` is a hash of its fully resolved
configuration (scenario content, ``--set`` overrides, grid values and duration), so running
the same command again skips every point already in ``sweep.csv``. ``DIR/sweep.lock`` keeps
two sweeps out of one folder. Because workers are spawned, a script that calls
:func:`run_sweep` must guard its entry point with ``if __name__ == "__main__":``.
``--scheduler``/``--cluster`` run the points on Dask workers instead (``common/sweep_dask.py``);
where each point ran is appended to ``DIR/ran_on.jsonl`` and kept in ``sweep.json`` rows.

Row units: ``duration_s`` (simulated s reached; shorter when the run went unstable),
``tracking_rmse_m``/``tracking_rmse_z_m`` (m), ``steady_force_error`` (dimensionless,
``|f_en - f_op| / |f_op|`` with Euclidean norms of the steady-state means, NaN for
``f_op = 0``), ``wall_s`` (s of wall time in the worker), ``energy_*`` (whatever the summary
holds under ``energy``, flattened). ``verdict`` is stable/unstable/undetermined (``stable`` is
true only for stable), ``verdict_needed_s`` the duration that could decide an undetermined point;
``theory_*`` are the linear theory's verdict, rightmost growth rate (1/s) and critical damping
(:mod:`common.bilateral.theory_report`). ``--until-decided CAP`` reruns undetermined points longer
(:mod:`zenoh_teleop.common.app.sweep_decide`).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import csv
import fcntl
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import re
import shlex
import shutil
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from zenoh_teleop.common.config import (
    ConfigError,
    Scenario,
    apply_overrides,
    build_scenario,
    load_scenario,
    load_scenario_data,
    parse_override,
)
from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.config.grid import (
    GridAxis,
    SweepError,
    format_value,
    is_number,
    parse_grid,
    toml_literal,
)

MAX_POINTS = 100_000
POINT_ID_VERSION = 1  # bump when the id's recipe changes (old sweep.csv rows then rerun)
_ID_RE = re.compile(r"^[0-9a-f]{16}$")
_PARENT_POLL_S = 0.5
_VERDICTS = ("stable", "unstable", "undetermined")

#: CSV columns after the grid keys; ``energy_*`` columns go before ``wall_s``.
METRIC_COLUMNS: tuple[str, ...] = (
    "stable",
    "verdict",
    "instability",
    "verdict_reason",
    "verdict_needed_s",
    "theory_verdict",
    "theory_growth_per_s",
    "theory_critical_damping",
    "duration_s",
    "tracking_rmse_m",
    "tracking_rmse_z_m",
    "steady_force_error",
    "seed",
)
TAIL_COLUMNS: tuple[str, ...] = ("wall_s", "point_id")  # point_id last: a cut line lacks it
#: Where a point ran: a runner may return it under this key (not a CSV column; sweep.json).
RAN_ON = "ran_on"

#: The bench's default grid: the four coupling laws x 10 master-to-slave delays.
BENCH_GRID: tuple[str, ...] = (
    "control.law=paper,damping,wave,popc",
    "link.m2s_delay_s=0:0.9:0.1",
)


class PointExecutor(cf.Executor):
    """An executor that runs points elsewhere (``common/sweep_dask.py``: a Dask cluster).

    ``submit(runner, task)`` returns a future of the runner's metrics, which may carry
    :data:`RAN_ON`; a point that raises may carry :data:`RAN_ON` as an attribute.
    """

    def slots(self) -> int:
        """Points it can run at once now (its workers' threads)."""
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """What it is, for ``sweep.json`` ``executor``."""
        raise NotImplementedError


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class SweepPoint:
    """One grid point: its values, its fully resolved scenario, and its stable id."""

    index: int
    values: tuple[tuple[str, Any], ...]
    scenario: Scenario
    point_id: str

    @property
    def overrides(self) -> tuple[str, ...]:
        """The point's grid values as ``--set`` arguments (TOML values)."""
        return tuple(f"{k}={toml_literal(v)}" for k, v in self.values)

    def describe(self) -> str:
        return ", ".join(f"{k}={format_value(v)}" for k, v in self.values)


@dataclass(frozen=True)
class SweepPlan:
    """Everything a sweep will run, validated: the axes and every resolved point."""

    scenario_arg: str
    scenario_name: str
    axes: tuple[GridAxis, ...]
    base_overrides: tuple[str, ...]
    duration_s: float | None
    seed_per_point: bool
    points: tuple[SweepPoint, ...]

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(a.key for a in self.axes)

    @property
    def sweep_id(self) -> str:
        """A hash of the set of point ids: the same sweep gets the same default folder."""
        blob = ",".join(sorted(p.point_id for p in self.points))
        return hashlib.sha256(blob.encode()).hexdigest()[:8]


def point_id(scenario: Scenario) -> str:
    """16 hex digits identifying a fully resolved configuration.

    The hash covers every key of the resolved scenario (file content, ``--set`` overrides,
    grid values, duration, seed), so equal configurations share an id and any difference,
    including a changed scenario file, gives a new one.
    """
    blob = json.dumps(
        {"id_version": POINT_ID_VERSION, "config": scenario.to_toml_dict()},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def point_seed(base_seed: int, values: Sequence[tuple[str, Any]]) -> int:
    """A valid ``run.seed`` from the base seed and the point's grid values.

    It depends on the values, not on the point's position, so extending the grid leaves the
    seeds (and ids) of existing points unchanged.
    """
    blob = json.dumps([base_seed, [[k, v] for k, v in values]], sort_keys=True)
    return int.from_bytes(hashlib.sha256(blob.encode()).digest()[:4], "big") % (2**31 - 1)


def build_plan(
    scenario: str,
    grid: Sequence[str],
    overrides: Sequence[str] = (),
    duration_s: float | None = None,
    seed_per_point: bool = False,
) -> SweepPlan:
    """Parse the grid and resolve and validate every point (a bad point fails here).

    Raises :class:`ConfigError` (or its subclass :class:`SweepError`) with the config's
    message and the offending point.
    """
    if not grid:
        raise SweepError("a sweep needs at least one --grid")
    axes = tuple(parse_grid(g) for g in grid)
    keys = [a.key for a in axes]
    for i, key in enumerate(keys):
        if key in keys[:i]:
            raise SweepError(f"--grid {key}: given twice; merge the values into one --grid")
    data = load_scenario_data(scenario)
    base = [parse_override(o) for o in overrides]
    for section, key, _ in base:
        if f"{section}.{key}" in keys:
            raise SweepError(f"{section}.{key}: is both --set and --grid; keep one")
    if seed_per_point and "run.seed" in keys:
        raise SweepError("--seed-per-point: run.seed is a grid key already")
    if duration_s is not None:
        base.append(("run", "duration_s", duration_s))
    base_scenario = build_scenario(apply_overrides(data, base), name=str(data["name"]))
    n = math.prod(len(a.values) for a in axes)
    if n > MAX_POINTS:
        raise SweepError(f"the grid has {n} points; at most {MAX_POINTS}")
    points: list[SweepPoint] = []
    seen: dict[str, SweepPoint] = {}
    for index, combo in enumerate(itertools.product(*(a.values for a in axes))):
        values = tuple(zip(keys, combo, strict=True))
        parsed = list(base)
        for key, value in values:
            section, name = key.split(".", 1)
            parsed.append((section, name, value))
        if seed_per_point:
            parsed.append(("run", "seed", point_seed(base_scenario.run.seed, values)))
        desc = ", ".join(f"{k}={format_value(v)}" for k, v in values)
        try:
            resolved = build_scenario(apply_overrides(data, parsed), name=str(data["name"]))
        except ConfigError as exc:
            raise ConfigError(f"{exc} (grid point {index + 1}/{n}: {desc})") from exc
        pid = point_id(resolved)
        if pid in seen:
            raise SweepError(
                f"grid points {seen[pid].describe()!r} and {desc!r} resolve to the same "
                "configuration"
            )
        seen[pid] = SweepPoint(index, values, resolved, pid)
        points.append(seen[pid])
    return SweepPlan(
        scenario_arg=scenario,
        scenario_name=base_scenario.name,
        axes=axes,
        base_overrides=tuple(overrides),
        duration_s=duration_s,
        seed_per_point=seed_per_point,
        points=tuple(points),
    )


# --------------------------------------------------------------------------- one point


@dataclass(frozen=True)
class PointTask:
    """What a worker needs to run one point (picklable)."""

    scenario: Scenario
    point_id: str
    work_dir: Path  # scratch telemetry folder, removed after the row is computed
    keep_dir: Path | None = None  # with --keep-runs: a full run folder kept here


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten(f"{prefix}_{k}", v, out)
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _flatten(f"{prefix}_{i}", v, out)
    elif value is None:
        out[prefix] = math.nan
    elif isinstance(value, bool | int | float | str):
        out[prefix] = value


def _float(value: Any) -> float:
    return float(value) if is_number(value) else math.nan


def steady_force_error(steady: Mapping[str, Any]) -> float:
    """``|f_en - f_op| / |f_op|`` (Euclidean norms, dimensionless); NaN if f_op is 0 or absent."""
    f_en, f_op = steady.get("f_en"), steady.get("f_op")
    if not isinstance(f_en, Sequence) or not isinstance(f_op, Sequence) or len(f_en) != len(f_op):
        return math.nan
    en, op = [_float(x) for x in f_en], [_float(x) for x in f_op]
    norm_op = math.sqrt(sum(x * x for x in op))
    if not norm_op > 0:  # also NaN
        return math.nan
    return math.sqrt(sum((a - b) ** 2 for a, b in zip(en, op, strict=True))) / norm_op


def summary_metrics(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The CSV row's result fields from a run's summary (everything but grid, wall, id)."""
    track = summary.get("tracking") or {}
    from zenoh_teleop.common.bilateral.theory_report import theory_columns

    row: dict[str, Any] = {
        "stable": bool(summary.get("stable", False)),
        "verdict": str(summary.get("verdict", "") or ""),
        "instability": str(summary.get("instability", "") or ""),
        "verdict_reason": str(summary.get("verdict_reason", "") or ""),
        "verdict_needed_s": _float(summary.get("verdict_needed_s")),
        **theory_columns(summary.get("theory") or {}),
        "duration_s": _float(summary.get("duration_s")),
        "tracking_rmse_m": _float(track.get("rmse_m")),
        "tracking_rmse_z_m": _float(track.get("rmse_z_m")),
        "steady_force_error": steady_force_error(summary.get("steady") or {}),
        "seed": summary.get("seed"),
    }
    energy = summary.get("energy")
    if isinstance(energy, Mapping):
        _flatten("energy", energy, row)
    arm = summary.get("arm")
    if isinstance(arm, Mapping):  # the press task's figures (zenoh_teleop.common.app.press_run)
        _flatten("arm", {k: v for k, v in arm.items() if k.startswith("press_")}, row)
    return row


def run_point(task: PointTask) -> dict[str, Any]:
    """Run one point in simulated time (in this process) and return its metrics and wall_s."""
    from zenoh_teleop.common.app.roles import build_role
    from zenoh_teleop.common.app.run_simtime import summarize_lockstep
    from zenoh_teleop.common.record.run_folder import prepare_run_dir, telemetry_dir, write_summary
    from zenoh_teleop.common.runtime.lockstep import run_lockstep

    started = time.perf_counter()
    from zenoh_teleop.common.app.press_run import is_press, run_press_point

    if is_press(task.scenario):
        return run_press_point(task.scenario, task.keep_dir or task.work_dir, started)
    if task.keep_dir is not None:
        prepare_run_dir(task.keep_dir, task.scenario)
        result = run_lockstep(task.scenario, telemetry_dir(task.keep_dir), build_role)
        summary = summarize_lockstep(task.scenario, result)
        write_summary(task.keep_dir, summary)
    else:
        shutil.rmtree(task.work_dir, ignore_errors=True)
        task.work_dir.mkdir(parents=True)
        try:
            result = run_lockstep(task.scenario, task.work_dir, build_role)
            summary = summarize_lockstep(task.scenario, result)
        finally:
            shutil.rmtree(task.work_dir, ignore_errors=True)
    metrics = summary_metrics(summary)
    metrics["wall_s"] = time.perf_counter() - started
    return metrics


def _init_worker(parent_pid: int) -> None:
    """Worker set-up: quit quietly on Ctrl-C, and quit when the sweep process dies.

    Ctrl-C reaches the whole process group; without this every worker would print a
    traceback. A parent killed with SIGKILL cannot stop its pool, and idle workers would
    wait on their queue for ever: a watcher thread ends them once they are orphaned.
    """
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # ignored: the sweep ignores it too
        signal.signal(signal.SIGINT, lambda *_: os._exit(130))

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(_PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="sweep-parent-watch", daemon=True).start()


# --------------------------------------------------------------------------- sweep.csv


def _cell(value: Any) -> str:
    if value is None:
        return ""
    return format_value(value)


def parse_cell(column: str, text: str) -> Any:
    """A CSV cell back to a value: ``stable`` bool, ``seed`` int, numbers float, else text."""
    if column in ("instability", "point_id", "verdict", "verdict_reason", "theory_verdict"):
        return text
    if column == "stable":
        return {"true": True, "false": False}.get(text)
    if text == "":
        return None
    if column == "seed":
        with contextlib.suppress(ValueError):
            return int(text)
        return None
    try:
        return float(text)
    except ValueError:
        return text


class ResultsFile:
    """``sweep.csv``: the rows done so far; appends one row at a time, flushed and synced.

    Loading repairs what a kill can leave: a last line without its newline is cut off, and
    rows that do not have every column (or a valid ``point_id``) are dropped.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.header: list[str] = []
        self.rows: list[dict[str, str]] = []
        self._load()

    @property
    def done_ids(self) -> set[str]:
        return {r["point_id"] for r in self.rows}

    def _load(self) -> None:
        if not self.path.exists():
            return
        with open(self.path, newline="") as f:
            text = f.read()
        complete = text[: text.rfind("\n") + 1]
        reader = csv.DictReader(complete.splitlines(keepends=True))
        header = list(reader.fieldnames or [])
        rows: list[dict[str, str]] = []
        ids: set[str] = set()
        dropped = False
        for row in reader:
            pid = row.get("point_id") or ""
            if None in row or None in row.values() or not _ID_RE.match(pid) or pid in ids:
                dropped = True
                continue
            ids.add(pid)
            rows.append(dict(row))
        self.header, self.rows = header, rows
        if complete != text or dropped:
            self._rewrite()

    def _rewrite(self) -> None:
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, self.header, lineterminator="\n")
            writer.writeheader()
            writer.writerows(self.rows)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(self.path)

    def append(self, row: Mapping[str, str]) -> None:
        """Add a row (all values already text); new columns rewrite the file with them."""
        new = [c for c in row if c not in self.header]
        if new:
            self.header = _merge_header(self.header, new)
            self.rows.append({c: row.get(c, "") for c in self.header})
            for r in self.rows:
                for c in self.header:
                    r.setdefault(c, "")
            self._rewrite()
            return
        full = {c: row.get(c, "") for c in self.header}
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, self.header, lineterminator="\n").writerow(full)
            f.flush()
            os.fsync(f.fileno())
        self.rows.append(full)


def _merge_header(header: Sequence[str], new: Sequence[str]) -> list[str]:
    """``header`` plus ``new`` columns, with ``wall_s`` and ``point_id`` kept last."""
    tail = [c for c in TAIL_COLUMNS if c in header or c in new]
    body = [c for c in header if c not in TAIL_COLUMNS]
    body += [c for c in new if c not in TAIL_COLUMNS and c not in body]
    return body + tail


def row_columns(keys: Sequence[str], metrics: Mapping[str, Any]) -> list[str]:
    """Column order of a row: grid keys, fixed metrics, extra (energy) fields, wall_s, id."""
    extra = [k for k in metrics if k not in METRIC_COLUMNS and k not in TAIL_COLUMNS]
    return [*keys, *METRIC_COLUMNS, *extra, *TAIL_COLUMNS]


# --------------------------------------------------------------------------- running


@dataclass
class SweepReport:
    """What a sweep run did; :meth:`to_json` is ``sweep.json``."""

    plan: SweepPlan
    out: Path
    workers: int
    command: str
    started: str
    finished: str = ""
    status: str = "running"  # complete | failed | interrupted
    computed: int = 0  # points run by this invocation
    skipped: int = 0  # points already in sweep.csv
    failed: list[dict[str, Any]] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)  # typed, in grid order
    rows_not_in_grid: int = 0
    wall_s: float = 0.0
    sim_s_computed: float = 0.0
    executor: dict[str, Any] = field(default_factory=lambda: {"kind": "local"})
    ran_on: dict[str, Any] = field(default_factory=dict)  # point_id -> where it ran

    @property
    def sim_s_per_wall_s(self) -> float:
        """Simulated seconds computed by this invocation per second of its wall time."""
        return self.sim_s_computed / self.wall_s if self.wall_s > 0 else math.nan

    def to_json(self) -> dict[str, Any]:
        plan = self.plan
        return {
            "sweep_version": 1,
            "scenario": plan.scenario_name,
            "scenario_arg": plan.scenario_arg,
            "grid": [{"key": a.key, "values": list(a.values)} for a in plan.axes],
            "overrides": list(plan.base_overrides),
            "duration_s": plan.duration_s,
            "seed_per_point": plan.seed_per_point,
            "command": self.command,
            "argv": list(sys.argv),
            "started": self.started,
            "finished": self.finished,
            "status": self.status,
            "workers": self.workers,
            "points": len(plan.points),
            "computed": self.computed,
            "skipped": self.skipped,
            "failed": self.failed,
            "wall_s": self.wall_s,
            "sim_s_computed": self.sim_s_computed,
            "sim_s_per_wall_s": self.sim_s_per_wall_s,
            "rows_not_in_grid": self.rows_not_in_grid,
            "executor": self.executor,
            "rows": [{**r, RAN_ON: self.ran_on.get(r["point_id"])} for r in self.rows],
        }


def default_workers() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def default_sweep_dir(plan: SweepPlan, root: Path = Path("runs")) -> Path:
    """``runs/sweep-<scenario>-<sweep id>``: the same command finds the same folder again."""
    return root / f"sweep-{plan.scenario_name}-{plan.sweep_id}"


def _utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


@contextlib.contextmanager
def _folder_lock(out: Path) -> Iterator[None]:
    """Exclusive lock on the sweep folder (the OS drops it if the process dies)."""
    with open(out / "sweep.lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepError(f"{out}: another sweep is running in this folder") from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _typed_rows(plan: SweepPlan, results: ResultsFile) -> tuple[list[dict[str, Any]], int]:
    by_id = {r["point_id"]: r for r in results.rows}
    rows = []
    for point in plan.points:
        raw = by_id.get(point.point_id)
        if raw is None:
            continue
        row: dict[str, Any] = {"index": point.index, **dict(point.values)}
        for column, text in raw.items():
            if column not in row:
                row[column] = parse_cell(column, text)
        rows.append(row)
    return rows, len(by_id) - len(rows)


def _load_ran_on(path: Path) -> dict[str, Any]:
    """point_id -> where it ran, from ``ran_on.jsonl`` (appended per row; {} if absent).

    Lines a kill cut short are skipped; a later line for a point wins.
    """
    found: dict[str, Any] = {}
    with contextlib.suppress(OSError):
        for line in path.read_text().splitlines():
            with contextlib.suppress(ValueError, TypeError, KeyError):
                entry = json.loads(line)
                found[str(entry["point_id"])] = entry[RAN_ON]
    return found


def _append_ran_on(path: Path, pid: str, where: Any) -> None:
    with open(path, "a") as f:
        f.write(json.dumps({"point_id": pid, RAN_ON: where}) + "\n")


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    from zenoh_teleop.common.record.json_file import write_json

    write_json(path, data)


def _status(interrupted: bool, report: SweepReport, n_pending: int) -> str:
    if interrupted or report.computed + len(report.failed) < n_pending:
        return "interrupted"
    return "failed" if report.failed else "complete"


def _show_progress(
    bar: Any, report: SweepReport, executor: cf.Executor | None, n_pending: int, unstable: int
) -> None:
    """Redraw ``bar`` (if any): points done/total, running, left, unstable, failed."""
    if bar is None:
        return
    finished = report.computed + len(report.failed)
    left = n_pending - finished
    slots = executor.slots() if isinstance(executor, PointExecutor) else report.workers
    status = (
        f"{report.skipped + report.computed}/{len(report.plan.points)} points, "
        f"{min(slots, left)} running, {left} left, {unstable} unstable, "
        f"{len(report.failed)} failed"
    )
    bar.update(finished, n_pending, status)


def run_sweep(
    plan: SweepPlan,
    out: Path,
    workers: int | None = None,
    keep_runs: bool = False,
    show_progress: bool = True,
    command: str = "",
    runner: Callable[[PointTask], dict[str, Any]] = run_point,
    executor: cf.Executor | None = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    stream: TextIO | None = None,
) -> SweepReport:
    """Run the points of ``plan`` not yet in ``out/sweep.csv``; write ``out/sweep.json``.

    ``runner`` runs one point (default: :func:`run_point` in a spawned worker process);
    ``executor`` replaces the process pool (tests pass a thread pool and a fake runner; a
    :class:`PointExecutor` runs points on a cluster and says where each ran).
    ``on_row`` sees each typed row as it is written. A ``KeyboardInterrupt`` (also one
    raised by ``on_row``) stops the sweep: queued points are cancelled, ``sweep.json`` is
    written with status ``interrupted``, and the exception propagates.
    """
    from zenoh_teleop.common.record.progress import ProgressBar

    out.mkdir(parents=True, exist_ok=True)
    n_workers = workers if workers is not None else default_workers()
    if n_workers < 1:
        raise SweepError(f"--workers {n_workers}: must be at least 1")
    with _folder_lock(out):
        results = ResultsFile(out / "sweep.csv")
        work_root = out / ".work"
        shutil.rmtree(work_root, ignore_errors=True)  # scratch of a killed sweep
        done = results.done_ids
        pending = [p for p in plan.points if p.point_id not in done]
        report = SweepReport(
            plan,
            out,
            min(n_workers, max(1, len(pending))),
            command,
            _utc_now(),
            skipped=len(plan.points) - len(pending),
            ran_on=_load_ran_on(out / "ran_on.jsonl"),
        )
        if isinstance(executor, PointExecutor):
            report.executor = executor.describe()
        here = {"worker": "local", "host": socket.gethostname()}
        started = time.perf_counter()
        bar = ProgressBar(f"sweep {plan.scenario_name}", stream) if show_progress else None
        unstable = sum(1 for r in results.rows if r.get("verdict") == "unstable")
        own_pool = executor is None and bool(pending)
        if own_pool:
            executor = cf.ProcessPoolExecutor(
                max_workers=report.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(os.getpid(),),
            )
        futures: dict[cf.Future[dict[str, Any]], SweepPoint] = {}
        interrupted = False
        try:
            for point in pending:
                keep = out / "runs" / point.point_id if keep_runs else None
                task = PointTask(point.scenario, point.point_id, work_root / point.point_id, keep)
                assert executor is not None
                futures[executor.submit(runner, task)] = point
            for future in cf.as_completed(futures):
                point = futures[future]
                try:
                    metrics = future.result()
                except Exception as exc:  # a crashed point must not stop the others
                    failure = {"point_id": point.point_id, "values": dict(point.values)}
                    where = getattr(exc, RAN_ON, None)
                    report.failed.append({**failure, "error": repr(exc), RAN_ON: where})
                    _show_progress(bar, report, executor, len(pending), unstable)
                    continue
                report.ran_on[point.point_id] = metrics.pop(RAN_ON, here)
                _append_ran_on(out / "ran_on.jsonl", point.point_id, report.ran_on[point.point_id])
                row = {"index": point.index, **dict(point.values), **metrics}
                row["point_id"] = point.point_id
                results.append({c: _cell(row.get(c)) for c in row_columns(plan.keys, metrics)})
                report.computed += 1
                reached = _float(metrics.get("duration_s"))
                report.sim_s_computed += reached if math.isfinite(reached) else 0.0
                unstable += 1 if metrics.get("verdict") == "unstable" else 0
                _show_progress(bar, report, executor, len(pending), unstable)
                if on_row is not None:
                    on_row(row)
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            for f in futures:
                f.cancel()
            if own_pool and executor is not None:
                executor.shutdown(wait=not interrupted, cancel_futures=True)
            if bar is not None:
                bar.close()
            report.wall_s = time.perf_counter() - started
            report.finished = _utc_now()
            report.status = _status(interrupted, report, len(pending))
            report.rows, report.rows_not_in_grid = _typed_rows(plan, results)
            _write_json(out / "sweep.json", report.to_json())
            shutil.rmtree(work_root, ignore_errors=True)
    return report


# --------------------------------------------------------------------------- CLI and bench


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a positive integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a positive integer")
    return value


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``teleop sweep`` (the subcommand's parser)."""
    parser.add_argument("scenario", help="shipped scenario name or path to a TOML file")
    parser.add_argument(
        "--grid",
        action="append",
        required=True,
        metavar="SECTION.KEY=VALUES",
        help="one grid axis: a:b:step (closed range), v1,v2,... (TOML values or bare words) or "
        "[...] (one TOML value); several --grid make the Cartesian product; one key each",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config key for every point (TOML value)",
    )
    parser.add_argument("--duration", type=float, default=None, help="simulated s per point")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="sweep folder (default runs/sweep-<scenario>-<hash of the grid>); "
        "rerunning the same command resumes there",
    )
    parser.add_argument(
        "--workers", type=_positive_int, default=None, help="worker processes (default: all cores)"
    )
    parser.add_argument(
        "--seed-per-point",
        action="store_true",
        help="give each point its own run.seed (derived from the grid values)",
    )
    parser.add_argument(
        "--keep-runs", action="store_true", help="keep each point's run folder in DIR/runs/<id>"
    )
    parser.add_argument(
        "--until-decided",
        type=float,
        default=None,
        metavar="CAP_S",
        help="rerun undetermined points longer (doubling, or as long as their verdict says it "
        "needs) until decided or CAP_S simulated seconds",
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the stability maps")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    from zenoh_teleop.common.app.sweep_dask import add_cluster_arguments

    add_cluster_arguments(parser)


def _command_line(args: argparse.Namespace, out: Path) -> str:
    parts = ["teleop", "sweep", args.scenario]
    for g in args.grid:
        parts += ["--grid", g]
    for o in args.overrides:
        parts += ["--set", o]
    if args.duration is not None:
        parts += ["--duration", repr(args.duration)]
    parts += ["--out", str(out)]
    if args.workers is not None:
        parts += ["--workers", str(args.workers)]
    if getattr(args, "until_decided", None) is not None:
        parts += ["--until-decided", repr(args.until_decided)]
    for flag in ("seed_per_point", "keep_runs", "no_plots", "quiet"):
        if getattr(args, flag, False):
            parts.append("--" + flag.replace("_", "-"))
    from zenoh_teleop.common.app.sweep_dask import command_args

    return shlex.join(parts + command_args(args))


def _run_here_or_on_cluster(
    args: argparse.Namespace, plan: SweepPlan, out: Path, command: str, remote: bool
) -> SweepReport:
    """The local pool, or (``remote``) the Dask executor ``--scheduler``/``--cluster`` ask for."""
    kw: dict[str, Any] = {"show_progress": not args.quiet, "command": command}
    from zenoh_teleop.common.app.sweep_dask import cluster_executor

    if not remote:
        return run_sweep(plan, out, workers=args.workers, keep_runs=args.keep_runs, **kw)
    with cluster_executor(args) as executor:
        return run_sweep(plan, out, workers=max(1, executor.slots()), executor=executor, **kw)


def run_sweep_command(args: argparse.Namespace) -> int:
    """``teleop sweep``: 0 when every point has a row, 1 if some failed (rerun to retry).

    Raises :class:`ConfigError` for a bad grid or config (before any point runs) and lets
    ``KeyboardInterrupt`` through after writing ``sweep.json``.
    """
    from zenoh_teleop.common.app.sweep_dask import check_cluster_options

    remote = check_cluster_options(args)  # before any work, like a bad grid
    if args.job_script:
        from zenoh_teleop.common.app.sweep_jobqueue import job_script

        print(job_script(args), end="")
        return ExitCode.OK
    plan = build_plan(args.scenario, args.grid, args.overrides, args.duration, args.seed_per_point)
    out = args.out if args.out is not None else default_sweep_dir(plan)
    print(f"sweep folder: {out} ({len(plan.points)} points)", flush=True)

    from zenoh_teleop.common.app.press_run import is_press, plot_press_sweep

    press = bool(plan.points) and is_press(plan.points[0].scenario)
    if press:  # the press plot overlays the kept runs' force curves
        args = argparse.Namespace(**{**vars(args), "keep_runs": True})

    def run(p: SweepPlan) -> SweepReport:
        return _run_here_or_on_cluster(args, p, out, _command_line(args, out), remote)

    report = run(plan)
    if args.until_decided is not None:
        from zenoh_teleop.common.app.sweep_decide import until_decided

        report = until_decided(plan, report, args.until_decided, run)
        _write_json(out / "sweep.json", report.to_json())
    if not args.no_plots and report.rows and press:
        print(plot_press_sweep(report.rows, out))
    elif not args.no_plots and report.rows:
        from zenoh_teleop.common.record.run_caption import run_caption
        from zenoh_teleop.common.record.sweep_plots import plot_stability_maps

        base = load_scenario(plan.scenario_arg, list(plan.base_overrides), plan.duration_s)
        caption = f"base {run_caption(base, out)}"
        for path in plot_stability_maps(
            report.rows, plan.axes, out / "plots", plan.scenario_name, caption
        ):
            print(path)
    counts = {v: sum(1 for r in report.rows if r.get("verdict") == v) for v in _VERDICTS}
    print(
        f"{len(plan.points)} points: {counts['stable']} stable, {counts['unstable']} unstable, "
        f"{counts['undetermined']} undetermined, {len(report.failed)} failed "
        f"({report.computed} run now, {report.skipped} already done)"
    )
    for failure in report.failed:
        print(f"failed: {failure['values']}: {failure['error']}", file=sys.stderr)
    return ExitCode.UNSTABLE if report.failed else ExitCode.OK


def bench_sweep(
    grid: Sequence[str] = BENCH_GRID,
    scenario: str = "paper-contact",
    duration_s: float = 30.0,
    workers: int = 2,
    overrides: Sequence[str] = (),
) -> dict[str, Any]:
    """Time a whole sweep (pool start-up included) in a scratch folder.

    Returns ``points``, ``wall_s``, ``workers``, ``sim_s`` (simulated seconds reached, summed
    over points) and ``sim_s_per_wall_s``.
    """
    import tempfile

    plan = build_plan(scenario, grid, overrides, duration_s)
    with tempfile.TemporaryDirectory(prefix="teleop-bench-sweep-") as tmp:
        started = time.perf_counter()
        report = run_sweep(plan, Path(tmp), workers=workers, show_progress=False)
        wall = time.perf_counter() - started
    sim_s = sum(_float(r.get("duration_s")) for r in report.rows)
    return {
        "scenario": plan.scenario_name,
        "grid": list(grid),
        "duration_s": duration_s,
        "points": len(plan.points),
        "failed": len(report.failed),
        "workers": report.workers,
        "wall_s": wall,
        "sim_s": sim_s,
        "sim_s_per_wall_s": sim_s / wall if wall > 0 else math.nan,
    }
