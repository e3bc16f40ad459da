"""Hybrid force/motion control (paper B, eqs. 19-20) on a planar 2-link arm against a wall.

The arm (written here: the textbook 2R arm with uniform links, gravity along -y) presses its tip
on the wall ``x = x_w`` (a frictionless spring of 46000 N/m, paper B's wooden surface) while
sliding along it in y. The object frame estimated for the wall has ``z_o`` pointing into it,
as in paper B, so the surface frame's outward normal is ``-z_o = -x_w``. The force sensor
reading of one 1 ms step is used in the next.
"""

import math

import numpy as np
import pytest

from zenoh_teleop.common.arm.hybrid_control import (
    ForcePI,
    HybridControlError,
    HybridForceMotionController,
    HybridGains,
    selection_matrices,
    surface_rotation,
)
from zenoh_teleop.common.arm.motion_control import ArmState, InverseDynamicsConfig
from zenoh_teleop.common.arm.trajectory import FrameState, TrapezoidalSegment
from zenoh_teleop.common.math.geometry import rotx, rotz
from zenoh_teleop.common.math.quaternion import quat_from_matrix

DT = 1e-3
K_WALL = 46000.0
POSITION_2D = (True, True, False, False, False, False)
# object frame of the wall: x_o = y_w, y_o = z_w, z_o = x_w (into the wall)
R_WO = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


class TwoLinkArm:
    """Planar 2R arm with uniform links (mass m, length l, inertia m l²/12 about the centre)."""

    def __init__(self, m=(3.0, 2.0), l=(0.5, 0.4), gravity=9.81):
        self.m, self.l, self.g = m, l, gravity

    def tip(self, q):
        l1, l2 = self.l
        return np.array(
            [l1 * math.cos(q[0]) + l2 * math.cos(q[0] + q[1]),
             l1 * math.sin(q[0]) + l2 * math.sin(q[0] + q[1]), 0.0]
        )  # fmt: skip

    def state(self, q, qd):
        (m1, m2), (l1, l2), g = self.m, self.l, self.g
        c1, s1, c2, s2 = math.cos(q[0]), math.sin(q[0]), math.cos(q[1]), math.sin(q[1])
        c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
        lc1, lc2, I1, I2 = l1 / 2, l2 / 2, m1 * l1**2 / 12, m2 * l2**2 / 12
        b11 = m1 * lc1**2 + I1 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I2
        b12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
        b22 = m2 * lc2**2 + I2
        h = m2 * l1 * lc2 * s2
        n = np.array(
            [-h * (2 * qd[0] * qd[1] + qd[1] ** 2) + (m1 * lc1 + m2 * l1) * g * c1
             + m2 * lc2 * g * c12,
             h * qd[0] ** 2 + m2 * lc2 * g * c12]
        )  # fmt: skip
        J = np.zeros((6, 2))
        J[0] = [-l1 * s1 - l2 * s12, -l2 * s12]
        J[1] = [l1 * c1 + l2 * c12, l2 * c12]
        J[5] = [1.0, 1.0]
        w1, w12 = qd[0], qd[0] + qd[1]
        jdqd = np.zeros(6)
        jdqd[:2] = [-l1 * c1 * w1**2 - l2 * c12 * w12**2, -l1 * s1 * w1**2 - l2 * s12 * w12**2]
        return ArmState(
            qdot=np.array(qd, dtype=float),
            B=np.array([[b11, b12], [b12, b22]]),
            J=J,
            jdot_qdot=jdqd,
            n=n,
            p_t=self.tip(q),
            q_t=quat_from_matrix(rotz(q[0] + q[1])),
        )

    def step(self, s, q, tau, wrench):
        qd = s.qdot + DT * np.linalg.solve(s.B, tau - s.n + s.J.T @ wrench)
        return q + DT * qd, qd


def test_arm_model_conserves_energy():
    # guards the hand-written dynamics: no torque, no friction -> constant energy
    arm = TwoLinkArm()
    (m1, m2), (l1, l2), g = arm.m, arm.l, arm.g

    def energy(q, qd):
        s = arm.state(q, qd)
        y1 = l1 / 2 * math.sin(q[0])
        y2 = l1 * math.sin(q[0]) + l2 / 2 * math.sin(q[0] + q[1])
        return 0.5 * qd @ s.B @ qd + g * (m1 * y1 + m2 * y2)

    q, qd = np.array([0.4, 1.0]), np.array([1.0, -2.0])
    e0 = energy(q, qd)
    for _ in range(2000):  # RK4 at 0.1 ms keeps the integration error negligible

        def f(x):
            s = arm.state(x[:2], x[2:])
            return np.concatenate([x[2:], np.linalg.solve(s.B, -s.n)])

        x = np.concatenate([q, qd])
        k1 = f(x)
        k2 = f(x + 5e-5 * k1)
        k3 = f(x + 5e-5 * k2)
        k4 = f(x + 1e-4 * k3)
        x = x + 1e-4 / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q, qd = x[:2], x[2:]
    assert energy(q, qd) == pytest.approx(e0, abs=1e-6)


def slide_on_wall(gains, disturbance=(0.0, 0.0), lambda_d=20.0, settle_s=1.0):
    """Press with ``lambda_d`` while sliding 8 cm along the wall; histories of λ and e_y."""
    arm = TwoLinkArm()
    q = np.array([-0.4, 1.6])
    s = arm.state(q, np.zeros(2))
    x_wall = s.p_t[0]  # the tip starts touching the wall
    theta = float(np.sum(q))
    seg = TrapezoidalSegment(s.p_t, s.p_t + np.array([0.0, 0.08, 0.0]), 0.1, 0.5)
    ctl = HybridForceMotionController(gains, InverseDynamicsConfig(axes=POSITION_2D))
    R_ws = surface_rotation(R_WO)
    h = np.zeros(6)
    lam, e_y, x_tip = [], [], []
    for k in range(round((seg.duration_s + settle_s) / DT)):
        p, v, a = seg.sample(k * DT)
        ref = FrameState(p=p + np.array([0.3, 0.0, 0.0]), q=quat_from_matrix(rotz(theta)), v=v, a=a)
        tau = ctl.torque(DT, R_ws, ref, s, h, lambda_d)
        q, qd = arm.step(s, q, tau + np.asarray(disturbance), h)
        s = arm.state(q, qd)
        depth = s.p_t[0] - x_wall
        h = np.array([-K_WALL * max(depth, 0.0), 0, 0, 0, 0, 0])
        lam.append(-h[0])
        e_y.append(s.p_t[1] - seg.sample((k + 1) * DT)[0][1])
        x_tip.append(depth)
    return np.array(lam), np.array(e_y), np.array(x_tip)


def test_reaches_the_commanded_force_and_tracks_the_slide():
    # the reference's normal component (3 cm into the wall) is ignored: force controls it
    lam, e_y, depth = slide_on_wall(HybridGains())
    assert lam[-1] == pytest.approx(20.0, rel=0.01)
    assert depth[-1] == pytest.approx(20.0 / K_WALL, rel=0.01)
    assert lam[len(lam) // 2 :].min() > 0.0  # never leaves the wall while sliding
    # the force build-up couples into y through the arm's inertia; the motion PD absorbs it
    assert np.abs(e_y).max() < 5e-4
    assert abs(e_y[-1]) < 1e-5


def test_integral_action_removes_a_model_error_that_the_proportional_part_leaves():
    disturbance = np.array([4.0, -2.0])  # unmodelled joint torques (N m), e.g. friction
    lam_pi, e_y, _ = slide_on_wall(HybridGains(), disturbance)
    assert lam_pi[-200:].mean() == pytest.approx(20.0, rel=0.05)
    assert lam_pi[-1] == pytest.approx(20.0, rel=0.01)
    assert np.abs(e_y).max() < 3e-3  # the motion PD alone meets the disturbance along y
    lam_p, _, _ = slide_on_wall(HybridGains(K_I_force=0.0), disturbance)
    assert abs(lam_p[-1] - 20.0) > 0.05 * 20.0


def test_force_pi_anti_windup_bounds_the_integral_without_contact():
    gains = HybridGains(K_I_force=20.0, force_limit_N=80.0, integral_limit_N=30.0)
    pi = ForcePI(gains)
    for _ in range(10000):  # 10 s reaching for a surface that is not there
        out = pi.update(DT, np.array([50.0]), np.array([0.0]))
    assert gains.K_I_force * abs(pi.integral[0]) <= 30.0 + 1e-9
    assert out[0] <= 80.0
    # output saturation alone also stops the integration (conditional integration)
    tight = ForcePI(HybridGains(K_I_force=20.0, force_limit_N=60.0, integral_limit_N=1e6))
    for _ in range(10000):
        out = tight.update(DT, np.array([50.0]), np.array([0.0]))
    assert out[0] == pytest.approx(60.0)
    # λ_d + K_P e = 60 N already saturates: the integral never grows beyond one step
    assert 20.0 * tight.integral[0] <= 20.0 * DT * 50.0
    # when the contact force overshoots, the command drops below the desired force at once
    out = tight.update(DT, np.array([50.0]), np.array([70.0]))
    assert out[0] < 50.0
    tight.reset()
    assert not tight.integral.any()


def test_selection_matrices_split_the_surface_axes():
    R_ws = surface_rotation(rotz(0.4) @ rotx(-0.7))
    S_f, S_v = selection_matrices(R_ws, (False, False, True, False, False, False))
    assert S_f.shape == (6, 1) and S_v.shape == (6, 5)
    S = np.hstack([S_f, S_v])
    assert np.allclose(S.T @ S, np.eye(6), atol=1e-12)
    assert np.allclose(S_f[:3, 0], -(rotz(0.4) @ rotx(-0.7))[:, 2])  # outward = -z_o
    assert not S_f[3:].any()


def test_surface_rotation_is_right_handed_for_any_normal():
    rng = np.random.default_rng(1)
    for _ in range(20):
        n_o = rng.normal(size=3)
        R_wo = rotz(rng.uniform(-3, 3)) @ rotx(rng.uniform(-3, 3))
        R_ws = surface_rotation(R_wo, n_o)
        assert np.allclose(R_ws.T @ R_ws, np.eye(3), atol=1e-12)
        assert np.linalg.det(R_ws) == pytest.approx(1.0)
        assert np.allclose(R_ws[:, 2], R_wo @ n_o / np.linalg.norm(n_o))
    # the object's x along the normal falls back to its y
    R_ws = surface_rotation(np.eye(3), (1.0, 0.0, 0.0))
    assert np.allclose(R_ws[:, 0], [0, 1, 0]) and np.allclose(R_ws[:, 2], [1, 0, 0])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"K_P_motion": (1.0,) * 5}, "K_P_motion"),
        ({"K_D_motion": (1.0, 1.0, 1.0, 1.0, 1.0, 0.0)}, "K_D_motion"),
        ({"K_I_force": -1.0}, "K_I_force"),
        ({"K_V_force": 0.0}, "K_V_force"),
        ({"force_limit_N": float("inf")}, "force_limit_N"),
        ({"force_axes": (True,) * 6}, "force_axes"),
        ({"force_axes": (False,) * 6}, "force_axes"),
    ],
)
def test_gain_validation_names_the_field(kwargs, field):
    with pytest.raises(HybridControlError, match=field):
        HybridGains(**kwargs)


def test_bad_inputs_are_rejected():
    arm = TwoLinkArm()
    s = arm.state(np.array([-0.4, 1.6]), np.zeros(2))
    ctl = HybridForceMotionController(HybridGains(), InverseDynamicsConfig(axes=POSITION_2D))
    ref = FrameState(p=s.p_t, q=s.q_t)
    R_ws = surface_rotation(R_WO)
    with pytest.raises(HybridControlError, match="R_ws"):
        ctl.command(DT, 2.0 * R_ws, ref, s, np.zeros(6), 10.0)
    with pytest.raises(HybridControlError, match="wrench"):
        ctl.command(DT, R_ws, ref, s, np.zeros(3), 10.0)
    with pytest.raises(HybridControlError, match="dt_s"):
        ctl.command(-DT, R_ws, ref, s, np.zeros(6), 10.0)
    with pytest.raises(HybridControlError, match="outward_normal_o"):
        surface_rotation(R_WO, (0.0, 0.0, 0.0))
