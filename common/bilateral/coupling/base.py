"""The interface of the bilateral coupling laws, their gains, and the shared bookkeeping.

One law object runs per robot per channel (position or attitude). It sees its channel in
standard coordinates, three independent axes with diagonal gains (all vectors elementwise):

* ``q`` (m or rad): the channel's coordinate. For position ``q = -p_co``, for attitude
  ``q = -ζ_co`` (the caller does that mapping).
* ``qdot`` (m/s or rad/s): the body velocity ``v`` or ``ω``.
* the returned force/torque ``F_own`` (N or N m) is the control force applied to this robot,
  with the same sign as ``q`` (a positive ``F_own`` accelerates ``q`` upwards).

Since the gains are diagonal, each law is written once for one axis, on floats, and mapped
over the three (:func:`per_axis`); samples, forces and the law's state vectors are tuples of
three floats (a numpy call per 3-vector costs more than the arithmetic it does).

The peer's data arrive as messages, delayed, possibly jittered, reordered or lost. Each message
carries the peer's :class:`ChannelSample` and a few extra float fields. :meth:`CouplingLaw.outgoing`
returns these fields under *bare* names (``"e_in"``, ``"u"``, ...); the caller namespaces them
per channel (``"pos.e_in"``, ``"att.e_in"``) so two channels share one message, and strips the
prefix again before :meth:`CouplingLaw.receive`. Every law sends ``e_in`` and ``e_out``, its
port's cumulative energies (see :mod:`common.bilateral.coupling.energy`); at most four fields per
channel
(``wave`` master: ``u``, ``U``, ``e_in``, ``e_out``), 3 floats each.

Laws are pure objects with explicit state: no clocks, no sockets, no globals. Time enters only
as the ``dt_s`` of :meth:`CouplingLaw.update` and the ``sent_at_s`` of a peer message.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from zenoh_teleop.common.bilateral.coupling.energy import PortEnergy
from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.geometry import Floats, Vec3

Fields = Mapping[str, tuple[float, ...] | float]  # a peer's extra fields, bare names
SIDES: tuple[str, str] = ("master", "slave")


class CouplingConfigError(ConfigError):
    """A coupling gain, side or law name is out of its allowed range."""


class ChannelSample(NamedTuple):
    """One robot's channel: coordinate ``q`` (m or rad) and velocity ``qdot`` (m/s or rad/s),
    three floats each (any 3-sequence is read; the laws build tuples)."""

    q: Floats
    qdot: Floats


ZERO3: Vec3 = (0.0, 0.0, 0.0)


def per_axis(law: Callable[..., float], *columns: Floats) -> Vec3:
    """``law`` applied to each axis: ``(law(a[0], b[0], ...), law(a[1], ...), law(a[2], ...))``."""
    x, y, z = map(law, *columns)
    return (x, y, z)


# name -> (lowest, highest, whether the lowest is excluded, unit and meaning)
_RANGES: dict[str, tuple[float, float, bool, str]] = {
    "K_p": (0.0, 1e6, False, "coupling stiffness (N/m or N m/rad)"),
    "K_v": (0.0, 1e6, False, "relative (coupling) damping (N s/m or N m s/rad)"),
    "damping": (0.0, 1e6, False, "local damping on this robot (N s/m or N m s/rad)"),
    "wave_b": (0.0, 1e6, True, "wave impedance b (N s/m or N m s/rad)"),
    "drift_gain": (0.0, 1e3, False, "wave position-drift correction rate (1/s)"),
    "popc_mass": (0.0, 1e6, True, "robot mass or inertia per axis for the PC (kg or kg m²)"),
    "popc_share": (0.0, 1.0, False, "share of a port's input energy granted to the peer"),
    "delay_hint_s": (0.0, 60.0, False, "configured round-trip delay T_m2s + T_s2m (s)"),
}


@dataclass(frozen=True)
class CouplingGains:
    """Gains of one side's coupling law (SI; diagonal, one value per axis).

    A scalar or any 3-sequence is accepted for a vector field and stored as a tuple of floats.
    Which law uses what: ``paper`` K_p, K_v, damping; ``damping`` K_p, damping (K_v unused);
    ``wave`` wave_b, drift_gain, the slave's local tracking PD K_p, K_v, and damping as extra
    local damping; ``popc`` K_p, K_v, damping, popc_mass, popc_share. ``delay_hint_s`` is the
    round trip assumed by :func:`common.bilateral.coupling.damping.check_damping_condition` when no
    delays are given. Values measured on the delayed two-mass harness (unit masses, simulation-1
    gains, 0.54/0.88 s): ``damping`` needs d >= 21.3 per side (the sufficient bound; 22 used);
    ``wave`` b = 10, drift_gain = 0.5, d = 0; ``popc`` d = 2-3, popc_mass = the robot's mass.
    """

    K_p: Vec3 = (30.0, 30.0, 30.0)
    K_v: Vec3 = (10.0, 10.0, 10.0)
    damping: Vec3 = (0.0, 0.0, 0.0)
    wave_b: Vec3 = (10.0, 10.0, 10.0)
    drift_gain: Vec3 = (0.5, 0.5, 0.5)
    popc_mass: Vec3 = (1.0, 1.0, 1.0)
    popc_share: float = 0.5
    delay_hint_s: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi, open_lo, doc = _RANGES[f.name]
            raw = getattr(self, f.name)
            allowed = f"{'(' if open_lo else '['}{lo:g}, {hi:g}]"
            values: tuple[float, ...]
            if f.type in ("float", float):
                values = (_number(f.name, raw, allowed),)
                object.__setattr__(self, f.name, values[0])
            else:
                values = _vec3(f.name, raw, allowed)
                object.__setattr__(self, f.name, values)
            for x in values:
                if not (math.isfinite(x) and (lo < x if open_lo else lo <= x) and x <= hi):
                    raise CouplingConfigError(
                        f"coupling.{f.name} = {raw!r}: {doc} must be finite, in {allowed}"
                    )


def _number(name: str, raw: object, allowed: str) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise CouplingConfigError(f"coupling.{name} = {raw!r}: must be a number in {allowed}")
    return float(raw)


def _vec3(name: str, raw: object, allowed: str) -> Vec3:
    if isinstance(raw, int | float) and not isinstance(raw, bool):
        x = float(raw)
        return (x, x, x)
    if isinstance(raw, Sequence | np.ndarray) and not isinstance(raw, str) and len(raw) == 3:
        a, b, c = (_number(name, x, allowed) for x in raw)
        return (a, b, c)
    raise CouplingConfigError(
        f"coupling.{name} = {raw!r}: must be a number or 3 numbers, each in {allowed}"
    )


def check_side(side: str) -> str:
    """``side`` itself if it is ``"master"`` or ``"slave"``; raises otherwise."""
    if side not in SIDES:
        raise CouplingConfigError(f"side = {side!r}: must be 'master' or 'slave'")
    return side


def read_vec3(fields_: Fields, name: str) -> Vec3 | None:
    """Field ``name`` as three floats, or None if it is missing or not 3 finite numbers."""
    value = fields_.get(name)
    if type(value) is tuple and len(value) == 3:  # what a decoder hands over
        x, y, z = value
        if type(x) is float and type(y) is float and type(z) is float:
            finite = math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
            return value if finite else None
    if not isinstance(value, tuple | list) or len(value) != 3:
        return None
    try:
        x, y, z = float(value[0]), float(value[1]), float(value[2])
    except (TypeError, ValueError):
        return None
    finite = math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
    return (x, y, z) if finite else None


class CouplingLaw(ABC):
    """One side's law for one channel (three axes).

    Subclasses implement :meth:`_force` and may extend :meth:`_on_receive` and
    :meth:`_extra_fields`. The base keeps the newest peer sample (zero-order hold), the peer's
    reported port energies, and this port's :class:`PortEnergy`.

    Attributes:
        side: ``"master"`` or ``"slave"``.
        energy: energy through this side's port of the channel.
        peer: newest peer sample, or None before the first message.
        peer_sent_at_s: send time of that sample (s, the sender's clock).
        peer_e_in, peer_e_out: peer's cumulative port energies per axis (J), as last reported.
    """

    def __init__(self, side: str) -> None:
        self.side = check_side(side)
        self.energy = PortEnergy()
        self.peer: ChannelSample | None = None
        self.peer_sent_at_s = -math.inf
        self.peer_e_in: Vec3 = ZERO3
        self.peer_e_out: Vec3 = ZERO3
        self.stale_messages = 0

    def outgoing(self) -> dict[str, tuple[float, ...]]:
        """Extra fields for this side's next message (bare names; the caller prefixes them)."""
        energy = self.energy
        return {"e_in": energy.e_in, "e_out": energy.e_out, **self._extra_fields()}

    def receive(self, fields_: Fields, peer: ChannelSample, sent_at_s: float) -> None:
        """Take a peer message: its sample, its extra fields (prefix stripped), its send time (s).

        A message not newer than the last one taken is counted in ``stale_messages`` and
        ignored, so reordered deliveries are harmless. Missing or malformed fields are ignored
        (the previous values stay).
        """
        if sent_at_s <= self.peer_sent_at_s:
            self.stale_messages += 1
            return
        self.peer = peer
        self.peer_sent_at_s = sent_at_s
        e_in, e_out = read_vec3(fields_, "e_in"), read_vec3(fields_, "e_out")
        if e_in is not None:
            self.peer_e_in = e_in
        if e_out is not None:
            self.peer_e_out = e_out
        self._on_receive(fields_)

    def update(self, own: ChannelSample, dt_s: float) -> Vec3:
        """Force/torque ``F_own`` on this robot for the coming control period of ``dt_s`` (s)."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s = {dt_s!r}: must be > 0")
        self.energy.step(own.qdot, dt_s)
        force = self._force(own, dt_s)
        self.energy.apply(force)
        return force

    @abstractmethod
    def _force(self, own: ChannelSample, dt_s: float) -> Vec3:
        """The law itself; ``self.energy`` already includes the last period's work."""

    def _on_receive(self, fields_: Fields) -> None:  # noqa: B027 - optional hook
        """Hook for laws that read extra fields (called after the sample is stored)."""

    def _extra_fields(self) -> dict[str, tuple[float, ...]]:
        return {}
