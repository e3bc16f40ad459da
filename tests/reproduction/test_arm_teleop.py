"""Paper B's arm teleoperated over the paper's link, in simulated time (issue 7, point 5).

* ``arm-contact``: under the 0.54 s / 0.88 s link the operator's steady force equals the
  contact force on the tool within 5 % (wave-variable coupling, the arm's compliant frame an
  admittance the coupling drives), with the EKF (vision + force + joints) on the surface.
* ``arm-avoidance``: the operator drives the tool through a human's forearm (capsule along x
  at y = 1, z = 0.5, published as the tracked-human stream); with the skeleton algorithm the
  smallest robot-human distance stays at or above d_ref - 2.5 cm, without it they collide.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from zenoh_teleop.common.app.run_simtime import run_simtime
from zenoh_teleop.common.config import load_scenario

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import RunCommand

pytestmark = pytest.mark.slow

AVOID_MARGIN_M = 0.025


def summary_of(tmp_path: Path, name: str, *overrides: str, duration_s: float) -> dict:
    scenario = load_scenario(name, overrides, duration_s)
    run_simtime(scenario, tmp_path / name, show_progress=False, plots=False)
    return json.loads((tmp_path / name / "summary.json").read_text())


@pytest.mark.timeout(300)
def test_the_operator_feels_the_contact_force_through_the_delayed_link(tmp_path: Path) -> None:
    s = summary_of(tmp_path, "arm-contact", duration_s=25.0)
    arm = s["arm"]
    print(f"\narm-contact: {json.dumps(arm)}")
    # 25 s ends before the verdict's windows after the 12 s ramp: not unstable is what it shows
    assert s["verdict"] != "unstable", s["instability"]
    assert s["delays_s"] == {"m2s": 0.54, "s2m": 0.88}
    assert arm["operator_force_n"] == pytest.approx(10.0, rel=1e-3)
    assert arm["force_reflection_error"] <= 0.05, arm
    assert arm["in_contact_frac"] > 0.4
    # the ramped operator force keeps the touch-down gentle (steady 10 N; a hard hit is ~10x)
    assert arm["peak_contact_force_n"] <= 40.0, arm
    # the fused EKF holds the plane (no calibration error here): well under a millimetre
    assert abs(arm["surface_offset_err_mm"]) <= 0.5, arm


# the README's figure table runs these two commands too (test_readme_figures): one run each
AVOIDING = "teleop run arm-avoidance --sim-time"
NOT_AVOIDING = "teleop run arm-avoidance --sim-time --set avoidance.enabled=false"


@pytest.mark.timeout(900)  # two 40 s runs, shared with test_readme_figures
def test_the_teleoperated_tool_avoids_the_human_and_would_hit_it_otherwise(
    run_command: RunCommand,
) -> None:
    scenario = load_scenario("arm-avoidance")
    d_ref = scenario.avoidance.d_ref_m
    avoided = run_command(AVOIDING)[1]["arm"]
    plain = run_command(NOT_AVOIDING)[1]["arm"]
    print(f"\narm-avoidance: with {json.dumps(avoided)}\nwithout {json.dumps(plain)}")
    assert avoided["min_human_distance_m"] >= d_ref - AVOID_MARGIN_M, avoided
    assert avoided["avoidance_active_frac"] > 0.0
    assert plain["min_human_distance_m"] < 0.0, plain  # the same drive goes through the human
