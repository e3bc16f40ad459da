"""Passivity observer/controller on the PD coupling: delays, jitter and loss.

The coupling keeps the published gains (K_p = 30, K_v = 10, no local damping) so that the
passivity controller is the only difference from ``paper``. popc_mass = 1 kg is the harness's
mass; popc_share = 0.5 lets each port spend half of its own input energy and half the peer's.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.bilateral.coupling import (
    ChannelSample,
    CouplingGains,
    PassivityControlledLaw,
)

POPC = CouplingGains(K_p=30.0, K_v=10.0, popc_mass=1.0, popc_share=0.5)
DT = 0.002


@pytest.fixture(scope="module", params=["uniform", "normal"])
def jittery(harness: ModuleType, request: pytest.FixtureRequest) -> Any:
    link = harness.internet_link(request.param)
    return harness.run_law("popc", harness.contact_scenario(40.0, *link, seed=7), POPC)


def test_popc_stays_bounded_with_jitter_and_loss(jittery: Any) -> None:
    assert not jittery.diverged
    assert jittery.dropped[0] > 0 and jittery.dropped[1] > 0
    assert jittery.peak_speed(2.0, 40.0) < 2.0
    assert jittery.peak_speed(30.0, 40.0) <= jittery.peak_speed(2.0, 20.0)


def test_energy_monitor_sees_a_passive_channel(jittery: Any) -> None:
    assert not jittery.monitor_m.flagged and not jittery.monitor_s.flagged


def test_the_paper_law_on_the_same_link_is_not_stable(harness: ModuleType) -> None:
    sc = harness.contact_scenario(40.0, *harness.internet_link("uniform"), seed=7)
    r = harness.run_law("paper", sc, CouplingGains(K_p=30.0, K_v=10.0))
    assert r.diverged or r.peak_speed(35.0, 40.0) > 10.0 * r.peak_speed(2.0, 10.0)
    assert r.monitor_m.flagged


def test_with_a_little_local_damping_popc_settles_and_reflects_force(harness: ModuleType) -> None:
    """Passive is bounded, not convergent: d = 3 N s/m (a seventh of the P+d bound) settles it."""
    sc = harness.contact_scenario(40.0, *harness.internet_link("uniform"), seed=7)
    damped = CouplingGains(K_p=30.0, K_v=10.0, damping=3.0, popc_mass=1.0)
    r = harness.run_law("popc", sc, damped)
    assert harness.force_reflection_error(r).max() < 0.02


def _law_pushed_by_peer(peer_e_in: float) -> PassivityControlledLaw:
    law = PassivityControlledLaw("master", POPC)
    fields = {"e_in": (peer_e_in,) * 3, "e_out": (0.0,) * 3}
    law.receive(fields, ChannelSample(np.full(3, 0.1), np.zeros(3)), sent_at_s=0.0)
    return law  # PD force +K_p·0.1 = +3 N towards the peer on every axis


def test_pc_withholds_a_driving_force_without_budget_and_never_a_braking_one() -> None:
    law = _law_pushed_by_peer(0.0)
    force = law.update(ChannelSample(np.zeros(3), np.array([0.1, -0.1, 0.0])), DT)
    # PD: 3 N - K_v·qdot. x: 2 N along the motion (it would drive the robot): withheld.
    # y: 4 N against the motion (it brakes the robot): kept. z: at rest, 3 N would set it
    # moving within the period (work F² dt²/m): withheld too.
    assert force == pytest.approx([0.0, 4.0, 0.0], abs=1e-9)
    assert law.reduction == pytest.approx([2.0, 0.0, 3.0], abs=1e-9)


def test_pc_lets_the_force_through_when_the_peer_has_put_energy_in() -> None:
    law = _law_pushed_by_peer(10.0)
    force = law.update(ChannelSample(np.zeros(3), np.array([0.1, -0.1, 0.0])), DT)
    assert force == pytest.approx([2.0, 4.0, 3.0])
    assert law.pc_active_steps == 0
