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


def test_each_field_of_the_message_comes_from_its_source() -> None:
    """``message`` builds the StateMessage positionally: every field, decoded by the peer, is
    the one it was given (distinct values, so a swapped pair of fields fails)."""
    master, slave, clock = pair()
    clock[0] = 0.5
    own = RobotState((0.1, 0.2, 3.0), (0.01, 0.02, 0.03), (0.4, 0.5, 0.6), (0.04, 0.05, 0.06))
    external = Wrench((1.0, 2.0, 3.0), (0.7, 0.8, 0.9))
    master.incarnation = 1234
    msg = slave.deliver(master.message(0.25, own, external), 0.5)
    assert msg is not None
    assert (msg.sid, msg.role, msg.seq, msg.t, msg.ts) == (master.sid, "master", 0, 0.5, 0.25)
    assert (msg.p, msg.zeta, msg.vel, msg.omega) == tuple(own)
    assert (msg.f, msg.tau, msg.mode, msg.inc) == (*external, master.supervisor.mode, 1234)
    assert dict(msg.extra) == master.controller.outgoing()  # the law's fields (no peer yet)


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


def engage_then_lose(
    slave: CouplingEndpoint,
    master: CouplingEndpoint,
    clock: list[float],
    own: RobotState,
    faded: bool = True,
) -> float:
    """Engage the slave on a master at rest at ``own``, then cut the link until it holds (and,
    if ``faded``, until the coupling has faded out); returns the time of the last tick."""
    dt = 1.0 / 500.0
    k = 0
    while slave.supervisor.mode != "engaged":
        clock[0] = k * dt
        slave.deliver(master.message(clock[0], own, Wrench(ZERO, ZERO)), clock[0])
        slave.control(own, dt)
        k += 1
    while slave.supervisor.mode != "hold" or (faded and slave.supervisor.alpha > 0.0):
        clock[0] = k * dt
        slave.control(own, dt)
        k += 1
    return clock[0]


def test_reengaging_after_a_loss_rebases_on_the_peer_and_closes_the_gap_slowly() -> None:
    """The master moved 1.6 m while the link was down: the slave must not jump at it."""
    master, slave, clock = pair()
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    t = engage_then_lose(slave, master, clock, own)
    moved = RobotState(np.array([0.0, 0.0, 1.4]), ZERO, ZERO, ZERO)  # the master, 1.6 m on
    dt = 1.0 / 500.0
    k_p = 30.0  # paper-contact's position gain (N/m): the raw gap would command 48 N
    forces, modes = [], []
    for _ in range(int(9.0 / dt)):
        t += dt
        clock[0] = t
        slave.deliver(master.message(t, moved, Wrench(ZERO, ZERO)), t)
        forces.append(float(np.linalg.norm(slave.control(own, dt).force)))
        modes.append(slave.supervisor.mode)
    speed = 0.25  # [safety] rebase_speed_mps's default (m/s)
    rebase = slave.rebase
    assert modes[0] == "hold" and modes[-1] == "engaged"  # the dwell, then align
    assert rebase is None  # closed by the end
    # the coupling error starts at zero and grows at no more than the re-base speed
    first_align = modes.index("align")
    assert forces[first_align] < 0.05 * k_p * 1.6
    for i, f in enumerate(forces[first_align:]):
        assert f <= k_p * speed * (i + 1) * dt + 2.0, (i, f)  # + the damping's share
    assert max(forces) > 0.5 * k_p * 1.6  # it does close the gap in the end


def test_a_hold_shorter_than_the_fade_resumes_its_ramp_without_a_force_jump() -> None:
    """Fresh state back while α > 0: no re-base (it would drop α·K·gap in one tick)."""
    master, slave, clock = pair()
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    t = engage_then_lose(slave, master, clock, own, faded=False)
    moved = RobotState(np.array([0.0, 0.0, 2.9]), ZERO, ZERO, ZERO)  # 0.1 m on
    dt = 1.0 / 500.0
    forces, modes = [], []
    for _ in range(int(2.0 / dt)):
        t += dt
        clock[0] = t
        slave.deliver(master.message(t, moved, Wrench(ZERO, ZERO)), t)
        forces.append(float(np.linalg.norm(slave.control(own, dt).force)))
        modes.append(slave.supervisor.mode)
    first_align = modes.index("align")
    assert slave.rebase is None
    assert 0.0 < slave.supervisor.alpha <= 1.0
    steps = np.abs(np.diff(forces))
    assert steps.max() < 0.05, (first_align, steps.max())  # continuous: no drop, no jump


def test_reengaging_waits_for_the_dwell_so_a_flickering_link_does_not_flap() -> None:
    master, slave, clock = pair()
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    t = engage_then_lose(slave, master, clock, own)
    dwell = slave.supervisor.reengage_dwell_s
    assert dwell == 0.2
    dt = 1.0 / 500.0
    for _ in range(round(0.9 * dwell / dt)):  # fresh, but shorter than the dwell
        t += dt
        clock[0] = t
        slave.deliver(master.message(t, own, Wrench(ZERO, ZERO)), t)
        slave.control(own, dt)
    assert slave.supervisor.mode == "hold"
    for _ in range(round(0.2 * dwell / dt)):
        t += dt
        clock[0] = t
        slave.deliver(master.message(t, own, Wrench(ZERO, ZERO)), t)
        slave.control(own, dt)
    assert slave.supervisor.mode == "align"


def test_each_side_tells_the_peer_the_delay_it_measures() -> None:
    master, slave, _ = pair()
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    assert master.peer_measured_delay_s() is None
    slave.deliver(master.message(0.0, own, Wrench(ZERO, ZERO)), 0.125)  # 125 ms on the way
    assert slave.incoming_delay_s() == 0.125
    master.deliver(slave.message(0.2, own, Wrench(ZERO, ZERO)), 0.2)
    assert master.peer_measured_delay_s() == 0.125


def test_a_peer_clock_far_ahead_is_accepted_once_its_offset_is_known() -> None:
    """A peer host whose clock runs 6 s ahead: its states look 6 s in the future until the
    clock exchange sets the offset; then the future and age checks use the peer's clock."""
    master, slave, clock = pair()
    own = RobotState(np.array([0.0, 0.0, 3.0]), ZERO, ZERO, ZERO)
    clock[0] = 106.0  # the master's wall clock
    payload = master.message(0.0, own, Wrench(ZERO, ZERO))
    assert slave.deliver(payload, 100.01) is None
    assert slave.decoder.rejections == {"future_timestamp": 1}
    slave.peer_clock_offset_s = 6.0
    clock[0] = 106.02
    assert slave.deliver(master.message(0.002, own, Wrench(ZERO, ZERO)), 100.03) is not None
    assert abs(slave.incoming_delay_s() - 0.01) < 1e-9
