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

Row units: ``duration_s`` (simulated s reached; shorter when the run went unstable),
``tracking_rmse_m``/``tracking_rmse_z_m`` (m), ``steady_force_error`` (dimensionless,
``|f_en - f_op| / |f_op|`` with Euclidean norms of the steady-state means, NaN for
``f_op = 0``), ``wall_s`` (s of wall time in the worker), ``energy_*`` (whatever the summary
holds under ``energy``, flattened).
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
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from common.config import (
    ConfigError,
    Scenario,
    apply_overrides,
    build_scenario,
    load_scenario_data,
    parse_override,
)

MAX_AXIS_VALUES = 10_000
MAX_POINTS = 100_000
POINT_ID_VERSION = 1  # bump when the id's recipe changes (old sweep.csv rows then rerun)
_ID_RE = re.compile(r"^[0-9a-f]{16}$")
_RANGE_TOL = 1e-9  # in steps: 0:1.5:0.1 includes 1.5 although 15 * 0.1 != 1.5 in floats
_PARENT_POLL_S = 0.5
_EXIT_OK, _EXIT_FAILED = 0, 1

#: CSV columns after the grid keys; ``energy_*`` columns go before ``wall_s``.
METRIC_COLUMNS: tuple[str, ...] = (
    "stable",
    "instability",
    "duration_s",
    "tracking_rmse_m",
    "tracking_rmse_z_m",
    "steady_force_error",
    "seed",
)
TAIL_COLUMNS: tuple[str, ...] = ("wall_s", "point_id")  # point_id last: a cut line lacks it

#: The bench's default grid: 4 x 10 points like the issue's "4 laws x 10 delays" target, on
#: keys that exist today (the delay-robust ``control.law`` is not in the config yet).
BENCH_GRID: tuple[str, ...] = ("control.damping_m=0,2,5,10", "link.m2s_delay_s=0:0.9:0.1")


class SweepError(ConfigError):
    """A bad ``--grid``, a conflicting option, or a sweep folder that is in use."""


# --------------------------------------------------------------------------- grid parsing


@dataclass(frozen=True)
class GridAxis:
    """One ``--grid``: a config key ``section.key`` and the values it takes, in order."""

    key: str
    values: tuple[Any, ...]

    def __post_init__(self) -> None:
        if not self.values:
            raise SweepError(f"--grid {self.key}: has no values")
        if len(self.values) > MAX_AXIS_VALUES:
            raise SweepError(
                f"--grid {self.key}: {len(self.values)} values; at most {MAX_AXIS_VALUES}"
            )
        for i, v in enumerate(self.values):
            if v in self.values[:i]:
                raise SweepError(f"--grid {self.key}: value {format_value(v)} appears twice")

    @property
    def numeric(self) -> bool:
        """True if every value is a number (not a bool): the axis can be a plot axis."""
        return all(_is_number(v) for v in self.values)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _toml_value(text: str) -> Any:
    return tomllib.loads(f"v = {text}")["v"]


def _number(text: str) -> int | float | None:
    """A TOML number (or a Python float literal such as ``.5``), else None."""
    try:
        value = _toml_value(text)
    except tomllib.TOMLDecodeError:
        try:
            return float(text)
        except ValueError:
            return None
    return value if _is_number(value) else None


def _range_values(key: str, parts: Sequence[str]) -> tuple[Any, ...]:
    a, b, step = (_number(p) for p in parts)
    assert a is not None and b is not None and step is not None
    where = f"--grid {key}={':'.join(parts)}"
    if step == 0 or not all(math.isfinite(x) for x in (a, b, step)):
        raise SweepError(f"{where}: start, stop and step must be finite numbers, step != 0")
    span = (b - a) / step
    if span < -_RANGE_TOL:
        raise SweepError(f"{where}: step {step} never reaches {b} from {a}")
    n = math.floor(span + _RANGE_TOL) + 1
    if n > MAX_AXIS_VALUES:
        raise SweepError(f"{where}: {n} values; at most {MAX_AXIS_VALUES}")
    if all(isinstance(x, int) for x in (a, b, step)):
        return tuple(int(a + i * step) for i in range(n))
    return tuple(float(f"{a + i * step:.12g}") for i in range(n))


def _list_values(key: str, rhs: str) -> tuple[Any, ...]:
    try:
        return tuple(_toml_value(f"[{rhs}]"))
    except tomllib.TOMLDecodeError:
        pass
    if any(c in rhs for c in "[]{}"):  # a bare-word split would cut arrays apart
        raise SweepError(f"--grid {key}={rhs}: not a valid TOML value list")
    values = []
    for item in rhs.split(","):
        word = item.strip()
        if not word:
            raise SweepError(f"--grid {key}={rhs}: empty value in the list")
        try:
            values.append(_toml_value(word))
        except tomllib.TOMLDecodeError:
            values.append(word)  # a bare word is a string, as in --set
    return tuple(values)


def parse_grid(text: str) -> GridAxis:
    """Parse one ``--grid`` argument (syntax in the module docstring).

    >>> parse_grid("link.m2s_delay_s=0:0.3:0.1").values
    (0.0, 0.1, 0.2, 0.3)
    >>> parse_grid("control.attitude=bilateral,coordination").values
    ('bilateral', 'coordination')
    """
    if "=" not in text:
        raise SweepError(f"--grid {text!r}: expected section.key=values")
    lhs, rhs = (s.strip() for s in text.split("=", 1))
    parts = lhs.split(".")
    if len(parts) != 2 or not all(p.strip() for p in parts):
        raise SweepError(f"--grid {text!r}: the key must be section.key (one key per --grid)")
    if not rhs:
        raise SweepError(f"--grid {text!r}: no values after '='")
    pieces = rhs.split(":")
    if len(pieces) > 1 and all(_number(p.strip()) is not None for p in pieces):
        if len(pieces) != 3:
            raise SweepError(f"--grid {text!r}: a range is start:stop:step")
        return GridAxis(lhs, _range_values(lhs, [p.strip() for p in pieces]))
    return GridAxis(lhs, _list_values(lhs, rhs))


def format_value(value: Any) -> str:
    """A grid value as text: bare strings as they are, everything else as a TOML literal."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_literal(v) for v in value) + "]"
    return str(value)


def _toml_literal(value: Any) -> str:
    return json.dumps(value) if isinstance(value, str) else format_value(value)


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
        return tuple(f"{k}={_toml_literal(v)}" for k, v in self.values)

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
    return float(value) if _is_number(value) else math.nan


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
    row: dict[str, Any] = {
        "stable": bool(summary.get("stable", False)),
        "instability": str(summary.get("instability", "") or ""),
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
    if isinstance(arm, Mapping):  # the press task's figures (common.press_run)
        _flatten("arm", {k: v for k, v in arm.items() if k.startswith("press_")}, row)
    return row


def run_point(task: PointTask) -> dict[str, Any]:
    """Run one point in simulated time (in this process) and return its metrics and wall_s."""
    from common.app import build_role
    from common.run_folder import prepare_run_dir, telemetry_dir, write_summary
    from common.run_simtime import summarize_lockstep
    from common.runtime.lockstep import run_lockstep

    started = time.perf_counter()
    from common.press_run import is_press, run_press_point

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
    if column in ("instability", "point_id"):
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
            "rows": self.rows,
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


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    from common.summary import to_json_ready

    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(to_json_ready(dict(data)), indent=2) + "\n")
    tmp.replace(path)


def _status(interrupted: bool, report: SweepReport, n_pending: int) -> str:
    if interrupted or report.computed + len(report.failed) < n_pending:
        return "interrupted"
    return "failed" if report.failed else "complete"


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
    ``executor`` replaces the process pool (tests pass a thread pool and a fake runner).
    ``on_row`` sees each typed row as it is written. A ``KeyboardInterrupt`` (also one
    raised by ``on_row``) stops the sweep: queued points are cancelled, ``sweep.json`` is
    written with status ``interrupted``, and the exception propagates.
    """
    from common.progress import ProgressBar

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
        )
        started = time.perf_counter()
        bar = ProgressBar(f"sweep {plan.scenario_name}", stream) if show_progress else None
        unstable = sum(1 for r in results.rows if r.get("stable") == "false")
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
                    report.failed.append({**failure, "error": repr(exc)})
                    continue
                row = {"index": point.index, **dict(point.values), **metrics}
                row["point_id"] = point.point_id
                results.append({c: _cell(row.get(c)) for c in row_columns(plan.keys, metrics)})
                report.computed += 1
                reached = _float(metrics.get("duration_s"))
                report.sim_s_computed += reached if math.isfinite(reached) else 0.0
                unstable += 0 if metrics.get("stable") else 1
                if bar is not None:
                    bar.update(
                        report.computed + len(report.failed),
                        len(pending),
                        f"{report.skipped + report.computed}/{len(plan.points)} points, "
                        f"{unstable} unstable, {len(report.failed)} failed",
                    )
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
    parser.add_argument("--no-plots", action="store_true", help="skip the stability maps")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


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
    for flag in ("seed_per_point", "keep_runs", "no_plots", "quiet"):
        if getattr(args, flag, False):
            parts.append("--" + flag.replace("_", "-"))
    return shlex.join(parts)


def run_sweep_command(args: argparse.Namespace) -> int:
    """``teleop sweep``: 0 when every point has a row, 1 if some failed (rerun to retry).

    Raises :class:`ConfigError` for a bad grid or config (before any point runs) and lets
    ``KeyboardInterrupt`` through after writing ``sweep.json``.
    """
    plan = build_plan(args.scenario, args.grid, args.overrides, args.duration, args.seed_per_point)
    out = args.out if args.out is not None else default_sweep_dir(plan)
    print(f"sweep folder: {out} ({len(plan.points)} points)", flush=True)
    from common.press_run import is_press

    press = bool(plan.points) and is_press(plan.points[0].scenario)
    report = run_sweep(
        plan,
        out,
        workers=args.workers,
        keep_runs=args.keep_runs or press,  # the press plot overlays the kept runs' curves
        show_progress=not args.quiet,
        command=_command_line(args, out),
    )
    if not args.no_plots and report.rows and plan.points:
        from common.press_run import is_press, plot_press_sweep

        if is_press(plan.points[0].scenario):
            print(plot_press_sweep(report.rows, out))
    if not args.no_plots and report.rows:
        from common.sweep_plots import plot_stability_maps

        for path in plot_stability_maps(report.rows, plan.axes, out / "plots", plan.scenario_name):
            print(path)
    stable = sum(1 for r in report.rows if r.get("stable"))
    print(
        f"{len(plan.points)} points: {stable} stable, {len(report.rows) - stable} unstable, "
        f"{len(report.failed)} failed ({report.computed} run now, {report.skipped} already done)"
    )
    for failure in report.failed:
        print(f"failed: {failure['values']}: {failure['error']}", file=sys.stderr)
    return _EXIT_FAILED if report.failed else _EXIT_OK


def bench_sweep(
    grid: Sequence[str] = BENCH_GRID,
    scenario: str = "paper-contact",
    duration_s: float = 30.0,
    workers: int = 2,
    overrides: Sequence[str] = (),
) -> dict[str, Any]:
    """Time a whole sweep (pool start-up included) in a scratch folder.

    Returns ``points``, ``wall_s``, ``workers``, ``sim_s`` (simulated seconds reached, summed
    over points) and ``sim_s_per_wall_s``. The issue's target: a 4 x 10 sweep of 30 s
    points in under 120 s on 2 cores.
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
