"""Link supervision and limits for one node: engaged / hold / align, and wrench/speed limits.

Pure state machines; the node feeds them the time, whether fresh peer state arrived and
whether the peer is alive, and applies what they return.

Modes (in every state message and telemetry row):

* ``engaged``: coupling gain α = 1.
* ``hold``: the peer's state went stale (no accepted message for ``peer_timeout_s``) or the
  peer died (liveliness token gone). α fades linearly to 0 over ``fade_s``; the node holds
  its pose with a spring-damper that fades in as (1 - α).
* ``align``: fresh state is back (automatically, or on an explicit request when
  ``auto_reengage`` is off) and has stayed fresh for ``reengage_dwell_s`` (hysteresis: a
  link that flickers around the timeout does not flap hold -> align -> hold). α ramps from 0
  to 1 over ``ramp_s`` (no force jump), then ``engaged``. Losing the peer again during
  ``align`` returns to ``hold`` from the current α. After a loss the endpoint also re-bases
  the coupling on the peer's current pose (:mod:`common.bilateral.rebase`).

Start-up is momentum-neutral: before the first message the node is in ``align`` with α = 0
and the hold controller acts (both robots start at rest, so it pushes nothing); once the
first fresh state arrives the coupling ramps in with the hold's damping, (1 - α) on both
sides, but without the slave's hold spring (``CouplingSupervisor.start_up_ramp``, until the first
change of mode). The spring acts on the slave alone, towards where it
started: blended into that first ramp it gives a free pair (paper A simulation 2) a net
push, which the coupling never removes, and the pair drifts off together. The damping, equal
on both sides, takes nothing from a pair whose total momentum is zero. Later ramps (after a
``hold``) blend as ``α · coupling + (1 - α) · hold``.

The default ``peer_timeout_s`` is derived from the link: ten sender periods plus half the
larger one-way delay plus 0.25 s (0.71 s at 500 Hz with 0.54/0.88 s), so a constant delay
never trips it, jitter of tens of ms does not, nor do the 0.3-0.55 s stalls these shared VMs
show now and then (a 0.30 s timeout did), while a frozen or partitioned peer does within
a second. Before the first message the node is in ``align`` with α = 0.

Units: seconds, N, N m, m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from zenoh_teleop.common.math.geometry import Floats, Vec3, as_vec3

MODES = ("engaged", "hold", "align")


def default_peer_timeout_s(sender_rate_hz: float, max_one_way_delay_s: float) -> float:
    """The watchdog timeout used when none is configured (see the module docstring)."""
    return 10.0 / sender_rate_hz + 0.5 * max_one_way_delay_s + 0.25


class CouplingSupervisor:
    """The engaged/hold/align state machine and the coupling gain α it implies."""

    def __init__(
        self,
        peer_timeout_s: float,
        fade_s: float,
        ramp_s: float,
        auto_reengage: bool = True,
        reengage_dwell_s: float = 0.0,
    ) -> None:
        self.peer_timeout_s = peer_timeout_s
        self.fade_s = fade_s
        self.ramp_s = ramp_s
        self.auto_reengage = auto_reengage
        self.reengage_dwell_s = reengage_dwell_s
        self._fresh_since_s = math.nan  # in hold: since when peer state has been fresh
        self.mode = "align"
        self.alpha = 0.0
        self.losses = 0
        self.last_change_s = 0.0
        self.starting = True  # until the first change of mode (see the module docstring)
        self._reengage_requested = False

    @property
    def start_up_ramp(self) -> bool:
        """True during the first ramp (the slave's hold spring is left out: module docstring)."""
        return self.starting and self.alpha > 0.0

    def request_engage(self) -> None:
        """The operator asks to re-engage from ``hold`` (needed when ``auto_reengage`` is off).

        Ignored in other modes, so a stale request cannot re-engage a later loss."""
        if self.mode == "hold":
            self._reengage_requested = True

    def update(self, t_s: float, last_fresh_s: float, peer_alive: bool, dt_s: float) -> float:
        """Advance by ``dt_s`` at time ``t_s``; ``last_fresh_s`` is when fresh peer state last
        arrived (NaN if never). Returns α in [0, 1]."""
        fresh = (
            peer_alive and math.isfinite(last_fresh_s) and t_s - last_fresh_s <= self.peer_timeout_s
        )
        if self.mode == "engaged" and not fresh:
            self._lose(t_s)
        elif self.mode == "align":
            if fresh:
                self.alpha = min(1.0, self.alpha + dt_s / self.ramp_s)
                if self.alpha >= 1.0:
                    self._enter("engaged", t_s)
            elif self.alpha > 0.0:  # lost during the ramp (at α = 0 it is still waiting)
                self._lose(t_s)
        elif self.mode == "hold":
            self.alpha = max(0.0, self.alpha - dt_s / self.fade_s)
            if not fresh:
                self._fresh_since_s = math.nan
            elif math.isnan(self._fresh_since_s):
                self._fresh_since_s = t_s
            settled = fresh and t_s - self._fresh_since_s >= self.reengage_dwell_s
            if settled and (self.auto_reengage or self._reengage_requested):
                self._reengage_requested = False
                self._enter("align", t_s)
        return self.alpha

    def _lose(self, t_s: float) -> None:
        self.losses += 1
        self._fresh_since_s = math.nan
        self._enter("hold", t_s)

    def _enter(self, mode: str, t_s: float) -> None:
        self.starting = False
        self.mode = mode
        self.last_change_s = t_s


@dataclass(frozen=True)
class Limits:
    """Maxima always enforced on this side's commanded wrench and speed."""

    max_force_n: float
    max_torque_nm: float
    max_speed_mps: float
    max_angular_speed_radps: float
    brake_gain: float = 50.0  # N per (m/s) beyond the speed limit (and N m per rad/s)

    def apply(
        self,
        force: Floats,
        torque: Floats,
        v: Floats,
        omega: Floats,
    ) -> tuple[Vec3, Vec3, bool]:
        """Saturated wrench (norms), with braking beyond the speed limits; True if limited.

        Three floats per vector (N, N m, m/s, rad/s) in and out."""
        force, braked_f = _brake(as_vec3(force), v, self.max_speed_mps, self.brake_gain)
        torque, braked_t = _brake(
            as_vec3(torque), omega, self.max_angular_speed_radps, self.brake_gain
        )
        force, saturated_f = _saturate(force, self.max_force_n)
        torque, saturated_t = _saturate(torque, self.max_torque_nm)
        return force, torque, braked_f or braked_t or saturated_f or saturated_t


def _norm(x: Floats) -> float:
    """Euclidean norm of a 3-vector."""
    a, b, c = x
    return math.sqrt(a * a + b * b + c * c)


def _saturate(x: Vec3, limit: float) -> tuple[Vec3, bool]:
    n = _norm(x)
    if n <= limit:
        return x, False
    k = limit / n
    return (x[0] * k, x[1] * k, x[2] * k), True


def _brake(wrench: Vec3, velocity: Floats, max_speed: float, gain: float) -> tuple[Vec3, bool]:
    """Beyond ``max_speed``, drop any push along the motion and add a braking term."""
    speed = _norm(velocity)
    if speed <= max_speed:
        return wrench, False
    d0, d1, d2 = velocity[0] / speed, velocity[1] / speed, velocity[2] / speed
    w0, w1, w2 = wrench
    along = w0 * d0 + w1 * d1 + w2 * d2
    if along > 0.0:
        w0, w1, w2 = w0 - along * d0, w1 - along * d1, w2 - along * d2
    k = gain * (speed - max_speed)
    return (w0 - k * d0, w1 - k * d1, w2 - k * d2), True
