"""A pure, seeded emulation of one link direction with the impairments Linux netem offers.

A :class:`LinkPolicy` decides, for each message sent at ``now_s``, when (if ever) and how many
times it is delivered. It does no I/O, reads no clock and starts no thread: the caller passes
``now_s`` (seconds on any clock, simulated or monotonic wall time; it must not go backwards)
and gets absolute delivery times on the same clock. The same spec, seed and call sequence give
exactly the same deliveries. Each impairment draws from its own ``random.Random`` stream, so
switching one on (say duplication) does not change the pattern of another (say loss).

Semantics, following ``sch_netem.c`` / ``tc-netem(8)``; differences are marked **differs**.

* **Delay and jitter.** ``delay = delay_s + jitter_s * t`` clipped at 0, with ``t`` drawn from
  the standardised table of ``jitter_distribution`` (netem's ``mu`` and ``sigma``):
  ``uniform`` is uniform on [-1, 1) (std 1/√3); ``normal`` is N(0, 1); ``pareto`` is iproute2's
  ``(X - 1.5) * 4/3`` with X ~ Pareto(α = 3, x_m = 1), clipped at 32767/8192 ≈ 4 as netem's s16
  table is (mean ≈ -0.033, std ≈ 0.82); ``paretonormal`` is iproute2's blend of *quantiles*
  ``(normal(q) + 3 * pareto(q)) / 4``, i.e. 25 % normal and 75 % pareto of the same uniform
  draw. (**Differs** from the wording "a mixture of 25 % pareto and 75 % normal": this is what
  iproute2's ``paretonormal.c`` computes.) Tables have netem's 4096 entries, evaluated at bin
  midpoints from the iproute2 formulas (**differs** slightly: netem samples bin edges and rounds
  to 1/8192). Note that kernel netem with jitter but no ``distribution`` draws uniform; here the
  default is ``normal``.
* **Jitter correlation ρ.** netem mixes uniforms, ``u_n = (1-ρ) v_n + ρ u_{n-1}``, which also
  narrows the distribution (and its ``rnd % size`` lookup largely defeats the correlation).
  **Differs**: here a Gaussian AR(1) ``z_n = ρ z_{n-1} + √(1-ρ²) ε_n`` is mapped through
  ``u = Φ(z)`` into the table, so the marginal distribution is exactly the uncorrelated one and
  the lag-1 correlation of successive jitters is ρ for ``normal`` (close to ρ otherwise).
* **Loss.** Bernoulli with probability ``loss``; or netem's ``loss gemodel p r 1-h 1-k``:
  each message first takes the transition of the current state (good->bad with ``ge_p``,
  bad->good with ``ge_r``), then is lost with the loss probability of the state it *started*
  in (``ge_loss_bad`` = 1-h, ``ge_loss_good`` = 1-k). Starts in the good state, as netem.
* **Duplication** as netem: ``copies = 1 + dup - loss``, so a message that is both duplicated
  and lost is delivered once (counted neither lost nor duplicated). The duplicate takes its own
  pass through the delay stage (own jitter sample, own queue slot, own reorder draw), as
  netem's clone re-enqueued at the root does. **Differs**: the clone is not subjected to a
  second loss draw.
* **Reordering** as netem's ``reorder PCT gap G``: with ``reorder_gap`` 0 or 1 (tc turns 0
  into 1), every copy is sent immediately (delivery time = ``now_s``, no delay, no rate
  queue) with probability ``reorder``; with G >= 2, the G-1 copies after each reordered one
  are always delayed and later ones are each sent immediately with probability ``reorder``.
  tc refuses ``reorder`` without a delay; here it is accepted (and then changes nothing but
  the counter unless a rate or jitter delays the others).
* **Natural reordering**: deliveries are independent, so jitter larger than the send interval
  reorders messages (netem's tfifo does the same). With ``preserve_order=True`` a delayed
  copy is never delivered before the previous delayed copy of this direction (head-of-line
  blocking, like netem with a pfifo child or a rate). Copies picked by ``reorder`` still jump
  ahead: that is what ``reorder`` asks for.
* **Rate** ``rate_bps``: copies queue behind each other at the sender and are serialised for
  ``size_bytes * 8 / rate_bps`` s each, *then* propagate with the sampled delay
  (**differs**: netem serialises after the delay, on the delayed timeline, which also makes it
  FIFO; here jitter may still reorder unless ``preserve_order``). ``queue_limit`` caps the
  copies accepted but not fully serialised (the one on the wire included); a copy arriving at
  a full queue is tail-dropped and counted in ``queue_dropped``. (netem's ``limit`` instead
  counts every packet it holds, those in the delay line too.)

Counters (:class:`LinkCounters`) obey ``delivered + queue_dropped == sent - lost + duplicated``.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from functools import cache
from statistics import NormalDist

from zenoh_teleop.common.config.errors import ConfigError

JITTER_DISTRIBUTIONS = ("uniform", "normal", "pareto", "paretonormal")
LOSS_MODELS = ("bernoulli", "gilbert_elliott")

_TABLE_SIZE = 4096  # entries in iproute2's .dist tables
# netem tables are s16 values scaled by NETEM_DIST_SCALE = 8192.
_TABLE_MIN = -32768 / 8192
_TABLE_LIMIT = 32767 / 8192
_PARETO_ALPHA = 3.0  # the shape iproute2's pareto.c and paretonormal.c use
_MAX_DELAY_S = 60.0
_MAX_JITTER_S = 10.0
_MAX_RATE_BPS = 1e12
_MAX_REORDER_GAP = 1_000_000
_MAX_QUEUE_LIMIT = 10_000_000


class LinkSpecError(ConfigError):
    """A :class:`LinkDirectionSpec` field holds a value outside its allowed range."""


def _check_number(name: str, value: object, lo: float, hi: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise LinkSpecError(f"{name}={value!r} is not a number; allowed range [{lo:g}, {hi:g}]")
    if not lo <= value <= hi:  # also rejects NaN
        raise LinkSpecError(f"{name}={value!r} out of range [{lo:g}, {hi:g}]")


def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise LinkSpecError(f"{name}={value!r} is not an integer; allowed range [{lo}, {hi}]")
    if not lo <= value <= hi:
        raise LinkSpecError(f"{name}={value!r} out of range [{lo}, {hi}]")


def _check_choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise LinkSpecError(f"{name}={value!r} not one of {', '.join(choices)}")


@dataclass(frozen=True)
class LinkDirectionSpec:
    """Impairments of one link direction (times in s, probabilities in [0, 1]).

    See the module docstring for the exact semantics of each field.
    """

    delay_s: float = 0.0
    jitter_s: float = 0.0
    jitter_distribution: str = "normal"  # uniform | normal | pareto | paretonormal
    jitter_correlation: float = 0.0
    loss: float = 0.0  # Bernoulli loss probability
    loss_model: str = "bernoulli"  # bernoulli | gilbert_elliott
    ge_p: float = 0.0  # good -> bad transition probability
    ge_r: float = 1.0  # bad -> good transition probability
    ge_loss_bad: float = 1.0  # loss probability in the bad state (netem's 1-h)
    ge_loss_good: float = 0.0  # loss probability in the good state (netem's 1-k)
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_gap: int = 0
    rate_bps: float | None = None  # bits per second; None: no serialisation delay
    queue_limit: int | None = None  # messages; needs rate_bps
    preserve_order: bool = False

    def __post_init__(self) -> None:
        _check_number("delay_s", self.delay_s, 0.0, _MAX_DELAY_S)
        _check_number("jitter_s", self.jitter_s, 0.0, _MAX_JITTER_S)
        _check_choice("jitter_distribution", self.jitter_distribution, JITTER_DISTRIBUTIONS)
        for name in (
            "jitter_correlation",
            "loss",
            "ge_p",
            "ge_r",
            "ge_loss_bad",
            "ge_loss_good",
            "duplicate",
            "reorder",
        ):
            _check_number(name, getattr(self, name), 0.0, 1.0)
        _check_choice("loss_model", self.loss_model, LOSS_MODELS)
        if self.loss_model == "gilbert_elliott" and self.loss != 0.0:
            raise LinkSpecError(
                f"loss={self.loss!r} out of range [0, 0] with loss_model='gilbert_elliott' "
                "(set the ge_* fields instead)"
            )
        _check_int("reorder_gap", self.reorder_gap, 0, _MAX_REORDER_GAP)
        if self.rate_bps is not None:
            if isinstance(self.rate_bps, bool) or not isinstance(self.rate_bps, int | float):
                raise LinkSpecError(
                    f"rate_bps={self.rate_bps!r} is not a number; allowed range "
                    f"(0, {_MAX_RATE_BPS:g}] or None"
                )
            if not 0.0 < self.rate_bps <= _MAX_RATE_BPS:
                raise LinkSpecError(
                    f"rate_bps={self.rate_bps!r} out of range (0, {_MAX_RATE_BPS:g}] or None"
                )
        if self.queue_limit is not None:
            _check_int("queue_limit", self.queue_limit, 1, _MAX_QUEUE_LIMIT)
            if self.rate_bps is None:
                raise LinkSpecError(
                    f"queue_limit={self.queue_limit!r} needs rate_bps (it bounds the "
                    f"serialisation queue); allowed range None, or [1, {_MAX_QUEUE_LIMIT}] "
                    "with rate_bps"
                )
        if not isinstance(self.preserve_order, bool):
            raise LinkSpecError(f"preserve_order={self.preserve_order!r} must be True or False")


@dataclass(frozen=True)
class LinkCounters:
    """Counts for one direction since the policy was created (messages or copies)."""

    sent: int = 0  # calls to route()
    delivered: int = 0  # scheduled deliveries, duplicates included
    lost: int = 0  # messages dropped by the loss model
    duplicated: int = 0  # messages for which a second copy was made
    reordered: int = 0  # copies sent immediately by `reorder`
    queue_dropped: int = 0  # copies tail-dropped at a full rate queue

    @property
    def dropped(self) -> int:
        """Messages or copies that will never be delivered (lost + queue_dropped)."""
        return self.lost + self.queue_dropped


def _pareto_quantile(q: float) -> float:
    x = (1.0 - q) ** (-1.0 / _PARETO_ALPHA)
    return min((x - 1.5) * (4.0 / 3.0), _TABLE_LIMIT)


@cache
def _jitter_table(distribution: str) -> tuple[float, ...]:
    """Standardised quantiles of ``distribution`` at the midpoints of 4096 equal bins."""
    inv_normal = NormalDist().inv_cdf
    qs = [(j + 0.5) / _TABLE_SIZE for j in range(_TABLE_SIZE)]
    if distribution == "normal":
        values = [inv_normal(q) for q in qs]
    elif distribution == "pareto":
        values = [_pareto_quantile(q) for q in qs]
    elif distribution == "paretonormal":
        values = [(inv_normal(q) + 3.0 * _pareto_quantile(q)) / 4.0 for q in qs]
    else:
        raise LinkSpecError(f"jitter_distribution={distribution!r} has no table")
    return tuple(max(_TABLE_MIN, min(v, _TABLE_LIMIT)) for v in values)


class LinkPolicy:
    """Seeded decisions for one link direction; see the module docstring for semantics.

    Examples
    --------
    >>> policy = LinkPolicy(LinkDirectionSpec(delay_s=0.54), seed=1)
    >>> policy.route(10.0)
    [10.54]
    >>> policy.counters.delivered
    1
    """

    __slots__ = (
        "_backlog",
        "_busy_until",
        "_delay",
        "_delivered",
        "_dup_p",
        "_duplicated",
        "_gap",
        "_gap_counter",
        "_ge_bad",
        "_innovation",
        "_jitter",
        "_last_delivery",
        "_last_now",
        "_lost",
        "_plain",
        "_queue_dropped",
        "_queue_limit",
        "_reorder_p",
        "_reordered",
        "_rho",
        "_rng_delay",
        "_rng_dup",
        "_rng_loss",
        "_rng_reorder",
        "_s_per_byte",
        "_sent",
        "_spec",
        "_table",
        "_z",
    )

    def __init__(self, spec: LinkDirectionSpec, seed: int) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"seed={seed!r} must be an integer")
        self._spec = spec
        # String seeds are hashed with SHA-512 by random.Random: stable across processes.
        self._rng_loss = random.Random(f"netem/loss/{seed}")
        self._rng_dup = random.Random(f"netem/duplicate/{seed}")
        self._rng_reorder = random.Random(f"netem/reorder/{seed}")
        self._rng_delay = random.Random(f"netem/delay/{seed}")

        self._delay = float(spec.delay_s)
        self._jitter = float(spec.jitter_s)
        dist = spec.jitter_distribution
        self._table = None if dist == "uniform" else _jitter_table(dist)
        self._rho = float(spec.jitter_correlation) if self._jitter > 0.0 else 0.0
        self._innovation = math.sqrt(1.0 - self._rho * self._rho)
        # Start the AR(1) in its stationary law so the first samples are not special.
        self._z = self._rng_delay.gauss(0.0, 1.0) if self._rho > 0.0 else 0.0
        self._dup_p = float(spec.duplicate)
        self._reorder_p = float(spec.reorder)
        self._gap = max(1, spec.reorder_gap)
        self._gap_counter = 0
        self._ge_bad = False
        self._s_per_byte = 8.0 / spec.rate_bps if spec.rate_bps is not None else 0.0
        self._queue_limit = spec.queue_limit
        self._backlog: deque[float] = deque()  # serialisation end times still in the future
        self._busy_until = -math.inf
        self._last_delivery = -math.inf
        self._last_now = -math.inf
        self._plain = (
            self._jitter == 0.0
            and spec.rate_bps is None
            and self._dup_p == 0.0
            and self._reorder_p == 0.0
            and spec.loss == 0.0
            and spec.loss_model == "bernoulli"
        )
        self._sent = 0
        self._delivered = 0
        self._lost = 0
        self._duplicated = 0
        self._reordered = 0
        self._queue_dropped = 0

    @property
    def spec(self) -> LinkDirectionSpec:
        """The spec this policy emulates."""
        return self._spec

    @property
    def counters(self) -> LinkCounters:
        """A snapshot of the counters."""
        return LinkCounters(
            sent=self._sent,
            delivered=self._delivered,
            lost=self._lost,
            duplicated=self._duplicated,
            reordered=self._reordered,
            queue_dropped=self._queue_dropped,
        )

    def route(self, now_s: float, size_bytes: int = 0) -> list[float]:
        """Delivery times (s, same clock as ``now_s``) of a message of ``size_bytes`` sent now.

        Returns ``[]`` when it is lost or tail-dropped, ``[t]`` normally and two ascending
        times when it is duplicated. ``now_s`` must not decrease between calls.
        """
        if not now_s >= self._last_now:  # also rejects NaN
            raise ValueError(f"now_s={now_s!r} is before the previous send time {self._last_now!r}")
        if size_bytes < 0:
            raise ValueError(f"size_bytes={size_bytes!r} must be >= 0")
        self._last_now = now_s
        self._sent += 1
        if self._plain:
            self._delivered += 1
            return [now_s + self._delay]

        copies = 1
        if self._dup_p > 0.0 and self._rng_dup.random() < self._dup_p:
            copies = 2
        if self._loss_event():
            copies -= 1
        if copies == 0:
            self._lost += 1
            return []
        first = self._delay_stage(now_s, size_bytes)
        if copies == 1:
            return [] if first is None else [first]
        self._duplicated += 1
        second = self._delay_stage(now_s, size_bytes)
        if first is None:
            return [] if second is None else [second]
        if second is None:
            return [first]
        return [first, second] if first <= second else [second, first]

    def _loss_event(self) -> bool:
        spec = self._spec
        rng = self._rng_loss
        if spec.loss_model == "bernoulli":
            return spec.loss > 0.0 and rng.random() < spec.loss
        # The loss draw uses the state the message started in, as netem's loss_gilb_ell.
        if self._ge_bad:
            if rng.random() < spec.ge_r:
                self._ge_bad = False
            return rng.random() < spec.ge_loss_bad
        if rng.random() < spec.ge_p:
            self._ge_bad = True
        return rng.random() < spec.ge_loss_good

    def _delay_stage(self, now_s: float, size_bytes: int) -> float | None:
        """Delivery time of one copy, or None when the rate queue tail-drops it."""
        if self._queue_limit is not None:
            backlog = self._backlog
            while backlog and backlog[0] <= now_s:
                backlog.popleft()
            if len(backlog) >= self._queue_limit:
                self._queue_dropped += 1
                return None
        if (
            self._reorder_p > 0.0
            and self._gap_counter >= self._gap - 1
            and self._rng_reorder.random() < self._reorder_p
        ):
            self._gap_counter = 0
            self._reordered += 1
            self._delivered += 1
            return now_s
        self._gap_counter += 1

        start = now_s
        if self._s_per_byte > 0.0:
            start = max(now_s, self._busy_until) + size_bytes * self._s_per_byte
            self._busy_until = start
            if self._queue_limit is not None:
                self._backlog.append(start)
        t = start + self._sample_delay()
        if self._spec.preserve_order:
            if t < self._last_delivery:
                t = self._last_delivery
            self._last_delivery = t
        self._delivered += 1
        return t

    def _sample_delay(self) -> float:
        """Propagation delay (s) of one copy: delay_s plus clipped jitter."""
        if self._jitter == 0.0:
            return self._delay
        if self._rho > 0.0:
            self._z = self._rho * self._z + self._innovation * self._rng_delay.gauss(0.0, 1.0)
            u = 0.5 * (1.0 + math.erf(self._z * 0.7071067811865476))
        else:
            u = self._rng_delay.random()
        table = self._table
        # u can round to 1.0 on the correlated path, hence the clamp.
        t = 2.0 * u - 1.0 if table is None else table[min(int(u * _TABLE_SIZE), _TABLE_SIZE - 1)]
        d = self._delay + self._jitter * t
        return d if d > 0.0 else 0.0
