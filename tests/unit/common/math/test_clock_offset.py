"""Tests of common.math.clock_offset: the four-timestamp formulas and the clock filter."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from zenoh_teleop.common.math.clock_offset import (
    AppliedOffset,
    ClockOffsetEstimator,
    OffsetEstimate,
    corrected_delay_s,
    ntp_sample,
)

offsets = st.floats(-1e4, 1e4, allow_nan=False)
legs = st.floats(0.0, 0.5, allow_nan=False)


def exchange(theta: float, t1: float, up: float, turn: float, down: float) -> tuple[float, ...]:
    """Timestamps of an exchange with peer clock = ours + ``theta`` and the given legs (s)."""
    t2 = t1 + up + theta
    t3 = t2 + turn
    t4 = t1 + up + turn + down
    return t1, t2, t3, t4


@given(theta=offsets, up=legs, turn=st.floats(0.0, 0.01), down=legs)
def test_the_true_offset_lies_within_half_the_round_trip(
    theta: float, up: float, turn: float, down: float
) -> None:
    sample = ntp_sample(*exchange(theta, 1000.0, up, turn, down))
    assert sample.delay_s == pytest.approx(up + down, abs=1e-6)
    assert abs(sample.offset_s - theta) <= sample.delay_s / 2 + 1e-6


@given(theta=offsets, leg=legs)
def test_a_symmetric_path_gives_the_offset_exactly(theta: float, leg: float) -> None:
    assert ntp_sample(*exchange(theta, 50.0, leg, 0.001, leg)).offset_s == pytest.approx(
        theta, abs=1e-6
    )


def test_the_filter_takes_the_least_queued_exchange() -> None:
    est = ClockOffsetEstimator(window=4)
    assert est.estimate() is None
    for t1, up, down in ((0.0, 0.05, 0.001), (1.0, 0.0005, 0.0005), (2.0, 0.001, 0.09)):
        assert est.add(*exchange(0.25, t1, up, 0.0, down))
    got = est.estimate()
    assert got is not None
    assert got.offset_s == pytest.approx(0.25, abs=1e-9)
    assert got.uncertainty_s == pytest.approx(0.0005, abs=1e-9)
    assert got.samples == 3


def test_the_window_forgets_old_exchanges() -> None:
    est = ClockOffsetEstimator(window=2)
    est.add(*exchange(1.0, 0.0, 0.0001, 0.0, 0.0001))  # best, but pushed out below
    est.add(*exchange(2.0, 1.0, 0.01, 0.0, 0.01))
    est.add(*exchange(2.0, 2.0, 0.02, 0.0, 0.02))
    got = est.estimate()
    assert got is not None and got.offset_s == pytest.approx(2.0)


@pytest.mark.parametrize(
    "stamps",
    [
        (0.0, math.nan, 0.0, 0.1),
        (0.0, 5.0, 5.0, -0.1),  # negative round trip
        (0.0, 5.0, 5.0, 2.0),  # round trip 2 s > max_delay_s
        (0.0, 5.0, 4.0, 0.1),  # the peer replied before it received
    ],
)
def test_impossible_exchanges_are_refused(stamps: tuple[float, float, float, float]) -> None:
    est = ClockOffsetEstimator(max_delay_s=1.0)
    assert not est.add(*stamps)
    assert est.refused == 1 and est.estimate() is None


def test_a_delay_measured_against_an_offset_clock_is_corrected() -> None:
    # the peer's clock is 0.25 s ahead: its stamps make our measurement 0.25 s short
    true_delay, theta = 0.54, 0.25
    measured = true_delay - theta
    assert corrected_delay_s(measured, theta) == pytest.approx(true_delay)


def test_applied_offset_takes_the_first_good_estimate_then_slews() -> None:
    gate = AppliedOffset(max_uncertainty_s=0.05, max_step_s=0.01)
    assert math.isnan(gate.update(OffsetEstimate(6.0, 0.2, 1)))  # too uncertain: refused
    assert gate.refused == 1
    assert gate.update(OffsetEstimate(6.0, 0.001, 2)) == 6.0  # hosts seconds apart: at once
    # one wrong exchange claiming 0 s moves the applied offset by one step only
    assert gate.update(OffsetEstimate(0.0, 0.0001, 3)) == pytest.approx(5.99)
    assert gate.slewed == 1
    assert gate.update(OffsetEstimate(5.995, 0.001, 4)) == pytest.approx(5.995)  # small: taken
    assert math.isfinite(gate.update(OffsetEstimate(math.nan, 0.001, 5)))
    assert gate.refused == 2


@given(st.lists(st.floats(-10.0, 10.0), min_size=1, max_size=50))
def test_applied_offset_never_moves_more_than_one_step_after_the_first(
    offsets: list[float],
) -> None:
    gate = AppliedOffset(max_uncertainty_s=0.05, max_step_s=0.01)
    previous = gate.update(OffsetEstimate(offsets[0], 0.0, 1))
    for k, off in enumerate(offsets[1:], start=2):
        applied = gate.update(OffsetEstimate(off, 0.0, k))
        assert abs(applied - previous) <= 0.01 + 1e-12
        previous = applied
