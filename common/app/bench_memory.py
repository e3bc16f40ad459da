"""``teleop bench --memory``: resident memory of every process of a ``teleop run`` over time.

Starts ``teleop run paper-experiment --duration SECONDS`` (real time, distributed) in a temp
folder, samples ``VmRSS`` of the launcher's children (master, slave, link) from ``/proc``
every :data:`SAMPLE_S`, and fits a least-squares line to each process's samples after
:data:`WARMUP_FRAC` of the run (imports, first allocations, reservoirs filling). Linux only.
Units: MB, KB per wall second (``node_s``/``wall_s`` says how fast the run's loops went).
"""

from __future__ import annotations

import json
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from zenoh_teleop.common.app.launcher import teleop_command

SAMPLE_S = 2.0
WARMUP_FRAC = 0.2
ROLES = ("master", "slave", "link")


def role_of(argv: list[bytes]) -> str | None:
    """The command of a ``python [flags] -m zenoh_teleop.common.app.cli <command> ...`` argv
    (as :func:`teleop_command` starts children), else None."""
    module = b"zenoh_teleop.common.app.cli"
    for i in range(1, len(argv) - 2):
        if argv[i] == b"-m" and argv[i + 1] == module:
            return argv[i + 2].decode(errors="replace")
    return None


def _children(pid: int) -> dict[str, int]:
    """role -> pid of the launcher's children (see :func:`role_of`)."""
    out: dict[str, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) != pid:
                continue
            argv = (stat.parent / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        role = role_of(argv)
        if role is not None:
            out[role] = int(stat.parent.name)
    return out


def _rss_kb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1])
    except OSError:
        return None
    return None


def bench_memory(seconds: float = 300.0) -> dict[str, Any]:
    """RSS at start and end and its slope per process of a ``seconds``-long run."""
    samples: dict[str, list[tuple[float, float]]] = {r: [] for r in ROLES}
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [*teleop_command(), "run", "paper-experiment", "--duration", str(seconds)]
        cmd += ["--quiet", "--no-plots", "--out", str(Path(tmp) / "run")]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        started = time.monotonic()
        while proc.poll() is None:
            now = time.monotonic() - started
            for role, pid in _children(proc.pid).items():
                rss = _rss_kb(pid)
                if role in samples and rss is not None:
                    samples[role].append((now, rss))
            time.sleep(SAMPLE_S)  # the sampling period
        wall_s = time.monotonic() - started
        stderr = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        summary = Path(tmp) / "run" / "summary.json"
        node_s = json.loads(summary.read_text()).get("duration_s") if summary.exists() else None
    report: dict[str, Any] = {
        "seconds": seconds,
        "exit_code": proc.returncode,
        "wall_s": round(wall_s, 1),
        "node_s": node_s,  # < wall_s on a loaded machine: the loops ran slower than real time
    }
    if proc.returncode not in (0, 5):  # 5: finished, verdict undetermined
        report["stderr"] = stderr[-500:]
    for role, rows in samples.items():
        report[role] = _fit(rows)
    return report


def _fit(rows: list[tuple[float, float]]) -> dict[str, float]:
    if len(rows) < 4:
        return {"samples": len(rows)}
    t = np.array([r[0] for r in rows])
    rss = np.array([r[1] for r in rows])
    keep = t >= t[0] + WARMUP_FRAC * (t[-1] - t[0])
    slope, _ = np.polyfit(t[keep], rss[keep], 1)
    return {
        "samples": len(rows),
        "rss_start_mb": round(float(rss[keep][0]) / 1024, 1),
        "rss_end_mb": round(float(rss[-1]) / 1024, 1),
        "slope_kb_per_s": round(float(slope), 2),
    }
