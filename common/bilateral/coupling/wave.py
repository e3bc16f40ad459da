"""Wave-variable (scattering) coupling, passive for any constant delay, with drift correction.

Architecture (G. Niemeyer & J.-J. E. Slotine, "Stable adaptive teleoperation", IEEE J. Oceanic
Eng. 16(1), 1991; "Telemanipulation with time delays", IJRR 23(9), 2004), per axis, wave
impedance ``b`` (N s/m; N m s/rad for attitude). Who sends what:

    master ──u_m, U_m (+ its sample q_m, qdot_m)──► T_m2s ──► slave
    master ◄──────────── v_s ◄── T_s2m ◄────────────────── slave

* Master (velocity in, force out). From its velocity and the newest ``v_m`` it forms the
  channel force and the forward wave, ``F_m = b qdot_m - sqrt(2b) v_m``,
  ``u_m = sqrt(2b) qdot_m - v_m``, and applies ``F_own = -F_m - b qdot_m - d qdot_m``. The
  extra damper ``b`` to ground matches the wave impedance at the master: the returning wave is
  absorbed instead of echoing between the two ends every round trip (a bare mass reflects all of
  it at low frequency, and the echoes make contact transients ring for tens of seconds).
* Slave (force in, velocity out). From the newest ``u_s`` it decodes the velocity command
  ``qdot_w = (sqrt(2b) u_s - F_s) / b`` and integrates it to ``q_w``; a local PD with the
  paper's gains tracks it, ``F_s = K_v (qdot_d - qdot_s) + K_p (q_d - q_s)`` with
  ``q_d = q_w + offset`` (drift correction below); the two equations are solved together. It
  applies ``F_own = F_s - d qdot_s`` and returns ``v_s = u_s - sqrt(2/b) F_s``.

With ``u = (b qdot + F)/sqrt(2b)``, ``v = (b qdot - F)/sqrt(2b)`` the port power is
``F qdot = (u² - v²)/2``, so the network stores ``½∫u²`` and ``½∫v²`` over the delays and is
passive for any constant delays; the slave's PD is passive (it stores ``½K_p (q_d - q_s)²`` and
dissipates ``K_v (qdot_d - qdot_s)²``). At rest ``F_s = F_m``: static force reflection is exact,
and in free motion with ideal transmission the two robots come to rest at the same position.

Drift correction. The master also sends the wave integral *from its position*,
``U_m = (b q_m + ∫F_m dt) / sqrt(2b)``. With ideal transmission the slave's command equals
``(sqrt(2b) U_s - ∫F_s dt) / b``; the difference, ``drift``, is what the velocity-coded wave
lost or added: an initial offset between the robots, lost or reordered packets, a master
velocity that is not the derivative of its position (odometry bias). The slave moves the PD
reference by ``d(offset)/dt = -drift_gain · drift`` (1/s). Moving the reference does work
``F_s · d(offset)`` on the slave side; it is paid from a reserve that the PD's own damping
fills (energy the channel has already absorbed), at most ``RESERVE_CAP_J`` per axis, so the
slave side stays passive. The correction goes through the PD reference, not the wave: a
corrected wave would echo back and pull the master by half the offset.

Jitter and loss: the newest wave is held (zero-order hold), which is not energy-safe under
variable delay or loss; use ``popc`` on such links.
"""

from __future__ import annotations

import math
from itertools import repeat

from zenoh_teleop.common.bilateral.coupling.base import (
    ZERO3,
    ChannelSample,
    CouplingGains,
    CouplingLaw,
    Fields,
    Vec3,
    read_vec3,
)
from zenoh_teleop.common.math.geometry import as_vec3

RESERVE_CAP_J = 1.0  # J per axis: bounds what a drift correction can release at once


def _master_axis(
    b: float, sqrt_2b: float, d: float, q: float, qdot: float, v: float, impulse: float, dt_s: float
) -> tuple[float, float, float, float]:
    """One axis of the master: ``(F_own, u_m, U_m, ∫F_m dt after the period)``."""
    f_channel = b * qdot - sqrt_2b * v  # F_m = b qdot_m - sqrt(2b) v_m
    u = sqrt_2b * qdot - v
    U = (b * q + impulse) / sqrt_2b
    # the extra damper b to ground matches the wave impedance at the master: the returning
    # wave is absorbed instead of echoing between the two ends every round trip
    return -f_channel - (b + d) * qdot, u, U, impulse + f_channel * dt_s


def _tracking_force(
    K_p: float, K_v: float, b: float, sqrt_2b: float, u: float, rate: float, qdot: float,
    q_d: float, q: float,
) -> float:  # fmt: skip
    """One axis of the slave's PD ``F_s = K_v (qdot_d - qdot) + K_p (q_d - q)`` with the wave
    relation ``b qdot_w = sqrt(2b) u - F_s`` solved in (``qdot_d = qdot_w + rate``)."""
    return (K_v * (sqrt_2b * u / b + rate - qdot) + K_p * (q_d - q)) / (1.0 + K_v / b)


def _slave_axis(
    b: float, sqrt_2b: float, K_p: float, K_v: float, d: float, drift_gain: float,
    q: float, qdot: float, q_w: float, u: float, U: float | None, offset: float,
    impulse: float, reserve: float, drift: float, dt_s: float,
) -> tuple[float, float, float, float, float, float, float]:  # fmt: skip
    """One axis of the slave over a period: ``(F_own, v_s, q_w, offset, ∫F_s dt, reserve,
    drift)`` after it, from the newest ``u`` (and ``U``, None before one arrived)."""
    rate = 0.0
    if U is not None:
        wave_free = (sqrt_2b * U - impulse) / b
        drift = q_w + offset - wave_free
        rate = -drift_gain * drift
    q_d = q_w + offset
    f_s = _tracking_force(K_p, K_v, b, sqrt_2b, u, rate, qdot, q_d, q)
    work = f_s * rate * dt_s  # J the correction would put into the slave side
    if work > reserve:
        rate = rate * (reserve / work)
        f_s = _tracking_force(K_p, K_v, b, sqrt_2b, u, rate, qdot, q_d, q)
    qdot_w = (sqrt_2b * u - f_s) / b
    # the PD's own dissipation refills the reserve: the correction spends only energy the
    # channel has already absorbed, so the slave side stays passive
    slip = qdot_w + rate - qdot
    reserve = reserve - f_s * rate * dt_s + K_v * slip * slip * dt_s
    return (
        f_s - d * qdot,
        u - math.sqrt(2.0 / b) * f_s,
        q_w + qdot_w * dt_s,
        offset + rate * dt_s,
        impulse + f_s * dt_s,
        _clip_reserve(reserve),
        drift,
    )


def _clip_reserve(reserve_j: float) -> float:
    """``min(max(reserve_j, 0), RESERVE_CAP_J)`` without the builtin calls (NaN alike)."""
    positive = 0.0 if reserve_j < 0.0 else reserve_j
    return RESERVE_CAP_J if positive > RESERVE_CAP_J else positive


class WaveMaster(CouplingLaw):
    """Master side: encodes ``u_m`` (and ``U_m``) from its motion, decodes ``v_m`` to a force."""

    def __init__(self, gains: CouplingGains) -> None:
        super().__init__("master")
        self.b = gains.wave_b
        self.sqrt_2b: Vec3 = as_vec3([math.sqrt(2.0 * b) for b in self.b])
        self.d = gains.damping
        self.v_received: Vec3 = ZERO3
        self.u: Vec3 = ZERO3
        self.U: Vec3 = ZERO3
        self._impulse: Vec3 = ZERO3  # ∫F_m dt before this period (N s)

    def _on_receive(self, fields_: Fields) -> None:
        v = read_vec3(fields_, "v")
        if v is not None:
            self.v_received = v

    def _force(self, own: ChannelSample, dt_s: float) -> Vec3:
        axes = map(
            _master_axis,
            self.b, self.sqrt_2b, self.d, own.q, own.qdot, self.v_received, self._impulse,
            repeat(dt_s),
        )  # fmt: skip
        force, self.u, self.U, self._impulse = zip(*axes, strict=True)
        return force

    def _extra_fields(self) -> dict[str, tuple[float, ...]]:
        return {"u": self.u, "U": self.U}


class WaveSlave(CouplingLaw):
    """Slave side: decodes ``u_s`` to a tracked velocity command, returns ``v_s``.

    Attributes (three floats each):
        q_w: the integrated wave command (m or rad); starts at the slave's first ``q``.
        offset: drift correction added to it; the PD tracks ``q_d = q_w + offset``.
        drift: ``q_d`` minus its drift-free value from the last wave integral (m or rad).
        reserve_j: energy available to the drift correction (J per axis).
    """

    def __init__(self, gains: CouplingGains) -> None:
        super().__init__("slave")
        self.b = gains.wave_b
        self.sqrt_2b: Vec3 = as_vec3([math.sqrt(2.0 * b) for b in self.b])
        self.K_p, self.K_v, self.d = gains.K_p, gains.K_v, gains.damping
        self.drift_gain = gains.drift_gain
        self.u_received: Vec3 = ZERO3
        self.U_received: Vec3 | None = None
        self.v: Vec3 = ZERO3
        self.q_w: Vec3 | None = None
        self.offset: Vec3 = ZERO3
        self.drift: Vec3 = ZERO3
        self.reserve_j: Vec3 = ZERO3
        self._impulse: Vec3 = ZERO3  # ∫F_s dt before this period (N s)

    def _on_receive(self, fields_: Fields) -> None:
        u, U = read_vec3(fields_, "u"), read_vec3(fields_, "U")
        if u is not None:
            self.u_received = u
        if U is not None:
            self.U_received = U

    def _force(self, own: ChannelSample, dt_s: float) -> Vec3:
        if self.q_w is None:
            self.q_w = as_vec3(own.q)
        U = self.U_received if self.U_received is not None else (None, None, None)
        axes = map(
            _slave_axis,
            self.b, self.sqrt_2b, self.K_p, self.K_v, self.d, self.drift_gain,
            own.q, own.qdot, self.q_w, self.u_received, U, self.offset, self._impulse,
            self.reserve_j, self.drift, repeat(dt_s),
        )  # fmt: skip
        (force, self.v, self.q_w, self.offset, self._impulse, self.reserve_j, self.drift) = zip(
            *axes, strict=True
        )
        return force

    def _extra_fields(self) -> dict[str, tuple[float, ...]]:
        return {"v": self.v}
