"""Linear stability theory of one bilateral channel axis with a constant round-trip delay.

Model (one axis of the position or attitude channel, channel coordinates of
:mod:`common.bilateral.coupling.base`; SI units: m or rad, N or N m, kg or kg m²). Both robots are
masses ``m_m``, ``m_s``; the slave touches a spring-damper ``K_e``, ``B_e`` (the
environment); each side adds local damping ``d_m``, ``d_s``. A PD coupling with stiffness
``K`` and relative damping ``K_v`` acts over the link (paper A's law: ``K_v > 0``; P+d:
``K_v = 0``). Per side ``F_own = -K_v (q̇_own - q̇_peer(t - T_in)) - K (q_own - q_peer(t - T_in))
- d q̇_own``. Laplace-transforming both equations, the characteristic function is the
quasi-polynomial

    χ(s) = P_m(s) P_s(s) - (K_v s + K)² e^{-sT},      T = T_m2s + T_s2m
    P_m(s) = m_m s² + (K_v + d_m) s + K
    P_s(s) = m_s s² + (K_v + d_s + B_e) s + K + K_e

(only the round trip enters). It is of retarded type (degree 4 against 2), so it has finitely
many roots right of any vertical line. They are found by a spectral (Chebyshev collocation)
discretisation of the delay equation's infinitesimal generator (Breda, Maset & Vermiglio,
SIAM J. Sci. Comput. 27(2), 2005) on the companion form of χ, each eigenvalue then refined
by Newton's method on χ itself. A root at ``s = 0`` exists whenever ``K_e = 0`` (the pair
may sit anywhere: a common offset is an equilibrium); it is a drift mode, not a growth, and
is reported apart.

Why per channel and per axis is exact for the linearisation: about a rest point (ω = 0) the
attitude torques depend on attitude only, so the linearised system is block triangular
(attitude → position through ``ω × p``) and its spectrum is the union of the channels'.

Pure numpy/scipy. Discretisation of the control loop (500 Hz, zero-order hold, one period of
transport per direction) and the observer are not modelled: they add a few milliseconds to
the round trip.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.optimize
from threadpoolctl import threadpool_limits

Array = np.ndarray

#: |Re s| below this (1/s) is called marginal: neither growth nor decay is predicted.
MARGINAL_TOL = 1e-4
_ZERO_ROOT_TOL = 1e-6  # |s| below this, with K_e = 0, is the drift mode at s = 0
_MIN_NODES, _MAX_NODES = 24, 96  # Chebyshev collocation nodes on [-T, 0]


@dataclass(frozen=True)
class AxisModel:
    """One axis of a channel: masses, coupling, local damping, environment, round trip."""

    m_m: float  # master mass or inertia (kg, kg m²)
    m_s: float  # slave mass or inertia
    K: float  # coupling stiffness (N/m, N m/rad)
    K_v: float  # relative damping over the link (N s/m, N m s/rad); 0 for P+d
    d_m: float  # master's local damping
    d_s: float  # slave's local damping
    K_e: float  # environment stiffness on the slave
    B_e: float  # environment damping on the slave
    T: float  # round-trip delay T_m2s + T_s2m (s)

    def __post_init__(self) -> None:
        for name in ("m_m", "m_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} = {getattr(self, name)!r}: must be finite and > 0")
        for name in ("K", "K_v", "d_m", "d_s", "K_e", "B_e", "T"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} = {getattr(self, name)!r}: must be finite and >= 0")

    def polynomials(self) -> tuple[Array, Array]:
        """``(p0, p1)`` with ``χ(s) = p0(s) + p1(s) e^{-sT}``, coefficients highest first."""
        pm = np.array([self.m_m, self.K_v + self.d_m, self.K])
        ps = np.array([self.m_s, self.K_v + self.d_s + self.B_e, self.K + self.K_e])
        c = np.array([self.K_v, self.K])
        return np.polymul(pm, ps), -np.polymul(c, c)

    def chi(self, s: complex) -> complex:
        """The characteristic function χ(s)."""
        return _Chi(self).value(s)

    def nodes(self) -> int:
        """Collocation nodes: enough to resolve the root chains up to a few natural frequencies."""
        omega = math.sqrt((self.K + self.K_e) / min(self.m_m, self.m_s))
        return int(min(_MAX_NODES, max(_MIN_NODES, math.ceil(2.0 * self.T * omega) + 16)))


class _Chi:
    """χ and dχ/ds with the polynomials computed once."""

    def __init__(self, model: AxisModel) -> None:
        self.p0, self.p1 = model.polynomials()
        self.dp0, self.dp1 = np.polyder(self.p0), np.polyder(self.p1)
        self.T = model.T

    def value(self, s: complex) -> complex:
        return complex(np.polyval(self.p0, s) + np.polyval(self.p1, s) * np.exp(-s * self.T))

    def newton(self, s: complex, steps: int = 40) -> complex | None:
        """A root near ``s`` by Newton's method, or None if it does not converge."""
        p0, p1, dp0, dp1, T = self.p0, self.p1, self.dp0, self.dp1, self.T
        for _ in range(steps):
            e = np.exp(-s * T)
            v1 = np.polyval(p1, s)
            f = np.polyval(p0, s) + v1 * e
            df = np.polyval(dp0, s) + (np.polyval(dp1, s) - T * v1) * e
            if df == 0 or not np.isfinite(f):
                return None
            step = complex(f / df)
            s -= step
            if abs(step) <= 1e-12 * max(1.0, abs(s)):
                return s
        return None


@dataclass(frozen=True)
class AxisPrediction:
    """What the theory says about one axis.

    ``growth_per_s``: real part of the rightmost root other than the drift mode (1/s; > 0
    grows). ``frequency_hz``: its imaginary part over 2π (0 for a real root).
    ``verdict``: ``stable`` / ``unstable`` / ``marginal`` (|growth| ≤ :data:`MARGINAL_TOL`).
    ``drift_mode``: a root at s = 0 was set aside (no environment spring).
    ``roots``: the rightmost roots found (upper half-plane, rightmost first).
    """

    growth_per_s: float
    frequency_hz: float
    verdict: str
    drift_mode: bool
    roots: tuple[complex, ...]


def _chebyshev(n: int) -> tuple[Array, Array]:
    """Chebyshev extremal nodes x_j = cos(πj/n) on [-1, 1] and their differentiation matrix."""
    j = np.arange(n + 1)
    x = np.cos(np.pi * j / n)
    c = np.where((j == 0) | (j == n), 2.0, 1.0) * (-1.0) ** j
    dx = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (dx + np.eye(n + 1))
    D -= np.diag(D.sum(axis=1))
    return x, D


def _companion(p0: Array, p1: Array) -> tuple[Array, Array]:
    """``x' = A0 x(t) + A1 x(t - T)`` whose characteristic function is χ / p0[0]."""
    a = p0 / p0[0]
    b = np.concatenate([np.zeros(len(p0) - len(p1)), p1]) / p0[0]
    n = len(p0) - 1
    A0 = np.diag(np.ones(n - 1), 1)
    A0[-1, :] = -a[:0:-1]
    A1 = np.zeros((n, n))
    A1[-1, :] = -b[:0:-1]
    return A0, A1


def _spectral_roots(model: AxisModel, nodes: int | None = None) -> Array:
    """Approximate roots: eigenvalues of the collocated generator (all of them)."""
    p0, p1 = model.polynomials()
    A0, A1 = _companion(p0, p1)
    n = A0.shape[0]
    if model.T == 0.0:
        return np.asarray(np.linalg.eigvals(A0 + A1))
    _, D = _chebyshev(nodes or model.nodes())
    # node 0 is θ = 0, node N is θ = -T; d/dθ = (2/T) d/dx with θ = T (x - 1) / 2
    big = np.kron(D * (2.0 / model.T), np.eye(n))
    big[:n, :] = 0.0
    big[:n, :n] = A0
    big[:n, -n:] = A1
    # one BLAS thread: a 100-400 square eigenproblem gains nothing from threads, and with the
    # sweep's worker processes on every core, threaded BLAS runs it ~30x slower
    with threadpool_limits(limits=1, user_api="blas"):
        return np.asarray(np.linalg.eigvals(big))


def rightmost_roots(model: AxisModel, count: int = 6) -> tuple[list[complex], bool]:
    """The ``count`` rightmost roots of χ (Im ≥ 0, rightmost first) and the drift-mode flag."""
    candidates = sorted(_spectral_roots(model), key=lambda z: -z.real)
    chi = _Chi(model)
    roots: list[complex] = []
    drift = False
    for z in candidates:
        if z.imag < -1e-9:
            continue
        refined = chi.newton(complex(z))
        if refined is None:
            continue
        refined = complex(refined.real, abs(refined.imag))
        if model.K_e == 0.0 and abs(refined) < _ZERO_ROOT_TOL:
            drift = True
            continue
        if any(abs(refined - r) < 1e-7 * max(1.0, abs(r)) for r in roots):
            continue
        roots.append(refined)
        if len(roots) >= 2 * count:
            break
    roots.sort(key=lambda z: -z.real)
    return roots[:count], drift


def predict(model: AxisModel, count: int = 6) -> AxisPrediction:
    """Rightmost root, its growth rate and frequency, and the predicted verdict (``count``
    rightmost roots kept)."""
    roots, drift = rightmost_roots(model, count)
    if not roots:
        return AxisPrediction(-math.inf, 0.0, "stable", drift, ())
    lead = roots[0]
    growth = float(lead.real)
    if growth > MARGINAL_TOL:
        verdict = "unstable"
    elif growth < -MARGINAL_TOL:
        verdict = "stable"
    else:
        verdict = "marginal"
    return AxisPrediction(growth, abs(lead.imag) / (2 * math.pi), verdict, drift, tuple(roots))


def growth_rate(model: AxisModel) -> float:
    """Real part of the rightmost root other than the drift mode (1/s)."""
    return predict(model, count=2).growth_per_s


@functools.lru_cache(maxsize=256)
def critical_damping(model: AxisModel, d_max: float = 1e3) -> float:
    """Smallest equal local damping ``d_m = d_s = D`` (on top of none) making the axis stable.

    Scans D on a geometric grid, then refines the first unstable→stable change with Brent's
    method on the growth rate. 0 if the axis is stable without damping, NaN if no D up to
    ``d_max`` stabilises it.
    """

    def g(d: float) -> float:
        return growth_rate(replace(model, d_m=d, d_s=d))

    if g(0.0) < 0.0:
        return 0.0
    grid = np.concatenate([[0.0], np.geomspace(0.05, d_max, 22)])
    prev = 0.0
    for d in grid[1:]:
        if g(float(d)) < 0.0:
            return float(scipy.optimize.brentq(g, prev, float(d), xtol=1e-4))
        prev = float(d)
    return math.nan
