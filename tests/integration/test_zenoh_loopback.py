"""Real Zenoh sessions on loopback (free ports, multicast scouting off) through
common.transport.net."""

from __future__ import annotations

import functools
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.transport.net import (
    LivelinessWatch,
    Mailbox,
    NetConfig,
    NetConfigError,
    NetError,
    declare_alive,
    declare_state_publisher,
    free_tcp_port,
    open_session,
    state_key,
    wait_matched,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

SID = "it1"


def listen_endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@pytest.fixture
def port() -> int:
    return free_tcp_port()


@pytest.fixture
def pair(port: int) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(listener, connector): two peers, one listening on a free port, the other connecting."""
    listener = open_session(NetConfig(listen=(listen_endpoint(port),)))
    connector = open_session(NetConfig(connect=(listen_endpoint(port),)))
    try:
        yield listener, connector
    finally:
        connector.close()
        listener.close()


def put_in_lockstep(publisher: zenoh.Publisher, mailbox: Mailbox, payloads: list[bytes]) -> None:
    """Put each payload once the previous one has arrived.

    A DROP publisher loses puts when its process stalls for more than ~1 ms with a full queue
    (measured here under load: 2 of a 100-put burst arrived), so tests do not burst.
    """
    for payload in payloads:
        arrived = functools.partial(lambda n: mailbox.received >= n, mailbox.received + 1)
        publisher.put(payload)
        assert wait_until(arrived, 10.0), f"{payload!r} never arrived"


def test_state_puts_reach_the_mailbox_in_order(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    listener, connector = pair
    key = state_key(SID, "master")
    with Mailbox(listener, key) as mailbox:
        publisher = declare_state_publisher(connector, key)
        assert publisher.priority == zenoh.Priority.REAL_TIME
        assert publisher.congestion_control == zenoh.CongestionControl.DROP
        assert wait_matched(publisher, timeout_s=10.0)
        sent = [f"msg-{i}".encode() for i in range(50)]
        before = time.monotonic()
        put_in_lockstep(publisher, mailbox, sent)
        after = time.monotonic()
        got = mailbox.drain()
        assert [payload for payload, _ in got] == sent
        times = [t for _, t in got]
        assert times == sorted(times)
        assert before <= times[0] and times[-1] <= after
        assert mailbox.dropped_overflow == 0
        assert mailbox.drain() == []
        publisher.undeclare()


def test_full_mailbox_keeps_the_newest_and_counts_drops(
    pair: tuple[zenoh.Session, zenoh.Session],
) -> None:
    listener, connector = pair
    key = state_key(SID, "slave")
    with Mailbox(listener, key, maxlen=4) as mailbox:
        publisher = declare_state_publisher(connector, key)
        assert wait_matched(publisher, timeout_s=10.0)
        put_in_lockstep(publisher, mailbox, [bytes([i]) for i in range(30)])
        assert [payload for payload, _ in mailbox.drain()] == [bytes([i]) for i in range(26, 30)]
        assert mailbox.dropped_overflow == 26
        assert mailbox.received == 30
        publisher.undeclare()


def test_wait_matched_times_out_without_a_subscriber(
    pair: tuple[zenoh.Session, zenoh.Session],
) -> None:
    _, connector = pair
    publisher = declare_state_publisher(connector, state_key(SID, "nobody"))
    start = time.monotonic()
    assert not wait_matched(publisher, timeout_s=0.2)
    assert time.monotonic() - start < 5.0
    publisher.undeclare()


def test_liveliness_token_appears_and_disappears(
    pair: tuple[zenoh.Session, zenoh.Session],
) -> None:
    listener, connector = pair
    with LivelinessWatch(listener, SID) as watch:
        assert watch.alive() == set()
        token = declare_alive(connector, SID, "slave")
        assert watch.wait_for({"slave"}, timeout_s=10.0)
        assert watch.alive() == {"slave"}
        token.undeclare()
        assert watch.wait_gone({"slave"}, timeout_s=10.0)
        assert watch.alive() == set()
        # Tokens are undeclared when garbage-collected: keep them referenced.
        tokens = [declare_alive(connector, SID, role) for role in ("slave", "link")]
        assert watch.wait_for(["slave", "link"], timeout_s=10.0)
        connector.close()  # the session's death takes its tokens with it
        assert watch.wait_gone({"slave", "link"}, timeout_s=10.0)
        del tokens


def test_liveliness_watch_sees_tokens_declared_before_it(
    pair: tuple[zenoh.Session, zenoh.Session],
) -> None:
    listener, connector = pair
    other_session_token = declare_alive(connector, SID, "master")
    assert wait_until(lambda: len(list(listener.info.peers_zid())) == 1, 10.0)
    with LivelinessWatch(listener, SID, history=True) as watch:
        assert watch.wait_for({"master"}, timeout_s=10.0)
    with LivelinessWatch(listener, "other-session") as watch:
        assert not watch.wait_for({"master"}, timeout_s=0.2)  # sid scopes the watch
    other_session_token.undeclare()


def test_router_forwards_between_two_clients(port: int) -> None:
    router = open_session(NetConfig(mode="router", listen=(listen_endpoint(port),)))
    clients = [
        open_session(NetConfig(mode="client", connect=(listen_endpoint(port),))) for _ in range(2)
    ]
    try:
        key = state_key(SID, "master")
        with Mailbox(clients[1], key) as mailbox:
            publisher = declare_state_publisher(clients[0], key)
            assert wait_matched(publisher, timeout_s=10.0)
            publisher.put(b"via-router")
            assert wait_until(lambda: mailbox.received == 1, 10.0)
            assert [p for p, _ in mailbox.drain()] == [b"via-router"]
            publisher.undeclare()
    finally:
        for session in (*clients, router):
            session.close()


def test_listen_on_a_port_in_use_is_a_clear_net_error(port: int) -> None:
    first = open_session(NetConfig(listen=(listen_endpoint(port),)))
    try:
        with pytest.raises(NetError) as info:
            open_session(NetConfig(listen=(listen_endpoint(port),)))
        assert str(info.value) == f"cannot listen on tcp/127.0.0.1:{port}: address in use"
        assert "Address already in use" in info.value.detail
    finally:
        first.close()


def test_bad_endpoints_are_rejected_clearly() -> None:
    with pytest.raises(NetConfigError, match=re.escape("listen: endpoint 'tcp/127.0.0.1' is not")):
        NetConfig(listen=("tcp/127.0.0.1",))
    with pytest.raises(NetError) as info:
        open_session(NetConfig(listen=("tcp/no-such-host.invalid:7447",)))
    assert str(info.value).startswith("bad endpoint in listen=['tcp/no-such-host.invalid:7447']")
    assert "\n" not in str(info.value)


def test_client_with_nothing_to_connect_to_fails_at_open(port: int) -> None:
    with pytest.raises(NetError, match=rf"^cannot connect to tcp/127.0.0.1:{port}: nothing"):
        open_session(NetConfig(mode="client", connect=(listen_endpoint(port),)))


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs SIGSTOP")
def test_frozen_peer_is_declared_dead_after_one_lease(port: int) -> None:
    lease_s = 2.0
    listener = open_session(NetConfig(listen=(listen_endpoint(port),), lease_s=lease_s))
    child_code = textwrap.dedent(
        f"""
        import sys
        from zenoh_teleop.common.transport.net import NetConfig, declare_alive, open_session
        session = open_session(NetConfig(connect=("{listen_endpoint(port)}",), lease_s={lease_s}))
        token = declare_alive(session, "{SID}", "slave")
        print("up", flush=True)
        sys.stdin.read()
        """
    )
    child = subprocess.Popen(
        [sys.executable, "-c", child_code],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"},
    )
    try:
        with LivelinessWatch(listener, SID) as watch:
            assert watch.wait_for({"slave"}, timeout_s=20.0)
            # A frozen process keeps its TCP socket open: only the lease can detect it.
            child.send_signal(signal.SIGSTOP)
            frozen_at = time.monotonic()
            assert watch.wait_gone({"slave"}, timeout_s=lease_s + 5.0)
            detected_after = time.monotonic() - frozen_at
            assert lease_s - 0.5 <= detected_after <= lease_s + 2.0
    finally:
        child.kill()
        child.wait(timeout=10)
        listener.close()


def test_mailbox_closes_promptly_while_samples_keep_arriving(
    pair: tuple[zenoh.Session, zenoh.Session],
) -> None:
    """Undeclaring a mailbox while states stream in neither hangs nor raises."""
    listener, connector = pair
    key = state_key(SID, "master")
    publisher = declare_state_publisher(connector, key)
    mailbox = Mailbox(listener, key)
    assert wait_matched(publisher, timeout_s=10.0)
    streaming = threading.Event()
    streaming.set()

    def stream() -> None:
        while streaming.is_set():
            publisher.put(bytes(432))
            time.sleep(0.0005)

    sender = threading.Thread(target=stream)
    sender.start()
    try:
        assert wait_until(lambda: mailbox.received >= 100, 10.0)
        started = time.monotonic()
        mailbox.close()
        assert time.monotonic() - started < 2.0
        assert len(mailbox.drain()) >= 1
    finally:
        streaming.clear()
        sender.join()
        publisher.undeclare()


def test_transport_bench_times_both_streams_in_the_same_stages() -> None:
    from zenoh_teleop.common.app.bench import bench_transport

    report = bench_transport(n=100)
    assert report["project_received"] >= 90 and report["bare_received"] >= 90
    assert report["bytes"] > 8
    for path in ("project", "bare"):
        stages = report["stages_us"][path]
        assert set(stages) == {"latency", "send", "zenoh", "receive"}
        for stage in ("send", "zenoh", "receive"):
            assert 0.0 < stages[stage]["median_us"] <= stages["latency"]["p99_us"]
    assert report["overhead_median_us"] == pytest.approx(
        report["project_median_us"] - report["bare_median_us"]
    )


def test_transport_bench_closes_its_sessions_when_a_stream_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from zenoh_teleop.common.app import bench
    from zenoh_teleop.common.transport import net

    opened: list[zenoh.Session] = []
    real_open = net.open_session

    def recording_open(*args: object, **kwargs: object) -> zenoh.Session:
        session = real_open(*args, **kwargs)  # type: ignore[arg-type]
        opened.append(session)
        return session

    def failing_streams(*args: object) -> None:
        raise RuntimeError("a stream failed")

    monkeypatch.setattr(net, "open_session", recording_open)
    monkeypatch.setattr(bench, "_bench_streams", failing_streams)
    with pytest.raises(RuntimeError, match="a stream failed"):
        bench.bench_transport(n=10)
    assert len(opened) == 2 and all(s.is_closed() for s in opened)
