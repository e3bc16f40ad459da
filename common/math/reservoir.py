"""Bounded-memory statistics of an unbounded stream of samples (delays, timing errors).

:class:`Reservoir` keeps a uniform random sample of fixed size (Vitter's algorithm R) plus
the exact count, minimum, maximum and last value, so a run of any length keeps its median and
p99 estimates in constant memory. With ``capacity`` n the rank error of a quantile estimate is
about ``sqrt(q (1 - q) / n)`` (for the p99 and n = 8192: 0.1 percentile points); below
``capacity`` samples the quantiles are exact. Units are whatever the caller adds.
"""

from __future__ import annotations

import math
import random

import numpy as np


class Reservoir:
    """Fixed-size uniform sample of a stream with exact count, min, max and last."""

    def __init__(self, capacity: int = 8192, seed: int = 0) -> None:
        if capacity < 1:
            raise ValueError(f"Reservoir.capacity = {capacity}: must be >= 1")
        self.capacity = capacity
        self._rng = random.Random(seed)
        self._sample = np.empty(capacity, dtype=np.float64)
        self.count = 0
        self.min = math.inf
        self.max = -math.inf
        self.last = math.nan

    def add(self, x: float) -> None:
        """Add one sample (O(1), no allocation)."""
        n = self.count
        self.count = n + 1
        self.last = x
        self.min = min(self.min, x)
        self.max = max(self.max, x)
        if n < self.capacity:
            self._sample[n] = x
        else:
            j = self._rng.randrange(n + 1)
            if j < self.capacity:
                self._sample[j] = x

    def __len__(self) -> int:
        return self.count

    def __bool__(self) -> bool:
        return self.count > 0

    def quantile(self, q: float) -> float:
        """Estimate of the ``q`` quantile (0..1); NaN when empty."""
        if self.count == 0:
            return math.nan
        kept = self._sample[: min(self.count, self.capacity)]
        return float(np.quantile(kept, q))

    def stats(self, scale: float = 1.0) -> dict[str, float]:
        """``median``, ``p99``, ``max`` (times ``scale``) and ``count``; NaNs when empty."""
        empty = self.count == 0
        return {
            "median": self.quantile(0.5) * scale,
            "p99": self.quantile(0.99) * scale,
            "max": math.nan if empty else self.max * scale,
            "count": self.count,
        }
