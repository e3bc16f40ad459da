"""The bilateral side of a node, whatever its robot: peer states in, coupling wrench, state out.

Both node kinds (the quadrotor of paper A in :mod:`common.node.teleop_node`, the arm of paper B in
:mod:`slave.arm_node`) see their robot in the channel coordinates of :mod:`common.bilateral.control`
(a :class:`RobotState` of ``p_co, ζ_co`` and body velocity ``v, ω``) and share everything that
couples them to the peer:

* :meth:`CouplingEndpoint.deliver`: validate a received payload (``common.bilateral.messages``),
  keep the newest peer state and hand it to the coupling laws;
* :meth:`CouplingEndpoint.control`: the supervised, limited control wrench of one period:
  ``α · coupling + (1 - α) · hold`` with α from the engaged/hold/align supervisor
  (``zenoh_teleop.common.bilateral.safety``), the coupling re-based on the peer's pose after a
  loss (``zenoh_teleop.common.bilateral.rebase``), then the force/torque/speed limits;
* :meth:`CouplingEndpoint.message`: this side's encoded state for the period, with the delay
  it measured on the peer's states (extra field ``d_rx``);
* :meth:`CouplingEndpoint.check_stability`: the divergence and energy-growth monitor.

The runtimes set ``peer_alive`` (liveliness) and ``incarnation`` (process start); the node reads
``mode``/``alpha`` for its telemetry. No clocks of its own: the wall clock is injected.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from zenoh_teleop.common.bilateral.control import BilateralController, RobotState, damping_warnings
from zenoh_teleop.common.bilateral.coupling import ZERO3, Vec3, per_axis
from zenoh_teleop.common.bilateral.coupling.paper import damper_force
from zenoh_teleop.common.bilateral.messages import StateDecoder, StateEncoder, StateMessage
from zenoh_teleop.common.bilateral.models import Wrench
from zenoh_teleop.common.bilateral.rebase import ReengageOffset
from zenoh_teleop.common.bilateral.safety import CouplingSupervisor, Limits, default_peer_timeout_s
from zenoh_teleop.common.bilateral.stability import StabilityMonitor, Verdict
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.math.geometry import Floats, as_vec3


@dataclass
class EndpointCounters:
    sent: int = 0
    received: int = 0
    stale_backlog: int = 0  # valid states older than the link's expected delay, dropped


# extra field of every state: the one-way delay the sender measured on its peer's states (s)
DELAY_SEEN_BY_PEER_KEY = "d_rx"
STALE_MARGIN_S = 0.25  # beyond the link's delay and jitter, a state this much older is stale


def max_state_age_s(delay_s: float, jitter_s: float) -> float:
    """Oldest a peer state may be on arrival and still count (s): the expected one-way delay,
    four jitter standard deviations and :data:`STALE_MARGIN_S`. Older states are a backlog
    released after a stall; aligning on them would act on where the peer was seconds ago."""
    return delay_s + 4.0 * jitter_s + STALE_MARGIN_S


class CouplingEndpoint:
    """One side's coupling to its peer (``role`` is ``"master"`` or ``"slave"``).

    ``mass_kg``/``inertia`` are what the coupling laws assume for this robot (N s²/m and
    kg m² per axis; the arm passes its impedance's virtual mass and inertia); ``rate_hz`` is
    this side's control rate, from which the default watchdog timeout is derived.
    """

    def __init__(
        self,
        role: str,
        sid: str,
        scenario: Scenario,
        mass_kg: float,
        inertia: tuple[float, float, float],
        rate_hz: float,
        wall_clock: Callable[[], float],
        initial: RobotState,
    ) -> None:
        if role not in ("master", "slave"):
            raise ValueError(f"role={role!r}: must be 'master' or 'slave'")
        self.role = role
        self.peer_role = "slave" if role == "master" else "master"
        self.sid = sid
        self._wall = wall_clock
        self._mass_kg, self._inertia = mass_kg, inertia
        link, safety = scenario.link, scenario.safety
        round_trip = link.m2s_delay_s + link.s2m_delay_s
        self.controller = BilateralController(scenario.control, role, mass_kg, inertia, round_trip)
        self.warnings = damping_warnings(scenario.control, mass_kg, round_trip)
        self.decoder = StateDecoder(sid=sid, role=self.peer_role)
        self.encoder = StateEncoder()
        incoming_delay = link.m2s_delay_s if role == "slave" else link.s2m_delay_s
        self.max_age_s = max_state_age_s(incoming_delay, link.jitter_s)
        self.stability = StabilityMonitor(scenario.stability)
        timeout = safety.peer_timeout_s or default_peer_timeout_s(
            rate_hz, max(link.m2s_delay_s, link.s2m_delay_s)
        )
        self.supervisor = CouplingSupervisor(
            timeout, safety.fade_s, safety.ramp_s, safety.auto_reengage, safety.reengage_dwell_s
        )
        self._rebase_speeds = (safety.rebase_speed_mps, safety.rebase_angular_speed_radps)
        self.rebase: ReengageOffset | None = None  # after a loss, until the gap is closed
        self.limits = Limits(
            safety.max_force_n,
            safety.max_torque_nm,
            safety.max_speed_mps,
            safety.max_angular_speed_radps,
        )
        self._hold_damping = tuple(float(x) for x in safety.hold_damping)
        self._hold_stiffness = tuple(float(x) for x in safety.hold_stiffness)
        self.counters = EndpointCounters()
        self.peer: StateMessage | None = None
        self.peer_received_wall_s = math.nan
        self.peer_alive = True  # the real-time runtime clears it when the peer's token goes
        # the peer's wall clock minus ours (s), for the age of its states: the real-time
        # runtime sets its estimate across hosts (common.transport.clock_sync); 0 on one host
        self.peer_clock_offset_s = 0.0
        # which process start this is, in every message; the real-time runtime sets a random
        # one per process (see zenoh_teleop.common.bilateral.messages), simulated time keeps 1
        self.incarnation = 1
        self.limited = False
        # False for a node that applies no control torque (the arm): the attitude coupling
        # that feeds nothing to the peer is then not computed
        self.torque_used = True
        self.last_control = Wrench(ZERO3, ZERO3)
        self._seq = 0
        self._hold_pose = (as_vec3(initial.p_co), as_vec3(initial.zeta_co))

    @property
    def verdict(self) -> Verdict:
        return self.stability.verdict

    def deliver(self, payload: object, recv_wall_s: float) -> StateMessage | None:
        """Validate a payload; the accepted message becomes the newest peer state (else None)."""
        # the decoder's future-timestamp and order checks compare the peer's clock with ours
        msg = self.decoder.decode(payload, recv_wall_s + self.peer_clock_offset_s)
        if msg is None:
            return None
        if recv_wall_s - msg.t + self.peer_clock_offset_s > self.max_age_s:
            self.counters.stale_backlog += 1
            return None
        self.counters.received += 1
        self.peer = msg
        self.peer_received_wall_s = recv_wall_s
        self.controller.receive(RobotState(msg.p, msg.zeta, msg.vel, msg.omega), msg.extra, msg.t)
        return msg

    def forget_peer(self) -> None:
        """Drop the peer's last state and its freshness (a new peer process starts)."""
        self.peer = None
        self.peer_received_wall_s = math.nan

    def peer_state(self) -> RobotState | None:
        m = self.peer
        return None if m is None else RobotState(m.p, m.zeta, m.vel, m.omega)

    def control(self, own: RobotState, dt_s: float) -> Wrench:
        """Coupling blended with the hold controller by the supervisor's α, then limited.

        In ``hold`` the slave holds the pose it had on entering hold with a spring-damper; so
        does the master after a link loss (only damped, it drifted under the operator's force
        and re-engaged metres from the slave), while before the first engagement it is only
        damped. ``align`` ramps between them; the start-up ramp leaves the slave's hold spring
        out (momentum-neutral, see ``common.bilateral.safety``). Channel coordinates (N, N m).
        """
        previous = self.supervisor.mode
        now = self._wall()
        alpha = self.supervisor.update(now, self.peer_received_wall_s, self.peer_alive, dt_s)
        mode = self.supervisor.mode
        if mode == "hold" and previous != "hold":
            self._hold_pose = (as_vec3(own.p_co), as_vec3(own.zeta_co))
        elif mode == "align" and previous == "hold" and alpha == 0.0 and self.peer is not None:
            # only once the coupling had faded out: re-basing while α > 0 would drop the
            # coupling force α·K·gap in one tick; a shorter hold resumes its ramp from α
            self.rebase = ReengageOffset.at(
                now,
                own.p_co,
                own.zeta_co,
                self.peer.p,
                self.peer.zeta,
                self.supervisor.ramp_s,
                *self._rebase_speeds,
            )
        coupling = self.controller.wrench(self._as_coupled(own, now), dt_s, self.torque_used)
        if alpha == 1.0:
            # engaged: the hold's share is (1 - α) = 0 (+ 0.0 keeps the blend's signed zeros)
            force, torque = _plus_zero(coupling.force), _plus_zero(coupling.torque)
        else:
            hold_f, hold_tau = self._hold(own)
            force = _blend(alpha, coupling.force, hold_f)
            torque = _blend(alpha, coupling.torque, hold_tau)
        force, torque, self.limited = self.limits.apply(force, torque, own.v, own.omega)
        self.last_control = Wrench(force, torque)
        return self.last_control

    def _hold(self, own: RobotState) -> tuple[Vec3, Vec3]:
        """The hold controller's force and torque: damping ``-D v``, and the hold spring
        ``K (p - p_hold)`` where it acts (and their attitude counterparts)."""
        damping = self._hold_damping
        hold_f = per_axis(damper_force, damping, own.v)
        hold_tau = per_axis(damper_force, damping, own.omega)
        # the start-up ramp leaves the hold spring out: momentum-neutral (see
        # common.bilateral.safety)
        held = self.role == "slave" or self.supervisor.losses > 0
        if held and not self.supervisor.start_up_ramp:
            p_hold, zeta_hold = self._hold_pose
            stiffness = self._hold_stiffness
            hold_f = per_axis(_plus_spring, hold_f, stiffness, own.p_co, p_hold)
            hold_tau = per_axis(_plus_spring, hold_tau, stiffness, own.zeta_co, zeta_hold)
        return hold_f, hold_tau

    def _as_coupled(self, own: RobotState, now_s: float) -> RobotState:
        """Own state as the coupling laws see it: re-based after a loss (module rebase)."""
        rebase = self.rebase
        if rebase is None:
            return own
        if rebase.remaining(now_s) == 0.0:
            self.rebase = None
            return own
        p, zeta = rebase.shifted(now_s, own.p_co, own.zeta_co)
        return RobotState(p, zeta, own.v, own.omega)

    def message(self, t_s: float, own: RobotState, external: Wrench) -> bytes:
        """This side's encoded state for the period (``external``: what acts on the robot)."""
        # positional: a NamedTuple built from keywords costs several times as much
        msg = StateMessage(
            self.sid, self.role, self._seq, self._wall(), t_s,
            own.p_co, own.zeta_co, own.v, own.omega, external.force, external.torque,
            self.supervisor.mode, self._outgoing_extra(), self.incarnation,
        )  # fmt: skip
        self._seq += 1
        self.counters.sent += 1
        return self.encoder.encode(msg)

    def incoming_delay_s(self) -> float:
        """Measured one-way delay of the newest accepted peer state (s; NaN before one),
        corrected by the peer's clock offset."""
        peer = self.peer
        if peer is None:
            return math.nan
        return self.peer_received_wall_s - peer.t + self.peer_clock_offset_s

    def _outgoing_extra(self) -> dict[str, float | tuple[float, ...]]:
        """The coupling law's fields plus ``d_rx``: the delay this side measures on the
        peer's states, so the peer (and the operator's feedback) knows both directions."""
        extra = self.controller.outgoing()
        d_rx = self.incoming_delay_s()
        if math.isfinite(d_rx):
            extra[DELAY_SEEN_BY_PEER_KEY] = d_rx
        return extra

    def peer_measured_delay_s(self) -> float | None:
        """The delay the peer measured on this side's states (s), from its newest state."""
        peer = self.peer
        value = None if peer is None else peer.extra.get(DELAY_SEEN_BY_PEER_KEY)
        return value if isinstance(value, float) and math.isfinite(value) else None

    def check_stability(self, t_s: float, own: RobotState) -> None:
        """Feed the monitor: kinetic energy of this robot, its speed, the master-slave gap."""
        v, w, inertia = own.v, own.omega, self._inertia
        speed2 = float(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        spin = float(inertia[0] * w[0] * w[0] + inertia[1] * w[1] * w[1] + inertia[2] * w[2] * w[2])
        kinetic = 0.5 * self._mass_kg * speed2 + 0.5 * spin
        gap = 0.0
        peer = self.peer
        if peer is not None:
            (x, y, z), (px, py, pz) = own.p_co, peer.p
            dx, dy, dz = x - px, y - py, z - pz
            gap = math.sqrt(float(dx * dx + dy * dy + dz * dz))
        self.stability.update(t_s, kinetic, math.sqrt(speed2), gap)

    def telemetry_columns(self, own: RobotState) -> dict[str, object]:
        """The coupling's columns of a telemetry row (shared by every node kind)."""
        peer = self.peer
        nan3 = [math.nan] * 3
        return {
            "v": _floats(own.v),
            "omega": _floats(own.omega),
            "f_ctrl": _floats(self.last_control.force),
            "tau_ctrl": _floats(self.last_control.torque),
            "peer_p_co": _floats(peer.p) if peer is not None else nan3,
            "peer_zeta_co": _floats(peer.zeta) if peer is not None else nan3,
            "peer_delay_s": self.incoming_delay_s(),
            "mode": self.supervisor.mode,
            "alpha": self.supervisor.alpha,
            **self.controller.energy_columns(),
            "limited": int(self.limited),
            "rebase": 0.0 if self.rebase is None else self.rebase.remaining(self._wall()),
        }


def _floats(x: Floats) -> list[float]:
    """A telemetry column's three floats."""
    return list(map(float, x))


def _plus_zero(x: Floats) -> Vec3:
    a, b, c = x
    return (a + 0.0, b + 0.0, c + 0.0)


def _blend(alpha: float, coupling: Floats, hold: Floats) -> Vec3:
    """``α · coupling + (1 - α) · hold`` per axis."""
    beta = 1.0 - alpha
    return (
        alpha * coupling[0] + beta * hold[0],
        alpha * coupling[1] + beta * hold[1],
        alpha * coupling[2] + beta * hold[2],
    )


def _plus_spring(base: float, k: float, x: float, x_rest: float) -> float:
    return base + k * (x - x_rest)
