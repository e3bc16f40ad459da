"""Delay-robust bilateral coupling laws for one channel (position or attitude), as pure objects.

Laws (``make_law(name, side, gains)``):

* ``paper``: paper A's PD coupling (eqs. 16-17, 51-52), delay-unaware; unstable at 0.54/0.88 s.
* ``damping``: P+d (delayed spring + local damping), stable under
  ``4 d_m d_s > K_p,m K_p,s (T_m2s + T_s2m)²`` (see :func:`check_damping_condition`).
* ``wave``: wave variables with drift correction, passive for any constant delay.
* ``popc``: the PD coupling plus a time-domain passivity observer/controller; passive under
  delay, jitter and loss.

The interface and units are in :mod:`common.bilateral.coupling.base`; the energy bookkeeping and the
channel monitor in :mod:`zenoh_teleop.common.bilateral.coupling.energy`.
"""

from __future__ import annotations

from zenoh_teleop.common.bilateral.coupling.base import (
    ZERO3,
    ChannelSample,
    CouplingConfigError,
    CouplingGains,
    CouplingLaw,
    Vec3,
    check_side,
    per_axis,
)
from zenoh_teleop.common.bilateral.coupling.damping import (
    DampingLaw,
    check_damping_condition,
    minimum_damping,
)
from zenoh_teleop.common.bilateral.coupling.energy import ChannelEnergyMonitor, PortEnergy
from zenoh_teleop.common.bilateral.coupling.paper import PaperLaw
from zenoh_teleop.common.bilateral.coupling.popc import PassivityControlledLaw
from zenoh_teleop.common.bilateral.coupling.wave import WaveMaster, WaveSlave

LAW_NAMES: tuple[str, ...] = ("paper", "damping", "wave", "popc")

__all__ = [
    "LAW_NAMES",
    "ZERO3",
    "ChannelEnergyMonitor",
    "ChannelSample",
    "CouplingConfigError",
    "CouplingGains",
    "CouplingLaw",
    "DampingLaw",
    "PaperLaw",
    "PassivityControlledLaw",
    "PortEnergy",
    "Vec3",
    "WaveMaster",
    "WaveSlave",
    "check_damping_condition",
    "make_law",
    "minimum_damping",
    "per_axis",
]


def make_law(name: str, side: str, gains: CouplingGains) -> CouplingLaw:
    """A new law ``name`` (one of :data:`LAW_NAMES`) for ``side`` ("master" | "slave")."""
    check_side(side)
    if name == "paper":
        return PaperLaw(side, gains)
    if name == "damping":
        return DampingLaw(side, gains)
    if name == "wave":
        return WaveMaster(gains) if side == "master" else WaveSlave(gains)
    if name == "popc":
        return PassivityControlledLaw(side, gains)
    raise CouplingConfigError(f"coupling law = {name!r}: must be one of {', '.join(LAW_NAMES)}")
