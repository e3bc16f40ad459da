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


def test_a_backlog_older_than_the_link_delay_is_dropped_and_counted() -> None:
    """After a stall the link releases states seconds old; they must not count as fresh."""
    master, slave, clock = pair()  # paper-contact: no link delay, no jitter
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    assert slave.max_age_s == 0.25
    payloads = []
    for k in range(10):
        clock[0] = k * 0.002
        payloads.append(master.message(clock[0], own, Wrench(ZERO, ZERO)))
    clock[0] = 3.0  # delivered 3 s later
    for payload in payloads:
        assert slave.deliver(payload, clock[0]) is None
    assert slave.counters.stale_backlog == 10 and slave.counters.received == 0
    assert slave.peer is None  # nothing to align on
    fresh = master.message(clock[0], own, Wrench(ZERO, ZERO))
    assert slave.deliver(fresh, clock[0] + 0.01) is not None


def test_after_a_loss_the_master_holds_its_pose_instead_of_drifting() -> None:
    master, slave, clock = pair()
    dt = 1.0 / 500.0
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    for k in range(int(1.5 / dt)):  # engage on fresh slave states
        clock[0] = k * dt
        master.deliver(slave.message(clock[0], own, Wrench(ZERO, ZERO)), clock[0])
        master.control(own, dt)
    assert master.supervisor.mode == "engaged"
    clock[0] += 2.0  # no state for 2 s: hold, faded out
    for _ in range(int(1.0 / dt)):
        clock[0] += dt
        master.control(own, dt)
    assert master.supervisor.mode == "hold" and master.supervisor.alpha == 0.0
    pushed = RobotState(np.array([0.0, 0.0, 3.5]), ZERO, ZERO, ZERO)  # 0.5 m from the hold pose
    force = master.control(pushed, dt).force
    stiffness = load_scenario("paper-contact").safety.hold_stiffness[2]
    assert force[2] == stiffness * 0.5  # a spring back to where it held, not damping only


def test_start_up_ramp_leaves_the_slave_hold_spring_out() -> None:
    """Issue 17: in the first ramp the slave's wrench is α·coupling plus damping only (no pull
    back to its start pose); waiting at α = 0 the spring holds it."""
    from zenoh_teleop.common.bilateral.messages import StateMessage, encode

    scenario = load_scenario(
        "paper-coordination", ["control.K_p=0", "control.K_v=0", "control.K_r=0",
                               "control.K_omega=0"]
    )  # fmt: skip
    clock = [0.0]
    start = RobotState(np.array([0.0, 0.0, 3.0]), np.zeros(3), np.zeros(3), np.zeros(3))
    ep = CouplingEndpoint("slave", "s", scenario, 1.0, (1.0, 1.0, 1.0), 500.0, lambda: clock[0],
                          start)  # fmt: skip
    moved = RobotState(np.array([0.0, 0.0, 3.1]), np.zeros(3), np.zeros(3), np.zeros(3))
    waiting = ep.control(moved, 0.002)
    assert abs(waiting.force[2] - 20.0 * 0.1) < 1e-9  # the hold spring (default 20 N/m)
    msg = StateMessage(sid="s", role="master", seq=0, t=0.0, ts=0.0, p=np.array([0.0, 0.0, 2.0]),
                       zeta=np.zeros(3), vel=np.zeros(3), omega=np.zeros(3), f=np.zeros(3),
                       tau=np.zeros(3), mode="align", extra={}, inc=1)  # fmt: skip
    assert ep.deliver(encode(msg), 0.0) is not None
    ramp = ep.control(moved, 0.002)
    assert ep.supervisor.start_up_ramp
    assert np.allclose(ramp.force, 0.0)  # zero gains, at rest: no spring pull
