"""The per-stage tick breakdown of ``teleop bench --sim`` / ``--arm`` (common/app/bench_tick.py)."""

from __future__ import annotations

import itertools

import pytest

from zenoh_teleop.common.app.bench_tick import TickStages, _derived, tick_stages
from zenoh_teleop.common.config import load_scenario

STAGES = {"observer", "coupling", "supervisor_limits", "encode", "decode", "physics"}
STAGES |= {"telemetry", "other", "total"}


class _Part:
    def work(self, x: int) -> int:
        return 2 * x


def test_a_wrapped_method_adds_its_time_to_its_stage() -> None:
    ticks = itertools.count()
    stages = TickStages(clock=lambda: float(next(ticks)))  # every clock read advances 1 s
    part = _Part()
    stages.wrap(part, "work", "coupling")
    assert part.work(3) == 6 and part.work(4) == 8
    assert stages._current == {"coupling": 2.0}
    stages.wrap(part, "missing", "decode")  # a part a node kind lacks is skipped
    assert not hasattr(part, "missing")


def test_nested_stages_are_taken_apart_and_the_rest_is_other() -> None:
    tick = {"tick": 10.0, "deliver": 2.0, "decode": 1.0, "coupling_receive": 0.5}
    tick |= {"control": 3.0, "coupling_law": 2.0, "physics": 4.0, "encode": 1.0}
    out = _derived(tick)
    assert out["coupling"] == 2.5 and out["supervisor_limits"] == 1.0
    assert out["total"] == 12.0
    assert out["other"] == pytest.approx(12.0 - (1.0 + 2.5 + 1.0 + 4.0 + 1.0))
    assert "control" not in out and "tick" not in out


@pytest.mark.timeout(120)
def test_a_short_paper_contact_run_has_every_stage() -> None:
    report = tick_stages(load_scenario("paper-contact", duration_s=0.5))
    for role in ("master", "slave"):
        assert set(report[role]) >= STAGES
        stages = report[role]
        assert stages["total"]["median_us"] > stages["physics"]["median_us"] > 0.0
        assert stages["observer"]["median_us"] > 0.0 and stages["encode"]["median_us"] > 0.0
        assert stages["total"]["p99_us"] >= stages["total"]["median_us"]
