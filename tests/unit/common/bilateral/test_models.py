"""Tests of common.bilateral.models: operator time profiles and the environment's spring-damper.

Wrenches are in the robot's body (= camera, OpenCV) frame: N and N m. The environment sign
convention under test (module docstring of common.bilateral.models): ``force_on_robot`` is what the
environment exerts on the slave; a slave that moves by δ along its body axes sees its
``p_co`` change by -δ; the paper's ``f_en`` (slave on environment) is ``-force_on_robot``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.bilateral.models import EnvironmentModel, OperatorModel
from zenoh_teleop.common.config import EnvironmentConfig, OperatorConfig
from zenoh_teleop.common.math.geometry import pose_from_rotvec, se3_exp

F_OP = (-5.0, 5.0, 10.0)
TAU_OP = (0.0, 0.5, 1.0)


def wrench_at(cfg: OperatorConfig, t_s: float) -> np.ndarray:
    w = OperatorModel(cfg).wrench(t_s)
    return np.concatenate([w.force, w.torque])


def full(scale: float) -> np.ndarray:
    return scale * np.array(F_OP + TAU_OP)


@pytest.mark.parametrize("t_s", [0.0, 3.7, 1e4])
def test_constant_profile(t_s: float) -> None:
    cfg = OperatorConfig(profile="constant", f_op=F_OP, tau_op=TAU_OP, start_s=5.0)
    np.testing.assert_array_equal(wrench_at(cfg, t_s), full(1.0))


@pytest.mark.parametrize(("t_s", "scale"), [(0.0, 0.0), (1.999, 0.0), (2.0, 1.0), (50.0, 1.0)])
def test_step_profile(t_s: float, scale: float) -> None:
    cfg = OperatorConfig(profile="step", f_op=F_OP, tau_op=TAU_OP, start_s=2.0)
    np.testing.assert_array_equal(wrench_at(cfg, t_s), full(scale))


@pytest.mark.parametrize(
    ("t_s", "scale"), [(0.0, 0.0), (1.0, 0.0), (1.5, 0.125), (3.0, 0.5), (5.0, 1.0), (9.0, 1.0)]
)
def test_ramp_profile(t_s: float, scale: float) -> None:
    cfg = OperatorConfig(profile="ramp", f_op=F_OP, tau_op=TAU_OP, start_s=1.0, ramp_s=4.0)
    np.testing.assert_allclose(wrench_at(cfg, t_s), full(scale), atol=1e-12)


@pytest.mark.parametrize(
    ("t_s", "scale"),
    [(0.5, 0.0), (1.0, 0.0), (1.5, 1.0), (2.0, 0.0), (2.5, -1.0), (1.25, math.sqrt(0.5))],
)
def test_sine_profile(t_s: float, scale: float) -> None:
    # 0.5 Hz starting at 1 s: a quarter period is 0.5 s
    cfg = OperatorConfig(profile="sine", f_op=F_OP, tau_op=TAU_OP, start_s=1.0, freq_hz=0.5)
    np.testing.assert_allclose(wrench_at(cfg, t_s), full(scale), atol=1e-12)


def test_piecewise_profile_interpolates_and_holds_the_ends() -> None:
    rows = (
        (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        (3.0, 2.0, -4.0, 10.0, 0.0, 0.2, 1.0),
        (4.0, 0.0, 0.0, 10.0, 0.0, 0.0, -1.0),
    )
    cfg = OperatorConfig(profile="piecewise", points=rows, f_op=(99.0,) * 3)
    expected = {
        0.0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        1.0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        2.0: [1.0, -2.0, 5.0, 0.0, 0.1, 0.5],
        3.0: [2.0, -4.0, 10.0, 0.0, 0.2, 1.0],
        3.25: [1.5, -3.0, 10.0, 0.0, 0.15, 0.5],
        7.0: [0.0, 0.0, 10.0, 0.0, 0.0, -1.0],
    }
    for t_s, row in expected.items():
        np.testing.assert_allclose(wrench_at(cfg, t_s), row, atol=1e-12, err_msg=f"t={t_s}")


def test_scale_is_the_profile_factor() -> None:
    model = OperatorModel(OperatorConfig(profile="ramp", start_s=0.0, ramp_s=2.0))
    assert model.scale(1.0) == pytest.approx(0.5)
    assert model.scale(-1.0) == 0.0


REST_P = np.array([0.1, -0.2, 3.0])
REST_Z = np.array([0.0, 0.0, math.pi / 3])
Z3 = np.zeros(3)
ZT = (0.0, 0.0, 0.0)


def make_env(**kw: Any) -> EnvironmentModel:
    cfg = EnvironmentConfig(**kw)
    return EnvironmentModel(cfg, REST_P, REST_Z)


def test_no_force_at_rest() -> None:
    env = make_env()
    w = env.force_on_robot(REST_P, REST_Z, Z3, Z3)
    np.testing.assert_array_equal(w.force, Z3)
    np.testing.assert_array_equal(w.torque, Z3)


def test_pushing_along_body_z_gives_a_restoring_force_along_minus_z() -> None:
    env = make_env(K_sp=(10.0, 20.0, 40.0), B_sp=(0.0, 0.0, 0.0))
    # move the slave (camera) 5 cm along its own +z: the target comes 5 cm closer
    g_rest = pose_from_rotvec(REST_P, REST_Z)
    g_pushed = se3_exp(np.array([0.0, 0.0, -0.05, 0.0, 0.0, 0.0])) @ g_rest
    p_pushed = g_pushed[:3, 3]
    assert p_pushed[2] == pytest.approx(REST_P[2] - 0.05)
    w = env.force_on_robot(p_pushed, REST_Z, Z3, Z3)
    np.testing.assert_allclose(w.force, [0.0, 0.0, -40.0 * 0.05], atol=1e-12)
    # the paper's f_en (slave on environment) points into the environment, along +z
    f_en = -np.asarray(w.force)
    assert f_en[2] > 0.0
    defl_p, defl_z = env.deflection(p_pushed, REST_Z)
    np.testing.assert_allclose(defl_p, [0.0, 0.0, 0.05], atol=1e-12)
    np.testing.assert_array_equal(defl_z, Z3)
    # static contact: f_en = K_sp · deflection (Corollary 3 uses this with f_en = f_op)
    np.testing.assert_allclose(f_en, np.array(env.K_sp) * defl_p, atol=1e-12)


def test_spring_on_every_axis_and_rotation() -> None:
    env = make_env(K_sp=(10.0, 20.0, 40.0), K_sr=(1.0, 2.0, 3.0), B_sp=ZT, B_sr=ZT)
    dp = np.array([0.1, -0.2, 0.3])
    dz = np.array([0.01, 0.02, -0.03])
    w = env.force_on_robot(REST_P + dp, REST_Z + dz, Z3, Z3)
    np.testing.assert_allclose(w.force, [1.0, -4.0, 12.0], atol=1e-12)
    np.testing.assert_allclose(w.torque, [0.01, 0.04, -0.09], atol=1e-12)
    defl_p, defl_z = env.deflection(REST_P + dp, REST_Z + dz)
    np.testing.assert_allclose(defl_p, -dp, atol=1e-12)
    np.testing.assert_allclose(defl_z, -dz, atol=1e-12)


def test_damping_opposes_the_slave_motion() -> None:
    env = make_env(B_sp=(0.0, 0.0, 2.0), B_sr=(0.0, 0.0, 3.0), K_sp=ZT, K_sr=ZT)
    v = np.array([0.4, 0.5, 0.25])
    omega = np.array([1.0, 1.0, -0.5])
    w = env.force_on_robot(REST_P, REST_Z, v, omega)
    # B = diag(0, 0, b): only the z axis is damped, against the velocity
    np.testing.assert_allclose(w.force, [0.0, 0.0, -0.5], atol=1e-12)
    np.testing.assert_allclose(w.torque, [0.0, 0.0, 1.5], atol=1e-12)


def test_paper_contact_equilibrium_satisfies_force_reflection() -> None:
    # at the published slave equilibrium p_cos = rest - K_sp⁻¹ f_op, f_en = f_op exactly
    K_sp = (10.0, 10.0, 10.0)
    f_op = np.array(F_OP)
    env = make_env(K_sp=K_sp, K_sr=(10.0, 10.0, 10.0))
    p_eq = REST_P - f_op / np.array(K_sp)
    z_eq = REST_Z - np.array(TAU_OP) / 10.0
    w = env.force_on_robot(p_eq, z_eq, Z3, Z3)
    np.testing.assert_allclose(-np.asarray(w.force), f_op, atol=1e-12)
    np.testing.assert_allclose(-np.asarray(w.torque), TAU_OP, atol=1e-12)
