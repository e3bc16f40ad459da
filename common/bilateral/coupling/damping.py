"""P+d coupling: delayed position spring plus local damping, stable for bounded delays.

Law (per axis, the peer's newest sample held):

    F_own = -K_p (q_own - q_peer(t - T)) - d_own qdot_own

There is no velocity coupling: the paper's ``K_v`` term is not used here. Over a delayed
channel ``K_v (qdot_own - qdot_peer(t - T))`` is at best neutral: its local half dissipates what
its delayed half can inject (Young's inequality), so it adds no stability margin, and at a
1.42 s round trip the delayed half is a lagging force the operator feels as drag. Without it
the proof below applies as is. Static force reflection is exact (at rest only the springs act:
``F_env = F_op``); free-motion position error goes to zero (Nuño et al. 2009).

Stability condition (delay-dependent, sufficient). With ``T_m2s``, ``T_s2m`` the one-way delays
(constant, or upper bounds of time-varying ones), per axis:

    4 d_m d_s > K_p,m K_p,s (T_m2s + T_s2m)²

It is the damping-injection ("P+d") condition of the line of work of E. Nuño, L. Basañez,
R. Ortega et al.: "A globally stable PD controller for bilateral teleoperators", IEEE T-RO 24(3),
2008; "Position tracking for non-linear teleoperators with variable time delay", IJRR 28(7),
2009 (with M. W. Spong; P-like and PD-like control, bounded velocities and position error,
convergence in free motion); surveyed in "Passivity-based control for bilateral teleoperation:
a tutorial", Automatica 47(3), 2011. Compare D. Lee & M. W. Spong, "Passive bilateral
teleoperation with constant time delay", IEEE T-RO 22(2), 2006 (PD with extra dissipation sized by
an upper bound of the round-trip delay). Only the abstracts could be consulted here, so the form
above is not quoted from the papers: it is the one the derivation below gives, and the tests
check it on the harness. Derivation (re-done here): with
``V = ½ m_m qdot_m²/K_m + ½ m_s qdot_s²/K_s + ½ (q_m - q_s)²`` and
``q_peer(t-T) = q_peer(t) - ∫_{t-T}^t qdot_peer``,
``dV/dt = -(d_m/K_m) qdot_m² - (d_s/K_s) qdot_s² - qdot_m ∫qdot_s - qdot_s ∫qdot_m``; the bound
``-2∫x∫_{t-T}^t y ≤ α‖x‖² + (T²/α)‖y‖²`` makes ``V`` non-increasing (operator and environment
aside) if ``2 d_m/K_m > α_m + T_m2s²/α_s`` and ``2 d_s/K_s > α_s + T_s2m²/α_m`` for some
``α > 0``; choosing ``α_m = (2 d_m/K_m) T_s2m/(T_m2s+T_s2m)``, ``α_s`` alike, such α exist iff
the condition above holds (also checked numerically over random gains and delays).

For K_p = 30 and the 0.54 s / 0.88 s link: ``d_m = d_s > 30 · 1.42 / 2 = 21.3`` N s/m. On the
delayed two-mass harness (unit masses) the law is stable at 22 and also at 8 but diverges at
2-3: the bound is sufficient, about 3-4 times conservative there; heavy damping costs settling
time (contact: 0.25 % force error 58 s after the operator's step).
"""

from __future__ import annotations

import math

from zenoh_teleop.common.bilateral.coupling.base import (
    ChannelSample,
    CouplingGains,
    CouplingLaw,
    Vec3,
    per_axis,
)
from zenoh_teleop.common.bilateral.coupling.paper import damper_force

AXES = ("x", "y", "z")


def p_plus_d_force(K_p: float, d: float, q: float, qdot: float, q_peer: float) -> float:
    """One axis of ``F = -K_p (q - q_peer) - d qdot`` (N)."""
    return -K_p * (q - q_peer) + -d * qdot


class DampingLaw(CouplingLaw):
    """P+d coupling: ``F = -K_p (q - q_peer) - d qdot`` (``gains.K_v`` unused)."""

    def __init__(self, side: str, gains: CouplingGains) -> None:
        super().__init__(side)
        self.K_p, self.d = gains.K_p, gains.damping

    def _force(self, own: ChannelSample, dt_s: float) -> Vec3:
        peer = self.peer
        if peer is None:
            return per_axis(damper_force, self.d, own.qdot)
        return per_axis(p_plus_d_force, self.K_p, self.d, own.q, own.qdot, peer.q)


def minimum_damping(K_p_m: float, K_p_s: float, round_trip_s: float) -> float:
    """Equal damping on both sides at the bound: ``d = sqrt(K_p,m K_p,s) (T_m2s + T_s2m) / 2``."""
    return math.sqrt(K_p_m * K_p_s) * round_trip_s / 2.0


def check_damping_condition(
    gains_m: CouplingGains,
    gains_s: CouplingGains,
    T_m2s: float | None = None,
    T_s2m: float | None = None,
) -> list[str]:
    """Warnings, one per axis violating ``4 d_m d_s > K_p,m K_p,s (T_m2s + T_s2m)²``.

    Delays in s (upper bounds if they vary); if either is None the round trip is the larger
    ``delay_hint_s`` of the two gains. Axes without coupling (a zero K_p) are skipped. An empty
    list means the sufficient condition holds on every axis.
    """
    if T_m2s is None or T_s2m is None:
        round_trip = max(gains_m.delay_hint_s, gains_s.delay_hint_s)
        source = "delay_hint_s"
    else:
        for name, value in (("T_m2s", T_m2s), ("T_s2m", T_s2m)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r}: must be a finite delay >= 0 s")
        round_trip = T_m2s + T_s2m
        source = f"T_m2s + T_s2m = {T_m2s:g} + {T_s2m:g} s"
    warnings = []
    for i, axis in enumerate(AXES):
        k_m, k_s = gains_m.K_p[i], gains_s.K_p[i]
        d_m, d_s = gains_m.damping[i], gains_s.damping[i]
        if k_m == 0.0 or k_s == 0.0:
            continue
        lhs = 4.0 * d_m * d_s
        rhs = k_m * k_s * round_trip**2
        if not lhs > rhs:
            warnings.append(
                f"coupling axis {axis}: 4·d_m·d_s = 4·{d_m:g}·{d_s:g} = {lhs:.4g} is not > "
                f"K_p,m·K_p,s·(round trip)² = {k_m:g}·{k_s:g}·{round_trip:g}² = {rhs:.4g} "
                f"({source}); P+d stability is not guaranteed: use d_m = d_s > "
                f"{minimum_damping(k_m, k_s, round_trip):.3g}"
            )
    return warnings
