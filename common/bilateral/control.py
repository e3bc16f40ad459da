"""One side's bilateral controller: a coupling law per channel, from the configuration.

The position channel and (with ``attitude = "bilateral"``) the attitude channel each run one
of the laws of :mod:`common.bilateral.coupling` (``[control] law``: ``paper`` = eqs. 16-17 and
51-52,
``damping``, ``wave``, ``popc``; see the README's latency experiments). The ``damping``
law with ``damping_m = damping_s = 0`` sets its damping to ``damping_margin`` times the bound
of its delay condition (``d = K_p (T_m2s + T_s2m) / 2`` per axis, 21.3 for K_p = 30 and
1.42 s); ``popc`` adds ``popc_damping`` on each port. Channel coordinates are ``q = -p_co``
with ``q̇ = v`` for position and ``q = -ζ_co`` with ``q̇ = ω`` for attitude, so that with the
``paper`` law
``f = -K_v (v_own - v_peer) + K_p (p_own - p_peer) - d v_own``, as published.
``attitude = "coordination"`` uses paper A's attitude coordination law (eqs. 38-39) instead,
which couples rotation matrices rather than rotation vectors.

Inputs are the observer's estimates (camera frame); outputs body-frame force (N) and torque
(N m); the body frame is the camera frame. Local damping injection (``damping_m``,
``damping_s``; 0 = the paper's law) acts on both channels.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from zenoh_teleop.common.bilateral.coupling import (
    ZERO3,
    ChannelSample,
    CouplingGains,
    CouplingLaw,
    Vec3,
    check_damping_condition,
    make_law,
    minimum_damping,
)
from zenoh_teleop.common.bilateral.models import Wrench
from zenoh_teleop.common.config import ControlConfig
from zenoh_teleop.common.math.geometry import (
    Array,
    Floats,
    as_vec3,
    rows_apply,
    sk_vee_of_relative,
    so3_exp_rows,
)

CHANNELS = ("pos", "att")  # message field prefixes: "pos.e_in", "att.u", ...
_MAX_ROUTES = 16  # field sets remembered by BilateralController.receive
# per channel: its name, its law and the (bare name, message key) pairs of its fields
_Routes = tuple[tuple[str, CouplingLaw, tuple[tuple[str, str], ...]], ...]


class RobotState(NamedTuple):
    """One robot as the controllers see it: estimated relative pose and body velocity.

    ``p_co`` (m), ``ζ_co`` (rad), ``v`` (m/s), ``ω`` (rad/s): three floats each (tuples on
    the tick's path; any 3-sequence is read).
    """

    p_co: Floats
    zeta_co: Floats
    v: Floats
    omega: Floats


class AttitudeCoordinationLaw:
    """Attitude coordination without contact (eqs. 38-39).

    ``τ_own = -K_ω ω_own + K_r (R_peer r(R_peerᵀ R_own) - R_own r(R_ownᵀ R_peer)) - d ω_own``
    with ``r(R) = sk(R)^∨``; for the master this is eq. 38, for the slave eq. 39. ``K_ω`` is
    local damping here (not relative).
    """

    def __init__(self, K_r: Array, K_omega: Array, damping: Array) -> None:
        self.K_r = np.array(K_r, dtype=float)
        self.K_omega = np.array(K_omega, dtype=float)
        self.damping = np.array(damping, dtype=float)
        for gains in (self.K_r, self.K_omega, self.damping):
            gains.flags.writeable = False  # torque() uses the floats taken here
        self._k_r = as_vec3(self.K_r)
        self._k_local = as_vec3(self.K_omega + self.damping)  # K_ω + d per axis

    def torque(self, own: RobotState, peer: RobotState | None) -> Vec3:
        (k0, k1, k2), (o0, o1, o2) = self._k_local, own.omega
        local = (-k0 * o0, -k1 * o1, -k2 * o2)
        if peer is None:
            return local
        R_own = so3_exp_rows(own.zeta_co)
        R_peer = so3_exp_rows(peer.zeta_co)
        # r(R_ownᵀ R_peer) = -r(R_peerᵀ R_own): the transpose flips the skew part's sign
        r = sk_vee_of_relative(R_peer, R_own)
        (a0, a1, a2), (b0, b1, b2) = rows_apply(R_peer, r), rows_apply(R_own, r)
        (g0, g1, g2), (l0, l1, l2) = self._k_r, local
        return (g0 * (a0 + b0) + l0, g1 * (a1 + b1) + l1, g2 * (a2 + b2) + l2)


def channel_gains(
    cfg: ControlConfig, side: str, channel: str, inertia: Array, round_trip_s: float
) -> CouplingGains:
    """The coupling gains of one side's channel from ``[control]`` and the robot."""
    damping = np.array(cfg.damping_m if side == "master" else cfg.damping_s)
    if channel == "pos":
        K_p, K_v, b = cfg.K_p, cfg.K_v, cfg.wave_b
    else:
        K_p, K_v, b = cfg.K_zeta, cfg.K_omega, cfg.wave_b_rot
    if cfg.law == "damping" and not damping.any():
        # P+d tunes its own damping to its delay condition when none is configured
        damping = cfg.damping_margin * np.array([minimum_damping(k, k, round_trip_s) for k in K_p])
    elif cfg.law == "popc":
        damping = damping + np.array(cfg.popc_damping)
    return CouplingGains(
        K_p=K_p,
        K_v=K_v,
        damping=tuple(float(x) for x in damping),  # type: ignore[arg-type]
        wave_b=b,
        drift_gain=cfg.drift_gain,
        popc_mass=tuple(float(x) for x in inertia),  # type: ignore[arg-type]
        popc_share=cfg.popc_share,
        delay_hint_s=round_trip_s,
    )


def damping_warnings(cfg: ControlConfig, mass_kg: float, round_trip_s: float) -> list[str]:
    """The P+d law's delay condition, checked for the position channel (empty otherwise)."""
    if cfg.law != "damping":
        return []
    mass = np.full(3, mass_kg)
    gains = {s: channel_gains(cfg, s, "pos", mass, round_trip_s) for s in ("master", "slave")}
    return check_damping_condition(gains["master"], gains["slave"])


class BilateralController:
    """One side's controller: a coupling law per channel, fed by the peer's messages."""

    def __init__(
        self,
        cfg: ControlConfig,
        side: str,
        mass_kg: float = 1.0,
        inertia: tuple[float, float, float] = (1.0, 1.0, 1.0),
        round_trip_s: float = 0.0,
    ) -> None:
        if side not in ("master", "slave"):
            raise ValueError(f"side={side!r}: must be 'master' or 'slave'")
        if cfg.attitude not in ("bilateral", "coordination"):
            raise ValueError(
                f"control.attitude={cfg.attitude!r}: must be 'bilateral' or 'coordination'"
            )
        mass = np.full(3, mass_kg)
        self.laws: dict[str, CouplingLaw] = {
            "pos": make_law(cfg.law, side, channel_gains(cfg, side, "pos", mass, round_trip_s))
        }
        self.coordination: AttitudeCoordinationLaw | None = None
        if cfg.attitude == "bilateral":
            gains = channel_gains(cfg, side, "att", np.array(inertia), round_trip_s)
            self.laws["att"] = make_law(cfg.law, side, gains)
        else:
            damping = np.array(cfg.damping_m if side == "master" else cfg.damping_s)
            self.coordination = AttitudeCoordinationLaw(
                np.array(cfg.K_r), np.array(cfg.K_omega), damping
            )
        self._peer: RobotState | None = None
        # "pos.e_in" etc., per channel and bare name, so the outgoing fields build no strings
        self._field_names: dict[str, dict[str, str]] = {channel: {} for channel in self.laws}
        self._routes: dict[tuple[str, ...], _Routes] = {}

    def receive(
        self, peer: RobotState, extra: Mapping[str, tuple[float, ...] | float], sent_at_s: float
    ) -> None:
        """Hand the controller a newer peer state and its extra fields (``pos.*``, ``att.*``)."""
        self._peer = peer
        keys = tuple(extra)
        routes = self._routes.get(keys)
        if routes is None:
            routes = self._route(keys)
        for channel, law, names in routes:
            q, qdot = _channel(peer, channel)
            fields = {bare: extra[key] for bare, key in names}  # "pos.e_in" -> "e_in"
            law.receive(fields, ChannelSample(q, qdot), sent_at_s)

    def _route(self, keys: tuple[str, ...]) -> _Routes:
        """Which extra fields go to which channel's law, under their bare names (kept per
        field set: a peer sends the same names every period)."""
        split = [(key, *key.partition(".")) for key in keys]  # (key, prefix, ".", bare)
        routes = tuple(
            (channel, law, tuple((bare, key) for key, prefix, _, bare in split
                                 if prefix == channel and bare))
            for channel, law in self.laws.items()
        )  # fmt: skip
        if len(self._routes) >= _MAX_ROUTES:  # a peer cycling through field sets
            self._routes.clear()
        self._routes[keys] = routes
        return routes

    def wrench(self, own: RobotState, dt_s: float, torque_used: bool = True) -> Wrench:
        """Control wrench on this side's robot for the coming period (body frame).

        ``torque_used=False`` (a robot whose attitude is not teleoperated, the arm): the
        coordination law's torque, which sends nothing to the peer, is not computed (zero);
        a bilateral attitude law still runs, since its messages drive the peer's.
        """
        q, qdot = _channel(own, "pos")
        force = self.laws["pos"].update(ChannelSample(q, qdot), dt_s)
        torque: Vec3
        if self.coordination is not None:
            torque = self.coordination.torque(own, self._peer) if torque_used else ZERO3
        else:
            q, qdot = _channel(own, "att")
            torque = self.laws["att"].update(ChannelSample(q, qdot), dt_s)
        return Wrench(force, torque)

    def outgoing(self) -> dict[str, float | tuple[float, ...]]:
        """Extra fields for this side's next state message, prefixed per channel (a new dict:
        the caller may add its own fields)."""
        out: dict[str, float | tuple[float, ...]] = {}
        for channel, law in self.laws.items():
            names = self._field_names[channel]
            for name, value in law.outgoing().items():
                key = names.get(name)
                if key is None:
                    key = names[name] = f"{channel}.{name}"
                out[key] = value
        return out

    def energy_columns(self) -> dict[str, float]:
        """Net energy (J, summed over axes) that entered the channel at this port, per channel,
        as telemetry columns ``energy_pos``, ``energy_att``."""
        return {f"energy_{channel}": law.energy.net_total_j for channel, law in self.laws.items()}


def _channel(state: RobotState, channel: str) -> tuple[Vec3, Floats]:
    """Channel coordinates ``q = -p_co`` (or ``-ζ_co``) and ``q̇ = v`` (or ``ω``)."""
    if channel == "pos":
        x, y, z = state.p_co
        return (-x, -y, -z), state.v
    x, y, z = state.zeta_co
    return (-x, -y, -z), state.omega
