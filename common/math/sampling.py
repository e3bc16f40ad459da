"""Which samples of a stream to keep at a lower rate (viewer streams, decimation). Units: s."""

from __future__ import annotations

import math


class DueGate:
    """``due(t)`` is true for the first sample at or after each slot of a ``1/rate_hz`` grid
    of the samples' clock (s); a late sample never makes the next one come early (the next
    slot is at least half a period later)."""

    def __init__(self, rate_hz: float) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz={rate_hz!r}: must be a finite number > 0 Hz")
        self.period_s = 1.0 / rate_hz
        self._next_s = -math.inf

    def due(self, t_s: float) -> bool:
        return t_s + 1e-9 >= self._next_s

    def take(self, t_s: float) -> bool:
        """Whether ``t_s`` is due; if so, the next slot is booked."""
        if not self.due(t_s):
            return False
        if math.isinf(self._next_s):  # the first sample starts the grid
            self._next_s = t_s + self.period_s
        else:
            self._next_s = max(self._next_s + self.period_s, t_s + 0.5 * self.period_s)
        return True
