"""Bounded acceptance window for one sender incarnation's sequence numbers.

A message (``seq``, the sender's time ``t`` in s, arriving at receiver time ``now`` in s) is
judged against the last accepted one:

- ``seq <= last`` is stale (a duplicate or reordered message) and dropped;
- a forward step must be plausible: ``seq`` may not have advanced more than ``max_rate_hz``
  times the sender's elapsed time ``t - t_last`` plus ``slack`` (``t`` itself is bounded by
  the decoder's future-timestamp check). Anything beyond is a *jump* and is dropped, never
  adopted. The sender's clock may run ahead of the receiver's between two accepted messages:
  after a stall the link releases seconds-old states at once, then current ones.

So one forged message (say ``seq = 2**63 - 1``) cannot move the window. A forged message
that does fit the window would make the genuine stream look stale; when only stale messages
of the live incarnation have arrived for ``resync_after_s`` of receiver time (at least
``resync_min`` of them, increasing among themselves), the window re-anchors on that stream:
one bad packet locks the receiver out for at most ``resync_after_s``.

Pure: no clock is read here; the caller passes ``now``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SeqWindowSpec:
    """Limits of :class:`SeqWindow` (rates in Hz, times in s)."""

    max_rate_hz: float = 10_000.0  # fastest plausible send rate (control loops run <= 2 kHz)
    slack: int = 64  # extra seq steps always allowed (start-up bursts, rounding)
    resync_after_s: float = 1.0  # a stale-only streak this long re-anchors the window
    resync_min: int = 10  # ... if it holds at least this many messages


class SeqWindow:
    """Judges each message's ``(seq, t)`` at receiver time ``now``; see the module doc."""

    def __init__(self, spec: SeqWindowSpec | None = None) -> None:
        self.spec = spec if spec is not None else SeqWindowSpec()
        self.resyncs = 0
        self.reset()

    def reset(self) -> None:
        """Forget the anchor (a new incarnation starts afresh)."""
        self.last_seq: int | None = None
        self._last_t = 0.0
        self._streak: tuple[int, float, float, int] | None = None  # seq, t, since_now, count

    def judge(self, seq: int, t: float, now: float) -> str | None:
        """None if ``seq`` is acceptable, else ``"stale"`` or ``"jump"`` (nothing changes then).

        Call :meth:`accept` once the message passed every other check.
        """
        if self.last_seq is None:
            return None
        if seq <= self.last_seq:
            return None if self._resync_due(seq, t, now) else "stale"
        elapsed = t - self._last_t
        allowed = self.spec.max_rate_hz * (0.0 if elapsed < 0.0 else elapsed) + self.spec.slack
        return "jump" if seq - self.last_seq > allowed else None

    def accept(self, seq: int, t: float, now: float) -> None:
        """Move the anchor to an accepted message (``now`` kept for symmetry with judge)."""
        if self.last_seq is not None and seq <= self.last_seq:
            self.resyncs += 1
        self.last_seq, self._last_t = seq, t
        self._streak = None

    def _resync_due(self, seq: int, t: float, now: float) -> bool:
        """Track the stale-only streak; True when it is long enough to re-anchor on."""
        streak = self._streak
        if streak is not None and seq > streak[0] and t >= streak[1]:
            streak = (seq, t, streak[2], streak[3] + 1)
        else:
            streak = (seq, t, now, 1)
        self._streak = streak
        return streak[3] >= self.spec.resync_min and now - streak[2] >= self.spec.resync_after_s

    def detail(self, seq: int, t: float) -> str:
        """A short log line for a rejection."""
        return f"seq={seq} t={t:.3f} vs last accepted seq={self.last_seq} t={self._last_t:.3f}"
