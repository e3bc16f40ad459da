"""Tests of the 4-DOF quadrotor PyBullet world: frames, exact rigid-body dynamics, isolation."""

from __future__ import annotations

import math

import numpy as np
import pybullet
import pytest

from zenoh_teleop.common.math.geometry import inverse, make_pose, rotx, rotz, se3_log
from zenoh_teleop.common.sim.quadrotor import (
    CAMERA_LINK,
    QuadrotorSpec,
    QuadrotorSpecError,
    QuadrotorWorld,
)

POINTS_O = np.array(
    [[0.05, 0.05, 0.0], [-0.05, 0.05, 0.0], [-0.05, -0.05, 0.0], [0.05, -0.05, 0.0]]
)
ZERO3 = np.zeros(3)


def g_co(yaw_co: float = 0.0, p_co: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    return make_pose(rotz(yaw_co), np.array(p_co))


def world(
    yaw_co: float = 0.0,
    mass_kg: float = 1.0,
    inertia: tuple[float, float, float] = (1.0, 1.0, 1.0),
    physics_hz: float = 1000.0,
) -> QuadrotorWorld:
    spec = QuadrotorSpec(mass_kg=mass_kg, inertia_kgm2=inertia, physics_hz=physics_hz)
    return QuadrotorWorld(spec, POINTS_O, g_co(yaw_co, (0.1, -0.2, 1.0)))


def world_velocity(w: QuadrotorWorld) -> np.ndarray:
    """Linear velocity of the camera in world coordinates (m/s)."""
    return w.camera_pose_world()[:3, :3] @ w.body_velocity()[:3]


def yaw_co_of(g: np.ndarray) -> float:
    return math.atan2(g[1, 0], g[0, 0])


# ------------------------------------------------------------------ construction and frames


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, math.pi - 1e-9, -math.pi / 2])
def test_initial_relative_pose_equals_requested(yaw: float) -> None:
    g0 = g_co(yaw, (0.3, -0.1, 0.8))
    with QuadrotorWorld(QuadrotorSpec(), POINTS_O, g0) as w:
        np.testing.assert_allclose(w.relative_pose(), g0, atol=1e-9)
        np.testing.assert_allclose(
            inverse(w.camera_pose_world()) @ w.object_pose_world(), g0, atol=1e-9
        )
        np.testing.assert_allclose(w.body_velocity(), np.zeros(6), atol=0.0)
        assert w.time_s == 0.0


@pytest.mark.parametrize(
    "R",
    [rotx(1e-3), rotx(math.pi), rotz(0.3) @ rotx(2e-6), np.diag([1.0, 1.0, -1.0])],
    ids=["tilt-1mrad", "flip-x", "yaw-plus-tilt", "reflection"],
)
def test_non_z_rotation_is_rejected(R: np.ndarray) -> None:
    g0 = make_pose(R, np.array([0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="rotation about z"):
        QuadrotorWorld(QuadrotorSpec(), POINTS_O, g0)


def test_rotation_within_tolerance_is_accepted() -> None:
    g0 = make_pose(rotz(0.3) @ rotx(1e-8), np.array([0.0, 0.0, 1.0]))
    with QuadrotorWorld(QuadrotorSpec(), POINTS_O, g0) as w:
        assert abs(yaw_co_of(w.relative_pose()) - 0.3) < 1e-9


def test_bad_target_points_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        QuadrotorWorld(QuadrotorSpec(), POINTS_O[:, :2], g_co())
    off_plane = POINTS_O + np.array([0.0, 0.0, 1e-3])
    with pytest.raises(ValueError, match="x-y plane"):
        QuadrotorWorld(QuadrotorSpec(), off_plane, g_co())


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mass_kg": 0.0}, "mass_kg"),
        ({"mass_kg": float("nan")}, "mass_kg"),
        ({"inertia_kgm2": (1.0, -1.0, 1.0)}, r"inertia_kgm2\[1\]"),
        ({"inertia_kgm2": (1.0, 1.0, float("inf"))}, r"inertia_kgm2\[2\]"),
        ({"inertia_kgm2": (1.0, 1.0)}, "inertia_kgm2"),
        ({"physics_hz": 99.0}, "physics_hz"),
        ({"physics_hz": 20001.0}, "physics_hz"),
        ({"physics_hz": float("nan")}, "physics_hz"),
    ],
)
def test_spec_validation_names_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(QuadrotorSpecError, match=field):
        QuadrotorSpec(**kwargs)  # type: ignore[arg-type]


def test_spec_accepts_a_list_inertia_as_from_toml() -> None:
    spec = QuadrotorSpec(inertia_kgm2=[0.1, 0.2, 0.3])  # type: ignore[arg-type]
    assert spec.inertia_kgm2 == (0.1, 0.2, 0.3)


def test_camera_frame_convention_and_link_state_agree() -> None:
    with world(yaw_co=0.4) as w:
        w.apply_body_wrench(np.array([0.2, -0.1, 0.3]), np.array([0.0, 0.0, 0.05]))
        w.step(300)
        g_wc = w.camera_pose_world()
        psi = -yaw_co_of(w.relative_pose())  # R_co = Rz(-ψ) while the target has zero yaw
        np.testing.assert_allclose(g_wc[:3, :3], rotx(math.pi) @ rotz(psi), atol=1e-12)
        # The optical axis (body z) looks straight down at every yaw.
        np.testing.assert_allclose(g_wc[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
        link = w.client.getLinkState(w.robot_id, CAMERA_LINK, computeForwardKinematics=1)
        R_link = np.array(w.client.getMatrixFromQuaternion(link[5])).reshape(3, 3)
        np.testing.assert_allclose(R_link, g_wc[:3, :3], atol=1e-6)
        np.testing.assert_allclose(link[4], g_wc[:3, 3], atol=1e-9)
        pos, _ = w.client.getBasePositionAndOrientation(w.target_id)
        np.testing.assert_allclose(w.object_pose_world(), make_pose(rotx(math.pi), np.zeros(3)))
        np.testing.assert_allclose(pos, np.zeros(3))


# ------------------------------------------------------------------ dynamics


@pytest.mark.parametrize(
    ("force_b", "world_dir"),
    [((0.5, 0.0, 0.0), (1.0, 0.0, 0.0)), ((0.0, 0.0, 0.5), (0.0, 0.0, -1.0))],
    ids=["body-x", "body-z"],
)
def test_constant_body_force_gives_f_over_m(force_b: tuple[float, ...], world_dir: tuple) -> None:
    mass = 2.0
    with world(yaw_co=0.0, mass_kg=mass) as w:
        p0 = w.camera_pose_world()[:3, 3]
        w.apply_body_wrench(np.array(force_b), ZERO3)
        w.step(1000)  # 1 s
        t = w.time_s
        assert t == pytest.approx(1.0, abs=1e-12)
        accel = 0.5 / mass * np.array(world_dir)
        dp = w.camera_pose_world()[:3, 3] - p0
        # Semi-implicit Euler: displacement is ½ a t² (1 + dt/t), i.e. 0.1 % high here.
        np.testing.assert_allclose(dp, 0.5 * accel * t**2, rtol=5e-3, atol=1e-12)
        np.testing.assert_allclose(world_velocity(w), accel * t, rtol=5e-3, atol=1e-12)
        np.testing.assert_allclose(w.body_velocity()[3:], ZERO3, atol=1e-12)


def test_body_z_torque_yaws_about_world_minus_z() -> None:
    tau, izz = 0.3, 0.5
    with world(yaw_co=0.2, inertia=(0.1, 0.2, izz)) as w:
        x0 = w.camera_pose_world()[:3, 0]
        w.apply_body_wrench(ZERO3, np.array([0.0, 0.0, tau]))
        w.step(1000)
        t = w.time_s
        psi_ddot = tau / izz
        dpsi = 0.5 * psi_ddot * t**2
        # The relative yaw psi_o - psi_c falls by the body's yaw increase.
        assert yaw_co_of(w.relative_pose()) == pytest.approx(0.2 - dpsi, rel=5e-3)
        assert w.body_velocity()[5] == pytest.approx(psi_ddot * t, rel=5e-3)
        # Seen from above (world z up), the body's x axis turned clockwise.
        x1 = w.camera_pose_world()[:3, 0]
        turn_about_world_z = math.atan2(np.cross(x0, x1)[2], float(x0 @ x1))
        assert turn_about_world_z == pytest.approx(-dpsi, rel=5e-3)
        np.testing.assert_allclose(w.body_velocity()[:3], ZERO3, atol=1e-12)


def test_body_torques_about_x_and_y_are_dropped() -> None:
    with world() as w:
        g0 = w.relative_pose()
        w.apply_body_wrench(ZERO3, np.array([1.0, -2.0, 0.0]))
        w.step(500)
        np.testing.assert_allclose(w.relative_pose(), g0, atol=1e-15)


def test_body_velocity_matches_finite_difference_of_pose() -> None:
    with world(yaw_co=0.9, mass_kg=1.5, inertia=(0.2, 0.2, 0.4)) as w:
        w.apply_body_wrench(np.array([0.4, -0.3, 0.2]), np.array([0.0, 0.0, 0.8]))
        w.step(700)  # build up speed and yaw rate
        dt = w.dt_s
        for _ in range(3):
            g1 = w.camera_pose_world()
            w.step(1)
            g2 = w.camera_pose_world()
            numeric = se3_log(inverse(g1) @ g2) / dt
            V = w.body_velocity()
            assert np.linalg.norm(V[:3]) > 0.1 and abs(V[5]) > 1.0
            # The one-step log sees the mid-step frame, rotated by ω dt / 2 from the end.
            np.testing.assert_allclose(numeric, V, rtol=0.0, atol=2e-3 * float(np.linalg.norm(V)))


def test_zero_wrench_means_no_drift() -> None:
    with world(yaw_co=0.5) as w:
        g0 = w.relative_pose()
        w.step(5000)
        np.testing.assert_array_equal(w.relative_pose(), g0)
        np.testing.assert_array_equal(w.body_velocity(), np.zeros(6))


def test_coasts_at_constant_speed_without_damping() -> None:
    with world(yaw_co=-0.3, mass_kg=1.2, inertia=(0.3, 0.3, 0.6)) as w:
        w.apply_body_wrench(np.array([0.6, -0.4, 0.3]), np.array([0.0, 0.0, 0.6]))
        w.step(100)  # 0.1 s pulse
        w.apply_body_wrench(ZERO3, ZERO3)
        w.step(1)
        v0, V0 = world_velocity(w), w.body_velocity()
        p0, t0 = w.camera_pose_world()[:3, 3], w.time_s
        w.step(2000)
        v1, V1 = world_velocity(w), w.body_velocity()
        np.testing.assert_allclose(v1, v0, rtol=1e-3)
        assert V1[5] == pytest.approx(V0[5], rel=1e-3)
        assert np.linalg.norm(V1[:3]) == pytest.approx(np.linalg.norm(V0[:3]), rel=1e-3)
        dp = w.camera_pose_world()[:3, 3] - p0
        np.testing.assert_allclose(dp, v0 * (w.time_s - t0), rtol=1e-3)


def test_body_force_while_yawed_90_deg_follows_rotated_axes() -> None:
    # R_co = Rz(-π/2) ⇒ ψ = π/2: body x is world -y and body y is world -x.
    with world(yaw_co=-math.pi / 2) as w:
        w.apply_body_wrench(np.array([0.5, 0.0, 0.0]), ZERO3)
        w.step(1000)
        np.testing.assert_allclose(world_velocity(w), [0.0, -0.5, 0.0], rtol=5e-3, atol=1e-9)
    with world(yaw_co=-math.pi / 2) as w:
        w.apply_body_wrench(np.array([0.0, 0.5, 0.0]), ZERO3)
        w.step(1000)
        np.testing.assert_allclose(world_velocity(w), [-0.5, 0.0, 0.0], rtol=5e-3, atol=1e-9)


def test_held_body_force_turns_with_the_body() -> None:
    izz = 0.5
    with world(inertia=(1.0, 1.0, izz)) as w:
        omega = 2.0 * math.pi  # one turn per second
        w.apply_body_wrench(ZERO3, np.array([0.0, 0.0, omega * izz / 0.1]))
        w.step(100)
        w.apply_body_wrench(np.array([1.0, 0.0, 0.0]), ZERO3)
        v0 = world_velocity(w)
        w.step(1000)  # one full turn: a body-fixed force averages out
        assert np.linalg.norm(world_velocity(w) - v0) < 0.01  # a world-held one would give 1 m/s


def test_bad_wrench_and_step_arguments_are_rejected() -> None:
    with world() as w:
        with pytest.raises(ValueError, match="shape"):
            w.apply_body_wrench(np.zeros(2), ZERO3)
        with pytest.raises(ValueError, match="finite"):
            w.apply_body_wrench(np.array([0.0, np.nan, 0.0]), ZERO3)
        for bad in (("a", 0.0, 0.0), (None, 0.0, 0.0), (0.0, math.inf, 0.0)):
            with pytest.raises(ValueError, match="force_b and torque_b must be 3 finite"):
                w.apply_body_wrench(bad, (0.0, 0.0, 0.0))  # the tick's tuples too
        with pytest.raises(ValueError, match="n must be"):
            w.step(-1)


def test_time_follows_physics_rate() -> None:
    with world(physics_hz=500.0) as w:
        assert w.dt_s == pytest.approx(0.002)
        w.step(250)
        w.step(0)
        assert w.time_s == pytest.approx(0.5, abs=1e-12)


# ------------------------------------------------------------------ isolation and lifecycle


def test_two_worlds_are_independent() -> None:
    wrench = (np.array([0.3, 0.1, -0.2]), np.array([0.0, 0.0, 0.4]))
    with world(yaw_co=0.3) as solo:
        solo.apply_body_wrench(*wrench)
        solo.step(800)
        expected = solo.relative_pose()
    with world(yaw_co=0.3) as a, world(yaw_co=-1.0, mass_kg=3.0) as b:
        assert a.client is not b.client
        b_start = b.relative_pose()
        a.apply_body_wrench(*wrench)
        for _ in range(800):  # interleave the two clients step by step
            a.step(1)
            b.step(1)
        np.testing.assert_array_equal(a.relative_pose(), expected)
        np.testing.assert_array_equal(b.relative_pose(), b_start)
        a.close()
        b.apply_body_wrench(np.array([0.0, 0.0, 3.0]), ZERO3)
        b.step(1000)
        assert b.body_velocity()[2] == pytest.approx(1.0, rel=5e-3)


def test_close_is_idempotent_and_disconnects() -> None:
    w = world()
    client_id = w.client._client
    w.close()
    w.close()
    assert not pybullet.isConnected(physicsClientId=client_id)
    with pytest.raises(RuntimeError, match="closed"):
        w.step()
    with pytest.raises(RuntimeError, match="closed"):
        w.relative_pose()


def test_no_joint_velocity_clamp() -> None:
    # Bullet clamps joint speeds to 100 m/s (rad/s) by default; the world must not.
    with world() as w:
        w.apply_body_wrench(np.array([150.0, 0.0, 0.0]), ZERO3)
        w.step(1000)
        assert w.body_velocity()[0] == pytest.approx(150.0, rel=1e-3)
    with world() as w:
        w.apply_body_wrench(ZERO3, np.array([0.0, 0.0, 150.0]))
        w.step(1000)
        assert w.body_velocity()[5] == pytest.approx(150.0, rel=1e-3)
