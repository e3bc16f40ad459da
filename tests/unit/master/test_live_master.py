"""The live master node: input through its side input, feedback equal to the applied coupling."""

from __future__ import annotations

import numpy as np

from zenoh_teleop.common.bilateral.operator_wire import (
    OperatorInputMessage,
    decode_feedback,
    encode_input,
)
from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.master.live_master import OPERATOR_FEEDBACK, OPERATOR_INPUT, LiveMasterNode
from zenoh_teleop.master.node import build_master


class Clock:
    def __init__(self) -> None:
        self.t = 5000.0

    def __call__(self) -> float:
        return self.t


def test_live_master_applies_held_input_and_feeds_back_its_coupling() -> None:
    scenario = load_scenario(
        "paper-experiment",
        ["camera.mode=analytic", "operator.profile=live", "operator.max_force_n=6"],
    )
    clock = Clock()
    rows: list[dict[str, object]] = []
    node = build_master(scenario, "s1", clock, rows.append)
    try:
        assert isinstance(node, LiveMasterNode)
        deliver = node.side_inputs()[OPERATOR_INPUT]
        produce = node.side_outputs()[OPERATOR_FEEDBACK]
        # one sample of 10 N along +z, clamped to 6 N, held while ticks pass
        msg = OperatorInputMessage("s1", "test", 1, 0, clock.t, (0.0, 0.0, 10.0), (0, 0, 0))
        node.tick()
        clock.t += node.dt_s
        deliver(encode_input(msg), clock.t)
        feedbacks = []
        for _ in range(100):  # 0.2 s: within input_timeout_s, after the 0.1 s ramp-in
            node.tick()
            payload = produce()
            assert payload is not None
            fb = decode_feedback(payload, "s1")
            assert fb is not None
            feedbacks.append(fb)
            np.testing.assert_array_equal(fb.f, node.endpoint.last_control.force)
            np.testing.assert_array_equal(fb.f_op, node.last_external.force)
            clock.t += node.dt_s
        assert feedbacks[-1].f_op == (0.0, 0.0, 6.0) and feedbacks[-1].op == "live"
        assert [fb.seq for fb in feedbacks] == list(range(100))
        # feedback and telemetry rows of the same tick carry the same coupling force
        by_t = {round(float(r["t"]), 9): r for r in rows}  # type: ignore[arg-type]
        matched = [(fb, by_t[round(fb.ts, 9)]) for fb in feedbacks if round(fb.ts, 9) in by_t]
        assert len(matched) >= 15
        for fb, row in matched:
            np.testing.assert_allclose(fb.f, row["f_ctrl"], rtol=0, atol=1e-9)
            np.testing.assert_allclose(fb.f_op, row["f_ext"], rtol=0, atol=1e-9)
        # deadman: no fresh sample for input_timeout_s -> zero
        clock.t += scenario.operator.input_timeout_s
        node.tick()
        assert not node.last_external.force.any()
        assert node.live.state == "deadman"
        report = node.report_extra()["operator"]
        assert report["accepted"] == 1 and report["feedback_sent"] == 100  # type: ignore[index]
    finally:
        node.close()
