"""CouplingEndpoint: the coupling side every node kind shares."""

from __future__ import annotations

import numpy as np

from zenoh_teleop.common.bilateral.control import RobotState
from zenoh_teleop.common.bilateral.endpoint import CouplingEndpoint
from zenoh_teleop.common.bilateral.messages import StateDecoder
from zenoh_teleop.common.bilateral.models import Wrench
from zenoh_teleop.common.config import load_scenario

ZERO = np.zeros(3)


def pair() -> tuple[CouplingEndpoint, CouplingEndpoint, list[float]]:
    scenario = load_scenario("paper-contact", ["camera.mode=analytic"])
    clock = [0.0]
    state = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    master, slave = (
        CouplingEndpoint(role, "s1", scenario, 1.0, (1.0, 1.0, 1.0), 500.0, lambda: clock[0], state)
        for role in ("master", "slave")
    )
    return master, slave, clock


def test_messages_carry_the_incarnation_and_reach_the_peer() -> None:
    master, slave, _ = pair()
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    master.incarnation = 77
    payload = master.message(0.0, own, Wrench(ZERO, ZERO))
    msg = slave.deliver(payload, 0.0)
    assert msg is not None and msg.inc == 77
    assert slave.peer is msg and slave.counters.received == 1 and master.counters.sent == 1


def test_forgetting_the_peer_makes_its_state_stale_at_once() -> None:
    master, slave, clock = pair()
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    dt = 1.0 / 500.0
    # engage on fresh peer states (the ramp from align takes ramp_s)
    for k in range(int(1.5 / dt)):
        clock[0] = k * dt
        slave.deliver(master.message(clock[0], own, Wrench(ZERO, ZERO)), clock[0])
        slave.control(own, dt)
    assert slave.supervisor.mode == "engaged"
    slave.forget_peer()  # a new incarnation of the master appeared: its predecessor is gone
    assert slave.peer is None and slave.peer_state() is None
    slave.control(own, dt)
    assert slave.supervisor.mode == "hold"  # not fresh any more, without waiting the timeout


def test_decoder_is_for_the_peer_role() -> None:
    master, slave, _ = pair()
    assert isinstance(slave.decoder, StateDecoder)
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    assert master.deliver(master.message(0.0, own, Wrench(ZERO, ZERO)), 0.0) is None
    assert master.decoder.rejections == {"wrong_role": 1}
