"""Operator commands to a running node, and the bounded-rate log of what a node drops.

Commands travel on ``teleop/<sid>/cmd/<role>`` (see ``common.transport.net.command_key``) as a small
JSON object ``{"cmd": "<name>"}``. The only command today is ``engage``: the operator asks a
node in ``hold`` to re-engage through ``align`` (needed when ``[safety] auto_reengage`` is
off; harmless otherwise, and ignored outside ``hold`` so a stale request cannot re-engage a
later loss). A malformed or unknown command is counted and dropped like a bad state message.

:class:`RateLimitedLog` turns counters of dropped input into at most one line per period, so
a flood of hostile messages cannot flood the log (or the disk) too.

Pure: json only.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final

COMMANDS: Final = frozenset({"engage"})
MAX_COMMAND_BYTES: Final = 256


def encode_command(name: str) -> bytes:
    """Wire form of command ``name``; raises ValueError for an unknown command."""
    if name not in COMMANDS:
        raise ValueError(f"command: {name!r} is not one of {sorted(COMMANDS)}")
    return json.dumps({"cmd": name}).encode()


def decode_command(payload: bytes) -> tuple[str | None, str, str]:
    """``(command, "", "")`` if valid, else ``(None, reason, detail)``; never raises.

    Reasons: ``too_large``, ``not_json``, ``bad_shape``, ``unknown_command``.
    """
    if len(payload) > MAX_COMMAND_BYTES:
        return None, "too_large", f"{len(payload)} bytes > {MAX_COMMAND_BYTES}"
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        return None, "not_json", type(exc).__name__
    if not isinstance(obj, dict) or set(obj) != {"cmd"}:
        return None, "bad_shape", "not an object with exactly the key 'cmd'"
    name = obj["cmd"]
    if not isinstance(name, str) or name not in COMMANDS:
        return None, "unknown_command", repr(name)[:40]
    return name, "", ""


@dataclass
class RateLimitedLog:
    """At most one summary line per ``period_s`` about counters that grew since the last one.

    Feed it the cumulative counts (reason -> n) and the latest detail; :meth:`line` returns a
    line when the period has passed and something new was counted, else None.
    """

    what: str
    period_s: float = 1.0
    _reported: dict[str, int] = field(default_factory=dict)
    _next_s: float = float("-inf")

    def line(self, now_s: float, counts: Mapping[str, int], last_detail: str) -> str | None:
        if now_s < self._next_s:
            return None
        new = {k: n - self._reported.get(k, 0) for k, n in counts.items()}
        new = {k: n for k, n in new.items() if n > 0}
        if not new:
            return None
        self._reported = dict(counts)
        self._next_s = now_s + self.period_s
        parts = ", ".join(f"{k}={n}" for k, n in sorted(new.items()))
        return f"dropped {sum(new.values())} {self.what} ({parts}); last: {last_detail}"
