"""Paper A's bilateral PD coupling (eqs. 16-17, 51-52) in channel coordinates, delay-unaware.

``F = -K_v (qdot_own - qdot_peer) - K_p (q_own - q_peer) - d qdot_own`` with the newest peer
sample held (zero-order hold); ``d = 0`` is the published law. With ``q = -p_co`` this is
``common.bilateral.control``'s ``f = -K_v (v_own - v_peer) + K_p (p_own - p_peer) - d v_own``.

The law ignores the link delay. With the simulation-1 gains (K_p = 30, K_v = 10, unit masses)
and the experiment's 0.54 s / 0.88 s delays it is unstable: the delayed spring and damper pump
energy into the robots (see tests/unit/common/coupling). Kept as the reference and baseline.
"""

from __future__ import annotations

from zenoh_teleop.common.bilateral.coupling.base import (
    ChannelSample,
    CouplingGains,
    CouplingLaw,
    Vec3,
    per_axis,
)


def pd_force(
    K_p: float, K_v: float, d: float, q: float, qdot: float, q_peer: float, qdot_peer: float
) -> float:
    """One axis of ``F = -K_v (qdot - qdot_peer) - K_p (q - q_peer) - d qdot`` (eqs. 16-17,
    51-52)."""
    return -K_v * (qdot - qdot_peer) - K_p * (q - q_peer) + -d * qdot


def damper_force(d: float, qdot: float) -> float:
    """One axis of the local damping ``-d qdot`` (N), all a law applies before a peer sample."""
    return -d * qdot


class PaperLaw(CouplingLaw):
    """The published PD coupling plus optional local damping ``gains.damping``."""

    def __init__(self, side: str, gains: CouplingGains) -> None:
        super().__init__(side)
        self.K_p, self.K_v, self.d = gains.K_p, gains.K_v, gains.damping

    def _force(self, own: ChannelSample, dt_s: float) -> Vec3:
        peer = self.peer
        if peer is None:
            return per_axis(damper_force, self.d, own.qdot)
        return per_axis(pd_force, self.K_p, self.K_v, self.d, own.q, own.qdot, peer.q, peer.qdot)
