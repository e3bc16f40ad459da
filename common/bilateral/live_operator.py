"""The live operator's wrench on the master: sample-and-hold of the newest input, limits, deadman.

``[operator] profile = "live"``. Input samples (``common.bilateral.operator_wire``) arrive at any
rate; the master evaluates :meth:`LiveOperator.wrench` once per control period and gets the
newest accepted sample, held, transformed as

``w = gain · limit(scale · mask ⊙ [f; τ])``

in the master body frame (N, N m), where ``mask`` is ``axis_mask`` (factors on fx fy fz tx ty
tz), ``limit`` scales the force down to norm ``max_force_n`` and the torque to
``max_torque_nm``, and ``gain`` in [0, 1] is the deadman:

* age ``a`` of the newest sample (receiver wall clock, s) ``<= T - R``: target 1 (``live``);
* ``T - R < a < T``: target ``(T - a) / R``, linear ramp (``fading``);
* ``a >= T`` (or no sample yet): 0 (``deadman`` / ``no_input``),

with ``T = input_timeout_s`` and ``R = deadman_ramp_s <= T``, so the wrench is zero at
``input_timeout_s`` after the last fresh sample whatever the tick. The gain follows its target
downwards at once and upwards at most at ``1/R`` per second, so a new operator process (or the
first sample) never makes the force jump.

Pure: no clocks of its own (the receiver wall clock is injected), numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from zenoh_teleop.common.bilateral.models import Wrench
from zenoh_teleop.common.bilateral.operator_wire import OperatorInputDecoder, OperatorInputMessage
from zenoh_teleop.common.config import OperatorConfig
from zenoh_teleop.common.math.geometry import Array, Floats, RigidMotion


def limit_norm(v: Array, limit: float) -> Array:
    """``v`` scaled down to Euclidean norm ``limit`` if longer (unchanged otherwise)."""
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


class LiveOperator:
    """The master's view of the live operator (see the module docstring for the law)."""

    def __init__(self, cfg: OperatorConfig, sid: str, wall_clock: Callable[[], float]) -> None:
        self.cfg = cfg
        self._wall = wall_clock
        self.decoder = OperatorInputDecoder(sid, cfg.source, max_age_s=cfg.input_timeout_s)
        self._mask = np.array(cfg.axis_mask, dtype=float)
        self._held = np.zeros(6)  # newest accepted sample, [f; τ] after scale, mask and limits
        self.received_wall_s = -math.inf
        self.gain = 0.0
        self.state = "no_input"
        self.evaluated_wall_s = math.nan  # receiver wall time (s) of the last gain evaluation
        self.last_sample: OperatorInputMessage | None = None
        self.last = Wrench(np.zeros(3), np.zeros(3))

    def deliver(self, payload: object, recv_wall_s: float) -> bool:
        """Take one input payload received at wall time ``recv_wall_s`` (s); False if dropped."""
        msg = self.decoder.decode(payload, recv_wall_s)
        if msg is None:
            return False
        cfg = self.cfg
        w = cfg.scale * self._mask * np.array([*msg.f, *msg.tau], dtype=float)
        self._held = np.concatenate(
            [limit_norm(w[:3], cfg.max_force_n), limit_norm(w[3:], cfg.max_torque_nm)]
        )
        self.received_wall_s = max(self.received_wall_s, recv_wall_s)
        self.last_sample = msg
        return True

    def target_gain(self, now_s: float) -> float:
        """Deadman factor for sample age ``now_s - received`` (s), before the ramp-in limit."""
        timeout, ramp = self.cfg.input_timeout_s, self.cfg.deadman_ramp_s
        age = now_s - self.received_wall_s
        if age >= timeout:
            return 0.0
        if age <= timeout - ramp:
            return 1.0
        return (timeout - age) / ramp

    def wrench(self, t_s: float, g_co_true: RigidMotion, V_true: Floats) -> Wrench:
        """The applied operator wrench for this control period (body frame, N and N m)."""
        now = self._wall()
        target = self.target_gain(now)
        ramp = self.cfg.deadman_ramp_s
        if target < self.gain or ramp <= 0.0:
            self.gain = target
        else:
            since = now - self.evaluated_wall_s  # NaN before the first evaluation
            dt = min(max(since, 0.0), 1.0) if math.isfinite(since) else 0.0
            self.gain = min(target, self.gain + dt / ramp)
        self.evaluated_wall_s = now
        if math.isinf(self.received_wall_s):
            self.state = "no_input"
        elif target >= 1.0:
            self.state = "live"
        elif target > 0.0:
            self.state = "fading"
        else:
            self.state = "deadman"
        w = self.gain * self._held
        self.last = Wrench(w[:3].copy(), w[3:].copy())
        return self.last
