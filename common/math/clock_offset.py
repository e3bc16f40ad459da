"""The offset of a peer's wall clock from ours, from NTP-style four-timestamp exchanges.

One exchange: we send at ``t1`` (our clock), the peer receives at ``t2`` and replies at ``t3``
(its clock), we receive at ``t4`` (ours); all in s. With ``θ = peer clock − our clock``:

    offset  = ((t2 − t1) + (t3 − t4)) / 2          (RFC 5905 §8)
    delay   = (t4 − t1) − (t3 − t2)                (round trip on the wire, ≥ 0)

Whatever the split of the round trip between the two directions, the true θ lies within
``offset ± delay / 2``. :class:`ClockOffsetEstimator` keeps the last ``window`` exchanges and
reports the one with the smallest round trip (NTP's clock filter: the least queued exchange is
the most accurate), with ``delay / 2`` as its uncertainty bound. Pure; no clocks of its own.

A one-way delay measured from the peer's timestamp, ``d_meas = t_receive − t_sent_by_peer``,
is corrected to our clock by adding θ: ``d = d_meas + θ`` (:func:`corrected_delay_s`).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class OffsetSample:
    """One exchange: the peer's clock minus ours (s), and the round trip it took (s)."""

    offset_s: float
    delay_s: float


@dataclass(frozen=True)
class OffsetEstimate:
    """The estimate: ``offset_s`` ± ``uncertainty_s`` (s), from ``samples`` exchanges."""

    offset_s: float
    uncertainty_s: float
    samples: int


def ntp_sample(t1: float, t2: float, t3: float, t4: float) -> OffsetSample:
    """Offset and round trip of one exchange (timestamps in s, see the module doc).

    >>> ntp_sample(10.0, 15.5, 15.5, 11.0)  # peer 5 s ahead, 0.5 s each way
    OffsetSample(offset_s=5.0, delay_s=1.0)
    """
    return OffsetSample(((t2 - t1) + (t3 - t4)) / 2.0, (t4 - t1) - (t3 - t2))


def corrected_delay_s(measured_s: float, offset_s: float) -> float:
    """A one-way delay measured against the peer's timestamp, in our clock (s)."""
    return measured_s + offset_s


class ClockOffsetEstimator:
    """The minimum-round-trip exchange of the last ``window`` (see the module doc).

    Exchanges that are not finite, took a negative round trip or longer than
    ``max_delay_s`` are refused (:meth:`add` returns False) and counted in ``refused``.
    """

    def __init__(self, window: int = 16, max_delay_s: float = 1.0) -> None:
        if window < 1:
            raise ValueError(f"window = {window}: must be >= 1")
        if not max_delay_s > 0.0:
            raise ValueError(f"max_delay_s = {max_delay_s}: must be > 0")
        self._samples: collections.deque[OffsetSample] = collections.deque(maxlen=window)
        self.max_delay_s = max_delay_s
        self.accepted = 0
        self.refused = 0

    def add(self, t1: float, t2: float, t3: float, t4: float) -> bool:
        """Take one exchange (s); False if it was refused."""
        if not all(math.isfinite(t) for t in (t1, t2, t3, t4)):
            self.refused += 1
            return False
        sample = ntp_sample(t1, t2, t3, t4)
        if not 0.0 <= sample.delay_s <= self.max_delay_s or t3 < t2:
            self.refused += 1
            return False
        self._samples.append(sample)
        self.accepted += 1
        return True

    def estimate(self) -> OffsetEstimate | None:
        """The current estimate, or None before the first accepted exchange."""
        if not self._samples:
            return None
        best = min(self._samples, key=lambda s: s.delay_s)
        return OffsetEstimate(best.offset_s, best.delay_s / 2.0, self.accepted)


class AppliedOffset:
    """The offset a node applies to its peer's timestamps (s), gated and slewed.

    An estimate counts only if its uncertainty is at most ``max_uncertainty_s`` (else it is
    counted in ``refused``). The first one is applied as it is (two hosts may be seconds
    apart); after that the applied offset moves towards each new estimate by at most
    ``max_step_s`` per update (a larger jump is counted in ``slewed``), so one wrong exchange
    (a forged or badly queued reply) can neither mark every state stale nor let an old
    backlog through. Real clocks drift by microseconds per second, far below any sane step.
    """

    def __init__(self, max_uncertainty_s: float = 0.05, max_step_s: float = 0.01) -> None:
        if not max_uncertainty_s > 0.0 or not max_step_s > 0.0:
            raise ValueError("max_uncertainty_s and max_step_s must be > 0")
        self.max_uncertainty_s = max_uncertainty_s
        self.max_step_s = max_step_s
        self.offset_s = math.nan  # NaN until the first accepted estimate
        self.refused = 0
        self.slewed = 0

    def update(self, estimate: OffsetEstimate) -> float:
        """Take an estimate; returns the applied offset (s; NaN while none was accepted)."""
        if not (math.isfinite(estimate.offset_s) and estimate.uncertainty_s >= 0.0):
            self.refused += 1
            return self.offset_s
        if estimate.uncertainty_s > self.max_uncertainty_s:
            self.refused += 1
            return self.offset_s
        if math.isnan(self.offset_s):
            self.offset_s = estimate.offset_s
            return self.offset_s
        step = estimate.offset_s - self.offset_s
        if abs(step) > self.max_step_s:
            self.slewed += 1
            step = math.copysign(self.max_step_s, step)
        self.offset_s += step
        return self.offset_s
