"""common.transport.clock_sync over real Zenoh sessions on loopback: the estimate of a peer
whose clock is shifted, a peer that answers garbage, and the test-only offset setting."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import zenoh

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.transport.clock_sync import (
    CLOCK_OFFSET_ENV,
    ClockServer,
    ClockSync,
    clock_key,
    clock_offset_from_env,
)
from zenoh_teleop.common.transport.net import NetConfig, free_tcp_port, open_session

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = open_session(NetConfig(listen=(endpoint,)))
    b = open_session(NetConfig(connect=(endpoint,)))
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def test_the_estimate_finds_a_peer_clock_offset_within_its_uncertainty(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    a, b = sessions
    server = ClockServer(a, "s1", "slave", lambda: time.time() + 0.3)
    sync = ClockSync(b, "s1", "slave", time.time, rate_hz=20.0)
    try:
        wait_until(lambda: (e := sync.estimate()) is not None and e.samples >= 5, 20.0, "5")
        est = sync.estimate()
        assert est is not None
        assert abs(est.offset_s - 0.3) <= est.uncertainty_s + 1e-6
        assert est.uncertainty_s < 0.005  # loopback: well under the 1 ms the issue asks for
        assert server.answered >= 5 and sync.bad_replies == 0
    finally:
        sync.close()
        server.close()


def test_a_garbage_reply_is_counted_and_dropped(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    a, b = sessions
    queryable = a.declare_queryable(
        clock_key("s1", "master"), lambda q: q.reply(q.key_expr, b"not three floats")
    )
    sync = ClockSync(b, "s1", "master", time.time, rate_hz=20.0)
    try:
        wait_until(lambda: sync.bad_replies >= 3, 20.0, "three bad replies")
        assert sync.estimate() is None
        assert sync.report()["offset_ms"] is None
    finally:
        sync.close()
        queryable.undeclare()


def test_close_does_not_wait_for_a_query_in_flight(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    """A peer that stops answering (it is stopping too) must not hold our stop for the query's
    1 s timeout; closing the session then ends the query and the thread."""
    a, b = sessions
    unanswered: list[zenoh.Query] = []  # kept: a dropped query would end with no reply at once
    queryable = a.declare_queryable(clock_key("s1", "master"), unanswered.append)
    sync = ClockSync(b, "s1", "master", time.time, rate_hz=20.0)
    try:
        wait_until(lambda: bool(unanswered), 20.0, "a query in flight")
        started = time.monotonic()
        sync.close()
        closing_s = time.monotonic() - started
        assert closing_s < 0.5, closing_s  # the old join waited for the query (up to 1 s)
        b.close()
        wait_until(lambda: not sync._thread.is_alive(), 0.5, "the thread to end with the session")
    finally:
        queryable.undeclare()
        unanswered.clear()


@pytest.mark.parametrize(("text", "value"), [("", 0.0), ("0.25", 0.25), ("-1.5", -1.5)])
def test_the_test_offset_setting(text: str, value: float) -> None:
    assert clock_offset_from_env({CLOCK_OFFSET_ENV: text}) == value


@pytest.mark.parametrize("text", ["abc", "nan", "inf", "3601"])
def test_a_bad_test_offset_names_the_setting_and_the_range(text: str) -> None:
    with pytest.raises(ConfigError, match=rf"{CLOCK_OFFSET_ENV}=.*\[-3600, 3600\]"):
        clock_offset_from_env({CLOCK_OFFSET_ENV: text})
