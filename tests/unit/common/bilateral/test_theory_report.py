"""Tests of common.bilateral.theory_report: a scenario's linear-theory prediction and the check."""

from __future__ import annotations

import pytest

from zenoh_teleop.common.bilateral.theory_report import (
    theory_columns,
    theory_summary,
    theory_warnings,
)
from zenoh_teleop.common.config import load_scenario


def test_paper_law_over_the_paper_link_with_the_simulation_1_gains() -> None:
    th = theory_summary(load_scenario("paper-contact-delayed", ["control.law='paper'"]))
    assert th["method"] == "roots" and th["verdict"] == "unstable"
    assert th["round_trip_s"] == pytest.approx(1.42)
    pos = th["channels"]["pos"]
    assert pos["x"]["critical_damping"] == pytest.approx(1.52, abs=0.03)
    assert pos["y"]["critical_damping"] == pytest.approx(1.52, abs=0.03)
    assert pos["z"]["critical_damping"] == pytest.approx(1.06, abs=0.03)
    assert pos["x"]["growth_per_s"] > 0 and pos["x"]["frequency_hz"] > 0
    assert set(th["channels"]["att"]) == {"x", "y", "z"}
    columns = theory_columns(th)
    assert columns["theory_verdict"] == "unstable"
    assert columns["theory_critical_damping"] >= pos["x"]["critical_damping"]


def test_damping_injection_above_the_critical_value_is_predicted_stable() -> None:
    sc = load_scenario(
        "paper-contact-delayed",
        ["control.law='paper'", "control.damping_m=5", "control.damping_s=5"],
    )
    assert theory_summary(sc)["verdict"] == "stable"


@pytest.mark.parametrize("law", ["wave", "popc"])
def test_passive_laws_are_predicted_stable_by_passivity(law: str) -> None:
    th = theory_summary(load_scenario("paper-contact-delayed", [f"control.law={law!r}"]))
    assert th["method"] == "passivity" and th["verdict"] == "stable"


def test_no_theory_with_jitter_or_for_the_arm() -> None:
    jitter = load_scenario("paper-contact-delayed", ["control.law='paper'", "link.jitter_s=0.05"])
    assert theory_summary(jitter)["method"] == "none"
    assert theory_summary(load_scenario("arm-contact"))["method"] == "none"


def test_coordination_attitude_is_a_pd_coupling_about_z() -> None:
    th = theory_summary(load_scenario("paper-experiment"))
    assert set(th["channels"]["att"]) == {"z"}
    assert th["verdict"] == "stable"


def test_a_disagreement_is_a_warning_and_agreement_or_undetermined_is_not() -> None:
    th = theory_summary(load_scenario("paper-contact-delayed", ["control.law='paper'"]))
    (warning,) = theory_warnings(th, "stable")
    assert "predicts unstable" in warning
    assert theory_warnings(th, "unstable") == []
    assert theory_warnings(th, "undetermined") == []
