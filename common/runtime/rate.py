"""Fixed-period loop pacing on a monotonic clock, with absolute deadlines (no drift).

Deadlines are ``origin + k * period`` for integer ``k``, so rounding never accumulates: after
10^5 ticks the schedule is where it should be to the last bit of a float.

Lateness policy. ``wait()`` called after its deadline counts an overrun and returns at once.
If no more than ``max_catch_up`` whole periods were missed, the schedule is kept: the next
waits return immediately until the loop is back on its deadlines (a short burst, so a
simulated clock stepping ``period`` per tick stays level with wall time). Beyond that the loop
re-phases: the schedule restarts one period after now and the missed deadlines are skipped
(counted in ``skipped_periods``), because a long burst of back-to-back ticks would hog the CPU
the other processes need.

Precise sleep. ``time.sleep`` on Linux wakes 50-150 µs late (timer slack plus scheduling); on
this 2-core machine, shared by master, slave and link at 500 Hz, spinning costs CPU the other
processes need, so ``spin_s`` defaults to 0 (sleep straight to the deadline). With
``spin_s > 0`` the loop sleeps until ``spin_s`` before the deadline and then polls the clock,
yielding the GIL with ``sleep(0)`` between polls so Zenoh callback threads still run.

Units: seconds on the injected clock; rates in Hz.
"""

from __future__ import annotations

import collections
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

from zenoh_teleop.common.config.errors import ConfigError


class RateConfigError(ConfigError):
    """A RateLoop parameter is outside its allowed range."""


@dataclass(frozen=True)
class RateStats:
    """Pacing statistics since construction or the last ``reset()``.

    ``lateness_*_s`` (s) is how long after its deadline each ``wait()`` returned; median and p99
    cover the most recent ``window`` ticks, the max all of them. ``achieved_rate_hz`` is ticks per
    second of clock time since the start.
    """

    ticks: int
    overruns: int
    overrun_frac: float
    rephases: int
    skipped_periods: int
    achieved_rate_hz: float
    lateness_median_s: float
    lateness_p99_s: float
    lateness_max_s: float


class RateLoop:
    """Paces a loop at a fixed period on a monotonic clock with absolute deadlines (no drift).

    Use: ``loop = RateLoop(0.002)`` right before the loop (the first deadline is one period after
    construction, or after ``reset()``), then ``tick(); loop.wait()`` in the loop.
    """

    def __init__(
        self,
        period_s: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        max_catch_up: int = 2,
        spin_s: float = 0.0,
        window: int = 65536,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise RateConfigError(f"period_s: {period_s!r} s must be finite and > 0")
        if not (isinstance(max_catch_up, int) and max_catch_up >= 0):
            raise RateConfigError(f"max_catch_up: {max_catch_up!r} must be an int >= 0")
        if not (math.isfinite(spin_s) and 0.0 <= spin_s < period_s):
            raise RateConfigError(f"spin_s: {spin_s!r} s must be in [0, period_s={period_s})")
        if not (isinstance(window, int) and window >= 1):
            raise RateConfigError(f"window: {window!r} must be an int >= 1")
        self.period_s = period_s
        self.max_catch_up = max_catch_up
        self.spin_s = spin_s
        self._clock = clock
        self._sleep = sleep
        self._lateness: collections.deque[float] = collections.deque(maxlen=window)
        self.reset()

    def reset(self) -> None:
        """Restart the schedule one period from now and clear the statistics."""
        now = self._clock()
        self._start = now
        self._last = now
        self._origin = now
        self._k = 1
        self._ticks = 0
        self._overruns = 0
        self._rephases = 0
        self._skipped = 0
        self._max_lateness = 0.0
        self._lateness.clear()

    @property
    def deadline(self) -> float:
        """The next deadline (s on the loop's clock)."""
        return self._origin + self._k * self.period_s

    def wait(self) -> None:
        """Sleep until the next deadline; if already past it, count an overrun (see module doc)."""
        deadline = self.deadline
        now = self._clock()
        if now < deadline:
            self._sleep_until(deadline, now)
            now = self._clock()
            self._k += 1
        elif now == deadline:
            self._k += 1
        else:
            self._overruns += 1
            missed = int((now - deadline) // self.period_s)
            if missed > self.max_catch_up:
                self._rephases += 1
                self._skipped += missed
                self._origin = now
                self._k = 1
            else:
                self._k += 1
        lateness = now - deadline
        self._lateness.append(lateness)
        self._max_lateness = max(self._max_lateness, lateness)
        self._ticks += 1
        self._last = now

    def _sleep_until(self, deadline: float, now: float) -> None:
        coarse = deadline - now - self.spin_s
        if coarse > 0.0:
            self._sleep(coarse)
        if self.spin_s > 0.0:
            while self._clock() < deadline:
                self._sleep(0.0)

    @property
    def stats(self) -> RateStats:
        """Statistics since construction or the last ``reset()``."""
        ticks = self._ticks
        elapsed = self._last - self._start
        if self._lateness:
            ordered = sorted(self._lateness)
            median = statistics.median(ordered)
            p99 = ordered[max(0, math.ceil(0.99 * len(ordered)) - 1)]
        else:
            median = p99 = 0.0
        return RateStats(
            ticks=ticks,
            overruns=self._overruns,
            overrun_frac=self._overruns / ticks if ticks else 0.0,
            rephases=self._rephases,
            skipped_periods=self._skipped,
            achieved_rate_hz=ticks / elapsed if elapsed > 0.0 else 0.0,
            lateness_median_s=median,
            lateness_p99_s=p99,
            lateness_max_s=self._max_lateness,
        )
