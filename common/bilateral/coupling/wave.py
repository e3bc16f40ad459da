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

import numpy as np

from zenoh_teleop.common.bilateral.coupling.base import (
    ChannelSample,
    CouplingGains,
    CouplingLaw,
    Fields,
    read_vec3,
)
from zenoh_teleop.common.math.geometry import Array

RESERVE_CAP_J = 1.0  # J per axis: bounds what a drift correction can release at once


class WaveMaster(CouplingLaw):
    """Master side: encodes ``u_m`` (and ``U_m``) from its motion, decodes ``v_m`` to a force."""

    def __init__(self, gains: CouplingGains) -> None:
        super().__init__("master")
        self.b = np.array(gains.wave_b)
        self.sqrt_2b = np.sqrt(2.0 * self.b)
        self.d = np.array(gains.damping)
        self.v_received = np.zeros(3)
        self.u = np.zeros(3)
        self.U = np.zeros(3)
        self._impulse = np.zeros(3)  # ∫F_m dt before this period (N s)

    def _on_receive(self, fields_: Fields) -> None:
        v = read_vec3(fields_, "v")
        if v is not None:
            self.v_received = v

    def _force(self, own: ChannelSample, dt_s: float) -> Array:
        v = self.v_received
        f_channel = self.b * own.qdot - self.sqrt_2b * v
        self.u = self.sqrt_2b * own.qdot - v
        self.U = (self.b * own.q + self._impulse) / self.sqrt_2b
        self._impulse = self._impulse + f_channel * dt_s
        # the extra damper b to ground matches the wave impedance at the master: the
        # returning wave is absorbed instead of echoing between the two ends every round trip
        return -f_channel - (self.b + self.d) * own.qdot

    def _extra_fields(self) -> dict[str, tuple[float, ...]]:
        return {"u": tuple(self.u.tolist()), "U": tuple(self.U.tolist())}


class WaveSlave(CouplingLaw):
    """Slave side: decodes ``u_s`` to a tracked velocity command, returns ``v_s``.

    Attributes:
        q_w: the integrated wave command (m or rad); starts at the slave's first ``q``.
        offset: drift correction added to it; the PD tracks ``q_d = q_w + offset``.
        drift: ``q_d`` minus its drift-free value from the last wave integral (m or rad).
        reserve_j: energy available to the drift correction (J per axis).
    """

    def __init__(self, gains: CouplingGains) -> None:
        super().__init__("slave")
        self.b = np.array(gains.wave_b)
        self.sqrt_2b = np.sqrt(2.0 * self.b)
        self.K_p = np.array(gains.K_p)
        self.K_v = np.array(gains.K_v)
        self.d = np.array(gains.damping)
        self.drift_gain = np.array(gains.drift_gain)
        self.u_received = np.zeros(3)
        self.U_received: Array | None = None
        self.v = np.zeros(3)
        self.q_w: Array | None = None
        self.offset = np.zeros(3)
        self.drift = np.zeros(3)
        self.reserve_j = np.zeros(3)
        self._impulse = np.zeros(3)  # ∫F_s dt before this period (N s)

    def _on_receive(self, fields_: Fields) -> None:
        u, U = read_vec3(fields_, "u"), read_vec3(fields_, "U")
        if u is not None:
            self.u_received = u
        if U is not None:
            self.U_received = U

    def _pd(self, own: ChannelSample, q_w: Array, u: Array, rate: Array) -> Array:
        """``F_s`` with the wave relation ``b qdot_w = sqrt(2b) u - F_s`` solved in."""
        K_v = self.K_v
        return (
            K_v * (self.sqrt_2b * u / self.b + rate - own.qdot)
            + self.K_p * (q_w + self.offset - own.q)
        ) / (1.0 + K_v / self.b)

    def _force(self, own: ChannelSample, dt_s: float) -> Array:
        if self.q_w is None:
            self.q_w = np.array(own.q, dtype=float)
        q_w, u = self.q_w, self.u_received
        rate = np.zeros(3)
        if self.U_received is not None:
            wave_free = (self.sqrt_2b * self.U_received - self._impulse) / self.b
            self.drift = q_w + self.offset - wave_free
            rate = -self.drift_gain * self.drift
        f_s = self._pd(own, q_w, u, rate)
        work = f_s * rate * dt_s  # J the correction would put into the slave side
        over = work > self.reserve_j
        if over.any():
            scale = np.where(over, self.reserve_j / np.where(over, work, 1.0), 1.0)
            rate = rate * scale
            f_s = self._pd(own, q_w, u, rate)
        qdot_w = (self.sqrt_2b * u - f_s) / self.b
        # the PD's own dissipation refills the reserve: the correction spends only energy the
        # channel has already absorbed, so the slave side stays passive
        slip = qdot_w + rate - own.qdot
        reserve = self.reserve_j - f_s * rate * dt_s + self.K_v * slip * slip * dt_s
        self.reserve_j = np.clip(reserve, 0.0, RESERVE_CAP_J)
        self.v = u - np.sqrt(2.0 / self.b) * f_s
        self.q_w = q_w + qdot_w * dt_s
        self.offset = self.offset + rate * dt_s
        self._impulse = self._impulse + f_s * dt_s
        return f_s - self.d * own.qdot

    def _extra_fields(self) -> dict[str, tuple[float, ...]]:
        return {"v": tuple(self.v.tolist())}
