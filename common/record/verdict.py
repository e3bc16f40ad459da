"""The run's three-valued stability verdict: ``stable``, ``unstable`` or ``undetermined``.

``unstable`` comes from the online monitor (:mod:`common.bilateral.stability`: hard limits or
growth of
the windowed peak kinetic energy). A run that was not found unstable is ``stable`` only with
positive evidence, read from each robot's telemetry (``t`` s, ``v`` m/s, ``omega`` rad/s,
``p_co`` and ``peer_p_co`` m) in windows of ``[stability] window_s`` that start after the
start-up transient (:func:`startup_s`):

* **Settling runs** (operator wrench constant, or a step or ramp to a constant): the peak
  kinetic energy of each of the last ``growth_windows`` windows is below the previous one's
  (or below ``settle_energy_j``), and in the last window it is at most ``settle_energy_j`` and
  the master-slave gap moves by at most ``settle_gap_m`` (the gap settles to its static value,
  ``-K_p⁻¹ f_op``, not to zero).
* **Driven runs** (sine, piecewise): at least ``2 · growth_windows`` windows, and the highest
  peak of the last ``growth_windows`` windows is at most ``growth_factor`` times the highest
  before them (or below ``energy_floor_j``). A mode growing at the slowest rate the monitor
  catches (``growth_factor`` per window) would exceed that by ``growth_factor^(growth_windows-1)``.

Anything else is ``undetermined``, with the reason and, where it can be estimated, the
duration that would decide (``needed_s``): the start-up plus the missing windows, or the time
the measured per-window decay needs to reach the settle thresholds. Both robots must be stable.
Pure numpy; kinetic energies use the masses the coupling laws assume (kg, kg m²).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from zenoh_teleop.common.config import Scenario, StabilityConfig
from zenoh_teleop.common.math.geometry import Array
from zenoh_teleop.common.record.telemetry import TelemetryLog

VERDICTS = ("stable", "unstable", "undetermined")
SETTLING_PROFILES = ("constant", "step", "ramp")


@dataclass(frozen=True)
class RunVerdict:
    """``verdict`` in :data:`VERDICTS`, why, and the duration (s) that could decide (or NaN)."""

    verdict: str
    reason: str
    needed_s: float = math.nan


@dataclass(frozen=True)
class Windows:
    """Per full window after the start-up: peak kinetic energy (J), gap spread (m), end (s)."""

    peaks: Array
    spreads: Array
    ends: Array


def startup_s(scenario: Scenario) -> float:
    """End of the start-up transient (s): coupling ramped in, operator input at its final
    shape (step/ramp; let go at ``stop_s`` within the run), plus one round trip for the peer
    to answer."""
    op, link = scenario.operator, scenario.link
    start = scenario.safety.ramp_s
    if op.profile == "step":
        start = max(start, op.start_s)
    elif op.profile == "ramp":
        start = max(start, op.start_s + op.ramp_s)
    if op.profile in SETTLING_PROFILES and op.stop_s < scenario.run.duration_s:
        start = max(start, op.stop_s)
    return start + link.m2s_delay_s + link.s2m_delay_s


def robot_masses(scenario: Scenario, role: str) -> tuple[float, Array]:
    """Mass (kg) and inertia (kg m², per axis) of ``role`` as its coupling laws see it."""
    if role == "slave" and scenario.robot.slave == "arm":
        arm = scenario.arm
        return arm.M_p[0] / arm.motion_scale**2, np.array(arm.M_o, dtype=float)
    return scenario.robot.mass_kg, np.array(scenario.robot.inertia, dtype=float)


def kinetic_and_gap(scenario: Scenario, role: str, log: TelemetryLog) -> tuple[Array, Array, Array]:
    """Time (s), kinetic energy (J) and master-slave gap (m; 0 before the first peer state).

    Missing velocity columns count as rest and a missing peer column as no gap.
    """
    mass, inertia = robot_masses(scenario, role)
    cols = log.columns
    t = np.asarray(cols.get("t", np.zeros(0)), dtype=float)
    none = np.zeros((t.size, 3))
    v = np.asarray(cols.get("v", none), dtype=float)
    w = np.asarray(cols.get("omega", none), dtype=float)
    kinetic = 0.5 * mass * np.sum(v * v, axis=1) + 0.5 * np.sum(inertia * w * w, axis=1)
    p = np.asarray(cols.get("p_co", none), dtype=float)
    d = p - np.asarray(cols.get("peer_p_co", p), dtype=float)
    gap = np.nan_to_num(np.linalg.norm(d, axis=1), nan=0.0)
    return t, np.nan_to_num(kinetic, nan=0.0), gap


def windows(t: Array, kinetic: Array, gap: Array, t0: float, window_s: float) -> Windows:
    """The full windows ``[t0 + k W, t0 + (k+1) W)`` the samples cover."""
    if t.size == 0:
        return Windows(np.zeros(0), np.zeros(0), np.zeros(0))
    n = max(0, math.floor((t[-1] - t0) / window_s + 1e-9))
    peaks, spreads, ends = np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(n):
        lo, hi = t0 + k * window_s, t0 + (k + 1) * window_s
        sel = (t >= lo) & (t < hi) if k < n - 1 else (t >= lo) & (t <= hi + 1e-9)
        if sel.any():
            peaks[k] = float(np.max(kinetic[sel]))
            spreads[k] = float(np.ptp(gap[sel]))
        ends[k] = hi
    return Windows(peaks, spreads, ends)


def _windows_needed(current: float, target: float, ratio: float) -> float:
    """Windows a geometric decay by ``ratio`` per window needs from ``current`` to ``target``."""
    if current <= target:
        return 0.0
    if not 0.0 < ratio < 1.0:
        return math.inf
    return math.ceil(math.log(target / current) / math.log(ratio))


def classify_settling(w: Windows, cfg: StabilityConfig, t0: float) -> RunVerdict:
    """Constant operator input: decayed and settled (module docstring)."""
    gw, width = cfg.growth_windows, cfg.window_s
    n = w.peaks.size
    if n < gw + 1:
        need = t0 + (gw + 1) * width
        return RunVerdict(
            "undetermined",
            f"run ended before {gw + 1} windows of {width:g} s after the start-up "
            f"({t0:.1f} s); needs about {need:.0f} s",
            need,
        )
    e_settle, g_settle = cfg.settle_energy_j, cfg.settle_gap_m
    last = w.peaks[-gw - 1 :]
    decaying = all(b < a or b <= e_settle for a, b in itertools.pairwise(last))
    e_last, s_last = float(w.peaks[-1]), float(w.spreads[-1])
    if decaying and e_last <= e_settle and s_last <= g_settle:
        return RunVerdict(
            "stable",
            f"kinetic energy decayed to {e_last:.2g} J (settled: <= {e_settle:g} J) and the "
            f"master-slave gap moved {s_last:.2g} m (<= {g_settle:g} m) in the last window",
        )
    if not decaying:
        need = float(w.ends[-1]) + (gw + 1) * width
        peaks = ", ".join(f"{p:.3g}" for p in last)
        return RunVerdict(
            "undetermined",
            f"kinetic energy did not decay over the last {gw + 1} windows (peaks {peaks} J); "
            f"needs about {need:.0f} s for the growth test",
            need,
        )
    e_ratio = float(w.peaks[-1] / w.peaks[-2]) if w.peaks[-2] > 0 else 0.0
    s_ratio = float(w.spreads[-1] / w.spreads[-2]) if w.spreads[-2] > 0 else 0.0
    more = max(
        _windows_needed(e_last, e_settle, e_ratio),
        _windows_needed(s_last, g_settle, math.sqrt(max(e_ratio, s_ratio**2))),
    )
    need = float(w.ends[-1]) + more * width
    return RunVerdict(
        "undetermined",
        f"still settling: kinetic energy {e_last:.2g} J and gap movement {s_last:.2g} m in the "
        f"last window (settled: <= {e_settle:g} J, <= {g_settle:g} m); "
        + (f"needs about {need:.0f} s" if math.isfinite(need) else "decay too slow to estimate"),
        need,
    )


def classify_driven(w: Windows, cfg: StabilityConfig, t0: float) -> RunVerdict:
    """Time-varying operator input: bounded peaks, no growth (module docstring)."""
    gw, width = cfg.growth_windows, cfg.window_s
    n = w.peaks.size
    if n < 2 * gw:
        need = t0 + 2 * gw * width
        return RunVerdict(
            "undetermined",
            f"run ended before {2 * gw} windows of {width:g} s after the start-up "
            f"({t0:.1f} s); needs about {need:.0f} s",
            need,
        )
    before, last = float(np.max(w.peaks[: n - gw])), float(np.max(w.peaks[n - gw :]))
    if last <= cfg.energy_floor_j or last <= cfg.growth_factor * before:
        return RunVerdict(
            "stable",
            f"windowed peak kinetic energy bounded over {n} windows: {last:.3g} J in the last "
            f"{gw} against {before:.3g} J before (<= {cfg.growth_factor:g}x)",
        )
    need = float(w.ends[-1]) + (gw + 1) * width
    return RunVerdict(
        "undetermined",
        f"windowed peak kinetic energy rose {last / before:.3g}x in the last {gw} windows; "
        f"needs about {need:.0f} s for the growth test",
        need,
    )


def classify_run(
    scenario: Scenario, logs: Mapping[str, TelemetryLog], stable_online: bool, instability: str
) -> RunVerdict:
    """The run's verdict from the online result and both robots' telemetry."""
    if not stable_online:
        return RunVerdict("unstable", instability)
    cfg, t0 = scenario.stability, startup_s(scenario)
    settling = scenario.operator.profile in SETTLING_PROFILES
    parts: list[tuple[str, RunVerdict]] = []
    for role in ("master", "slave"):
        t, kinetic, gap = kinetic_and_gap(scenario, role, logs[role])
        w = windows(t, kinetic, gap, t0, cfg.window_s)
        classify = classify_settling if settling else classify_driven
        parts.append((role, classify(w, cfg, t0)))
    if all(v.verdict == "stable" for _, v in parts):
        return RunVerdict("stable", "; ".join(f"{r}: {v.reason}" for r, v in parts))
    open_ = [(r, v) for r, v in parts if v.verdict != "stable"]
    needed = [v.needed_s for _, v in open_]
    return RunVerdict(
        "undetermined",
        "; ".join(f"{r}: {v.reason}" for r, v in open_),
        max(needed) if all(math.isfinite(x) for x in needed) else math.nan,
    )
