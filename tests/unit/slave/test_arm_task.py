"""The arm's per-tick benchmark (``teleop bench --arm``): what it reports, on a short run."""

from __future__ import annotations

import math

import pytest

from zenoh_teleop.slave.arm_task import ArmTaskError, bench_arm_tick


def test_bench_reports_the_tick_costs_and_the_overrun_fraction() -> None:
    stats = bench_arm_tick(0.4, warmup_ticks=50)
    for key in ("controller_step_us", "world_step_us", "tick_us"):
        assert stats[key]["n"] == 350
        assert 0.0 < stats[key]["median"] <= stats[key]["p99"] <= stats[key]["max"]
    assert stats["tick_us"]["median"] >= stats["controller_step_us"]["median"]
    # 26 Hz frames at 0, 38.5, ... 384.6 ms: 11, of which 9 after the warm-up
    assert stats["frames"] == 11 == math.ceil(26.0 * 0.4)
    assert stats["ekf_update_us"]["n"] == stats["ekf_tick_us"]["n"] == 9
    assert stats["prepare_tick_us"]["n"] == 9
    assert 0.0 <= stats["over_1000us_fraction"] <= 1.0
    assert 0 <= stats["contact_frames"] <= stats["frames"]


def test_bench_rejects_a_bad_duration() -> None:
    with pytest.raises(ArmTaskError, match="seconds"):
        bench_arm_tick(0.0)
