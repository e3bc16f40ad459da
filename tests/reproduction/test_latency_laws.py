"""Issue 5: the delay-robust coupling laws in the full system (two PyBullet robots, observers,
the netem link) at the paper's measured delays, 0.54 s master->slave and 0.88 s slave->master.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.app.run_simtime import run_simtime
from zenoh_teleop.common.app.sweep import point_id
from zenoh_teleop.common.config import load_scenario

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def _run(
    tmp: Path, name: str, overrides: list[str], duration_s: float | None = None
) -> dict[str, Any]:
    return run_simtime(
        load_scenario(name, overrides, duration_s), tmp, show_progress=False, plots=False
    )


def _force_error(summary: dict[str, Any]) -> float:
    steady = summary["steady"]
    return float(
        np.linalg.norm(np.subtract(steady["f_en"], steady["f_op"])) / np.linalg.norm(steady["f_op"])
    )


@pytest.fixture(scope="module")
def contact(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """paper-contact-delayed (simulation-1 gains, contact, 0.54/0.88 s) with every law."""
    return {
        law: _run(tmp_path_factory.mktemp(law), "paper-contact-delayed", [f"control.law={law}"])
        for law in ("paper", "damping", "wave", "popc")
    }


def test_paper_law_is_detected_unstable_and_its_channel_generates_energy(contact: dict) -> None:
    paper = contact["paper"]
    assert paper["stable"] is False
    assert "kinetic energy grew" in paper["instability"] or "exceeds" in paper["instability"]
    assert paper["energy"]["generated"] is True


@pytest.mark.parametrize("law", ["damping", "wave", "popc"])
def test_delay_robust_laws_are_stable_and_passive(contact: dict, law: str) -> None:
    summary = contact[law]
    assert summary["stable"] is True, summary["instability"]
    assert summary["duration_s"] == pytest.approx(60.0, abs=0.02)
    assert summary["energy"]["generated"] is False


@pytest.mark.parametrize("law", ["damping", "wave"])
def test_static_force_reflection_under_constant_delay(contact: dict, law: str) -> None:
    """f_en = f_op at steady state within 2 % (measured: damping 0.14 %, wave 3e-7)."""
    assert _force_error(contact[law]) < 0.02


def test_wave_position_drift_after_60_s_of_operator_motion(tmp_path: Path) -> None:
    """The operator moves the master up and down for 50 s, then lets go; 10 s later master and
    slave agree within 1 cm (measured: 3e-6 m)."""
    summary = _run(
        tmp_path,
        "paper-experiment",
        ["control.law=wave", "camera.mode=analytic", "operator.stop_s=50.0"],
        duration_s=60.0,
    )
    assert summary["stable"]
    assert np.linalg.norm(summary["steady"]["dp_ms"]) < 0.01
    assert summary["tracking"]["max_err_m"] > 0.05  # the operator really moved it


@pytest.mark.parametrize(("law", "stable"), [("popc", True), ("paper", False)])
def test_popc_survives_jitter_and_loss_where_paper_does_not(
    tmp_path: Path, law: str, stable: bool
) -> None:
    summary = _run(
        tmp_path,
        "paper-contact-delayed",
        [f"control.law={law}", "link.jitter_s=0.05", "link.loss=0.05"],
    )
    assert summary["stable"] is stable
    if stable:
        assert summary["link"]["m2s"]["dropped"] > 0  # the loss was real


def test_sweep_point_and_run_sim_time_give_the_same_numbers(tmp_path: Path) -> None:
    """A sweep row and `teleop run --sim-time` of the same point are the same computation."""
    from zenoh_teleop.common.app.cli import main as teleop
    from zenoh_teleop.common.app.sweep import run_point  # noqa: F401  (the worker entry point used by sweeps)

    out_sweep = tmp_path / "sweep"
    status = teleop(
        [
            "sweep",
            "paper-contact-delayed",
            "--grid",
            "control.law=popc",
            "--duration",
            "8",
            "--out",
            str(out_sweep),
            "--quiet",
            "--no-plots",
            "--workers",
            "1",
        ]
    )
    assert status == 0
    import json

    row = json.loads((out_sweep / "sweep.json").read_text())["rows"][0]
    scenario = load_scenario("paper-contact-delayed", ["control.law=popc"], 8.0)
    assert row["point_id"] == point_id(scenario)
    run = run_simtime(scenario, tmp_path / "run", show_progress=False, plots=False)
    assert row["stable"] == run["stable"]
    assert row["tracking_rmse_m"] == pytest.approx(run["tracking"]["rmse_m"], rel=1e-12)
    assert row["steady_force_error"] == pytest.approx(_force_error(run), rel=1e-12)
