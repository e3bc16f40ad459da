"""Guards on raw configuration input, before it is validated key by key (issue 14).

Everything a user can feed the loader (a scenario file, a ``--set`` value, a scenario name)
is turned into a :class:`~common.config.ConfigError`-style one-line message here instead of a
traceback: files larger than :data:`MAX_SCENARIO_BYTES`, bytes that are not UTF-8, TOML the
parser rejects (including integers of thousands of digits and arrays nested thousands
deep), values nested deeper than :data:`MAX_DEPTH` or integers beyond ±2**63, and names
that could not be a folder name inside the runs directory.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

MAX_SCENARIO_BYTES = 1_000_000  # a shipped scenario is < 4 KB
MAX_DEPTH = 4  # a table of rows of numbers is the deepest legitimate value
MAX_INT = 2**63 - 1
MAX_NAME_LEN = 100
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")


class InputError(ValueError):
    """Raw input rejected before validation; the message is one line."""


def read_scenario_text(path: Path) -> str:
    """The text of a scenario file: at most :data:`MAX_SCENARIO_BYTES`, UTF-8."""
    try:
        with path.open("rb") as f:
            data = f.read(MAX_SCENARIO_BYTES + 1)
    except (OSError, ValueError) as exc:
        raise InputError(f"scenario file {str(path)!r}: cannot read: {exc}") from None
    if len(data) > MAX_SCENARIO_BYTES:
        raise InputError(
            f"scenario file {str(path)!r}: larger than the limit of {MAX_SCENARIO_BYTES} bytes"
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"scenario file {str(path)!r}: not UTF-8 text (byte {exc.start}); "
            "a scenario is a TOML file"
        ) from None


def parse_toml(text: str, what: str) -> dict[str, Any]:
    """``tomllib.loads`` with every failure as one line naming ``what``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{what}: invalid TOML: {exc}") from None
    except RecursionError:
        raise InputError(f"{what}: invalid TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer beyond the int/str conversion limit
        raise InputError(f"{what}: invalid TOML: {str(exc).split(';')[0]}") from None
    try:
        check_plain("", data, depth=-1, ints=False)  # each key's own check names its range
    except InputError as exc:
        raise InputError(f"{what}: {exc}") from None
    return data


def parse_set_value(key: str, text: str) -> Any:
    """The TOML value of ``--set key=text``; a bare word that is not TOML is that string."""
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # e.g. control.attitude=bilateral
    except RecursionError:
        raise InputError(f"--set {key}: nested too deeply") from None
    except ValueError as exc:  # an integer beyond the int/str conversion limit
        raise InputError(f"--set {key}: {str(exc).split(';')[0]}") from None
    check_plain(f"--set {key}", value, ints=False)
    return value


def safe_name(stem: str) -> str:
    """``stem`` (a file name) made into a valid scenario name: other characters become '_'."""
    name = re.sub(r"[^A-Za-z0-9._+-]", "_", stem).replace("..", "_")[:MAX_NAME_LEN]
    return name if _NAME_RE.fullmatch(name) else f"s{name}"[:MAX_NAME_LEN]


def check_plain(key: str, raw: Any, depth: int = 0, ints: bool = True) -> None:
    """Reject values nested deeper than :data:`MAX_DEPTH` and (``ints``) integers beyond
    ±MAX_INT. ``key`` names ``raw`` in the message ('' for a whole document, depth -1).
    """
    if isinstance(raw, bool):
        return
    if ints and isinstance(raw, int) and not -MAX_INT <= raw <= MAX_INT:
        raise InputError(f"{key} = <an integer of {len(str(abs(raw)))} digits>: out of range")
    if isinstance(raw, list | dict):
        if depth >= MAX_DEPTH:
            raise InputError(f"{key}: nested deeper than {MAX_DEPTH} levels")
        if isinstance(raw, dict):
            for k, v in raw.items():
                check_plain(f"{key}.{k}" if key else str(k), v, depth + 1, ints)
        else:
            for v in raw:
                check_plain(key, v, depth + 1, ints)


def check_scenario_name(name: object) -> str:
    """A scenario name, safe as a folder name under the runs directory."""
    if (
        not isinstance(name, str)
        or len(name) > MAX_NAME_LEN
        or _NAME_RE.fullmatch(name) is None
        or ".." in name
    ):
        shown = repr(name) if len(repr(name)) <= 60 else repr(name)[:57] + "..."
        raise InputError(
            f"name = {shown}: must be 1..{MAX_NAME_LEN} characters of [A-Za-z0-9._+-] starting "
            "with a letter or digit, without '..' (it names the run folder)"
        )
    return name
