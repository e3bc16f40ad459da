"""Tests of zenoh_teleop.netem.delay_line: order, ties, boundaries and next_due."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from zenoh_teleop.netem.delay_line import DelayLine


def test_pops_in_delivery_time_order() -> None:
    line: DelayLine[str] = DelayLine()
    for t, name in [(0.3, "c"), (0.1, "a"), (0.2, "b")]:
        line.push(t, name)
    assert line.pop_due(1.0) == ["a", "b", "c"]


def test_equal_times_keep_push_order_without_comparing_payloads() -> None:
    line: DelayLine[dict[str, int]] = DelayLine()
    payloads = [{"i": i} for i in range(5)]
    for p in payloads:
        line.push(1.0, p)  # dicts are not orderable: a tie compared by payload would raise
    assert line.pop_due(1.0) == payloads


def test_pop_due_is_inclusive_and_leaves_future_items() -> None:
    line: DelayLine[int] = DelayLine()
    line.push(0.5, 1)
    line.push(0.5000001, 2)
    line.push(2.0, 3)
    assert line.pop_due(0.4999) == []
    assert line.pop_due(0.5) == [1]
    assert len(line) == 2
    assert line.next_due_s() == 0.5000001
    assert line.pop_due(1.0) == [2]
    assert line.next_due_s() == 2.0
    assert line.pop_due(2.0) == [3]
    assert len(line) == 0
    assert line.next_due_s() is None


def test_next_due_tracks_earliest_after_pushes() -> None:
    line: DelayLine[str] = DelayLine()
    assert line.next_due_s() is None
    line.push(5.0, "late")
    assert line.next_due_s() == 5.0
    line.push(1.0, "early")
    assert line.next_due_s() == 1.0
    assert len(line) == 2


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_rejects_non_finite_times(bad: float) -> None:
    line: DelayLine[int] = DelayLine()
    with pytest.raises(ValueError, match="deliver_at_s"):
        line.push(bad, 0)
    assert len(line) == 0


@given(st.lists(st.floats(min_value=-1e6, max_value=1e6), max_size=60), st.floats(-1e6, 1e6))
def test_matches_a_stable_sort(times: list[float], cut: float) -> None:
    line: DelayLine[int] = DelayLine()
    for i, t in enumerate(times):
        line.push(t, i)
    expected = [i for i, _ in sorted(enumerate(times), key=lambda it: it[1])]
    early = line.pop_due(cut)
    assert early == [i for i in expected if times[i] <= cut]
    assert early + line.pop_due(math.inf) == expected
