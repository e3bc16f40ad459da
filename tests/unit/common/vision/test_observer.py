"""Tests of common.vision.observer.VisualMotionObserver against a simulated ground truth.

The ground truth is integrated here, independently of the observer: a camera moving with
body twist ``V_wc = [v; ω]`` (m/s, rad/s, held over each control step) in front of a static
target changes ``g_co`` to ``exp(-V_wc dt) g_co``. Features are the exact projections of the
true pose (plus optional Gaussian pixel noise, px). The loop mimics a node: features at
30 Hz, ``predict`` at 500 Hz. Errors are ``error_to`` figures: position (m), angle (rad).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from numpy.typing import NDArray

from zenoh_teleop.common.config import TargetConfig
from zenoh_teleop.common.math.geometry import (
    adjoint_apply,
    inverse,
    pose_from_rotvec,
    se3_exp,
    se3_log,
)
from zenoh_teleop.common.vision.camera import FeatureFrame, PinholeCamera
from zenoh_teleop.common.vision.observer import VisualMotionObserver

Array = NDArray[np.float64]

CONTROL_HZ = 500.0
FRAME_HZ = 30.0
DT = 1.0 / CONTROL_HZ
N_POINTS = len(TargetConfig().points_m)

Twist = Callable[[float], Array]
IdsFn = Callable[[np.random.Generator, NDArray[np.intp]], NDArray[np.intp]]


def make_camera() -> PinholeCamera:
    return PinholeCamera.from_fov(320, 240, 70)


def target_points() -> Array:
    """The default 8-point planar target (object x-y plane), m."""
    pts = np.array(TargetConfig().points_m, dtype=float)
    return np.column_stack([pts, np.zeros(len(pts))])


def true_pose(z_m: float = 2.5) -> Array:
    """A generic pose with every target point in view, ``z_m`` in front of the camera."""
    return pose_from_rotvec(np.array([0.05, -0.03, z_m]), np.array([0.05, -0.1, 0.3]))


def initial_error() -> Array:
    """Right perturbation ``g_true = ḡ exp(e)`` of 5 cm and 3 deg, about a generic axis."""
    axis = np.array([1.0, -2.0, 0.5])
    p = np.array([0.03, -0.03, 0.0])
    p[2] = math.sqrt(0.05**2 - p[0] ** 2 - p[1] ** 2)
    return pose_from_rotvec(p, math.radians(3.0) * axis / np.linalg.norm(axis))


def still(_t: float) -> Array:
    return np.zeros(6)


def all_visible(_rng: np.random.Generator, visible: NDArray[np.intp]) -> NDArray[np.intp]:
    return visible


class Trace:
    """Error history of one simulated run: times (s), position error (m), angle (rad)."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.p: list[float] = []
        self.r: list[float] = []
        self.frame_twist_err: list[Array] = []  # se3_log(ḡ⁻¹ g) just before each frame

    def arrays(self) -> tuple[Array, Array, Array]:
        return np.array(self.t), np.array(self.p), np.array(self.r)


def simulate(
    obs: VisualMotionObserver,
    g_true: Array,
    duration_s: float,
    twist: Twist = still,
    noise_px: float = 0.0,
    ids_fn: IdsFn = all_visible,
    seed: int = 0,
) -> tuple[Trace, Array]:
    """Run the observer against the truth; returns the trace and the final true pose."""
    rng = np.random.default_rng(seed)
    cam, pts = obs.camera, obs.points_o
    trace = Trace()
    next_frame_s = 0.0
    g = g_true.copy()
    for k in range(round(duration_s * CONTROL_HZ) + 1):
        t = k * DT
        if t + 1e-9 >= next_frame_s:
            trace.frame_twist_err.append(se3_log(inverse(obs.g_co) @ g))
            visible = np.flatnonzero(cam.in_view(g, pts))
            ids = ids_fn(rng, visible)
            pixels = cam.project(g, pts[ids]) + noise_px * rng.standard_normal((ids.size, 2))
            obs.correct(FeatureFrame(ids, pixels, t))
            next_frame_s += 1.0 / FRAME_HZ
        p_err, r_err = obs.error_to(g)
        trace.t.append(t)
        trace.p.append(p_err)
        trace.r.append(r_err)
        V = twist(t)
        obs.predict(V, DT)
        g = se3_exp(-V * DT) @ g
    return trace, g


def make_observer(g_true: Array, gain: float, perturbed: bool = True) -> VisualMotionObserver:
    g0 = g_true @ inverse(initial_error()) if perturbed else g_true.copy()
    return VisualMotionObserver(make_camera(), target_points(), np.full(6, gain), g0)


def test_every_point_of_the_test_poses_is_in_view() -> None:
    cam, pts = make_camera(), target_points()
    for z in (2.0, 2.5, 3.0):
        assert cam.in_view(true_pose(z), pts).all()


@pytest.mark.parametrize("z_m", [2.0, 3.0])
def test_static_camera_converges_below_1mm_and_0p1deg(z_m: float) -> None:
    g = true_pose(z_m)
    obs = make_observer(g, gain=5.0)
    p0, r0 = obs.error_to(g)
    assert p0 == pytest.approx(0.05, rel=1e-9)
    assert r0 == pytest.approx(math.radians(3.0), rel=1e-9)
    trace, _ = simulate(obs, g, duration_s=3.0)
    _, p, r = trace.arrays()
    assert p[-1] < 1e-3
    assert r[-1] < math.radians(0.1)
    assert obs.frames == 91 and obs.frames_without_features == 0
    assert obs.last_frame_ok


@pytest.mark.parametrize("gain", [2.0, 5.0])
def test_error_decays_as_exp_minus_gain_t(gain: float) -> None:
    g = true_pose()
    obs = make_observer(g, gain=gain)
    trace, _ = simulate(obs, g, duration_s=1.0)
    t, p, r = trace.arrays()
    slope_p = np.polyfit(t, np.log(p), 1)[0]
    slope_r = np.polyfit(t, np.log(r), 1)[0]
    assert slope_p == pytest.approx(-gain, rel=0.05)
    assert slope_r == pytest.approx(-gain, rel=0.05)
    # the decay is continuous: between frames as well as across them
    ratio = p[1:] / p[:-1]
    assert ratio == pytest.approx(np.full(ratio.size, math.exp(-gain * DT)), rel=1e-3)


def test_gain_times_frame_period_well_above_two_is_still_stable() -> None:
    # K_e T = 100/30 ≈ 3.3: a naive Euler correction would overshoot and diverge
    g = true_pose()
    obs = make_observer(g, gain=100.0)
    trace, _ = simulate(obs, g, duration_s=0.5)
    _, p, r = trace.arrays()
    assert np.all(np.diff(p) <= 1e-12)
    assert p[-1] < 1e-6 and r[-1] < 1e-6


def test_prediction_is_exact_whatever_the_step() -> None:
    # One 0.1 s step equals a hundred 1 ms steps: the error decays by exp(-K_e dt) and the
    # left (motion) and right (correction) flows compose exactly for a scalar gain.
    g = true_pose()
    V = np.array([0.1, -0.05, 0.2, 0.02, -0.03, 0.05])
    frame = FeatureFrame(np.arange(N_POINTS), make_camera().project(g, target_points()), 0.0)
    coarse, fine = make_observer(g, gain=5.0), make_observer(g, gain=5.0)
    coarse.correct(frame)
    fine.correct(frame)
    e0 = np.array(coarse.error)
    coarse.predict(V, 0.1)
    for _ in range(100):
        fine.predict(V, 0.001)
    np.testing.assert_allclose(coarse.error, math.exp(-0.5) * e0, rtol=1e-12)
    np.testing.assert_allclose(fine.error, coarse.error, rtol=1e-9)
    np.testing.assert_allclose(fine.g_co, coarse.g_co, atol=1e-12)
    expected = se3_exp(-V * 0.1) @ make_observer(g, 5.0).g_co @ se3_exp((1 - math.exp(-0.5)) * e0)
    np.testing.assert_allclose(coarse.g_co, expected, atol=1e-12)


def test_one_prediction_per_frame_with_a_large_gain_converges() -> None:
    # K_e T = 100/30: the error left after each frame is exp(-K_e T) of the measured one
    g = true_pose()
    cam, pts = make_camera(), target_points()
    obs = make_observer(g, gain=100.0)
    errors = []
    for k in range(6):
        obs.correct(FeatureFrame(np.arange(N_POINTS), cam.project(g, pts), k / FRAME_HZ))
        errors.append(obs.error_to(g)[0])
        obs.predict(np.zeros(6), 1.0 / FRAME_HZ)
    ratios = np.array(errors[1:4]) / np.array(errors[:3])
    assert np.all(ratios < 2.0 * math.exp(-100.0 / FRAME_HZ))
    assert errors[-1] < 1e-6


def test_noisy_features_keep_the_error_bounded_and_match_the_filter_variance() -> None:
    # Per frame the error follows e ← (1-α) e - α n with α = 1 - exp(-K_e T) and the
    # one-frame least-squares noise n ~ N(0, σ² (JᵀJ)⁻¹); its stationary covariance is
    # α/(2-α) σ² (JᵀJ)⁻¹, so the mean squared Mahalanobis error at frames is 6.
    gain, sigma_px = 5.0, 0.5
    g = true_pose(2.0)
    obs = make_observer(g, gain=gain, perturbed=False)
    trace, _ = simulate(obs, g, duration_s=20.0, noise_px=sigma_px, seed=1)
    _, p, r = trace.arrays()
    assert p.max() < 0.02
    # Rotation about the image axes is poorly observed with this target (one-frame std
    # ≈ 1.8 deg at 2 m), so 1 deg is not reachable; the filtered std is ≈ 0.5 deg.
    assert r.max() < math.radians(3.0)
    J = obs.camera.image_jacobian(g, obs.points_o)
    alpha = 1.0 - math.exp(-gain / FRAME_HZ)
    cov = alpha / (2.0 - alpha) * sigma_px**2 * np.linalg.inv(J.T @ J)
    info = np.linalg.inv(cov)
    errs = np.array(trace.frame_twist_err[30:])
    mahalanobis2 = np.einsum("ki,ij,kj->k", errs, info, errs)
    assert 4.5 < mahalanobis2.mean() < 7.5


def wavy_twist(t: float) -> Array:
    """A smooth body twist that keeps the target in view for 10 s (m/s, rad/s)."""
    return np.array(
        [
            0.10 * math.sin(0.9 * t),
            0.06 * math.cos(0.7 * t),
            0.08 * math.sin(0.5 * t),
            0.04 * math.sin(0.3 * t),
            -0.04 * math.cos(0.4 * t),
            0.15 * math.sin(0.6 * t),
        ]
    )


def test_moving_camera_is_tracked() -> None:
    g0 = true_pose(2.5)
    obs = make_observer(g0, gain=5.0)
    trace, g_end = simulate(obs, g0, duration_s=10.0, twist=wavy_twist)
    t, p, r = trace.arrays()
    # the camera really moved: a static estimate would be far off by the end
    assert np.linalg.norm(g_end[:3, 3] - g0[:3, 3]) > 0.1
    assert obs.frames_without_features == 0
    assert np.all(p[t > 3.0] < 1e-3)
    assert np.all(r[t > 3.0] < math.radians(0.1))


def test_moving_camera_without_correction_is_dead_reckoning_exact() -> None:
    # with the true pose as the initial estimate, prediction alone must follow the truth
    g0 = true_pose(2.5)
    obs = make_observer(g0, gain=5.0, perturbed=False)
    g = g0.copy()
    for k in range(2000):
        V = wavy_twist(k * DT)
        obs.predict(V, DT)
        g = se3_exp(-V * DT) @ g
    p_err, r_err = obs.error_to(g)
    assert p_err < 1e-9 and r_err < 1e-9


def test_frame_with_too_few_points_is_rejected_and_prediction_continues() -> None:
    g = true_pose()
    obs = make_observer(g, gain=5.0)
    cam, pts = obs.camera, obs.points_o
    assert obs.correct(FeatureFrame(np.arange(N_POINTS), cam.project(g, pts), 0.0))
    for _ in range(5):
        obs.predict(np.zeros(6), DT)
    assert np.linalg.norm(obs.error) > 0.0  # a correction is still pending

    ids = np.array([0, 2, 5])
    before = obs.g_co.copy()
    assert obs.correct(FeatureFrame(ids, cam.project(g, pts[ids]), 0.01)) is False
    assert obs.frames == 2 and obs.frames_without_features == 1
    assert not obs.last_frame_ok
    np.testing.assert_array_equal(obs.g_co, before)  # no jump at the rejected frame

    V = np.array([0.1, -0.05, 0.2, 0.02, -0.03, 0.05])
    obs.predict(V, DT)
    # pure motion prediction: the pending correction was dropped with the frame
    np.testing.assert_allclose(obs.g_co, se3_exp(-V * DT) @ before, atol=1e-14)
    est = obs.estimate(V)
    np.testing.assert_array_equal(np.concatenate([est.v, est.omega]), V)

    empty = FeatureFrame(np.zeros(0, dtype=int), np.zeros((0, 2)), 0.02)
    assert obs.correct(empty) is False
    assert obs.frames == 3 and obs.frames_without_features == 2


def test_min_points_is_configurable() -> None:
    g = true_pose()
    cam, pts = make_camera(), target_points()
    obs = VisualMotionObserver(cam, pts, np.full(6, 5.0), g, min_points=6)
    ids = np.arange(5)
    assert obs.correct(FeatureFrame(ids, cam.project(g, pts[ids]), 0.0)) is False
    ids = np.arange(6)
    assert obs.correct(FeatureFrame(ids, cam.project(g, pts[ids]), 0.0)) is True
    assert obs.frames_without_features == 1


def random_subset(rng: np.random.Generator, visible: NDArray[np.intp]) -> NDArray[np.intp]:
    """4 to all visible points, shuffled."""
    k = int(rng.integers(4, visible.size + 1))
    return rng.permutation(visible)[:k]


def test_varying_visible_subset_still_converges() -> None:
    g = true_pose()
    obs = make_observer(g, gain=5.0)
    trace, _ = simulate(obs, g, duration_s=3.0, ids_fn=random_subset, seed=3)
    _, p, r = trace.arrays()
    assert p[-1] < 1e-3 and r[-1] < math.radians(0.1)
    t, p, r = trace.arrays()
    slope = np.polyfit(t[t <= 1.0], np.log(p[t <= 1.0]), 1)[0]
    assert slope == pytest.approx(-5.0, rel=0.05)


def test_shuffled_ids_give_the_same_error_as_ordered_ones() -> None:
    g = true_pose()
    cam, pts = make_camera(), target_points()
    a = make_observer(g, gain=5.0)
    b = make_observer(g, gain=5.0)
    order = np.array([5, 1, 7, 0, 3, 6, 2, 4])
    a.correct(FeatureFrame(np.arange(N_POINTS), cam.project(g, pts), 0.0))
    b.correct(FeatureFrame(order, cam.project(g, pts[order]), 0.0))
    np.testing.assert_allclose(a.error, b.error, atol=1e-12)


def test_measured_error_is_the_twist_of_the_pose_error() -> None:
    # e_e = J†(f - f̄) ≈ log(ḡ⁻¹ g) to first order: 0.05 of a 5 cm / 3 deg error at most
    g = true_pose()
    obs = make_observer(g, gain=5.0)
    obs.correct(FeatureFrame(np.arange(N_POINTS), obs.camera.project(g, obs.points_o), 0.0))
    truth = se3_log(inverse(obs.g_co) @ g)
    assert np.linalg.norm(obs.error - truth) < 0.05 * np.linalg.norm(truth)


def test_estimate_velocity_equals_v_wc_with_zero_error() -> None:
    g = true_pose()
    obs = make_observer(g, gain=5.0, perturbed=False)
    V = np.array([0.3, -0.2, 0.1, 0.05, -0.4, 0.25])
    est = obs.estimate(V)
    np.testing.assert_array_equal(est.v, V[:3])
    np.testing.assert_array_equal(est.omega, V[3:])
    obs.predict(V, DT)
    est = obs.estimate(V)
    np.testing.assert_array_equal(est.v, V[:3])
    np.testing.assert_array_equal(est.omega, V[3:])
    # the reported pose is the estimate, with its rotation vector
    np.testing.assert_array_equal(est.p_co, obs.g_co[:3, 3])
    np.testing.assert_allclose(pose_from_rotvec(est.p_co, est.zeta_co), obs.g_co, atol=1e-12)


def test_estimate_velocity_explains_the_rate_of_the_estimate() -> None:
    # V_est must be the camera velocity that, with a static target, moves ḡ as it moved:
    # ḡ⁻¹ dḡ/dt = -Ad(ḡ⁻¹) V_est.
    g = true_pose()
    obs = make_observer(g, gain=5.0)
    obs.correct(FeatureFrame(np.arange(N_POINTS), obs.camera.project(g, obs.points_o), 0.0))
    V = np.array([0.2, 0.1, -0.3, 0.1, 0.05, -0.2])
    dt = 1e-5
    before = obs.g_co.copy()
    obs.predict(V, dt)
    body_rate = se3_log(inverse(before) @ obs.g_co) / dt
    explained = -adjoint_apply(obs.g_co, body_rate)
    est = obs.estimate(V)
    V_est = np.concatenate([est.v, est.omega])
    assert np.linalg.norm(V_est - V) > 0.05  # the correction is visible in the estimate
    np.testing.assert_allclose(
        V_est, explained, atol=1e-4 * float(np.linalg.norm(V_est - V)) + 1e-9
    )


def test_a_frame_of_collinear_points_is_measured_by_least_squares() -> None:
    """Points on the object's x axis leave the rotation about it unobservable (a zero column
    of J, rank 5, JᵀJ exactly singular): the 6x6 solve fails and the error is lstsq's
    minimum-norm solution."""
    g = true_pose()
    line = np.array([[x, 0.0, 0.0] for x in (-0.2, -0.1, 0.0, 0.1, 0.2)])
    obs = VisualMotionObserver(make_camera(), line, np.full(6, 5.0), g @ inverse(initial_error()))
    cam = obs.camera
    pixels = cam.project(g, line)
    predicted, J = cam.features_and_jacobian(obs.g_co, line)
    assert np.linalg.matrix_rank(J) == 5
    assert obs.correct(FeatureFrame(np.arange(len(line)), pixels, 0.0)) is True
    expected = np.linalg.lstsq(J, pixels.reshape(-1) - predicted, rcond=None)[0]
    np.testing.assert_allclose(obs.error, expected, rtol=1e-9, atol=1e-12)


def test_the_measured_error_is_the_least_squares_solution() -> None:
    g = true_pose()
    obs = make_observer(g, gain=5.0)
    cam, pts = obs.camera, obs.points_o
    pixels = cam.project(g, pts)
    predicted, J = cam.features_and_jacobian(obs.g_co, pts)
    assert obs.correct(FeatureFrame(np.arange(N_POINTS), pixels, 0.0))
    expected = np.linalg.lstsq(J, pixels.reshape(-1) - predicted, rcond=None)[0]
    np.testing.assert_allclose(obs.error, expected, rtol=1e-9, atol=1e-15)
