"""The tracked-human stream next to the slave arm: its source and the slave's receiving end.

A human tracker publishes the human's skeleton (capsules, world frame of the arm, m) on
``teleop/<sid>/human`` as msgpack of :meth:`common.arm.human.HumanSkeleton.to_wire`. Here the
tracker is :class:`ScriptedHumanSource` (paper B's forearm, ``[human]``), run by the
``teleop human`` process in real time and inside the lockstep runtime in simulated time, so the
slave sees the same bytes either way; a real tracker can replace it by publishing the same
messages.

:class:`HumanInput` is the slave's end: it validates every payload (never raises), keeps the
newest skeleton, and counts what it dropped. A skeleton older than ``stale_after_s`` is still
used (the last known place of the human is the best guess) but reported as stale.

Pure: msgpack only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack

from zenoh_teleop.common.arm.human import HumanSkeleton, HumanSkeletonError, ScriptedHuman
from zenoh_teleop.common.arm.skeleton import Capsule
from zenoh_teleop.common.config import ConfigError, HumanConfig

MAX_HUMAN_BYTES = 16384


def scripted_human(cfg: HumanConfig) -> ScriptedHuman:
    """The scripted forearm of ``[human]``; a bad combination is a :class:`ConfigError`."""
    try:
        return ScriptedHuman(
            length_m=cfg.length_m,
            radius_m=cfg.radius_m,
            centre_m=cfg.centre_m,
            slide_axis=None if cfg.slide_axis == "none" else cfg.slide_axis,  # type: ignore[arg-type]
            slide_speed_m_s=cfg.slide_speed_mps,
            start_s=cfg.start_s,
            stop_s=cfg.stop_s,
        )
    except HumanSkeletonError as exc:
        raise ConfigError(f"human: {exc}") from exc


class ScriptedHumanSource:
    """Encoded skeleton messages of the scripted human at ``[human] rate_hz``."""

    def __init__(self, cfg: HumanConfig) -> None:
        self.human = scripted_human(cfg)
        self.period_s = 1.0 / cfg.rate_hz
        self._next_s = 0.0
        self.sent = 0

    def due(self, t_s: float) -> bytes | None:
        """The message for time ``t_s`` (s) if one is due, else None."""
        if t_s + 1e-9 < self._next_s:
            return None
        self._next_s += self.period_s
        if self._next_s <= t_s:  # far behind (a stalled process): resume from now
            self._next_s = t_s + self.period_s
        self.sent += 1
        return encode_skeleton(self.human.skeleton_at(t_s))


def encode_skeleton(skeleton: HumanSkeleton) -> bytes:
    return bytes(msgpack.packb(skeleton.to_wire(), use_bin_type=True))


@dataclass
class HumanInput:
    """The slave's view of the tracked human: newest valid skeleton, drop counts by field."""

    stale_after_s: float = 1.0
    skeleton: HumanSkeleton | None = None
    received_s: float = -math.inf
    accepted: int = 0
    rejected: int = 0
    last_error: str = ""

    def deliver(self, payload: object, now_s: float) -> bool:
        """Take one payload at time ``now_s``; False (counted) if it is not a valid skeleton."""
        try:
            if not isinstance(payload, bytes | bytearray) or len(payload) > MAX_HUMAN_BYTES:
                raise HumanSkeletonError("message", "not bytes or too large")
            data = msgpack.unpackb(
                payload, raw=False, strict_map_key=True, max_array_len=256, max_map_len=64
            )
            skeleton = HumanSkeleton.from_wire(data)
        except Exception as exc:  # whatever a tracker (or an attacker) sends
            self.rejected += 1
            self.last_error = f"{type(exc).__name__}: {str(exc)[:80]}"
            return False
        if self.skeleton is not None and skeleton.t_s < self.skeleton.t_s:
            self.rejected += 1
            self.last_error = f"older than the newest (t={skeleton.t_s})"
            return False
        self.skeleton, self.received_s = skeleton, now_s
        self.accepted += 1
        return True

    def capsules(self) -> tuple[Capsule, ...]:
        return () if self.skeleton is None else self.skeleton.segments

    def stale(self, now_s: float) -> bool:
        return self.skeleton is None or now_s - self.received_s > self.stale_after_s
