"""Bounded statistics of unbounded streams (issue 14, defect 6)."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.math.reservoir import Reservoir


def test_empty_reservoir_is_nan() -> None:
    r = Reservoir(16)
    stats = r.stats()
    assert stats["count"] == 0 and all(math.isnan(stats[k]) for k in ("median", "p99", "max"))
    assert not r


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=200))
def test_below_capacity_the_quantiles_are_exact(xs: list[float]) -> None:
    r = Reservoir(256)
    for x in xs:
        r.add(x)
    assert r.count == len(xs) and r.min == min(xs) and r.max == max(xs) and r.last == xs[-1]
    assert r.quantile(0.5) == pytest.approx(float(np.quantile(xs, 0.5)))
    assert r.quantile(0.99) == pytest.approx(float(np.quantile(xs, 0.99)))


def test_quantiles_of_a_long_stream_are_within_the_rank_error() -> None:
    rng = np.random.default_rng(3)
    xs = rng.exponential(0.54, 200_000)  # a delay-like, skewed stream
    r = Reservoir(8192, seed=1)
    for x in xs:
        r.add(float(x))
    for q in (0.5, 0.99):
        rank = float(np.mean(xs <= r.quantile(q)))  # where the estimate falls in the truth
        assert abs(rank - q) < 4 * math.sqrt(q * (1 - q) / 8192)
    assert r.max == xs.max() and r.count == xs.size


def test_memory_stays_flat_however_many_samples() -> None:
    r = Reservoir(1024)
    for k in range(5000):
        r.add(float(k))
    tracemalloc.start()
    base = tracemalloc.take_snapshot()
    for k in range(200_000):
        r.add(float(k))
    grown = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(base, "filename"))
    tracemalloc.stop()
    assert grown < 20_000  # bytes: a list of 200k floats would be 6 MB


def test_capacity_must_be_positive() -> None:
    with pytest.raises(ValueError, match="capacity"):
        Reservoir(0)
