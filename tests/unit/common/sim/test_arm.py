"""Tests of paper B's arm world: dynamics model, kinematics, F/T sensor, contact, camera."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pybullet_data
import pytest

from zenoh_teleop.common.arm.ft_sensor import FtNoise, compensate_tool_weight, transform_wrench
from zenoh_teleop.common.math.geometry import inverse, make_pose, so3_exp, so3_log
from zenoh_teleop.common.sim.arm import (
    DOF,
    IIWA_JOINT_LIMITS_RAD,
    ArmSpecError,
    ArmWorld,
    ArmWorldSpec,
    CameraSpec,
    SurfaceSpec,
    ToolSpec,
    look_at_pose,
)

QUIET = FtNoise()  # ideal sensor
BASES = [(0.0, (0.0, 0.0, 0.0)), (0.7, (0.1, -0.2, 0.05))]


def world(spec: ArmWorldSpec | None = None, seed: int = 0) -> ArmWorld:
    return ArmWorld(spec if spec is not None else ArmWorldSpec(), np.random.default_rng(seed))


def random_joints(rng: np.random.Generator) -> np.ndarray:
    limits = np.array(IIWA_JOINT_LIMITS_RAD)
    return rng.uniform(-0.8, 0.8, size=DOF) * limits


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


# ------------------------------------------------------------------ specification


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: ArmWorldSpec(physics_hz=50.0), "physics_hz"),
        (lambda: ArmWorldSpec(robot="franka_panda"), "robot"),
        (lambda: ArmWorldSpec(initial_joints_rad=(0.0, 2.5, 0, 0, 0, 0, 0)), "initial_joints"),
        (lambda: ArmWorldSpec(initial_joints_rad=(0.0,) * 6), "initial_joints_rad"),
        (lambda: ArmWorldSpec(joint_damping_nms=-1.0), "joint_damping_nms"),
        (lambda: ToolSpec(com_m=0.2), "tool.com_m"),
        (lambda: ToolSpec(mass_kg=float("nan")), "tool.mass_kg"),
        (lambda: SurfaceSpec(stiffness_npm=0.0), "surface.stiffness_npm"),
        (lambda: SurfaceSpec(friction=-0.1), "surface.friction"),
        (lambda: SurfaceSpec(landmarks_o=((0.0, 0.0, 0.01),) * 8), "surface.landmarks_o"),
        (lambda: SurfaceSpec(landmarks_o=((0.0, 0.0, 0.0),) * 3), "surface.landmarks_o"),
        (lambda: CameraSpec(width_px=0), "camera.width_px"),
        (lambda: CameraSpec(look_at_m=(1.25, -0.45, 0.85)), "camera.look_at_m"),
        (lambda: CameraSpec(focal_error_rel=0.9), "camera.focal_error_rel"),
    ],
)
def test_spec_errors_name_the_field_and_the_range(make: object, field: str) -> None:
    with pytest.raises(ArmSpecError, match=field) as info:
        make()  # type: ignore[operator]
    assert "must" in str(info.value)


def test_spec_accepts_lists_from_a_config_file() -> None:
    spec = ArmWorldSpec(base_position_m=[0.0, 0.1, 0.0], initial_joints_rad=[0.1] * 7)  # type: ignore[arg-type]
    assert spec.base_position_m == (0.0, 0.1, 0.0)
    assert spec.initial_joints_rad == (0.1,) * 7
    hash(spec)  # frozen and hashable


# ------------------------------------------------------------------ dynamics


@pytest.mark.parametrize(("yaw", "base"), BASES)
def test_gravity_torques_hold_the_arm_still(yaw: float, base: tuple[float, float, float]) -> None:
    spec = ArmWorldSpec(base_yaw_rad=yaw, base_position_m=base, ft_noise=QUIET)
    with world(spec) as w:
        q0 = w.joint_positions().copy()
        for _ in range(1000):  # 1 s
            w.set_joint_torques(w.gravity_torques())
            w.step()
        assert w.time_s == pytest.approx(1.0)
        assert np.max(np.abs(w.joint_positions() - q0)) < 1e-9
        assert np.max(np.abs(w.joint_velocities())) < 1e-9
        # the same second without compensation: the arm falls (so the check above can fail)
        w.set_joint_torques(np.zeros(DOF))
        w.step(1000)
        assert np.max(np.abs(w.joint_positions() - q0)) > 0.05


def test_one_step_obeys_the_documented_joint_space_dynamics() -> None:
    rng = np.random.default_rng(11)
    spec = ArmWorldSpec(joint_damping_nms=0.5, ft_noise=QUIET)
    with world(spec) as w:
        for _ in range(3):
            q0, qd0 = random_joints(rng), rng.uniform(-1.0, 1.0, DOF)
            tau = rng.uniform(-5.0, 5.0, DOF)
            w.reset_joints(q0, qd0)
            M, n = w.mass_matrix().copy(), w.bias_torques().copy()
            w.set_joint_torques(tau)
            w.step()
            qdd = (w.joint_velocities() - qd0) / w.dt_s
            residual = M @ qdd + n + spec.joint_damping_nms * qd0 - tau
            assert np.max(np.abs(residual)) < 1e-8
            # semi-implicit Euler: positions advance with the new velocities
            np.testing.assert_allclose(
                w.joint_positions(), q0 + w.dt_s * w.joint_velocities(), atol=1e-14
            )


def test_mass_matrix_is_symmetric_positive_definite() -> None:
    rng = np.random.default_rng(12)
    with world() as w:
        for _ in range(10):
            w.reset_joints(random_joints(rng))
            M = w.mass_matrix()
            np.testing.assert_allclose(M, M.T, atol=1e-12)
            assert np.min(np.linalg.eigvalsh(M)) > 1e-4
            assert not M.flags.writeable  # cached results are read-only


# ------------------------------------------------------------------ kinematics


@pytest.mark.parametrize(("yaw", "base"), BASES)
def test_jacobian_matches_finite_differences_of_the_tool_pose(
    yaw: float, base: tuple[float, float, float]
) -> None:
    rng = np.random.default_rng(13)
    h = 1e-6
    with world(ArmWorldSpec(base_yaw_rad=yaw, base_position_m=base)) as w:
        for _ in range(3):
            q = random_joints(rng)
            w.reset_joints(q)
            J = w.tool_jacobian().copy()
            fd = np.zeros((6, DOF))
            for i in range(DOF):
                dq = np.zeros(DOF)
                dq[i] = h
                w.reset_joints(q + dq)
                gp = w.tool_pose().copy()
                w.reset_joints(q - dq)
                gm = w.tool_pose().copy()
                fd[:3, i] = (gp[:3, 3] - gm[:3, 3]) / (2 * h)
                fd[3:, i] = so3_log(gp[:3, :3] @ gm[:3, :3].T) / (2 * h)
            np.testing.assert_allclose(J, fd, atol=1e-7)


def test_tool_twist_equals_jacobian_times_joint_rates() -> None:
    rng = np.random.default_rng(14)
    with world(ArmWorldSpec(base_yaw_rad=-0.4)) as w:
        q, qd = random_joints(rng), rng.uniform(-1.0, 1.0, DOF)
        w.reset_joints(q, qd)
        np.testing.assert_allclose(w.tool_twist(), w.tool_jacobian() @ qd, atol=1e-12)


def test_jdot_qdot_is_the_tip_acceleration_at_zero_joint_acceleration() -> None:
    rng = np.random.default_rng(15)
    with world(ArmWorldSpec(base_yaw_rad=0.3)) as w:
        q0, v = random_joints(rng), rng.uniform(-1.0, 1.0, DOF)
        w.reset_joints(q0, v)
        a = w.jdot_qdot().copy()

        def pose(t: float) -> np.ndarray:  # along q(t) = q0 + t v, i.e. q̈ = 0
            w.reset_joints(q0 + t * v)
            return w.tool_pose().copy()

        h, d = 1e-3, 1e-4
        p = [pose(t)[:3, 3] for t in (-h, 0.0, h)]
        accel = (p[0] - 2 * p[1] + p[2]) / h**2

        def omega(t: float) -> np.ndarray:
            return so3_log(pose(t + d)[:3, :3] @ pose(t - d)[:3, :3].T) / (2 * d)

        alpha = (omega(h) - omega(-h)) / (2 * h)
        np.testing.assert_allclose(a[:3], accel, atol=1e-4)
        np.testing.assert_allclose(a[3:], alpha, atol=1e-4)
        assert np.linalg.norm(a) > 0.1  # a non-trivial case
        w.reset_joints(q0)
        np.testing.assert_array_equal(w.jdot_qdot(), np.zeros(6))


def test_default_pose_points_the_tool_down_above_the_surface() -> None:
    with world() as w:
        g_wt, g_wo = w.tool_pose(), w.surface_pose()
        np.testing.assert_allclose(g_wt[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
        np.testing.assert_allclose(g_wt[:3, 3], g_wo[:3, 3] + [0.0, 0.0, 0.05], atol=1e-8)
        g_ws = w.sensor_pose()
        np.testing.assert_allclose(inverse(g_ws) @ g_wt, make_pose(np.eye(3), [0, 0, 0.1]),
                                   atol=1e-12)  # fmt: skip
        state = w.contact_state()
        assert not state.in_contact and state.normal_force_n == 0.0


def test_link_capsules_enclose_every_mesh_vertex() -> None:
    mesh_dir = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "meshes"
    vertices = []
    for i in range(8):
        lines = (mesh_dir / f"link_{i}.obj").read_text().splitlines()
        vertices.append(np.array([[float(x) for x in s.split()[1:4]] for s in lines
                                  if s.startswith("v ")]))  # fmt: skip
    capsule_of_link = [0, 0, 1, 1, 2, 2, 3, 3]
    rng = np.random.default_rng(16)
    spec = ArmWorldSpec(base_yaw_rad=0.5, base_position_m=(0.2, 0.1, 0.0))
    with world(spec) as w:
        for _ in range(3):
            w.reset_joints(random_joints(rng))
            capsules = w.link_capsules()
            assert len(capsules) == 5
            for (_, b, _), (a, _, _) in itertools.pairwise(capsules):
                np.testing.assert_allclose(a, b)  # a connected chain
            np.testing.assert_allclose(capsules[-1][1], w.tool_pose()[:3, 3])
            largest = [0.0] * 4
            for i, verts in enumerate(vertices):
                if i == 0:
                    R = so3_exp(np.array([0.0, 0.0, 0.5]))
                    pos = np.array(spec.base_position_m)
                else:
                    ls = w.client.getLinkState(w.robot_id, i - 1, computeForwardKinematics=1)
                    R = np.array(w.client.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
                    pos = np.array(ls[4])
                a, b, r = capsules[capsule_of_link[i]]
                dist = segment_distance(verts @ R.T + pos, a, b)
                assert dist.max() <= r + 1e-5, f"link_{i}: {dist.max():.4f} > {r}"
                largest[capsule_of_link[i]] = max(largest[capsule_of_link[i]], dist.max())
            # and no radius is needlessly large
            np.testing.assert_allclose(largest, [c[2] for c in capsules[:4]], atol=1e-3)


# ------------------------------------------------------------------ F/T sensor


def test_weight_compensated_reading_is_zero_at_any_static_orientation() -> None:
    rng = np.random.default_rng(17)
    spec = ArmWorldSpec(ft_noise=QUIET, tool=ToolSpec(mass_kg=0.45, com_m=0.04))
    with world(spec) as w:
        assert np.array_equal(w.ft_exact(), np.zeros(6))  # nothing measured before a step
        for _ in range(6):
            w.reset_joints(random_joints(rng))
            t0 = w.time_s
            w.settle()  # one step against gravity
            assert w.time_s == pytest.approx(t0 + w.dt_s)
            R_ws = w.sensor_pose()[:3, :3]
            raw = w.ft_exact()
            assert np.linalg.norm(raw[:3]) == pytest.approx(0.45 * 9.81, rel=1e-6)
            # the reading is the tool's weight in the sensor frame (pulls along world -z)
            np.testing.assert_allclose(R_ws @ raw[:3], [0.0, 0.0, -0.45 * 9.81], atol=1e-6)
            comp = compensate_tool_weight(raw, R_ws, w.tool_load, spec.gravity_w)
            np.testing.assert_allclose(comp, np.zeros(6), atol=1e-6)


def test_ft_raw_adds_bias_and_one_noise_sample_per_step() -> None:
    bias = (0.5, -0.3, 0.2, 0.01, 0.02, -0.03)
    spec = ArmWorldSpec(ft_noise=FtNoise(force_std_n=0.2, torque_std_nm=0.01, bias=bias))
    with world(spec, seed=5) as w, world(spec, seed=5) as twin:
        errors = []
        for _ in range(400):
            for x in (w, twin):
                x.set_joint_torques(x.gravity_torques())
                x.step()
            first = w.ft_raw().copy()
            np.testing.assert_array_equal(w.ft_raw(), first)  # same sample within a step
            np.testing.assert_array_equal(twin.ft_raw(), first)  # seeded
            errors.append(first - w.ft_exact())
        errors_arr = np.array(errors)
        np.testing.assert_allclose(errors_arr.mean(axis=0), bias, atol=0.03)
        np.testing.assert_allclose(errors_arr.std(axis=0), [0.2] * 3 + [0.01] * 3, rtol=0.15)


def press(w: ArmWorld, force_n: float, steps: int) -> dict[str, float]:
    """Push the tip straight down with ``force_n`` (a Cartesian ``Jᵀ F`` law holding x, y and
    the orientation) and return means over the last 200 steps: F/T normal force ``ft`` and
    moment about the tip (weight-compensated), true ``contact`` force, penetration ``pen``,
    geometric ``depth`` of the tip below the surface."""
    g0 = w.tool_pose().copy()
    R_d, xy_d = g0[:3, :3], g0[:2, 3]
    normal = w.surface_pose()[:3, 2]
    origin = w.surface_pose()[:3, 3]
    log: dict[str, list[float]] = {"ft": [], "contact": [], "pen": [], "depth": []}
    moments = []
    g_st = make_pose(np.eye(3), [0.0, 0.0, w.spec.tool.length_m])  # tip in the sensor frame
    for k in range(steps):
        g, J, M = w.tool_pose(), w.tool_jacobian(), w.mass_matrix()
        qd = w.joint_velocities()
        v = J @ qd
        R = g[:3, :3]
        e_rot = 0.5 * sum(np.cross(R[:, i], R_d[:, i]) for i in range(3))
        ramp = min(1.0, k / 300.0)  # a step would cause an impact spike
        f = np.concatenate(
            [1000.0 * (xy_d - g[:2, 3]) - 60.0 * v[:2], [-force_n * ramp - 200.0 * v[2]],
             5.0 * e_rot - 0.3 * v[3:]]
        )  # fmt: skip
        w.set_joint_torques(w.bias_torques() + J.T @ f - 5.0 * np.diag(M) * qd)
        w.step()
        if k >= steps - 200:
            g_ws = w.sensor_pose()
            h_s = compensate_tool_weight(w.ft_raw(), g_ws[:3, :3], w.tool_load, w.spec.gravity_w)
            state = w.contact_state()
            log["ft"].append(float(normal @ (g_ws[:3, :3] @ h_s[:3])))
            moments.append(transform_wrench(h_s, g_st)[3:])
            log["contact"].append(state.normal_force_n)
            log["pen"].append(state.penetration_m)
            log["depth"].append(float(-normal @ (w.tool_pose()[:3, 3] - origin)))
    means = {key: float(np.mean(values)) for key, values in log.items()}
    means["moment"] = float(np.linalg.norm(np.mean(moments, axis=0)))  # about the tip (N m)
    return means


def test_pressing_the_tip_gives_the_force_and_the_configured_stiffness() -> None:
    force = 50.0
    with world() as w:  # default spec: 46000 N/m, F/T noise on
        k = w.spec.surface.stiffness_npm
        result = press(w, force, 2000)
        state = w.contact_state()
        assert state.in_contact and state.other_links_touching == 0
        np.testing.assert_allclose(state.normal_w, [0.0, 0.0, 1.0])
    # the compensated F/T normal force (environment on the tool, out of the surface)
    assert result["ft"] == pytest.approx(force, rel=0.05)
    assert result["moment"] < 5e-3  # a frictionless point contact: no moment about the tip
    assert result["contact"] == pytest.approx(force, rel=0.01)
    # the reported penetration is the tip's geometric depth below the surface
    assert result["depth"] == pytest.approx(result["pen"], rel=1e-3)
    k_secant = result["contact"] / result["pen"]
    print(f"\nF = {force} N: F/T normal {result['ft']:.3f} N, penetration "
          f"{result['pen'] * 1e3:.4f} mm, F/δ = {k_secant:.0f} N/m")  # fmt: skip
    assert k_secant == pytest.approx(k, rel=0.01)


def test_contact_force_is_the_configured_stiffness_times_the_penetration() -> None:
    # the surface 1 mm below the tip: contact within a few steps, settled in 0.8 s
    surface = SurfaceSpec(stiffness_npm=20000.0, position_m=(0.55, 0.0, 0.249))
    spec = ArmWorldSpec(ft_noise=QUIET, surface=surface)
    forces, pens = [], []
    for force in (10.0, 40.0, 80.0):
        with world(spec) as w:
            result = press(w, force, 800)
        forces.append(result["contact"])
        pens.append(result["pen"])
    slope, intercept = np.polyfit(pens, forces, 1)
    offset = -intercept / slope
    print(f"\nk = 20000 N/m: measured slope {slope:.1f} N/m, offset {offset * 1e6:.3f} µm")
    assert slope == pytest.approx(20000.0, rel=1e-3)
    assert abs(offset) < 0.5e-6


def test_a_tilted_surface_is_placed_where_the_spec_says() -> None:
    surface = SurfaceSpec(rotvec_rad=(0.2, -0.1, 0.3), position_m=(0.5, 0.1, 0.15))
    with world(ArmWorldSpec(surface=surface)) as w:
        pos, orn = w.client.getBasePositionAndOrientation(w.surface_id)
        R = np.array(w.client.getMatrixFromQuaternion(orn)).reshape(3, 3)
        g_wo = w.surface_pose()
        np.testing.assert_allclose(R, g_wo[:3, :3], atol=1e-7)
        np.testing.assert_allclose(pos, g_wo[:3, 3], atol=1e-7)
        np.testing.assert_allclose(g_wo[:3, :3], so3_exp(np.array([0.2, -0.1, 0.3])))
        np.testing.assert_allclose(w.contact_state().normal_w, g_wo[:3, 2])


# ------------------------------------------------------------------ camera


def test_landmark_features_are_the_pinhole_projection_through_the_true_camera() -> None:
    spec = ArmWorldSpec(camera=CameraSpec(pixel_noise_px=0.0))
    with world(spec) as w:
        pixels, ids = w.landmark_features(np.random.default_rng(0))
        np.testing.assert_array_equal(ids, np.arange(8))
        g_co = inverse(w.camera_pose_true()) @ w.surface_pose()
        np.testing.assert_allclose(pixels, w.camera_true.project(g_co, w.landmarks_o), atol=1e-9)
        # the camera looks at the surface: the landmarks land near the image centre
        cam = w.camera_true
        assert np.all(np.abs(pixels - [cam.cx, cam.cy]) < 0.4 * cam.height)
        z_c = w.camera_pose_true()[:3, 2]
        look = np.array(spec.camera.look_at_m) - np.array(spec.camera.position_m)
        np.testing.assert_allclose(z_c, look / np.linalg.norm(look))


def test_landmark_features_are_fresh_arrays_every_frame() -> None:
    # the noise-free projection is computed once (camera and surface are fixed): what the
    # caller is handed must not alias it
    spec = ArmWorldSpec(camera=CameraSpec(pixel_noise_px=0.0))
    with world(spec) as w:
        first, ids = w.landmark_features(np.random.default_rng(0))
        expected, expected_ids = first.copy(), ids.copy()
        first[:] = -1.0
        ids[:] = 0
        again, ids_again = w.landmark_features(np.random.default_rng(0))
        np.testing.assert_array_equal(again, expected)
        np.testing.assert_array_equal(ids_again, expected_ids)
        assert again.flags.writeable and ids_again.flags.writeable
    with world(ArmWorldSpec(camera=CameraSpec(pixel_noise_px=0.5))) as w:
        a = [w.landmark_features(np.random.default_rng(3))[0] for _ in range(2)]
        np.testing.assert_array_equal(a[0], a[1])  # the noise is the rng's only


@pytest.mark.parametrize(
    ("eye", "target"),
    [((1.25, -0.45, 0.85), (0.55, 0.0, 0.2)), ((0.55, 0.0, 1.2), (0.55, 0.0, 0.2))],
)
def test_look_at_pose_is_a_proper_camera_frame(eye: tuple, target: tuple) -> None:
    g = look_at_pose(np.array(eye), np.array(target))
    R = g[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(g[:3, 3], eye)
    # the target lies on the optical axis, in front of the camera
    p_c = inverse(g) @ np.array([*target, 1.0])
    np.testing.assert_allclose(p_c[:2], [0.0, 0.0], atol=1e-12)
    assert p_c[2] > 0.0
    if eye[2] > target[2] and not np.allclose(eye[:2], target[:2]):
        assert R[2, 0] == pytest.approx(0.0, abs=1e-12)  # image x horizontal
        assert R[2, 1] < 0.0  # image y points down


def test_landmark_noise_and_out_of_view_points() -> None:
    with world(ArmWorldSpec(camera=CameraSpec(pixel_noise_px=0.7))) as w:
        g_co = inverse(w.camera_pose_true()) @ w.surface_pose()
        exact = w.camera_true.project(g_co, w.landmarks_o)
        rng = np.random.default_rng(1)
        errors = np.concatenate([w.landmark_features(rng)[0] - exact for _ in range(300)])
        assert errors.std() == pytest.approx(0.7, rel=0.05)
    # a narrow field of view centred on one outer landmark: only part of the target is seen
    narrow = CameraSpec(look_at_m=(0.65, 0.08, 0.2), vertical_fov_deg=6.0, pixel_noise_px=0.0)
    with world(ArmWorldSpec(camera=narrow)) as w:
        _, ids = w.landmark_features(np.random.default_rng(0))
        g_co = inverse(w.camera_pose_true()) @ w.surface_pose()
        expected = np.flatnonzero(w.camera_true.in_view(g_co, w.landmarks_o))
        np.testing.assert_array_equal(ids, expected)
        assert 0 in ids and 0 < ids.size < 8
    # looking away: nothing
    away = CameraSpec(look_at_m=(2.0, -2.0, 0.85))
    with world(ArmWorldSpec(camera=away)) as w:
        pixels, ids = w.landmark_features(np.random.default_rng(0))
        assert ids.size == 0 and pixels.shape == (0, 2)


def test_calibration_error_changes_only_the_told_camera() -> None:
    error = {
        "pose_error_translation_m": (0.01, -0.02, 0.005),
        "pose_error_rotvec_rad": (0.01, 0.0, -0.02),
        "focal_error_rel": 0.03,
        "principal_error_px": (4.0, -2.0),
    }
    exact = CameraSpec()
    wrong = dataclasses.replace(exact, **error)  # type: ignore[arg-type]
    with world(ArmWorldSpec(camera=exact)) as a, world(ArmWorldSpec(camera=wrong)) as b:
        np.testing.assert_array_equal(a.camera_pose_true(), b.camera_pose_true())
        assert a.camera_true == b.camera_true
        fa, ia = a.landmark_features(np.random.default_rng(3))
        fb, ib = b.landmark_features(np.random.default_rng(3))
        np.testing.assert_array_equal(fa, fb)
        np.testing.assert_array_equal(ia, ib)
        # without error the estimator is told the truth
        np.testing.assert_array_equal(a.camera_pose_told(), a.camera_pose_true())
        assert a.camera_told == a.camera_true
        # with it, the told pose is the true one moved by the error, in the camera frame
        delta = inverse(b.camera_pose_true()) @ b.camera_pose_told()
        np.testing.assert_allclose(delta[:3, 3], error["pose_error_translation_m"], atol=1e-15)
        np.testing.assert_allclose(so3_log(delta[:3, :3]), error["pose_error_rotvec_rad"],
                                   atol=1e-12)  # fmt: skip
        told, true = b.camera_told, b.camera_true
        assert told.fx == pytest.approx(1.03 * true.fx) and told.fy == pytest.approx(1.03 * true.fy)
        assert (told.cx - true.cx, told.cy - true.cy) == pytest.approx((4.0, -2.0))


# ------------------------------------------------------------------ lifecycle


def test_worlds_are_isolated_and_close_is_idempotent() -> None:
    a, b = world(), world()
    try:
        q_b = b.joint_positions().copy()
        a.set_joint_torques(np.full(DOF, 5.0))
        a.step(50)
        b.step(50)  # b's torques are zero: it only falls under gravity
        assert not np.allclose(a.joint_positions(), b.joint_positions(), atol=1e-3)
        assert np.max(np.abs(b.joint_positions() - q_b)) > 0.0
    finally:
        a.close()
        a.close()
        b.close()
    with pytest.raises(RuntimeError, match="closed"):
        a.step()
    with pytest.raises(RuntimeError, match="closed"):
        a.joint_positions()


def test_bad_torques_are_rejected() -> None:
    with world() as w:
        with pytest.raises(ValueError, match="tau"):
            w.set_joint_torques(np.zeros(6))
        with pytest.raises(ValueError, match="tau"):
            w.set_joint_torques([0.0] * 6 + [float("nan")])
        with pytest.raises(ValueError, match="steps"):
            w.step(-1)


def test_the_tool_quaternion_is_that_of_the_tool_pose() -> None:
    from zenoh_teleop.common.math.quaternion import quat_from_matrix

    rng = np.random.default_rng(5)
    with world() as w:
        for _ in range(5):
            w.reset_joints(random_joints(rng))
            w.step()
            q = w.tool_quaternion()
            assert q[0] >= 0.0 and abs(float(q @ q) - 1.0) < 1e-15
            np.testing.assert_allclose(q, quat_from_matrix(w.tool_pose()[:3, :3]), atol=1e-14)
