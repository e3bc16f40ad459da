"""Trapezoidal segments, the press task of paper B and its mapping through the object estimate."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.arm.trajectory import (
    FrameState,
    Hold,
    PiecewisePath,
    PressTaskConfig,
    TrajectoryError,
    TrapezoidalSegment,
    press_task_plan,
)
from zenoh_teleop.common.math.geometry import make_pose, rotx, rotz
from zenoh_teleop.common.math.quaternion import quat_from_matrix, quat_to_matrix

points = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)


def test_trapezoid_reaches_cruise_with_the_textbook_duration():
    seg = TrapezoidalSegment([0, 0, 0], [0.3, 0.4, 0.0], cruise_speed=0.1, accel=0.05)
    # 0.5 m: 2 s ramps covering 0.1 m each, 3 s cruise
    assert seg.duration_s == pytest.approx(2.0 + 3.0 + 2.0)
    _, v, a = seg.sample(3.5)
    assert np.linalg.norm(v) == pytest.approx(0.1)
    assert np.allclose(a, 0.0)
    assert np.allclose(v / 0.1, [0.6, 0.8, 0.0])
    _, _, a_ramp = seg.sample(1.0)
    assert np.linalg.norm(a_ramp) == pytest.approx(0.05)
    _, _, a_brake = seg.sample(6.0)
    assert np.allclose(a_brake, -a_ramp)


def test_short_segment_is_triangular():
    seg = TrapezoidalSegment([0, 0, 0], [0.01, 0, 0], cruise_speed=1.0, accel=0.1)
    assert seg.peak_speed == pytest.approx(math.sqrt(0.1 * 0.01))
    assert seg.duration_s == pytest.approx(2 * math.sqrt(0.01 / 0.1))
    _, v, _ = seg.sample(seg.duration_s / 2)
    assert v[0] == pytest.approx(seg.peak_speed)


@settings(max_examples=40, deadline=None)
@given(points, points, st.floats(0.01, 1.0), st.floats(0.01, 2.0))
def test_profile_is_continuous_and_consistent(start, goal, speed, accel):
    seg = TrapezoidalSegment(start, goal, speed, accel)
    assert np.allclose(seg.sample(0.0)[0], start)
    assert np.allclose(seg.sample(seg.duration_s)[0], goal)
    assert np.allclose(seg.sample(seg.duration_s + 5.0)[0], goal)
    assert np.allclose(seg.sample(-1.0)[0], start)
    ts = np.linspace(0.0, seg.duration_s, 2001)
    samples = [seg.sample(t) for t in ts]
    p = np.array([s[0] for s in samples])
    v = np.array([s[1] for s in samples])
    speeds = np.linalg.norm(v, axis=1)
    assert speeds.max() <= speed * (1 + 1e-9)
    assert max(np.linalg.norm(s[2]) for s in samples) <= accel * (1 + 1e-9)
    dt = ts[1] - ts[0] if seg.duration_s > 0 else 1.0
    # velocity is the derivative of position (midpoint rule is exact for piecewise quadratics)
    assert np.allclose(np.diff(p, axis=0) / dt, 0.5 * (v[1:] + v[:-1]), atol=1e-9 + accel * dt)


def test_zero_length_segment_stays_put():
    seg = TrapezoidalSegment([1, 2, 3], [1, 2, 3], 0.1, 0.1)
    assert seg.duration_s == 0.0
    p, v, a = seg.sample(0.5)
    assert np.allclose(p, [1, 2, 3]) and not v.any() and not a.any()


def test_press_task_follows_the_paper_phases():
    cfg = PressTaskConfig()
    plan = press_task_plan(cfg)
    path = plan.path
    assert path.names == ("approach", "press", "hold", "release", "retreat")
    t_hold = path.phase_start_s("hold")
    t_release = path.phase_start_s("release")
    assert t_release - t_hold == pytest.approx(2.0)
    goal, v, _ = path.sample(0.5 * (t_hold + t_release))
    assert np.allclose(goal, [0, 0, 0.005]) and not v.any()
    # the slow press starts at the stand-off and moves no faster than the press speed
    p_press, _, _ = path.sample(path.phase_start_s("press"))
    assert np.allclose(p_press, [0, 0, -0.01])
    t = np.linspace(path.phase_start_s("press"), t_hold, 200)
    assert max(np.linalg.norm(path.sample(ti)[1]) for ti in t) <= cfg.press_speed + 1e-12
    assert np.allclose(path.sample(path.duration_s + 1.0)[0], cfg.start_o)
    assert path.phase_at(path.duration_s + 1.0) == "retreat"
    assert path.phase_at(0.0) == "approach"


def test_plan_maps_through_the_estimated_object_pose():
    q_ot = quat_from_matrix(rotx(math.pi))  # tool z against the object's z
    plan = press_task_plan(PressTaskConfig(q_ot=tuple(q_ot)))
    R_wo = rotz(0.7) @ rotx(0.3)
    g_wo = make_pose(R_wo, np.array([0.5, -0.2, 0.1]))
    t = plan.path.phase_start_s("press") + 0.3
    p_o, v_o, a_o = plan.path.sample(t)
    world = plan.sample(t, g_wo)
    assert np.allclose(world.p, R_wo @ p_o + g_wo[:3, 3])
    assert np.allclose(world.v, R_wo @ v_o)
    assert np.allclose(world.a, R_wo @ a_o)
    assert np.allclose(world.R, R_wo @ rotx(math.pi), atol=1e-12)
    assert not world.omega.any() and not world.alpha.any()
    # a new estimate moves the plan with it (the cached orientation is refreshed)
    g_new = make_pose(rotz(-0.4), np.zeros(3))
    assert np.allclose(plan.sample(t, g_new).R, rotz(-0.4) @ rotx(math.pi), atol=1e-12)


def test_piecewise_path_with_hold():
    path = PiecewisePath(
        [Hold([0, 0, 1], 1.0), TrapezoidalSegment([0, 0, 1], [0, 0, 2], 1.0, 1.0)],
        names=["wait", "go"],
    )
    assert path.duration_s == pytest.approx(3.0)
    assert path.phase_at(0.5) == "wait" and path.phase_at(1.5) == "go"
    assert np.allclose(path.sample(2.0)[0], [0, 0, 1.5])


def test_frame_state_accessors():
    R = rotz(0.2)
    fs = FrameState(p=[1, 2, 3], q=quat_from_matrix(R), v=[1, 0, 0], omega=[0, 0, 2])
    assert np.allclose(fs.pose()[:3, :3], R) and np.allclose(fs.pose()[:3, 3], [1, 2, 3])
    assert np.allclose(fs.twist(), [1, 0, 0, 0, 0, 2])
    assert np.allclose(fs.twist_rate(), 0.0)
    assert np.allclose(quat_to_matrix(fs.q), R)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"cruise_speed": -0.1}, "cruise_speed"),
        ({"cruise_speed": float("nan")}, "cruise_speed"),
        ({"accel": 0.0}, "accel"),
        ({"goal": [0, 0]}, "goal"),
        ({"start": [0, float("inf"), 0]}, "start"),
    ],
)
def test_segment_validation_names_the_field(kwargs, field):
    args = {"start": [0, 0, 0], "goal": [0, 0, 1], "cruise_speed": 0.1, "accel": 0.1} | kwargs
    with pytest.raises(TrajectoryError, match=field):
        TrapezoidalSegment(**args)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"inward_o": (0.0, 0.0, 2.0)}, "inward_o"),
        ({"depth_m": -0.001}, "depth_m"),
        ({"hold_s": float("nan")}, "hold_s"),
        ({"press_speed": 0.0}, "press_speed"),
        ({"q_ot": (1.0, 1.0, 0.0, 0.0)}, "q_ot"),
    ],
)
def test_press_config_validation_names_the_field(kwargs, field):
    with pytest.raises(TrajectoryError, match=field):
        PressTaskConfig(**kwargs)


def test_bad_inputs_are_rejected():
    plan = press_task_plan(PressTaskConfig())
    with pytest.raises(TrajectoryError, match="g_wo"):
        plan.sample(0.0, np.eye(3))
    with pytest.raises(TrajectoryError, match="q"):
        FrameState(p=[0, 0, 0], q=[0.5, 0, 0, 0])
    with pytest.raises(TrajectoryError, match="duration_s"):
        Hold([0, 0, 0], -1.0)
    with pytest.raises(TrajectoryError, match="phases"):
        PiecewisePath([])
