"""The link relay's memory does not grow with the messages it relays (issue 14, defect 6)."""

from __future__ import annotations

import threading
import tracemalloc
from collections.abc import Iterator

import pytest

from zenoh_teleop.common.transport.net import NetConfig, open_session
from zenoh_teleop.netem.policy import LinkDirectionSpec
from zenoh_teleop.netem.relay import LinkRelay


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = _Payload(data)


@pytest.fixture
def relay() -> Iterator[LinkRelay]:
    session = open_session(NetConfig())  # peer, no endpoints, no scouting: in-process only
    specs = {d: LinkDirectionSpec() for d in ("m2s", "s2m")}  # zero delay: delivered at once
    try:
        with LinkRelay(session, "memtest", specs, seed=1) as r:
            yield r
    finally:
        session.close()


def _relay_until(relay: LinkRelay, n: int) -> None:
    """Push ``n`` messages each way through the relay's callbacks; wait until all published,
    then one more each way (so the delivery thread's last batch is a small one)."""
    _push(relay, n)
    _push(relay, 1)


def _push(relay: LinkRelay, n: int) -> None:
    on_m, on_s = relay._callback("m2s"), relay._callback("s2m")
    sample = _Sample(b"x" * 200)
    start = len(relay._errors_s["m2s"])
    for _ in range(n):
        on_m(sample)
        on_s(sample)
    done = threading.Event()
    for _ in range(600):  # deadline: 60 s
        if min(len(relay._errors_s[d]) for d in ("m2s", "s2m")) >= start + n:
            done.set()
            break
        done.wait(0.1)
    assert done.is_set(), "the relay did not publish every message within 60 s"


def test_relay_memory_is_flat_over_a_long_run(relay: LinkRelay) -> None:
    _relay_until(relay, 5_000)  # warm up: reservoirs filling, allocator pools
    tracemalloc.start()
    base = tracemalloc.take_snapshot()
    _relay_until(relay, 60_000)  # 2 minutes of a 500 Hz node, each way
    grown = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(base, "filename"))
    tracemalloc.stop()
    stats = relay.stats()
    print(f"\n[relay memory] +{grown / 1e3:.1f} KB over 2 x 60,000 relayed messages")
    assert stats["m2s"]["counters"]["delivered"] >= 65_000
    # a list of 2 x 60,000 floats (the old _errors_s) is >= 3.8 MB; allow noise of 300 KB
    assert grown < 300_000, f"relay memory grew by {grown} bytes"
