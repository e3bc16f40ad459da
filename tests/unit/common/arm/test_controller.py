"""ArmController: the per-tick composition of estimation, interaction control and avoidance.

Most tests run on :class:`FakeArm`, a pure stand-in for the arm world (a 7-joint "Cartesian"
arm whose first six joints are the tool's world twist, the seventh is redundant), so the
controller's scheduling, estimator wiring and avoidance law are checked exactly. The last
tests run on the PyBullet arm world: the point Jacobian added to it, and the teleoperation
(admittance) path with a constant ``wrench_extra``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from zenoh_teleop.common.arm.controller import (
    ArmCommand,
    ArmController,
    ArmControllerError,
    ArmControllerSpec,
    ArmControllerSpecError,
    ArmSensingInfo,
    ContactDetector,
    ContactWrench,
    contact_wrench_world,
    object_to_world,
    plan_to_world,
)
from zenoh_teleop.common.arm.ft_sensor import ToolLoad, tool_weight_wrench, transform_wrench
from zenoh_teleop.common.arm.impedance import ImpedanceGains
from zenoh_teleop.common.arm.motion_control import MotionControlError
from zenoh_teleop.common.arm.skeleton import AvoidanceSpec, Capsule
from zenoh_teleop.common.arm.trajectory import FrameState, PressTaskConfig, press_task_plan
from zenoh_teleop.common.math.geometry import Array, cross, inverse, make_pose, so3_exp
from zenoh_teleop.common.math.quaternion import quat_from_matrix
from zenoh_teleop.common.vision.camera import PinholeCamera

DT = 1e-3
GRAVITY = np.array([0.0, 0.0, -9.81])
LOAD = ToolLoad(mass_kg=0.3, com_s_m=(0.0, 0.0, 0.05))
TOOL_LENGTH = 0.1
R_DOWN = np.diag([-1.0, 1.0, -1.0])  # tool z pointing down (world -z)
CAMERA = PinholeCamera(fx=580.0, fy=580.0, cx=320.0, cy=240.0, width=640, height=480)
LANDMARKS = np.array(
    [[0.10, 0.08, 0], [-0.10, 0.08, 0], [-0.10, -0.08, 0], [0.10, -0.08, 0],
     [0.05, 0.03, 0], [-0.05, 0.03, 0], [-0.05, -0.03, 0], [0.05, -0.03, 0]]
)  # fmt: skip
G_WO = make_pose(np.eye(3), np.array([0.55, 0.0, 0.20]))


def look_at(eye: Array, target: Array) -> Array:
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return make_pose(np.column_stack([x, np.cross(z, x), z]), eye)


G_WC = look_at(np.array([1.25, -0.45, 0.85]), G_WO[:3, 3])


class FakeArm:
    """Pure stand-in for :class:`zenoh_teleop.common.sim.arm.ArmWorld` (satisfies ``ArmSensing``).

    ``B = I``, ``n = 0``, ``J = [I6 | 0]``; the tool tip sits at ``tip`` with ``R_DOWN``; the
    sensor is ``TOOL_LENGTH`` above it. ``contact_wrench`` (world, about the tip) is what the
    environment exerts on the tool; the sensor reads it plus the tool's weight. Capsules are
    set by the test; every capsule's point Jacobian is ``[I3 | 0]``.
    """

    def __init__(self, tip: Sequence[float] = (0.55, 0.0, 0.25)) -> None:
        self.tip = np.array(tip, dtype=float)
        self.contact_wrench = np.zeros(6)
        self.capsules: list[tuple[Array, Array, float]] = []
        self.feature_calls = 0
        self.camera_told = CAMERA
        self.landmarks_o = LANDMARKS
        self.tool_load = LOAD
        self.gravity_w = GRAVITY
        self.joint_damping_nms = 0.0

    def joint_positions(self) -> Array:
        return np.zeros(7)

    def joint_velocities(self) -> Array:
        return np.zeros(7)

    def mass_matrix(self) -> Array:
        return np.eye(7)

    def tool_jacobian(self) -> Array:
        return np.eye(6, 7)

    def jdot_qdot(self) -> Array:
        return np.zeros(6)

    def bias_torques(self) -> Array:
        return np.zeros(7)

    def tool_pose(self) -> Array:
        return make_pose(R_DOWN, self.tip)

    def tool_quaternion(self) -> Array:
        return quat_from_matrix(R_DOWN)

    def tool_twist(self) -> Array:
        return np.zeros(6)

    def sensor_pose(self) -> Array:
        return make_pose(R_DOWN, self.tip - TOOL_LENGTH * R_DOWN[:, 2])

    def ft_raw(self) -> Array:
        g_ws = self.sensor_pose()
        # the contact wrench about the sensor origin, sensor axes, plus the weight reading
        h = self.contact_wrench
        mu_sensor = h[3:] + cross(self.tip - g_ws[:3, 3], h[:3])
        R_sw = g_ws[:3, :3].T
        contact_s = np.concatenate([R_sw @ h[:3], R_sw @ mu_sensor])
        return contact_s + tool_weight_wrench(g_ws[:3, :3], LOAD, GRAVITY)

    def landmark_features(self, rng: np.random.Generator) -> tuple[Array, np.ndarray]:
        self.feature_calls += 1
        g_co = inverse(G_WC) @ G_WO
        return CAMERA.project(g_co, LANDMARKS), np.arange(len(LANDMARKS))

    def link_capsules(self) -> list[tuple[Array, Array, float]]:
        return list(self.capsules)

    def capsule_links(self) -> tuple[int, ...]:
        return tuple(range(len(self.capsules)))

    def point_jacobian(self, link_index: int, point_w: Sequence[float] | Array) -> Array:
        return np.eye(3, 7)

    def camera_pose_told(self) -> Array:
        return G_WC.copy()


def controller(world: FakeArm, **spec_fields: object) -> ArmController:
    spec = ArmControllerSpec(**spec_fields)  # type: ignore[arg-type]
    return ArmController(spec, ArmSensingInfo.from_sensing(world), G_WO, np.random.default_rng(0))


def hold_reference(world: FakeArm) -> FrameState:
    """The fake tool's current pose as a frame in the object frame."""
    g_ot = inverse(G_WO) @ world.tool_pose()
    return FrameState(p=g_ot[:3, 3], q=quat_from_matrix(g_ot[:3, :3]))


# -- spec validation ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("control_hz", 50.0),
        ("camera_hz", 2000.0),
        ("camera_hz", 0.0),
        ("estimator", "lidar"),
        ("law", "admittance"),
        ("contact_threshold_n", 0.0),
        ("contact_stiffness_npm", 10.0),
        ("contact_gate_rad", 4.0),
        ("plan_smoothing_s", -1.0),
        ("normal_force_n", float("nan")),
        ("hybrid_blend_s", 0.0),
        ("avoidance_return_per_s", 101.0),
        ("avoidance_blend_m", 0.0),
        ("avoidance_max_speed_m_s", 0.0),
        ("impedance", "stiff"),
        ("avoidance", {"d_ref_m": 0.1}),
    ],
)
def test_spec_errors_name_the_field_and_the_value(field: str, value: object) -> None:
    with pytest.raises(ArmControllerSpecError) as info:
        ArmControllerSpec(**{field: value})  # type: ignore[arg-type]
    assert field in str(info.value) and repr(value) in str(info.value)


def test_sensing_info_rejects_bad_arrays() -> None:
    good = {"camera": CAMERA, "g_wc": G_WC, "landmarks_o": LANDMARKS, "tool_load": LOAD}
    for field, value in (
        ("g_wc", np.eye(3)),
        ("landmarks_o", np.zeros((4, 2))),
        ("gravity_w", [0.0, math.inf, 0.0]),
        ("surface_normal_o", [0.0, 0.0, 0.0]),
        ("joint_damping_nms", -1.0),
    ):
        with pytest.raises(ArmControllerSpecError, match=field):
            ArmSensingInfo(**{**good, field: value})  # type: ignore[arg-type]


# -- pure helpers ------------------------------------------------------------------------------


def test_contact_wrench_is_the_environment_wrench_about_the_tip_in_world_axes() -> None:
    arm = FakeArm()
    arm.contact_wrench = np.array([1.0, -2.0, 30.0, 0.05, -0.02, 0.01])
    h = contact_wrench_world(arm.ft_raw(), arm.sensor_pose(), arm.tool_pose(), LOAD, GRAVITY)
    np.testing.assert_allclose(h, arm.contact_wrench, atol=1e-12)
    # and the same through the library's frame transform (sensor -> tip frame -> world)
    g_st = inverse(arm.sensor_pose()) @ arm.tool_pose()
    h_s = arm.ft_raw() - tool_weight_wrench(arm.sensor_pose()[:3, :3], LOAD, GRAVITY)
    h_t = transform_wrench(h_s, g_st)
    np.testing.assert_allclose(np.concatenate([R_DOWN @ h_t[:3], R_DOWN @ h_t[3:]]), h, atol=1e-12)


def test_the_per_tick_contact_wrench_equals_the_validated_function() -> None:
    rng = np.random.default_rng(4)
    for _ in range(50):
        load = ToolLoad(mass_kg=float(rng.uniform(0.0, 2.0)), com_s_m=tuple(rng.normal(size=3)))
        gravity = rng.normal(size=3)
        g_ws = make_pose(so3_exp(rng.normal(size=3)), rng.normal(size=3))
        g_wt = make_pose(g_ws[:3, :3], rng.normal(size=3))
        ft = 10.0 * rng.normal(size=6)
        np.testing.assert_allclose(
            ContactWrench(load, gravity)(ft, g_ws, g_wt),
            contact_wrench_world(ft, g_ws, g_wt, load, gravity),
            rtol=1e-12,
            atol=1e-12,
        )


def test_plan_and_frame_mapping_match_the_object_frame_plan() -> None:
    plan = press_task_plan(PressTaskConfig(q_ot=(0.0, 0.0, 1.0, 0.0)))
    g = make_pose(so3_exp(np.array([0.1, -0.2, 0.3])), np.array([0.5, 0.1, 0.2]))
    q = quat_from_matrix(g[:3, :3])
    for t in (0.0, 0.7, 1.9, 3.3, 10.0):
        a, b = plan.sample(t, g), plan_to_world(plan, t, g, q)
        for name in ("p", "q", "v", "omega", "a", "alpha"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-12)
    frame_o = FrameState(p=[0.1, 0.0, 0.05], q=[0.0, 0.0, 1.0, 0.0], v=[0.0, 0.0, -0.01])
    world = object_to_world(frame_o, g)
    np.testing.assert_allclose(world.p, g[:3, :3] @ frame_o.p + g[:3, 3], atol=1e-12)
    np.testing.assert_allclose(world.R, g[:3, :3] @ frame_o.R, atol=1e-12)
    np.testing.assert_allclose(world.v, g[:3, :3] @ frame_o.v, atol=1e-12)


def test_contact_flag_has_hysteresis() -> None:
    det = ContactDetector(2.0)
    flags = [det.update(np.array([0.0, 0.0, f])) for f in (1.5, 2.5, 1.5, 1.1, 0.9, 1.5, 2.1)]
    assert flags == [False, True, True, True, False, False, True]


# -- estimator wiring --------------------------------------------------------------------------


def test_frames_are_fused_at_the_camera_rate_on_its_grid() -> None:
    arm = FakeArm()
    ctl = controller(arm, estimator="vision", camera_hz=26.0)
    ref = hold_reference(arm)
    updates = [k for k in range(1000) if ctl.step(k * DT, arm, ref).ekf_updated]
    assert len(updates) == 26 and arm.feature_calls == 26
    # the k-th frame is due at k/26 s: the first tick at or after it
    assert updates == [math.ceil(round(k / 26.0 / DT, 9)) for k in range(26)]
    fixed = controller(FakeArm(), estimator="fixed")
    cmds = [fixed.step(k * DT, arm, ref) for k in range(100)]
    assert fixed.ekf is None and not any(c.ekf_updated for c in cmds)
    np.testing.assert_array_equal(cmds[-1].g_wo, G_WO)


def test_the_filter_work_spread_around_a_frame_does_not_change_the_result() -> None:
    arm = FakeArm(tip=(0.55, 0.0, 0.1999))
    arm.contact_wrench = np.array([0.0, 0.0, 20.0, 0.0, 0.0, 0.0])  # contact rows fused too
    spread = controller(arm, estimator="fused")
    plain = controller(arm, estimator="fused")
    plain.estimate.work_ahead = lambda t_s, dt_s: False  # type: ignore[method-assign]
    ref = hold_reference(arm)
    predicted, linearized, covariance_due = [], [], []
    for k in range(120):
        a, b = spread.step(k * DT, arm, ref), plain.step(k * DT, arm, ref)
        assert a.ekf_updated == b.ekf_updated
        np.testing.assert_allclose(a.g_wo, b.g_wo, rtol=0.0, atol=1e-14)
        np.testing.assert_allclose(a.tau, b.tau, rtol=1e-12, atol=1e-12)
        ekf = spread.ekf
        assert ekf is not None
        if ekf._pending is not None:
            predicted.append(k)
            if ekf._pending.linearization is not None:
                linearized.append(k)
        if ekf._covariance_job is not None:
            covariance_due.append(k)
    assert spread.ekf is not None and plain.ekf is not None
    np.testing.assert_allclose(spread.ekf.covariance, plain.ekf.covariance, rtol=1e-12, atol=0)
    # frames at ticks 0, 39, 77 and 116 (0, 38.5, 76.9, 115.4 ms): predicted two ticks before,
    # linearised the tick before (except the first: nothing to predict from); each update's
    # covariance is left for the tick after it
    assert predicted == [37, 38, 75, 76, 114, 115]
    assert linearized == [38, 76, 115]
    assert covariance_due == [0, 39, 77, 116]


def test_a_non_finite_world_reading_is_reported_by_name() -> None:
    class BrokenArm(FakeArm):
        def mass_matrix(self) -> Array:
            B = np.eye(7)
            B[2, 2] = np.nan
            return B

    arm = BrokenArm()
    ctl = controller(arm, estimator="fixed")
    with pytest.raises(MotionControlError, match="B"):
        ctl.step(0.0, arm, hold_reference(arm))


@pytest.mark.parametrize("estimator", ["vision", "fused"])
def test_contact_measurements_enter_the_filter_only_fused_and_in_contact(estimator: str) -> None:
    arm = FakeArm(tip=(0.55, 0.0, 0.1999))
    ctl = controller(arm, estimator=estimator)
    ref = hold_reference(arm)
    seen = []
    for k in range(200):
        arm.contact_wrench = np.array([0.0, 0.0, 20.0 if k >= 100 else 0.0, 0.0, 0.0, 0.0])
        cmd = ctl.step(k * DT, arm, ref)
        if cmd.ekf_updated:
            assert ctl.ekf is not None
            seen.append((cmd.in_contact, ctl.ekf.innovation_stats.contact_used))
    assert any(c for c, _ in seen) and any(not c for c, _ in seen)
    for in_contact, used in seen:
        assert used == (estimator == "fused" and in_contact)


def test_a_force_far_from_the_predicted_normal_is_not_fused() -> None:
    arm = FakeArm(tip=(0.55, 0.0, 0.1999))
    ctl = controller(arm, estimator="fused", contact_gate_rad=0.5)
    ref = hold_reference(arm)
    arm.contact_wrench = np.array([20.0, 0.0, 10.0, 0.0, 0.0, 0.0])  # 63° from the normal
    for k in range(100):
        cmd = ctl.step(k * DT, arm, ref)
        assert cmd.in_contact
        assert ctl.ekf is not None and not ctl.ekf.innovation_stats.contact_used
    assert ctl.contacts_gated == 3  # frames at 0, 38 and 77 ms


@pytest.mark.parametrize("stiffness", [None, 46000.0])
def test_the_sunken_tip_is_moved_back_to_the_surface_with_a_known_stiffness(
    stiffness: float | None,
) -> None:
    # 46 N on a 46000 N/m surface: the tip is 1 mm below the true plane z = 0.2
    arm = FakeArm(tip=(0.55, 0.0, 0.199))
    arm.contact_wrench = np.array([0.0, 0.0, 46.0, 0.0, 0.0, 0.0])
    ctl = controller(arm, estimator="fused", contact_stiffness_npm=stiffness)
    ref = hold_reference(arm)
    for k in range(2000):
        ctl.step(k * DT, arm, ref)
    assert ctl.ekf is not None
    _, offset = ctl.ekf.surface_plane()
    error = offset - 0.2
    if stiffness is None:
        assert error < -2e-4  # pulled towards the pressed tip, against the exact features
    else:
        assert abs(error) < 1e-6


# -- avoidance ---------------------------------------------------------------------------------

D_REF = 0.1
GAIN = 5.0


def human_at(distance: float, arm: FakeArm) -> tuple[Capsule, ...]:
    """A human capsule (radius 0.05) along x whose surface is ``distance`` from the tool
    capsule's side (tool capsule radius 0.01 around the vertical tip segment)."""
    y = arm.tip[1] + 0.01 + 0.05 + distance
    z = arm.tip[2] + 0.05
    return (Capsule([0.3, y, z], [0.8, y, z], 0.05, "forearm"),)


def avoid_controller(arm: FakeArm, **fields: object) -> ArmController:
    arm.capsules = [(arm.tip.copy(), arm.tip + np.array([0.0, 0.0, TOOL_LENGTH]), 0.01)]
    spec: dict[str, object] = {
        "estimator": "fixed",
        "avoidance": AvoidanceSpec(d_ref_m=D_REF, gain_per_s=GAIN, damping_m=0.05),
        "avoidance_return_per_s": 2.0,
        "avoidance_blend_m": 0.02,
    }
    spec.update(fields)
    return controller(arm, **spec)


def test_repulsion_deforms_the_path_and_the_offset_returns_when_clear() -> None:
    arm = FakeArm()
    ctl = avoid_controller(arm)
    ref = hold_reference(arm)
    far = ctl.step(0.0, arm, ref, human=human_at(0.5, arm))
    assert not far.avoidance.active and far.avoidance.min_distance_m == pytest.approx(0.5)
    np.testing.assert_array_equal(far.avoidance.offset_m, 0.0)
    # 4 cm inside the protective sphere: v = K (d_ref - d) away from the human (-y)
    cmd = ctl.step(DT, arm, ref, human=human_at(D_REF - 0.04, arm))
    assert cmd.avoidance.active
    v = GAIN * 0.04 / (1.0 + 0.05**2)  # damped least squares on J = [I3 | 0]
    np.testing.assert_allclose(cmd.avoidance.offset_rate_m_s, [0.0, -v, 0.0], atol=1e-12)
    np.testing.assert_allclose(cmd.avoidance.offset_m, [0.0, -v * DT, 0.0], atol=1e-15)
    on_plan = G_WO[:3, :3] @ ref.p + G_WO[:3, 3]
    np.testing.assert_allclose(cmd.planned.p, on_plan + cmd.avoidance.offset_m, atol=1e-12)
    for k in range(2, 300):
        cmd = ctl.step(k * DT, arm, ref, human=human_at(D_REF - 0.04, arm))
    held = cmd.avoidance.offset_m.copy()
    assert held[1] < -0.01  # deeper than d_blend inside: no return, the offset grows
    # the human leaves: exponential return at k_ret
    for k in range(300, 800):
        cmd = ctl.step(k * DT, arm, ref)
    np.testing.assert_allclose(cmd.avoidance.offset_m, held * (1.0 - 2.0 * DT) ** 500, rtol=1e-9)


def test_torque_is_continuous_when_the_tool_enters_the_protective_sphere() -> None:
    arm = FakeArm()
    ctl = avoid_controller(arm)
    ref = hold_reference(arm)
    taus, active = [], []
    for k, d in enumerate(np.linspace(D_REF + 0.01, D_REF - 0.01, 201)):  # 0.1 mm a tick
        cmd = ctl.step(k * DT, arm, ref, human=human_at(float(d), arm))
        taus.append(cmd.tau)
        active.append(cmd.avoidance.active)
    assert not active[0] and active[-1]
    jumps = np.abs(np.diff(np.array(taus), axis=0)).max(axis=1)
    entry = active.index(True)
    assert np.all(jumps[: entry - 1] == 0.0)  # nothing moves before
    # At entry the repulsive speed is K x (< 0.1 mm): a torque step of ~K_D x 0.5 mm/s, no
    # larger than the next tick's; a law that switched on at K d_ref would step by ~K_D x 0.5
    # m/s = 50 N·m here. (The fake arm does not move, so later steps grow with the offset.)
    assert 0.0 < jumps[entry - 1] < 0.1
    assert jumps[entry - 1] <= jumps[entry] + 1e-12


def test_repulsion_speed_is_capped() -> None:
    arm = FakeArm()
    ctl = avoid_controller(arm, avoidance_max_speed_m_s=0.05)
    cmd = ctl.step(0.0, arm, hold_reference(arm), human=human_at(-0.05, arm))  # penetrating
    assert np.linalg.norm(cmd.avoidance.offset_rate_m_s) == pytest.approx(0.05)


def test_bad_reference_type_is_a_caller_error() -> None:
    arm = FakeArm()
    ctl = controller(arm, estimator="fixed")
    with pytest.raises(ArmControllerError, match="reference"):
        ctl.step(0.0, arm, np.zeros(3))  # type: ignore[arg-type]


def test_the_controller_module_imports_without_the_simulator() -> None:
    probe = (
        "import json, sys; import zenoh_teleop.common.arm.controller; "
        "print(json.dumps(sorted(m for m in ('pybullet', 'zenoh', 'cv2', 'matplotlib') "
        "if m in sys.modules)))"
    )
    root = Path(__file__).resolve().parents[3]
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=root, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == []


# -- on the PyBullet arm world -----------------------------------------------------------------


def test_point_jacobian_matches_finite_differences_of_the_capsule_points() -> None:
    from zenoh_teleop.common.sim.arm import ArmWorld, ArmWorldSpec

    with ArmWorld(ArmWorldSpec(base_yaw_rad=0.6, base_position_m=(0.1, 0.2, 0.3)),
                  np.random.default_rng(0)) as w:  # fmt: skip
        q0 = np.array(w.joint_positions()) + np.random.default_rng(1).normal(0.0, 0.3, 7)
        w.reset_joints(q0)
        tip = w.tool_pose()[:3, 3].copy()
        np.testing.assert_allclose(w.point_jacobian(7, tip), w.tool_jacobian()[:3], atol=1e-12)
        links = w.capsule_links()
        caps = w.link_capsules()
        assert len(links) == len(caps)
        eps = 1e-3  # the capsule points come from float32 link frames: a wide step
        for k, link in enumerate(links):
            a, b, _ = caps[k]
            J = w.point_jacobian(link, 0.3 * a + 0.7 * b)
            J_fd = np.zeros((3, 7))
            for j in range(7):
                points = []
                for sign in (1.0, -1.0):
                    w.reset_joints(q0 + sign * eps * np.eye(7)[j])
                    ap, bp, _ = w.link_capsules()[k]
                    points.append(0.3 * ap + 0.7 * bp)
                J_fd[:, j] = (points[0] - points[1]) / (2 * eps)
            w.reset_joints(q0)
            np.testing.assert_allclose(J, J_fd, atol=5e-5)
        with pytest.raises(ValueError, match="link_index"):
            w.point_jacobian(8, tip)


@pytest.mark.parametrize("estimator", ["fixed", "fused"])
def test_teleop_admittance_contact_force_equals_minus_the_extra_wrench(estimator: str) -> None:
    # The teleop path: K_p = 0 turns the compliant frame into an admittance driven by the
    # coupling force (wrench_extra). A constant push of 40 N into the surface must give a
    # steady contact force of 40 N (within 1 %), measured and true.
    from zenoh_teleop.common.sim.arm import ArmWorld, ArmWorldSpec, SurfaceSpec

    spec = ArmControllerSpec(
        impedance=ImpedanceGains.isotropic(K_p=0.0),
        estimator=estimator,  # type: ignore[arg-type]
        contact_stiffness_npm=46000.0,
    )
    surface = SurfaceSpec(position_m=(0.55, 0.0, 0.249))  # 1 mm below the tip
    with ArmWorld(ArmWorldSpec(surface=surface), np.random.default_rng(0)) as w:
        w.set_joint_torques(w.gravity_torques())
        w.step()
        g_wo = w.surface_pose()
        ctl = ArmController(spec, ArmSensingInfo.from_sensing(w), g_wo, np.random.default_rng(1))
        g_ot = inverse(g_wo) @ w.tool_pose()
        ref = FrameState(p=g_ot[:3, 3], q=quat_from_matrix(g_ot[:3, :3]))  # the teleop target
        push = 40.0
        measured, true = [], []
        for k in range(3500):
            t = k * DT
            extra = np.array([0.0, 0.0, -push * min(1.0, t / 0.5), 0.0, 0.0, 0.0])
            cmd = ctl.step(t, w, ref, wrench_extra=extra)
            w.set_joint_torques(cmd.tau)
            w.step()
            if t >= 2.5:
                measured.append(float(cmd.h_w[2]))
                true.append(w.contact_state().normal_force_n)
    assert np.mean(measured) == pytest.approx(push, rel=0.01)
    assert np.mean(true) == pytest.approx(push, rel=0.01)


def test_a_command_carries_every_field_and_the_plan_pose() -> None:
    import dataclasses

    arm = FakeArm()
    ctl = controller(arm, estimator="fused")
    cmd = ctl.step(0.0, arm, hold_reference(arm))
    assert {f.name for f in dataclasses.fields(ArmCommand)} == set(vars(cmd)) - {"g_wo_plan"}
    np.testing.assert_array_equal(cmd.g_wo_plan, ctl.estimate.g_plan)
    assert cmd.plan is ctl.estimate.plan
