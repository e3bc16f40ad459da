"""Paper A's PD coupling made passive by a time-domain passivity observer and controller.

Coupling: the PD law of :mod:`zenoh_teleop.common.bilateral.coupling.paper`,
``F = -K_v (qdot - qdot_peer) - K_p (q - q_peer) - d qdot``. Each side measures the energy at its
port (:class:`common.bilateral.coupling.energy.PortEnergy`) and sends its cumulative input ``e_in``
with
every message.

Passivity observer (J.-H. Ryu & C. Preusche, "Stable bilateral control of teleoperators under
time-varying communication delay: time domain passivity approach", ICRA 2007; J. Artigas,
J.-H. Ryu, C. Preusche, "Time domain passivity control for position-position teleoperation
architectures", Presence 19(5), 2010). The channel (both laws and the network) is passive if
it never delivers more than it was given. Each port may deliver what it took in itself and
the share ``σ = popc_share`` of what the peer reported; per axis its budget is

    W(t) = (1 - σ) e_in,own(t) + σ e_in,peer(t - T) - e_out,own(t) ≥ 0.

Summed over both ports this gives ``Σ e_out ≤ Σ e_in``. ``σ = 1`` is Ryu & Preusche's
directional condition (a port delivers only what the other put in); with it the PD coupling
locks up: the energy a side stores in its own coupling spring cannot come back to it, and both
robots end up held off equilibrium. Energy inputs only grow, so a delayed, jittered or lost
report only *under*-states the peer's input: the observer needs the newest message only and no
delay value, and stays conservative under any delay, jitter or loss.

Passivity controller (Hannaford & Ryu 2002, impedance form: it acts on the force at the port).
A force ``F`` held over the next period ``dt`` does the work ``F · Δq`` with
``Δq = (v0 + F dt/m) dt``, where ``v0 = qdot + a_ext dt`` includes the acceleration of everything
else (operator, environment), estimated from the last period: ``a_ext = Δqdot/dt - F_prev/m``.
The PC applies the force closest to the PD force whose predicted work stays within the budget,
``F · (v0 + F dt/m) dt ≤ max(W, 0)``: a clip of ``F`` to an interval that always contains 0, so
the PC only ever *reduces* the coupling force (it is bounded by the PD force) and never
blocks forces that take energy out of the robot. Predicting
the work over the period matters: with the same-sample power ``F · qdot`` a force switched on
at low speed accelerates the robot within the period, and the unpredicted ``F² dt²/m`` per
period adds up to joules per minute at 500 Hz with unit masses. ``popc_mass`` is the robot's
mass (kg) or inertia (kg m²) per axis; an underestimate is safe (it overstates the work).

Passive is not convergent: with ``d = 0`` the PC leaves an almost lossless oscillation that
decays over minutes; a little local damping (``d`` = 2-3 N s/m for the simulation-1 gains, an
order of magnitude below the P+d bound) makes it settle.
"""

from __future__ import annotations

import math
from itertools import repeat

from zenoh_teleop.common.bilateral.coupling.base import (
    ZERO3,
    ChannelSample,
    CouplingGains,
    CouplingLaw,
    Vec3,
)


def passive_clip(force: float, v0: float, budget_j: float, gain: float, dt_s: float) -> float:
    """The force closest to ``force`` whose work over the period ``F·(v0 + F·gain)·dt`` stays
    within ``max(budget_j, 0)`` (one axis; ``gain`` = dt/m in m/s per N)."""
    # F·(v0 + F·gain)·dt ≤ B holds for F in [lo, hi] ∋ 0
    # max(), min() written out below (same results, NaN alike): a builtin call costs more
    budget = 0.0 if budget_j < 0.0 else budget_j
    room = math.sqrt(v0 * v0 + 4.0 * gain * budget / dt_s)
    lo, hi = (-v0 - room) / (2.0 * gain), (-v0 + room) / (2.0 * gain)
    above_lo = lo if lo > force else force
    return hi if hi < above_lo else above_lo


class PassivityControlledLaw(CouplingLaw):
    """PD coupling with passivity observer/controller on this side's port.

    Attributes (three floats each, but the count):
        budget_j: ``W`` per axis at the last update (J).
        reduction: PD force minus the applied force in the last update (N per axis).
        pc_active_steps: number of updates in which the PC acted on some axis.
    """

    def __init__(self, side: str, gains: CouplingGains) -> None:
        super().__init__(side)
        self.K_p, self.K_v, self.d = gains.K_p, gains.K_v, gains.damping
        self.mass = gains.popc_mass
        self.share = gains.popc_share
        self.budget_j: Vec3 = ZERO3
        self.reduction: Vec3 = ZERO3
        self.pc_active_steps = 0
        self._qdot_prev: Vec3 | None = None
        self._force_prev: Vec3 = ZERO3

    def _force(self, own: ChannelSample, dt_s: float) -> Vec3:
        peer, e = self.peer, self.energy
        axes = map(
            _pc_axis,
            self.K_p, self.K_v, self.d, self.mass, own.q, own.qdot,
            peer.q if peer is not None else _NO_PEER, peer.qdot if peer is not None else _NO_PEER,
            self._qdot_prev if self._qdot_prev is not None else _NO_PEER, self._force_prev,
            e.e_in, e.e_out, self.peer_e_in, repeat(self.share), repeat(dt_s),
        )  # fmt: skip
        applied, self.budget_j, self.reduction = zip(*axes, strict=True)
        if self.reduction != ZERO3:  # the PC acted on some axis
            self.pc_active_steps += 1
        self._qdot_prev = (float(own.qdot[0]), float(own.qdot[1]), float(own.qdot[2]))
        self._force_prev = applied
        return applied


_NO_PEER = (None, None, None)


def _pc_axis(
    K_p: float, K_v: float, d: float, mass: float, q: float, qdot: float,
    q_peer: float | None, qdot_peer: float | None, qdot_prev: float | None, force_prev: float,
    e_in: float, e_out: float, peer_e_in: float, share: float, dt_s: float,
) -> tuple[float, float, float]:  # fmt: skip
    """One axis: the PD force, clipped to the port's budget ``W``; ``(applied, W, reduction)``."""
    force = -d * qdot
    if q_peer is not None and qdot_peer is not None:
        force = force - K_v * (qdot - qdot_peer) - K_p * (q - q_peer)
    gain = dt_s / mass  # velocity change per N over one period (m/s per N)
    v0 = qdot
    if qdot_prev is not None:  # plus what everything else did to the robot last period
        v0 = qdot + ((qdot - qdot_prev) - force_prev * gain)
    budget = (1.0 - share) * e_in + share * peer_e_in - e_out
    applied = passive_clip(force, v0, budget, gain, dt_s)
    return applied, budget, force - applied
