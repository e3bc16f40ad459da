"""``teleop sweep --until-decided CAP_S``: rerun the undetermined points of a sweep for longer.

After a sweep, each point whose verdict is ``undetermined`` (:mod:`common.record.verdict`) and
whose
duration is below the cap is run again with duration ``min(CAP_S, max(2 · duration,
needed_s))`` (``needed_s`` rounded up to 10 s: what its verdict said would decide), until every
point is decided or at the cap. A longer run is a new configuration, so it has its own
``point_id`` and row in ``sweep.csv`` (a rerun of the command resumes there too); the report's
rows then show, per grid point, its longest run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from zenoh_teleop.common.app.sweep import SweepError, SweepPlan, SweepPoint, SweepReport, point_id

MAX_CAP_S = 86400.0


def extended_point(point: SweepPoint, duration_s: float) -> SweepPoint:
    """The same grid point run for ``duration_s`` simulated seconds (a new point id)."""
    scenario = replace(point.scenario, run=replace(point.scenario.run, duration_s=duration_s))
    return SweepPoint(point.index, point.values, scenario, point_id(scenario))


def next_duration(current_s: float, needed_s: Any, cap_s: float) -> float:
    """Twice the current duration, or what the verdict said it needs if more; at most the cap."""
    target = 2.0 * current_s
    if isinstance(needed_s, int | float) and math.isfinite(needed_s):
        target = max(target, 10.0 * math.ceil(needed_s / 10.0))
    return min(cap_s, target)


def until_decided(
    plan: SweepPlan,
    report: SweepReport,
    cap_s: float,
    run: Callable[[SweepPlan], SweepReport],
) -> SweepReport:
    """Extend undetermined points (module docstring); ``run`` runs a plan into the same folder.

    Returns ``report`` with its rows replaced by each point's longest run and the counters
    of the extra rounds added.
    """
    if not (math.isfinite(cap_s) and 0.0 < cap_s <= MAX_CAP_S):
        raise SweepError(f"--until-decided {cap_s!r}: must be a duration in (0, {MAX_CAP_S:g}] s")
    rows = {int(r["index"]): r for r in report.rows}
    points = {p.index: p for p in plan.points}
    while True:
        todo = []
        for index, row in sorted(rows.items()):
            current = points[index].scenario.run.duration_s
            if row.get("verdict") == "undetermined" and current < cap_s - 1e-9:
                duration = next_duration(current, row.get("verdict_needed_s"), cap_s)
                todo.append(extended_point(points[index], duration))
        if not todo:
            break
        extra = run(replace(plan, points=tuple(todo)))
        report.computed += extra.computed
        report.skipped += extra.skipped
        report.failed.extend(extra.failed)
        report.sim_s_computed += extra.sim_s_computed
        report.wall_s += extra.wall_s
        for point in todo:
            points[point.index] = point
        for row in extra.rows:
            rows[int(row["index"])] = row
        if extra.failed:
            break
    report.rows = [rows[i] for i in sorted(rows)]
    return report
