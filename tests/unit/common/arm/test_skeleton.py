"""Tests for common.arm.skeleton: segment distances, proximities, repulsion, DLS, paper B's case.

Segment distances are checked against two independent references, the better of which counts:
a dense grid over the two segment parameters (s, t) in [0, 1]^2 refined by scipy's bounded
L-BFGS-B from the best grid point, and the closed form of the squared distance, a convex
quadratic in (s, t), whose minimum over the square is its unconstrained minimum if that lies
inside, else the best of the four edges' clamped 1-D minima (the optimizer stalls in the narrow
valley of nearly parallel crossing segments, micrometres above the minimum). Coordinates in m
within +-2 m; tolerances absolute, in m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.optimize import minimize

from zenoh_teleop.common.arm.skeleton import (
    AvoidanceSpec,
    Capsule,
    Proximity,
    SkeletonError,
    capsule_chain,
    closest_proximities,
    joint_velocity_for_repulsion,
    repulsive_velocity,
    segment_closest_points,
)

Array = NDArray[np.float64]

DIST_TOL_M = 1e-8  # analytic vs numerical optimum (the optimizer lags by up to ~1e-9 m)
ON_SEGMENT_TOL_M = 1e-9

coord = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
points = st.tuples(coord, coord, coord).map(lambda p: np.array(p, dtype=float))
scales = st.floats(-3.0, 3.0, allow_nan=False).filter(lambda x: abs(x) > 1e-3)


@st.composite
def segment_pairs(draw: st.DrawFn) -> tuple[Array, Array, Array, Array]:
    """Generic, parallel, collinear, near-parallel, degenerate (point) and touching pairs."""
    kind = draw(
        st.sampled_from(
            [
                "generic",
                "parallel",
                "collinear",
                "near_parallel",
                "p_point",
                "q_point",
                "both_points",
                "shared_endpoint",
            ]
        )
    )
    p0, p1, q0, q1 = draw(points), draw(points), draw(points), draw(points)
    if kind == "parallel":
        q1 = q0 + draw(scales) * (p1 - p0)
    elif kind == "collinear":
        d = p1 - p0
        q0 = p0 + draw(scales) * d
        q1 = p0 + draw(scales) * d
    elif kind == "near_parallel":
        eps = draw(st.floats(1e-15, 1e-4))
        q1 = q0 + draw(scales) * (p1 - p0) + eps * draw(points)
    elif kind == "p_point":
        p1 = p0.copy()
    elif kind == "q_point":
        q1 = q0.copy()
    elif kind == "both_points":
        p1, q1 = p0.copy(), q0.copy()
    elif kind == "shared_endpoint":
        q0 = p1.copy()
    return p0, p1, q0, q1


def brute_force_distance(p0: Array, p1: Array, q0: Array, q1: Array) -> float:
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0

    def sq(x: Array) -> tuple[float, Array]:
        e = r + x[0] * d1 - x[1] * d2
        return float(e @ e), np.array([2.0 * e @ d1, -2.0 * e @ d2])

    grid = np.linspace(0.0, 1.0, 81)
    S, T = np.meshgrid(grid, grid, indexing="ij")
    diff = r[None, None, :] + S[..., None] * d1 - T[..., None] * d2
    sq_grid = np.einsum("ijk,ijk->ij", diff, diff)
    i, j = np.unravel_index(np.argmin(sq_grid), sq_grid.shape)
    res = minimize(
        sq,
        x0=np.array([grid[i], grid[j]]),
        jac=True,
        method="L-BFGS-B",
        bounds=[(0.0, 1.0), (0.0, 1.0)],
        options={"ftol": 1e-16, "gtol": 1e-13, "maxiter": 500},
    )
    numerical = min(float(sq_grid[i, j]), float(res.fun))
    return math.sqrt(max(0.0, min(numerical, _box_minimum(r, d1, d2))))


def _box_minimum(r: Array, d1: Array, d2: Array) -> float:
    """min over (s, t) in [0, 1]^2 of |r + s d1 - t d2|^2, in closed form."""

    def sq(s: float, t: float) -> float:
        e = r + s * d1 - t * d2
        return float(e @ e)

    def clamp(num: float, den: float) -> float:
        return min(1.0, max(0.0, num / den)) if den > 0.0 else 0.0

    a, b, c = float(d1 @ d1), float(d1 @ d2), float(d2 @ d2)
    e1, e2 = float(r @ d1), float(r @ d2)
    candidates = [
        sq(0.0, clamp(e2, c)),  # s = 0
        sq(1.0, clamp(e2 + b, c)),  # s = 1
        sq(clamp(-e1, a), 0.0),  # t = 0
        sq(clamp(b - e1, a), 1.0),  # t = 1
    ]
    det = a * c - b * b
    if det > 1e-300:  # the unconstrained minimum: a s - b t = -e1, b s - c t = -e2
        s, t = (b * e2 - c * e1) / det, (a * e2 - b * e1) / det
        if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
            candidates.append(sq(s, t))
    return min(candidates)


def on_segment_residual(x: Array, a: Array, b: Array) -> float:
    d = b - a
    dd = float(d @ d)
    s = 0.0 if dd == 0.0 else min(1.0, max(0.0, float((x - a) @ d) / dd))
    return float(np.linalg.norm(a + s * d - x))


# --- segment_closest_points -------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(segment_pairs())
def test_segment_distance_matches_brute_force(pair: tuple[Array, Array, Array, Array]) -> None:
    _, _, d = segment_closest_points(*pair)
    ref = brute_force_distance(*pair)
    assert d <= ref + 1e-12  # never worse than the references' optimum
    assert abs(d - ref) <= DIST_TOL_M


@settings(max_examples=300, deadline=None)
@given(segment_pairs())
def test_segment_distance_is_symmetric(pair: tuple[Array, Array, Array, Array]) -> None:
    p0, p1, q0, q1 = pair
    _, _, d_pq = segment_closest_points(p0, p1, q0, q1)
    _, _, d_qp = segment_closest_points(q0, q1, p0, p1)
    _, _, d_rev = segment_closest_points(p1, p0, q1, q0)
    assert d_pq == pytest.approx(d_qp, abs=1e-12)
    assert d_pq == pytest.approx(d_rev, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(segment_pairs())
def test_closest_points_lie_on_segments(pair: tuple[Array, Array, Array, Array]) -> None:
    p0, p1, q0, q1 = pair
    cp, cq, d = segment_closest_points(p0, p1, q0, q1)
    assert cp.shape == (3,) and cq.shape == (3,)
    assert on_segment_residual(cp, p0, p1) <= ON_SEGMENT_TOL_M
    assert on_segment_residual(cq, q0, q1) <= ON_SEGMENT_TOL_M
    assert float(np.linalg.norm(cp - cq)) == pytest.approx(d, abs=1e-12)


@pytest.mark.parametrize(
    ("p0", "p1", "q0", "q1", "expected_m"),
    [
        ((0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0), 1.0),  # parallel, overlapping
        ((0, 0, 0), (1, 0, 0), (3, 0, 0), (5, 0, 0), 2.0),  # collinear, disjoint
        ((0, 0, 0), (1, 0, 0), (0.5, 0, 0), (2, 0, 0), 0.0),  # collinear, overlapping
        ((0, 0, 0), (1, 0, 0), (0.5, -1, 0), (0.5, 1, 0), 0.0),  # crossing
        ((0, 0, 0), (1, 0, 0), (0.5, -1, 2), (0.5, 1, 2), 2.0),  # skew, perpendicular
        ((0, 0, 0), (0, 0, 0), (3, 4, 0), (3, 4, 0), 5.0),  # two points
        ((0, 0, 0), (0, 0, 0), (-1, 2, 0), (1, 2, 0), 2.0),  # point and segment
        ((0, 0, 0), (1, 0, 0), (2, 1, 0), (3, 1, 0), math.sqrt(2.0)),  # parallel, end to end
        ((0, 1, 0), (0, 0, 0), (0, 0, 0), (0, 1, 1.2e-7), 0.0),  # touching, 1e-7 rad apart
        ((0, 0, 0), (0, 1, 0), (0, 3, 5e-5), (0, 0, 0), 0.0),  # touching, 2e-5 rad apart
        ((0, 0, 0), (1, 0, 0), (0, 1e-9, 0), (1, 1e-9, 1e-12), 1e-9),  # near parallel, close
        ((0, 0, 0), (1, 0, 0), (0, 1e-9, 0), (1, 0, 1e-12), 1e-12),  # crossing at a tiny angle
    ],
)
def test_segment_distance_known_cases(
    p0: tuple[float, ...],
    p1: tuple[float, ...],
    q0: tuple[float, ...],
    q1: tuple[float, ...],
    expected_m: float,
) -> None:
    _, _, d = segment_closest_points(np.array(p0), np.array(p1), np.array(q0), np.array(q1))
    assert d == pytest.approx(expected_m, abs=1e-12)


def test_segment_closest_points_accepts_sequences_and_rejects_wrong_length() -> None:
    cp, cq, d = segment_closest_points([0, 0, 0], [2, 0, 0], (1, 1, 1), (1, 1, 3))
    np.testing.assert_allclose(cp, [1, 0, 0])
    np.testing.assert_allclose(cq, [1, 1, 1])
    assert d == pytest.approx(math.sqrt(2.0))
    with pytest.raises(SkeletonError):
        segment_closest_points([0, 0], [1, 0, 0], [0, 0, 0], [1, 0, 0])


# --- Capsule, capsule_chain ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"a": [0, 0], "b": [0, 0, 1], "radius_m": 0.1}, "a"),
        ({"a": [0, 0, 0], "b": [0, math.nan, 1], "radius_m": 0.1}, "b"),
        ({"a": [0, 0, 0], "b": [0, 0, math.inf], "radius_m": 0.1}, "b"),
        ({"a": [0, 0, 0], "b": [0, 0, 1], "radius_m": -0.1}, "radius_m"),
        ({"a": [0, 0, 0], "b": [0, 0, 1], "radius_m": math.nan}, "radius_m"),
        ({"a": [0, 0, 0], "b": [0, 0, 1], "radius_m": True}, "radius_m"),
        ({"a": "abc", "b": [0, 0, 1], "radius_m": 0.1}, "a"),
        ({"a": [0, 0, 0], "b": [0, 0, 1], "radius_m": 0.1, "name": 3}, "name"),
    ],
)
def test_capsule_rejects_invalid_fields(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(SkeletonError, match=f"^{field}:"):
        Capsule(**kwargs)  # type: ignore[arg-type]


def test_capsule_is_read_only_and_compares_by_value() -> None:
    src = np.array([1.0, 2.0, 3.0])
    c = Capsule(src, [4, 5, 6], 0.1, "forearm")
    src[0] = 99.0  # the capsule holds a copy
    assert c.a[0] == 1.0
    with pytest.raises(ValueError):
        c.a[0] = 5.0
    same = Capsule([1, 2, 3], [4, 5, 6], 0.1, "forearm")
    assert c == same and hash(c) == hash(same)
    assert c != Capsule([1, 2, 3], [4, 5, 6], 0.2, "forearm")


def test_capsule_chain_builds_consecutive_segments() -> None:
    pts = [[0, 0, 0], [0, 0, 1], [0, 1, 1], [1, 1, 1]]
    chain = capsule_chain(pts, [0.1, 0.08, 0.05], ["base", "upper", "fore"])
    assert [c.name for c in chain] == ["base", "upper", "fore"]
    assert [c.radius_m for c in chain] == [0.1, 0.08, 0.05]
    for k, c in enumerate(chain):
        np.testing.assert_array_equal(c.a, pts[k])
        np.testing.assert_array_equal(c.b, pts[k + 1])
    assert [c.name for c in capsule_chain(pts, 0.1)] == ["seg0", "seg1", "seg2"]
    with pytest.raises(SkeletonError, match=r"^points:"):
        capsule_chain([[0, 0, 0]], 0.1)
    with pytest.raises(SkeletonError, match=r"^radius_m:"):
        capsule_chain(pts, [0.1, 0.1])
    with pytest.raises(SkeletonError, match=r"^names:"):
        capsule_chain(pts, 0.1, ["a"])


# --- closest_proximities ------------------------------------------------------------------------

capsules = st.builds(Capsule, points, points, st.floats(0.0, 0.2, allow_nan=False), st.just("c"))


@settings(max_examples=200, deadline=None)
@given(st.lists(capsules, min_size=1, max_size=7), st.lists(capsules, min_size=1, max_size=3))
def test_closest_proximities_picks_nearest_human_capsule(
    robot: list[Capsule], human: list[Capsule]
) -> None:
    proxs = closest_proximities(robot, human)
    assert [p.robot_index for p in proxs] == list(range(len(robot)))
    for p in proxs:
        rc = robot[p.robot_index]
        surface = [
            segment_closest_points(rc.a, rc.b, h.a, h.b)[2] - rc.radius_m - h.radius_m
            for h in human
        ]
        assert p.distance_m == pytest.approx(min(surface), abs=1e-12)
        assert surface[p.human_index] == pytest.approx(min(surface), abs=1e-12)
        hc = human[p.human_index]
        assert on_segment_residual(p.robot_point, rc.a, rc.b) <= ON_SEGMENT_TOL_M
        assert on_segment_residual(p.human_point, hc.a, hc.b) <= ON_SEGMENT_TOL_M
        assert float(np.linalg.norm(p.direction)) == pytest.approx(1.0, abs=1e-12)
        axis_distance = p.distance_m + rc.radius_m + hc.radius_m
        if axis_distance > 1e-6:
            np.testing.assert_allclose(
                p.robot_point - p.human_point, axis_distance * p.direction, atol=1e-12
            )


def test_closest_proximities_empty_human_gives_no_proximity() -> None:
    assert closest_proximities([Capsule([0, 0, 0], [1, 0, 0], 0.1)], []) == []


def test_direction_fallback_for_crossing_axes_points_away_from_human_axis() -> None:
    human = [Capsule([-1, 1, 0.5], [1, 1, 0.5], 0.05, "arm")]  # along x
    # Robot link crosses the arm axis at (0, 1, 0.5) with its centre at (0, 1.2, 0.5).
    robot = [Capsule([0, 0.9, 0.5], [0, 1.5, 0.5], 0.03, "link")]
    (p,) = closest_proximities(robot, human)
    assert p.distance_m == pytest.approx(-0.08)
    np.testing.assert_allclose(p.direction, [0, 1, 0], atol=1e-12)


def test_direction_fallback_when_robot_centre_is_on_the_human_axis_is_world_up() -> None:
    human = [Capsule([-1, 1, 0.5], [1, 1, 0.5], 0.05)]
    robot = [Capsule([0.2, 1, 0.5], [0.2, 1, 0.5], 0.03)]  # a sphere on the axis
    (p,) = closest_proximities(robot, human)
    np.testing.assert_allclose(p.direction, [0, 0, 1], atol=1e-12)
    v = repulsive_velocity(p, d_ref_m=0.2, gain_per_s=0.5)
    np.testing.assert_allclose(v, [0, 0, 0.5 * (0.2 + 0.08)], atol=1e-12)


def test_direction_fallback_for_vertical_human_axis_is_horizontal() -> None:
    human = [Capsule([0, 0, 0], [0, 0, 1], 0.1, "torso")]
    robot = [Capsule([0, 0, 0.5], [0, 0, 0.5], 0.03)]
    (p,) = closest_proximities(robot, human)
    assert float(np.linalg.norm(p.direction)) == pytest.approx(1.0)
    assert abs(float(p.direction[2])) < 1e-12  # perpendicular to the torso axis


# --- repulsive_velocity -------------------------------------------------------------------------


def _proximity(distance_m: float, direction: tuple[float, float, float] = (0, 1, 0)) -> Proximity:
    return Proximity(0, 0, np.zeros(3), np.zeros(3), distance_m, np.array(direction, float))


@given(st.floats(0.01, 5.0), st.floats(0.0, 100.0), st.floats(0.0, 10.0))
def test_repulsion_is_zero_at_and_beyond_d_ref(d_ref: float, gain: float, extra: float) -> None:
    v = repulsive_velocity(_proximity(d_ref + extra), d_ref, gain)
    np.testing.assert_array_equal(v, np.zeros(3))


@given(st.floats(0.01, 5.0), st.floats(0.0, 100.0), st.floats(-1.0, 1.0))
def test_repulsion_follows_linear_law_inside_and_in_penetration(
    d_ref: float, gain: float, frac: float
) -> None:
    d = d_ref * frac  # frac < 0 is penetration
    direction = np.array([0.6, 0.0, 0.8])
    v = repulsive_velocity(_proximity(d, (0.6, 0.0, 0.8)), d_ref, gain)
    np.testing.assert_allclose(v, gain * (d_ref - d) * direction, atol=1e-12)


@pytest.mark.parametrize("d_ref", [0.05, 0.3, 5.0])
def test_repulsion_is_continuous_at_d_ref(d_ref: float) -> None:
    gain = 100.0  # the largest allowed gain: the steepest slope
    for eps in (1e-3, 1e-6, 1e-9, 1e-12):
        speed = float(np.linalg.norm(repulsive_velocity(_proximity(d_ref - eps), d_ref, gain)))
        assert speed == pytest.approx(gain * eps, rel=1e-3)
    assert not repulsive_velocity(_proximity(d_ref), d_ref, gain).any()


def test_repulsion_rejects_invalid_parameters() -> None:
    with pytest.raises(SkeletonError, match=r"^d_ref_m:"):
        repulsive_velocity(_proximity(0.1), 0.0, 0.5)
    with pytest.raises(SkeletonError, match=r"^gain_per_s:"):
        repulsive_velocity(_proximity(0.1), 0.3, -1.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"d_ref_m": 0.0}, "d_ref_m"),
        ({"d_ref_m": 5.01}, "d_ref_m"),
        ({"d_ref_m": math.nan}, "d_ref_m"),
        ({"d_ref_m": 0.3, "gain_per_s": -0.1}, "gain_per_s"),
        ({"d_ref_m": 0.3, "gain_per_s": 101.0}, "gain_per_s"),
        ({"d_ref_m": 0.3, "damping_m": -1e-3}, "damping_m"),
        ({"d_ref_m": 0.3, "damping_m": math.inf}, "damping_m"),
        ({"d_ref_m": "0.3"}, "d_ref_m"),
    ],
)
def test_avoidance_spec_rejects_out_of_range(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(SkeletonError, match=f"^{field}: .* is outside"):
        AvoidanceSpec(**kwargs)  # type: ignore[arg-type]


def test_avoidance_spec_defaults_follow_paper() -> None:
    spec = AvoidanceSpec(d_ref_m=0.3)
    assert spec.gain_per_s == 0.5 and spec.damping_m >= 0.0
    assert AvoidanceSpec(d_ref_m=5.0, gain_per_s=100.0, damping_m=0.0).d_ref_m == 5.0


# --- joint_velocity_for_repulsion ---------------------------------------------------------------

jac_seeds = st.integers(0, 2**32 - 1)


def _jacobian(seed: int, n: int) -> Array:
    return np.random.default_rng(seed).normal(scale=0.5, size=(3, n))


@settings(max_examples=200, deadline=None)
@given(jac_seeds, st.integers(3, 7), st.tuples(coord, coord, coord))
def test_dls_reproduces_point_velocity_with_full_row_rank(
    seed: int, n: int, vel: tuple[float, float, float]
) -> None:
    J = _jacobian(seed, n)
    # DLS differs from the pseudo-inverse by about (λ/σ_min)² relative: with λ = 1e-6 and a
    # condition number below 100 (σ_min >= 0.01 σ_max) that is below 1e-7
    assume(np.linalg.cond(J) < 100.0)
    v = np.array(vel)
    for damping in (1e-6, 0.0):
        qdot = joint_velocity_for_repulsion([J], [v], damping)
        assert qdot.shape == (n,)
        reference = np.linalg.pinv(J) @ v  # the minimum-norm solution
        scale = max(1.0, float(np.linalg.norm(reference)))
        assert float(np.linalg.norm(J @ qdot - v)) <= 1e-6 * max(1.0, float(np.linalg.norm(v)))
        assert float(np.linalg.norm(qdot - reference)) <= 1e-6 * scale


def test_dls_damping_bounds_joint_speed_near_singularity() -> None:
    J = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-6]])  # nearly singular in z
    qdot = joint_velocity_for_repulsion([J], [np.array([0.0, 0.0, 0.1])], damping=0.05)
    assert float(np.linalg.norm(qdot)) < 0.1 / (2 * 0.05)  # DLS bound |v| / (2 λ)


def test_dls_is_zero_without_active_velocity_and_continuous_when_a_point_activates() -> None:
    J1, J2 = _jacobian(1, 7), _jacobian(2, 7)
    zero = joint_velocity_for_repulsion([J1, J2], [np.zeros(3), np.zeros(3)], 0.05)
    np.testing.assert_array_equal(zero, np.zeros(7))
    np.testing.assert_array_equal(
        joint_velocity_for_repulsion([], [], 0.05, n_joints=7), np.zeros(7)
    )
    v1, v2 = np.array([0.1, 0.0, -0.05]), np.array([0.0, 0.2, 0.0])
    only_1 = joint_velocity_for_repulsion([J1, J2], [v1, np.zeros(3)], 0.05)
    for eps in (1e-3, 1e-6, 1e-9):
        both = joint_velocity_for_repulsion([J1, J2], [v1, eps * v2], 0.05)
        assert float(np.linalg.norm(both - only_1)) <= 10 * eps
    # The summed form is the superposition of the per-point solutions.
    both = joint_velocity_for_repulsion([J1, J2], [v1, v2], 0.05)
    only_2 = joint_velocity_for_repulsion([J1, J2], [np.zeros(3), v2], 0.05)
    np.testing.assert_allclose(both, only_1 + only_2, atol=1e-12)


def test_dls_rejects_mismatched_arguments() -> None:
    J = _jacobian(3, 6)
    with pytest.raises(SkeletonError, match=r"^velocities:"):
        joint_velocity_for_repulsion([J, J], [np.zeros(3)], 0.05)
    with pytest.raises(SkeletonError, match=r"^jacobians_at_points\[1\]"):
        joint_velocity_for_repulsion([J, _jacobian(3, 5)], [np.ones(3), np.ones(3)], 0.05)
    with pytest.raises(SkeletonError, match=r"^damping:"):
        joint_velocity_for_repulsion([J], [np.ones(3)], -0.1)
    with pytest.raises(SkeletonError, match=r"^n_joints:"):
        joint_velocity_for_repulsion([], [], 0.05)


# --- paper B, section 6.2: a tool path deformed around an arm ----------------------------------

ARM = Capsule([-0.3, 1.0, 0.5], [0.3, 1.0, 0.5], 0.05, "forearm")  # parallel to x, y=1, z=0.5
TOOL_RADIUS_M = 0.03
D_REF_M = 0.25
DT_S = 0.01


def _fly(start: Array, v_planned: Array, gain: float, duration_s: float) -> tuple[Array, Array]:
    """Explicit Euler of p' = v_planned + repulsion; returns (positions, surface distances)."""
    p = np.array(start, dtype=float)
    path, dist = [], []
    for _ in range(round(duration_s / DT_S)):
        (prox,) = closest_proximities([Capsule(p, p, TOOL_RADIUS_M)], [ARM])
        path.append(p.copy())
        dist.append(prox.distance_m)
        p = p + DT_S * (v_planned + repulsive_velocity(prox, D_REF_M, gain))
    return np.array(path), np.array(dist)


@pytest.mark.parametrize(
    ("speed_m_s", "gain_per_s", "keeps_clear"),
    [(0.05, 0.5, True), (0.1, 0.5, True), (0.2, 0.5, False), (0.2, 2.0, True)],
)
def test_paper_case_head_on_stalls_at_equilibrium_distance(
    speed_m_s: float, gain_per_s: float, keeps_clear: bool
) -> None:
    """A point tool (radius 0.03 m) flies along +y through the arm axis at (0, 1, 0.5).

    Head-on, the repulsion is anti-parallel to the planned velocity, so the tool stops where
    they balance: v_planned = K (d_ref - d), i.e. d_eq = d_ref - v_planned / K. Keeping a
    clearance d_min therefore needs v_planned <= K (d_ref - d_min). With paper B's K = 0.5 1/s
    and d_ref = 0.25 m: 0.05 m/s stops at 0.15 m, 0.1 m/s at 0.05 m, but 0.2 m/s would need
    d_eq = -0.15 m, which does not exist: the tool goes straight through the arm. K = 2 1/s
    brings 0.2 m/s back to 0.15 m.
    """
    duration = 1.0 / speed_m_s + 12.0 / gain_per_s  # reach the sphere, then settle (6 tau)
    v_planned = np.array([0.0, speed_m_s, 0.0])
    _, planned = _fly(np.array([0.0, 0.0, 0.5]), v_planned, 0.0, duration)
    assert planned.min() < 0.0  # without avoidance the planned path hits the arm
    path, dist = _fly(np.array([0.0, 0.0, 0.5]), v_planned, gain_per_s, duration)
    d_eq = D_REF_M - speed_m_s / gain_per_s
    if keeps_clear:
        assert dist.min() >= d_eq - 1e-3
        assert dist[-1] == pytest.approx(d_eq, abs=1e-3)
        assert path[-1][1] < ARM.a[1]  # stopped in front of the arm
    else:
        assert dist.min() < 0.0
        assert path[-1][1] > ARM.a[1]  # passed through it


def test_paper_case_offset_path_is_deformed_around_the_arm() -> None:
    """The planned path along +y at z = 0.54 m passes 0.04 m from the arm axis (a collision:
    radii sum 0.08 m). With K = 0.5 1/s, d_ref = 0.25 m and 0.05 m/s, the repulsion lifts the
    tool over the arm: it keeps at least d_ref - v/K = 0.15 m and gets past (y > 1.5 m)."""
    speed, gain = 0.05, 0.5
    start = np.array([0.0, 0.0, 0.54])
    v_planned = np.array([0.0, speed, 0.0])
    _, planned = _fly(start, v_planned, 0.0, 40.0)
    assert planned.min() < 0.0
    path, dist = _fly(start, v_planned, gain, 60.0)
    assert dist.min() >= D_REF_M - speed / gain - 1e-3
    assert path[-1][1] > 1.5
    assert path[:, 2].max() > 0.5 + D_REF_M  # the path went over the arm
    np.testing.assert_allclose(path[:, 0], 0.0, atol=1e-12)  # no push along the arm
