"""Issue 17: paper B's press task as a user runs it (``teleop run arm-press``, ``teleop sweep``).

The shipped scenario tells the camera a wrong pose (2.5 mm along its optical axis, 0.57°
about its y axis). Measured (seed 0, 2026-12-17): vision-only 53.52 N, fused 41.16 N against
the 41.74 N of a perfect estimate (K_p K_s/(K_p + K_s) x 5 mm): errors +11.77 N and -0.59 N.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from common.cli import main as teleop
from common.run_folder import read_summary

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def _run(out: Path, *sets: str) -> dict:
    args = ["run", "arm-press", "--quiet", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    assert teleop(args) == 0
    return read_summary(out)["arm"]


def test_fused_force_error_is_at_least_3x_smaller_than_vision_only(tmp_path: Path) -> None:
    vision = _run(tmp_path / "v", "arm.estimator=vision")
    fused = _run(tmp_path / "f", "arm.estimator=fused")
    assert (tmp_path / "v" / "plots" / "press.png").stat().st_size > 0
    for arm in (vision, fused):
        assert arm["press_target_force_n"] == pytest.approx(10200 * 46000 / 56200 * 0.005)
        assert arm["press_force_error_n"] == pytest.approx(
            arm["press_force_n"] - arm["press_target_force_n"]
        )
    assert vision["press_force_n"] == pytest.approx(53.5, abs=1.0)
    assert fused["press_force_n"] == pytest.approx(41.2, abs=1.0)
    assert abs(fused["press_force_error_n"]) * 3.0 <= abs(vision["press_force_error_n"])
    assert fused["surface_normal_err_deg"] < vision["surface_normal_err_deg"]


def test_sweep_over_the_estimator_writes_one_plot_with_both_curves(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sweep"
    args = ["sweep", "arm-press", "--grid", "arm.estimator=vision,fused", "--quiet"]
    assert teleop([*args, "--out", str(out), "--workers", "2"]) == 0
    assert "press_force.png" in capsys.readouterr().out
    assert (out / "plots" / "press_force.png").stat().st_size > 0
    header, *rows = (out / "sweep.csv").read_text().splitlines()
    assert "arm_press_force_error_n" in header.split(",")
    assert len(rows) == 2
