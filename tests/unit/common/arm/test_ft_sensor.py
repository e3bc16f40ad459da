"""Tests of the pure F/T sensor model: noise and bias, tool-weight compensation, wrench frames,
contact normal."""

from __future__ import annotations

import numpy as np
import pytest

from zenoh_teleop.common.arm.ft_sensor import (
    FtNoise,
    FtSensorError,
    ToolLoad,
    compensate_tool_weight,
    contact_normal,
    tool_weight_wrench,
    transform_wrench,
)
from zenoh_teleop.common.math.geometry import adjoint, inverse, make_pose, so3_exp

G_W = np.array([0.0, 0.0, -9.81])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    axis = rng.normal(size=3)
    return so3_exp(axis / np.linalg.norm(axis) * rng.uniform(0.0, np.pi))


# ---------------------------------------------------------------- noise and bias


def test_zero_noise_adds_only_the_bias_and_draws_nothing() -> None:
    bias = (0.1, -0.2, 0.3, 0.01, -0.02, 0.03)
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    h = np.arange(6.0)
    out = FtNoise(bias=bias).apply(h, rng)
    np.testing.assert_array_equal(out, h + np.array(bias))
    assert rng.bit_generator.state == state


def test_noise_is_seeded_and_has_the_configured_statistics() -> None:
    noise = FtNoise(force_std_n=0.5, torque_std_nm=0.01, bias=(1.0, 0, 0, 0, 0, -0.1))
    h = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    a = np.array([noise.apply(h, np.random.default_rng(7)) for _ in range(3)])
    np.testing.assert_array_equal(a[0], a[1])  # same seed, same draw
    rng = np.random.default_rng(7)
    samples = np.array([noise.apply(h, rng) for _ in range(20000)])
    assert not np.array_equal(samples[0], samples[1])
    np.testing.assert_allclose(samples.mean(axis=0), h + np.array(noise.bias), atol=0.02)
    std = samples.std(axis=0)
    np.testing.assert_allclose(std, [0.5] * 3 + [0.01] * 3, rtol=0.03)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"force_std_n": -0.1}, "force_std_n"),
        ({"torque_std_nm": float("nan")}, "torque_std_nm"),
        ({"bias": (0.0,) * 5}, "bias"),
        ({"bias": "000000"}, "bias"),
        ({"bias": (0.0, 0.0, 0.0, 0.0, 0.0, float("inf"))}, "bias"),
    ],
)
def test_noise_spec_errors_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(FtSensorError, match=field):
        FtNoise(**kwargs)  # type: ignore[arg-type]


def test_apply_rejects_a_wrong_wrench() -> None:
    with pytest.raises(FtSensorError, match="wrench"):
        FtNoise().apply(np.zeros(3), np.random.default_rng(0))
    with pytest.raises(FtSensorError, match="wrench"):
        FtNoise().apply(np.array([0, 0, np.nan, 0, 0, 0]), np.random.default_rng(0))


# ---------------------------------------------------------------- tool weight


def test_weight_wrench_matches_first_principles_at_any_orientation() -> None:
    rng = np.random.default_rng(3)
    load = ToolLoad(mass_kg=0.4, com_s_m=(0.01, -0.02, 0.06))
    for _ in range(50):
        R = random_rotation(rng)
        # the weight m g acts at the centre of mass; its moment about the sensor origin in the
        # world is (R c) x m g, then both are expressed in the sensor frame
        f_w = load.mass_kg * G_W
        mu_w = np.cross(R @ np.array(load.com_s_m), f_w)
        expected = np.concatenate([R.T @ f_w, R.T @ mu_w])
        np.testing.assert_allclose(tool_weight_wrench(R, load, G_W), expected, atol=1e-12)


def test_compensation_leaves_exactly_the_contact_wrench_at_any_orientation() -> None:
    rng = np.random.default_rng(4)
    load = ToolLoad(mass_kg=0.3, com_s_m=(0.0, 0.0, 0.05))
    tip_s = np.array([0.0, 0.0, 0.1])
    for _ in range(50):
        R = random_rotation(rng)
        contact_w = rng.normal(size=3) * 20.0  # force on the tool at its tip
        f_c = R.T @ contact_w
        contact_s = np.concatenate([f_c, np.cross(tip_s, f_c)])
        reading = tool_weight_wrench(R, load, G_W) + contact_s
        np.testing.assert_allclose(
            compensate_tool_weight(reading, R, load, G_W), contact_s, atol=1e-12
        )
        # without the compensation the weight is still there (the test can fail)
        assert np.linalg.norm(reading - contact_s) > 0.5 * load.mass_kg * 9.81


def test_compensation_uses_the_given_gravity() -> None:
    load = ToolLoad(mass_kg=1.0)
    out = compensate_tool_weight(np.zeros(6), np.eye(3), load, (0.0, 0.0, -1.62))
    np.testing.assert_allclose(out, [0, 0, 1.62, 0, 0, 0])


def test_compensation_rejects_a_non_rotation() -> None:
    with pytest.raises(FtSensorError, match="R_ws"):
        compensate_tool_weight(np.zeros(6), 2.0 * np.eye(3), ToolLoad(mass_kg=0.3))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"mass_kg": -1.0}, "mass_kg"), ({"mass_kg": 0.3, "com_s_m": (0.0, 0.0)}, "com_s_m")],
)
def test_load_errors_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(FtSensorError, match=field):
        ToolLoad(**kwargs)  # type: ignore[arg-type]


# ---------------------------------------------------------------- wrench frames


def test_transform_wrench_preserves_power_and_round_trips() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        g_ab = make_pose(random_rotation(rng), rng.normal(size=3))
        h_a = rng.normal(size=6)
        h_b = transform_wrench(h_a, g_ab)
        twist_b = rng.normal(size=6)
        twist_a = adjoint(g_ab) @ twist_b  # the same motion in a's coordinates
        assert h_a @ twist_a == pytest.approx(h_b @ twist_b, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(transform_wrench(h_b, inverse(g_ab)), h_a, atol=1e-12)


def test_transform_wrench_moves_the_moment_point() -> None:
    # a pure force at the origin of a, seen about a point 1 m along x: moment -p x f
    h_b = transform_wrench(np.array([0, 0, 10.0, 0, 0, 0]), make_pose(np.eye(3), [1.0, 0, 0]))
    np.testing.assert_allclose(h_b, [0, 0, 10.0, 0, 10.0, 0])


# ---------------------------------------------------------------- contact normal


def test_contact_normal_only_above_the_threshold() -> None:
    assert contact_normal(np.array([0.0, 0.0, 0.99]), 1.0) is None
    assert contact_normal(np.array([0.0, 0.0, 1.0]), 1.0) is None  # at the threshold: not yet
    assert contact_normal(np.zeros(3), 0.0) is None
    n = contact_normal(np.array([3.0, 0.0, 4.0]), 1.0)
    assert n is not None
    np.testing.assert_allclose(n, [0.6, 0.0, 0.8])


def test_contact_normal_rejects_bad_inputs() -> None:
    with pytest.raises(FtSensorError, match="threshold_n"):
        contact_normal(np.ones(3), -1.0)
    with pytest.raises(FtSensorError, match="force"):
        contact_normal(np.ones(6), 1.0)


def test_the_float_sample_is_the_checked_one_to_the_bit() -> None:
    wrench = np.array([1.0, -2.0, 3.5, 0.1, -0.2, 0.3])
    for noise in (FtNoise(), FtNoise(0.2, 0.01, bias=(0.1, 0.0, -0.3, 0.0, 0.02, 0.0))):
        a, b = np.random.default_rng(3), np.random.default_rng(3)
        for _ in range(5):
            assert noise.sample(wrench.tolist(), a) == noise.apply(wrench, b).tolist()
