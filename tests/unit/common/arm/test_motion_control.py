"""Operational-space inverse dynamics on a planar 3-link arm and on a Cartesian point mass.

The arm (written here) moves in the world x-y plane under gravity along -y, with point masses
at the ends of its links, so its dynamics are exact and analytic: for point ``i`` with position
Jacobian ``J_i``, ``B = Σ m_i J_iᵀ J_i`` and ``n = Σ m_i J_iᵀ (J̇_i q̇ + g)``. The simulator
integrates ``B q̈ + n = τ + Jᵀ h`` with semi-implicit Euler at 1 kHz, the torque held over a step.
"""

import math

import numpy as np
import pytest

from zenoh_teleop.common.arm.impedance import ImpedanceFilter, ImpedanceGains
from zenoh_teleop.common.arm.motion_control import (
    ArmState,
    CartesianMotionController,
    InverseDynamicsConfig,
    MotionControlError,
    TaskCommand,
    TrackingGains,
    damped_pinv,
    pose_error,
    task_torque,
    tracking_command,
)
from zenoh_teleop.common.arm.trajectory import (
    FrameState,
    PressTaskConfig,
    TrapezoidalSegment,
    press_task_plan,
)
from zenoh_teleop.common.math.geometry import rotz, so3_exp
from zenoh_teleop.common.math.quaternion import quat_from_matrix

DT = 1e-3
PLANAR = (True, True, False, False, False, True)  # x, y, ω_z
POSITION_2D = (True, True, False, False, False, False)
POSITION_3D = (True, True, True, False, False, False)


class PlanarArm:
    """Planar 3R arm, link lengths ``l`` (m), point masses ``m`` (kg) at the link ends."""

    def __init__(self, l=(0.4, 0.35, 0.25), m=(2.0, 1.5, 1.0), gravity=9.81):
        self.l, self.m, self.g = np.array(l), np.array(m), gravity

    def _points(self, q, qd):
        """Position Jacobians (2 x 3) and velocity-product accelerations J̇_i q̇ of each mass."""
        th, thd = np.cumsum(q), np.cumsum(qd)
        jacobians, biases = [], []
        for i in range(3):
            J, b = np.zeros((2, 3)), np.zeros(2)
            for j in range(i + 1):
                J[:, : j + 1] += self.l[j] * np.array([[-np.sin(th[j])], [np.cos(th[j])]])
                b -= self.l[j] * thd[j] ** 2 * np.array([np.cos(th[j]), np.sin(th[j])])
            jacobians.append(J)
            biases.append(b)
        return jacobians, biases

    def tip(self, q):
        th = np.cumsum(q)
        return np.array([self.l @ np.cos(th), self.l @ np.sin(th), 0.0])

    def state(self, q, qd, model_error=1.0):
        """:class:`ArmState` as a controller sees it (``model_error`` scales its B and n)."""
        Js, bs = self._points(q, qd)
        g = np.array([0.0, self.g])
        B = sum(m * J.T @ J for m, J in zip(self.m, Js, strict=True))
        n = sum(m * J.T @ (b + g) for m, J, b in zip(self.m, Js, bs, strict=True))
        J = np.zeros((6, 3))
        J[:2], J[5] = Js[-1], 1.0
        jdqd = np.zeros(6)
        jdqd[:2] = bs[-1]
        return ArmState(
            qdot=qd,
            B=model_error * B,
            J=J,
            jdot_qdot=jdqd,
            n=model_error * n,
            p_t=self.tip(q),
            q_t=quat_from_matrix(rotz(float(np.sum(q)))),
        )

    def step(self, q, qd, tau, wrench=None, state=None):
        """Next ``(q, q̇)``; ``state`` is ``self.state(q, qd)`` if the caller has it already."""
        s = self.state(q, qd) if state is None else state
        external = s.J.T @ wrench if wrench is not None else 0.0
        qd = qd + DT * np.linalg.solve(s.B, tau - s.n + external)
        return q + DT * qd, qd


def planar_frame(p, theta, v=(0, 0, 0), a=(0, 0, 0)):
    return FrameState(p=p, q=quat_from_matrix(rotz(theta)), v=v, a=a)


def test_arm_model_jacobian_derivative_is_consistent():
    # J̇q̇ of the test model against a finite difference of J along q̇ (guards the model itself)
    arm = PlanarArm()
    q, qd = np.array([0.3, 0.8, 0.6]), np.array([0.4, -0.7, 1.1])
    eps = 1e-7
    s0, s1 = arm.state(q, qd), arm.state(q + eps * qd, qd)
    assert np.allclose((s1.J - s0.J) @ qd / eps, s0.jdot_qdot, atol=1e-5)


def test_tracks_a_cartesian_path_with_orientation_hold():
    arm = PlanarArm()
    q, qd = np.array([0.3, 0.8, 0.6]), np.zeros(3)
    theta = float(np.sum(q))
    start = arm.tip(q)
    seg = TrapezoidalSegment(start, start + np.array([-0.3, 0.2, 0.0]), 0.5, 3.0)
    # soft gains (20 rad/s) so that a model term left out shows: e ≈ (missing accel) / K_P
    gains = TrackingGains(K_P=(400.0,) * 6, K_D=(40.0,) * 6)
    ctl = CartesianMotionController(gains, InverseDynamicsConfig(axes=PLANAR))
    worst_p = worst_th = 0.0
    for k in range(round((seg.duration_s + 0.3) / DT)):
        p, v, a = seg.sample(k * DT)
        s = arm.state(q, qd)
        q, qd = arm.step(q, qd, ctl.torque(planar_frame(p, theta, v, a), s), state=s)
        worst_p = max(worst_p, float(np.linalg.norm(arm.tip(q) - seg.sample((k + 1) * DT)[0])))
        worst_th = max(worst_th, abs(float(np.sum(q)) - theta))
    # measured 1.2e-4 m (the 1 ms torque hold); without the J̇q̇ term it would be 1e-3 m
    assert worst_p < 3e-4
    assert worst_th < 3e-4
    assert np.linalg.norm(qd) < 1e-3


def test_converges_from_an_initial_pose_error_like_a_critically_damped_pd():
    arm = PlanarArm()
    q, qd = np.array([0.3, 0.8, 0.6]), np.zeros(3)
    target = arm.tip(q) + np.array([0.02, -0.01, 0.0])
    theta = float(np.sum(q)) + 0.1
    ref = planar_frame(target, theta)
    gains = TrackingGains(K_P=(400.0,) * 6, K_D=(40.0,) * 6)
    ctl = CartesianMotionController(gains, InverseDynamicsConfig(axes=PLANAR))
    errors = []
    for _ in range(500):
        s = arm.state(q, qd)
        errors.append(float(np.linalg.norm(pose_error(ref, s.p_t, s.q_t)[:2])))
        q, qd = arm.step(q, qd, ctl.torque(ref, s), state=s)
    # e(t) = e0 (1 + ω t) exp(-ω t) with ω = 20 rad/s: 0.406 e0 at 0.1 s, no overshoot
    e0 = errors[0]
    assert errors[100] == pytest.approx(e0 * 3.0 * math.exp(-2.0), rel=0.05)
    assert errors[-1] < 1e-3 * e0
    assert abs(float(np.sum(q)) - theta) < 1e-3


def self_motion_velocity(arm, q, speed):
    s = arm.state(q, np.zeros(3))
    J = s.J[:2]
    null = np.eye(3) - np.linalg.pinv(J) @ J
    v = null @ np.array([1.0, -1.0, 1.0])
    return speed * v / np.linalg.norm(v)


@pytest.mark.parametrize("null_damping", [0.0, 10.0])
def test_null_space_damping_stops_self_motion_without_disturbing_the_task(null_damping):
    arm = PlanarArm()
    q = np.array([0.3, 0.8, 0.6])
    qd = self_motion_velocity(arm, q, 0.5)
    ref = planar_frame(arm.tip(q), 0.0)
    cfg = InverseDynamicsConfig(axes=POSITION_2D, null_damping=null_damping)
    ctl = CartesianMotionController(TrackingGains(), cfg)
    worst = 0.0
    for _ in range(1000):
        s = arm.state(q, qd)
        q, qd = arm.step(q, qd, ctl.torque(ref, s), state=s)
        worst = max(worst, float(np.linalg.norm(arm.tip(q) - ref.p)))
    assert worst < 1e-5  # the task point holds in both cases
    if null_damping > 0:
        assert np.linalg.norm(qd) < 1e-3  # exp(-10 s⁻¹ x 1 s) x 0.5 rad/s = 2.3e-5
    else:
        assert np.linalg.norm(qd) > 0.25  # the self-motion goes on undamped


def test_joint_velocity_reference_moves_the_arm_in_the_null_space_only():
    arm = PlanarArm()
    q0 = np.array([0.3, 0.8, 0.6])
    q, qd = q0.copy(), np.zeros(3)
    ref = planar_frame(arm.tip(q), 0.0)
    cfg = InverseDynamicsConfig(axes=POSITION_2D, null_damping=10.0)
    ctl = CartesianMotionController(TrackingGains(), cfg)
    worst = 0.0
    for _ in range(1000):
        s = arm.state(q, qd)
        tau = ctl.torque(ref, s, qdot_ref=np.array([0.5, 0.0, 0.0]))
        q, qd = arm.step(q, qd, tau, state=s)
        worst = max(worst, float(np.linalg.norm(arm.tip(q) - ref.p)))
    assert worst < 1e-5
    assert np.linalg.norm(q - q0) > 0.05  # reconfigured


class PointMass:
    """A 3-DOF Cartesian robot: joint space = tool position, B = m I, n = m g."""

    def __init__(self, mass=5.0):
        self.mass = mass
        self.J = np.zeros((6, 3))
        self.J[:3] = np.eye(3)

    def state(self, p, v):
        return ArmState(
            qdot=v,
            B=self.mass * np.eye(3),
            J=self.J,
            jdot_qdot=np.zeros(6),
            n=self.mass * np.array([0.0, 0.0, 9.81]),
            p_t=p,
            q_t=np.array([1.0, 0.0, 0.0, 0.0]),
        )

    def step(self, p, v, tau, force):
        v = v + DT * (tau - self.mass * np.array([0, 0, 9.81]) + force) / self.mass
        return p + DT * v, v


def run_point_mass(steps, force, **torque_kwargs):
    robot = PointMass()
    ctl = CartesianMotionController(TrackingGains(), InverseDynamicsConfig(axes=POSITION_3D))
    ref = FrameState(p=np.zeros(3), q=np.array([1.0, 0.0, 0.0, 0.0]))
    p, v = np.zeros(3), np.zeros(3)
    for _ in range(steps):
        tau = ctl.torque(ref, robot.state(p, v), **torque_kwargs)
        p, v = robot.step(p, v, tau, force)
    return p


def test_velocity_offset_displaces_the_tool_by_KD_over_KP_times_it():
    v_off = np.array([0.01, -0.02, 0.0, 0.0, 0.0, 0.0])
    p = run_point_mass(500, np.zeros(3), v_offset=v_off)
    assert np.allclose(p, 100.0 / 2500.0 * v_off[:3], atol=1e-7)


def test_torque_is_continuous_in_the_avoidance_inputs():
    arm = PlanarArm()
    s = arm.state(np.array([0.3, 0.8, 0.6]), np.array([0.1, 0.2, -0.1]))
    ctl = CartesianMotionController(
        TrackingGains(), InverseDynamicsConfig(axes=POSITION_2D, null_damping=5.0)
    )
    ref = planar_frame(s.p_t, 0.0)
    base = ctl.torque(ref, s)
    small = 1e-6
    d_cart = ctl.torque(ref, s, v_offset=np.full(6, small)) - base
    d_joint = ctl.torque(ref, s, qdot_ref=np.full(3, small)) - base
    assert 0.0 < np.linalg.norm(d_cart) < 1e-2 and 0.0 < np.linalg.norm(d_joint) < 1e-3


def test_measured_wrench_compensation_removes_the_contact_force_error():
    push = np.array([0.0, 0.0, 30.0])  # a constant environment force on the tool
    lagging = run_point_mass(1000, push)
    assert np.allclose(lagging, push / (5.0 * 2500.0), rtol=1e-3)  # static error h/(m K_P)
    compensated = run_point_mass(1000, push, wrench_measured=np.concatenate([push, np.zeros(3)]))
    assert np.allclose(compensated, 0.0, atol=1e-12)


@pytest.mark.parametrize("compensate", [True, False])
def test_impedance_on_a_real_inner_loop_against_the_paper_surface(compensate):
    # the whole chain: plan -> impedance (paper gains) -> this loop -> 5 kg point mass -> a
    # 46000 N/m surface at z = 0, force measured one step late. With the measured wrench
    # compensated the tool follows the compliant frame and the steady force is the series
    # K_p K_e/(K_p + K_e) x 5 mm = 41.7 N; without, the loop's own stiffness m K_P = 12500 N/m
    # joins the series: 25.0 N.
    plan = press_task_plan(PressTaskConfig(start_o=(0, 0, -0.004), standoff_m=0.002, hold_s=4.0))
    imp = ImpedanceFilter(ImpedanceGains())
    robot = PointMass()
    ctl = CartesianMotionController(TrackingGains(), InverseDynamicsConfig(axes=POSITION_3D))
    p, v, h = np.array([0.0, 0.0, -0.004]), np.zeros(3), np.zeros(6)
    forces = []
    for k in range(1, round(plan.path.phase_start_s("release") / DT) + 1):
        c = imp.step(DT, plan.sample(k * DT, np.eye(4)), h)
        tau = ctl.torque(c, robot.state(p, v), wrench_measured=h if compensate else None)
        p, v = robot.step(p, v, tau, h[:3])
        h = np.array([0.0, 0.0, -46000.0 * max(p[2], 0.0), 0.0, 0.0, 0.0])
        forces.append(-h[2])
    springs = (10200.0, 46000.0) + (() if compensate else (5.0 * 2500.0,))
    expected = 0.005 / sum(1.0 / k for k in springs)
    assert np.mean(forces[-1000:]) == pytest.approx(expected, rel=0.01)


def test_damped_pinv_is_exact_when_well_conditioned_and_bounded_when_singular():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(3, 5))
    assert np.allclose(damped_pinv(J, 0.05, 0.05), np.linalg.pinv(J), atol=1e-12)
    assert not damped_pinv(np.zeros((6, 3)), 0.05, 0.05).any()
    # a stretched planar arm: one singular value 0, bounded by 1 / (2 λ_max)
    arm = PlanarArm()
    stretched = arm.state(np.zeros(3), np.zeros(3)).J[:2]
    for q2 in (0.0, 1e-4, 1e-2, 0.1):
        near = arm.state(np.array([0.0, q2, 0.0]), np.zeros(3)).J[:2]
        assert np.linalg.norm(damped_pinv(near, 0.05, 0.05), 2) <= 1 / (2 * 0.05) + 1e-9
    sv = np.linalg.svd(stretched, compute_uv=False)
    assert sv.min() < 1e-12
    # continuous across the threshold
    A = np.diag([1.0, 0.05 + 1e-9])
    B = np.diag([1.0, 0.05 - 1e-9])
    assert np.allclose(damped_pinv(A, 0.05, 0.05), damped_pinv(B, 0.05, 0.05), atol=1e-6)


def test_torque_stays_finite_at_a_singular_configuration():
    arm = PlanarArm()
    s = arm.state(np.zeros(3), np.zeros(3))
    ref = planar_frame(s.p_t + np.array([0.05, 0.02, 0.0]), 0.0)  # beyond reach along x
    tau = CartesianMotionController(
        TrackingGains(), InverseDynamicsConfig(axes=POSITION_2D)
    ).torque(ref, s)
    assert np.isfinite(tau).all() and np.linalg.norm(tau) < 1e4


def test_pose_error_is_world_frame_and_sign_independent():
    R_t = rotz(0.3)
    q_t = quat_from_matrix(R_t)
    zeta = np.array([0.0, 0.02, 0.0])  # small world-frame rotation from the tool to the reference
    q_ref = quat_from_matrix(so3_exp(zeta) @ R_t)
    e = pose_error(FrameState(p=[1, 2, 3], q=q_ref), np.zeros(3), q_t)
    assert np.allclose(e[:3], [1, 2, 3])
    assert np.allclose(e[3:], zeta, atol=1e-6)  # 2ε = 2 sin(θ/2) axis ≈ the rotation vector
    flipped = pose_error(FrameState(p=[1, 2, 3], q=-q_ref), np.zeros(3), -q_t)
    assert np.allclose(flipped, e)


def test_task_command_and_tracking_command_shapes():
    arm = PlanarArm()
    s = arm.state(np.array([0.3, 0.8, 0.6]), np.zeros(3))
    cmd = tracking_command(planar_frame(s.p_t, float(np.sum([0.3, 0.8, 0.6]))), s, TrackingGains())
    assert np.allclose(cmd.accel, 0.0, atol=1e-12) and not cmd.wrench.any()
    tau = task_torque(s, cmd, InverseDynamicsConfig(axes=PLANAR))
    assert np.allclose(tau, s.n)  # at rest on the reference: gravity compensation only
    with pytest.raises(MotionControlError, match="accel"):
        TaskCommand(accel=np.zeros(5))


@pytest.mark.parametrize(
    ("field", "value"),
    [("B", np.eye(2)), ("J", np.zeros((3, 3))), ("jdot_qdot", np.zeros(3)), ("n", np.zeros(4)),
     ("q_t", np.array([2.0, 0, 0, 0])), ("p_t", np.array([np.nan, 0, 0]))],
)  # fmt: skip
def test_arm_state_validation_names_the_field(field, value):
    good = PlanarArm().state(np.array([0.3, 0.8, 0.6]), np.zeros(3))
    kwargs = {
        name: getattr(good, name) for name in ("qdot", "B", "J", "jdot_qdot", "n", "p_t", "q_t")
    }
    kwargs[field] = value
    with pytest.raises(MotionControlError, match=field):
        ArmState(**kwargs)


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"),
    [
        (InverseDynamicsConfig, {"axes": (False,) * 6}, "axes"),
        (InverseDynamicsConfig, {"axes": (True,) * 5}, "axes"),
        (InverseDynamicsConfig, {"null_damping": -1.0}, "null_damping"),
        (InverseDynamicsConfig, {"max_damping": 0.0}, "max_damping"),
        (TrackingGains, {"K_P": (1.0,) * 5}, "K_P"),
        (TrackingGains, {"K_D": (1.0, 1.0, 1.0, 1.0, 1.0, -1.0)}, "K_D"),
    ],
)
def test_config_validation_names_the_field(cls, kwargs, field):
    with pytest.raises(MotionControlError, match=field):
        cls(**kwargs)


def reference_task_torque(arm, command, config, qdot_ref=None):
    """The law as the module docstring writes it, with the explicit damped pseudo-inverse."""
    rows = np.array(config.axes)
    J = arm.J[rows]
    J_pinv = damped_pinv(J, config.singular_threshold, config.max_damping)
    qdd = J_pinv @ (command.accel[rows] - arm.jdot_qdot[rows])
    if config.null_damping > 0.0:
        ref = np.zeros(arm.dof) if qdot_ref is None else qdot_ref
        qdd = qdd + (np.eye(arm.dof) - J_pinv @ J) @ (config.null_damping * (ref - arm.qdot))
    return arm.B @ qdd + arm.n + arm.J.T @ command.wrench


@pytest.mark.parametrize("seed", range(4))
def test_task_torque_equals_the_damped_pseudo_inverse_law_everywhere(seed):
    # away from singularities task_torque solves with J Jᵀ instead of an SVD; near them it
    # takes the SVD: both must give the documented law
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(7, 7))
    B = A @ A.T + 7 * np.eye(7)
    well = rng.normal(size=(6, 7))
    rank_deficient = well.copy()
    rank_deficient[5] = rank_deficient[4] + 1e-3 * rng.normal(size=7)  # one σ ≈ 1e-3
    for J in (well, rank_deficient):
        arm = ArmState(
            qdot=rng.normal(size=7), B=B, J=J, jdot_qdot=rng.normal(size=6),
            n=rng.normal(size=7), p_t=np.zeros(3), q_t=np.array([1.0, 0, 0, 0]),
        )  # fmt: skip
        cmd = TaskCommand(accel=rng.normal(size=6), wrench=rng.normal(size=6))
        ref = rng.normal(size=7)
        for config in (
            InverseDynamicsConfig(),
            InverseDynamicsConfig(null_damping=10.0),
            InverseDynamicsConfig(axes=POSITION_3D, null_damping=3.0),
        ):
            for qdot_ref in (None, ref):
                expected = reference_task_torque(arm, cmd, config, qdot_ref)
                got = task_torque(arm, cmd, config, qdot_ref)
                np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    sv = np.linalg.svd(rank_deficient, compute_uv=False)
    assert sv.min() < InverseDynamicsConfig().singular_threshold < np.linalg.svd(well)[1].min()


def test_unchecked_arm_state_holds_the_arrays_given():
    good = PlanarArm().state(np.array([0.3, 0.8, 0.6]), np.zeros(3))
    fields = ("qdot", "B", "J", "jdot_qdot", "n", "p_t", "q_t")
    fast = ArmState.unchecked(*(getattr(good, name) for name in fields))
    for name in fields:
        assert getattr(fast, name) is getattr(good, name)
    assert fast.dof == 3
