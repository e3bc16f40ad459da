"""Energy flowing through the ports of the bilateral channel, and a monitor of the channel.

The *channel* is everything between the two robots: both coupling laws and the network. Its
port at one robot carries the power ``P = -F_own · qdot_own`` (W) *into* the channel: the
control force ``F_own`` does work ``F_own · qdot_own`` on the robot, so the robot gives the
channel the opposite. ``P > 0``: the robot pushes energy into the channel (it moves against the
control force); ``P < 0``: the channel drives the robot. Per axis, in J:

* ``e_in``  = ∫ max(P, 0) dt, energy put into the channel at this port;
* ``e_out`` = ∫ max(-P, 0) dt, energy the channel delivered to this robot.

A passive channel never delivers more than it was given: ``Σ_ports (e_in - e_out) ≥ 0`` at all
times (Hannaford & Ryu 2002, "Time-domain passivity control of haptic interfaces", IEEE TRA
18(1)). Work is accounted for a zero-order-hold force as the force held over a control period
times the velocity at its end, ``-F_{k-1} · qdot_k · dt``: exact for a semi-implicit Euler
plant (it moves by ``qdot_k · dt`` in that period) and one period late by construction. The
same-sample product ``F_k · qdot_k`` misses ``F_k · Δqdot · dt``, which is of one sign when a
controller switches forces and adds up to joules over a minute at 500 Hz.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping

import numpy as np

from zenoh_teleop.common.math.geometry import Array, Floats


class PortEnergy:
    """Cumulative energy through one robot's port of the channel, per axis (J).

    Call :meth:`step` with the velocity at the start of each control period, then
    :meth:`apply` with the force chosen for it (the coupling laws do both in ``update``).
    ``e_in`` and ``e_out`` are three floats each.
    """

    def __init__(self) -> None:
        self.e_in: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.e_out: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.elapsed_s = 0.0
        self._force: Floats = (0.0, 0.0, 0.0)

    def step(self, qdot: Floats, dt_s: float) -> None:
        """Add the work of the force held over the last ``dt_s`` (s), ending at ``qdot`` (m/s).

        Per axis, ``P = -F_{k-1} · qdot_k``: ``e_in += max(P, 0) dt``, ``e_out += max(-P, 0) dt``.
        """
        (i0, i1, i2), (o0, o1, o2) = self.e_in, self.e_out
        (f0, f1, f2), (v0, v1, v2) = self._force, qdot
        p0, p1, p2 = -f0 * v0, -f1 * v1, -f2 * v2
        # max(p, 0.0) and max(-p, 0.0), written out: a builtin call costs more than the rest
        self.e_in = (
            i0 + (0.0 if p0 < 0.0 else p0) * dt_s,
            i1 + (0.0 if p1 < 0.0 else p1) * dt_s,
            i2 + (0.0 if p2 < 0.0 else p2) * dt_s,
        )
        self.e_out = (
            o0 + (0.0 if -p0 < 0.0 else -p0) * dt_s,
            o1 + (0.0 if -p1 < 0.0 else -p1) * dt_s,
            o2 + (0.0 if -p2 < 0.0 else -p2) * dt_s,
        )
        self.elapsed_s += dt_s

    def apply(self, force: Floats) -> None:
        """The force ``F_own`` (N, three floats) held on the robot until the next :meth:`step`."""
        self._force = force

    @property
    def net(self) -> Array:
        """Energy absorbed by the channel at this port so far, ``e_in - e_out`` (J per axis)."""
        return np.subtract(self.e_in, self.e_out)

    @property
    def net_total_j(self) -> float:
        """``e_in - e_out`` summed over the axes (J)."""
        (i0, i1, i2), (o0, o1, o2) = self.e_in, self.e_out
        return (i0 - o0) + (i1 - o1) + (i2 - o2)

    def fields(self) -> dict[str, tuple[float, ...]]:
        """Message fields ``e_in`` and ``e_out`` (J per axis; bare names)."""
        return {"e_in": self.e_in, "e_out": self.e_out}


def _total(fields: Mapping[str, tuple[float, ...]], name: str) -> float | None:
    value = fields.get(name)
    if not isinstance(value, tuple | list) or len(value) != 3:
        return None
    total = math.fsum(value)
    return total if math.isfinite(total) else None


class ChannelEnergyMonitor:
    """Flags a channel that as a whole generated energy, from both ports' reports.

    The balance ``B(t) = Σ_ports (e_in - e_out)`` (J, summed over axes) is evaluated at the
    send time ``t`` of the newest peer report, with this side's energies interpolated from its
    own history at that same time, so the network delay does not bias it. Times must share one
    base (e.g. the nodes' simulated time ``ts``; a clock offset only shifts the comparison).
    The channel is flagged when ``B < -(tolerance_j + relative_tolerance · Σ e_in)``.

    Attributes:
        balance_j: newest balance (J), None before both sides have reported.
        worst_balance_j: lowest balance seen (J).
        flagged: True once the balance went below the tolerance (latched).
    """

    def __init__(
        self, tolerance_j: float = 0.05, relative_tolerance: float = 0.02, history_s: float = 10.0
    ) -> None:
        for name, value in (
            ("tolerance_j", tolerance_j),
            ("relative_tolerance", relative_tolerance),
            ("history_s", history_s),
        ):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r}: must be a finite number >= 0")
        self.tolerance_j = tolerance_j
        self.relative_tolerance = relative_tolerance
        self.history_s = history_s
        self._own: deque[tuple[float, float, float]] = deque()
        self._peer_t = -math.inf
        self.balance_j: float | None = None
        self.worst_balance_j = math.inf
        self.flagged = False

    def record_own(self, t_s: float, energy: PortEnergy) -> None:
        """This side's port energies at time ``t_s`` (s); call once per control period."""
        (i0, i1, i2), (o0, o1, o2) = energy.e_in, energy.e_out
        self._own.append((t_s, i0 + i1 + i2, o0 + o1 + o2))
        while len(self._own) > 2 and self._own[0][0] < t_s - self.history_s:
            self._own.popleft()

    def record_peer(self, t_s: float, fields: Mapping[str, tuple[float, ...]]) -> bool:
        """The peer's report (its ``e_in``/``e_out`` fields) sent at ``t_s`` (s).

        Returns True if the report was newer and well-formed, and updated the balance.
        """
        e_in, e_out = _total(fields, "e_in"), _total(fields, "e_out")
        if e_in is None or e_out is None or t_s <= self._peer_t or not self._own:
            return False
        self._peer_t = t_s
        own_in, own_out = self._own_at(t_s)
        balance = own_in + e_in - own_out - e_out
        self.balance_j = balance
        self.worst_balance_j = min(self.worst_balance_j, balance)
        if balance < -(self.tolerance_j + self.relative_tolerance * (own_in + e_in)):
            self.flagged = True
        return True

    def _own_at(self, t_s: float) -> tuple[float, float]:
        """Own (e_in, e_out) at ``t_s``, interpolated; clamped to the history's ends."""
        hist = self._own
        # peer times only increase, so history before the bracketing pair is never needed again
        while len(hist) > 1 and hist[1][0] <= t_s:
            hist.popleft()
        t0, in0, out0 = hist[0]
        if len(hist) == 1 or t_s <= t0:
            return in0, out0
        t1, in1, out1 = hist[1]
        w = (t_s - t0) / (t1 - t0) if t1 > t0 else 1.0
        return in0 + w * (in1 - in0), out0 + w * (out1 - out0)
