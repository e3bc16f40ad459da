"""The live operator: sample-and-hold, limits, scale, axis mask and the deadman."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.bilateral.live_operator import LiveOperator, limit_norm
from zenoh_teleop.common.bilateral.operator_wire import OperatorInputMessage, encode_input
from zenoh_teleop.common.config import ConfigError, OperatorConfig, load_scenario

Z = np.zeros(3)
FORCE = st.one_of(st.floats(-2e4, 2e4), st.sampled_from([math.nan, math.inf, -math.inf]))


class Clock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def cfg(**kw: object) -> OperatorConfig:
    base = OperatorConfig(profile="live", input_timeout_s=0.3, deadman_ramp_s=0.1)
    return replace(base, **kw)  # type: ignore[arg-type]


def payload(
    seq: int, t: float, f: tuple[float, float, float], tau: tuple[float, float, float] = (0, 0, 0)
) -> bytes:
    return encode_input(OperatorInputMessage("s1", "kb", 1, seq, t, f, tau))


def ramped_in(op: LiveOperator, clock: Clock, dt: float = 0.002, ticks: int = 100) -> None:
    for _ in range(ticks):
        clock.t += dt
        op.wrench(0.0, Z, Z)


def test_no_input_is_zero() -> None:
    clock = Clock()
    op = LiveOperator(cfg(), "s1", clock)
    w = op.wrench(0.0, Z, Z)
    assert not w.force.any() and not w.torque.any() and op.state == "no_input"


def test_sample_and_hold_ramp_in_then_deadman_exactly_at_timeout() -> None:
    clock = Clock()
    op = LiveOperator(cfg(), "s1", clock)
    op.wrench(0.0, Z, Z)  # the master ticks before the first sample
    assert op.deliver(payload(0, clock.t, (0, 0, 4.0)), clock.t)
    received = clock.t
    # first sample ramps in over deadman_ramp_s: no jump from zero
    clock.t += 0.002
    first = op.wrench(0.0, Z, Z).force[2]
    assert 0.0 < first <= 4.0 * 0.002 / 0.1 + 1e-12
    ramped_in(op, clock, ticks=50)  # 0.1 s later: held at full
    assert op.wrench(0.0, Z, Z).force[2] == pytest.approx(4.0)
    assert op.state == "live"
    # no fresh input: full until T - R, then a linear ramp to zero at T
    clock.t = received + 0.25
    assert op.wrench(0.0, Z, Z).force[2] == pytest.approx(2.0)
    assert op.state == "fading"
    clock.t = received + 0.3 + 1e-9  # (float rounding of the sum)
    assert op.wrench(0.0, Z, Z).force[2] == 0.0
    assert op.state == "deadman"
    # a new sample ramps in again from zero
    clock.t += 0.01
    op.deliver(payload(1, clock.t, (0, 0, 4.0)), clock.t)
    clock.t += 0.002
    # 12 ms since the last tick at a ramp of 1/R per second
    assert op.wrench(0.0, Z, Z).force[2] == pytest.approx(4.0 * 0.012 / 0.1)


def test_scale_mask_and_limits() -> None:
    clock = Clock()
    c = cfg(scale=2.0, axis_mask=(0, 0, 1, 0, 0, 1), max_force_n=10.0, max_torque_nm=1.0)
    op = LiveOperator(c, "s1", clock)
    op.deliver(payload(0, clock.t, (3.0, -3.0, 4.0), (1.0, 1.0, 0.2)), clock.t)
    ramped_in(op, clock)
    op.deliver(payload(1, clock.t, (3.0, -3.0, 4.0), (1.0, 1.0, 0.2)), clock.t)
    w = op.wrench(0.0, Z, Z)
    np.testing.assert_allclose(w.force, [0.0, 0.0, 8.0])
    np.testing.assert_allclose(w.torque, [0.0, 0.0, 0.4])
    op.deliver(payload(2, clock.t, (0.0, 0.0, 100.0), (0, 0, -50.0)), clock.t)
    w = op.wrench(0.0, Z, Z)
    np.testing.assert_allclose(w.force, [0.0, 0.0, 10.0])
    np.testing.assert_allclose(w.torque, [0.0, 0.0, -1.0])


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            FORCE,
            FORCE,
            FORCE,
            st.floats(-0.5, 0.5),  # sender time offset (s)
            st.floats(0.0, 0.05),  # time to the next tick (s)
        ),
        max_size=40,
    )
)
def test_applied_wrench_never_exceeds_the_limits(rows: list[tuple[float, ...]]) -> None:
    clock = Clock()
    op = LiveOperator(cfg(max_force_n=7.0, max_torque_nm=0.5), "s1", clock)
    for seq, (fx, fy, fz, offset, dt) in enumerate(rows):
        op.deliver(payload(seq, clock.t + offset, (fx, fy, fz), (fz, fx, fy)), clock.t)
        clock.t += dt
        w = op.wrench(0.0, Z, Z)
        assert np.all(np.isfinite(w.force)) and np.all(np.isfinite(w.torque))
        assert np.linalg.norm(w.force) <= 7.0 + 1e-9
        assert np.linalg.norm(w.torque) <= 0.5 + 1e-9
        assert 0.0 <= op.gain <= 1.0


def test_limit_norm() -> None:
    np.testing.assert_allclose(limit_norm(np.array([3.0, 4.0, 0.0]), 2.5), [1.5, 2.0, 0.0])
    np.testing.assert_allclose(limit_norm(np.array([0.3, 0.4, 0.0]), 2.5), [0.3, 0.4, 0.0])


def test_config_keys_and_their_errors() -> None:
    sc = load_scenario("paper-experiment", ["operator.profile=live"])
    assert sc.operator.profile == "live" and sc.operator.source == "any"
    assert sc.operator.axis_mask == (1.0,) * 6
    with pytest.raises(ConfigError, match=r"operator.deadman_ramp_s = 0.5: must be in \[0, "):
        cfg(deadman_ramp_s=0.5)
    with pytest.raises(ConfigError, match=r"operator\.source"):
        cfg(source="a b")
    with pytest.raises(ConfigError, match=r"operator.max_force_n = -1.0"):
        cfg(max_force_n=-1.0)
    with pytest.raises(ConfigError, match=r"operator\.axis_mask"):
        load_scenario("paper-experiment", ["operator.axis_mask=[0, 0, 2, 0, 0, 0]"])
    assert math.isinf(LiveOperator(cfg(), "s1", Clock()).received_wall_s)
