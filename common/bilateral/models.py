"""Models of the two ends of the teleoperator: the human operator and the remote environment.

Both are pure. Wrenches are in the robot's body frame, which is its camera frame
(OpenCV axes), in N and N m.

* :class:`OperatorModel` gives the operator's force/torque on the master as a function of
  time (paper A, eqs. 12 and 47: constant; plus step, ramp, sine and piecewise-linear).
* :class:`EnvironmentModel` is the passive spring-damper of eqs. 13 and 48 around the slave's
  contact rest pose, written on the slave's relative pose ``(p_co, ζ_co)``.

Sign convention (one place): ``force_on_robot`` is the wrench the environment exerts on
the slave. The paper's ``f_en``/``τ_en`` is the wrench the slave exerts on the environment,
``f_en = -force_on_robot``; at a steady state ``f_en = f_op`` (Corollary 3). A slave moving
by ``δ`` along its body axes changes its ``p_co`` by ``-δ``, so the spring term
``K_sp (p_co - p_rest)`` pushes it back towards the rest pose.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from zenoh_teleop.common.config import EnvironmentConfig, OperatorConfig, Scenario
from zenoh_teleop.common.math.geometry import Array, Floats


class Wrench(NamedTuple):
    """Force (N) and torque (N m), body frame: three floats each (tuples on the tick's path;
    any 3-sequence is read)."""

    force: Floats
    torque: Floats


class OperatorModel:
    """The human operator: a time profile times the configured force and torque."""

    def __init__(self, cfg: OperatorConfig) -> None:
        self._cfg = cfg
        self._f = np.array(cfg.f_op, dtype=float)
        self._tau = np.array(cfg.tau_op, dtype=float)
        self._f_list, self._tau_list = self._f.tolist(), self._tau.tolist()
        if cfg.points:
            table = np.array(cfg.points, dtype=float)
            self._times = table[:, 0]
            self._values = table[:, 1:]

    def scale(self, t_s: float) -> float:
        """Profile factor in [-1, 1] applied to ``f_op`` and ``tau_op`` (non-piecewise)."""
        cfg = self._cfg
        if cfg.profile == "constant":
            return 1.0
        if cfg.profile == "step":
            return 1.0 if t_s >= cfg.start_s else 0.0
        if cfg.profile == "ramp":
            return min(1.0, max(0.0, (t_s - cfg.start_s) / cfg.ramp_s))
        if cfg.profile == "sine":
            if t_s < cfg.start_s:
                return 0.0
            return math.sin(2.0 * math.pi * cfg.freq_hz * (t_s - cfg.start_s))
        raise AssertionError(cfg.profile)  # piecewise is handled by wrench()

    def wrench(self, t_s: float) -> Wrench:
        """Operator force and torque on the master at time ``t_s`` (body frame); zero from
        ``stop_s`` on (the operator lets go)."""
        if t_s >= self._cfg.stop_s:
            return Wrench((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        if self._cfg.profile == "piecewise":
            f0, f1, f2, t0, t1, t2 = (
                float(np.interp(t_s, self._times, self._values[:, k])) for k in range(6)
            )
            return Wrench((f0, f1, f2), (t0, t1, t2))
        s = self.scale(t_s)
        (f0, f1, f2), (t0, t1, t2) = self._f_list, self._tau_list
        return Wrench((s * f0, s * f1, s * f2), (s * t0, s * t1, s * t2))


class EnvironmentModel:
    """Spring-damper contact at the slave (eqs. 13, 48) around a rest relative pose."""

    def __init__(self, cfg: EnvironmentConfig, rest_p_co: Array, rest_zeta_co: Array) -> None:
        self.K_sp = np.array(cfg.K_sp, dtype=float)
        self.B_sp = np.array(cfg.B_sp, dtype=float)
        self.K_sr = np.array(cfg.K_sr, dtype=float)
        self.B_sr = np.array(cfg.B_sr, dtype=float)
        self.rest_p_co = np.asarray(rest_p_co, dtype=float)
        self.rest_zeta_co = np.asarray(rest_zeta_co, dtype=float)
        self._translation = (self.K_sp.tolist(), self.rest_p_co.tolist(), self.B_sp.tolist())
        self._rotation = (self.K_sr.tolist(), self.rest_zeta_co.tolist(), self.B_sr.tolist())

    def force_on_robot(
        self,
        p_co: Floats,
        zeta_co: Floats,
        v: Floats,
        omega: Floats,
    ) -> Wrench:
        """Wrench on the slave from its true relative pose and body velocity (three floats
        each): ``f = K_sp (p_co - p_rest) - B_sp v``, ``τ = K_sr (ζ_co - ζ_rest) - B_sr ω``."""
        return Wrench(
            _spring_damper(*self._translation, p_co, v),
            _spring_damper(*self._rotation, zeta_co, omega),
        )

    def deflection(self, p_co: Array, zeta_co: Array) -> tuple[Array, Array]:
        """How far the slave has pressed into the spring: rest minus pose (m, rad)."""
        return self.rest_p_co - p_co, self.rest_zeta_co - zeta_co


def _spring_damper(
    k: list[float], rest: list[float], b: list[float], x: Floats, rate: Floats
) -> tuple[float, float, float]:
    """``k (x - rest) - b rate`` per axis."""
    return (
        k[0] * (x[0] - rest[0]) - b[0] * rate[0],
        k[1] * (x[1] - rest[1]) - b[1] * rate[1],
        k[2] * (x[2] - rest[2]) - b[2] * rate[2],
    )


def rest_pose(scenario: Scenario) -> tuple[Array, Array]:
    """The environment's contact rest pose ``(p_co, ζ_co)``: ``[environment] rest_*`` where
    given, else the slave's initial relative pose."""
    env, init = scenario.environment, scenario.initial
    rest_p = env.rest_p_co if env.rest_p_co is not None else init.slave_p_co
    rest_z = env.rest_zeta_co if env.rest_zeta_co is not None else init.slave_zeta_co
    return np.array(rest_p, dtype=float), np.array(rest_z, dtype=float)
