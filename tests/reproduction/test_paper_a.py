"""Paper A's simulations reproduced in simulated time, checked against its published results.

Every figure is read from the run's summary.json, whose steady-state values are computed
from the observer's estimates (not the simulator's ground truth).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.app.cli import main as teleop
from zenoh_teleop.common.app.run_simtime import run_simtime
from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.common.record.run_folder import read_summary

DELAYS = ["link.m2s_delay_s=0.54", "link.s2m_delay_s=0.88"]

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def _run(
    tmp: Path, name: str, overrides: list[str], duration_s: float | None = None
) -> dict[str, Any]:
    scenario = load_scenario(name, overrides, duration_s)
    return run_simtime(scenario, tmp, show_progress=False, plots=False)


def _rel_err(measured: list[float], expected: list[float]) -> float:
    m, e = np.asarray(measured), np.asarray(expected)
    return float(np.linalg.norm(m - e) / np.linalg.norm(e))


@pytest.fixture(scope="module")
def contact(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return _run(tmp_path_factory.mktemp("contact"), "paper-contact", [])


def test_contact_static_force_and_torque_reflection(contact: dict[str, Any]) -> None:
    """Corollaries 1 and 3: f_en = f_op and tau_en = tau_op at steady state (within 1 %)."""
    steady = contact["steady"]
    assert contact["stable"]
    assert _rel_err(steady["f_en"], steady["f_op"]) < 0.01
    assert _rel_err(steady["tau_en"], steady["tau_op"]) < 0.01
    assert _rel_err(steady["f_op"], [-5.0, 5.0, 10.0]) < 1e-9


def test_contact_master_slave_offsets_match_eqs_32_33_63_64(contact: dict[str, Any]) -> None:
    """p_com - p_cos = -K_p^-1 f_op and zeta_com - zeta_cos = -K_zeta^-1 tau_op (within 2 %)."""
    steady, expected = contact["steady"], contact["expected"]
    assert np.allclose(expected["dp_ms"], [5 / 30, -5 / 30, -10 / 30])
    assert np.allclose(expected["dzeta_ms"], [0.0, 0.0, -0.2])
    assert _rel_err(steady["dp_ms"], expected["dp_ms"]) < 0.02
    assert _rel_err(steady["dzeta_ms"], expected["dzeta_ms"]) < 0.02


def test_contact_spring_deflection_is_compliance_times_force(contact: dict[str, Any]) -> None:
    """The slave presses K_sp^-1 |f_op| = 1.22 m into the environment spring (within 2 %).

    With the paper's gains this puts the slave 0.5, 0.5, 1.0 m from its rest pose and the
    master (K_p^-1 + K_sp^-1) f_op = 0.667, 0.667, 1.333 m from it: the published equilibria.
    """
    steady = contact["steady"]
    f_op = np.array([-5.0, 5.0, 10.0])
    deflection = np.linalg.norm(steady["deflection_p"])
    assert deflection == pytest.approx(np.linalg.norm(f_op) / 10.0, rel=0.02)
    assert _rel_err(steady["deflection_p"], (f_op / 10.0).tolist()) < 0.02
    rest = np.array([0.0, 0.0, 3.0])
    master_offset = rest - np.array(steady["p_com"])
    assert _rel_err(master_offset.tolist(), [-0.667, 0.667, 1.333]) < 0.02
    assert np.linalg.norm(steady["deflection_zeta"]) == pytest.approx(0.1, rel=0.02)


def test_coordination_poses_converge(tmp_path: Path) -> None:
    """Simulation 2 (Theorem 3, Corollary 4): the relative poses of master and slave agree."""
    summary = _run(tmp_path, "paper-coordination", [])
    final = summary["final"]
    dp = np.subtract(final["master"]["p_co"], final["slave"]["p_co"])
    dz = np.subtract(final["master"]["zeta_co"], final["slave"]["zeta_co"])
    assert summary["stable"]
    assert np.linalg.norm(dp) < 0.01
    assert np.linalg.norm(dz) < 0.01
    # they started 1 m and pi/6 apart: the test is not passing vacuously
    assert summary["tracking"]["max_err_m"] > 0.9
    # Fig. 5 (issue 17): equal masses and gains, nothing else acting: they meet halfway,
    # at 2.5 m and pi/4 (starts 2 m / pi/6 and 3 m / pi/3), and stop there (no drift)
    for side in ("master", "slave"):
        s = final[side]
        assert np.linalg.norm(np.subtract(s["p_co"], [0.0, 0.0, 2.5])) < 0.01, side
        assert np.linalg.norm(np.subtract(s["zeta_co"], [0.0, 0.0, np.pi / 4])) < 0.005, side
        assert np.linalg.norm(s["v"]) < 1e-3, side
        assert np.linalg.norm(s["omega"]) < 1e-3, side


def test_paper_law_under_internet_delays_is_detected_unstable(tmp_path: Path) -> None:
    """The published law with the simulation-1 gains diverges at 0.54/0.88 s; the run says so."""
    summary = _run(tmp_path, "paper-contact", DELAYS, duration_s=60.0)
    assert summary["stable"] is False
    assert summary["instability"]
    # it stopped early, before the numbers blew up
    assert summary["duration_s"] < 60.0
    assert max(abs(x) for x in summary["final"]["master"]["p_co"]) < 100.0


def test_damping_injection_stabilises_the_delayed_loop(tmp_path: Path) -> None:
    """With 5 N s/m (N m s/rad) of local damping per side the delayed loop is stable and the
    static force reflection still holds (the damping acts only on velocity)."""
    summary = _run(
        tmp_path,
        "paper-contact",
        [*DELAYS, "control.damping_m=5.0", "control.damping_s=5.0"],
        duration_s=60.0,
    )
    assert summary["stable"] is True
    assert _rel_err(summary["steady"]["f_en"], summary["steady"]["f_op"]) < 0.01


def test_cli_reports_instability_with_exit_status(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    status = teleop(
        [
            "run",
            "paper-contact",
            "--sim-time",
            "--quiet",
            "--no-plots",
            "--out",
            str(out),
            "--duration",
            "40",
            *(x for d in DELAYS for x in ("--set", d)),
        ]
    )
    assert status == 1
    assert "UNSTABLE" in capsys.readouterr().err
    assert read_summary(out)["stable"] is False


def test_rendered_cameras_reproduce_the_analytic_steady_state(
    contact: dict[str, Any], tmp_path: Path
) -> None:
    """Issue 4: with rendered images and ArUco detection instead of projected points, the
    steady state of paper-contact agrees with the analytic camera's within 5 %."""
    rendered = _run(
        tmp_path, "paper-contact", ["camera.mode=rendered", "camera.width=160", "camera.height=120"]
    )
    # pixel quantisation keeps a small residual motion: not unstable, but it may not settle
    # below [stability] settle_energy_j (then the verdict is undetermined)
    assert rendered["verdict"] in ("stable", "undetermined"), rendered["verdict_reason"]
    # during the transient the master swings close to the target and some frames lose it;
    # the observer predicts through them (measured: 58 of 4500 master frames, 12 slave)
    frames = 150.0 * 30.0
    assert all(n < 0.03 * frames for n in rendered["frames_without_features"].values())
    for key in ("f_en", "tau_en", "dp_ms", "dzeta_ms", "deflection_p"):
        assert _rel_err(rendered["steady"][key], contact["steady"][key]) < 0.05, key
