"""The delayed two-mass harness itself: delays, jitter, loss and the plant are what they claim."""

from __future__ import annotations

from types import ModuleType

import numpy as np
import pytest

from zenoh_teleop.common.bilateral.coupling import ChannelSample, CouplingGains, PaperLaw


def _msg(t: float) -> tuple[float, ChannelSample, dict[str, tuple[float, ...]]]:
    return (t, ChannelSample(np.zeros(3), np.zeros(3)), {})


def test_constant_delay_delivers_exactly_after_the_delay(harness: ModuleType) -> None:
    line = harness.DelayLine(harness.Link(0.54), np.random.default_rng(0))
    line.send(0.0, _msg(0.0))
    line.send(0.002, _msg(0.002))
    assert line.deliver(0.538) == []
    assert [m[0] for m in line.deliver(0.540)] == [0.0]
    assert [m[0] for m in line.deliver(0.542)] == [0.002]


def test_loss_rate_and_jitter_spread_match_the_link(harness: ModuleType) -> None:
    line = harness.DelayLine(harness.Link(0.5, 0.05, "uniform", 0.05), np.random.default_rng(3))
    n = 20000
    for k in range(n):
        line.send(k * 0.002, _msg(k * 0.002))
    assert 0.04 < line.dropped / n < 0.06
    delays = [arrival - msg[0] for arrival, _, msg in line._queue]
    assert 0.45 <= min(delays) < 0.452 and 0.548 < max(delays) <= 0.55
    # with 50 ms jitter and a message every 2 ms, deliveries come out of send order
    sent = [m[0] for m in line.deliver(100.0)]
    assert sent != sorted(sent)


def test_free_mass_under_constant_force_follows_semi_implicit_euler(harness: ModuleType) -> None:
    """No coupling (zero gains): the master accelerates at F/m; the slave stays put."""
    gains = CouplingGains(K_p=0.0, K_v=0.0)
    sc = harness.Scenario(
        duration_s=1.0,
        m2s=harness.Link(0.1),
        s2m=harness.Link(0.1),
        operator=harness.constant(np.array([2.0, 0.0, -1.0])),
        mass=0.5,
    )
    r = harness.simulate(PaperLaw("master", gains), PaperLaw("slave", gains), sc)
    n = len(r.t)  # rows hold the state at the start of each period
    a = np.array([4.0, 0.0, -2.0])
    assert r.qdot_m[-1] == pytest.approx(a * (n - 1) * sc.dt_s)
    assert r.q_m[-1] == pytest.approx(a * sc.dt_s**2 * (n - 1) * n / 2)
    assert np.all(r.q_s == 0.0)
    assert not r.diverged
