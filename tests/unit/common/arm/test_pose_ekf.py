"""Object pose EKF of paper B: Jacobians, convergence, and the benefit of contact under
camera miscalibration.

Scene (world = robot base): a planar object with the surface z_o = 0 (outward normal +z_o),
origin at [0.7, 0.1, 0.05] m, yawed 0.3 rad; 8 landmarks at the corners of a 22 x 18 cm and a
14 x 10 cm rectangle on the surface; a 640x480 camera (f = 800 px) 0.9 m from the object,
its optical axis 45° from the surface normal. Features at 26 Hz (T_s = 38 ms).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from zenoh_teleop.common.arm.pose_ekf import (
    ContactMeasurement,
    ObjectPoseEkf,
    PoseEkfError,
    PoseEkfSpec,
    PoseEkfSpecError,
    contact_residual_model,
    delta_model,
    feature_model,
    normal_model,
    pose_from_state,
    process_model,
    state_from_pose,
)
from zenoh_teleop.common.math.geometry import hat, inverse, make_pose, so3_exp, so3_log
from zenoh_teleop.common.math.quaternion import quat_from_rotvec
from zenoh_teleop.common.vision.camera import PinholeCamera

Array = NDArray[np.float64]

CAMERA = PinholeCamera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, width=640, height=480)
LANDMARKS = np.array(
    [[sx * 0.11, sy * 0.09, 0.0] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    + [[sx * 0.07, sy * 0.05, 0.0] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
)
NORMAL_O = np.array([0.0, 0.0, 1.0])
G_WO = make_pose(so3_exp(np.array([0.0, 0.0, 0.3])), np.array([0.7, 0.1, 0.05]))
TIP_O = np.array([0.02, -0.03, 0.0])  # contact point on the surface, object frame
IDS = np.arange(LANDMARKS.shape[0])


def look_at(eye: Array, target: Array) -> Array:
    """OpenCV camera pose g_wc at ``eye`` looking at ``target`` (world z roughly up)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    return make_pose(np.column_stack([x, np.cross(z, x), z]), eye)


def camera_pose(tilt_deg: float = 45.0, dist_m: float = 0.9) -> Array:
    a = math.radians(tilt_deg)
    eye = G_WO[:3, 3] + dist_m * np.array([-math.sin(a), 0.0, math.cos(a)])
    return look_at(eye, G_WO[:3, 3])


G_WC = camera_pose()


def perturbed_pose(rng: np.random.Generator, dp_m: float, dtheta_deg: float) -> Array:
    d = rng.normal(size=3)
    ax = rng.normal(size=3)
    R = so3_exp(ax / np.linalg.norm(ax) * math.radians(dtheta_deg)) @ G_WO[:3, :3]
    return make_pose(R, G_WO[:3, 3] + d / np.linalg.norm(d) * dp_m)


def make_filter(
    seed: int, g_wc_told: Array = G_WC, camera_told: PinholeCamera = CAMERA
) -> ObjectPoseEkf:
    g0 = perturbed_pose(np.random.default_rng(seed + 1000), 0.02, 5.0)
    return ObjectPoseEkf(
        PoseEkfSpec(), LANDMARKS, NORMAL_O, camera_told, g_wc_told, state_from_pose(g0)
    )


def true_features(g_wc_true: Array = G_WC) -> Array:
    return CAMERA.project(inverse(g_wc_true) @ G_WO, LANDMARKS)


def contact_sample(rng: np.random.Generator, n_std: float, tip_std_m: float) -> ContactMeasurement:
    n_true = G_WO[:3, :3] @ NORMAL_O
    tip = G_WO[:3, :3] @ TIP_O + G_WO[:3, 3]
    force = 30.0 * (n_true + rng.normal(scale=n_std, size=3))  # N, object on the tip
    return ContactMeasurement(force_w=force, tip_w=tip + rng.normal(scale=tip_std_m, size=3))


def run(
    ekf: ObjectPoseEkf,
    steps: int,
    seed: int,
    *,
    contact: bool,
    g_wc_true: Array = G_WC,
    px_std: float = 0.5,
) -> list[Array]:
    """Run predict/update; returns the states after each update."""
    rng = np.random.default_rng(seed)
    f_true = true_features(g_wc_true)
    states = []
    for _ in range(steps):
        ekf.predict()
        c = contact_sample(rng, 0.01, 5e-4) if contact else None
        ekf.update(f_true + rng.normal(scale=px_std, size=f_true.shape), IDS, c)
        states.append(ekf.state)
    return states


def pose_errors(g: Array) -> tuple[float, float]:
    """Position error (m) and rotation error (deg) against the true pose."""
    dp = float(np.linalg.norm(g[:3, 3] - G_WO[:3, 3]))
    return dp, math.degrees(float(np.linalg.norm(so3_log(G_WO[:3, :3].T @ g[:3, :3]))))


def normal_offset_error(w: Array) -> float:
    """Signed distance (m) from the true contact point to the estimated plane."""
    n, _ = normal_model(w, NORMAL_O)
    tip = G_WO[:3, :3] @ TIP_O + G_WO[:3, 3]
    return float(n @ (tip - w[0:3]))


def random_state(seed: int) -> Array:
    rng = np.random.default_rng(seed)
    g = perturbed_pose(rng, 0.05, 20.0)
    return state_from_pose(g, rng.normal(scale=0.1, size=3), rng.normal(scale=0.5, size=3))


def numeric_jacobian(fun: Callable[[Array], Any], w: Array, eps: float = 1e-7) -> Array:
    cols = []
    for j in range(w.size):
        d = np.zeros_like(w)
        d[j] = eps
        cols.append((np.atleast_1d(fun(w + d)) - np.atleast_1d(fun(w - d))) / (2 * eps))
    return np.column_stack(cols)


def value_of(model: Callable[[Array], tuple[Any, Array]]) -> Callable[[Array], Any]:
    """The prediction of a ``(value, Jacobian)`` model, for finite differences."""
    return lambda x: model(x)[0]


# -- 1. convergence --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_converges_to_1mm_and_0p2deg_from_2cm_5deg_with_noisy_features(seed: int) -> None:
    ekf = make_filter(seed)
    assert pose_errors(ekf.pose)[0] == pytest.approx(0.02)
    states = run(ekf, 300, seed, contact=False)  # 11.4 s of 26 Hz frames
    for w in states[-25:]:
        dp, dth = pose_errors(pose_from_state(w))
        assert dp < 1e-3
        assert dth < 0.2
    stats = ekf.innovation_stats
    assert stats.dof == 16 and stats.features_used == 8 and not stats.contact_used
    # 0.5 px noise against R_f = 2.5 px²: the NIS sits well below its dof
    assert 0.5 < stats.nis < 16.0


# -- 2. Jacobians ----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_feature_jacobian_matches_finite_differences(seed: int) -> None:
    w = random_state(seed)
    g_cw = inverse(G_WC)
    _, H = feature_model(w, LANDMARKS, CAMERA, g_cw)
    num = numeric_jacobian(lambda x: feature_model(x, LANDMARKS, CAMERA, g_cw)[0], w)
    assert np.allclose(H, num, rtol=1e-5, atol=1e-4)  # px per unit state
    assert np.allclose(H[:, 7:], 0.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_normal_delta_and_residual_jacobians_match_finite_differences(seed: int) -> None:
    w = random_state(seed)
    tip = np.array([0.6, -0.2, 0.1])
    models: list[Callable[[Array], tuple[Any, Array]]] = [
        lambda x: normal_model(x, NORMAL_O),
        lambda x: delta_model(x, NORMAL_O, 0.013),
        lambda x: contact_residual_model(x, NORMAL_O, tip, 0.013),
    ]
    for model in models:
        _, H = model(w)
        assert np.allclose(np.atleast_2d(H), numeric_jacobian(value_of(model), w), atol=1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_process_jacobian_matches_finite_differences(seed: int) -> None:
    w = random_state(seed)
    for dt in (0.038, 0.5, 1e-4):
        _, F = process_model(w, dt)
        num = numeric_jacobian(functools.partial(lambda x, t: process_model(x, t)[0], t=dt), w)
        assert np.allclose(F, num, atol=1e-7)


def test_delta_jacobian_is_the_papers_eq_18_on_the_plane() -> None:
    w = random_state(5)
    g = pose_from_state(w)
    n = g[:3, :3] @ NORMAL_O
    o = w[0:3]
    p_q = g[:3, :3] @ np.array([0.05, 0.08, 0.0]) + o  # tip on the plane z_o = 0
    # eq. 18 w.r.t. [ȯ; ω] (world): [n_hᵀ, p_qᵀ(-S(n_h)) - n_hᵀ S(p_q - o)]
    paper = np.concatenate([n, -p_q @ hat(n) - n @ hat(p_q - o)])
    _, H = delta_model(w, NORMAL_O)
    # q̇ = ½ [0; ω] ⊗ q maps a world rate into the quaternion
    q = w[3:7]
    dq_domega = 0.5 * np.array(
        [[-q[1], -q[2], -q[3]], [q[0], q[3], -q[2]], [-q[3], q[0], q[1]], [q[2], -q[1], q[0]]]
    )
    ours = np.concatenate([H[0:3], H[3:7] @ dq_domega])
    assert np.allclose(ours, paper, atol=1e-12)


def test_decorrelated_contact_update_equals_the_papers_pair_with_correlated_noise() -> None:
    ekf = make_filter(3)
    run(ekf, 5, 3, contact=False)
    ekf.predict()
    w, P = ekf.state, ekf.covariance
    c = contact_sample(np.random.default_rng(9), 0.01, 5e-4)
    spec = ekf.spec
    # the paper's measurement pair (n_h, δ = n_hᵀ p_q) with the noise δ inherits from n_h
    n_h = c.force_w / np.linalg.norm(c.force_w)
    n_pred, Hn = normal_model(w, NORMAL_O)
    d_pred, Hd = delta_model(w, NORMAL_O)
    p = c.tip_w
    nu = np.concatenate([n_h - n_pred, [n_h @ p - d_pred]])
    H = np.vstack([Hn, Hd])
    R = np.zeros((4, 4))
    R[:3, :3] = spec.normal_variance * np.eye(3)
    R[:3, 3] = R[3, :3] = spec.normal_variance * p
    R[3, 3] = spec.delta_variance_m2 + spec.normal_variance * (p @ p)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    w_expected = w + K @ nu
    w_expected[3:7] /= np.linalg.norm(w_expected[3:7])
    stats = ekf.update(contact=c)
    assert stats.contact_used and stats.dof == 4
    assert stats.nis == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-6)
    assert np.allclose(ekf.state, w_expected, atol=1e-10)


# -- 3. camera calibration errors: contact removes the plane's offset bias ---------------------

CALIBRATION_ERRORS = {
    # the camera pose the filter is told: 3 mm along the optical axis and -0.3° about camera x
    "pose": (
        G_WC @ make_pose(so3_exp(np.radians([-0.3, 0.0, 0.0])), np.array([0, 0, 0.003])),
        CAMERA,
    ),
    # the focal length the filter is told: 1.5 % too long
    "focal": (G_WC, CAMERA.with_calibration_error(0.015)),
}


@pytest.mark.parametrize("case", sorted(CALIBRATION_ERRORS))
@pytest.mark.parametrize("seed", [0, 1])
def test_contact_measurements_remove_the_plane_offset_bias_of_a_miscalibrated_camera(
    case: str, seed: int
) -> None:
    g_wc_told, camera_told = CALIBRATION_ERRORS[case]
    biases = {}
    for contact in (False, True):
        ekf = make_filter(seed, g_wc_told, camera_told)
        states = run(ekf, 400, seed, contact=contact)
        # the bias: the normal-offset error averaged over the last 2 s
        biases[contact] = float(np.mean([normal_offset_error(w) for w in states[-52:]]))
        assert np.linalg.norm(ekf.state[3:7]) == pytest.approx(1.0, abs=1e-12)
    vision, fused = abs(biases[False]), abs(biases[True])
    assert vision >= 1e-3
    assert fused * 3.0 <= vision
    assert fused * 10.0 <= vision  # the aim; figures in the module's report


# -- 4. robustness ---------------------------------------------------------------------------


def test_non_finite_measurements_are_skipped_and_counted_without_touching_the_state() -> None:
    ekf = make_filter(0)
    run(ekf, 3, 0, contact=False)
    w, P = ekf.state, ekf.covariance
    f = true_features()
    bad = f.copy()
    bad[:] = np.nan
    stats = ekf.update(bad, IDS)
    assert stats.features_rejected == 8 and stats.dof == 0
    nan_contact = ContactMeasurement(np.array([0.0, np.nan, 30.0]), np.zeros(3))
    inf_tip = ContactMeasurement(np.array([0.0, 0.0, 30.0]), np.array([np.inf, 0.0, 0.0]))
    no_force = ContactMeasurement(np.array([0.0, 0.0, 0.1]), np.zeros(3))
    for c in (nan_contact, inf_tip, no_force):
        stats = ekf.update(contact=c)
        assert stats.contact_rejected and not stats.contact_used and stats.dof == 0
    assert np.array_equal(ekf.state, w) and np.array_equal(ekf.covariance, P)
    assert ekf.rejected_features == 8 and ekf.rejected_contacts == 3
    # one bad point among good ones: only that point is skipped
    partial = f.copy()
    partial[2, 1] = np.inf
    stats = ekf.update(partial, IDS, nan_contact)
    assert stats.features_used == 7 and stats.features_rejected == 1 and stats.dof == 14
    assert ekf.rejected_features == 9 and ekf.rejected_contacts == 4
    assert np.linalg.norm(ekf.state[3:7]) == pytest.approx(1.0, abs=1e-12)


def test_quaternion_stays_unit_and_covariance_symmetric_psd_and_tangent() -> None:
    ekf = make_filter(4)
    run(ekf, 200, 4, contact=True)
    w, P = ekf.state, ekf.covariance
    assert np.linalg.norm(w[3:7]) == pytest.approx(1.0, abs=1e-12)
    assert np.array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > -1e-15
    # no variance along q itself: the unit-norm constraint's rank-deficient direction
    assert float(w[3:7] @ P[3:7, 3:7] @ w[3:7]) < 1e-15


def test_subset_of_ids_in_any_order_is_used() -> None:
    ekf = make_filter(2)
    rng = np.random.default_rng(2)
    f_true = true_features()
    ids = np.array([6, 1, 3, 4, 0])
    for _ in range(300):
        ekf.predict()
        stats = ekf.update(f_true[ids] + rng.normal(scale=0.5, size=(5, 2)), ids)
    assert stats.features_used == 5 and stats.dof == 10
    dp, dth = pose_errors(ekf.pose)
    assert dp < 2e-3 and dth < 0.5


def test_prediction_follows_the_constant_velocity_model() -> None:
    v = np.array([0.1, -0.05, 0.02])
    omega = np.array([0.2, -0.1, 0.4])  # world frame
    ekf = ObjectPoseEkf(
        PoseEkfSpec(), LANDMARKS, NORMAL_O, CAMERA, G_WC, state_from_pose(G_WO, v, omega)
    )
    P0 = ekf.covariance
    ekf.predict(0.5)
    g = ekf.pose
    assert np.allclose(g[:3, 3], G_WO[:3, 3] + 0.5 * v, atol=1e-15)
    assert np.allclose(g[:3, :3], so3_exp(0.5 * omega) @ G_WO[:3, :3], atol=1e-12)
    # position uncertainty grows with the velocity's
    assert np.all(np.diag(ekf.covariance)[:3] > np.diag(P0)[:3])
    ekf.predict(0.0)
    assert np.allclose(ekf.pose, g, atol=1e-15)


def test_prepare_changes_nothing_and_a_matching_predict_takes_its_result() -> None:
    rng = np.random.default_rng(7)
    ekf, twin = make_filter(5), make_filter(5)
    f_true = true_features()
    for k in range(40):
        dt = 0.038 + 0.001 * (k % 3)
        w, P = ekf.state, ekf.covariance
        ekf.prepare(dt)
        assert np.array_equal(ekf.state, w) and np.array_equal(ekf.covariance, P)
        ekf.predict(dt)
        twin.predict(dt)
        # the prepared step is the step, to the bit
        assert np.array_equal(ekf.state, twin.state)
        assert np.array_equal(ekf.covariance, twin.covariance)
        px = f_true + rng.normal(scale=0.5, size=f_true.shape)
        c = contact_sample(rng, 0.01, 5e-4) if k % 2 else None
        ids = IDS if k % 5 else IDS[::-1]
        a, b = ekf.update(px[ids], ids, c), twin.update(px[ids], ids, c)
        assert a == b and np.array_equal(ekf.state, twin.state)
        assert np.array_equal(ekf.covariance, twin.covariance)


def test_a_prepared_prediction_is_dropped_by_another_step_or_an_update() -> None:
    ekf, twin = make_filter(6), make_filter(6)
    ekf.prepare(0.038)
    ekf.predict(0.040)  # another step: computed afresh
    twin.predict(0.040)
    assert np.array_equal(ekf.state, twin.state)
    ekf.prepare(0.038)
    ekf.update(true_features(), IDS)  # the state moved: the preparation is stale
    twin.update(true_features(), IDS)
    ekf.predict(0.038)
    twin.predict(0.038)
    assert np.array_equal(ekf.state, twin.state)
    assert np.array_equal(ekf.covariance, twin.covariance)


def test_quaternion_of_the_state_is_normalised_on_construction() -> None:
    x0 = state_from_pose(G_WO)
    x0[3:7] *= 3.0
    ekf = ObjectPoseEkf(PoseEkfSpec(), LANDMARKS, NORMAL_O, CAMERA, G_WC, x0)
    assert np.allclose(ekf.state[3:7], quat_from_rotvec(np.array([0.0, 0.0, 0.3])))


def test_surface_plane_of_the_true_pose_contains_the_landmarks() -> None:
    ekf = ObjectPoseEkf(
        PoseEkfSpec(), LANDMARKS, NORMAL_O, CAMERA, G_WC, state_from_pose(G_WO),
        surface_offset_m=0.0,
    )  # fmt: skip
    n, d = ekf.surface_plane()
    pts_w = LANDMARKS @ G_WO[:3, :3].T + G_WO[:3, 3]
    assert np.allclose(pts_w @ n, d, atol=1e-15)


# -- 5. validation ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"sample_time_s": 0.0}, "sample_time_s"),
        ({"sample_time_s": math.nan}, "sample_time_s"),
        ({"process_noise_diag": (0.0,) * 12}, "process_noise_diag"),
        ({"process_noise_diag": (0.0,) * 12 + (-1.0,)}, "process_noise_diag[12]"),
        ({"feature_variance_px2": 0.0}, "feature_variance_px2"),
        ({"normal_variance": -1.0}, "normal_variance"),
        ({"delta_variance_m2": math.inf}, "delta_variance_m2"),
        ({"initial_orientation_std_rad": 4.0}, "initial_orientation_std_rad"),
        ({"min_contact_force_n": -0.1}, "min_contact_force_n"),
    ],
)
def test_spec_rejects_out_of_range_fields_naming_them(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(PoseEkfSpecError, match=field.replace("[", r"\[")):
        PoseEkfSpec(**kwargs)


def test_caller_errors_raise() -> None:
    ekf = make_filter(0)
    f = true_features()
    with pytest.raises(PoseEkfError, match="ids"):
        ekf.update(f, IDS + 1)
    with pytest.raises(PoseEkfError, match="features_px"):
        ekf.update(f[:3], IDS)
    with pytest.raises(PoseEkfError, match="dt_s"):
        ekf.predict(-0.01)
    with pytest.raises(PoseEkfError, match="x0"):
        ObjectPoseEkf(PoseEkfSpec(), LANDMARKS, NORMAL_O, CAMERA, G_WC, np.zeros(13))


def test_the_work_split_over_ticks_gives_the_same_filter_to_the_bit() -> None:
    rng = np.random.default_rng(8)
    ekf, twin = make_filter(5), make_filter(5)
    f_true = true_features()
    for k in range(30):
        dt = 0.038 + 0.001 * (k % 3)
        ekf.prepare_prediction(dt)  # two ticks before the frame
        assert ekf.prepare_linearization()  # the tick before
        ekf.predict(dt)
        twin.predict(dt)
        px = f_true + rng.normal(scale=0.5, size=f_true.shape)
        c = contact_sample(rng, 0.01, 5e-4) if k % 2 else None
        a, b = ekf.update(px, IDS, c), twin.update(px, IDS, c)
        # the state is there at once; the covariance after finish_update (or any read of it)
        assert a == b and np.array_equal(ekf.state, twin.state)
        if k % 3:
            assert ekf.finish_update()
            assert not ekf.finish_update()
        assert np.array_equal(ekf.covariance, twin.covariance)
    assert not make_filter(5).prepare_linearization()  # nothing prepared
