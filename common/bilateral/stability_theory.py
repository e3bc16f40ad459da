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
by Newton's method on χ itself. Only the last companion row is delayed, so the generator's
eigenvalues are those of a matrix that carries one delayed scalar instead of the whole state,
plus those of the collocated derivative alone (:func:`_spectral_roots`). A root at ``s = 0``
exists whenever ``K_e = 0`` (the pair may sit anywhere: a common offset is an equilibrium);
it is a drift mode, not a growth, and is reported apart.

Why per channel and per axis is exact for the linearisation: about a rest point (ω = 0) the
attitude torques depend on attitude only, so the linearised system is block triangular
(attitude → position through ``ω × p``) and its spectrum is the union of the channels'.

Pure numpy/scipy. Discretisation of the control loop (500 Hz, zero-order hold, one period of
transport per direction) and the observer are not modelled: they add a few milliseconds to
the round trip.
"""

from __future__ import annotations

import cmath
import contextlib
import functools
import math
import threading
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np
import scipy.optimize
from threadpoolctl import ThreadpoolController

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
        c = np.array([self.K_v, self.K] if self.K_v else [self.K])  # no leading zero
        return np.convolve(pm, ps), -np.convolve(c, c)  # np.polymul without its poly1d

    def chi(self, s: complex) -> complex:
        """The characteristic function χ(s)."""
        return _Chi(*self.polynomials(), self.T).value(s)

    def nodes(self) -> int:
        """Collocation nodes: enough to resolve the root chains up to a few natural frequencies."""
        omega = math.sqrt((self.K + self.K_e) / min(self.m_m, self.m_s))
        return int(min(_MAX_NODES, max(_MIN_NODES, math.ceil(2.0 * self.T * omega) + 16)))


class _Chi:
    """χ and dχ/ds with the polynomials computed once (Python complex arithmetic: a numpy call
    on one number costs more than its arithmetic)."""

    def __init__(self, p0: Array, p1: Array, T: float) -> None:
        self.p0, self.p1 = tuple(p0.tolist()), tuple(p1.tolist())
        self.dp0, self.dp1 = tuple(np.polyder(p0).tolist()), tuple(np.polyder(p1).tolist())
        self.T = T

    def value(self, s: complex) -> complex:
        return complex(np.polyval(self.p0, s) + np.polyval(self.p1, s) * np.exp(-s * self.T))

    def newton(self, s: complex, steps: int = 40) -> complex | None:
        """A root near ``s`` by Newton's method, or None if it does not converge."""
        p0, p1, dp0, dp1, T = self.p0, self.p1, self.dp0, self.dp1, self.T
        for _ in range(steps):
            try:
                e = cmath.exp(-s * T)
            except (OverflowError, ValueError):  # numpy's exp: inf or nan, so no root here
                return None
            v1 = _horner(p1, s)
            f = _horner(p0, s) + v1 * e
            df = _horner(dp0, s) + (_horner(dp1, s) - T * v1) * e
            if df == 0 or not cmath.isfinite(f):
                return None
            step = f / df
            s -= step
            if abs(step) <= 1e-12 * max(1.0, abs(s)):
                return s
        return None


def _horner(coefficients: tuple[float, ...], s: complex) -> complex:
    """The polynomial (coefficients highest first) at ``s``."""
    y = 0j
    for c in coefficients:
        y = y * s + c
    return y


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


@functools.cache
def _chebyshev(n: int) -> tuple[Array, Array, Array]:
    """Chebyshev extremal nodes x_j = cos(πj/n) on [-1, 1], their differentiation matrix D
    and the eigenvalues of D without its first row and column (read-only)."""
    j = np.arange(n + 1)
    x = np.cos(np.pi * j / n)
    c = np.where((j == 0) | (j == n), 2.0, 1.0) * (-1.0) ** j
    dx = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (dx + np.eye(n + 1))
    D -= np.diag(D.sum(axis=1))
    with _one_blas_thread():
        chain = np.linalg.eigvals(D[1:, 1:])
    for a in (x, D, chain):
        a.setflags(write=False)
    return x, D, chain


@functools.cache
def _blas() -> ThreadpoolController:
    """The process's BLAS libraries, inspected once (numpy's is loaded by then)."""
    return ThreadpoolController()


_blas_state = threading.local()


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """BLAS on one thread inside; re-entrant: only the outermost entry (counted per thread)
    sets and restores the limit, which costs more than a small eigenproblem. The limit holds
    for the whole process while it is set."""
    # a small eigenproblem gains nothing from threads, and with the sweep's worker processes on
    # every core, threaded BLAS runs it ~30x slower
    depth = getattr(_blas_state, "depth", 0)
    limit = _blas().limit(limits=1, user_api="blas") if depth == 0 else contextlib.nullcontext()
    _blas_state.depth = depth + 1
    try:
        with limit:
            yield
    finally:
        _blas_state.depth = depth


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


def _spectral_roots(p0: Array, p1: Array, T: float, N: int) -> Array:
    """Approximate roots of ``χ = p0 + p1 e^{-sT}``: the eigenvalues of the generator
    collocated on N + 1 nodes (all of them).

    The generator acts on the state at the nodes θ_0 = 0 … θ_N = -T (n = 4 companion
    coordinates each): row block 0 is ``[A0, 0, …, 0, A1]``, block j ≥ 1 the derivative
    ``(2/T) D[j, :] ⊗ I``. Only the last row of A1 (``c``) is non-zero, so only ``y = c·x``
    along the nodes reaches the delayed term: the generator's spectrum is that of the
    (n + N)-square matrix on ``(x(0), y(θ_1), …, y(θ_N))`` together with the eigenvalues of
    ``(2/T) D[1:, 1:]`` (the n - 1 coordinates orthogonal to ``c`` at the nodes, which the
    delayed term does not see: n - 1 equal copies, returned once). In floating point they
    equal :func:`_full_generator_roots` to rounding, except the ill-conditioned ones near
    those of ``D[1:, 1:]`` (far left, beyond the resolved root chains), which neither computes
    reliably.
    """
    A0, A1 = _companion(p0, p1)
    n = A0.shape[0]
    if T == 0.0:
        return np.asarray(np.linalg.eigvals(A0 + A1))
    _, D, chain = _chebyshev(N)
    scale = 2.0 / T  # d/dθ = (2/T) d/dx with θ = T (x - 1) / 2
    reduced = np.zeros((n + N, n + N))
    reduced[:n, :n] = A0
    reduced[n - 1, -1] = 1.0  # the delayed term A1 x(-T) = e_n y(θ_N)
    reduced[n:, :n] = scale * np.outer(D[1:, 0], A1[-1, :])
    reduced[n:, n:] = scale * D[1:, 1:]
    return np.concatenate([np.linalg.eigvals(reduced), scale * chain])


def _full_generator_roots(p0: Array, p1: Array, T: float, N: int) -> Array:
    """The eigenvalues of the generator collocated on N + 1 nodes as one n (N + 1)-square
    matrix on the whole state at every node (T > 0)."""
    A0, A1 = _companion(p0, p1)
    n = A0.shape[0]
    _, D, _ = _chebyshev(N)
    big = np.kron(D * (2.0 / T), np.eye(n))
    big[:n, :] = 0.0
    big[:n, :n] = A0
    big[:n, -n:] = A1
    return np.asarray(np.linalg.eigvals(big))


def _refine(
    chi: _Chi, candidates: Array, count: int, drift_possible: bool
) -> tuple[list[complex], bool]:
    """Distinct roots refined from the candidates, rightmost candidates first, until
    ``2 count`` are found (unsorted), and whether the drift mode s = 0 was met."""
    roots: list[complex] = []
    drift = False
    for z in sorted(candidates, key=lambda z: -z.real):
        if z.imag < -1e-9:
            continue
        refined = chi.newton(complex(z))
        if refined is None:
            continue
        refined = complex(refined.real, abs(refined.imag))
        if drift_possible and abs(refined) < _ZERO_ROOT_TOL:
            drift = True
            continue
        if any(abs(refined - r) < 1e-7 * max(1.0, abs(r)) for r in roots):
            continue
        roots.append(refined)
        if len(roots) >= 2 * count:
            break
    return roots, drift


def rightmost_roots(model: AxisModel, count: int = 6) -> tuple[list[complex], bool]:
    """The ``count`` rightmost roots of χ (Im ≥ 0, rightmost first) and the drift-mode flag.

    Refined from the reduced generator's eigenvalues (:func:`_spectral_roots`); where they
    give fewer than ``count`` roots (round trips of a few ms, whose further root chains lie
    beyond what the nodes resolve) from the full generator's, whose rounding errors near the
    derivative's eigenvalues lead Newton's method to some of those far roots.

    The rightmost roots are reliable; of the far-left ones (decay rates of ~100 1/s and more)
    a search may miss one that another start finds, so the last of ``count`` can differ from
    the full generator's search (2 of 347 random models). The reports use the three rightmost.
    """
    p0, p1 = model.polynomials()
    chi = _Chi(p0, p1, model.T)
    N, drift_possible = model.nodes(), model.K_e == 0.0
    with _one_blas_thread():
        roots, drift = _refine(chi, _spectral_roots(p0, p1, model.T, N), count, drift_possible)
        if len(roots) < count and model.T > 0.0:
            full = _full_generator_roots(p0, p1, model.T, N)
            roots, drift = _refine(chi, full, count, drift_possible)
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

    with _one_blas_thread():  # once for the whole scan
        if g(0.0) < 0.0:
            return 0.0
        grid = np.concatenate([[0.0], np.geomspace(0.05, d_max, 22)])
        prev = 0.0
        for d in grid[1:]:
            if g(float(d)) < 0.0:
                return float(scipy.optimize.brentq(g, prev, float(d), xtol=1e-4))
            prev = float(d)
        return math.nan
