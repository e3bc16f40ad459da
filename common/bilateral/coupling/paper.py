"""Paper A's bilateral PD coupling (eqs. 16-17, 51-52) in channel coordinates, delay-unaware.

``F = -K_v (qdot_own - qdot_peer) - K_p (q_own - q_peer) - d qdot_own`` with the newest peer
sample held (zero-order hold); ``d = 0`` is the published law. With ``q = -p_co`` this is
``common.bilateral.control``'s ``f = -K_v (v_own - v_peer) + K_p (p_own - p_peer) - d v_own``.

The law ignores the link delay. With the simulation-1 gains (K_p = 30, K_v = 10, unit masses)
and the experiment's 0.54 s / 0.88 s delays it is unstable: the delayed spring and damper pump
energy into the robots (see tests/unit/common/coupling). Kept as the reference and baseline.
"""

from __future__ import annotations

import numpy as np

from zenoh_teleop.common.bilateral.coupling.base import ChannelSample, CouplingGains, CouplingLaw
from zenoh_teleop.common.math.geometry import Array


class PaperLaw(CouplingLaw):
    """The published PD coupling plus optional local damping ``gains.damping``."""

    def __init__(self, side: str, gains: CouplingGains) -> None:
        super().__init__(side)
        self.K_p = np.array(gains.K_p)
        self.K_v = np.array(gains.K_v)
        self.d = np.array(gains.damping)
        self._minus_d, self._minus_K_v = -self.d, -self.K_v  # the same products, fewer calls

    def _force(self, own: ChannelSample, dt_s: float) -> Array:
        # F = -K_v (qdot - qdot_peer) - K_p (q - q_peer) - d qdot  (eqs. 16-17, 51-52)
        local: Array = self._minus_d * own.qdot
        peer = self.peer
        if peer is None:
            return local
        return self._minus_K_v * (own.qdot - peer.qdot) - self.K_p * (own.q - peer.q) + local
