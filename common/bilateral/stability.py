"""Online stability verdict for one node: divergence limits and kinetic-energy growth.

A run is called unstable when (a) the gap between this robot's and the peer's estimated
positions, or this robot's speed, exceeds a hard limit, or (b) the peak kinetic energy of
the robot over consecutive windows grows by more than ``growth_factor`` for
``growth_windows`` windows in a row while above ``energy_floor_j``. Kinetic energy is used
rather than total energy because a constant operator force stores potential energy in the
springs of a perfectly stable system, while a delay-induced instability shows up as an
oscillation whose velocity amplitude grows exponentially.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from zenoh_teleop.common.config import StabilityConfig


@dataclass(frozen=True)
class Verdict:
    """``stable`` is False once a divergence was seen; ``reason`` says which and when."""

    stable: bool
    reason: str = ""
    t_s: float = math.nan


class StabilityMonitor:
    """Feeds on one robot's kinetic energy and coupling gap; keeps the first bad verdict."""

    def __init__(self, cfg: StabilityConfig) -> None:
        self._cfg = cfg
        self._window_start_s: float | None = None
        self._window_peak_j = 0.0
        self._previous_peak_j: float | None = None
        self._growing = 0
        self.verdict = Verdict(stable=True)

    def update(self, t_s: float, kinetic_j: float, speed_mps: float, gap_m: float) -> Verdict:
        """Account for one sample at time ``t_s``; returns the verdict so far."""
        if not self.verdict.stable:
            return self.verdict
        cfg = self._cfg
        if not (math.isfinite(kinetic_j) and math.isfinite(gap_m) and math.isfinite(speed_mps)):
            self.verdict = Verdict(False, "non-finite state", t_s)
        elif gap_m > cfg.max_error_m:
            self.verdict = Verdict(
                False, f"master-slave gap {gap_m:.3g} m exceeds {cfg.max_error_m} m", t_s
            )
        elif speed_mps > cfg.max_speed_mps:
            self.verdict = Verdict(
                False, f"speed {speed_mps:.3g} m/s exceeds {cfg.max_speed_mps} m/s", t_s
            )
        else:
            self._account_energy(t_s, kinetic_j)
        return self.verdict

    def _account_energy(self, t_s: float, kinetic_j: float) -> None:
        cfg = self._cfg
        if self._window_start_s is None:
            self._window_start_s = t_s
        if t_s - self._window_start_s < cfg.window_s:
            if kinetic_j > self._window_peak_j:  # max(), without the builtin call
                self._window_peak_j = kinetic_j
            return
        peak = self._window_peak_j
        previous = self._previous_peak_j
        if (
            previous is not None
            and peak > cfg.energy_floor_j
            and peak > cfg.growth_factor * previous
        ):
            self._growing += 1
        else:
            self._growing = 0
        if self._growing >= cfg.growth_windows:
            self.verdict = Verdict(
                False,
                f"kinetic energy grew more than {cfg.growth_factor}x per {cfg.window_s} s window "
                f"for {self._growing} windows (peak {peak:.3g} J)",
                t_s,
            )
        self._previous_peak_j = peak
        self._window_start_s = t_s
        self._window_peak_j = kinetic_j
