"""Issue 19: verdicts a researcher can trust, checked against the linear theory.

* The paper's law over the delayed link (``paper-contact-delayed``, simulation-1 gains) is
  never reported ``stable`` by a 20 s sweep, and ``--until-decided`` makes every cell
  ``unstable``, as the theory's rightmost roots (+0.19 ... +0.10 1/s) say.
* For random (coupling stiffness, mass, environment stiffness, delay) points the theory's
  verdict agrees with simulated runs of 60 s. Range: ``K_p`` 10-50 N/m, mass 0.5-2 kg,
  ``K_sp`` 0-30 N/m, round trip 0-2 s (``m2s`` = ``s2m``), paper law with the simulation-1
  ``K_v`` and attitude gains, at 100 Hz control and 200 Hz physics to keep the test short
  (the theory does not model the discretisation), operator force [-1, 1, 2] N (the target
  stays in view at the softest environment). Points whose rightmost growth rate lies
  within (-0.15, +0.12) 1/s of the boundary are skipped and listed: the detector needs
  about +0.09 1/s to conclude within its windows, and a stable run needs its energy to
  settle within the run.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.app.sweep import (
    PointTask,
    add_sweep_arguments,
    point_id,
    run_point,
    run_sweep_command,
)
from zenoh_teleop.common.bilateral.theory_report import theory_summary
from zenoh_teleop.common.config import load_scenario

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1500)]

GRID = ["control.law=paper", "link.m2s_delay_s=0:1.2:0.4"]
STABLE_BELOW, UNSTABLE_ABOVE = -0.15, 0.12  # 1/s: margins from the theory's boundary
N_POINTS = 20


def sweep(out: Path, *extra: str) -> dict[str, Any]:
    parser = argparse.ArgumentParser()
    add_sweep_arguments(parser)
    argv = ["paper-contact-delayed", "--duration", "20", "--out", str(out), "--quiet"]
    for g in GRID:
        argv += ["--grid", g]
    assert run_sweep_command(parser.parse_args([*argv, "--workers", "2", *extra])) == 0
    return json.loads((out / "sweep.json").read_text())


def test_short_sweep_has_no_stable_paper_cell_and_until_decided_finds_all_unstable(
    tmp_path: Path,
) -> None:
    out = tmp_path / "sweep"
    short = sweep(out)
    verdicts = [r["verdict"] for r in short["rows"]]
    assert len(verdicts) == 4 and "stable" not in verdicts
    assert all(r["theory_verdict"] == "unstable" for r in short["rows"])
    growth = [r["theory_growth_per_s"] for r in short["rows"]]
    np.testing.assert_allclose(growth, [0.19, 0.16, 0.10, 0.10], rtol=0.05)
    decided = sweep(out, "--until-decided", "160")
    assert [r["verdict"] for r in decided["rows"]] == ["unstable"] * 4
    assert (out / "plots" / "stability.png").stat().st_size > 0


def _random_points(rng: np.random.Generator) -> tuple[list[tuple[list[str], str, float]], list]:
    """Up to N_POINTS (overrides, predicted verdict, growth) away from the boundary."""
    chosen, skipped = [], []
    while len(chosen) < N_POINTS:
        K, m, K_e, T = (
            rng.uniform(10, 50),
            rng.uniform(0.5, 2),
            rng.uniform(0, 30),
            rng.uniform(0, 2),
        )
        overrides = [
            "control.law='paper'",
            f"control.K_p={K:.3f}",
            f"robot.mass_kg={m:.3f}",
            f"environment.K_sp={K_e:.3f}",
            f"link.m2s_delay_s={T / 2:.3f}",
            f"link.s2m_delay_s={T / 2:.3f}",
            "run.control_hz=100",
            "run.physics_hz=200",
            "operator.f_op=[-1, 1, 2]",
        ]
        sc = load_scenario("paper-contact-delayed", overrides)
        growth = theory_summary(sc, with_critical=False)["growth_per_s"]
        if STABLE_BELOW < growth < UNSTABLE_ABOVE:
            skipped.append((round(K, 1), round(m, 2), round(K_e, 1), round(T, 2), round(growth, 3)))
            continue
        chosen.append((overrides, "unstable" if growth > 0 else "stable", growth))
    return chosen, skipped


def test_theory_agrees_with_long_simulated_runs_at_random_points(tmp_path: Path) -> None:
    points, skipped = _random_points(np.random.default_rng(19))
    print(f"skipped near the boundary (K_p, m, K_sp, T, growth): {skipped}")
    tasks = []
    for i, (overrides, _, _) in enumerate(points):
        sc = load_scenario("paper-contact-delayed", overrides, 60.0)
        tasks.append(PointTask(sc, point_id(sc), tmp_path / f"p{i}"))
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(2, mp_context=ctx) as pool:
        rows = list(pool.map(run_point, tasks))
    kinds = {verdict for _, verdict, _ in points}
    assert kinds == {"stable", "unstable"}  # both sides of the boundary are tested
    for (overrides, predicted, growth), row in zip(points, rows, strict=True):
        assert row["theory_verdict"] == predicted
        assert row["verdict"] == predicted, (overrides, growth, row["verdict_reason"])
