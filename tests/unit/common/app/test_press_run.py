"""The press run's summary arithmetic (common/press_run.py) on a synthetic task result."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenoh_teleop.common.app.press_run import is_press, press_summary, target_force_n
from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.slave.arm_task import ArmTaskResult


def _result(force: np.ndarray, t: np.ndarray, phases: dict[str, float]) -> ArmTaskResult:
    n = len(t)
    z, z3 = np.zeros(n), np.zeros((n, 3))
    return ArmTaskResult(
        t=t, normal_force_n=force, contact_moment_nm=z3, tool_p=z3, planned_p=z3,
        compliant_p=z3, depth_m=z, planned_depth_m=z, plane_offset_error_m=z,
        plane_normal_error_rad=z, estimate_position_error_m=z, estimate_rotation_error_rad=z,
        min_human_distance_m=z, avoidance_active=z.astype(bool), in_contact=z.astype(bool),
        hybrid_weight=z, tau=np.zeros((n, 7)), step_us=z, world_us=z, ekf_us=z, phases=phases,
    )  # fmt: skip


def test_target_is_the_series_spring_law_and_the_other_reading_gives_the_same_force() -> None:
    s = load_scenario("arm-press", [])
    assert is_press(s) and not is_press(load_scenario("arm-contact", []))
    assert target_force_n(s) == pytest.approx(10200 * 46000 / (10200 + 46000) * 0.005)
    other = load_scenario("arm-press", ["arm.K_p=1020", "arm.press_depth_m=0.05"])
    assert target_force_n(other) == pytest.approx(1020 * 46000 / 47020 * 0.05)
    assert target_force_n(other) == pytest.approx(49.9, abs=0.1)


def test_steady_force_is_the_mean_before_the_release_and_the_error_is_signed() -> None:
    s = load_scenario("arm-press", [])
    t = np.arange(0.0, 8.0, 0.001)
    force = np.where(t < 6.0, 50.0, 0.0)  # hold until the release at 6 s
    summary = press_summary(s, _result(force, t, {"hold": 4.0, "release": 6.0}), 1.0)
    arm = summary["arm"]
    assert arm["press_force_n"] == pytest.approx(50.0)
    assert arm["press_force_error_n"] == pytest.approx(50.0 - target_force_n(s))
    assert arm["steady_window_s"] == pytest.approx([4.5, 6.0])
    assert summary["stable"]
    over = press_summary(s, _result(force * 3.0, t, {"release": 6.0}), 1.0)
    assert not over["stable"]  # beyond the F/T sensor's 130 N
    cut = press_summary(s, _result(force, t[:5000], {"release": 6.0}), 1.0)
    assert math.isnan(cut["arm"]["press_force_n"])
