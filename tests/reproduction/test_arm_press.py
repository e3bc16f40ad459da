"""Issue 17: paper B's press task as a user runs it (``teleop sweep arm-press``; the single
runs' figures are checked by test_readme_figures.py).

The shipped scenario tells the camera a wrong pose (2.5 mm along its optical axis, 0.57°
about its y axis). Measured (seed 0, 2026-12-17): vision-only 53.52 N, fused 41.16 N against
the 41.74 N of a perfect estimate (K_p K_s/(K_p + K_s) x 5 mm): errors +11.77 N and -0.59 N.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from zenoh_teleop.common.app.cli import main as teleop

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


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
    columns = header.split(",")
    by_estimator = {r.split(",")[0]: dict(zip(columns, r.split(","), strict=True)) for r in rows}
    vision, fused = (float(by_estimator[k]["arm_press_force_error_n"]) for k in ("vision", "fused"))
    assert vision == pytest.approx(11.8, abs=1.0)  # +28 %: presses too hard
    assert abs(fused) * 3.0 <= abs(vision)  # the acceptance bound (measured: 20x)
