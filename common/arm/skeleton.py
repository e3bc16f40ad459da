"""Skeleton algorithm for human-robot collision avoidance (paper B, sections 2.1 and 6.2).

Human and robot are chains of capsules (segments with a radius). For each robot capsule the
closest human capsule is found with an analytic segment-segment closest-point computation;
a point inside the protective sphere of radius ``d_ref`` gets the repulsive reference velocity
``v = K (d_ref - d) n`` (``n`` from the human point to the robot point), zero outside, and the
per-point velocities are mapped to joint velocities by damped least squares so that they can be
added to whatever controller runs.

Frames and units: every point is in one common frame, the world frame (m); velocities are in
m/s in that frame, gains in 1/s, joint velocities in the joints' units per second (rad/s for
revolute joints). Jacobians map joint velocities to the world-frame linear velocity of a point.

Pure: numpy only. The segment code runs on Python floats because it is evaluated for every
robot-link x human-segment pair each control period (1 kHz), where numpy's per-call overhead
on 3-vectors costs more than the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zenoh_teleop.common.math.checks import in_range, is_finite_real, range_text

Array = NDArray[np.float64]

# A segment whose squared length (m^2) is at most this is a point. Zero: any positive length
# is usable (the divisions then overflow at worst to inf, which the clamps absorb), and a
# threshold would make the result depend on which end of a short segment comes first.
_DEGENERATE_SQ_M2 = 0.0
# sin^2 of the angle between two segments below which they are treated as parallel: the
# parallel branch is then off by at most |d1| sin(angle), i.e. 1e-14 m per m of segment;
# above it the cross-product form below is accurate (n has an error ~1e-16 |d1| |d2|).
_PARALLEL_SIN2 = 1e-28
# Closest points nearer than this (m) are coincident: the direction between them is undefined.
_COINCIDENT_M = 1e-9

D_REF_RANGE_M = (0.0, 5.0)  # (exclusive, inclusive)
GAIN_RANGE_PER_S = (0.0, 100.0)
DAMPING_RANGE_M = (0.0, 1.0)


class SkeletonError(ValueError):
    """A capsule, an avoidance parameter or an argument shape is invalid."""


def _vec3(name: str, value: ArrayLike) -> Array:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SkeletonError(f"{name}: expected 3 finite numbers, got {value!r}") from exc
    if arr.shape != (3,) or not all(math.isfinite(x) for x in arr.tolist()):
        raise SkeletonError(f"{name}: expected 3 finite numbers, got {value!r}")
    arr.setflags(write=False)
    return arr


# eq=False: the generated __eq__ would compare numpy arrays inside a tuple and raise.
# init=False: the hand-written __init__ takes any 3-sequence and stores a read-only copy.
@dataclass(frozen=True, slots=True, eq=False, init=False)
class Capsule:
    """A segment ``a``-``b`` (world frame, m) swept by a sphere of radius ``radius_m`` (m).

    ``a == b`` is a sphere. The endpoints are stored as read-only float64 arrays of shape (3,).
    """

    a: Array
    b: Array
    radius_m: float
    name: str
    _xyz: tuple[float, float, float, float, float, float] = field(
        init=False, repr=False, compare=False
    )

    def __init__(self, a: ArrayLike, b: ArrayLike, radius_m: float, name: str = "") -> None:
        pa = _vec3("a", a)
        pb = _vec3("b", b)
        r = radius_m
        if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r) or r < 0:
            raise SkeletonError(f"radius_m: {r!r} is not a finite number >= 0 m")
        if not isinstance(name, str):
            raise SkeletonError(f"name: {name!r} is not a str")
        ax, ay, az = pa.tolist()
        bx, by, bz = pb.tolist()
        object.__setattr__(self, "a", pa)
        object.__setattr__(self, "b", pb)
        object.__setattr__(self, "radius_m", float(r))
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "_xyz", (ax, ay, az, bx, by, bz))

    @classmethod
    def of_reading(cls, a: Array, b: Array, radius_m: float) -> Capsule:
        """A capsule of a model's or simulator's reading: finite float (3,) arrays (made
        read-only and kept, not copied) and a radius (m), without the checks (hot loops)."""
        obj = object.__new__(cls)
        a.setflags(write=False)
        b.setflags(write=False)
        ax, ay, az = a.tolist()
        bx, by, bz = b.tolist()
        for name, value in (("a", a), ("b", b), ("radius_m", float(radius_m)), ("name", "")):
            object.__setattr__(obj, name, value)
        object.__setattr__(obj, "_xyz", (ax, ay, az, bx, by, bz))
        return obj

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Capsule):
            return NotImplemented
        return (
            self._xyz == other._xyz and self.radius_m == other.radius_m and self.name == other.name
        )

    def __hash__(self) -> int:
        return hash((self._xyz, self.radius_m, self.name))


def capsule_chain(
    points: ArrayLike,
    radius_m: float | Sequence[float],
    names: Sequence[str] | None = None,
) -> tuple[Capsule, ...]:
    """Capsules between consecutive points of a polyline of N >= 2 points (N-1 capsules).

    ``radius_m`` is one radius for all or one per capsule (m); ``names`` one per capsule
    (default ``"seg0"``, ``"seg1"``, ...).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
        raise SkeletonError(f"points: expected shape (N >= 2, 3), got {pts.shape}")
    n = pts.shape[0] - 1
    radii = [float(radius_m)] * n if isinstance(radius_m, int | float) else list(radius_m)
    if len(radii) != n:
        raise SkeletonError(f"radius_m: {len(radii)} radii for {n} capsules")
    labels = [f"seg{i}" for i in range(n)] if names is None else list(names)
    if len(labels) != n:
        raise SkeletonError(f"names: {len(labels)} names for {n} capsules")
    return tuple(Capsule(pts[i], pts[i + 1], radii[i], labels[i]) for i in range(n))


def _clamp01(x: float) -> float:
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


def _closest(
    ax: float,
    ay: float,
    az: float,
    bx: float,
    by: float,
    bz: float,
    cx: float,
    cy: float,
    cz: float,
    dx: float,
    dy: float,
    dz: float,
) -> tuple[float, float, float, float, float, float, float]:
    """Closest points of segments a-b and c-d: (px, py, pz, qx, qy, qz, distance).

    Ericson, Real-Time Collision Detection (2005), 5.1.9: minimise |P(s) - Q(t)|^2 over the unit
    square. The unconstrained s is clamped, t is then optimal for that s and clamped, and s is
    re-optimised for a clamped t; for a convex quadratic on the square this reaches the minimum.
    For (near-)parallel segments s = 0 is the start instead: exact when parallel, since the
    distance is then constant along the valley of optimal t.
    """
    d1x, d1y, d1z = bx - ax, by - ay, bz - az
    d2x, d2y, d2z = dx - cx, dy - cy, dz - cz
    rx, ry, rz = ax - cx, ay - cy, az - cz
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    if a <= _DEGENERATE_SQ_M2:
        s = 0.0
        t = 0.0 if e <= _DEGENERATE_SQ_M2 else _clamp01(f / e)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= _DEGENERATE_SQ_M2:
            t = 0.0
            s = _clamp01(-c / a)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            # denom = a e - b^2 and its numerator written with cross products (Lagrange
            # identity): no cancellation of squared terms, so s stays accurate at small angles.
            nx, ny, nz = d1y * d2z - d1z * d2y, d1z * d2x - d1x * d2z, d1x * d2y - d1y * d2x
            denom = nx * nx + ny * ny + nz * nz
            if denom > _PARALLEL_SIN2 * a * e:
                mx, my, mz = d2y * rz - d2z * ry, d2z * rx - d2x * rz, d2x * ry - d2y * rx
                s = _clamp01((nx * mx + ny * my + nz * mz) / denom)
            else:
                s = 0.0
            tnom = b * s + f
            if tnom < 0.0:
                t = 0.0
                s = _clamp01(-c / a)
            elif tnom > e:
                t = 1.0
                s = _clamp01((b - c) / a)
            else:
                t = tnom / e
    px, py, pz = ax + d1x * s, ay + d1y * s, az + d1z * s
    qx, qy, qz = cx + d2x * t, cy + d2y * t, cz + d2z * t
    ex, ey, ez = px - qx, py - qy, pz - qz
    return px, py, pz, qx, qy, qz, math.sqrt(ex * ex + ey * ey + ez * ez)


def _floats3(v: ArrayLike) -> list[float]:
    out: list[float] = (
        v.tolist() if isinstance(v, np.ndarray) else np.asarray(v, dtype=np.float64).tolist()
    )
    if not isinstance(out, list) or len(out) != 3:
        raise SkeletonError(f"expected a 3-vector, got {v!r}")
    return out


def segment_closest_points(
    p0: ArrayLike, p1: ArrayLike, q0: ArrayLike, q1: ArrayLike
) -> tuple[Array, Array, float]:
    """Closest points of segments p0-p1 and q0-q1 and their distance (m).

    Returns ``(point_on_p, point_on_q, distance_m)``. Segments of zero length are points;
    for parallel segments (many closest pairs) one valid pair is returned. Inputs must be
    finite 3-vectors (not checked beyond their length, for speed).
    """
    r = _closest(*_floats3(p0), *_floats3(p1), *_floats3(q0), *_floats3(q1))
    return np.array(r[0:3]), np.array(r[3:6]), r[6]


# eq=False: the generated __eq__ would compare numpy arrays inside a tuple and raise.
@dataclass(frozen=True, slots=True, eq=False)
class Proximity:
    """Closest approach of robot capsule ``robot_index`` to human capsule ``human_index``.

    ``robot_point`` and ``human_point`` lie on the capsules' axes (world, m); ``distance_m`` is
    the surface distance (axis distance minus both radii; negative when they interpenetrate);
    ``direction`` is the unit vector from ``human_point`` to ``robot_point`` (see
    :func:`closest_proximities` for the fallback when those points coincide).
    """

    robot_index: int
    human_index: int
    robot_point: Array
    human_point: Array
    distance_m: float
    direction: Array


def _fallback_direction(robot: Capsule, human: Capsule, hx: float, hy: float, hz: float) -> Array:
    """Push direction when the two axes touch: away from the human axis, else world up."""
    ax, ay, az, bx, by, bz = human._xyz
    ux, uy, uz = bx - ax, by - ay, bz - az
    uu = ux * ux + uy * uy + uz * uz

    def perpendicular(vx: float, vy: float, vz: float) -> tuple[float, float, float, float]:
        k = (vx * ux + vy * uy + vz * uz) / uu if uu > _DEGENERATE_SQ_M2 else 0.0
        px, py, pz = vx - k * ux, vy - k * uy, vz - k * uz
        return px, py, pz, math.sqrt(px * px + py * py + pz * pz)

    ra = robot._xyz
    px, py, pz, n = perpendicular(
        0.5 * (ra[0] + ra[3]) - hx, 0.5 * (ra[1] + ra[4]) - hy, 0.5 * (ra[2] + ra[5]) - hz
    )
    if n <= _COINCIDENT_M:
        px, py, pz, n = perpendicular(0.0, 0.0, 1.0)
        # Within ~6 deg of vertical, up is too close to the axis: then x is nearly perpendicular.
        if n <= 0.1:
            px, py, pz, n = perpendicular(1.0, 0.0, 0.0)
    return np.array([px / n, py / n, pz / n])


def closest_proximities(robot: Sequence[Capsule], human: Sequence[Capsule]) -> list[Proximity]:
    """For each robot capsule, its closest human capsule (by surface distance), in robot order.

    Returns one :class:`Proximity` per robot capsule, or ``[]`` when there is no human capsule.
    Ties go to the lower human index. When the closest axis points coincide (axes cross or
    touch, a deep penetration), ``direction`` falls back to the component, perpendicular to
    the human axis, of the vector from the human point to the robot capsule's centre; if that
    is zero too, to world up (+z) made perpendicular to the human axis (world +x if the human
    axis is nearly vertical). This keeps the push defined and away from the human axis.
    """
    if not human:
        return []
    hs = [(h._xyz, h.radius_m) for h in human]
    out: list[Proximity] = []
    for i, rc in enumerate(robot):
        ax, ay, az, bx, by, bz = rc._xyz
        best = math.inf
        best_j = 0
        best_r: tuple[float, float, float, float, float, float, float] | None = None
        for j, (h, hr) in enumerate(hs):
            r = _closest(ax, ay, az, bx, by, bz, *h)
            surface = r[6] - hr
            if surface < best:
                best, best_j, best_r = surface, j, r
        assert best_r is not None  # human is non-empty and distances are finite
        px, py, pz, qx, qy, qz, dist = best_r
        if dist > _COINCIDENT_M:
            direction = np.array([(px - qx) / dist, (py - qy) / dist, (pz - qz) / dist])
        else:
            direction = _fallback_direction(rc, human[best_j], qx, qy, qz)
        out.append(
            Proximity(
                robot_index=i,
                human_index=best_j,
                robot_point=np.array([px, py, pz]),
                human_point=np.array([qx, qy, qz]),
                distance_m=best - rc.radius_m,
                direction=direction,
            )
        )
    return out


def _check_range(
    name: str, value: float, lo: float, hi: float, unit: str, lo_open: bool = False
) -> None:
    if not (is_finite_real(value) and in_range(value, lo, hi, lo_open)):
        raise SkeletonError(f"{name}: {value!r} is outside {range_text(lo, hi, lo_open)} {unit}")


@dataclass(frozen=True)
class AvoidanceSpec:
    """Parameters of the repulsion (scenario-file values).

    ``d_ref_m``: radius of the protective sphere (surface distance at which repulsion starts),
    in (0, 5] m. ``gain_per_s``: the elastic constant K, in [0, 100] 1/s (paper B uses 0.5).
    ``damping_m``: damping λ of the least squares that maps point velocities to joint
    velocities, in [0, 1] m (λ^2 is added to J J^T, whose unit is m^2 for revolute joints).
    """

    d_ref_m: float
    gain_per_s: float = 0.5
    damping_m: float = 0.05

    def __post_init__(self) -> None:
        _check_range("d_ref_m", self.d_ref_m, *D_REF_RANGE_M, "m", lo_open=True)
        _check_range("gain_per_s", self.gain_per_s, *GAIN_RANGE_PER_S, "1/s")
        _check_range("damping_m", self.damping_m, *DAMPING_RANGE_M, "m")


def repulsive_velocity(proximity: Proximity, d_ref_m: float, gain_per_s: float) -> Array:
    """Repulsive reference velocity of the robot point (world frame, m/s), shape (3,).

    ``v = K (d_ref - d) direction`` for ``d < d_ref``, else zero: continuous at ``d_ref``
    where it is zero. Penetration (``d <= 0``) keeps the same linear law, so the push grows
    with the depth, ``K (d_ref - d) > K d_ref``; it is not saturated here (the caller's speed
    limit applies). When the closest points coincide, ``direction`` is the documented fallback
    of :func:`closest_proximities`, so the velocity is always defined and finite.
    """
    if not (math.isfinite(d_ref_m) and d_ref_m > 0.0):
        raise SkeletonError(f"d_ref_m: {d_ref_m!r} is not a finite number > 0 m")
    if not (math.isfinite(gain_per_s) and gain_per_s >= 0.0):
        raise SkeletonError(f"gain_per_s: {gain_per_s!r} is not a finite number >= 0 1/s")
    gap = d_ref_m - proximity.distance_m
    if not gap > 0.0:
        return np.zeros(3)
    return (gain_per_s * gap) * proximity.direction


def joint_velocity_for_repulsion(
    jacobians_at_points: Sequence[ArrayLike],
    velocities: Sequence[ArrayLike],
    damping: float,
    *,
    n_joints: int | None = None,
) -> Array:
    """Joint velocity realising the repulsive point velocities, shape (n,).

    Summed per-point damped least squares: ``q̇ = Σ_i J_iᵀ (J_i J_iᵀ + λ² I)⁻¹ v_i`` over the
    points with ``v_i != 0`` (``J_i``: (3, n) Jacobian of point i, world frame; ``λ = damping``
    in m; ``λ = 0`` uses the minimum-norm pseudo-inverse). Each term is the inverse kinematics
    of one link point, as in paper B; it is linear in ``v_i`` and vanishes with it, so the sum
    is zero when no point is active and continuous when points enter or leave the protective
    sphere. A stacked least squares over the active points only would jump when a row
    appears; stacking all points (inactive ones with v = 0) would make the inactive points
    resist the push. The cost: with several active points the terms are superposed, not
    jointly solved, so each point velocity is realised exactly only when one point is active
    (full row rank J_i, damping -> 0). ``n_joints`` is needed only when the sequences are empty.
    """
    if len(jacobians_at_points) != len(velocities):
        raise SkeletonError(
            f"velocities: {len(velocities)} velocities for {len(jacobians_at_points)} Jacobians"
        )
    if not (math.isfinite(damping) and damping >= 0.0):
        raise SkeletonError(f"damping: {damping!r} is not a finite number >= 0 m")
    if jacobians_at_points:
        shape = np.shape(jacobians_at_points[0])
        if len(shape) != 2:
            raise SkeletonError(f"jacobians_at_points[0]: shape {shape}, expected (3, n)")
        n = int(shape[1])
    elif n_joints is not None:
        n = n_joints
    else:
        raise SkeletonError("n_joints: required when there are no Jacobians")
    active_j: list[Array] = []
    active_v: list[Array] = []
    for k, (jac, vel) in enumerate(zip(jacobians_at_points, velocities, strict=True)):
        v = np.asarray(vel, dtype=np.float64)
        J = np.asarray(jac, dtype=np.float64)
        if v.shape != (3,) or J.shape != (3, n):
            raise SkeletonError(
                f"jacobians_at_points[{k}]/velocities[{k}]: shapes {J.shape}/{v.shape}, "
                f"expected (3, {n})/(3,)"
            )
        if v.any():
            active_j.append(J)
            active_v.append(v)
    if not active_j:
        return np.zeros(n)
    Js = np.stack(active_j)  # (k, 3, n): one batched solve instead of k small ones
    V = np.stack(active_v)  # (k, 3)
    if damping > 0.0:
        A = Js @ Js.transpose(0, 2, 1) + (damping * damping) * np.eye(3)
        y = np.linalg.solve(A, V[..., None])[..., 0]
        return np.einsum("kjn,kj->n", Js, y)
    return np.einsum("knj,kj->n", np.linalg.pinv(Js), V)
