"""Tests of zenoh_teleop.common.bilateral.stability.StabilityMonitor with synthetic signals.

Signals are sampled at 100 Hz: kinetic energy (J) of a 1 kg robot oscillating at 1 Hz with
an exponential envelope, speed (m/s) and master-slave gap (m). With ``window_s = 4`` the
envelope factor per window on the energy is ``exp(2 σ window_s)``.
"""

from __future__ import annotations

import math

import pytest

from zenoh_teleop.common.bilateral.stability import StabilityMonitor, Verdict
from zenoh_teleop.common.config import StabilityConfig

RATE_HZ = 100.0
CFG = StabilityConfig(
    max_error_m=1.0,
    max_speed_mps=5.0,
    window_s=4.0,
    growth_factor=2.0,
    growth_windows=3,
    energy_floor_j=1e-3,
)


def oscillation_energy(t_s: float, sigma: float, amplitude_mps: float = 0.1) -> float:
    """Kinetic energy 0.5 m v² of v = A exp(σ t) sin(2π t), m = 1 kg."""
    v = amplitude_mps * math.exp(sigma * t_s) * math.sin(2.0 * math.pi * t_s + 0.3)
    return 0.5 * v * v


def feed(
    monitor: StabilityMonitor, duration_s: float, sigma: float, amplitude: float = 0.1
) -> Verdict:
    verdict = monitor.verdict
    for k in range(round(duration_s * RATE_HZ) + 1):
        t = k / RATE_HZ
        verdict = monitor.update(t, oscillation_energy(t, sigma, amplitude), 0.0, 0.0)
        if not verdict.stable:
            break
    return verdict


def test_a_fresh_monitor_is_stable() -> None:
    monitor = StabilityMonitor(CFG)
    assert monitor.verdict.stable and monitor.verdict.reason == ""
    assert monitor.update(0.0, 0.0, 0.0, 0.0).stable


@pytest.mark.parametrize(
    ("kinetic", "speed", "gap", "words"),
    [
        (0.1, 0.5, 1.5, ["gap", "1.5", "1.0"]),
        (0.1, 6.0, 0.2, ["speed", "6", "5.0"]),
        (math.nan, 0.5, 0.2, ["non-finite"]),
        (0.1, math.inf, 0.2, ["non-finite"]),
        (0.1, 0.5, math.nan, ["non-finite"]),
    ],
)
def test_hard_limits_trip_with_a_reason(
    kinetic: float, speed: float, gap: float, words: list[str]
) -> None:
    monitor = StabilityMonitor(CFG)
    for k in range(50):
        assert monitor.update(k / RATE_HZ, 0.1, 0.5, 0.2).stable
    verdict = monitor.update(0.5, kinetic, speed, gap)
    assert not verdict.stable
    assert verdict.t_s == 0.5
    for word in words:
        assert word in verdict.reason, verdict.reason
    assert monitor.verdict == verdict


def test_limits_are_strict_inequalities() -> None:
    monitor = StabilityMonitor(CFG)
    assert monitor.update(0.0, 0.1, CFG.max_speed_mps, CFG.max_error_m).stable


def test_growing_oscillation_trips_after_growth_windows_windows() -> None:
    # σ = 0.15: energy grows by exp(1.2) ≈ 3.3 per 4 s window (> 2)
    monitor = StabilityMonitor(CFG)
    verdict = feed(monitor, 60.0, sigma=0.15)
    assert not verdict.stable
    assert "kinetic energy" in verdict.reason and "3 windows" in verdict.reason
    # window 1 sets the reference; windows 2, 3, 4 grow: judged at the end of window 4
    assert verdict.t_s == pytest.approx((CFG.growth_windows + 1) * CFG.window_s, abs=1.5 / RATE_HZ)


def test_more_growth_windows_take_longer() -> None:
    cfg = StabilityConfig(window_s=2.0, growth_factor=2.0, growth_windows=5, energy_floor_j=1e-3)
    verdict = feed(StabilityMonitor(cfg), 60.0, sigma=0.3)
    assert not verdict.stable
    assert verdict.t_s == pytest.approx(6 * 2.0, abs=1.5 / RATE_HZ)


def test_growth_below_the_factor_never_trips() -> None:
    # exp(2 · 0.06 · 4) ≈ 1.6 per window: growing, but slower than growth_factor = 2
    verdict = feed(StabilityMonitor(CFG), 40.0, sigma=0.06)
    assert verdict.stable


@pytest.mark.parametrize("sigma", [-0.2, 0.0])
def test_decaying_and_constant_oscillations_never_trip(sigma: float) -> None:
    verdict = feed(StabilityMonitor(CFG), 120.0, sigma=sigma, amplitude=1.0)
    assert verdict.stable


def test_growth_below_the_energy_floor_never_trips() -> None:
    # grows 3.3x per window but stays below 1 mJ for the whole run
    cfg = StabilityConfig(window_s=4.0, growth_factor=2.0, growth_windows=3, energy_floor_j=1e-3)
    verdict = feed(StabilityMonitor(cfg), 24.0, sigma=0.15, amplitude=1e-4)
    assert oscillation_energy(24.0, 0.15, 1e-4) < 1e-3
    assert verdict.stable


@pytest.mark.parametrize(("stop_s", "trips"), [(12.0, False), (16.0, True)])
def test_growth_must_last_growth_windows_in_a_row(stop_s: float, trips: bool) -> None:
    # the envelope grows until stop_s, then stays: 2 growing windows (stable) or 3 (tripped)
    monitor = StabilityMonitor(CFG)
    for k in range(round(60.0 * RATE_HZ) + 1):
        t = k / RATE_HZ
        amp = 0.1 * math.exp(0.15 * min(t, stop_s))
        v = amp * math.sin(2.0 * math.pi * t + 0.3)
        monitor.update(t, 0.5 * v * v, abs(v), 0.0)
    assert monitor.verdict.stable is not trips


def test_growing_windows_must_be_consecutive() -> None:
    # two growing windows, a pause, two more: never three in a row
    monitor = StabilityMonitor(CFG)
    for k in range(round(60.0 * RATE_HZ) + 1):
        t = k / RATE_HZ
        exponent = 0.15 * (min(t, 12.0) + min(max(t - 24.0, 0.0), 8.0))
        v = 0.1 * math.exp(exponent) * math.sin(2.0 * math.pi * t + 0.3)
        monitor.update(t, 0.5 * v * v, abs(v), 0.0)
    assert monitor.verdict.stable


def test_the_first_verdict_is_kept() -> None:
    monitor = StabilityMonitor(CFG)
    first = monitor.update(1.0, 0.1, 0.5, 2.0)  # gap
    assert not first.stable
    later = [
        monitor.update(2.0, 0.1, 99.0, 0.2),  # speed
        monitor.update(3.0, math.nan, 0.5, 0.2),  # non-finite
        monitor.update(4.0, 0.0, 0.0, 0.0),  # perfectly fine again
    ]
    for verdict in later:
        assert verdict == first
    assert monitor.verdict == first
    assert "gap" in monitor.verdict.reason and monitor.verdict.t_s == 1.0


def test_energy_growth_verdict_is_kept_too() -> None:
    monitor = StabilityMonitor(CFG)
    tripped = feed(monitor, 60.0, sigma=0.15)
    assert not tripped.stable
    assert monitor.update(100.0, 0.0, 0.0, 0.0) == tripped
