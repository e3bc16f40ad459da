"""Property tests for common.math.geometry: SO(3)/SE(3) exp/log, inverses, adjoints, hat/vee.

Rotation vectors are drawn as unit axis x angle with angles near 0 (1e-12..1e-6), near π
(π - 1e-9 .. π) and generic, so the Taylor and near-π branches are exercised as well as the
closed forms. Translations in m (|component| <= 2), angles in rad. Tolerances are absolute.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from zenoh_teleop.common.math.geometry import (
    adjoint,
    adjoint_apply,
    hat,
    hat6,
    inverse,
    make_pose,
    rotx,
    rotz,
    rows_apply,
    se3_exp,
    se3_log,
    sk_vee,
    sk_vee_of_relative,
    so3_exp,
    so3_exp_rows,
    so3_log,
    vee,
    vee6,
)

Array = NDArray[np.float64]

TOL = 1e-9
# Below this distance from π the sign of the rotation vector is carried only by sin(θ) ~ π - θ,
# which is then comparable to the rounding error of R's entries (~1e-16): w and -w are the
# same rotation to within 2(π - θ) rad, so only the rotation (not the vector) is well defined.
PI_AMBIGUITY = 1e-12

coords = st.floats(-1.0, 1.0, allow_nan=False)
lengths = st.floats(-2.0, 2.0, allow_nan=False)
seeds = st.integers(0, 2**32 - 1)

tiny_angles = st.floats(1e-12, 1e-6)
near_pi_angles = st.floats(math.pi - 1e-9, math.pi)
generic_angles = st.floats(1e-6, math.pi)
angles = st.one_of(tiny_angles, near_pi_angles, generic_angles)


@st.composite
def unit_axes(draw: st.DrawFn) -> Array:
    """Unit 3-vectors: coordinate axes (ties in the near-π branch) or uniform on the sphere."""
    if draw(st.booleans()):
        k = draw(st.integers(0, 2))
        axis = np.zeros(3)
        axis[k] = draw(st.sampled_from([-1.0, 1.0]))
        return axis
    z = draw(st.floats(-1.0, 1.0))
    phi = draw(st.floats(0.0, 2.0 * math.pi))
    r = math.sqrt(max(0.0, 1.0 - z * z))
    return np.array([r * math.cos(phi), r * math.sin(phi), z])


@st.composite
def axis_angles(draw: st.DrawFn) -> tuple[Array, float]:
    return draw(unit_axes()), draw(angles)


@st.composite
def rotvecs(draw: st.DrawFn) -> Array:
    axis, theta = draw(axis_angles())
    return axis * theta


@st.composite
def vec3(draw: st.DrawFn, elements: st.SearchStrategy[float] = lengths) -> Array:
    return np.array([draw(elements), draw(elements), draw(elements)])


@st.composite
def twists(draw: st.DrawFn) -> Array:
    """Twists [v; ω] with |v_i| <= 2 m and |ω| <= π rad."""
    return np.concatenate([draw(vec3()), draw(rotvecs())])


@st.composite
def random_rotations(draw: st.DrawFn) -> Array:
    return np.asarray(Rotation.random(random_state=draw(seeds)).as_matrix(), dtype=float)


@st.composite
def poses(draw: st.DrawFn) -> Array:
    """Rigid motions: a uniformly random rotation or exp of a drawn twist (near-π included)."""
    if draw(st.booleans()):
        return make_pose(draw(random_rotations()), draw(vec3()))
    return se3_exp(draw(twists()))


def assert_close(actual: ArrayLike, expected: ArrayLike, tol: float = TOL) -> None:
    a, b = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    np.testing.assert_allclose(a, b, rtol=0.0, atol=tol)


def assert_rotation(R: Array) -> None:
    assert_close(R.T @ R, np.eye(3))
    assert abs(np.linalg.det(R) - 1.0) < TOL


def assert_rigid(g: Array) -> None:
    assert g.shape == (4, 4)
    assert_rotation(g[:3, :3])
    assert_close(g[3], np.array([0.0, 0.0, 0.0, 1.0]), 0.0)


# --- SO(3) -----------------------------------------------------------------------------------


@given(axis_angles())
def test_so3_log_inverts_so3_exp(axis_angle: tuple[Array, float]) -> None:
    axis, theta = axis_angle
    w = axis * theta
    R = so3_exp(w)
    w_back = so3_log(R)
    assert np.linalg.norm(w_back) <= math.pi + 1e-15
    if math.pi - theta < PI_AMBIGUITY:
        assert abs(np.linalg.norm(w_back) - theta) < TOL
        assert np.linalg.norm(w_back - w) < TOL or np.linalg.norm(w_back + w) < TOL
        assert_close(so3_exp(w_back), R)
    else:
        assert_close(w_back, w)


@given(random_rotations())
def test_so3_exp_inverts_so3_log_for_random_rotations(R: Array) -> None:
    w = so3_log(R)
    assert np.linalg.norm(w) <= math.pi + 1e-15
    assert_close(so3_exp(w), R)


@given(rotvecs())
def test_so3_exp_inverts_so3_log_for_drawn_rotations(w: Array) -> None:
    R = so3_exp(w)
    assert_close(so3_exp(so3_log(R)), R)


@given(rotvecs())
def test_so3_exp_is_orthonormal_with_unit_determinant(w: Array) -> None:
    assert_rotation(so3_exp(w))


@given(rotvecs())
def test_so3_exp_matches_scipy(w: Array) -> None:
    assert_close(so3_exp(w), Rotation.from_rotvec(w).as_matrix())


@given(axis_angles())
def test_sk_vee_is_sin_theta_times_axis(axis_angle: tuple[Array, float]) -> None:
    axis, theta = axis_angle
    assert_close(sk_vee(so3_exp(axis * theta)), math.sin(theta) * axis)


@given(st.floats(-2.0 * math.pi, 2.0 * math.pi))
def test_rotz_and_rotx_match_so3_exp(angle: float) -> None:
    assert_close(rotz(angle), so3_exp(np.array([0.0, 0.0, angle])))
    assert_close(rotx(angle), so3_exp(np.array([angle, 0.0, 0.0])))


def test_so3_log_of_identity_and_half_turns() -> None:
    assert_close(so3_log(np.eye(3)), np.zeros(3), 0.0)
    for k in range(3):
        axis = np.zeros(3)
        axis[k] = 1.0
        R = 2.0 * np.outer(axis, axis) - np.eye(3)  # exact half turn about axis k
        w = so3_log(R)
        assert abs(abs(w[k]) - math.pi) < TOL
        assert_close(so3_exp(w), R)


# --- hat / vee -------------------------------------------------------------------------------


@given(vec3(coords), vec3(coords))
def test_hat_is_cross_product(w: Array, x: Array) -> None:
    assert_close(hat(w) @ x, np.cross(w, x))


@given(vec3(coords))
def test_hat_and_vee_are_inverses(w: Array) -> None:
    W = hat(w)
    assert_close(W, -W.T, 0.0)
    assert_close(vee(W), w, 0.0)
    assert_close(hat(vee(W)), W, 0.0)


@given(twists())
def test_hat6_and_vee6_are_inverses(xi: Array) -> None:
    X = hat6(xi)
    assert_close(X[3], np.zeros(4), 0.0)
    assert_close(vee6(X), xi, 0.0)
    assert_close(hat6(vee6(X)), X, 0.0)


# --- SE(3) -----------------------------------------------------------------------------------


@given(twists())
def test_se3_exp_matches_matrix_exponential(xi: Array) -> None:
    from scipy.linalg import expm

    g = se3_exp(xi)
    assert_rigid(g)
    assert_close(g, expm(hat6(xi)))


@given(twists())
def test_se3_log_inverts_se3_exp(xi: Array) -> None:
    g = se3_exp(xi)
    xi_back = se3_log(g)
    if math.pi - np.linalg.norm(xi[3:]) < PI_AMBIGUITY:
        # see PI_AMBIGUITY: ω may come back as -ω, and v then differs; the pose must not
        assert abs(np.linalg.norm(xi_back[3:]) - np.linalg.norm(xi[3:])) < TOL
        assert_close(se3_exp(xi_back), g)
    else:
        assert_close(xi_back, xi)


@given(poses())
def test_se3_exp_inverts_se3_log(g: Array) -> None:
    assert_close(se3_exp(se3_log(g)), g)


@given(poses())
def test_inverse_is_a_two_sided_inverse(g: Array) -> None:
    assert_rigid(inverse(g))
    assert_close(g @ inverse(g), np.eye(4))
    assert_close(inverse(g) @ g, np.eye(4))
    assert_close(inverse(g), np.linalg.inv(g))


@given(poses(), poses())
def test_inverse_of_product_reverses_order(g1: Array, g2: Array) -> None:
    assert_close(inverse(g1 @ g2), inverse(g2) @ inverse(g1))


# --- adjoint ---------------------------------------------------------------------------------


@given(poses(), poses())
def test_adjoint_is_a_homomorphism(g1: Array, g2: Array) -> None:
    assert_close(adjoint(g1 @ g2), adjoint(g1) @ adjoint(g2))


@given(poses())
def test_adjoint_of_inverse_is_inverse_of_adjoint(g: Array) -> None:
    assert_close(adjoint(inverse(g)), np.linalg.inv(adjoint(g)))
    assert_close(adjoint(inverse(g)) @ adjoint(g), np.eye(6))


@given(poses(), twists())
def test_adjoint_conjugates_twists(g: Array, xi: Array) -> None:
    assert_close(hat6(adjoint(g) @ xi), g @ hat6(xi) @ inverse(g))


@given(poses(), twists())
def test_adjoint_apply_matches_adjoint_matrix(g: Array, xi: Array) -> None:
    assert_close(adjoint_apply(g, xi), adjoint(g) @ xi)


@given(poses(), twists())
def test_adjoint_maps_exponentials_by_conjugation(g: Array, xi: Array) -> None:
    """exp(Ad_g ξ) = g exp(ξ) g⁻¹: the identity the observers use to change frames."""
    assert_close(se3_exp(adjoint(g) @ xi), g @ se3_exp(xi) @ inverse(g))


@pytest.mark.parametrize("theta", [0.0, 1e-300, 5e-7, 1e-6, 1.0000001e-6, math.pi])
def test_branch_boundaries_agree_with_scipy(theta: float) -> None:
    w = theta * np.array([2.0, -3.0, 6.0]) / 7.0
    assert_close(so3_exp(w), Rotation.from_rotvec(w).as_matrix())
    xi = np.concatenate([np.array([0.3, -1.2, 2.0]), w])
    assert_close(se3_exp(se3_log(se3_exp(xi))), se3_exp(xi))


@given(rotvecs(), rotvecs(), vec3())
def test_float_rotation_helpers_match_the_matrix_forms(a: Array, b: Array, v: Array) -> None:
    R_a, R_b = so3_exp_rows(a), so3_exp_rows(b)
    np.testing.assert_array_equal(np.array(R_a), so3_exp(a))
    np.testing.assert_allclose(rows_apply(R_a, v.tolist()), so3_exp(a) @ v, atol=1e-15)
    expected = sk_vee(so3_exp(a).T @ so3_exp(b))
    np.testing.assert_allclose(sk_vee_of_relative(R_a, R_b), expected, atol=1e-15)
