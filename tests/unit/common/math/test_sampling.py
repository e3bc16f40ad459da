"""DueGate: the samples of a stream kept at a lower rate."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from zenoh_teleop.common.math.sampling import DueGate


@given(
    st.floats(1.0, 50.0),  # kept rate, Hz
    st.integers(2, 20),  # samples per kept period
    st.floats(0.0, 100.0),  # start time, s
)
def test_a_regular_stream_is_kept_at_the_rate(rate_hz: float, per: int, t0: float) -> None:
    gate = DueGate(rate_hz)
    dt = 1.0 / (rate_hz * per)
    n = 10 * per  # 10 kept periods
    kept = [k for k in range(n) if gate.take(t0 + k * dt)]
    assert kept[0] == 0
    assert len(kept) == pytest.approx(10, abs=1)


def test_a_late_sample_does_not_make_the_next_come_early() -> None:
    gate = DueGate(10.0)
    assert gate.take(0.0)
    assert gate.take(0.29)  # late by 0.19 s
    assert not gate.take(0.30)  # at least half a period after the late one
    assert gate.take(0.34)


@pytest.mark.parametrize("rate", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_rate_is_refused(rate: float) -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        DueGate(rate)
