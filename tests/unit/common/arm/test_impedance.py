"""Paper B's visual impedance with a perfect inner loop: tool = compliant frame.

The environment is a frictionless spring surface (paper B's wooden plane, 46000 N/m unless
stated) that only pushes; the wrench it exerts is measured at the end of one 1 ms step and
used in the next, as an F/T sensor would. Which steady-force formula applies:

* in general the impedance spring and the surface are in series: the steady force is
  ``K_p K_e / (K_p + K_e)`` times the planned penetration;
* only when the surface is much stiffer than ``K_p`` is that ``≈ K_p`` times it (the paper's
  "rigid" reading). With the paper's gains (10200 N/m) against 46000 N/m this is 18 % off:
  41.7 N, not 51 N, for 5 mm.

The lightly damped contact oscillation (decay time 2 M_p / D_p = 3 s) is averaged out over the
last 2 s of a long hold.
"""

import math

import numpy as np
import pytest

from zenoh_teleop.common.arm.impedance import (
    ImpedanceError,
    ImpedanceFilter,
    ImpedanceGains,
    ImpedanceState,
    rotational_spring,
)
from zenoh_teleop.common.arm.trajectory import FrameState, PressTaskConfig, press_task_plan
from zenoh_teleop.common.math.geometry import make_pose, rotx, rotz, so3_exp, so3_log
from zenoh_teleop.common.math.quaternion import (
    quat_from_matrix,
    quat_from_rotvec,
    quat_multiply,
    quat_to_matrix,
    quat_to_rotvec,
)

DT = 1e-3
K_SURFACE = 46000.0
DEPTH = 0.005
IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])
# a tilted, shifted object estimate: the surface is the object's z = 0 plane, z_o points inward
G_WO = make_pose(rotz(0.6) @ rotx(0.25), np.array([0.4, -0.1, 0.2]))


def surface_wrench(p_tool, k_e=K_SURFACE, g_wo=G_WO):
    """Wrench of a spring surface on the tool (pushes out along -z_o when penetrated)."""
    inward = g_wo[:3, 2]
    depth = float(inward @ (p_tool - g_wo[:3, 3]))
    return np.concatenate([-k_e * max(depth, 0.0) * inward, np.zeros(3)])


def run_press(gains, k_e, cfg, t_end=None, reference=None):
    """Force history (N, pressing positive) until ``t_end`` (default: the end of the hold).

    The planned frame is the press task of ``cfg`` through ``G_WO``, or ``reference(t)``.
    """
    if reference is None:
        plan = press_task_plan(cfg)
        t_end = plan.path.phase_start_s("release") if t_end is None else t_end
        reference = lambda t: plan.sample(t, G_WO)  # noqa: E731
    imp = ImpedanceFilter(gains)
    h = np.zeros(6)
    forces, frames = [], []
    for k in range(1, round(t_end / DT) + 1):
        planned = reference(k * DT)
        c = imp.step(DT, planned, h)
        h = surface_wrench(c.p, k_e)
        forces.append(float(np.linalg.norm(h[:3])))
        frames.append((planned, c))
    return np.array(forces), frames


def near_surface_press(**kw):
    """The paper's press (5 mm at 0.01 m/s, trapezoidal), started 2 mm off the surface."""
    base = {"start_o": (0.0, 0.0, -0.004), "standoff_m": 0.002, "depth_m": DEPTH, "hold_s": 6.0}
    return PressTaskConfig(**(base | kw))


def test_default_gains_are_the_papers():
    g = ImpedanceGains()
    assert g.K_p == (10200.0,) * 3 and g.M_p == (40.0,) * 3 and g.D_p == (26.3,) * 3
    assert g.M_o == (15.0,) * 3 and g.D_o == (17.4,) * 3 and g.K_o == (3.0,) * 3
    assert ImpedanceGains.isotropic() == g


def test_free_space_the_compliant_frame_is_the_plan():
    # the estimate puts the surface 2 cm before the real one: the path never reaches it
    cfg = PressTaskConfig(start_o=(0.0, 0.0, -0.05), contact_o=(0.0, 0.0, -0.02), hold_s=0.5)
    plan = press_task_plan(cfg)
    imp = ImpedanceFilter(ImpedanceGains())
    worst = 0.0
    for k in range(1, round(plan.path.phase_start_s("release") / DT) + 1):
        planned = plan.sample(k * DT, G_WO)
        h = surface_wrench(planned.p)  # the real surface at z_o = 0 is never reached
        assert not h.any()
        c = imp.step(DT, planned, h)
        worst = max(
            worst, float(np.abs(c.p - planned.p).max()), float(np.abs(c.q - planned.q).max())
        )
    assert worst < 1e-12


def test_steady_force_is_the_series_stiffness_times_depth_against_the_paper_surface():
    forces, _ = run_press(ImpedanceGains(), K_SURFACE, near_surface_press())
    steady = forces[-2000:].mean()
    series = 10200.0 * K_SURFACE / (10200.0 + K_SURFACE) * DEPTH  # 41.74 N
    assert steady == pytest.approx(series, rel=0.01)
    # the rigid-surface reading K_p * depth = 51 N does not apply here
    assert abs(steady - 10200.0 * DEPTH) > 0.15 * 10200.0 * DEPTH


def test_steady_force_is_Kp_times_depth_when_the_surface_is_much_stiffer():
    k_p = K_SURFACE / 100.0  # surface 100x stiffer than the impedance spring
    forces, _ = run_press(ImpedanceGains.isotropic(K_p=k_p), K_SURFACE, near_surface_press())
    steady = forces[-2000:].mean()
    assert steady == pytest.approx(k_p * DEPTH, rel=0.05)
    assert steady == pytest.approx(k_p * K_SURFACE / (k_p + K_SURFACE) * DEPTH, rel=0.01)


def test_ramped_reference_limits_the_impact_spike_a_step_does_not():
    series = 10200.0 * K_SURFACE / (10200.0 + K_SURFACE) * DEPTH
    bound = 1.35 * series  # stated bound on the impact spike (measured 1.22x for the ramp)
    ramp, _ = run_press(ImpedanceGains(), K_SURFACE, near_surface_press(hold_s=1.0))
    assert ramp.max() < bound

    surface_point = G_WO[:3, 3]
    inward = G_WO[:3, 2]
    q_d = quat_from_matrix(G_WO[:3, :3])

    def step_reference(t):
        depth = DEPTH if t >= 0.2 else 0.0
        return FrameState(p=surface_point + depth * inward, q=q_d)

    step, _ = run_press(ImpedanceGains(), K_SURFACE, None, t_end=2.0, reference=step_reference)
    assert step.max() > bound
    assert step.max() > 1.8 * series  # a lightly damped step overshoots by almost 100 %


def test_symplectic_integration_keeps_a_very_stiff_contact_stable():
    # 100x the paper's surface: sqrt((K_p + K_e)/M_p) dt = 0.34 at 1 kHz. The loop through the
    # measured force grows by 2.8 % a step with an exact zero-order-hold filter and 5.6 % with
    # explicit Euler; the semi-implicit scheme keeps the physical decay (time constant 3 s).
    cfg = near_surface_press(press_speed=0.002, hold_s=2.0)
    forces, _ = run_press(ImpedanceGains(), 100 * K_SURFACE, cfg)
    hold = forces[-2000:]
    assert np.isfinite(forces).all() and hold.min() > 0.0  # never loses contact
    early, late = np.ptp(hold[:500]), np.ptp(hold[-500:])
    assert late < 0.8 * early  # exp(-1.5 s / 3 s) = 0.61 expected


def test_outputs_are_time_derivatives_of_each_other():
    a, b = 0.4, 0.3  # planned orientation rotz(a t) rotx(b t)

    def planned(t):
        R = rotz(a * t) @ rotx(b * t)
        omega = np.array([b * math.cos(a * t), b * math.sin(a * t), a])
        alpha = np.array([-a * b * math.sin(a * t), a * b * math.cos(a * t), 0.0])
        p = np.array([0.1 * math.sin(t), 0.0, 0.05 * t])
        v = np.array([0.1 * math.cos(t), 0.0, 0.05])
        acc = np.array([-0.1 * math.sin(t), 0.0, 0.0])
        return FrameState(p=p, q=quat_from_matrix(R), v=v, omega=omega, a=acc, alpha=alpha)

    imp = ImpedanceFilter(ImpedanceGains.isotropic(K_p=400.0, K_o=3.0))
    out = []
    for k in range(1, 1501):
        t = k * DT
        wrench = np.array([5 * math.sin(3 * t), 2.0, 0, 0.5 * math.cos(2 * t), 0.3, -0.2])
        out.append(imp.step(DT, planned(t), wrench))
    for c0, c1 in zip(out[500:-1:97], out[501::97], strict=True):
        assert np.allclose((c1.p - c0.p) / DT, 0.5 * (c0.v + c1.v), atol=2e-4)
        assert np.allclose((c1.v - c0.v) / DT, 0.5 * (c0.a + c1.a), atol=2e-3)
        omega_fd = so3_log(c1.R @ c0.R.T) / DT
        assert np.allclose(omega_fd, 0.5 * (c0.omega + c1.omega), atol=2e-4)
        assert np.allclose((c1.omega - c0.omega) / DT, 0.5 * (c0.alpha + c1.alpha), atol=2e-3)


def run_orientation(imp, planned_at, torque_at, t_end, dt=0.02):
    """Compliant frames of a torque-driven orientation impedance at ``dt``."""
    frames = []
    for k in range(1, round(t_end / dt) + 1):
        d = planned_at(k * dt)
        frames.append((d, imp.step(dt, d, np.concatenate([np.zeros(3), torque_at(d)]))))
    return frames


@pytest.mark.parametrize("angle_deg", [30.0, 60.0])
def test_orientation_settles_where_Ko_sin_theta_balances_the_torque(angle_deg):
    R_d = rotz(0.5) @ rotx(0.2)
    d = FrameState(p=np.zeros(3), q=quat_from_matrix(R_d))
    axis_d = np.array([1.0, 2.0, -2.0]) / 3.0
    k_o = 3.0
    mu_world = R_d @ axis_d * k_o * math.sin(math.radians(angle_deg))
    imp = ImpedanceFilter(ImpedanceGains())
    frames = run_orientation(imp, lambda t: d, lambda _: mu_world, t_end=90.0)
    deviation = quat_to_rotvec(imp.state.q_dc)
    assert np.allclose(deviation, math.radians(angle_deg) * axis_d, atol=2e-3)
    assert np.allclose(frames[-1][1].R, R_d @ so3_exp(deviation), atol=1e-9)


def test_orientation_converges_back_the_short_way_from_a_large_deviation():
    axis = np.array([0.0, 0.6, 0.8])
    start = ImpedanceState(q_dc=quat_from_rotvec(math.radians(170.0) * axis))
    imp = ImpedanceFilter(ImpedanceGains(), state=start)
    d = FrameState(p=np.zeros(3), q=IDENTITY_Q)
    frames = run_orientation(imp, lambda t: d, lambda _: np.zeros(3), t_end=45.0)
    angles = [float(np.linalg.norm(so3_log(c.R))) for _, c in frames]
    assert max(angles) <= math.radians(170.0) + 1e-9
    assert angles[-1] < 1e-2


def test_spring_and_dynamics_do_not_depend_on_the_quaternion_sign():
    rng = np.random.default_rng(3)
    K_o = np.array([1.0, 3.0, 7.0])
    for _ in range(20):
        q = quat_from_rotvec(rng.uniform(-3.0, 3.0, 3))
        assert np.allclose(rotational_spring(K_o, q), rotational_spring(K_o, -q), atol=1e-15)
    # same run from (q_dc, q_d) and (-q_dc, -q_d): the same compliant rotations
    q_dc = quat_from_rotvec(np.array([0.4, -1.2, 0.9]))
    q_d = quat_from_rotvec(np.array([-0.3, 0.2, 2.5]))
    gains = ImpedanceGains(K_o=(1.0, 3.0, 7.0))
    runs = []
    for sign in (1.0, -1.0):
        imp = ImpedanceFilter(gains, state=ImpedanceState(q_dc=sign * q_dc))
        d = FrameState(p=np.zeros(3), q=sign * q_d)
        runs.append(run_orientation(imp, lambda t, d=d: d, lambda _: np.array([0.2, 0, 0]), 5.0))
    for (_, a), (_, b) in zip(*runs, strict=True):
        assert np.allclose(a.R, b.R, atol=1e-12)
        assert np.allclose(a.omega, b.omega, atol=1e-12)


def test_deviation_is_held_in_the_planned_frame_while_it_turns():
    # torque fixed in the planned frame: the same steady deviation as for a fixed plan,
    # and with no torque the compliant frame turns exactly with the plan
    omega_d = np.array([0.0, 0.0, 0.5])

    def turning(t):
        return FrameState(p=np.zeros(3), q=quat_from_rotvec(omega_d * t), omega=omega_d)

    mu_d = np.array([1.5, 0.0, 0.0])
    imp = ImpedanceFilter(ImpedanceGains())
    run_orientation(imp, turning, lambda d: d.R @ mu_d, t_end=45.0)
    assert np.allclose(quat_to_rotvec(imp.state.q_dc), [math.radians(30.0), 0, 0], atol=2e-3)

    free = ImpedanceFilter(ImpedanceGains())
    for d, c in run_orientation(free, turning, lambda d: np.zeros(3), t_end=5.0):
        assert np.allclose(c.R, d.R, atol=1e-12) and np.allclose(c.omega, d.omega)


def test_zero_stiffness_is_an_admittance_driven_by_the_extra_input():
    gains = ImpedanceGains.isotropic(K_p=0.0, K_o=0.0)
    imp = ImpedanceFilter(gains)
    d = FrameState(p=np.zeros(3), q=IDENTITY_Q)
    coupling = np.array([2.63, 0.0, -5.26, 0.0, 0.0, 1.74])
    for _ in range(1500):
        c = imp.step(0.01, d, np.zeros(6), wrench_extra=coupling)
    # terminal speed f/D: M Δp̈ + D Δṗ = h + h_extra
    assert np.allclose(c.v, [0.1, 0.0, -0.2], atol=1e-4)
    assert np.allclose(c.omega, [0.0, 0.0, 0.1], atol=1e-4)

    cancel = ImpedanceFilter(gains)
    h = np.array([3.0, -1.0, 2.0, 0.1, 0.2, 0.3])
    for _ in range(100):
        c = cancel.step(DT, d, h, wrench_extra=-h)
    assert np.allclose(c.p, 0.0) and np.allclose(c.R, np.eye(3))


def test_reset_returns_to_the_plan():
    imp = ImpedanceFilter(ImpedanceGains())
    d = FrameState(p=np.zeros(3), q=IDENTITY_Q)
    imp.step(DT, d, np.array([10.0, 0, 0, 0, 0, 1.0]))
    assert imp.state.dv.any()
    imp.reset()
    c = imp.step(DT, d, np.zeros(6))
    assert np.allclose(c.p, 0.0) and np.allclose(quat_to_matrix(c.q), np.eye(3))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"M_p": (40.0, 0.0, 40.0)}, "M_p"),
        ({"D_p": (26.3, 26.3, -1.0)}, "D_p"),
        ({"D_o": (0.0, 0.0, 0.0)}, "D_o"),
        ({"K_p": (10200.0, -1.0, 10200.0)}, "K_p"),
        ({"K_o": (3.0, 3.0)}, "K_o"),
        ({"M_o": (15.0, float("nan"), 15.0)}, "M_o"),
    ],
)
def test_gain_validation_names_the_field(kwargs, field):
    with pytest.raises(ImpedanceError, match=field):
        ImpedanceGains(**kwargs)


def test_bad_step_inputs_are_rejected():
    imp = ImpedanceFilter(ImpedanceGains())
    d = FrameState(p=np.zeros(3), q=IDENTITY_Q)
    with pytest.raises(ImpedanceError, match="dt_s"):
        imp.step(0.0, d, np.zeros(6))
    with pytest.raises(ImpedanceError, match="wrench"):
        imp.step(DT, d, np.zeros(3))
    with pytest.raises(ImpedanceError, match="wrench_extra"):
        imp.step(DT, d, np.zeros(6), wrench_extra=np.full(6, np.inf))
    with pytest.raises(ImpedanceError, match="q_dc"):
        ImpedanceState(q_dc=np.array([2.0, 0.0, 0.0, 0.0]))


def reference_step(gains, s, dt, planned, h):
    """The scheme of the module docstring written with numpy arrays (the float-based
    ImpedanceFilter.step must agree with it)."""
    M_p, D_p, K_p = (np.array(g) for g in (gains.M_p, gains.D_p, gains.K_p))
    M_o, D_o, K_o = (np.array(g) for g in (gains.M_o, gains.D_o, gains.K_o))
    dv = (M_p * s.dv + dt * (h[:3] - K_p * s.dp)) / (M_p + dt * D_p)
    dp = s.dp + dt * dv
    da = (h[:3] - D_p * dv - K_p * dp) / M_p
    R_d = quat_to_matrix(planned.q)
    mu_d = R_d.T @ h[3:]
    dw = (M_o * s.dw + dt * (mu_d - rotational_spring(K_o, s.q_dc))) / (M_o + dt * D_o)
    q_dc = quat_multiply(quat_from_rotvec(dw * dt), s.q_dc)
    q_dc = q_dc / np.linalg.norm(q_dc)
    q_dc = -q_dc if q_dc[0] < 0.0 else q_dc
    dw_rate = (mu_d - D_o * dw - rotational_spring(K_o, q_dc)) / M_o
    q_c = quat_multiply(planned.q, q_dc)
    dw_w = R_d @ dw
    compliant = FrameState(
        planned.p + dp, q_c / np.linalg.norm(q_c), planned.v + dv, planned.omega + dw_w,
        planned.a + da, planned.alpha + R_d @ dw_rate + np.cross(planned.omega, dw_w),
    )  # fmt: skip
    return ImpedanceState(dp, dv, q_dc, dw), compliant


def test_step_equals_the_array_form_of_the_scheme() -> None:
    rng = np.random.default_rng(5)
    gains = ImpedanceGains(
        M_p=(40.0, 30.0, 20.0), D_p=(26.3, 40.0, 10.0), K_p=(10200.0, 0.0, 500.0),
        M_o=(15.0, 5.0, 2.0), D_o=(17.4, 3.0, 1.0), K_o=(3.0, 0.0, 8.0),
    )  # fmt: skip
    imp = ImpedanceFilter(gains)
    state = imp.state
    for _ in range(300):
        planned = FrameState(
            rng.normal(size=3), quat_from_rotvec(rng.normal(size=3)), rng.normal(size=3),
            rng.normal(size=3), rng.normal(size=3), rng.normal(size=3),
        )  # fmt: skip
        h, extra = 20.0 * rng.normal(size=6), 5.0 * rng.normal(size=6)
        state, expected = reference_step(gains, state, DT, planned, h + extra)
        got = imp.step(DT, planned, h, extra)
        for name in ("p", "q", "v", "omega", "a", "alpha"):
            np.testing.assert_allclose(
                getattr(got, name), getattr(expected, name), rtol=1e-10, atol=1e-12
            )
        for name in ("dp", "dv", "q_dc", "dw"):
            np.testing.assert_allclose(
                getattr(imp.state, name), getattr(state, name), rtol=1e-10, atol=1e-13
            )
        state = imp.state  # compare steps, not accumulated round-off
