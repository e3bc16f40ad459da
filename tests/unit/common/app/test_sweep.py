"""Tests of common.app.sweep (grid parsing, point ids, resume, CSV rows) and
common.record.sweep_plots.

Sweeps here run in a thread pool with a fake point runner, so resuming and interrupting are
exact and fast; real worker processes are exercised in tests/integration/test_sweep_cli.py.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import fcntl
import json
import math
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.app.sweep import (
    METRIC_COLUMNS,
    GridAxis,
    PointTask,
    SweepError,
    SweepPlan,
    SweepReport,
    add_sweep_arguments,
    build_plan,
    parse_grid,
    point_id,
    run_point,
    run_sweep,
    run_sweep_command,
    steady_force_error,
    summary_metrics,
)
from zenoh_teleop.common.config import ConfigError, load_scenario
from zenoh_teleop.common.record.sweep_plots import (
    map_layout,
    plot_stability_map,
    plot_stability_maps,
)

SCENARIO = "paper-contact"
GRID = ("control.attitude=bilateral,coordination", "link.m2s_delay_s=0:0.4:0.2")
UNSTABLE_ABOVE_S = 0.3  # the fake runner calls delays above this unstable
DECIDED_FROM_S = 4.0  # ... and stable points shorter than this undetermined


class FakeRunner:
    """Stands in for :func:`run_point`: metrics from the point's config; records each call."""

    def __init__(
        self,
        fail_delay_s: float | None = None,
        energy_from_s: float | None = None,
        decided_from_s: float = DECIDED_FROM_S,
    ):
        self.decided_from_s = decided_from_s
        self.calls: list[str] = []
        self._lock = threading.Lock()
        self.fail_delay_s = fail_delay_s
        self.energy_from_s = energy_from_s

    def __call__(self, task: PointTask) -> dict[str, Any]:
        with self._lock:
            self.calls.append(task.point_id)
        delay = task.scenario.link.m2s_delay_s
        if delay == self.fail_delay_s:
            raise RuntimeError("simulated crash")
        stable = delay < UNSTABLE_ABOVE_S
        decided = task.scenario.run.duration_s >= self.decided_from_s
        verdict = ("stable" if decided else "undetermined") if stable else "unstable"
        metrics: dict[str, Any] = {
            "stable": verdict == "stable",
            "verdict": verdict,
            "instability": "" if stable else "master: speed 21 m/s exceeds 20 m/s at t=0.9 s",
            "verdict_reason": f"fake {verdict}",
            "verdict_needed_s": math.nan,
            "theory_verdict": "stable" if stable else "unstable",
            "theory_growth_per_s": delay - UNSTABLE_ABOVE_S,
            "theory_critical_damping": 1.0,
            "duration_s": task.scenario.run.duration_s if stable else 0.9,
            "tracking_rmse_m": 0.1 + delay,
            "tracking_rmse_z_m": delay,
            "steady_force_error": 0.01,
            "seed": task.scenario.run.seed,
        }
        if self.energy_from_s is not None and delay >= self.energy_from_s:
            metrics["energy_injected_j"] = 2.0 * delay
        metrics["wall_s"] = 0.001
        return metrics


def sweep(
    tmp_path: Path, runner: FakeRunner, grid: tuple[str, ...] = GRID, **kw: Any
) -> dict[str, Any]:
    """Run a 2 s-point sweep in ``tmp_path/out`` with one worker thread; return sweep.json."""
    plan = build_plan(SCENARIO, grid, duration_s=2.0)
    with cf.ThreadPoolExecutor(max_workers=1) as pool:
        run_sweep(plan, tmp_path / "out", show_progress=False, runner=runner, executor=pool, **kw)
    return read_json(tmp_path / "out")


def read_json(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((out / "sweep.json").read_text())
    return data


def read_csv(out: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(out / "sweep.csv", newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


# --------------------------------------------------------------------------- grid parsing


def test_range_is_closed_and_free_of_float_noise() -> None:
    values = parse_grid("link.m2s_delay_s=0:1.5:0.1").values
    assert len(values) == 16
    assert values[0] == 0.0 and values[-1] == 1.5
    assert values[3] == 0.3  # not 0.30000000000000004
    assert all(isinstance(v, float) for v in values)


def test_range_stops_before_a_stop_between_steps() -> None:
    assert parse_grid("link.m2s_delay_s=0:0.95:0.1").values[-1] == 0.9
    assert len(parse_grid("link.m2s_delay_s=0:0.95:0.1").values) == 10


def test_integer_range_gives_integers_and_descending_ranges_work() -> None:
    seeds = parse_grid("run.seed=0:4:2").values
    assert seeds == (0, 2, 4) and all(type(s) is int for s in seeds)
    assert parse_grid("link.m2s_delay_s=1:0:-0.5").values == (1.0, 0.5, 0.0)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("control.attitude=bilateral,coordination", ("bilateral", "coordination")),
        ("control.attitude=bilateral", ("bilateral",)),
        ("link.m2s_delay_s=0.1, 0.25,1", (0.1, 0.25, 1)),
        ("control.damping_m=[1, 2, 3]", ([1, 2, 3],)),
        ("control.damping_m=[1, 2, 3],[4, 5, 6]", ([1, 2, 3], [4, 5, 6])),
        ('control.attitude="bilateral",coordination', ("bilateral", "coordination")),
        ("observer.velocity=measured,recovered", ("measured", "recovered")),
    ],
)
def test_value_lists(text: str, expected: tuple[Any, ...]) -> None:
    axis = parse_grid(text)
    assert axis.key == text.split("=")[0]
    assert axis.values == expected


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("link.m2s_delay_s", "expected section.key=values"),
        ("link=1,2", "must be section.key"),
        ("link.m2s.delay=1", "must be section.key"),
        ("link.m2s_delay_s=", "no values"),
        ("link.m2s_delay_s=0:1", "a range is start:stop:step"),
        ("link.m2s_delay_s=0:1:0", "step != 0"),
        ("link.m2s_delay_s=0:1:-0.1", "never reaches"),
        ("link.m2s_delay_s=0:1e9:1", "at most"),
        ("link.m2s_delay_s=1,,2", "empty value"),
        ("control.damping_m=[1, 2", "not a valid TOML value list"),
        ("link.m2s_delay_s=0.1,0.1", "appears twice"),
    ],
)
def test_bad_grids_name_the_problem(text: str, message: str) -> None:
    with pytest.raises(SweepError, match=message):
        parse_grid(text)
    assert issubclass(SweepError, ConfigError)  # the CLI prints it as a config error


def test_numeric_axes() -> None:
    assert parse_grid("link.m2s_delay_s=0:1:0.5").numeric
    assert parse_grid("run.seed=1,2").numeric
    assert not parse_grid("control.attitude=bilateral,coordination").numeric
    assert not GridAxis("a.b", (True, False)).numeric


# --------------------------------------------------------------------------- the plan


def test_plan_is_the_cartesian_product_first_grid_outermost() -> None:
    plan = build_plan(SCENARIO, GRID, duration_s=2.0)
    assert [dict(p.values) for p in plan.points] == [
        {"control.attitude": a, "link.m2s_delay_s": d}
        for a in ("bilateral", "coordination")
        for d in (0.0, 0.2, 0.4)
    ]
    assert [p.index for p in plan.points] == list(range(6))
    for p in plan.points:
        assert p.scenario.control.attitude == dict(p.values)["control.attitude"]
        assert p.scenario.link.m2s_delay_s == dict(p.values)["link.m2s_delay_s"]
        assert p.scenario.run.duration_s == 2.0


def test_point_overrides_reproduce_the_point() -> None:
    plan = build_plan(
        SCENARIO,
        ("control.damping_m=[1, 2, 3],0.5", *GRID),
        overrides=["link.s2m_delay_s=0.88"],
        duration_s=2.0,
    )
    for p in plan.points:
        again = load_scenario(SCENARIO, ["link.s2m_delay_s=0.88", *p.overrides], 2.0)
        assert point_id(again) == p.point_id


@pytest.mark.parametrize(
    ("grid", "message"),
    [
        (("link.bogus=1,2",), r"link\.bogus: unknown key.*grid point 1/2"),
        (("link.m2s_delay_s=0,100",), r"must be a finite number in \[0\.0, 60\.0\].*point 2/2"),
        (("control.attitude=bilateral,sideways",), r"must be one of.*sideways"),
        (("nosuch.key=1",), "unknown section"),
    ],
)
def test_every_point_is_validated_up_front(grid: tuple[str, ...], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        build_plan(SCENARIO, grid)


def test_plan_rejects_conflicting_options() -> None:
    with pytest.raises(SweepError, match="given twice"):
        build_plan(SCENARIO, ("link.m2s_delay_s=0,1", "link.m2s_delay_s=2"))
    with pytest.raises(SweepError, match="both --set and --grid"):
        build_plan(SCENARIO, ("link.m2s_delay_s=0,1",), overrides=["link.m2s_delay_s=0.5"])
    with pytest.raises(SweepError, match=r"run\.seed is a grid key"):
        build_plan(SCENARIO, ("run.seed=1,2",), seed_per_point=True)
    with pytest.raises(SweepError, match="resolve to the same configuration"):
        build_plan(SCENARIO, ("control.damping_m=0,[0, 0, 0]",))
    with pytest.raises(SweepError, match="at least one --grid"):
        build_plan(SCENARIO, ())


def test_point_ids_are_stable_and_distinct() -> None:
    a = build_plan(SCENARIO, GRID, duration_s=2.0)
    b = build_plan(SCENARIO, GRID, duration_s=2.0)
    ids = [p.point_id for p in a.points]
    assert ids == [p.point_id for p in b.points]
    assert len(set(ids)) == len(ids)
    assert all(len(i) == 16 and int(i, 16) >= 0 for i in ids)
    assert a.sweep_id == b.sweep_id


def test_point_ids_follow_duration_overrides_and_scenario_content(tmp_path: Path) -> None:
    def ids(scenario: str, overrides: tuple[str, ...] = (), duration: float = 2.0) -> list[str]:
        plan = build_plan(scenario, GRID, overrides, duration)
        return [p.point_id for p in plan.points]

    base = ids(SCENARIO)
    assert set(ids(SCENARIO, duration=3.0)).isdisjoint(base)
    assert set(ids(SCENARIO, ("operator.f_op=[0, 0, 5]",))).isdisjoint(base)
    path = tmp_path / "mine.toml"
    path.write_text('name = "mine"\n[environment]\nK_sp = 10.0\n')
    first = ids(str(path))
    assert ids(str(path)) == first
    path.write_text('name = "mine"\n[environment]\nK_sp = 20.0\n')
    assert set(ids(str(path))).isdisjoint(first)


def test_extending_a_grid_keeps_the_ids_and_seeds_of_old_points() -> None:
    small = build_plan(SCENARIO, ("link.m2s_delay_s=0.1,0.2",), seed_per_point=True)
    big = build_plan(SCENARIO, ("link.m2s_delay_s=0.3,0.2,0.1",), seed_per_point=True)
    by_value = {dict(p.values)["link.m2s_delay_s"]: p for p in big.points}
    for p in small.points:
        twin = by_value[dict(p.values)["link.m2s_delay_s"]]
        assert twin.point_id == p.point_id
        assert twin.scenario.run.seed == p.scenario.run.seed
    seeds = [p.scenario.run.seed for p in big.points]
    assert len(set(seeds)) == len(seeds)
    plain = build_plan(SCENARIO, ("link.m2s_delay_s=0.1,0.2",))
    assert {p.scenario.run.seed for p in plain.points} == {0}


# --------------------------------------------------------------------------- rows


def test_steady_force_error() -> None:
    assert steady_force_error({"f_en": [3.0, 0.0, 4.0], "f_op": [0.0, 0.0, 10.0]}) == (
        pytest.approx(math.hypot(3.0, 6.0) / 10.0)
    )
    assert math.isnan(steady_force_error({"f_en": [1.0, 0.0, 0.0], "f_op": [0.0, 0.0, 0.0]}))
    assert math.isnan(steady_force_error({"f_en": [1.0, 0.0, 0.0], "f_op": [None, 0.0, 0.0]}))
    assert math.isnan(steady_force_error({}))


def test_summary_metrics_reads_the_summary_and_flattens_energy() -> None:
    summary = {
        "stable": False,
        "instability": "slave: diverged",
        "duration_s": 1.5,
        "seed": 7,
        "tracking": {"rmse_m": 0.25, "rmse_z_m": 0.125, "max_err_m": 1.0},
        "steady": {"f_en": [0.0, 0.0, 9.0], "f_op": [0.0, 0.0, 10.0]},
        "energy": {"master": {"injected_j": 1.5}, "total_j": [1.0, None], "passive": True},
    }
    row = summary_metrics(summary)
    assert row["stable"] is False and row["instability"] == "slave: diverged"
    assert row["duration_s"] == 1.5 and row["seed"] == 7
    assert row["tracking_rmse_m"] == 0.25 and row["tracking_rmse_z_m"] == 0.125
    assert row["steady_force_error"] == pytest.approx(0.1)
    assert row["energy_master_injected_j"] == 1.5
    assert row["energy_total_j_0"] == 1.0 and math.isnan(row["energy_total_j_1"])
    assert row["energy_passive"] is True
    assert "energy_total_j" not in row
    missing = summary_metrics({"stable": True, "tracking": {"rmse_m": None}})
    assert math.isnan(missing["tracking_rmse_m"]) and math.isnan(missing["steady_force_error"])


def test_run_point_computes_a_row_and_removes_its_scratch(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIO, duration_s=0.2)
    work = tmp_path / "work" / "p"
    row = run_point(PointTask(scenario, point_id(scenario), work))
    assert not work.exists()
    # 0.2 s is far too short to call it stable: undetermined, with the time it needs
    assert row["stable"] is False and row["verdict"] == "undetermined"
    assert row["verdict_needed_s"] > 10.0
    assert row["theory_verdict"] == "stable"
    assert row["duration_s"] == pytest.approx(0.2, abs=0.011)
    assert 0.0 <= row["tracking_rmse_m"] < 1.0 and row["wall_s"] > 0.0
    keep = tmp_path / "kept"
    run_point(PointTask(scenario, point_id(scenario), work, keep_dir=keep))
    summary = json.loads((keep / "summary.json").read_text())
    assert summary["verdict"] == "undetermined" and summary["stable"] is False
    assert (keep / "telemetry" / "master.msgpack").exists() and (keep / "config.toml").exists()


def test_sweep_writes_one_complete_row_per_point(tmp_path: Path) -> None:
    runner = FakeRunner()
    data = sweep(tmp_path, runner)
    header, rows = read_csv(tmp_path / "out")
    keys = [g.split("=")[0] for g in GRID]
    assert header == [*keys, *METRIC_COLUMNS, "wall_s", "point_id"]
    assert len(rows) == 6 and len(runner.calls) == 6
    for row in rows:
        for column in header:
            assert row[column] != "" or (column == "instability" and row["verdict"] != "unstable")
        assert float(row["tracking_rmse_m"]) == pytest.approx(0.1 + float(row[keys[1]]))
        below = float(row[keys[1]]) < UNSTABLE_ABOVE_S
    assert row["verdict"] == ("undetermined" if below else "unstable")  # 2 s < DECIDED_FROM_S
    assert row["stable"] == "false"
    assert data["status"] == "complete"
    assert (data["points"], data["computed"], data["skipped"]) == (6, 6, 0)
    assert data["scenario"] == SCENARIO and data["grid"][1]["values"] == [0.0, 0.2, 0.4]
    assert [r["index"] for r in data["rows"]] == list(range(6))
    assert data["rows"][0]["control.attitude"] == "bilateral"
    assert data["rows"][0]["verdict"] == "undetermined" and data["rows"][2]["stable"] is False
    assert data["sim_s_computed"] == pytest.approx(4 * 2.0 + 2 * 0.9)
    assert not (tmp_path / "out" / ".work").exists()


def test_interrupted_sweep_resumes_with_only_the_missing_points(tmp_path: Path) -> None:
    written: list[str] = []

    def interrupt_after_two(row: dict[str, Any]) -> None:
        written.append(row["point_id"])
        if len(written) == 2:
            raise KeyboardInterrupt

    first = FakeRunner()
    with pytest.raises(KeyboardInterrupt):
        sweep(tmp_path, first, on_row=interrupt_after_two)
    out = tmp_path / "out"
    assert read_json(out)["status"] == "interrupted"
    _, rows = read_csv(out)
    assert [r["point_id"] for r in rows] == written
    before = (out / "sweep.csv").read_text().splitlines()

    second = FakeRunner()
    data = sweep(tmp_path, second)
    _, rows = read_csv(out)
    ids = [r["point_id"] for r in rows]
    plan_ids = [p.point_id for p in build_plan(SCENARIO, GRID, duration_s=2.0).points]
    assert sorted(ids) == sorted(plan_ids)  # every point once, no duplicates
    assert sorted(second.calls) == sorted(set(plan_ids) - set(written))
    assert (out / "sweep.csv").read_text().splitlines()[: len(before)] == before
    assert (data["computed"], data["skipped"], data["status"]) == (4, 2, "complete")

    third = FakeRunner()
    assert sweep(tmp_path, third)["computed"] == 0 and third.calls == []


def test_a_line_cut_by_a_kill_is_dropped_and_rerun(tmp_path: Path) -> None:
    sweep(tmp_path, FakeRunner())
    path = tmp_path / "out" / "sweep.csv"
    text = path.read_text()
    path.write_text(text[: len(text) - 10])  # the last row loses its id's tail and newline
    runner = FakeRunner()
    sweep(tmp_path, runner)
    assert len(runner.calls) == 1
    _, rows = read_csv(tmp_path / "out")
    assert len(rows) == 6 and len({r["point_id"] for r in rows}) == 6
    assert path.read_text().endswith("\n")


def test_failed_point_gets_no_row_and_is_retried(tmp_path: Path) -> None:
    data = sweep(tmp_path, FakeRunner(fail_delay_s=0.2))
    assert data["status"] == "failed"
    assert len(data["failed"]) == 2 and "simulated crash" in data["failed"][0]["error"]
    assert {f["values"]["link.m2s_delay_s"] for f in data["failed"]} == {0.2}
    assert len(read_csv(tmp_path / "out")[1]) == 4
    retry = FakeRunner()
    assert sweep(tmp_path, retry)["status"] == "complete"
    assert len(retry.calls) == 2


def test_new_result_columns_extend_the_file(tmp_path: Path) -> None:
    sweep(tmp_path, FakeRunner(energy_from_s=0.2))
    header, rows = read_csv(tmp_path / "out")
    assert header[-3:] == ["energy_injected_j", "wall_s", "point_id"]
    assert len(rows) == 6
    for row in rows:
        delay = float(row["link.m2s_delay_s"])
        expected = "" if delay < 0.2 else repr(2.0 * delay)
        assert row["energy_injected_j"] == expected


def test_a_folder_in_use_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    with open(out / "sweep.lock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(SweepError, match="another sweep is running"):
            sweep(tmp_path, FakeRunner())


def test_command_with_a_bad_grid_fails_before_any_work(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_sweep_arguments(parser)
    out = tmp_path / "out"
    args = parser.parse_args(
        [SCENARIO, "--grid", "link.m2s_delay_s=0,1", "--grid", "link.nope=1", "--out", str(out)]
    )
    with pytest.raises(ConfigError, match=r"link\.nope: unknown key"):
        run_sweep_command(args)
    assert not out.exists()


# --------------------------------------------------------------------------- plots


def axes_of(*grid: str) -> list[GridAxis]:
    return [parse_grid(g) for g in grid]


def test_map_layouts() -> None:
    delay, damp = "link.m2s_delay_s=0:1:0.5", "control.damping_m=0,1"
    att, vel = "control.attitude=bilateral,coordination", "observer.velocity=measured,recovered"
    two = map_layout(axes_of(delay, damp, att, "run.seed=3"))
    assert two is not None and two.x.key == "link.m2s_delay_s" and two.y is not None
    assert [a.key for a in two.split] == ["control.attitude"] and two.overview_y is None
    one = map_layout(axes_of(att, delay))
    assert one is not None and one.x.key == "link.m2s_delay_s" and one.y is None
    assert one.overview_y is not None and one.overview_y.key == "control.attitude"
    only_cat = map_layout(axes_of(att, vel))
    assert only_cat is not None and only_cat.split == () and only_cat.y is not None
    assert map_layout(axes_of(delay, damp, "run.seed=1,2")) is None
    assert map_layout(axes_of(att, vel, "camera.mode=analytic,other")) is None
    assert map_layout(axes_of("run.seed=3")) is None


def colour_fraction(path: Path, rgb: str) -> float:
    """Fraction of the image's pixels within 0.05 of colour ``#rrggbb``."""
    from matplotlib.image import imread

    image = imread(path)[..., :3]
    target = np.array([int(rgb[i : i + 2], 16) / 255.0 for i in (1, 3, 5)])
    return float(np.mean(np.all(np.abs(image - target) < 0.05, axis=-1)))


def test_stability_maps_show_stable_and_unstable_cells(tmp_path: Path) -> None:
    data = sweep(tmp_path, FakeRunner(decided_from_s=0.0))
    axes = [GridAxis(g["key"], tuple(g["values"])) for g in data["grid"]]
    rows = [r for r in data["rows"] if r["control.attitude"] == "bilateral"]
    rows += [r for r in data["rows"] if r["link.m2s_delay_s"] == 0.4]  # coordination: unstable
    paths = plot_stability_maps(rows, axes, tmp_path / "plots", SCENARIO)
    names = sorted(p.name for p in paths)
    assert names == ["stability.png", "stability_bilateral.png", "stability_coordination.png"]
    green, red, grey = "#2ca02c", "#d62728", "#d9d9d9"
    bilateral = tmp_path / "plots" / "stability_bilateral.png"
    coordination = tmp_path / "plots" / "stability_coordination.png"
    # bilateral: 2 stable cells, 1 unstable; coordination: 2 without result, 1 unstable
    assert colour_fraction(bilateral, green) > 1.5 * colour_fraction(bilateral, red) > 0.05
    assert colour_fraction(bilateral, grey) < 0.02  # the legend's patch only
    assert colour_fraction(coordination, green) < 0.02
    assert colour_fraction(coordination, grey) > 1.5 * colour_fraction(coordination, red) > 0.05


def test_no_map_for_three_numeric_axes(tmp_path: Path) -> None:
    axes = axes_of("link.m2s_delay_s=0,1", "link.s2m_delay_s=0,1", "control.damping_m=0,1")
    assert plot_stability_maps([], axes, tmp_path / "plots", SCENARIO) == []
    assert not (tmp_path / "plots").exists()


def test_stability_maps_draw_undetermined_cells_in_their_own_colour(tmp_path: Path) -> None:
    data = sweep(tmp_path, FakeRunner())  # 2 s points: undetermined below 0.3 s, else unstable
    axes = [GridAxis(g["key"], tuple(g["values"])) for g in data["grid"]]
    (path,) = [
        p
        for p in plot_stability_maps(data["rows"], axes, tmp_path / "plots", SCENARIO)
        if p.name == "stability_bilateral.png"
    ]
    amber, green = "#ff9f1c", "#2ca02c"
    assert colour_fraction(path, amber) > 0.05
    assert colour_fraction(path, green) < 0.02  # the legend's patch only


def test_theory_contour_is_drawn_where_the_growth_changes_sign(tmp_path: Path) -> None:
    x = GridAxis("link.m2s_delay_s", (0.0, 0.2, 0.4))
    y = GridAxis("control.damping_m", (0.0, 1.0, 2.0))
    rows = [
        {
            x.key: a,
            y.key: b,
            "verdict": "stable" if b > a * 4 else "unstable",
            "theory_growth_per_s": a * 4 - b - 0.5,
            "tracking_rmse_m": 0.1,
        }
        for a in x.values
        for b in y.values
    ]
    with_line = plot_stability_map(rows, x, y, tmp_path / "a.png", "t")
    flat = [{**r, "theory_growth_per_s": -1.0} for r in rows]
    without = plot_stability_map(flat, x, y, tmp_path / "b.png", "t")
    assert colour_fraction(with_line, "#000000") > colour_fraction(without, "#000000") + 0.002


def test_until_decided_extends_undetermined_points_up_to_the_cap(tmp_path: Path) -> None:
    from zenoh_teleop.common.app.sweep_decide import until_decided

    runner = FakeRunner()
    plan = build_plan(SCENARIO, GRID, duration_s=2.0)
    out = tmp_path / "out"

    def run(p: SweepPlan) -> SweepReport:
        return run_sweep(
            p, out, workers=1, show_progress=False, runner=runner,
            executor=cf.ThreadPoolExecutor(1),
        )  # fmt: skip

    report = until_decided(plan, run(plan), 100.0, run)
    verdicts = [r["verdict"] for r in report.rows]
    assert verdicts == ["stable", "stable", "unstable"] * 2
    # the 4 undetermined points reran once at 2 x 2 s = 4 s: decided
    assert len(runner.calls) == 6 + 4
    assert [r["duration_s"] for r in report.rows if r["verdict"] == "stable"] == [4.0] * 4
    capped = until_decided(
        build_plan(SCENARIO, GRID, duration_s=1.0), run(build_plan(SCENARIO, GRID, duration_s=1.0)),
        3.0, run,
    )  # fmt: skip
    assert {r["verdict"] for r in capped.rows} == {"undetermined", "unstable"}
    assert max(r["duration_s"] for r in capped.rows) == 3.0
