"""One forged packet does not lock the slave out (issue 14, defect 5).

In an unsecured session this test's own Zenoh session publishes, on the key the slave listens
to, one copy of a genuine master state (right session, role and live incarnation) with
``seq = 2**63 - 1``, and one stamped an hour in the future. Before the fix the first was
accepted and every genuine state after it was ``stale_seq``: the slave held for the rest of
the run. Now each is counted (``seq_jump``, ``future_timestamp``) and the slave stays engaged.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import msgpack
import pytest

from zenoh_teleop.common.transport.net import NetConfig, net_state_key, open_session, wait_matched

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import RigFactory

SCENARIO_ARGS = ("paper-experiment", "--set", "camera.mode=analytic", "--duration", "120")


def first_genuine_state(session: object, key: str, timeout_s: float) -> dict[str, object]:
    got: list[bytes] = []
    ready = threading.Event()

    def on_sample(sample: object) -> None:
        if not ready.is_set():
            got.append(sample.payload.to_bytes())  # type: ignore[attr-defined]
            ready.set()

    sub = session.declare_subscriber(key, on_sample)  # type: ignore[attr-defined]
    try:
        assert ready.wait(timeout_s), "no genuine master state seen"
    finally:
        sub.undeclare()
    state: dict[str, object] = msgpack.unpackb(got[0])
    return state


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_one_forged_max_seq_packet_does_not_lock_the_slave_out(node_rig: RigFactory) -> None:
    rig = node_rig(SCENARIO_ARGS)
    rig.start_all()
    rig.wait_engaged(1.0, 60.0)
    key = net_state_key(rig.sid, "master")
    session = open_session(NetConfig(connect=(rig.endpoint("slave"),)))
    try:
        genuine = first_genuine_state(session, key, 10.0)
        publisher = session.declare_publisher(key)
        assert wait_matched(publisher, 10.0), "the slave's subscriber was not matched"
        forged_at = time.time()
        publisher.put(msgpack.packb({**genuine, "seq": 2**63 - 1, "t": forged_at}))
        publisher.put(msgpack.packb({**genuine, "seq": genuine["seq"], "t": forged_at + 3600}))
        publisher.undeclare()
    finally:
        session.close()
    # engaged for 3 s after the forgery: the genuine stream was accepted throughout
    rig.wait_engaged(3.0, 30.0, after=forged_at)
    codes = rig.stop_all()
    assert codes == {"master": 0, "slave": 0, "link": 0}, codes
    report = rig.report("slave")
    assert report["rejections"] == {"seq_jump": 1, "future_timestamp": 1}, report["rejections"]
    assert report["final_mode"] == "engaged", report
