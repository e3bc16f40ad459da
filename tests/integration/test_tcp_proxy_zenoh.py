"""zenoh_teleop.netem.tcp_proxy with real Zenoh sessions and as its own process, on loopback.

Session A listens on a free port; session B connects to A only through the proxy (forward =
B -> A, backward = A -> B). Multicast scouting is off (common.transport.net's default); gossip is
on.
What these tests establish about Zenoh 1.10 (documented in netem/tcp_proxy.py):

* B as ``client`` or as a non-listening ``peer`` with the proxy as its only endpoint: all traffic
  crosses the proxy, before and after a partition.
* A blackhole longer than the lease: both sides drop the other's liveliness token about one lease
  after it starts (not at once, as a reset would), and after heal B reconnects through the proxy.
* A ``peer`` B that can reach a third peer next to A learns A's own locator by gossip and
  connects to A directly: the proxy is bypassed. Hence "client mode, proxy endpoint only".
"""

from __future__ import annotations

import json
import queue
import signal
import socket
import statistics
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack

import pytest
import zenoh

from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.transport.net import (
    LivelinessWatch,
    Mailbox,
    NetConfig,
    declare_alive,
    declare_state_publisher,
    free_tcp_port,
    lease_for_round_trip,
    open_session,
    state_key,
    wait_matched,
)
from zenoh_teleop.netem.policy import LinkDirectionSpec
from zenoh_teleop.netem.tcp_proxy import ProxyRoute, TcpLinkProxy, send_control

pytestmark = pytest.mark.integration

SID = "proxy1"
FORWARD_S = 0.1  # B -> A
BACKWARD_S = 0.2  # A -> B
LEASE_S = lease_for_round_trip(FORWARD_S + BACKWARD_S)  # 2 s


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def put_delays(publisher: zenoh.Publisher, mailbox: Mailbox, n: int = 5) -> list[float]:
    """Latencies (s) of ``n`` puts, each sent once the previous one has arrived."""
    delays = []
    for i in range(n):
        expected = mailbox.received + 1
        sent = time.monotonic()
        publisher.put(b"%d" % i)
        assert wait_until(lambda e=expected: mailbox.received >= e, 5.0), f"put {i} never arrived"
        delays.append(mailbox.drain()[-1][1] - sent)
    return delays


class Link:
    """A (listening peer) <-proxy-> B, each with a token, a watch and a state stream."""

    def __init__(self, stack: ExitStack, b_mode: str) -> None:
        port_a = free_tcp_port()
        self.a = stack.enter_context(
            open_session(NetConfig(listen=(endpoint(port_a),), lease_s=LEASE_S))
        )
        self.proxy = stack.enter_context(
            TcpLinkProxy(
                ProxyRoute("127.0.0.1", 0, "127.0.0.1", port_a),
                LinkDirectionSpec(delay_s=FORWARD_S),
                LinkDirectionSpec(delay_s=BACKWARD_S),
                seed=11,
            )
        )
        self.port_a = port_a
        self.b_mode = b_mode
        self.stack = stack

    def connect_b(self, *extra_endpoints: str) -> None:
        net = NetConfig(
            mode=self.b_mode,
            connect=(endpoint(self.proxy.bound_port), *extra_endpoints),
            lease_s=LEASE_S,
        )
        self.b = self.stack.enter_context(open_session(net))
        self.tokens = [declare_alive(self.a, SID, "a"), declare_alive(self.b, SID, "b")]
        self.watch_a = self.stack.enter_context(LivelinessWatch(self.a, SID))
        self.watch_b = self.stack.enter_context(LivelinessWatch(self.b, SID))
        self.a_to_b = declare_state_publisher(self.a, state_key(SID, "a"))
        self.b_to_a = declare_state_publisher(self.b, state_key(SID, "b"))
        self.at_b = self.stack.enter_context(Mailbox(self.b, state_key(SID, "a")))
        self.at_a = self.stack.enter_context(Mailbox(self.a, state_key(SID, "b")))
        assert self.watch_b.wait_for(["a"], 10.0) and self.watch_a.wait_for(["b"], 10.0)
        assert wait_matched(self.a_to_b, 5.0) and wait_matched(self.b_to_a, 5.0)


@pytest.fixture
def stack() -> Iterator[ExitStack]:
    with ExitStack() as stack:
        yield stack


@pytest.mark.timeout(90)
@pytest.mark.parametrize("b_mode", ["client", "peer"])
def test_zenoh_over_the_proxy_sees_the_delay_and_survives_a_partition(
    stack: ExitStack, b_mode: str
) -> None:
    link = Link(stack, b_mode)
    link.connect_b()

    down = put_delays(link.a_to_b, link.at_b)
    up = put_delays(link.b_to_a, link.at_a)
    assert statistics.median(down) == pytest.approx(BACKWARD_S, abs=0.02)
    assert statistics.median(up) == pytest.approx(FORWARD_S, abs=0.02)
    assert min(down) >= BACKWARD_S - 0.002 and min(up) >= FORWARD_S - 0.002

    started = time.monotonic()
    link.proxy.blackhole(True)
    assert link.watch_b.wait_gone(["a"], 3 * LEASE_S), "B never noticed the partition"
    assert link.watch_a.wait_gone(["b"], 3 * LEASE_S), "A never noticed the partition"
    noticed_s = time.monotonic() - started
    # Noticed by the lease (keep-alives every lease/4), not at once as after a reset.
    assert 0.6 * LEASE_S <= noticed_s <= LEASE_S + 2.0, noticed_s
    received = link.at_b.received
    link.a_to_b.put(b"into the void")
    assert not wait_until(lambda: link.at_b.received > received, 0.5)

    link.proxy.blackhole(False)
    assert link.watch_b.wait_for(["a"], 15.0), "B did not reconnect after heal"
    assert link.watch_a.wait_for(["b"], 15.0), "A did not see B again after heal"
    assert wait_matched(link.a_to_b, 5.0)
    link.at_b.drain()
    down = put_delays(link.a_to_b, link.at_b)
    assert statistics.median(down) == pytest.approx(BACKWARD_S, abs=0.02), "left the proxy"
    stats = link.proxy.stats()
    assert stats["connections_accepted"] >= 2, "the reconnection must come through the proxy"
    assert stats["forward"]["delay_error_ms"]["median"] < 5.0


@pytest.mark.timeout(60)
def test_a_peer_that_reaches_a_third_peer_bypasses_the_proxy(stack: ExitStack) -> None:
    """Why the connecting side must be a client with the proxy as its only endpoint."""
    link = Link(stack, "peer")
    port_c = free_tcp_port()
    stack.enter_context(
        open_session(
            NetConfig(listen=(endpoint(port_c),), connect=(endpoint(link.port_a),), lease_s=LEASE_S)
        )
    )
    link.connect_b(endpoint(port_c))
    down = put_delays(link.a_to_b, link.at_b)
    # Gossip from C gave B the listener's own locator, and B connected to A directly.
    assert statistics.median(down) < BACKWARD_S / 4


# --- the proxy as its own process -------------------------------------------------------------


class Lines:
    """Lines of a child's stdout, read by a thread, handed out with deadlines."""

    def __init__(self, stream: object) -> None:
        self._queue: queue.Queue[str] = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: object) -> None:
        for line in stream:  # type: ignore[attr-defined]
            self._queue.put(line.rstrip("\n"))

    def until(self, last: str, timeout_s: float) -> list[str]:
        deadline = time.monotonic() + timeout_s
        lines: list[str] = []
        while not lines or lines[-1] != last:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(f"no {last!r} line within {timeout_s} s; got {lines}")
            try:
                lines.append(self._queue.get(timeout=remaining))
            except queue.Empty:
                continue
        return lines


def echo_once(server: socket.socket) -> threading.Thread:
    """Accept one connection on ``server`` and echo it until EOF (in a thread)."""

    def serve() -> None:
        conn, _ = server.accept()
        with conn:
            while data := conn.recv(4096):
                conn.sendall(data)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return thread


@pytest.mark.timeout(60)
def test_cli_process_is_controlled_over_its_control_port() -> None:
    with socket.create_server(("127.0.0.1", 0)) as target:
        target.settimeout(20.0)
        echo = echo_once(target)
        route = f"127.0.0.1:0=127.0.0.1:{target.getsockname()[1]}"
        args = ["--route", route, "--forward-delay", "0.03", "--backward-delay", "0.05"]
        proc = subprocess.Popen(
            [sys.executable, "-m", "zenoh_teleop.netem.tcp_proxy", *args, "--control-port", "0"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            lines = Lines(proc.stdout).until("ready", 20.0)
            listen_port = int(lines[0].rsplit(":", 1)[1])
            control_port = int(lines[1].rsplit(":", 1)[1])
            assert lines[0].startswith(f"listening {route} on 127.0.0.1:")

            with socket.create_connection(("127.0.0.1", listen_port), timeout=5.0) as client:
                sent = time.monotonic()
                client.sendall(b"1")
                assert client.recv(1) == b"1"
                assert time.monotonic() - sent >= 0.08 - 0.002

                assert send_control(control_port, "blackhole on") == "blackhole on"
                client.sendall(b"2")
                client.settimeout(0.3)
                with pytest.raises(TimeoutError):
                    client.recv(1)
                assert send_control(control_port, "blackhole off") == "blackhole off"
                client.settimeout(5.0)
                assert client.recv(1) == b"2"
                (stats,) = json.loads(send_control(control_port, "stats"))
                assert stats["forward"]["bytes_out"] == 2 and not stats["blackholed"]

            proc.send_signal(signal.SIGTERM)
            assert proc.wait(10.0) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10.0)
            if proc.stdout is not None:
                proc.stdout.close()
        echo.join(5.0)


# --- delay accuracy ---------------------------------------------------------------------------

# Both ends of the measured stream live in a child process, so their threads do not compete for
# the proxy's GIL: it listens (target side), is told the proxy's port on stdin, connects through
# it, and sends 8-byte send-time stamps at 500 chunks/s each way.
GENERATOR = textwrap.dedent(
    """
    import json, socket, struct, sys, threading, time
    rate, n, fwd, bwd = 500.0, int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
    server = socket.create_server(("127.0.0.1", 0))
    print(server.getsockname()[1], flush=True)
    client = socket.create_connection(("127.0.0.1", int(sys.stdin.readline())))
    conn, _ = server.accept()
    for s in (client, conn):
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    errors = {}
    def receive(sock, key, delay):
        buf, out = b"", []
        while len(out) < n:
            data = sock.recv(65536)
            if not data:
                break
            now = time.monotonic()
            buf += data
            while len(buf) >= 8:
                (sent,) = struct.unpack("!d", buf[:8])
                buf = buf[8:]
                out.append(now - sent - delay)
        errors[key] = out
    def send(sock):
        start = time.monotonic()
        for i in range(n):
            time.sleep(max(0.0, start + i / rate - time.monotonic()))
            sock.sendall(struct.pack("!d", time.monotonic()))
    threads = [
        threading.Thread(target=receive, args=(conn, "forward", fwd)),
        threading.Thread(target=receive, args=(client, "backward", bwd)),
        threading.Thread(target=send, args=(client,)),
        threading.Thread(target=send, args=(conn,)),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(json.dumps(errors), flush=True)
    """
)


def _ms(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return 1e3 * ordered[min(len(ordered) - 1, int(q * len(ordered)))]


@pytest.mark.timeout(60)
def test_delay_accuracy_at_500_chunks_per_second_each_way() -> None:
    n = 1500  # 3 s
    proc = subprocess.Popen(
        [sys.executable, "-c", GENERATOR, str(n), str(FORWARD_S), str(BACKWARD_S)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdin is not None and proc.stdout is not None
        target_port = int(proc.stdout.readline())
        route = ProxyRoute("127.0.0.1", 0, "127.0.0.1", target_port)
        forward = LinkDirectionSpec(delay_s=FORWARD_S)
        backward = LinkDirectionSpec(delay_s=BACKWARD_S)
        with TcpLinkProxy(route, forward, backward, seed=5) as proxy:
            proc.stdin.write(f"{proxy.bound_port}\n")
            proc.stdin.flush()
            errors = json.loads(proc.stdout.readline())
            stats = proxy.stats()
        assert proc.wait(10.0) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
    report = []
    for direction in ("forward", "backward"):
        e2e = errors[direction]
        internal = stats[direction]["delay_error_ms"]
        assert len(e2e) == n
        report.append(
            f"{direction}: proxy |delivery - due| median {internal['median']:.2f} ms, "
            f"p99 {internal['p99']:.2f} ms over {internal['n']} chunks; end to end "
            f"|arrival - send - delay| median {_ms([abs(x) for x in e2e], 0.5):.2f} ms, "
            f"p99 {_ms([abs(x) for x in e2e], 0.99):.2f} ms"
        )
        assert min(e2e) >= -0.0005, "a chunk arrived before its configured delay"
        # Lateness is reported, not asserted: on an idle machine the timer-driven proxy is
        # 0.1-0.2 ms late (median), but under load this shared 2-core VM made it 5 ms, the
        # figure a polling loop would give, so a timing bound here would only measure the
        # machine. Gross breakage (e.g. the delay applied twice) still fails below.
        assert internal["median"] < 50.0
    print("\n".join(report))
