"""Re-basing the coupling on the peer's current pose when it re-engages after a link loss.

During ``hold`` the two robots move apart (the operator keeps pushing the master against its
hold spring; the slave settles against its environment). Re-engaging on the raw gap would
command ``K · gap`` at once: with the default 30 N/m and a 1.6 m gap that is 48 N, far
beyond anything the operator felt before the loss. Instead, on entering ``align`` after a
loss each side shifts its own pose, as the coupling laws see it, by the gap it measured at
that moment, so the coupling's position and attitude error start at zero (only when the
coupling had faded out completely, α = 0: re-basing a partly faded coupling would drop its
force in one tick; a hold shorter than ``fade_s`` resumes the ramp from its α instead):

    p'(t) = p(t) - (1 - s(t)) · Δp,    ζ'(t) = ζ(t) - (1 - s(t)) · Δζ,
    Δp = p(t_a) - p_peer(t_a),         Δζ = ζ(t_a) - ζ_peer(t_a),
    s(t) = min(1, (t - t_a) / T),      T = max(T_ramp, |Δp| / v_rb, |Δζ| / ω_rb)

so the gap the laws act on closes at no more than ``v_rb`` (m/s) and ``ω_rb`` (rad/s), and
never faster than the supervisor's ramp. Velocities are left untouched (the offset moves the
virtual reference, not the robot). Channel coordinates of :mod:`common.bilateral.control`
(``p_co`` in m, ``ζ_co`` rotation vector in rad); times in s of the supervisor's clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from zenoh_teleop.common.math.geometry import Floats, Vec3


def _gap(own: Floats, peer: Floats) -> Vec3:
    return (own[0] - peer[0], own[1] - peer[1], own[2] - peer[2])


@dataclass(frozen=True)
class ReengageOffset:
    """The offset of one re-engagement: the gap at ``start_s`` and how long it takes to close."""

    start_s: float
    dp_m: Vec3  # own p_co - peer p_co at start_s
    dzeta_rad: Vec3  # own ζ_co - peer ζ_co at start_s
    duration_s: float

    @classmethod
    def at(
        cls,
        start_s: float,
        own_p_m: Floats,
        own_zeta_rad: Floats,
        peer_p_m: Floats,
        peer_zeta_rad: Floats,
        ramp_s: float,
        speed_mps: float,
        angular_speed_radps: float,
    ) -> ReengageOffset:
        """The offset that makes the coupling error zero at ``start_s`` (see the module)."""
        dp, dz = _gap(own_p_m, peer_p_m), _gap(own_zeta_rad, peer_zeta_rad)
        duration = max(ramp_s, math.hypot(*dp) / speed_mps, math.hypot(*dz) / angular_speed_radps)
        return cls(start_s, dp, dz, duration)

    def remaining(self, t_s: float) -> float:
        """``1 - s(t)``: the fraction of the gap still hidden from the laws, in [0, 1]."""
        if not math.isfinite(t_s) or t_s <= self.start_s:
            return 1.0
        return max(0.0, 1.0 - (t_s - self.start_s) / self.duration_s)

    def shifted(self, t_s: float, p_m: Floats, zeta_rad: Floats) -> tuple[Vec3, Vec3]:
        """Own pose as the coupling laws see it at ``t_s``: ``(p', ζ')``."""
        r = self.remaining(t_s)
        dp, dz = self.dp_m, self.dzeta_rad
        return (
            (p_m[0] - r * dp[0], p_m[1] - r * dp[1], p_m[2] - r * dp[2]),
            (zeta_rad[0] - r * dz[0], zeta_rad[1] - r * dz[1], zeta_rad[2] - r * dz[2]),
        )
