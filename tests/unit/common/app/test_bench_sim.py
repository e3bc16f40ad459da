"""``teleop bench --sim``: interleaved repeats of the full sim and the physics-only floor."""

from __future__ import annotations

import pytest

from zenoh_teleop.common.app import bench


def test_the_sim_bench_reports_the_median_ratio_of_interleaved_repeats(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    order: list[str] = []
    floors = iter([10.0, 40.0, 20.0])
    sims = iter([2.0, 4.0, 5.0])

    def floor(seconds: float) -> dict[str, float]:
        order.append("floor")
        x = next(floors)
        return {"speed_x_realtime": x, "cpu_speed_x_realtime": x}

    def sim(seconds: float) -> dict[str, object]:
        order.append("sim")
        x = next(sims)
        return {"speed_x_realtime": x, "cpu_speed_x_realtime": x, "sim_time_s": seconds,
                "tick_times": [1e-4]}  # fmt: skip

    monkeypatch.setattr(bench, "bench_physics_only", floor)
    monkeypatch.setattr(bench, "_sim_run", sim)
    monkeypatch.setattr(bench, "tick_stages", lambda scenario: {})
    out = bench.bench_sim(1.0, repeats=3)
    assert order == ["floor", "sim"] * 3  # each run beside its own floor
    # per-repeat ratios 0.2, 0.1, 0.25: the median, not the ratio of the medians (4 / 20)
    assert out["ratio_to_physics_only"] == pytest.approx(0.2)
    assert out["speed_x_realtime"] == 4.0 and out["physics_only_speed_x_realtime"] == 20.0


def test_a_short_real_sim_bench_is_slower_than_its_physics_alone() -> None:
    out = bench.bench_sim(0.4, repeats=1)
    assert 0.0 < out["ratio_to_physics_only"] < 1.0
    assert out["speed_x_realtime"] > 0.0 and out["tick_pair"]["median_us"] > 0.0
    stages = out["tick_stages"]["master"]
    assert {"observer", "coupling", "supervisor_limits", "encode", "decode", "physics"} <= set(
        stages
    )
