"""Paper A's delay-unaware PD coupling on the delayed two-mass harness (simulation-1 gains)."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import pytest

from zenoh_teleop.common.bilateral.coupling import CouplingGains

SIM1 = CouplingGains(K_p=30.0, K_v=10.0)  # the published law: no local damping


@pytest.fixture(scope="module")
def delayed(harness: ModuleType) -> Any:
    return harness.run_law("paper", harness.contact_scenario(40.0, *harness.paper_link()), SIM1)


@pytest.fixture(scope="module")
def undelayed(harness: ModuleType) -> Any:
    link = harness.Link(0.0)  # one control period: the message sent last period
    return harness.run_law("paper", harness.contact_scenario(40.0, link, link), SIM1)


def test_paper_law_is_unstable_at_the_experiment_delays(delayed: Any) -> None:
    early, late = delayed.peak_speed(2.0, 10.0), delayed.peak_speed(35.0, 40.0)
    assert late > 10.0 * early, (early, late)


def test_paper_law_is_stable_without_delay(undelayed: Any) -> None:
    early, late = undelayed.peak_speed(2.0, 10.0), undelayed.peak_speed(35.0, 40.0)
    assert late < 0.2 * early, (early, late)


def test_energy_monitor_flags_the_delayed_channel_only(delayed: Any, undelayed: Any) -> None:
    """Under delay the PD channel gives the robots energy nobody put in: both sides see it."""
    assert delayed.monitor_m.flagged and delayed.monitor_s.flagged
    assert delayed.monitor_m.worst_balance_j < -10.0
    assert not undelayed.monitor_m.flagged and not undelayed.monitor_s.flagged
