"""Unit quaternions: agreement with the SO(3) functions of zenoh_teleop.common.math.geometry."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zenoh_teleop.common.math.geometry import so3_exp, so3_log
from zenoh_teleop.common.math.quaternion import (
    quat_conjugate,
    quat_error,
    quat_error_tuple,
    quat_from_matrix,
    quat_from_rotvec,
    quat_from_rotvec_tuple,
    quat_integrate,
    quat_multiply,
    quat_multiply_tuple,
    quat_rate_matrix,
    quat_rotation_tuple,
    quat_to_matrix,
    quat_to_rotvec,
    unit_tuple,
)

rotvecs = st.lists(st.floats(-1.8, 1.8), min_size=3, max_size=3).map(np.array)


@given(rotvecs)
def test_matrix_of_the_quaternion_of_a_rotation_vector_is_its_exponential(zeta):
    assert np.allclose(quat_to_matrix(quat_from_rotvec(zeta)), so3_exp(zeta), atol=1e-12)
    assert np.allclose(quat_to_matrix(quat_from_matrix(so3_exp(zeta))), so3_exp(zeta), atol=1e-9)


@given(rotvecs)
def test_rotation_vector_round_trip(zeta):
    assert np.allclose(quat_to_rotvec(quat_from_rotvec(zeta)), so3_log(so3_exp(zeta)), atol=1e-9)


@given(rotvecs, rotvecs)
def test_product_composes_rotations(a, b):
    qa, qb = quat_from_rotvec(a), quat_from_rotvec(b)
    assert np.allclose(quat_to_matrix(quat_multiply(qa, qb)), so3_exp(a) @ so3_exp(b), atol=1e-12)
    assert np.allclose(quat_multiply(qa, quat_conjugate(qa)), [1, 0, 0, 0], atol=1e-12)


@given(rotvecs, rotvecs)
def test_error_is_zero_only_at_agreement_and_ignores_the_sign(a, b):
    qa, qb = quat_from_rotvec(a), quat_from_rotvec(b)
    assert np.allclose(quat_error(qa, qa), 0.0, atol=1e-12)
    assert np.allclose(quat_error(qa, qb), quat_error(-qa, qb), atol=1e-12)
    # 2ε is close to the body-frame rotation vector from actual to desired
    rel = so3_log(so3_exp(b).T @ so3_exp(a))
    theta = np.linalg.norm(rel)
    assert np.allclose(quat_error(qa, qb), np.sin(theta / 2) * rel / max(theta, 1e-300), atol=1e-9)


def test_integration_matches_the_rate_matrix_and_the_exponential():
    q = quat_from_rotvec(np.array([0.3, -0.2, 0.5]))
    omega = np.array([0.4, 1.0, -0.7])
    dt = 1e-6
    assert np.allclose(
        (quat_integrate(q, omega, dt) - q) / dt, quat_rate_matrix(q) @ omega, atol=1e-5
    )
    q1 = quat_integrate(q, omega, 0.5)
    assert np.allclose(quat_to_matrix(q1), quat_to_matrix(q) @ so3_exp(omega * 0.5), atol=1e-12)


@given(rotvecs, rotvecs)
def test_float_tuple_kernels_equal_the_array_functions(a, b):
    qa, qb = quat_from_rotvec(a), quat_from_rotvec(b)
    ta, tb = tuple(qa.tolist()), tuple(qb.tolist())
    np.testing.assert_array_equal(quat_multiply_tuple(ta, tb), quat_multiply(qa, qb))
    np.testing.assert_array_equal(quat_from_rotvec_tuple(*a.tolist()), qa)
    np.testing.assert_array_equal(quat_error_tuple(ta, tb), quat_error(qa, qb))
    # the rotation normalises first, as quat_to_matrix does
    scaled = tuple(3.0 * v for v in ta)
    np.testing.assert_allclose(
        np.reshape(quat_rotation_tuple(scaled), (3, 3)), so3_exp(a), atol=1e-12
    )
    np.testing.assert_allclose(unit_tuple(scaled), qa, atol=1e-15)


def test_rotation_of_a_zero_quaternion_is_an_error():
    with pytest.raises(ValueError, match="norm"):
        quat_rotation_tuple((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="norm"):
        quat_to_matrix(np.zeros(4))


def test_quat_from_matrix_equals_the_logarithm_route_everywhere() -> None:
    """Shepperd's method agrees with ``quat_from_rotvec(so3_log(R))``, also near half turns."""
    from zenoh_teleop.common.math.geometry import so3_exp, so3_log
    from zenoh_teleop.common.math.quaternion import quat_from_matrix, quat_from_rotvec

    rng = np.random.default_rng(3)
    for k in range(2000):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = math.pi * (1.0 - 1e-9 * rng.uniform()) if k % 3 == 0 else rng.uniform(0, math.pi)
        R = so3_exp(angle * axis)
        a, b = quat_from_matrix(R), quat_from_rotvec(so3_log(R))
        assert min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-12
        assert a[0] >= 0.0


def test_pybullet_order_round_trips() -> None:
    from zenoh_teleop.common.math.quaternion import quat_from_xyzw, quat_to_xyzw

    q = (0.5, -0.5, 0.5, 0.5)
    assert quat_to_xyzw(np.array(q)) == [-0.5, 0.5, 0.5, 0.5]
    assert quat_from_xyzw(quat_to_xyzw(np.array(q))) == q
