"""Tests of netem.tcp_proxy on loopback without Zenoh: routes, spec rules, delays, order, blackhole.

An echo server behind the proxy records when each chunk arrives (monotonic s). Every wait is a
socket read with a deadline; the only fixed waits are the short windows in which nothing may
arrive (a blackhole cannot be observed any other way).
"""

from __future__ import annotations

import contextlib
import json
import socket
import statistics
import struct
import threading
import time
from collections.abc import Iterator

import pytest

from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.netem.policy import LinkDirectionSpec, LinkSpecError
from zenoh_teleop.netem.tcp_proxy import (
    ControlError,
    ControlServer,
    ProxyError,
    ProxyRoute,
    RouteError,
    StreamSpecError,
    TcpLinkProxy,
    control_reply,
    parse_route,
    send_control,
    stream_spec,
)

QUIET_S = 0.3  # how long "nothing arrives" is watched for during a blackhole


class EchoServer:
    """TCP echo server on 127.0.0.1 (any free port), one thread per connection.

    ``arrivals`` holds ``(monotonic s, bytes)`` per received chunk; on EOF it closes the
    connection (so the client sees EOF after its own data comes back).
    """

    def __init__(self) -> None:
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._listener.getsockname()[1]
        self.arrivals: list[tuple[float, bytes]] = []
        self.accepted = 0
        self.eofs = 0
        self._lock = threading.Lock()
        self._conns: list[socket.socket] = []
        self._threads = [threading.Thread(target=self._accept_loop, daemon=True)]
        self._threads[0].start()

    def _accept_loop(self) -> None:
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:  # listener shut down
                return
            with self._lock:
                self.accepted += 1
                self._conns.append(conn)
            thread = threading.Thread(target=self._echo, args=(conn,), daemon=True)
            self._threads.append(thread)
            thread.start()

    def _echo(self, conn: socket.socket) -> None:
        with conn:
            while True:
                try:
                    data = conn.recv(65536)
                except OSError:
                    return
                now = time.monotonic()
                if not data:
                    with self._lock:
                        self.eofs += 1
                    return
                with self._lock:
                    self.arrivals.append((now, data))
                try:
                    conn.sendall(data)
                except OSError:
                    return

    def close(self) -> None:
        self._listener.shutdown(socket.SHUT_RDWR)  # wakes the blocked accept() on Linux
        self._listener.close()
        with self._lock:
            conns = list(self._conns)
        for conn in conns:
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)
        for thread in self._threads:
            thread.join(5.0)


def recv_exactly(sock: socket.socket, n: int, timeout_s: float) -> bytes:
    """Read exactly ``n`` bytes or fail the test after ``timeout_s`` (s)."""
    deadline = time.monotonic() + timeout_s
    buf = b""
    while len(buf) < n:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            pytest.fail(f"got {len(buf)} of {n} bytes in {timeout_s} s")
        sock.settimeout(remaining)
        try:
            data = sock.recv(n - len(buf))
        except TimeoutError:
            continue
        if not data:
            pytest.fail(f"EOF after {len(buf)} of {n} bytes")
        buf += data
    return buf


def nothing_arrives(sock: socket.socket, window_s: float) -> bool:
    """True if no byte (and no EOF) arrives on ``sock`` within ``window_s`` (s)."""
    sock.settimeout(window_s)
    try:
        sock.recv(1, socket.MSG_PEEK)
    except TimeoutError:
        return True
    return False


def read_eof(sock: socket.socket, timeout_s: float) -> bool:
    """True if the peer closes (EOF or reset) within ``timeout_s`` (s) with no data first."""
    sock.settimeout(timeout_s)
    try:
        return sock.recv(1) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


@pytest.fixture
def echo() -> Iterator[EchoServer]:
    server = EchoServer()
    try:
        yield server
    finally:
        server.close()


def delay(delay_s: float, **kw: object) -> LinkDirectionSpec:
    return LinkDirectionSpec(delay_s=delay_s, **kw)  # type: ignore[arg-type]


def proxy_to(port: int, forward: LinkDirectionSpec, backward: LinkDirectionSpec) -> TcpLinkProxy:
    return TcpLinkProxy(ProxyRoute("127.0.0.1", 0, "127.0.0.1", port), forward, backward, seed=3)


def connect(proxy: TcpLinkProxy) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", proxy.bound_port), timeout=5.0)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


# --- routes -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("127.0.0.1:7448=127.0.0.1:7447", ProxyRoute("127.0.0.1", 7448, "127.0.0.1", 7447)),
        ("127.0.0.1:0=localhost:7447", ProxyRoute("127.0.0.1", 0, "localhost", 7447)),
        ("[::1]:7448=[::1]:7447", ProxyRoute("::1", 7448, "::1", 7447)),
        (" 0.0.0.0:1= slave-host:65535", ProxyRoute("0.0.0.0", 1, "slave-host", 65535)),
    ],
)
def test_parse_route_accepts(text: str, expected: ProxyRoute) -> None:
    route = parse_route(text)
    assert route == expected
    assert parse_route(str(route)) == route


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "exactly one '='"),
        ("127.0.0.1:7448", "exactly one '='"),
        ("a:1=b:2=c:3", "exactly one '='"),
        ("127.0.0.1=127.0.0.1:7447", "listen address '127.0.0.1' is not HOST:PORT"),
        ("127.0.0.1:7448=127.0.0.1", "target address '127.0.0.1' is not HOST:PORT"),
        (":7448=127.0.0.1:7447", "listen address ':7448' is not HOST:PORT"),
        ("127.0.0.1:x=127.0.0.1:7447", "is not HOST:PORT"),
        ("::1:7448=127.0.0.1:7447", "IPv6 as [::1]:PORT"),
        ("127.0.0.1:70000=127.0.0.1:7447", "listen address port 70000 out of range [0, 65535]"),
        ("127.0.0.1:7448=127.0.0.1:0", "target address port 0 out of range [1, 65535]"),
    ],
)
def test_parse_route_rejects_with_a_clear_message(text: str, message: str) -> None:
    with pytest.raises(RouteError, match="route") as info:
        parse_route(text)
    assert message in str(info.value)
    assert repr(text) in str(info.value)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"listen_port": -1}, "listen_port=-1 out of range [0, 65535]"),
        ({"target_port": 0}, "target_port=0 out of range [1, 65535]"),
        ({"target_port": True}, "target_port=True"),
        ({"listen_host": ""}, "listen_host=''"),
    ],
)
def test_proxy_route_validates_fields(kwargs: dict[str, object], message: str) -> None:
    fields: dict[str, object] = {
        "listen_host": "127.0.0.1",
        "listen_port": 0,
        "target_host": "127.0.0.1",
        "target_port": 7447,
    }
    with pytest.raises(RouteError) as info:
        ProxyRoute(**{**fields, **kwargs})  # type: ignore[arg-type]
    assert message in str(info.value)


# --- byte-stream spec rules -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"loss": 0.1}, "loss=0.1 (allowed: 0)"),
        ({"duplicate": 0.01}, "duplicate=0.01 (allowed: 0)"),
        ({"reorder": 0.2, "delay_s": 0.1}, "reorder=0.2 (allowed: 0)"),
        ({"loss_model": "gilbert_elliott", "ge_p": 0.1}, "loss_model='gilbert_elliott'"),
        ({"rate_bps": 1e6, "queue_limit": 10}, "queue_limit=10"),
    ],
)
def test_stream_spec_rejects_loss_duplication_and_reordering(
    kwargs: dict[str, object], message: str
) -> None:
    spec = LinkDirectionSpec(**kwargs)  # type: ignore[arg-type]
    with pytest.raises(StreamSpecError) as info:
        stream_spec(spec, "forward")
    text = str(info.value)
    assert text.startswith("forward: ")
    assert message in text
    assert "byte stream" in text
    assert isinstance(info.value, LinkSpecError)  # and so a ValueError


def test_stream_spec_names_every_problem() -> None:
    with pytest.raises(StreamSpecError) as info:
        stream_spec(LinkDirectionSpec(loss=0.1, duplicate=0.2), "backward")
    assert "loss=0.1" in str(info.value) and "duplicate=0.2" in str(info.value)


def test_stream_spec_keeps_delay_jitter_rate_and_forces_order() -> None:
    spec = LinkDirectionSpec(
        delay_s=0.54, jitter_s=0.05, jitter_distribution="pareto", rate_bps=1e6, reorder_gap=3
    )
    applied = stream_spec(spec)
    assert applied.preserve_order
    assert (applied.delay_s, applied.jitter_s, applied.rate_bps) == (0.54, 0.05, 1e6)
    assert applied.jitter_distribution == "pareto"


def test_proxy_rejects_a_lossy_spec_before_it_starts() -> None:
    route = ProxyRoute("127.0.0.1", 0, "127.0.0.1", 7447)
    with pytest.raises(StreamSpecError, match=r"^backward: loss=0\.5"):
        TcpLinkProxy(route, LinkDirectionSpec(), LinkDirectionSpec(loss=0.5), seed=1)
    with pytest.raises(ValueError, match="seed"):
        TcpLinkProxy(route, LinkDirectionSpec(), LinkDirectionSpec(), seed=True)
    proxy = TcpLinkProxy(route, LinkDirectionSpec(jitter_s=0.01), LinkDirectionSpec(), seed=1)
    assert proxy.specs["forward"].preserve_order and proxy.specs["backward"].preserve_order


# --- lifecycle --------------------------------------------------------------------------------


def test_bound_port_needs_start_and_stop_is_idempotent(echo: EchoServer) -> None:
    proxy = proxy_to(echo.port, delay(0.0), delay(0.0))
    with pytest.raises(ProxyError, match="not started"):
        _ = proxy.bound_port
    proxy.stop()  # before start: nothing to do
    proxy = proxy_to(echo.port, delay(0.0), delay(0.0))
    with proxy:
        assert proxy.bound_port > 0
        client = connect(proxy)
        client.sendall(b"x")
        assert recv_exactly(client, 1, 2.0) == b"x"
    with client:
        assert read_eof(client, 2.0), "stop() must close open connections"
    proxy.stop()
    proxy.blackhole(True)  # after stop: harmless


def test_listening_on_a_taken_port_is_a_clear_error(echo: EchoServer) -> None:
    taken = ProxyRoute("127.0.0.1", echo.port, "127.0.0.1", echo.port)
    proxy = TcpLinkProxy(taken, LinkDirectionSpec(), LinkDirectionSpec(), seed=1)
    with pytest.raises(ProxyError, match=rf"cannot listen on 127\.0\.0\.1:{echo.port}"):
        proxy.start()
    proxy.stop()


def test_unreachable_target_closes_the_client() -> None:
    with socket.create_server(("127.0.0.1", 0)) as placeholder:
        closed_port = placeholder.getsockname()[1]
    with proxy_to(closed_port, delay(0.0), delay(0.0)) as proxy, connect(proxy) as client:
        assert read_eof(client, 5.0)
        assert wait_until(lambda: proxy.stats()["connections_open"] == 0, 5.0)


# --- delay and order --------------------------------------------------------------------------


def test_round_trip_takes_forward_plus_backward_delay(echo: EchoServer) -> None:
    """100 ms forward, 200 ms backward: the echo arrives after ~100 ms, returns after ~300 ms."""
    rtts, one_way = [], []
    with proxy_to(echo.port, delay(0.1), delay(0.2)) as proxy, connect(proxy) as client:
        for i in range(7):
            message = b"ping %d" % i
            sent = time.monotonic()
            client.sendall(message)
            assert recv_exactly(client, len(message), 2.0) == message
            rtts.append(time.monotonic() - sent)
            one_way.append(echo.arrivals[-1][0] - sent)
        stats = proxy.stats()
    # Medians: a loaded CI machine may stall one read by more than the tolerance.
    assert statistics.median(rtts) == pytest.approx(0.3, abs=0.02)
    assert statistics.median(one_way) == pytest.approx(0.1, abs=0.02)
    assert min(rtts) >= 0.3 - 0.002, "a chunk must never arrive before its delay"
    assert stats["forward"]["chunks_out"] == 7 and stats["backward"]["bytes_out"] == 7 * 6
    assert stats["connections_accepted"] == 1


def test_byte_order_is_kept_under_jitter(echo: EchoServer) -> None:
    """10 000 numbered chunks through 5 ms +- 20 ms jitter both ways come back whole, in order."""
    n = 10_000
    jitter = {"jitter_s": 0.02, "jitter_distribution": "uniform"}
    received = bytearray()
    with (
        proxy_to(echo.port, delay(0.005, **jitter), delay(0.005, **jitter)) as proxy,
        connect(proxy) as client,
    ):

        def reader() -> None:
            client.settimeout(20.0)
            while len(received) < 4 * n:
                data = client.recv(65536)
                if not data:
                    return
                received.extend(data)

        thread = threading.Thread(target=reader)
        thread.start()
        for start in range(0, n, 10):
            before = proxy.stats()["forward"]["chunks_in"]
            for i in range(start, start + 10):
                client.sendall(struct.pack("!I", i))
            # Let the proxy read each group on its own, so thousands of chunks get jitter.
            assert wait_until(lambda b=before: proxy.stats()["forward"]["chunks_in"] > b, 5.0)
        thread.join(30.0)
        stats = proxy.stats()
    assert len(received) == 4 * n
    numbers = struct.unpack(f"!{n}I", bytes(received))
    assert list(numbers) == list(range(n))
    assert stats["forward"]["chunks_in"] >= n // 10
    assert stats["forward"]["bytes_out"] == stats["backward"]["bytes_out"] == 4 * n


# --- blackhole --------------------------------------------------------------------------------


def test_blackhole_holds_data_and_fin_until_heal(echo: EchoServer) -> None:
    with proxy_to(echo.port, delay(0.02), delay(0.03)) as proxy, connect(proxy) as client:
        client.sendall(b"a")
        assert recv_exactly(client, 1, 2.0) == b"a"
        proxy.blackhole(True)
        assert proxy.blackholed and proxy.stats()["blackholed"]
        client.sendall(b"b")
        client.shutdown(socket.SHUT_WR)
        assert nothing_arrives(client, QUIET_S)
        assert len(echo.arrivals) == 1 and echo.eofs == 0, "nothing may reach the target"

        proxy.blackhole(False)
        healed = time.monotonic()
        assert recv_exactly(client, 1, 2.0) == b"b"
        # Held bytes are routed again at heal: at least one forward and one backward delay.
        assert time.monotonic() - healed >= 0.05 - 0.002
        assert read_eof(client, 2.0), "the FIN held behind the data must follow it"
        assert echo.eofs == 1
        assert wait_until(lambda: proxy.stats()["connections_open"] == 0, 2.0)


def test_connection_opened_during_blackhole_reaches_the_target_after_heal(
    echo: EchoServer,
) -> None:
    with proxy_to(echo.port, delay(0.0), delay(0.0)) as proxy:
        proxy.blackhole(True)
        proxy.blackhole(True)  # idempotent
        with connect(proxy) as client:
            client.sendall(b"hello")
            assert nothing_arrives(client, QUIET_S)
            assert echo.accepted == 0, "like a SYN into a partition, nothing reaches the target"
            proxy.blackhole(False)
            assert recv_exactly(client, 5, 2.0) == b"hello"
            assert echo.accepted == 1


def test_blackhole_set_before_start_applies() -> None:
    with socket.create_server(("127.0.0.1", 0)) as target:
        proxy = proxy_to(target.getsockname()[1], delay(0.0), delay(0.0))
        proxy.blackhole(True)
        with proxy, connect(proxy) as client:
            client.sendall(b"x")
            target.settimeout(QUIET_S)
            with pytest.raises(TimeoutError):
                target.accept()
            proxy.blackhole(False)
            target.settimeout(2.0)
            conn, _ = target.accept()
            with conn:
                assert recv_exactly(conn, 1, 2.0) == b"x"


# --- control port -----------------------------------------------------------------------------


def test_control_port_switches_the_blackhole_and_reports_stats(echo: EchoServer) -> None:
    with (
        proxy_to(echo.port, delay(0.0), delay(0.0)) as proxy,
        ControlServer([proxy]) as control,
        connect(proxy) as client,
    ):
        port = control.bound_port
        assert send_control(port, "ping") == "pong"
        assert send_control(port, "  BLACKHOLE   on ") == "blackhole on"
        assert proxy.blackholed
        client.sendall(b"q")
        assert nothing_arrives(client, QUIET_S)
        assert send_control(port, "heal") == "blackhole off"
        assert not proxy.blackholed
        assert recv_exactly(client, 1, 2.0) == b"q"
        (stats,) = json.loads(send_control(port, "stats"))
        assert stats["connections_accepted"] == 1 and stats["forward"]["bytes_out"] == 1
        with pytest.raises(ControlError, match="unknown command 'reboot'"):
            send_control(port, "reboot")


def test_control_reply_lists_the_commands() -> None:
    reply = control_reply([], "frobnicate")
    assert reply.startswith("error unknown command 'frobnicate'")
    assert "blackhole on" in reply and "stats" in reply
    assert control_reply([], "stats") == "ok []"


def test_send_control_to_a_closed_port_is_a_control_error() -> None:
    with socket.create_server(("127.0.0.1", 0)) as placeholder:
        port = placeholder.getsockname()[1]
    with pytest.raises(ControlError, match=f"control port 127.0.0.1:{port}"):
        send_control(port, "ping", timeout_s=1.0)
