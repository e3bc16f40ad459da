"""P+d coupling: the delay-dependent damping condition and the law on the delayed harness.

Damping choice: the bound for K_p = 30 and a 1.42 s round trip is d_m = d_s > 21.3 N s/m; the
tests use 22 (3 % margin; every axis satisfies 4·22² = 1936 > 30²·1.42² = 1815). Heavier damping
only slows the settling (the slow mode's time constant grows with d_m + d_s).
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import pytest

from zenoh_teleop.common.bilateral.coupling import (
    CouplingGains,
    check_damping_condition,
    minimum_damping,
)

ROUND_TRIP_S = 0.54 + 0.88
SIM1_PD = CouplingGains(K_p=30.0, K_v=10.0, damping=22.0, delay_hint_s=ROUND_TRIP_S)


def test_bound_for_the_simulation_1_stiffness_and_the_experiment_link() -> None:
    assert minimum_damping(30.0, 30.0, ROUND_TRIP_S) == pytest.approx(21.3)
    assert check_damping_condition(SIM1_PD, SIM1_PD, 0.54, 0.88) == []
    low = CouplingGains(K_p=30.0, damping=21.0)
    warnings = check_damping_condition(low, low, 0.54, 0.88)
    assert len(warnings) == 3
    assert warnings[0].startswith("coupling axis x: 4·d_m·d_s = 4·21·21 = 1764 is not > ")
    assert "use d_m = d_s > 21.3" in warnings[0]


def test_condition_is_per_axis_uses_the_hint_and_skips_uncoupled_axes() -> None:
    m = CouplingGains(K_p=(30.0, 0.0, 30.0), damping=(22.0, 0.0, 5.0), delay_hint_s=ROUND_TRIP_S)
    s = CouplingGains(K_p=(30.0, 30.0, 30.0), damping=(22.0, 0.0, 50.0))
    warnings = check_damping_condition(m, s)  # round trip from m's delay_hint_s
    assert [w.split(":")[0] for w in warnings] == ["coupling axis z"]  # 4·5·50 < 1815; y uncoupled
    assert "delay_hint_s" in warnings[0]
    assert check_damping_condition(m, s, 0.0, 0.0) == []
    with pytest.raises(ValueError, match=r"T_s2m = -0\.1: must be a finite delay >= 0 s"):
        check_damping_condition(m, s, 0.5, -0.1)


@pytest.fixture(scope="module")
def contact(harness: ModuleType) -> Any:
    return harness.run_law(
        "damping", harness.contact_scenario(60.0, *harness.paper_link()), SIM1_PD
    )


def test_stable_under_the_experiment_delays_with_exact_force_reflection(
    harness: ModuleType, contact: Any
) -> None:
    assert not contact.diverged
    assert contact.peak_speed(55.0, 60.0) < 0.02 * contact.peak_speed(2.0, 10.0)
    assert harness.force_reflection_error(contact).max() < 0.02
    assert not contact.monitor_m.flagged and not contact.monitor_s.flagged


def test_condition_is_sufficient_not_necessary(harness: ModuleType) -> None:
    """d = 8 violates the bound yet settles; d = 2 diverges: the law needs the damping."""
    sc = harness.contact_scenario(30.0, *harness.paper_link())
    moderate = CouplingGains(K_p=30.0, damping=8.0)
    assert len(check_damping_condition(moderate, moderate, 0.54, 0.88)) == 3
    r = harness.run_law("damping", sc, moderate)
    assert r.peak_speed(25.0, 30.0) < 0.05 * r.peak_speed(2.0, 10.0)
    weak = harness.run_law("damping", sc, CouplingGains(K_p=30.0, damping=2.0))
    assert weak.diverged or weak.peak_speed(25.0, 30.0) > 10.0 * weak.peak_speed(2.0, 10.0)
