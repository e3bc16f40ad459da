"""``teleop sweep --cluster slurm|pbs|sge|...``: Dask workers started as batch jobs.

dask-jobqueue submits ``--jobs`` jobs to the queue system; each job runs ``--cores`` Dask
worker processes of one thread (one point at a time each: PyBullet holds the GIL while it
steps), sharing ``--memory`` (e.g. ``8GB``) for at most ``--walltime`` (``HH:MM:SS``). The
scheduler runs in the sweep's own process, so the compute nodes must reach this host, and
they run the same Python (``sys.executable``) on a shared file system.
``--job-script`` prints the script a job would run and exits without submitting anything.
"""

from __future__ import annotations

import argparse
import re
from typing import Any

from zenoh_teleop.common.app.sweep import SweepError

#: ``--cluster`` names -> (dask-jobqueue class, its keyword for ``--account``). HTCondor is
#: left out: its jobs take no walltime or queue.
QUEUE_SYSTEMS: dict[str, tuple[str, str]] = {
    "slurm": ("SLURMCluster", "account"),
    "pbs": ("PBSCluster", "account"),
    "moab": ("MoabCluster", "account"),
    "sge": ("SGECluster", "project"),
    "lsf": ("LSFCluster", "project"),
    "oar": ("OARCluster", "project"),
}
DEFAULTS: dict[str, Any] = {"jobs": 1, "cores": 1, "memory": "4GB", "walltime": "01:00:00"}
_WALLTIME_RE = re.compile(r"^(\d+-)?\d+(:[0-5]\d){0,2}$")
_MEMORY_RE = re.compile(r"^\d+(\.\d+)?\s*([kKmMgGtT]i?)?[bB]?$")
_OPTIONS = ("jobs", "cores", "memory", "walltime", "queue", "account")


def add_jobqueue_arguments(parser: argparse.ArgumentParser) -> None:
    """``--cluster`` and the job options (defaults applied by :func:`job_options`)."""
    group = parser.add_argument_group("batch-queue cluster (dask-jobqueue)")
    group.add_argument(
        "--cluster", choices=sorted(QUEUE_SYSTEMS), default=None, help="start workers as jobs"
    )
    group.add_argument("--jobs", type=int, default=None, help="jobs to submit (default 1)")
    group.add_argument("--cores", type=int, default=None, help="cores (= workers) per job (1)")
    group.add_argument("--memory", default=None, help="memory per job, e.g. 8GB (4GB)")
    group.add_argument("--walltime", default=None, help="per job, [D-]HH:MM:SS (01:00:00)")
    group.add_argument("--queue", default=None, help="queue / partition")
    group.add_argument("--account", default=None, help="account (Slurm, PBS) or project to charge")
    group.add_argument(
        "--job-script", action="store_true", help="print the job script and exit (no submit)"
    )


def job_options(args: argparse.Namespace) -> dict[str, Any]:
    """The validated job options of ``args`` with defaults; :class:`SweepError` names a bad one.

    >>> ns = argparse.Namespace(cluster="slurm", jobs=2, cores=None, memory=None,
    ...     walltime="00:30:00", queue=None, account=None, job_script=False)
    >>> job_options(ns)["cores"], job_options(ns)["walltime"]
    (1, '00:30:00')
    """
    given = {k: getattr(args, k) for k in _OPTIONS if getattr(args, k, None) is not None}
    if args.cluster is None:
        extra = [k for k in given] + (["job-script"] if args.job_script else [])
        if extra:
            raise SweepError(f"--{extra[0].replace('_', '-')}: only with --cluster")
        return {}
    opts = {**DEFAULTS, **given}
    for key in ("jobs", "cores"):
        if not 1 <= opts[key] <= 10_000:
            raise SweepError(f"--{key} {opts[key]}: must be an integer in 1..10000")
    if not _MEMORY_RE.match(str(opts["memory"])):
        raise SweepError(f"--memory {opts['memory']!r}: expected a size such as 8GB or 500MiB")
    if not _WALLTIME_RE.match(str(opts["walltime"])):
        raise SweepError(f"--walltime {opts['walltime']!r}: expected [D-]HH:MM:SS, e.g. 02:00:00")
    return opts


def command_args(args: argparse.Namespace) -> list[str]:
    """The job options of ``args`` as command-line words (for sweep.json ``command``)."""
    if args.cluster is None:
        return []
    words = ["--cluster", args.cluster]
    for key, value in job_options(args).items():
        words += [f"--{key}", str(value)]
    return words


def make_cluster(args: argparse.Namespace, **extra: Any) -> Any:
    """A dask-jobqueue cluster object for ``args`` (starts its scheduler; submits nothing).

    Each job runs ``cores`` one-thread worker processes. Raises :class:`SweepError` if
    dask-jobqueue is missing. ``extra``: more keyword arguments of the cluster class.
    """
    try:
        import dask_jobqueue
    except ImportError as exc:
        raise SweepError(
            f"--cluster needs dask-jobqueue: pip install 'zenoh-teleop[cluster]' ({exc})"
        ) from None
    opts = job_options(args)
    cls_name, account_key = QUEUE_SYSTEMS[args.cluster]
    cls = getattr(dask_jobqueue, cls_name)
    kwargs: dict[str, Any] = {
        "cores": opts["cores"],
        "processes": opts["cores"],
        "memory": opts["memory"],
        "walltime": opts["walltime"],
        "name": "teleop-sweep",
    }
    if "queue" in opts:
        kwargs["queue"] = opts["queue"]
    if "account" in opts:
        kwargs[account_key] = opts["account"]
    return cls(**kwargs, **extra)


def job_script(args: argparse.Namespace) -> str:
    """The script one job of ``args`` would run (its scheduler is started and closed)."""
    cluster = make_cluster(args, scheduler_options={"dashboard_address": "127.0.0.1:0"})
    try:
        return str(cluster.job_script())
    finally:
        cluster.close()
