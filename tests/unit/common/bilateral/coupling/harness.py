"""A pure-numpy delayed master-slave harness for the coupling laws: two masses per axis.

Per axis (three independent axes, elementwise), unit masses by default:

    m qddot_m = F_m + F_op(t)                         master: coupling + operator force
    m qddot_s = F_s - K_e (q_s - q_rest) - B_e qdot_s  slave: coupling + environment

``F_m``, ``F_s`` come from the two coupling laws, once per control period ``dt`` (zero-order
hold), semi-implicit Euler (velocity first, then position). After each update every side sends
a message ``(sent_at, sample, fields)`` through its own delay line: fixed delay plus optional
jitter (uniform in ±jitter or normal with std jitter, clipped at 0; messages may reorder) and
Bernoulli loss, both from one seeded generator. Messages due by a step are delivered before
the laws' updates; the laws keep the newest. ``f_env`` in the results is the force the slave
exerts *on* the environment, ``K_e (q_s - q_rest) + B_e qdot_s`` (the paper's ``f_en``; at
rest it equals ``F_op`` when force reflection is exact).

Loaded by conftest.py by file path (tests run with --import-mode=importlib).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from zenoh_teleop.common.bilateral.coupling import (
    ChannelEnergyMonitor,
    ChannelSample,
    CouplingGains,
    CouplingLaw,
    make_law,
)
from zenoh_teleop.common.math.geometry import Array

Profile = Callable[[float], Array]
Message = tuple[float, ChannelSample, dict[str, tuple[float, ...]]]
DIVERGED_Q = 1e4  # |q| (m) beyond which a run is cut short as diverged


@dataclass(frozen=True)
class Link:
    """One direction of the network: delay (s), jitter (s), ``"uniform"``/``"normal"``, loss."""

    delay_s: float
    jitter_s: float = 0.0
    jitter: str = "uniform"
    loss: float = 0.0


class DelayLine:
    """Seeded delay, jitter and loss for one direction; deliveries in arrival order."""

    def __init__(self, link: Link, rng: np.random.Generator) -> None:
        self.link = link
        self.rng = rng
        self._queue: list[tuple[float, int, Message]] = []
        self._n = 0
        self.sent = 0
        self.dropped = 0

    def send(self, t_s: float, message: Message) -> None:
        self.sent += 1
        link = self.link
        if link.loss > 0.0 and self.rng.random() < link.loss:
            self.dropped += 1
            return
        delay = link.delay_s
        if link.jitter_s > 0.0:
            if link.jitter == "normal":
                delay += link.jitter_s * self.rng.standard_normal()
            else:
                delay += link.jitter_s * (2.0 * self.rng.random() - 1.0)
        self._n += 1
        heapq.heappush(self._queue, (t_s + max(delay, 0.0), self._n, message))

    def deliver(self, t_s: float) -> list[Message]:
        out = []
        queue = self._queue
        while queue and queue[0][0] <= t_s + 1e-12:
            out.append(heapq.heappop(queue)[2])
        return out


def constant(force: Array) -> Profile:
    f = np.asarray(force, dtype=float)
    return lambda t: f


def step(force: Array, at_s: float) -> Profile:
    """Zero until ``at_s``, then ``force``."""
    f, zero = np.asarray(force, dtype=float), np.zeros(3)
    return lambda t: f if t >= at_s else zero


def sine(amplitude: Array, freq_hz: float, until_s: float = math.inf) -> Profile:
    """``amplitude · sin(2π f t)`` until ``until_s``, zero after (a whole number of periods)."""
    a = np.asarray(amplitude, dtype=float)
    zero = np.zeros(3)
    w = 2.0 * math.pi * freq_hz
    return lambda t: a * math.sin(w * t) if t < until_s else zero


@dataclass(frozen=True)
class Scenario:
    duration_s: float
    m2s: Link
    s2m: Link
    operator: Profile = field(default=constant(np.zeros(3)))
    K_e: Array = field(default_factory=lambda: np.zeros(3))
    B_e: Array = field(default_factory=lambda: np.zeros(3))
    q_rest: Array = field(default_factory=lambda: np.zeros(3))
    q0_m: Array = field(default_factory=lambda: np.zeros(3))
    q0_s: Array = field(default_factory=lambda: np.zeros(3))
    qdot_bias_m: Array = field(default_factory=lambda: np.zeros(3))  # odometry error (m/s)
    mass: float = 1.0
    dt_s: float = 0.002
    seed: int = 0


@dataclass
class Result:
    """Time series, one row per control period (SI)."""

    t: Array
    q_m: Array
    q_s: Array
    qdot_m: Array
    qdot_s: Array
    f_m: Array
    f_s: Array
    f_op: Array
    f_env: Array
    balance_m: Array  # master's channel-energy balance (J; NaN before both sides reported)
    monitor_m: ChannelEnergyMonitor
    monitor_s: ChannelEnergyMonitor
    diverged: bool
    dropped: tuple[int, int]

    def window(self, t0: float, t1: float) -> slice:
        i0, i1 = np.searchsorted(self.t, [t0, t1])
        return slice(int(i0), int(i1))

    def peak_speed(self, t0: float, t1: float) -> float:
        """Largest |qdot| of either robot on any axis in [t0, t1) (m/s)."""
        w = self.window(t0, t1)
        return float(max(np.abs(self.qdot_m[w]).max(), np.abs(self.qdot_s[w]).max()))

    def mean(self, name: str, t0: float, t1: float) -> Array:
        series: Array = getattr(self, name)
        return np.asarray(series[self.window(t0, t1)].mean(axis=0))


def simulate(master: CouplingLaw, slave: CouplingLaw, sc: Scenario) -> Result:
    """Run the two laws on the delayed two-mass plant for ``sc.duration_s``."""
    rng = np.random.default_rng(sc.seed)
    m2s, s2m = DelayLine(sc.m2s, rng), DelayLine(sc.s2m, rng)
    mon_m, mon_s = ChannelEnergyMonitor(), ChannelEnergyMonitor()
    n = round(sc.duration_s / sc.dt_s)
    dt, inv_m = sc.dt_s, 1.0 / sc.mass
    rows = {k: np.zeros((n, 3)) for k in ("q_m", "q_s", "qdot_m", "qdot_s", "f_m", "f_s")}
    rows["f_op"], rows["f_env"] = np.zeros((n, 3)), np.zeros((n, 3))
    balance = np.full(n, np.nan)
    q_m, q_s = np.array(sc.q0_m, dtype=float), np.array(sc.q0_s, dtype=float)
    v_m, v_s = np.zeros(3), np.zeros(3)
    K_e, B_e, rest = sc.K_e, sc.B_e, sc.q_rest
    diverged = False
    for k in range(n):
        t = k * dt
        for sent_at, sample, fields in m2s.deliver(t):
            slave.receive(fields, sample, sent_at)
            mon_s.record_peer(sent_at, fields)
        for sent_at, sample, fields in s2m.deliver(t):
            master.receive(fields, sample, sent_at)
            mon_m.record_peer(sent_at, fields)
        own_m = ChannelSample(q_m.copy(), v_m + sc.qdot_bias_m)
        own_s = ChannelSample(q_s.copy(), v_s.copy())
        f_m = master.update(own_m, dt)
        f_s = slave.update(own_s, dt)
        mon_m.record_own(t, master.energy)
        mon_s.record_own(t, slave.energy)
        m2s.send(t, (t, own_m, master.outgoing()))
        s2m.send(t, (t, own_s, slave.outgoing()))
        f_op = sc.operator(t)
        f_env = K_e * (q_s - rest) + B_e * v_s
        rows["q_m"][k], rows["q_s"][k], rows["qdot_m"][k], rows["qdot_s"][k] = q_m, q_s, v_m, v_s
        rows["f_m"][k], rows["f_s"][k], rows["f_op"][k], rows["f_env"][k] = f_m, f_s, f_op, f_env
        if mon_m.balance_j is not None:
            balance[k] = mon_m.balance_j
        v_m = v_m + (f_m + f_op) * (inv_m * dt)
        v_s = v_s + (f_s - f_env) * (inv_m * dt)
        q_m = q_m + v_m * dt
        q_s = q_s + v_s * dt
        if not (np.abs(q_m).max() < DIVERGED_Q and np.abs(q_s).max() < DIVERGED_Q):
            diverged = True
            n = k + 1
            break
    t_axis = np.arange(n) * dt
    cut = {k: v[:n] for k, v in rows.items()}
    return Result(
        t=t_axis,
        balance_m=balance[:n],
        monitor_m=mon_m,
        monitor_s=mon_s,
        diverged=diverged,
        dropped=(m2s.dropped, s2m.dropped),
        **cut,
    )


def run_law(
    name: str, sc: Scenario, gains_m: CouplingGains, gains_s: CouplingGains | None = None
) -> Result:
    """Build law ``name`` for both sides (the slave's gains default to the master's) and run."""
    gains_s = gains_m if gains_s is None else gains_s
    return simulate(make_law(name, "master", gains_m), make_law(name, "slave", gains_s), sc)


def paper_link() -> tuple[Link, Link]:
    """The experiment's constant delays: 0.54 s master->slave, 0.88 s slave->master."""
    return Link(0.54), Link(0.88)


def internet_link(jitter: str = "uniform", loss: float = 0.05) -> tuple[Link, Link]:
    """The paper's delays plus 50 ms jitter (``jitter`` distribution) and 5 % loss each way."""
    return Link(0.54, 0.05, jitter, loss), Link(0.88, 0.05, jitter, loss)


def contact_scenario(duration_s: float, m2s: Link, s2m: Link, seed: int = 0) -> Scenario:
    """Simulation 1 on x (B_e = 0) and z (B_e = 1): K_e = 10, a step of f_op at 2 s; y idle.

    The step waits until both sides have the other's messages (the first arrives at 0.88 s),
    so the operator does not push an uncoupled master.
    """
    return Scenario(
        duration_s=duration_s,
        m2s=m2s,
        s2m=s2m,
        operator=step(F_OP, 2.0),
        K_e=np.array([10.0, 0.0, 10.0]),
        B_e=np.array([0.0, 0.0, 1.0]),
        seed=seed,
    )


F_OP = np.array([-5.0, 0.0, 10.0])  # N: simulation 1's f_op on x and z (y left at rest)


def force_reflection_error(r: Result, axes: tuple[int, ...] = (0, 2)) -> Array:
    """``|f_env - f_op| / |f_op|`` per axis over the last second of the run."""
    t_end = float(r.t[-1])
    f_env, f_op = r.mean("f_env", t_end - 1.0, t_end), r.mean("f_op", t_end - 1.0, t_end)
    idx = list(axes)
    return np.asarray(np.abs(f_env[idx] - f_op[idx]) / np.abs(f_op[idx]))
