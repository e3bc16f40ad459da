"""Link supervision state machine and limits (common/safety.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenoh_teleop.common.bilateral.safety import CouplingSupervisor, Limits, default_peer_timeout_s

DT = 0.002


def run(sup: CouplingSupervisor, t0: float, t1: float, fresh_until: float, alive: bool = True):
    """Advance from t0 to t1 with fresh messages arriving every tick until ``fresh_until``."""
    trace = []
    t = t0
    last_fresh = math.nan
    while t < t1 - 1e-12:
        if t <= fresh_until:
            last_fresh = t
        trace.append((t, sup.mode, sup.update(t, last_fresh, alive, DT)))
        t += DT
    return trace


def test_default_timeout_tolerates_the_constant_delay_and_trips_fast() -> None:
    timeout = default_peer_timeout_s(500.0, 0.88)
    assert timeout == pytest.approx(0.02 + 0.44 + 0.25)
    assert 0.55 < timeout < 1.0


def test_waits_at_zero_gain_then_ramps_without_a_jump() -> None:
    sup = CouplingSupervisor(peer_timeout_s=0.3, fade_s=0.5, ramp_s=2.0)
    waiting = run(sup, 0.0, 1.0, fresh_until=-1.0)
    assert all(mode == "align" and alpha == 0.0 for _, mode, alpha in waiting)
    ramp = run(sup, 1.0, 3.5, fresh_until=10.0)
    alphas = np.array([a for _, _, a in ramp])
    assert np.all(np.diff(alphas) >= 0) and np.max(np.diff(alphas)) <= DT / 2.0 + 1e-12
    assert sup.mode == "engaged" and sup.alpha == 1.0
    # engaged about ramp_s after the first fresh message
    first_engaged = next(t for t, m, _ in ramp if m == "engaged")
    assert first_engaged == pytest.approx(3.0, abs=0.01)


def test_stale_peer_fades_out_within_timeout_plus_fade_and_reengages() -> None:
    sup = CouplingSupervisor(peer_timeout_s=0.3, fade_s=0.5, ramp_s=1.0)
    run(sup, 0.0, 2.0, fresh_until=10.0)
    assert sup.mode == "engaged"
    trace = run(sup, 2.0, 4.0, fresh_until=2.5)
    t_hold = next(t for t, m, _ in trace if m == "hold")
    assert t_hold == pytest.approx(2.8, abs=0.01)  # last fresh 2.5 + timeout 0.3
    assert sup.alpha == 0.0 and sup.losses == 1
    faded = [a for t, m, a in trace if t > 2.8 + 0.5 + 0.01]
    assert max(faded) == 0.0
    run(sup, 4.0, 5.2, fresh_until=10.0)
    assert sup.mode == "engaged"


def test_dead_peer_holds_at_once_even_with_fresh_messages() -> None:
    sup = CouplingSupervisor(peer_timeout_s=0.3, fade_s=0.5, ramp_s=1.0)
    run(sup, 0.0, 2.0, fresh_until=10.0)
    run(sup, 2.0, 2.01, fresh_until=10.0, alive=False)
    assert sup.mode == "hold"


def test_without_auto_reengage_it_waits_for_the_operator() -> None:
    sup = CouplingSupervisor(peer_timeout_s=0.3, fade_s=0.5, ramp_s=1.0, auto_reengage=False)
    sup.request_engage()  # ignored outside hold: the first engagement needs no request
    run(sup, 0.0, 2.0, fresh_until=10.0)
    run(sup, 2.0, 3.0, fresh_until=2.0)
    assert sup.mode == "hold"
    run(sup, 3.0, 5.0, fresh_until=10.0)
    assert sup.mode == "hold"
    sup.request_engage()
    run(sup, 5.0, 6.5, fresh_until=10.0)
    assert sup.mode == "engaged"


def test_lost_during_the_ramp_goes_back_to_hold_from_the_current_gain() -> None:
    sup = CouplingSupervisor(peer_timeout_s=0.1, fade_s=0.5, ramp_s=2.0)
    run(sup, 0.0, 1.0, fresh_until=10.0)
    alpha = sup.alpha
    assert 0.4 < alpha < 0.6
    trace = run(sup, 1.0, 1.2, fresh_until=0.99)
    assert sup.mode == "hold"
    assert all(a <= alpha + 1e-12 for _, _, a in trace)


def test_limits_saturate_norms_and_brake_beyond_the_speed_limit() -> None:
    lim = Limits(
        max_force_n=10.0, max_torque_nm=2.0, max_speed_mps=1.0, max_angular_speed_radps=1.0
    )
    f, tau, hit = lim.apply(
        np.array([30.0, 40.0, 0.0]), np.array([0.0, 0.0, 5.0]), np.zeros(3), np.zeros(3)
    )
    assert hit and np.linalg.norm(f) == pytest.approx(10.0) and np.allclose(f, [6.0, 8.0, 0.0])
    assert np.allclose(tau, [0.0, 0.0, 2.0])
    # moving at 2 m/s along x while pushed along +x: the push is removed and a brake added
    f, _, hit = lim.apply(
        np.array([5.0, 1.0, 0.0]), np.zeros(3), np.array([2.0, 0.0, 0.0]), np.zeros(3)
    )
    assert hit and f[0] < 0.0 and f[1] > 0.0 and np.linalg.norm(f) <= 10.0 + 1e-9
    f, tau, hit = lim.apply(
        np.array([1.0, 0.0, 0.0]), np.zeros(3), np.array([0.5, 0, 0]), np.zeros(3)
    )
    assert not hit and np.allclose(f, [1.0, 0.0, 0.0])


def test_only_the_first_ramp_is_the_start_up_ramp() -> None:
    """Issue 17: waiting at α = 0 is not the start-up ramp (the hold spring acts); the first
    ramp is (the endpoint leaves the slave's hold spring out); a ramp after a hold is not."""
    sup = CouplingSupervisor(peer_timeout_s=0.3, fade_s=0.5, ramp_s=1.0)
    run(sup, 0.0, 0.5, fresh_until=-1.0)
    assert sup.starting and not sup.start_up_ramp
    run(sup, 0.5, 1.0, fresh_until=10.0)
    assert sup.mode == "align" and 0.0 < sup.alpha < 1.0 and sup.start_up_ramp
    run(sup, 1.0, 2.0, fresh_until=10.0)
    assert sup.mode == "engaged" and not sup.starting and not sup.start_up_ramp
    run(sup, 2.0, 3.0, fresh_until=2.0)
    assert sup.mode == "hold"
    run(sup, 3.0, 3.5, fresh_until=10.0)
    assert sup.mode == "align" and 0.0 < sup.alpha < 1.0 and not sup.start_up_ramp


def test_lost_during_the_start_up_ramp_is_an_ordinary_hold() -> None:
    sup = CouplingSupervisor(peer_timeout_s=0.1, fade_s=0.5, ramp_s=2.0)
    run(sup, 0.0, 1.0, fresh_until=10.0)
    run(sup, 1.0, 1.2, fresh_until=0.99)
    assert sup.mode == "hold" and not sup.starting and not sup.start_up_ramp
