"""RateLoop on a fake clock: exact deadlines, no drift, overruns, catch-up and re-phasing."""

from __future__ import annotations

import random

import pytest

from zenoh_teleop.common.runtime.rate import RateConfigError, RateLoop


class FakeClock:
    """A clock that only moves when slept on or told to (``work``).

    ``slack_s`` is added to every positive sleep (like Linux timer slack); ``poll_s`` is how far a
    ``sleep(0)`` moves the clock (one poll of a spin loop).
    """

    def __init__(self, start: float = 100.0, slack_s: float = 0.0, poll_s: float = 0.0) -> None:
        self.t = start
        self.slack_s = slack_s
        self.poll_s = poll_s
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, duration: float) -> None:
        assert duration >= 0.0, "RateLoop asked for a negative sleep"
        self.sleeps.append(duration)
        self.t += duration + self.slack_s if duration > 0.0 else self.poll_s

    def work(self, duration: float) -> None:
        self.t += duration


def make_loop(clock: FakeClock, period: float = 1.0, **kwargs: object) -> RateLoop:
    return RateLoop(period, clock=clock, sleep=clock.sleep, **kwargs)  # type: ignore[arg-type]


def test_wakes_exactly_on_each_deadline() -> None:
    clock = FakeClock(start=10.0)
    loop = make_loop(clock, period=0.25)
    wakes = []
    for _ in range(8):
        clock.work(0.1)
        loop.wait()
        wakes.append(clock.t)
    assert wakes == pytest.approx([10.0 + 0.25 * k for k in range(1, 9)], abs=1e-12)
    stats = loop.stats
    assert stats.ticks == 8
    assert stats.overruns == 0
    assert stats.overrun_frac == 0.0
    assert stats.achieved_rate_hz == pytest.approx(4.0)
    assert stats.lateness_max_s == pytest.approx(0.0, abs=1e-12)


def test_no_drift_over_1e5_ticks_with_random_work() -> None:
    period = 0.002
    clock = FakeClock(start=12345.678)
    loop = make_loop(clock, period=period)
    start = clock.t
    rng = random.Random(7)
    n = 100_000
    for _ in range(n):
        clock.work(rng.uniform(0.0, 0.9 * period))
        loop.wait()
    # Accumulating "next += period" drifts by ~1e-9 s here; absolute deadlines do not.
    assert clock.t == pytest.approx(start + n * period, abs=1e-12)
    assert loop.deadline == pytest.approx(start + (n + 1) * period, abs=1e-12)
    stats = loop.stats
    assert stats.ticks == n
    assert stats.overruns == 0
    assert stats.achieved_rate_hz == pytest.approx(1.0 / period, rel=1e-9)


def test_short_overrun_is_counted_and_schedule_kept() -> None:
    clock = FakeClock(start=0.0)
    loop = make_loop(clock)
    for _ in range(5):
        loop.wait()
    clock.work(1.5)  # tick 6 overruns its deadline (6.0) by 0.5 s
    loop.wait()
    assert clock.t == pytest.approx(6.5)  # returned at once, no sleep
    loop.wait()
    assert clock.t == pytest.approx(7.0)  # back on the original grid
    stats = loop.stats
    assert stats.overruns == 1
    assert stats.rephases == 0
    assert stats.lateness_max_s == pytest.approx(0.5)
    assert stats.overrun_frac == pytest.approx(1 / 7)


def test_overrun_within_max_catch_up_bursts_back_onto_the_grid() -> None:
    clock = FakeClock(start=0.0)
    loop = make_loop(clock, max_catch_up=2)
    loop.wait()  # t = 1
    clock.work(2.5)  # t = 3.5: deadline 2 missed by 1.5 (one whole period)
    loop.wait()  # deadline 2: late, returns at once
    assert clock.t == pytest.approx(3.5)
    loop.wait()  # deadline 3: still late, returns at once (the burst)
    assert clock.t == pytest.approx(3.5)
    loop.wait()  # deadline 4: sleeps
    assert clock.t == pytest.approx(4.0)
    stats = loop.stats
    assert (stats.overruns, stats.rephases, stats.skipped_periods) == (2, 0, 0)


def test_overrun_beyond_max_catch_up_rephases_instead_of_bursting() -> None:
    clock = FakeClock(start=0.0)
    loop = make_loop(clock, max_catch_up=2)
    loop.wait()  # t = 1
    clock.work(10.25)  # t = 11.25: deadline 2 missed by 9.25 -> 9 whole periods
    loop.wait()
    assert clock.t == pytest.approx(11.25)
    assert loop.deadline == pytest.approx(12.25)  # new phase, one period after now
    loop.wait()
    assert clock.t == pytest.approx(12.25)
    loop.wait()
    assert clock.t == pytest.approx(13.25)
    stats = loop.stats
    assert (stats.overruns, stats.rephases, stats.skipped_periods) == (1, 1, 9)


def test_max_catch_up_zero_rephases_on_any_whole_missed_period() -> None:
    clock = FakeClock(start=0.0)
    loop = make_loop(clock, max_catch_up=0)
    clock.work(2.5)  # deadline 1 missed by 1.5
    loop.wait()
    assert loop.deadline == pytest.approx(3.5)
    assert loop.stats.rephases == 1


def test_spin_trims_timer_slack_from_the_wakeup() -> None:
    period, slack = 0.002, 80e-6

    def lateness(spin_s: float) -> float:
        clock = FakeClock(start=0.0, slack_s=slack, poll_s=1e-6)
        loop = make_loop(clock, period=period, spin_s=spin_s)
        for _ in range(50):
            loop.wait()
        return loop.stats.lateness_median_s

    assert lateness(0.0) == pytest.approx(slack)
    assert lateness(150e-6) <= 1e-6 + 1e-12


def test_spin_yields_with_zero_sleeps_not_a_busy_loop() -> None:
    clock = FakeClock(start=0.0, slack_s=0.0, poll_s=10e-6)
    loop = make_loop(clock, period=0.002, spin_s=100e-6)
    loop.wait()
    assert clock.sleeps[0] == pytest.approx(0.002 - 100e-6)
    assert clock.sleeps[1:] == [0.0] * 10


def test_stats_percentiles_of_lateness() -> None:
    clock = FakeClock(start=0.0)
    loop = make_loop(clock)
    # 100 ticks: 99 on time, one 0.3 s late
    for k in range(100):
        if k == 50:
            clock.work(1.3)
        loop.wait()
    stats = loop.stats
    assert stats.lateness_median_s == pytest.approx(0.0, abs=1e-12)
    assert stats.lateness_p99_s == pytest.approx(0.0, abs=1e-12)
    assert stats.lateness_max_s == pytest.approx(0.3)


def test_reset_restarts_schedule_and_stats() -> None:
    clock = FakeClock(start=0.0)
    loop = make_loop(clock)
    clock.work(5.5)
    loop.wait()
    assert loop.stats.overruns == 1
    clock.work(100.0)
    loop.reset()
    assert loop.stats.ticks == 0
    loop.wait()
    assert clock.t == pytest.approx(106.5)
    assert loop.stats.overruns == 0


def test_empty_stats() -> None:
    stats = make_loop(FakeClock()).stats
    assert stats.ticks == 0
    assert stats.achieved_rate_hz == 0.0
    assert stats.overrun_frac == 0.0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"period_s": 0.0}, "period_s"),
        ({"period_s": float("nan")}, "period_s"),
        ({"period_s": 0.002, "max_catch_up": -1}, "max_catch_up"),
        ({"period_s": 0.002, "spin_s": 0.002}, "spin_s"),
        ({"period_s": 0.002, "spin_s": -1e-6}, "spin_s"),
        ({"period_s": 0.002, "window": 0}, "window"),
    ],
)
def test_invalid_parameters_name_the_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(RateConfigError, match=field):
        RateLoop(**kwargs)  # type: ignore[arg-type]
    assert issubclass(RateConfigError, ValueError)
