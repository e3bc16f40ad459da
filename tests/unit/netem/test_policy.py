"""Tests of netem.policy: each netem impairment, its statistics, determinism and validation.

Statistical tests use fixed seeds (so they are exact reproductions) with tolerances of about
4-5 standard errors, tight enough to tell the distributions and models apart.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import ndtri

from zenoh_teleop.netem.delay_line import DelayLine
from zenoh_teleop.netem.policy import LinkCounters, LinkDirectionSpec, LinkPolicy, LinkSpecError

N = 20_000
DT = 0.002  # 500 Hz send period (s)


def _sample_delays(spec: LinkDirectionSpec, n: int = N, seed: int = 7) -> np.ndarray:
    policy = LinkPolicy(spec, seed)
    out = np.empty(n)
    for i in range(n):
        now = i * DT
        (t,) = policy.route(now)
        out[i] = t - now
    return out


def _loss_runs(lost: np.ndarray) -> np.ndarray:
    """Lengths of runs of consecutive losses."""
    padded = np.concatenate([[False], lost, [False]]).astype(int)
    edges = np.diff(padded)
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


# --- delay and jitter -----------------------------------------------------------------------


def test_constant_delay_is_exact() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.54), seed=0)
    for i in range(1000):
        now = 12.5 + i * DT
        assert policy.route(now, 100) == [now + 0.54]
    assert policy.counters == LinkCounters(sent=1000, delivered=1000)


def test_zero_spec_delivers_immediately() -> None:
    assert LinkPolicy(LinkDirectionSpec(), seed=0).route(3.25) == [3.25]


def _pareto_t_moments() -> tuple[float, float]:
    """Mean and std of iproute2's pareto value (X - 1.5) * 4/3, X ~ Pareto(3) clipped."""
    c = 1.5 + 0.75 * (32767 / 8192)  # the X at which netem's s16 table saturates
    m1 = 1.5 - 0.5 / c**2  # E[min(X, c)] = 1 + ∫_1^c x^-3 dx
    m2 = 3.0 - 2.0 / c  # E[min(X, c)^2] = 1 + ∫_1^c 2 x^-2 dx
    return (m1 - 1.5) * 4 / 3, math.sqrt(m2 - m1**2) * 4 / 3


def _paretonormal_t_moments() -> tuple[float, float]:
    """Mean and std of iproute2's (normal(q) + 3 pareto(q)) / 4 by midpoint quadrature."""
    q = (np.arange(1_000_000) + 0.5) / 1_000_000
    pareto = np.minimum(((1 - q) ** (-1 / 3) - 1.5) * 4 / 3, 32767 / 8192)
    value = (ndtri(q) + 3 * pareto) / 4
    return float(value.mean()), float(value.std())


@pytest.mark.parametrize(
    ("distribution", "t_mean", "t_std"),
    [
        ("uniform", 0.0, 1 / math.sqrt(3)),
        ("normal", 0.0, 1.0),
        ("pareto", *_pareto_t_moments()),
        ("paretonormal", *_paretonormal_t_moments()),
    ],
)
def test_jitter_statistics(distribution: str, t_mean: float, t_std: float) -> None:
    delay, sigma = 1.0, 0.05  # far from the clip at 0
    d = _sample_delays(
        LinkDirectionSpec(delay_s=delay, jitter_s=sigma, jitter_distribution=distribution)
    )
    se = sigma * t_std / math.sqrt(N)
    assert abs(d.mean() - (delay + sigma * t_mean)) < 5 * se
    assert d.std() == pytest.approx(sigma * t_std, rel=0.04)


def test_jitter_supports() -> None:
    sigma = 0.05
    uni = _sample_delays(LinkDirectionSpec(1.0, sigma, "uniform"))
    assert uni.min() >= 1.0 - sigma and uni.max() < 1.0 + sigma
    assert uni.min() < 1.0 - 0.99 * sigma and uni.max() > 1.0 + 0.99 * sigma
    par = _sample_delays(LinkDirectionSpec(1.0, sigma, "pareto"))
    # Pareto jitter is skewed: never below -2/3 sigma, a long tail up to about 4 sigma.
    assert par.min() >= 1.0 - sigma * 2 / 3 - 1e-12
    assert par.max() > 1.0 + 3 * sigma
    assert par.max() <= 1.0 + 4 * sigma


def test_delay_is_clipped_at_zero() -> None:
    d = _sample_delays(LinkDirectionSpec(delay_s=0.01, jitter_s=0.1, jitter_distribution="normal"))
    assert d.min() == 0.0
    assert 0.35 < np.mean(d == 0.0) < 0.55  # P(N(0.01, 0.1) < 0) ≈ 0.46


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.9])
def test_jitter_correlation_keeps_the_marginal(rho: float) -> None:
    sigma = 0.05
    spec = LinkDirectionSpec(delay_s=1.0, jitter_s=sigma, jitter_correlation=rho)
    d = _sample_delays(spec, n=50_000)
    lag1 = np.corrcoef(d[:-1], d[1:])[0, 1]
    assert lag1 == pytest.approx(rho, abs=0.02)
    assert d.std() == pytest.approx(sigma, rel=0.06)
    assert d.mean() == pytest.approx(1.0, abs=0.1 * sigma)


# --- loss -----------------------------------------------------------------------------------


def _lost_mask(spec: LinkDirectionSpec, n: int, seed: int = 3) -> tuple[np.ndarray, LinkPolicy]:
    policy = LinkPolicy(spec, seed)
    lost = np.array([not policy.route(i * DT) for i in range(n)])
    return lost, policy


def test_bernoulli_loss_rate() -> None:
    lost, policy = _lost_mask(LinkDirectionSpec(delay_s=0.1, loss=0.1), N)
    assert lost.mean() == pytest.approx(0.1, abs=0.01)
    c = policy.counters
    assert c.lost == lost.sum() and c.delivered == N - c.lost and c.dropped == c.lost
    # Independent losses: bursts are short, mean length 1 / (1 - p).
    assert _loss_runs(lost).mean() == pytest.approx(1 / 0.9, abs=0.05)


@pytest.mark.parametrize("p", [0.0, 1.0])
def test_loss_extremes(p: float) -> None:
    lost, _ = _lost_mask(LinkDirectionSpec(loss=p), 500)
    assert lost.all() if p == 1.0 else not lost.any()


def test_gilbert_elliott_mean_rate_and_bursts() -> None:
    p, r = 0.05, 0.25
    spec = LinkDirectionSpec(delay_s=0.1, loss_model="gilbert_elliott", ge_p=p, ge_r=r)
    lost, _ = _lost_mask(spec, 100_000)
    assert lost.mean() == pytest.approx(p / (p + r), abs=0.015)  # stationary P(bad) = 1/6
    # A Bernoulli loss of the same rate would give bursts of 1.2 on average.
    assert _loss_runs(lost).mean() == pytest.approx(1 / r, rel=0.06)


def test_gilbert_elliott_with_partial_losses_matches_stationary_value() -> None:
    p, r, loss_bad, loss_good = 0.02, 0.2, 0.7, 0.01
    spec = LinkDirectionSpec(
        loss_model="gilbert_elliott", ge_p=p, ge_r=r, ge_loss_bad=loss_bad, ge_loss_good=loss_good
    )
    lost, _ = _lost_mask(spec, 200_000)
    bad = p / (p + r)
    assert lost.mean() == pytest.approx((1 - bad) * loss_good + bad * loss_bad, abs=0.006)


def test_gilbert_elliott_starts_good_and_never_leaves_with_p_zero() -> None:
    lost, _ = _lost_mask(LinkDirectionSpec(loss_model="gilbert_elliott", ge_p=0.0), 2000)
    assert not lost.any()


# --- duplication ----------------------------------------------------------------------------


def test_duplication_rate_and_own_delay_sample() -> None:
    spec = LinkDirectionSpec(delay_s=0.5, jitter_s=0.01, duplicate=0.2)
    policy = LinkPolicy(spec, seed=5)
    outs = [policy.route(i * DT) for i in range(N)]
    dups = [o for o in outs if len(o) == 2]
    assert len(dups) / N == pytest.approx(0.2, abs=0.012)
    assert all(o[0] <= o[1] for o in dups)
    # Each copy drew its own jitter: the difference of two independent samples has std √2 σ.
    diff = np.array([o[1] - o[0] for o in dups])
    assert np.mean(diff > 0) > 0.99
    assert np.sqrt(np.mean(diff**2)) == pytest.approx(math.sqrt(2) * 0.01, rel=0.05)
    c = policy.counters
    assert c.duplicated == len(dups) and c.delivered == N + len(dups)


def test_duplicate_without_jitter_arrives_with_the_original() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.25, duplicate=1.0), seed=1)
    assert policy.route(1.0) == [1.25, 1.25]


def test_duplicate_and_loss_combine_as_netem() -> None:
    # netem: copies = 1 + dup - loss, so P(none) = p (1 - d) and P(two) = d (1 - p).
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.1, loss=0.5, duplicate=0.5), seed=2)
    counts = np.bincount([len(policy.route(i * DT)) for i in range(N)], minlength=3) / N
    assert counts == pytest.approx([0.25, 0.5, 0.25], abs=0.015)


# --- reordering -----------------------------------------------------------------------------


def test_reorder_fraction_and_zero_delay() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.1, reorder=0.25), seed=4)
    immediate = 0
    for i in range(N):
        now = i * DT
        (t,) = policy.route(now)
        assert t == now or t == now + 0.1
        immediate += t == now
    assert immediate / N == pytest.approx(0.25, abs=0.012)
    assert policy.counters.reordered == immediate


def test_reorder_gap_sends_every_gapth_packet_immediately() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.1, reorder=1.0, reorder_gap=5), seed=0)
    immediate = [i for i in range(50) if policy.route(float(i)) == [float(i)]]
    assert immediate == list(range(4, 50, 5))


def test_reorder_gap_leaves_gap_minus_one_delayed_packets_after_each_reorder() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.1, reorder=0.5, reorder_gap=3), seed=9)
    immediate = np.array([i for i in range(5000) if policy.route(i * DT) == [i * DT]])
    assert immediate[0] >= 2
    assert np.diff(immediate).min() == 3
    # After the two forced delays, each packet is reordered with p = 0.5: mean spacing 2 + 2.
    assert np.diff(immediate).mean() == pytest.approx(4.0, abs=0.15)


def test_jitter_reorders_naturally_unless_preserve_order() -> None:
    base = LinkDirectionSpec(delay_s=0.5, jitter_s=0.02)
    for preserve, expect_inversions in [(False, True), (True, False)]:
        policy = LinkPolicy(dataclasses.replace(base, preserve_order=preserve), seed=1)
        times = np.array([policy.route(i * DT)[0] for i in range(5000)])
        assert bool((np.diff(times) < 0).any()) is expect_inversions


def test_preserve_order_only_holds_back_never_advances() -> None:
    spec = LinkDirectionSpec(delay_s=0.5, jitter_s=0.02)
    free = LinkPolicy(spec, seed=8)
    held = LinkPolicy(dataclasses.replace(spec, preserve_order=True), seed=8)
    t_free = np.array([free.route(i * DT)[0] for i in range(3000)])
    t_held = np.array([held.route(i * DT)[0] for i in range(3000)])
    assert (t_held >= t_free).all()
    assert np.array_equal(t_held, np.maximum.accumulate(t_free))


# --- rate limit and queue -------------------------------------------------------------------


def test_rate_limit_serialises_back_to_back_messages() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.5, rate_bps=80_000), seed=0)
    times = [policy.route(0.0, 1000)[0] for _ in range(5)]
    assert times == pytest.approx([0.6, 0.7, 0.8, 0.9, 1.0])
    assert np.diff(times) == pytest.approx([0.1] * 4)


def test_rate_limit_adds_only_serialisation_when_link_is_idle() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.5, rate_bps=80_000), seed=0)
    for now in [0.0, 0.2, 0.45, 1.0]:
        assert policy.route(now, 1000) == pytest.approx([now + 0.1 + 0.5])


def test_queue_limit_tail_drops() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.5, rate_bps=80_000, queue_limit=3), seed=0)
    outs = [policy.route(0.0, 1000) for _ in range(10)]
    assert [len(o) for o in outs] == [1, 1, 1] + [0] * 7
    assert policy.counters.queue_dropped == 7 and policy.counters.dropped == 7
    # At t = 0.1 the first message has left the queue: exactly one slot is free.
    assert policy.route(0.1, 1000) == pytest.approx([0.4 + 0.5])
    assert policy.route(0.1, 1000) == []
    c = policy.counters
    assert (c.sent, c.delivered, c.queue_dropped, c.lost) == (12, 4, 8, 0)


# --- determinism ----------------------------------------------------------------------------

_BUSY = LinkDirectionSpec(
    delay_s=0.3,
    jitter_s=0.05,
    jitter_distribution="paretonormal",
    jitter_correlation=0.3,
    loss=0.05,
    duplicate=0.05,
    reorder=0.05,
    rate_bps=1e6,
    queue_limit=5,
)


def _run(spec: LinkDirectionSpec, seed: int, n: int = 3000) -> list[list[float]]:
    policy = LinkPolicy(spec, seed)
    return [policy.route(i * DT, 200 + i % 300) for i in range(n)]


def test_same_seed_same_deliveries_and_different_seed_differs() -> None:
    assert _run(_BUSY, 42) == _run(_BUSY, 42)
    assert _run(_BUSY, 42) != _run(_BUSY, 43)


def test_loss_pattern_does_not_depend_on_other_impairments() -> None:
    lossy = LinkDirectionSpec(delay_s=0.2, loss=0.1)
    with_jitter = dataclasses.replace(lossy, jitter_s=0.05, reorder=0.1)
    assert [not o for o in _run(lossy, 5)] == [not o for o in _run(with_jitter, 5)]


def test_route_rejects_time_going_backwards_and_negative_sizes() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.1), seed=0)
    policy.route(1.0)
    with pytest.raises(ValueError, match=r"now_s=0\.5"):
        policy.route(0.5)
    with pytest.raises(ValueError, match="now_s=nan"):
        policy.route(math.nan)
    with pytest.raises(ValueError, match="size_bytes=-1"):
        policy.route(2.0, -1)
    assert policy.counters.sent == 1


# --- validation -----------------------------------------------------------------------------


def test_validation_message_names_field_value_and_range() -> None:
    with pytest.raises(LinkSpecError, match=r"^loss=1\.5 out of range \[0, 1\]$"):
        LinkDirectionSpec(loss=1.5)
    assert issubclass(LinkSpecError, ValueError)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"delay_s": -0.1}, "delay_s"),
        ({"delay_s": 61.0}, "delay_s"),
        ({"delay_s": math.nan}, "delay_s"),
        ({"delay_s": "0.5"}, "delay_s"),
        ({"jitter_s": 10.5}, "jitter_s"),
        ({"jitter_distribution": "gamma"}, "jitter_distribution"),
        ({"jitter_correlation": 1.01}, "jitter_correlation"),
        ({"loss": -0.01}, "loss"),
        ({"loss": True}, "loss"),
        ({"loss_model": "4state"}, "loss_model"),
        ({"loss_model": "gilbert_elliott", "loss": 0.1}, "loss"),
        ({"ge_p": 2.0}, "ge_p"),
        ({"ge_r": -1.0}, "ge_r"),
        ({"ge_loss_bad": 1.1}, "ge_loss_bad"),
        ({"ge_loss_good": -0.1}, "ge_loss_good"),
        ({"duplicate": 1.5}, "duplicate"),
        ({"reorder": 1.5}, "reorder"),
        ({"reorder_gap": -1}, "reorder_gap"),
        ({"reorder_gap": 2.5}, "reorder_gap"),
        ({"rate_bps": 0.0}, "rate_bps"),
        ({"rate_bps": math.inf}, "rate_bps"),
        ({"rate_bps": 1e6, "queue_limit": 0}, "queue_limit"),
        ({"queue_limit": 10}, "queue_limit"),
        ({"preserve_order": 1}, "preserve_order"),
    ],
)
def test_validation_errors_name_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(LinkSpecError) as info:
        LinkDirectionSpec(**kwargs)
    message = str(info.value)
    assert message.startswith(f"{field}={kwargs[field]!r}")
    assert "range" in message or "one of" in message or "True or False" in message


def test_spec_is_frozen() -> None:
    spec = LinkDirectionSpec()
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.delay_s = 1.0  # type: ignore[misc]


def test_seed_must_be_an_integer() -> None:
    with pytest.raises(ValueError, match="seed"):
        LinkPolicy(LinkDirectionSpec(), seed=1.5)  # type: ignore[arg-type]


# --- properties -----------------------------------------------------------------------------

_prob = st.floats(0.0, 1.0)


@st.composite
def _specs(draw: st.DrawFn, preserve_order: bool | None = None) -> LinkDirectionSpec:
    rate = draw(st.one_of(st.none(), st.floats(1e3, 1e7)))
    ge = draw(st.booleans())
    return LinkDirectionSpec(
        delay_s=draw(st.floats(0.0, 2.0)),
        jitter_s=draw(st.floats(0.0, 1.0)),
        jitter_distribution=draw(st.sampled_from(["uniform", "normal", "pareto", "paretonormal"])),
        jitter_correlation=draw(_prob),
        loss=0.0 if ge else draw(_prob),
        loss_model="gilbert_elliott" if ge else "bernoulli",
        ge_p=draw(_prob),
        ge_r=draw(_prob),
        ge_loss_bad=draw(_prob),
        ge_loss_good=draw(_prob),
        duplicate=draw(_prob),
        reorder=0.0 if preserve_order else draw(_prob),
        reorder_gap=draw(st.integers(0, 6)),
        rate_bps=rate,
        queue_limit=None if rate is None else draw(st.one_of(st.none(), st.integers(1, 8))),
        preserve_order=draw(st.booleans()) if preserve_order is None else preserve_order,
    )


_sends = st.lists(st.tuples(st.floats(0.0, 0.05), st.integers(0, 3000)), min_size=1, max_size=80)


@settings(max_examples=150, deadline=None)
@given(_specs(), _sends, st.integers(0, 2**32))
def test_deliveries_never_precede_sends_and_counters_balance(
    spec: LinkDirectionSpec, sends: list[tuple[float, int]], seed: int
) -> None:
    policy = LinkPolicy(spec, seed)
    replay = LinkPolicy(spec, seed)
    now = 100.0
    for gap, size in sends:
        now += gap
        out = policy.route(now, size)
        assert replay.route(now, size) == out
        assert len(out) <= 2
        assert out == sorted(out)
        assert all(t >= now for t in out)
    c = policy.counters
    assert c.sent == len(sends)
    assert c.delivered + c.queue_dropped == c.sent - c.lost + c.duplicated
    assert c.reordered <= c.delivered


@settings(max_examples=150, deadline=None)
@given(_specs(preserve_order=True), _sends, st.integers(0, 2**32))
def test_preserve_order_makes_deliveries_monotone(
    spec: LinkDirectionSpec, sends: list[tuple[float, int]], seed: int
) -> None:
    policy = LinkPolicy(spec, seed)
    now, last = 0.0, -math.inf
    for gap, size in sends:
        now += gap
        for t in policy.route(now, size):
            assert t >= last
            last = t


def test_policy_and_delay_line_emulate_a_link_in_simulated_time() -> None:
    policy = LinkPolicy(LinkDirectionSpec(delay_s=0.54, jitter_s=0.01, preserve_order=True), 1)
    line: DelayLine[int] = DelayLine()
    received: list[tuple[float, int]] = []
    for k in range(2000):
        now = k * DT
        for t in policy.route(now):
            line.push(t, k)
        received.extend((now, seq) for seq in line.pop_due(now))
    seqs = [seq for _, seq in received]
    assert seqs == sorted(seqs) and len(seqs) > 1500
    lags = np.array([now - seq * DT for now, seq in received])
    assert lags.min() >= 0.54 - 0.04 and np.median(lags) == pytest.approx(0.54, abs=0.01)
