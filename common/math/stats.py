"""Sample statistics reported by runs and benchmarks: median and 99th percentile.

One definition everywhere (numpy's linear-interpolation percentile); an empty sample gives NaN,
never an exception, so a run that measured nothing still writes its report.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np


def median_p99(samples: Iterable[float], scale: float = 1.0) -> tuple[float, float]:
    """``(median, p99)`` of ``samples`` times ``scale`` (e.g. 1e3 for s -> ms); NaN if empty."""
    a = np.fromiter(samples, dtype=float) if not isinstance(samples, np.ndarray) else samples
    if a.size == 0:
        return math.nan, math.nan
    median, p99 = np.percentile(np.asarray(a, dtype=float) * scale, [50.0, 99.0])
    return float(median), float(p99)


def median_p99_dict(
    samples: Iterable[float], scale: float = 1.0, suffix: str = ""
) -> dict[str, float]:
    """``{"median<suffix>": ..., "p99<suffix>": ...}`` of :func:`median_p99`."""
    median, p99 = median_p99(samples, scale)
    return {f"median{suffix}": median, f"p99{suffix}": p99}
