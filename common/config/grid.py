"""Sweep grids: ``--grid KEY=a,b,c`` or ``KEY=start:stop:step`` parsed into typed axes.

A grid axis is a config override that takes several values; the sweep (``common.app.sweep``)
runs one point per combination and its plots (``common.record.sweep_plots``) label axes with
:func:`format_value`.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from zenoh_teleop.common.config import ConfigError

MAX_AXIS_VALUES = 10_000
_RANGE_TOL = 1e-9  # in steps: 0:1.5:0.1 includes 1.5 although 15 * 0.1 != 1.5 in floats


class SweepError(ConfigError):
    """A bad ``--grid``, a conflicting option, or a sweep folder that is in use."""


# --------------------------------------------------------------------------- grid parsing


@dataclass(frozen=True)
class GridAxis:
    """One ``--grid``: a config key ``section.key`` and the values it takes, in order."""

    key: str
    values: tuple[Any, ...]

    def __post_init__(self) -> None:
        if not self.values:
            raise SweepError(f"--grid {self.key}: has no values")
        if len(self.values) > MAX_AXIS_VALUES:
            raise SweepError(
                f"--grid {self.key}: {len(self.values)} values; at most {MAX_AXIS_VALUES}"
            )
        for i, v in enumerate(self.values):
            if v in self.values[:i]:
                raise SweepError(f"--grid {self.key}: value {format_value(v)} appears twice")

    @property
    def numeric(self) -> bool:
        """True if every value is a number (not a bool): the axis can be a plot axis."""
        return all(is_number(v) for v in self.values)


def is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _toml_value(text: str) -> Any:
    return tomllib.loads(f"v = {text}")["v"]


def _number(text: str) -> int | float | None:
    """A TOML number (or a Python float literal such as ``.5``), else None."""
    try:
        value = _toml_value(text)
    except tomllib.TOMLDecodeError:
        try:
            return float(text)
        except ValueError:
            return None
    return value if is_number(value) else None


def _range_values(key: str, parts: Sequence[str]) -> tuple[Any, ...]:
    a, b, step = (_number(p) for p in parts)
    assert a is not None and b is not None and step is not None
    where = f"--grid {key}={':'.join(parts)}"
    if step == 0 or not all(math.isfinite(x) for x in (a, b, step)):
        raise SweepError(f"{where}: start, stop and step must be finite numbers, step != 0")
    span = (b - a) / step
    if span < -_RANGE_TOL:
        raise SweepError(f"{where}: step {step} never reaches {b} from {a}")
    n = math.floor(span + _RANGE_TOL) + 1
    if n > MAX_AXIS_VALUES:
        raise SweepError(f"{where}: {n} values; at most {MAX_AXIS_VALUES}")
    if all(isinstance(x, int) for x in (a, b, step)):
        return tuple(int(a + i * step) for i in range(n))
    return tuple(float(f"{a + i * step:.12g}") for i in range(n))


def _list_values(key: str, rhs: str) -> tuple[Any, ...]:
    try:
        return tuple(_toml_value(f"[{rhs}]"))
    except tomllib.TOMLDecodeError:
        pass
    if any(c in rhs for c in "[]{}"):  # a bare-word split would cut arrays apart
        raise SweepError(f"--grid {key}={rhs}: not a valid TOML value list")
    values = []
    for item in rhs.split(","):
        word = item.strip()
        if not word:
            raise SweepError(f"--grid {key}={rhs}: empty value in the list")
        try:
            values.append(_toml_value(word))
        except tomllib.TOMLDecodeError:
            values.append(word)  # a bare word is a string, as in --set
    return tuple(values)


def parse_grid(text: str) -> GridAxis:
    """Parse one ``--grid`` argument (syntax in the module docstring).

    >>> parse_grid("link.m2s_delay_s=0:0.3:0.1").values
    (0.0, 0.1, 0.2, 0.3)
    >>> parse_grid("control.attitude=bilateral,coordination").values
    ('bilateral', 'coordination')
    """
    if "=" not in text:
        raise SweepError(f"--grid {text!r}: expected section.key=values")
    lhs, rhs = (s.strip() for s in text.split("=", 1))
    parts = lhs.split(".")
    if len(parts) != 2 or not all(p.strip() for p in parts):
        raise SweepError(f"--grid {text!r}: the key must be section.key (one key per --grid)")
    if not rhs:
        raise SweepError(f"--grid {text!r}: no values after '='")
    pieces = rhs.split(":")
    if len(pieces) > 1 and all(_number(p.strip()) is not None for p in pieces):
        if len(pieces) != 3:
            raise SweepError(f"--grid {text!r}: a range is start:stop:step")
        return GridAxis(lhs, _range_values(lhs, [p.strip() for p in pieces]))
    return GridAxis(lhs, _list_values(lhs, rhs))


def format_value(value: Any) -> str:
    """A grid value as text: bare strings as they are, everything else as a TOML literal."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    return str(value)


def toml_literal(value: Any) -> str:
    return json.dumps(value) if isinstance(value, str) else format_value(value)
