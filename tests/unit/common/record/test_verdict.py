"""Tests of common.record.verdict: three-valued verdicts from synthetic robot telemetry.

Each robot's velocity is ``v_z = A exp(σ t) sin(2π t)`` (m/s, 1 kg, 100 Hz rows); the gap is
``0.1 + A exp(σ t) sin(2π t) / 10`` (m). Settling criterion: last window peak energy
<= 1e-5 J and gap movement <= 1e-2 m, decaying over the last 3 windows of 4 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenoh_teleop.common.config import Scenario, load_scenario
from zenoh_teleop.common.record.telemetry import TelemetryLog
from zenoh_teleop.common.record.verdict import classify_run, startup_s

HZ = 100.0


def log(duration_s: float, sigma: float, amplitude: float = 0.1) -> TelemetryLog:
    t = np.arange(0.0, duration_s, 1.0 / HZ)
    wave = amplitude * np.exp(sigma * t) * np.sin(2 * math.pi * t)
    v = np.column_stack([np.zeros_like(t), np.zeros_like(t), wave])
    p = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, 2.0)])
    peer = p.copy()
    peer[:, 2] += 0.1 + wave / 10.0
    cols = {"t": t, "v": v, "omega": np.zeros_like(v), "p_co": p, "peer_p_co": peer}
    return TelemetryLog(header={}, columns=cols, events=[], truncated=False)


def scenario(profile: str = "constant") -> Scenario:
    return load_scenario("paper-contact", [f"operator.profile={profile!r}"])


def judge(sc: Scenario, duration_s: float, sigma: float, amplitude: float = 0.1) -> object:
    logs = {r: log(duration_s, sigma, amplitude) for r in ("master", "slave")}
    return classify_run(sc, logs, True, "")


def test_the_online_unstable_verdict_wins() -> None:
    logs = {r: log(40.0, -1.0) for r in ("master", "slave")}
    v = classify_run(scenario(), logs, False, "master: speed 21 m/s exceeds 20 m/s")
    assert v.verdict == "unstable" and "21 m/s" in v.reason


def test_a_decayed_settled_run_is_stable() -> None:
    v = judge(scenario(), 40.0, -0.5)
    assert v.verdict == "stable", v.reason


def test_a_run_too_short_for_the_windows_is_undetermined_and_says_how_long() -> None:
    sc = scenario()
    v = judge(sc, 10.0, -0.5)
    assert v.verdict == "undetermined"
    assert v.needed_s == pytest.approx(startup_s(sc) + 4 * sc.stability.window_s)
    assert "needs about" in v.reason


def test_a_decaying_but_unsettled_run_estimates_the_time_to_settle() -> None:
    sc = scenario()
    v = judge(sc, 24.0, -0.1)  # energy 0.45x per window
    assert v.verdict == "undetermined" and "still settling" in v.reason
    # peak energy 0.005 exp(-0.2 t) J reaches the settle level at t*; estimated in 4 s windows
    t_star = math.log(0.005 / sc.stability.settle_energy_j) / 0.2
    assert t_star - 4.0 < v.needed_s < t_star + 8.0


def test_slow_growth_below_the_detector_is_never_stable() -> None:
    assert judge(scenario(), 40.0, 0.03).verdict == "undetermined"


@pytest.mark.parametrize(("sigma", "verdict"), [(0.0, "stable"), (0.1, "undetermined")])
def test_driven_runs_need_bounded_peaks(sigma: float, verdict: str) -> None:
    sc = scenario("sine")
    assert judge(sc, 40.0, sigma).verdict == verdict


def test_a_short_driven_run_is_undetermined() -> None:
    sc = scenario("sine")
    v = judge(sc, 20.0, 0.0)
    assert v.verdict == "undetermined"
    assert v.needed_s == pytest.approx(startup_s(sc) + 6 * sc.stability.window_s)


def test_startup_waits_for_a_ramp_and_a_round_trip() -> None:
    sc = load_scenario(
        "paper-contact",
        [
            "operator.profile='ramp'",
            "operator.start_s=2",
            "operator.ramp_s=10",
            "link.m2s_delay_s=0.5",
            "link.s2m_delay_s=1",
        ],
    )
    assert startup_s(sc) == pytest.approx(13.5)


def test_startup_waits_for_the_operator_to_let_go_within_the_run() -> None:
    sc = load_scenario("paper-contact", ["operator.stop_s=12", "run.duration_s=60"])
    assert startup_s(sc) == pytest.approx(12.0)
    later = load_scenario("paper-contact", ["operator.stop_s=70", "run.duration_s=60"])
    assert startup_s(later) == pytest.approx(1.0)
