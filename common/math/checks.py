"""Small value checks shared by the validated dataclasses of several modules.

Each module raises its own error class with its own wording; these are the predicates and
the range text they share, so "finite, within [lo, hi] or (lo, hi]" is written once.
"""

from __future__ import annotations

import math
from typing import TypeGuard


def is_finite_real(value: object) -> TypeGuard[int | float]:
    """True for a finite int or float that is not a bool (``True`` is an int in Python)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def in_range(value: float, lo: float, hi: float, lo_open: bool = False) -> bool:
    """``value`` finite and in ``[lo, hi]``, or in ``(lo, hi]`` with ``lo_open`` (NaN: False)."""
    return math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi


def range_text(lo: float, hi: float, lo_open: bool = False) -> str:
    """The interval as error messages write it: ``[lo, hi]`` or ``(lo, hi]``."""
    return f"{'(' if lo_open else '['}{lo}, {hi}]"


def finite_floats(value: object, n: int | None = None) -> list[float] | None:
    """``value`` as floats if it is a list of finite reals (of length ``n``, if given), else
    None: the check of a decoded wire message's number arrays."""
    if not isinstance(value, list) or (n is not None and len(value) != n):
        return None
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
        return None
    floats = [float(x) for x in value]
    return floats if all(math.isfinite(x) for x in floats) else None
