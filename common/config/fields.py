"""Typed config fields with allowed ranges, and the section base that validates them.

A field is a dataclass field whose metadata holds its allowed range (``lo``/``hi``) or
choices and a one-line description; :class:`Section` checks every field in ``__post_init__``
and builds a section from a TOML table. Every error is a :class:`ConfigError` naming the key,
the value and what is allowed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import MISSING, field, fields, replace
from typing import Any, ClassVar

from zenoh_teleop.common.config import input_limits
from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.checks import in_range, range_text

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]


def num_field(lo: float, hi: float, doc: str, default: Any = MISSING, **kw: Any) -> Any:
    """Dataclass field with an allowed closed range [lo, hi] and a one-line description."""
    kwargs: dict[str, Any] = {"metadata": {"lo": lo, "hi": hi, "doc": doc, **kw}}
    if isinstance(default, tuple | list):
        value = tuple(default)
        kwargs["default_factory"] = lambda: value
    else:
        kwargs["default"] = default
    return field(**kwargs)


def choice_field(options: Sequence[str], doc: str, default: str) -> Any:
    return field(default=default, metadata={"choices": tuple(options), "doc": doc})


def _check_number(key: str, value: float, meta: Mapping[str, Any]) -> None:
    lo, hi = meta["lo"], meta["hi"]
    if not in_range(value, lo, hi):
        raise ConfigError(f"{key} = {value!r}: must be a finite number in {range_text(lo, hi)}")


def coerce(key: str, raw: Any, default: Any, meta: Mapping[str, Any]) -> Any:
    """Convert a TOML value to the type of ``default`` and check it against ``meta``."""
    try:
        input_limits.check_plain(key, raw)
    except input_limits.InputError as exc:
        allowed = f"; allowed [{meta['lo']}, {meta['hi']}]" if "lo" in meta else ""
        raise ConfigError(f"{exc}{allowed}") from None
    if "choices" in meta:
        if not isinstance(raw, str) or raw not in meta["choices"]:
            raise ConfigError(f"{key} = {raw!r}: must be one of {', '.join(meta['choices'])}")
        return raw
    if isinstance(default, bool):
        if not isinstance(raw, bool):
            raise ConfigError(f"{key} = {raw!r}: must be true or false")
        return raw
    if isinstance(default, tuple) and meta.get("int_list"):
        if (
            not isinstance(raw, list)
            or not raw
            or not all(isinstance(x, int) and not isinstance(x, bool) for x in raw)
        ):
            raise ConfigError(f"{key} = {raw!r}: must be a non-empty list of integers")
        for x in raw:
            _check_number(key, x, meta)
        return tuple(raw)
    if isinstance(default, tuple) and meta.get("rows"):
        if not isinstance(raw, list) or not all(
            isinstance(r, list) and len(r) == meta["rows"] for r in raw
        ):
            raise ConfigError(f"{key} = {raw!r}: must be a list of [{meta['rows']} numbers] rows")
        rows = []
        for row in raw:
            vals = []
            for x in row:
                if isinstance(x, bool) or not isinstance(x, int | float):
                    raise ConfigError(f"{key} = {raw!r}: entries must be numbers")
                _check_number(key, float(x), meta)
                vals.append(float(x))
            rows.append(tuple(vals))
        return tuple(rows)
    if isinstance(default, tuple):
        n = len(default)
        if isinstance(raw, bool):
            raise ConfigError(f"{key} = {raw!r}: must be a number or a list of {n} numbers")
        if isinstance(raw, int | float):
            values = [float(raw)] * n
        elif isinstance(raw, list) and len(raw) == n:
            values = []
            for x in raw:
                if isinstance(x, bool) or not isinstance(x, int | float):
                    raise ConfigError(f"{key} = {raw!r}: entries must be numbers")
                values.append(float(x))
        else:
            raise ConfigError(f"{key} = {raw!r}: must be a number or a list of {n} numbers")
        for x in values:
            _check_number(key, x, meta)
        return tuple(values)
    if isinstance(default, int) and not meta.get("real"):
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(
                f"{key} = {raw!r}: must be an integer in [{meta['lo']}, {meta['hi']}]"
            )
        _check_number(key, raw, meta)
        return raw
    if isinstance(default, float | int) or default is None:
        if raw is None and default is None:
            return None
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ConfigError(f"{key} = {raw!r}: must be a number in [{meta['lo']}, {meta['hi']}]")
        _check_number(key, float(raw), meta)
        return float(raw)
    if isinstance(default, str):
        if not isinstance(raw, str):
            raise ConfigError(f"{key} = {raw!r}: must be a string")
        return raw
    raise ConfigError(f"{key}: unsupported type")  # pragma: no cover - guards new field types


def _default_of(f: Any) -> Any:
    if f.default is not MISSING:
        return f.default
    return f.default_factory()


class Section:
    """Base of a config section: builds itself from a TOML table with validation.

    Validation lives in ``__post_init__``, so a section built directly (or by
    ``dataclasses.replace``) is checked exactly like one loaded from TOML.
    """

    name: ClassVar[str]

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if value is None and _default_of(f) is None:
                continue
            default = _default_of(f)
            if default is None:  # optional vectors (rest pose): checked as 3-vectors
                default = (0.0, 0.0, 0.0)
            coerce(f"{self.name}.{f.name}", to_plain(value), default, f.metadata)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], base: Any = None) -> Any:
        known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
        for key in table:
            if key not in known:
                raise ConfigError(
                    f"{cls.name}.{key}: unknown key; known keys: {', '.join(sorted(known))}"
                )
        start: Any = base if base is not None else cls()
        values = {
            key: coerce(f"{cls.name}.{key}", raw, _default_of(known[key]), known[key].metadata)
            for key, raw in table.items()
        }
        return replace(start, **values)


def to_plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [to_plain(v) for v in value]
    return value
