"""The arm slave node outside any runtime (PyBullet DIRECT, a few ticks)."""

from __future__ import annotations

import numpy as np

from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.slave.arm_node import build_arm_slave


def test_the_first_frames_do_not_move_the_estimate_off_the_prior() -> None:
    # Before its first physics step PyBullet reports no F/T wrench, which the tool-weight
    # compensation reads as a 2.9 N "contact"; the node steps once first, so the first EKF
    # update sees vision only (it moved the estimate by ~7 cm without that step).
    clock = [0.0]
    node = build_arm_slave(load_scenario("arm-contact"), "s1", lambda: clock[0])
    try:
        prior = node.world.surface_pose()[:3, 3].copy()
        assert node.t_s == 0.0
        for k in range(60):  # two camera frames at 26 Hz
            clock[0] = k * 1e-3
            node.tick()
        cmd = node.last_command
        assert cmd is not None
        assert np.linalg.norm(cmd.g_wo[:3, 3] - prior) < 0.01
        assert node.counters.frames == 2 and node.counters.ticks == 60
    finally:
        node.close()


def test_the_view_stream_carries_the_arm_frames_at_its_rate() -> None:
    from types import SimpleNamespace

    from zenoh_teleop.common.arm.arm_view_message import decode_arm_view

    clock = [0.0]
    stream = SimpleNamespace(stream_hz=10.0)
    node = build_arm_slave(load_scenario("arm-contact"), "s1", lambda: clock[0], None, stream)
    try:
        produce = node.side_outputs()["slave/arm"]
        payloads = []
        for k in range(300):  # 0.3 s at 1 kHz: 3 slots of 10 Hz
            clock[0] = k * 1e-3
            node.tick()
            payload = produce()
            if payload is not None:
                payloads.append((payload, node.world.tool_pose().copy()))
        assert len(payloads) == 3
        payload, tool_then = payloads[-1]
        msg = decode_arm_view(payload)
        assert msg is not None
        np.testing.assert_allclose(msg.g_w_tool, tool_then, atol=1e-12)
        np.testing.assert_allclose(msg.g_w_surface_true, node.world.surface_pose())
        assert msg.links_p_w.shape == (8, 3)
    finally:
        node.close()
