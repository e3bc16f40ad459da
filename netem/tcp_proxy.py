"""A TCP proxy that emulates one network link between two Zenoh sessions, per direction.

**Data path.** A :class:`TcpLinkProxy` listens on ``route.listen_*``; for each accepted
connection it opens one to ``route.target_*``. Direction names: **forward** is client -> target
(from the side that connects through the proxy to the side that listens), **backward** is
target -> client. In the teleop wiring the master's session connects through the proxy to the
slave's listening session, so forward = ``m2s`` and backward = ``s2m``; swap the specs when it is
wired the other way round.

Each chunk read from a socket is stamped with the event loop's clock (``time.monotonic``, s),
routed through a :class:`netem.policy.LinkPolicy` (one per direction, shared by all connections
of the proxy: they share one emulated link) and written to the other socket when it is due. A
:class:`netem.delay_line.DelayLine` per connection and direction holds the chunks and a single
``loop.call_at`` timer per line wakes the loop at the earliest due time (no polling; equal due
times keep their read order, which asyncio's own timer heap does not promise).

**Byte-stream rules.** A TCP stream must arrive whole and in order or Zenoh's framing breaks, so
:func:`stream_spec` rejects ``loss`` (either loss model), ``duplicate``, ``reorder`` and
``queue_limit`` (a tail drop loses bytes) with :class:`StreamSpecError`, and forces
``preserve_order`` on (jitter becomes head-of-line blocking, as on a real TCP path). Delay,
jitter (any distribution and correlation) and ``rate_bps`` apply. The end of a stream (FIN) and a
reset travel through the same line, behind the data sent before them.

**Blackhole (partition).** ``blackhole(True)`` stops delivery in both directions: nothing gets
through and nothing is dropped (TCP would retransmit it). Chunks are still read (up to
``max_buffer_bytes`` per connection and direction; then reading pauses and the sender's TCP window
fills, as on a real path), FINs and resets are held too, and a connection accepted during the
blackhole is not connected onward until heal (as an unanswered SYN). Zenoh then sees what a
partition does: no keep-alive arrives, the lease expires, each side closes its link on its own
and the other side's liveliness tokens disappear; a ``client`` keeps reconnecting (through the
proxy, into the hold). ``blackhole(False)`` heals: every chunk still held is routed again from
the heal time (one more one-way delay, standing in for TCP's retransmission). Stale bytes of old
sessions then reach sockets their Zenoh side has closed and those connections end; the held
reconnection carries the new session. (**Differs** from a real partition: TCP's retransmission
backoff would add up to seconds after heal. Discarding bytes and resetting connections instead
was rejected: a reset tells Zenoh at once that the link died, a partition never does.)

**Which Zenoh modes stay on the proxy** (measured with zenoh 1.10, multicast scouting off, gossip
on; see tests/integration/test_tcp_proxy_zenoh.py). With the proxy as the connecting session's
*only* endpoint, a ``client`` and a non-listening ``peer`` both stay on it, before and after a
partition, also with a third peer connected straight to the listener. A session that can reach
the listener another way leaves it: a ``peer`` whose endpoints include such a third peer learns the
listener's own locator by gossip and connects to it directly (no data crosses the proxy), and
a ``client`` with a second endpoint fails over to it after a partition. So: connect through the
proxy in ``client`` mode, with the proxy as the only endpoint.

**Zenoh through a blackhole** (2 s lease, 100/200 ms): each side drops the other's liveliness
token 2.0 s after the blackhole starts; after heal the held reconnection completes and the tokens
are back within 0.6-0.9 s (the open handshake's round trips through the delays).

**Accuracy.** ``stats()[direction]["delay_error_ms"]`` is |delivery time - due time|. asyncio
sleeps in ``epoll_wait`` with 1 ms resolution, rounded up, so a chunk never leaves early and
usually leaves < 1 ms late. Measured here at 500 chunks/s each way (100/200 ms, the load
generator in another process): median 0.1-0.2 ms, p99 7-47 ms; end to end (socket to socket)
median 0.2-0.4 ms. The p99 is this shared 2-core VM's scheduling: a bare ``epoll`` loop stalls
for up to ~40 ms now and then, and one stall holds every chunk due in it. In a process with busy
Python threads (Zenoh callbacks, a control loop) add GIL waits of up to the 5 ms switch interval.

**Control from another process:** :class:`ControlServer`, a line-based TCP port on loopback
(``ping``, ``blackhole on``, ``blackhole off`` or ``heal``, ``stats``; one reply line each,
``ok ...`` or ``error ...``); :func:`send_control` is its client. ``python -m netem.tcp_proxy``
runs proxies and the control port until SIGINT/SIGTERM.

**Threads.** Each proxy runs its own asyncio loop in a daemon thread. Its public methods are
thread-safe; call them from any thread but the proxy's own loop thread.
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import dataclasses
import json
import logging
import math
import re
import signal
import socket
import socketserver
import sys
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any

from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.netem.delay_line import DelayLine
from zenoh_teleop.netem.policy import (
    JITTER_DISTRIBUTIONS,
    LinkDirectionSpec,
    LinkPolicy,
    LinkSpecError,
)

_log = logging.getLogger(__name__)

DEFAULT_MAX_BUFFER_BYTES = 64 * 1024 * 1024  # per connection and direction
_ERROR_WINDOW = 20_000  # delay errors kept per direction for the median / p99
_CALL_TIMEOUT_S = 10.0  # a loop that does not answer in this long is wedged
_HOSTPORT_RE = re.compile(
    r"^(?:\[(?P<v6>[0-9A-Fa-f:.]+)\]|(?P<host>[A-Za-z0-9._-]+)):(?P<port>\d+)$"
)


class RouteError(ValueError):
    """A route text or :class:`ProxyRoute` field is malformed or out of range."""


class StreamSpecError(LinkSpecError):
    """A :class:`LinkDirectionSpec` asks for something a TCP byte stream cannot carry."""


class ProxyError(RuntimeError):
    """The proxy could not start (e.g. its listen address is taken) or its loop is wedged."""


class ControlError(RuntimeError):
    """A control command failed or the control port answered ``error ...``."""


# --- routes -----------------------------------------------------------------------------------


def _format_hostport(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


@dataclass(frozen=True)
class ProxyRoute:
    """Listen on ``listen_host:listen_port`` (port 0: any free port), forward to the target."""

    listen_host: str
    listen_port: int
    target_host: str
    target_port: int

    def __post_init__(self) -> None:
        for field in ("listen_host", "target_host"):
            value = getattr(self, field)
            if not isinstance(value, str) or not value or value != value.strip():
                raise RouteError(f"{field}={value!r} must be a non-empty host name or address")
        for field, low in (("listen_port", 0), ("target_port", 1)):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= 65535:
                raise RouteError(f"{field}={value!r} out of range [{low}, 65535]")

    def __str__(self) -> str:
        listen = _format_hostport(self.listen_host, self.listen_port)
        return f"{listen}={_format_hostport(self.target_host, self.target_port)}"


def _parse_hostport(route: str, side: str, text: str, low_port: int) -> tuple[str, int]:
    match = _HOSTPORT_RE.match(text.strip())
    if match is None:
        raise RouteError(f"route {route!r}: {side} {text!r} is not HOST:PORT (IPv6 as [::1]:PORT)")
    port = int(match["port"])
    if not low_port <= port <= 65535:
        raise RouteError(f"route {route!r}: {side} port {port} out of range [{low_port}, 65535]")
    return match["v6"] or match["host"], port


def parse_route(text: str) -> ProxyRoute:
    """Parse ``"LISTEN=TARGET"``, e.g. ``"127.0.0.1:7448=127.0.0.1:7447"``.

    The listen port may be 0 (any free port); the target port must be 1..65535.

    Examples
    --------
    >>> parse_route("127.0.0.1:0=[::1]:7447")
    ProxyRoute(listen_host='127.0.0.1', listen_port=0, target_host='::1', target_port=7447)
    """
    if not isinstance(text, str) or text.count("=") != 1:
        raise RouteError(
            f"route {text!r}: expected exactly one '=' as in LISTEN=TARGET, "
            "e.g. '127.0.0.1:7448=127.0.0.1:7447'"
        )
    listen, target = text.split("=")
    listen_host, listen_port = _parse_hostport(text, "listen address", listen, 0)
    target_host, target_port = _parse_hostport(text, "target address", target, 1)
    return ProxyRoute(listen_host, listen_port, target_host, target_port)


# --- specs ------------------------------------------------------------------------------------


def stream_spec(spec: LinkDirectionSpec, direction: str = "spec") -> LinkDirectionSpec:
    """``spec`` as the proxy applies it (``preserve_order`` forced on); rejects byte loss.

    Raises :class:`StreamSpecError` naming ``direction``, every offending field and its value.
    """
    if not isinstance(spec, LinkDirectionSpec):
        raise StreamSpecError(f"{direction}={spec!r} is not a LinkDirectionSpec")
    problems = []
    if spec.loss_model != "bernoulli":
        problems.append(f"loss_model={spec.loss_model!r} (allowed: 'bernoulli' with loss=0)")
    for field in ("loss", "duplicate", "reorder"):
        value = getattr(spec, field)
        if value != 0.0:
            problems.append(f"{field}={value!r} (allowed: 0)")
    if spec.queue_limit is not None:
        problems.append(
            f"queue_limit={spec.queue_limit!r} (a tail drop loses bytes; allowed: None)"
        )
    if problems:
        raise StreamSpecError(
            f"{direction}: {'; '.join(problems)}: a TCP byte stream cannot lose, duplicate or "
            "reorder bytes without corrupting Zenoh's framing (the proxy keeps delay, jitter "
            "and rate_bps; use the Zenoh relay node or kernel netem for the rest)"
        )
    return spec if spec.preserve_order else dataclasses.replace(spec, preserve_order=True)


# --- statistics -------------------------------------------------------------------------------


def _quantile(sorted_values: Sequence[float], q: float) -> float:
    """The ``q`` quantile by the nearest-rank rule (``sorted_values`` ascending, non-empty)."""
    rank = max(1, math.ceil(q * len(sorted_values)))
    return sorted_values[rank - 1]


class _DirectionStats:
    """Byte and chunk counts and delivery errors of one direction; thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._chunks_in = 0
        self._bytes_in = 0
        self._chunks_out = 0
        self._bytes_out = 0
        self._errors_s: deque[float] = deque(maxlen=_ERROR_WINDOW)

    def read(self, size: int) -> None:
        with self._lock:
            self._chunks_in += 1
            self._bytes_in += size

    def delivered(self, size: int, error_s: float) -> None:
        with self._lock:
            self._chunks_out += 1
            self._bytes_out += size
            self._errors_s.append(abs(error_s))

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            errors = sorted(self._errors_s)
            counts = {
                "chunks_in": self._chunks_in,
                "bytes_in": self._bytes_in,
                "chunks_out": self._chunks_out,
                "bytes_out": self._bytes_out,
            }
        delay_error_ms: dict[str, float | int | None] = {
            "median": 1e3 * _quantile(errors, 0.5) if errors else None,
            "p99": 1e3 * _quantile(errors, 0.99) if errors else None,
            "max": 1e3 * errors[-1] if errors else None,
            "n": len(errors),
        }
        return {**counts, "delay_error_ms": delay_error_ms}


# --- one emulated link ------------------------------------------------------------------------

_DATA, _EOF, _RESET = 0, 1, 2


@dataclass(slots=True)
class _Chunk:
    kind: int  # _DATA, _EOF (the source half-closed) or _RESET (the source connection died)
    data: bytes
    due_s: float


class _Link:
    """State shared by all connections of one proxy; touched only on the loop thread."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        policies: dict[str, LinkPolicy],
        stats: dict[str, _DirectionStats],
        max_buffer_bytes: int,
        blackholed: bool,
    ) -> None:
        self.loop = loop
        self.policies = policies
        self.stats = stats
        self.max_buffer_bytes = max_buffer_bytes
        self.blackholed = blackholed


class _Pipe:
    """One direction of one proxied connection: chunks read from ``source``, due to ``sink``."""

    def __init__(self, link: _Link, direction: str, on_done: Callable[[_Pipe, int], None]) -> None:
        self._link = link
        self._policy = link.policies[direction]
        self._stats = link.stats[direction]
        self._on_done = on_done
        self._line: DelayLine[_Chunk] = DelayLine()
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = math.inf
        self._buffered = 0
        self._paused: set[str] = set()  # why the source is paused: "buffer" and/or "sink"
        self.source: asyncio.Transport | None = None
        self.sink: asyncio.Transport | None = None
        self.ended = False  # the source's last chunk (EOF or reset) is in the line
        self.done = False  # ... and it has been delivered

    def push(self, kind: int, data: bytes = b"") -> None:
        if self.ended:
            return
        if kind != _DATA:
            self.ended = True
        now = self._link.loop.time()
        # preserve_order is forced and loss/duplication rejected, so exactly one time comes back.
        (due_s,) = self._policy.route(now, len(data))
        self._line.push(due_s, _Chunk(kind, data, due_s))
        if data:
            self._stats.read(len(data))
            self._buffered += len(data)
            if self._buffered > self._link.max_buffer_bytes:
                self.pause_source("buffer")
        self.arm()

    def arm(self) -> None:
        """Make sure a timer fires at the earliest due time, unless delivery is on hold."""
        if self._link.blackholed or self.sink is None or self.done:
            return
        next_due = self._line.next_due_s()
        if next_due is None or self._timer_at <= next_due:
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer = self._link.loop.call_at(next_due, self._fire, next_due)
        self._timer_at = next_due

    def hold(self) -> None:
        """Cancel the timer (blackhole on); :meth:`retime` and :meth:`arm` resume."""
        if self._timer is not None:
            self._timer.cancel()
        self._timer = None
        self._timer_at = math.inf

    def retime(self, now_s: float) -> None:
        """Route every held chunk again from ``now_s`` (s): the retransmission after heal."""
        chunks = self._line.pop_due(math.inf)
        for chunk in chunks:
            (chunk.due_s,) = self._policy.route(now_s, len(chunk.data))
            self._line.push(chunk.due_s, chunk)
        self.arm()

    def _fire(self, scheduled_s: float) -> None:
        self._timer = None
        self._timer_at = math.inf
        if self._link.blackholed or self.sink is None or self.done:
            return
        now = self._link.loop.time()
        # asyncio may run a timer up to its clock resolution early: pop what it was set for.
        for chunk in self._line.pop_due(max(now, scheduled_s)):
            self._deliver(chunk, now)
            if self.done:
                return
        self.arm()

    def _deliver(self, chunk: _Chunk, now_s: float) -> None:
        sink = self.sink
        assert sink is not None
        if chunk.kind == _DATA:
            size = len(chunk.data)
            self._stats.delivered(size, now_s - chunk.due_s)
            self._buffered -= size
            if self._buffered <= self._link.max_buffer_bytes // 2:
                self.resume_source("buffer")
            if not sink.is_closing():
                sink.write(chunk.data)
            return
        self.done = True
        self._on_done(self, chunk.kind)

    def pause_source(self, reason: str) -> None:
        if not self._paused and self.source is not None and not self.source.is_closing():
            self.source.pause_reading()
        self._paused.add(reason)

    def resume_source(self, reason: str) -> None:
        if reason not in self._paused:
            return
        self._paused.discard(reason)
        if not self._paused and self.source is not None and not self.source.is_closing():
            self.source.resume_reading()

    def close(self) -> None:
        self.hold()
        self.ended = True
        self.done = True


class _Side(asyncio.Protocol):
    """One socket of a proxied connection: feeds ``out_pipe``, is written by ``in_pipe``."""

    def __init__(self, out_pipe: _Pipe, in_pipe: _Pipe, on_made: Callable[[], None]) -> None:
        self._out = out_pipe
        self._in = in_pipe
        self._on_made = on_made
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        self._out.source = transport
        self._in.sink = transport
        self._on_made()
        self._in.arm()

    def data_received(self, data: bytes) -> None:
        self._out.push(_DATA, data)

    def eof_received(self) -> bool:
        self._out.push(_EOF)
        return True  # keep the transport open: the other direction may still have data

    def connection_lost(self, exc: Exception | None) -> None:
        self._out.push(_RESET if exc is not None else _EOF)
        self._in.resume_source("sink")

    def pause_writing(self) -> None:
        self._in.pause_source("sink")

    def resume_writing(self) -> None:
        self._in.resume_source("sink")


class _Connection:
    """One accepted client connection and its onward connection to the target."""

    def __init__(
        self, link: _Link, route: ProxyRoute, on_finished: Callable[[_Connection], None]
    ) -> None:
        self._link = link
        self._route = route
        self._on_finished = on_finished
        self.forward = _Pipe(link, "forward", self._pipe_done)
        self.backward = _Pipe(link, "backward", self._pipe_done)
        self.client_side = _Side(self.forward, self.backward, self._client_made)
        self.target_side = _Side(self.backward, self.forward, lambda: None)
        self._connect_task: asyncio.Task[Any] | None = None
        self.awaiting_heal = False
        self._finished = False

    def _client_made(self) -> None:
        if self._link.blackholed:
            self.awaiting_heal = True  # like a SYN into a partition: nothing reaches the target
        else:
            self.connect_target()

    def connect_target(self) -> None:
        self.awaiting_heal = False
        if self._connect_task is None and not self._finished:
            self._connect_task = self._link.loop.create_task(self._connect())

    async def _connect(self) -> None:
        route = self._route
        try:
            await self._link.loop.create_connection(
                lambda: self.target_side, route.target_host, route.target_port
            )
        except OSError as exc:
            _log.info("tcp proxy %s: cannot reach the target: %s", route, exc)
            self.abort()

    def _pipe_done(self, pipe: _Pipe, kind: int) -> None:
        sink = pipe.sink
        assert sink is not None
        if kind == _RESET:
            self.abort()
            return
        if not sink.is_closing() and sink.can_write_eof():
            try:
                sink.write_eof()
            except OSError:  # the peer reset the socket before asyncio noticed
                self.abort()
                return
        if self.forward.done and self.backward.done:
            self._finish(abort=False)

    def hold(self) -> None:
        self.forward.hold()
        self.backward.hold()

    def heal(self, now_s: float) -> None:
        self.forward.retime(now_s)
        self.backward.retime(now_s)
        if self.awaiting_heal:
            self.connect_target()

    def abort(self) -> None:
        self._finish(abort=True)

    def _finish(self, abort: bool) -> None:
        if self._finished:
            return
        self._finished = True
        self.forward.close()
        self.backward.close()
        if self._connect_task is not None and not self._connect_task.done():
            self._connect_task.cancel()
        for side in (self.client_side, self.target_side):
            if side.transport is not None:
                if abort:
                    side.transport.abort()
                else:
                    side.transport.close()
        self._on_finished(self)


# --- the proxy --------------------------------------------------------------------------------


class TcpLinkProxy:
    """A TCP proxy for one route with per-direction delay, jitter, rate and a blackhole switch.

    ``forward`` applies client -> target, ``backward`` target -> client (see the module
    docstring for the mapping to m2s/s2m). The forward policy is seeded with ``seed``, the
    backward one with ``seed + 1``. Use as a context manager or call :meth:`start` and
    :meth:`stop`.
    """

    def __init__(
        self,
        route: ProxyRoute,
        forward: LinkDirectionSpec,
        backward: LinkDirectionSpec,
        seed: int,
        *,
        max_buffer_bytes: int = DEFAULT_MAX_BUFFER_BYTES,
    ) -> None:
        if not isinstance(route, ProxyRoute):
            raise RouteError(f"route={route!r} is not a ProxyRoute (see parse_route)")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"seed={seed!r} must be an integer")
        if (
            isinstance(max_buffer_bytes, bool)
            or not isinstance(max_buffer_bytes, int)
            or max_buffer_bytes < 1
        ):
            raise ValueError(f"max_buffer_bytes={max_buffer_bytes!r} must be an integer >= 1")
        self._route = route
        self._specs = {
            "forward": stream_spec(forward, "forward"),
            "backward": stream_spec(backward, "backward"),
        }
        self._seed = seed
        self._max_buffer_bytes = max_buffer_bytes
        self._stats = {"forward": _DirectionStats(), "backward": _DirectionStats()}
        self._blackholed = False
        self._accepted = 0
        self._connections: set[_Connection] = set()
        self._lifecycle = threading.Lock()
        self._state = "new"  # new -> running -> stopped
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: asyncio.Server | None = None
        self._link: _Link | None = None
        self._bound_port: int | None = None

    @property
    def route(self) -> ProxyRoute:
        """The route this proxy serves."""
        return self._route

    @property
    def specs(self) -> dict[str, LinkDirectionSpec]:
        """The specs as applied (``preserve_order`` forced on), keyed forward/backward."""
        return dict(self._specs)

    @property
    def bound_port(self) -> int:
        """The port actually listened on (useful with listen port 0); needs :meth:`start`."""
        if self._bound_port is None:
            raise ProxyError(f"tcp proxy {self._route}: not started")
        return self._bound_port

    # lifecycle

    def start(self) -> None:
        """Bind the listen address and start the loop thread; raises ProxyError if it cannot."""
        with self._lifecycle:
            if self._state != "new":
                raise ProxyError(f"tcp proxy {self._route}: start() called twice")
            started: concurrent.futures.Future[None] = concurrent.futures.Future()
            self._thread = threading.Thread(
                target=self._run, args=(started,), name=f"tcp-proxy {self._route}", daemon=True
            )
            self._thread.start()
            try:
                started.result(timeout=_CALL_TIMEOUT_S)
            except OSError as exc:
                self._thread.join(_CALL_TIMEOUT_S)
                self._state = "stopped"
                where = _format_hostport(self._route.listen_host, self._route.listen_port)
                raise ProxyError(
                    f"tcp proxy: cannot listen on {where}: {exc.strerror or exc}"
                ) from None
            self._state = "running"

    def _run(self, started: concurrent.futures.Future[None]) -> None:
        loop = asyncio.new_event_loop()
        try:
            self._link = _Link(
                loop,
                {
                    "forward": LinkPolicy(self._specs["forward"], self._seed),
                    "backward": LinkPolicy(self._specs["backward"], self._seed + 1),
                },
                self._stats,
                self._max_buffer_bytes,
                self._blackholed,
            )
            route = self._route
            self._server = loop.run_until_complete(
                loop.create_server(self._accept, route.listen_host, route.listen_port)
            )
            self._bound_port = self._server.sockets[0].getsockname()[1]
            self._loop = loop
        except BaseException as exc:
            loop.close()
            started.set_exception(exc)
            return
        started.set_result(None)
        try:
            loop.run_forever()
        finally:
            loop.close()

    def _accept(self) -> _Side:
        link = self._link
        assert link is not None
        conn = _Connection(link, self._route, self._connections.discard)
        self._connections.add(conn)
        self._accepted += 1
        return conn.client_side

    def stop(self) -> None:
        """Close the listener and every connection (abortively) and end the loop; idempotent."""
        with self._lifecycle:
            if self._state != "running":
                self._state = "stopped"
                return
            self._state = "stopped"
            loop, thread = self._loop, self._thread
            assert loop is not None and thread is not None
            try:
                self._call(self._shutdown())
            finally:
                loop.call_soon_threadsafe(loop.stop)
                thread.join(_CALL_TIMEOUT_S)

    async def _shutdown(self) -> None:
        if self._server is not None:
            self._server.close()
        for conn in list(self._connections):
            conn.abort()
        # Let the transports' connection_lost callbacks and task cancellations run.
        for _ in range(3):
            await asyncio.sleep(0)
        if self._server is not None:
            await self._server.wait_closed()

    def _call(self, coro: Any) -> Any:
        loop = self._loop
        assert loop is not None
        if threading.current_thread() is self._thread:
            coro.close()
            raise ProxyError("TcpLinkProxy methods must not be called from its own loop thread")
        future = asyncio.run_coroutine_threadsafe(coro, loop)
        try:
            return future.result(timeout=_CALL_TIMEOUT_S)
        except TimeoutError:
            future.cancel()
            raise ProxyError(f"tcp proxy {self._route}: loop did not answer") from None

    def __enter__(self) -> TcpLinkProxy:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    # run-time control

    def blackhole(self, on: bool) -> None:
        """Hold everything in both directions (True) or heal and release it (False).

        Returns once applied. See the module docstring for exactly what is held and how the
        held bytes are timed after heal.
        """
        if not isinstance(on, bool):
            raise ValueError(f"on={on!r} must be True or False")
        with self._lifecycle:
            if self._state != "running":
                self._blackholed = on  # applied by start(); meaningless after stop()
                return
            self._call(self._set_blackhole(on))

    async def _set_blackhole(self, on: bool) -> None:
        link = self._link
        assert link is not None
        if on == link.blackholed:
            return
        link.blackholed = on
        self._blackholed = on
        now = link.loop.time()
        for conn in list(self._connections):
            if on:
                conn.hold()
            else:
                conn.heal(now)

    @property
    def blackholed(self) -> bool:
        """Whether the blackhole is on."""
        return self._blackholed

    def stats(self) -> dict[str, Any]:
        """Counters: ``connections_accepted``, ``connections_open``, ``blackholed`` and per
        direction (``forward``, ``backward``) ``chunks_in/out``, ``bytes_in/out`` and
        ``delay_error_ms`` (|delivery - due| over the last 20 000 chunks: median, p99, max, n;
        None before any delivery)."""
        return {
            "route": str(self._route),
            "connections_accepted": self._accepted,
            "connections_open": len(self._connections),
            "blackholed": self._blackholed,
            "forward": self._stats["forward"].snapshot(),
            "backward": self._stats["backward"].snapshot(),
        }


# --- control port -----------------------------------------------------------------------------

CONTROL_COMMANDS = ("ping", "blackhole on", "blackhole off", "heal", "stats")
_MAX_CONTROL_LINE = 1024


def control_reply(proxies: Sequence[TcpLinkProxy], line: str) -> str:
    """The reply line (without newline) of the control port to ``line``; applies it."""
    command = " ".join(line.split()).lower()
    try:
        if command == "ping":
            return "ok pong"
        if command in ("blackhole on", "blackhole off", "heal"):
            on = command == "blackhole on"
            for proxy in proxies:
                proxy.blackhole(on)
            return f"ok blackhole {'on' if on else 'off'}"
        if command == "stats":
            return "ok " + json.dumps([proxy.stats() for proxy in proxies])
    except (ProxyError, ValueError) as exc:
        return f"error {command}: {exc}"
    return f"error unknown command {line.strip()[:80]!r}; commands: {', '.join(CONTROL_COMMANDS)}"


class _ControlHandler(socketserver.StreamRequestHandler):
    server: _ControlTCPServer

    def handle(self) -> None:
        while True:
            raw = self.rfile.readline(_MAX_CONTROL_LINE + 1)
            if not raw:
                return
            if len(raw) > _MAX_CONTROL_LINE:
                self.wfile.write(b"error line longer than 1024 bytes\n")
                return
            reply = control_reply(self.server.proxies, raw.decode("utf-8", "replace"))
            self.wfile.write(reply.encode() + b"\n")


class _ControlTCPServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], proxies: Sequence[TcpLinkProxy]) -> None:
        self.proxies = tuple(proxies)
        super().__init__(address, _ControlHandler)


class ControlServer:
    """Line-based control port for running proxies (default on 127.0.0.1, any free port).

    Commands, one per line, each answered by one line: ``ping`` -> ``ok pong``;
    ``blackhole on`` / ``blackhole off`` (or ``heal``) -> ``ok blackhole on|off``, applied to
    every proxy before the reply; ``stats`` -> ``ok <JSON list of TcpLinkProxy.stats()>``;
    anything else -> ``error ...``. No authentication: bind it to loopback only.
    """

    def __init__(
        self, proxies: Sequence[TcpLinkProxy], host: str = "127.0.0.1", port: int = 0
    ) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port={port!r} out of range [0, 65535]")
        self._proxies = tuple(proxies)
        self._address = (host, port)
        self._server: _ControlTCPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def bound_port(self) -> int:
        """The control port actually listened on; needs :meth:`start`."""
        if self._server is None:
            raise ProxyError("control server not started")
        port: int = self._server.server_address[1]
        return port

    def start(self) -> None:
        """Bind and serve in a daemon thread; raises ProxyError if the port cannot be bound."""
        if self._server is not None:
            raise ProxyError("control server already started")
        try:
            self._server = _ControlTCPServer(self._address, self._proxies)
        except OSError as exc:
            where = _format_hostport(*self._address)
            raise ProxyError(f"control port: cannot listen on {where}: {exc.strerror}") from None
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="tcp-proxy control", daemon=True
        )
        self._thread.start()

    def stop(self) -> None:
        """Stop serving and close the port (idempotent)."""
        server, self._server = self._server, None
        if server is not None:
            server.shutdown()
            server.server_close()
        if self._thread is not None:
            self._thread.join(_CALL_TIMEOUT_S)
            self._thread = None

    def __enter__(self) -> ControlServer:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()


def send_control(port: int, command: str, host: str = "127.0.0.1", timeout_s: float = 5.0) -> str:
    """Send one command to a :class:`ControlServer`; returns the reply after ``ok``.

    Raises ControlError when the server answers ``error ...`` or cannot be reached.
    """
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.sendall(command.strip().encode() + b"\n")
            with sock.makefile("rb") as replies:
                reply = replies.readline(1 << 24).decode().rstrip("\n")
    except OSError as exc:
        raise ControlError(f"control port {_format_hostport(host, port)}: {exc}") from None
    if reply == "ok" or reply.startswith("ok "):
        return reply[3:]
    raise ControlError(reply or f"control port {_format_hostport(host, port)} closed, no reply")


# --- process entry point ----------------------------------------------------------------------


def run_tcp_proxy(
    routes: Sequence[ProxyRoute],
    forward: LinkDirectionSpec,
    backward: LinkDirectionSpec,
    seed: int,
    stop_event: threading.Event,
    *,
    control_port: int | None = None,
    on_ready: Callable[[Sequence[TcpLinkProxy], ControlServer | None], None] | None = None,
) -> None:
    """Run one proxy per route until ``stop_event`` is set, then stop them all.

    Route ``i`` is seeded with ``seed + 2 * i`` (its backward policy ``seed + 2 * i + 1``).
    ``control_port`` (0: any free port) starts a :class:`ControlServer` on 127.0.0.1 that
    controls every route; ``on_ready`` is called once everything listens.
    """
    if not routes:
        raise RouteError("routes: at least one route is needed")
    proxies = [
        TcpLinkProxy(route, forward, backward, seed + 2 * i) for i, route in enumerate(routes)
    ]
    control = ControlServer(proxies, port=control_port) if control_port is not None else None
    started: list[TcpLinkProxy] = []
    try:
        for proxy in proxies:
            proxy.start()
            started.append(proxy)
        if control is not None:
            control.start()
        if on_ready is not None:
            on_ready(proxies, control)
        stop_event.wait()
    finally:
        if control is not None:
            control.stop()
        for proxy in started:
            proxy.stop()


def _direction_spec(args: argparse.Namespace, prefix: str) -> LinkDirectionSpec:
    return LinkDirectionSpec(
        delay_s=getattr(args, f"{prefix}_delay"),
        jitter_s=getattr(args, f"{prefix}_jitter"),
        jitter_distribution=args.distribution,
        rate_bps=getattr(args, f"{prefix}_rate"),
        preserve_order=True,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m zenoh_teleop.netem.tcp_proxy --route L=T [...]``: run until SIGINT or SIGTERM.

    Prints one ``listening <route> on <host>:<port>`` line per route and, with
    ``--control-port``, ``control 127.0.0.1:<port>``, then ``ready``; all to stdout, flushed.
    """
    parser = argparse.ArgumentParser(
        prog="python -m zenoh_teleop.netem.tcp_proxy", description="TCP link-emulation proxy"
    )
    parser.add_argument("--route", action="append", required=True, help="LISTEN=TARGET, repeatable")
    for prefix, what in (("forward", "client -> target"), ("backward", "target -> client")):
        parser.add_argument(f"--{prefix}-delay", type=float, default=0.0, help=f"{what} delay, s")
        parser.add_argument(f"--{prefix}-jitter", type=float, default=0.0, help=f"{what} jitter, s")
        parser.add_argument(f"--{prefix}-rate", type=float, default=None, help=f"{what} bit/s")
    parser.add_argument("--distribution", choices=JITTER_DISTRIBUTIONS, default="normal")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--control-port", type=int, default=None, help="0: any free port")
    args = parser.parse_args(argv)
    try:
        routes = [parse_route(text) for text in args.route]
        forward = _direction_spec(args, "forward")
        backward = _direction_spec(args, "backward")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT

    stop_event = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop_event.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}

    def on_ready(proxies: Sequence[TcpLinkProxy], control: ControlServer | None) -> None:
        for proxy in proxies:
            where = _format_hostport(proxy.route.listen_host, proxy.bound_port)
            print(f"listening {proxy.route} on {where}", flush=True)
        if control is not None:
            print(f"control 127.0.0.1:{control.bound_port}", flush=True)
        print("ready", flush=True)

    try:
        run_tcp_proxy(
            routes,
            forward,
            backward,
            args.seed,
            stop_event,
            control_port=args.control_port,
            on_ready=on_ready,
        )
    except (ProxyError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
