"""Wave-variable coupling on the delayed harness: passivity, force reflection, drift correction.

Parameters: b = 10 N s/m equals the paper's K_v, so the slave's local PD (K_p = 30, K_v = 10) and
the wave line have comparable impedances; the master's built-in matching damper then absorbs the
returning wave. drift_gain = 0.5 1/s removes an offset in a few seconds without fighting the
motion (a faster correction just moves the slave's reference more abruptly).
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.bilateral.coupling import CouplingGains

WAVE = CouplingGains(K_p=30.0, K_v=10.0, wave_b=10.0, drift_gain=0.5)
OFFSET = np.array([0.05, 0.0, -0.05])  # m: the slave starts 5 cm away from the master


@pytest.fixture(scope="module")
def contact(harness: ModuleType) -> Any:
    return harness.run_law("wave", harness.contact_scenario(40.0, *harness.paper_link()), WAVE)


def test_stable_under_the_experiment_delays_with_exact_force_reflection(
    harness: ModuleType, contact: Any
) -> None:
    assert contact.peak_speed(35.0, 40.0) < 1e-3 * contact.peak_speed(2.0, 10.0)
    assert harness.force_reflection_error(contact).max() < 0.02


def test_energy_monitor_sees_a_passive_channel(contact: Any) -> None:
    assert not contact.monitor_m.flagged and not contact.monitor_s.flagged
    assert contact.monitor_m.worst_balance_j > -1e-6


def test_passive_for_another_constant_delay(harness: ModuleType) -> None:
    r = harness.run_law(
        "wave", harness.contact_scenario(30.0, harness.Link(2.0), harness.Link(0.3)), WAVE
    )
    assert r.peak_speed(25.0, 30.0) < 0.01 * r.peak_speed(2.0, 10.0)
    assert not r.monitor_m.flagged and not r.monitor_s.flagged


def _motion(harness: ModuleType, duration_s: float, moving_s: float) -> Any:
    """A 5 N, 0.2 Hz sinusoidal push on x and z, contact-free, then rest."""
    m2s, s2m = harness.paper_link()
    return harness.Scenario(
        duration_s=duration_s,
        m2s=m2s,
        s2m=s2m,
        operator=harness.sine(np.array([5.0, 0.0, 5.0]), 0.2, until_s=moving_s),
        q0_s=OFFSET,
    )


def test_drift_below_1_cm_after_60_s_of_operator_motion(harness: ModuleType) -> None:
    r = harness.run_law("wave", _motion(harness, 70.0, 60.0), WAVE)
    drift = np.abs(r.q_m[-1] - r.q_s[-1])
    assert drift.max() < 0.01, drift
    assert np.abs(r.q_m).max() > 0.3  # the operator did move the master around
    assert not r.monitor_m.flagged and not r.monitor_s.flagged


def test_without_correction_the_offset_stays(harness: ModuleType) -> None:
    r = harness.run_law("wave", _motion(harness, 20.0, 15.0), CouplingGains(drift_gain=0.0))
    assert np.abs(r.q_m[-1] - r.q_s[-1]) == pytest.approx(np.abs(OFFSET), abs=2e-3)
