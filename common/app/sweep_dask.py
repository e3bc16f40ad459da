"""Cluster sweeps: the points of ``teleop sweep`` run in Dask workers instead of local processes.

``--scheduler ADDRESS`` submits them to a running Dask scheduler; ``--cluster slurm|...``
(``common/app/sweep_jobqueue.py``) starts one and its workers as batch jobs. Each point runs
:func:`common.app.sweep.run_point` on a worker, with the same resolved configuration and seed as in
a local sweep, hence the same row; the row comes back to the client, which alone writes the
sweep folder (a worker computes in a scratch folder of its own and removes it). A worker that
dies mid-point: the scheduler runs the point again on another worker (up to Dask's
``distributed.scheduler.allowed-failures`` times). A point that raises is a failed point, and
the sweep goes on.

Workers must compute what the client would: :func:`environment` (package version, a digest of
its sources, Python and the numerical libraries) is compared with every worker on connect
(a mismatch refuses the sweep) and on the worker before each point (a worker that joined later
fails its points). ``distributed`` is the optional extra ``cluster``, imported only here and
only when a cluster is asked for.

Start workers with one thread each (``dask worker ADDRESS --nthreads 1 --nworkers N``): a point
holds the GIL while PyBullet steps, so threads of one process would take turns.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import hashlib
import importlib.metadata
import importlib.util
import itertools
import math
import os
import platform
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from zenoh_teleop.common.app import sweep_jobqueue
from zenoh_teleop.common.app.sweep import (
    RAN_ON,
    PointExecutor,
    PointTask,
    SweepError,
    build_plan,
    run_sweep,
)

T = TypeVar("T")
CONNECT_TIMEOUT_S = 10.0
#: The project's packages, whose sources :func:`code_digest` hashes.
PACKAGES: tuple[str, ...] = tuple(
    f"zenoh_teleop.{p}" for p in ("common", "master", "slave", "netem")
)
#: Distributions whose versions must match (the first differing one is named).
LIBRARIES: tuple[str, ...] = ("zenoh-teleop", "numpy", "scipy", "pybullet", "msgpack")
_ADDRESS_RE = re.compile(r"^(?:(?:tcp|tls|ucx|ws|wss)://)?[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")
#: ``teleop bench --sweep --scheduler``: 2 x 4 points of 30 s.
BENCH_GRID: tuple[str, ...] = ("control.damping_m=2,5", "link.m2s_delay_s=0:0.3:0.1")


class ClusterError(SweepError):
    """No scheduler, a missing extra, conflicting options, or a worker with other versions."""


class WorkerMismatch(RuntimeError):
    """A worker's :func:`environment` differs from the client's (raised on the worker)."""


# --------------------------------------------------------------------------- arguments


def add_cluster_arguments(parser: argparse.ArgumentParser) -> None:
    """``--scheduler`` and the dask-jobqueue options of ``teleop sweep``."""
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the points on a Dask scheduler's workers, e.g. tcp://10.0.0.5:8786 "
        "(needs the 'cluster' extra)",
    )
    sweep_jobqueue.add_jobqueue_arguments(parser)


def check_cluster_options(args: argparse.Namespace) -> bool:
    """True if ``args`` ask for a cluster (then Dask must be installed); :class:`ClusterError`
    on a conflicting or bad option or a missing extra."""
    sweep_jobqueue.job_options(args)  # rejects job options without --cluster
    remote = args.scheduler is not None or args.cluster is not None
    if args.scheduler is not None and args.cluster is not None:
        raise ClusterError("--scheduler and --cluster: give one (--cluster starts its own)")
    if args.scheduler is not None:
        check_address(args.scheduler)
    if remote and args.workers is not None:
        raise ClusterError("--workers: only for the local pool (a cluster has its own workers)")
    if remote and args.keep_runs:
        raise ClusterError("--keep-runs: only for the local pool (workers keep no run folders)")
    if remote:
        _import_distributed()
    return remote


def check_address(address: str) -> str:
    """``address`` if it looks like a scheduler address, else :class:`ClusterError`."""
    if not _ADDRESS_RE.match(address):
        raise ClusterError(
            f"--scheduler {address!r}: expected an address such as tcp://10.0.0.5:8786"
        )
    return address


def command_args(args: argparse.Namespace) -> list[str]:
    """The cluster options of ``args`` as command-line words (for sweep.json ``command``)."""
    words = ["--scheduler", args.scheduler] if args.scheduler is not None else []
    return words + sweep_jobqueue.command_args(args)


# --------------------------------------------------------------------------- environment


def code_digest(packages: Sequence[str] = PACKAGES) -> str:
    """16 hex digits of SHA-256 over the packages' ``.py`` and ``.toml`` files (path, content)."""
    digest = hashlib.sha256()
    for name in packages:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            digest.update(f"{name}:missing\0".encode())
            continue
        root = Path(next(iter(spec.submodule_search_locations)))
        files = (p for p in root.rglob("*") if p.suffix in (".py", ".toml") and p.is_file())
        for path in sorted(p for p in files if "__pycache__" not in p.parts):
            digest.update(f"{name}/{path.relative_to(root).as_posix()}\0".encode())
            digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


@functools.cache
def _loaded_code_digest() -> str:
    """:func:`code_digest` once per process: the sources as this process first saw them (a
    long-lived worker keeps running the code it imported even if the files change later)."""
    return code_digest()


def environment() -> dict[str, str]:
    """What a point's result depends on besides its configuration: versions and code digest."""
    env: dict[str, str] = {}
    for name in LIBRARIES:
        try:
            env[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            env[name] = "not installed"
    env["code"] = _loaded_code_digest()
    env["python"] = platform.python_version()
    return env


def mismatch(expected: Mapping[str, str], found: Mapping[str, str]) -> str | None:
    """The first entry of ``expected`` that ``found`` differs in, as text; None if all agree.

    >>> mismatch({"numpy": "2.1.0"}, {"numpy": "1.26.4"})
    'numpy 1.26.4 there, 2.1.0 here'
    """
    for key, want in expected.items():
        got = found.get(key, "not reported")
        if got != want:
            return f"{key} {got} there, {want} here"
    return None


# --------------------------------------------------------------------------- on the worker


def run_on_worker(
    expected: Mapping[str, str], runner: Callable[[PointTask], dict[str, Any]], task: PointTask
) -> dict[str, Any]:
    """Run one point on this Dask worker: check the environment, compute in a local scratch
    folder, and return the runner's metrics with :data:`RAN_ON` (worker address, name, host,
    pid, ``started``/``finished`` Unix times in s); a raised exception carries :data:`RAN_ON`
    as an attribute."""
    from distributed import get_worker

    worker = get_worker()
    where: dict[str, Any] = {"worker": worker.address, "name": str(worker.name)}
    where |= {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time()}
    bad = mismatch(expected, environment())
    scratch = Path(tempfile.mkdtemp(prefix="teleop-point-", dir=worker.local_directory))
    try:
        if bad is not None:
            raise WorkerMismatch(f"worker {worker.address}: {bad}")
        local = dataclasses.replace(task, work_dir=scratch / task.point_id, keep_dir=None)
        metrics = runner(local)
    except Exception as exc:
        with contextlib.suppress(AttributeError):
            setattr(exc, RAN_ON, where)
        raise
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        where["finished"] = time.time()
    return {**metrics, RAN_ON: where}


# --------------------------------------------------------------------------- on the client


class DaskPointExecutor(PointExecutor):
    """Submits points to a Dask client's workers (optionally only ``workers``), one task each.

    Tasks are impure (a fresh key per submission) and not retried when they raise; the
    futures are ``concurrent.futures`` futures, so :func:`common.app.sweep.run_sweep` waits on
    them as on the local pool's. ``info`` goes into ``sweep.json`` ``executor``.
    """

    def __init__(
        self,
        client: Any,
        expected: Mapping[str, str],
        info: Mapping[str, Any],
        workers: Sequence[str] | None = None,
    ) -> None:
        self._client = client
        self._expected = dict(expected)
        self._info = dict(info)
        self._workers = list(workers) if workers is not None else None
        kw: dict[str, Any] = {"pure": False}
        if self._workers is not None:
            kw |= {"workers": self._workers, "allow_other_workers": False}
        self._inner = client.get_executor(**kw)

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Any:
        """``fn(*args)`` as :func:`run_on_worker` ``(expected, fn, *args)`` on a worker."""
        return self._inner.submit(run_on_worker, self._expected, fn, *args, **kwargs)

    def slots(self) -> int:
        threads = self._client.nthreads()
        return sum(n for a, n in threads.items() if self._workers is None or a in self._workers)

    def describe(self) -> dict[str, Any]:
        return {**self._info, "environment": self._expected}

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._inner.shutdown(wait=wait and not cancel_futures)


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise ClusterError(
            f"cluster sweeps need Dask: pip install 'zenoh-teleop[cluster]' ({exc})"
        ) from None
    return distributed


def connect(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address``; :class:`ClusterError` if none
    answers within ``timeout_s`` (s)."""
    distributed = _import_distributed()
    try:
        return distributed.Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ClusterError(f"--scheduler {address}: no Dask scheduler answered ({first})") from None


def check_workers(client: Any, expected: Mapping[str, str]) -> dict[str, dict[str, Any]]:
    """Each connected worker's name, host and threads; :class:`ClusterError` on the first one
    whose :func:`environment` differs from ``expected`` or that cannot run it."""
    found = client.run(environment, on_error="return")
    info = client.scheduler_info().get("workers", {})
    workers: dict[str, dict[str, Any]] = {}
    for address in sorted(found):
        env = found[address]
        if isinstance(env, BaseException):
            raise ClusterError(
                f"worker {address} cannot run zenoh-teleop ({type(env).__name__}: {env}); "
                "install zenoh-teleop[cluster] there"
            )
        bad = mismatch(expected, env)
        if bad is not None:
            raise ClusterError(f"worker {address}: {bad}; every worker needs the same versions")
        meta = info.get(address, {})
        workers[address] = {k: meta.get(k) for k in ("name", "host", "nthreads")}
    return workers


@contextlib.contextmanager
def cluster_executor(args: argparse.Namespace) -> Iterator[DaskPointExecutor]:
    """The executor ``args`` ask for (``--scheduler`` or ``--cluster``), closed afterwards."""
    _import_distributed()
    expected = environment()
    cluster = None
    if args.cluster is not None:
        cluster = sweep_jobqueue.make_cluster(args)
        cluster.scale(jobs=sweep_jobqueue.job_options(args)["jobs"])
        client = connect(cluster.scheduler_address)
        info = {"kind": "dask-jobqueue", "system": args.cluster}
        info |= {"scheduler": cluster.scheduler_address, **sweep_jobqueue.job_options(args)}
    else:
        client = connect(args.scheduler)
        info = {"kind": "dask", "scheduler": args.scheduler}
    try:
        info["workers"] = check_workers(client, expected)
        yield DaskPointExecutor(client, expected, info)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- bench


def worker_gap_s(ran_on: Sequence[Mapping[str, Any]]) -> float:
    """Mean time (s) from one point's end to the next one's start on the same worker: what
    scheduling and transfer add per point, without the last round's imbalance. NaN if no
    worker ran two points.

    >>> worker_gap_s([{"worker": "a", "started": 0.0, "finished": 10.0},
    ...               {"worker": "a", "started": 10.5, "finished": 20.0}])
    0.5
    """
    by_worker: dict[str, list[tuple[float, float]]] = {}
    for r in ran_on:
        by_worker.setdefault(str(r["worker"]), []).append((r["started"], r["finished"]))
    spans = [sorted(s) for s in by_worker.values()]
    gaps = [b[0] - a[1] for s in spans for a, b in itertools.pairwise(s)]
    return sum(gaps) / len(gaps) if gaps else math.nan


def _timed(plan: Any, workers: int, executor: PointExecutor | None, tmp: Path) -> dict[str, float]:
    out = Path(tempfile.mkdtemp(dir=tmp))
    started = time.perf_counter()
    report = run_sweep(plan, out, workers=workers, show_progress=False, executor=executor)
    wall = time.perf_counter() - started
    compute = sum(float(r.get("wall_s") or 0.0) for r in report.rows)
    n = len(plan.points)
    stamped = [w for w in report.ran_on.values() if "started" in w]
    return {
        "gap_between_points_s": worker_gap_s(stamped) if stamped else math.nan,
        "wall_s": wall,
        "points_per_min": 60.0 * len(report.rows) / wall,
        "failed": float(len(report.failed)),
        "point_wall_s_mean": compute / max(1, len(report.rows)),
        # slot time per point not spent inside run_point: start-up, transfer, scheduling
        "idle_per_point_s": (workers * wall - compute) / n,
    }


def _warm(*_: Any) -> bool:
    """Import what a point needs, so the first timed point on a worker is not an import."""
    import zenoh_teleop.common.app.roles
    import zenoh_teleop.common.runtime.lockstep

    return bool(zenoh_teleop.common.app.roles and zenoh_teleop.common.runtime.lockstep)


def bench_cluster_sweep(
    address: str,
    grid: Sequence[str] = BENCH_GRID,
    scenario: str = "paper-contact",
    duration_s: float = 30.0,
) -> dict[str, Any]:
    """Points per minute on the scheduler's first 1 and 2 workers and on a local pool of as
    many processes, in the same run (local pool start-up included, as in ``teleop sweep``;
    Dask workers are long-lived and warmed first).

    ``idle_per_point_s``: slot time per point not spent in the point (workers x wall - sum of
    the points' wall_s, over points: start-up, transfer, scheduling, the last round's tail);
    ``overhead_vs_local_s``: Dask's minus the local pool's; ``dask_overhead_frac``: Dask's
    over the mean point's wall time (the issue's target: < 5 % for 30 s points).
    ``gap_between_points_s`` (Dask only: workers stamp each point): mean time from one point's
    end to the next one's start on a worker; ``dask_gap_frac``: over the mean point.
    """
    plan = build_plan(scenario, grid, (), duration_s)
    client = connect(check_address(address))
    try:
        expected = environment()
        info = {"kind": "dask", "scheduler": address, "workers": check_workers(client, expected)}
        addresses = sorted(info["workers"])
        client.run(_warm)
        result: dict[str, Any] = {"scheduler": address, "scenario": scenario, "grid": list(grid)}
        result |= {
            "duration_s": duration_s,
            "points": len(plan.points),
            "workers_available": len(addresses),
        }
        with tempfile.TemporaryDirectory(prefix="teleop-bench-cluster-") as tmp:
            for n in (1, 2)[: len(addresses)]:
                local = _timed(plan, n, None, Path(tmp))
                executor = DaskPointExecutor(client, expected, info, addresses[:n])
                dask = _timed(plan, n, executor, Path(tmp))
                point = dask["point_wall_s_mean"]
                result[f"workers_{n}"] = {
                    "local": local,
                    "dask": dask,
                    "overhead_vs_local_s": dask["idle_per_point_s"] - local["idle_per_point_s"],
                    "dask_overhead_frac": dask["idle_per_point_s"] / point
                    if point > 0
                    else math.nan,
                    "dask_gap_frac": dask["gap_between_points_s"] / point
                    if point > 0
                    else math.nan,
                }
        return result
    finally:
        client.close()
