"""Zenoh session factory, key names, QoS and the hand-offs between Zenoh callbacks and loops.

Every process (master, slave, link relay, router) opens its session through :func:`open_session`,
so the Zenoh configuration keys this project relies on are set in one place:

* ``mode``: ``peer`` | ``client`` | ``router``. A Python session in ``router`` mode is a working
  router (there is no zenohd on PyPI).
* ``listen/endpoints``, ``connect/endpoints``: given explicitly. With no ``config_file`` an empty
  ``listen`` really means "listen nowhere" (Zenoh's own peer default is ``tcp/[::]:0``, every
  interface).
* ``scouting/multicast/enabled``: off unless asked, so tests never find strangers' sessions.
  Gossip scouting keeps Zenoh's default (on): peers connected through a router need it, without
  it the router does not forward between them (measured with zenoh 1.10). With gossip on, peers
  that listen somewhere reachable connect to each other directly and bypass the router; nodes
  that must go through a router (or a TCP link proxy) should use ``client`` mode.
* ``transport/link/tx/lease`` (ms): see :func:`lease_for_round_trip`.
* ``connect/retry``: 0.1 s initial and 1 s maximal reconnection period (Zenoh's 1 s / 4 s made a
  restarted peer wait up to 4 s; measured 0.8 s -> 0.1 s after a listener restart).

What a minimal pair needs (measured on loopback, multicast scouting off): one session listens on
``tcp/127.0.0.1:PORT``, the other connects to it; both in ``peer`` mode, or one may be a router
and the other a client. ``zenoh.open`` of the connecting peer returns once connected when the
listener is already up; otherwise it returns after ~0.5 s and keeps retrying in the background
(a ``client`` instead fails at open). Either way the first ``put`` may still go nowhere: wait for
:func:`wait_matched` or the peer's liveliness token (:class:`LivelinessWatch`) first.

Threads: a subscriber's callback runs on a Zenoh-owned Python thread (one per subscriber). The
callbacks here only append under a short lock; they never block and never undeclare anything.

Units: seconds for every duration in this module's API; Zenoh's config takes milliseconds.
"""

from __future__ import annotations

import collections
import json
import math
import re
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import zenoh

from zenoh_teleop.common.bilateral.messages import new_incarnation
from zenoh_teleop.common.config.errors import ConfigError

MODES = ("peer", "client", "router")
PROTOCOLS = ("tcp", "udp", "tls", "quic")

MIN_LEASE_S = 2.0  # a 1 s lease flapped with the 0.54 s + 0.88 s link; 2 s held
LEASE_MARGIN_S = 0.5  # room for jitter bursts and a slow scheduler on top of the round trip

_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}

# <proto>/<host>:<port>[?metadata][#config]; host is a name, an IPv4 or a bracketed IPv6 address.
_ENDPOINT_RE = re.compile(
    r"^(?P<proto>[a-z]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(?P<port>\d{1,5})"
    r"(?P<rest>[?#].*)?$"
)
_KEY_CHUNK_FORBIDDEN = set("/*$?# ")


class NetError(RuntimeError):
    """A Zenoh session could not be opened or configured; ``str()`` is one readable line.

    ``detail`` holds Zenoh's own message, for logs.
    """

    def __init__(self, message: str, detail: str = "") -> None:
        super().__init__(message)
        self.detail = detail


class NetConfigError(ConfigError):
    """A :class:`NetConfig` field (or a key name part) has a value outside its allowed set."""


def _check_endpoint(field: str, endpoint: str, *, allow_port_zero: bool) -> None:
    match = _ENDPOINT_RE.match(endpoint) if isinstance(endpoint, str) else None
    if match is None:
        raise NetConfigError(
            f"{field}: endpoint {endpoint!r} is not of the form '<proto>/<addr>:<port>' "
            f"with proto in {PROTOCOLS} (e.g. 'tcp/127.0.0.1:7447')"
        )
    proto, port = match["proto"], int(match["port"])
    if proto not in PROTOCOLS:
        raise NetConfigError(
            f"{field}: endpoint {endpoint!r} has protocol {proto!r}; allowed: {PROTOCOLS}"
        )
    low = 0 if allow_port_zero else 1
    if not low <= port <= 65535:
        raise NetConfigError(
            f"{field}: endpoint {endpoint!r} has port {port}; allowed: {low}..65535"
        )


@dataclass(frozen=True)
class NetConfig:
    """Where and how a process joins the Zenoh network.

    ``config_file`` (a Zenoh JSON5 file) is applied first and this object's keys on top, except
    that an empty ``listen``/``connect`` leaves the file's endpoints alone. ``lease_s`` (s), when
    None, is derived from the link round trip by :func:`lease_for_round_trip`.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str | None = None
    lease_s: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise NetConfigError(f"mode: {self.mode!r} is not one of {MODES}")
        for field in ("listen", "connect"):
            value = getattr(self, field)
            if not isinstance(value, tuple):
                raise NetConfigError(f"{field}: must be a tuple of endpoint strings, got {value!r}")
            for endpoint in value:
                _check_endpoint(field, endpoint, allow_port_zero=field == "listen")
        if self.mode == "client" and self.listen:
            raise NetConfigError(f"listen: a client does not listen, got {self.listen!r}")
        if (
            self.mode == "client"
            and not self.connect
            and not self.multicast_scouting
            and self.config_file is None
        ):
            raise NetConfigError(
                "connect: a client with multicast scouting off needs at least one endpoint"
            )
        if self.lease_s is not None and not (
            math.isfinite(self.lease_s) and 0.1 <= self.lease_s <= 3600.0
        ):
            raise NetConfigError(f"lease_s: {self.lease_s!r} s is outside 0.1..3600 s")
        if self.config_file is not None and not self.config_file:
            raise NetConfigError("config_file: empty path; use None for no file")


def lease_for_round_trip(round_trip_s: float) -> float:
    """Zenoh link lease (s) for a path with the given round-trip time (s).

    A session is closed when nothing arrives for one lease; keep-alives are sent every lease/4.
    Right after the open handshake the acceptor waits about one round trip plus one keep-alive
    interval for the first message, so a lease below 4/3 of the round trip always flaps, and
    jitter bursts delay keep-alives further. We take ``max(2 s, 2 x round trip + 0.5 s)``:
    1 s flapped on the 0.54 s + 0.88 s link, 2 s held. It is also how long a frozen or
    partitioned peer stays "alive", so it should not be much larger.
    """
    if not (math.isfinite(round_trip_s) and round_trip_s >= 0.0):
        raise ValueError(f"round_trip_s: {round_trip_s!r} s must be finite and >= 0")
    return max(MIN_LEASE_S, 2.0 * round_trip_s + LEASE_MARGIN_S)


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    config.insert_json5(key, json.dumps(value))


def build_zenoh_config(net: NetConfig, round_trip_s: float) -> zenoh.Config:
    """The Zenoh config for ``net`` on a path of round trip ``round_trip_s`` (s).

    Raises NetError when ``config_file`` cannot be read, NetConfigError when an explicit
    ``lease_s`` is shorter than 4/3 of the round trip (it would flap).
    """
    lease_s = net.lease_s if net.lease_s is not None else lease_for_round_trip(round_trip_s)
    if net.lease_s is not None and net.lease_s < 4.0 / 3.0 * round_trip_s:
        raise NetConfigError(
            f"lease_s: {net.lease_s} s is below 4/3 of the {round_trip_s} s round trip; "
            f"the session would flap (use >= {lease_for_round_trip(round_trip_s):.2f} s)"
        )
    if net.config_file is None:
        config = zenoh.Config()
    else:
        try:
            config = zenoh.Config.from_file(net.config_file)
        except zenoh.ZError as exc:
            detail = _clean_zenoh_message(str(exc))
            raise NetError(
                f"cannot read zenoh config file {net.config_file}: {detail}", str(exc)
            ) from None
    _insert(config, "mode", net.mode)
    if net.listen or net.config_file is None:
        _insert(config, "listen/endpoints", list(net.listen))
    if net.connect or net.config_file is None:
        _insert(config, "connect/endpoints", list(net.connect))
    _insert(config, "scouting/multicast/enabled", net.multicast_scouting)
    _insert(config, "transport/link/tx/lease", math.ceil(lease_s * 1000.0))
    _insert(config, "connect/retry", _RETRY)
    return config


def _clean_zenoh_message(message: str) -> str:
    """Zenoh's error text without source locations, on one line."""
    message = re.sub(r"\s*at /\S+?\.rs:\d+\.?", "", message)
    return " ".join(message.split()).strip(" .")


_OS_REASONS = {
    "Address already in use": "address in use",
    "Cannot assign requested address": "address not available on this host",
    "Permission denied": "permission denied",
}


def _describe_open_error(net: NetConfig, message: str) -> str:
    """Map Zenoh's error on ``zenoh.open`` to one line naming the endpoint and the cause."""
    clean = _clean_zenoh_message(message)
    bound = re.search(r"listener bound to (\S+?): ", clean)
    if bound:
        reason = next((r for os_text, r in _OS_REASONS.items() if os_text in clean), None)
        reason = reason or clean.split(": ", 1)[-1].strip("[] ")
        return f"cannot listen on {bound[1]}: {reason}"
    secure = re.search(r"Cannot create a new (TLS|QUIC) listener on (\S+?)[.:]?\s+(.*)", clean)
    if secure:
        endpoint = f"{secure[1].lower()}/{secure[2]}"
        reason = secure[3].rstrip(".")
        return (
            f"cannot listen on {endpoint}: {reason[:1].lower()}{reason[1:]} "
            "(TLS keys and certificates come from config_file)"
        )
    if "Unable to connect to any of" in clean:
        return (
            f"cannot connect to {', '.join(net.connect)}: nothing answered "
            f"(a {net.mode} gives up at open; is the router/peer up?)"
        )
    unsupported = re.search(r"not supported for (\S+) protocol", clean)
    if unsupported:
        return f"protocol {unsupported[1]!r} is not supported by this zenoh build"
    endpoints = f"listen={list(net.listen)} connect={list(net.connect)}"
    for text in ("invalid socket address", "invalid port value", "failed to lookup address"):
        if text in clean:
            return f"bad endpoint in {endpoints}: {clean}"
    return f"cannot open zenoh session (mode={net.mode}, {endpoints}): {clean}"


def open_session(net: NetConfig, round_trip_s: float = 0.0) -> zenoh.Session:
    """Open a Zenoh session for ``net``; any Zenoh failure becomes a one-line NetError.

    The session may not be connected yet when this returns (see the module docstring).
    """
    config = build_zenoh_config(net, round_trip_s)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise NetError(_describe_open_error(net, str(exc)), str(exc)) from None


def check_chunk(name: str, value: str) -> None:
    """NetConfigError unless ``value`` can be one chunk of a key expression."""
    if not isinstance(value, str) or not value or _KEY_CHUNK_FORBIDDEN & set(value):
        raise NetConfigError(
            f"{name}: {value!r} must be a non-empty key chunk without any of '/ * $ ? #' or spaces"
        )


def state_key(sid: str, role: str) -> str:
    """Key a node publishes its state on: ``teleop/<sid>/<role>/state``."""
    check_chunk("sid", sid)
    check_chunk("role", role)
    return f"teleop/{sid}/{role}/state"


def net_state_key(sid: str, role: str) -> str:
    """Key the link relay republishes ``role``'s state on: ``teleop/<sid>/net/<role>/state``."""
    check_chunk("sid", sid)
    check_chunk("role", role)
    return f"teleop/{sid}/net/{role}/state"


def alive_key(sid: str, role: str, incarnation: int) -> str:
    """Liveliness token key of a process: ``teleop/<sid>/alive/<role>/<incarnation>``.

    The incarnation (see :func:`common.bilateral.messages.new_incarnation`) tells a restarted
    process
    from its dead predecessor, whose last states may still be in the link.
    """
    check_chunk("sid", sid)
    check_chunk("role", role)
    if isinstance(incarnation, bool) or not isinstance(incarnation, int) or incarnation < 1:
        raise NetConfigError(f"incarnation: {incarnation!r} must be an int >= 1")
    return f"teleop/{sid}/alive/{role}/{incarnation}"


def command_key(sid: str, role: str) -> str:
    """Operator commands to ``role`` (``common.transport.commands``):
    ``teleop/<sid>/cmd/<role>``."""
    check_chunk("sid", sid)
    check_chunk("role", role)
    return f"teleop/{sid}/cmd/{role}"


def declare_state_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Publisher for a control stream: REAL_TIME priority, DROP when congested, express.

    Express skips batching (lower latency); DROP keeps a stale state from blocking the loop.
    Keep the publisher referenced (Zenoh undeclares it when garbage-collected) and wait for
    :func:`wait_matched` before the first put.
    """
    return session.declare_publisher(
        key,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.DROP,
        express=True,
    )


def declare_state_subscriber(
    session: zenoh.Session, key: str, callback: Callable[[zenoh.Sample], None]
) -> zenoh.Subscriber[None]:
    """Subscriber for a control stream: ``callback(sample)`` runs on a Python thread of the
    subscriber's own, which zenoh-python hands each sample to.

    Not Zenoh's receive thread (``handlers.Callback(indirect=False)``): with the publisher in
    another process, calling back there made the receiving 500 Hz loop's tick slower. Keep
    the subscriber referenced and undeclare it from a loop.
    """
    return session.declare_subscriber(key, callback)


def wait_matched(publisher: zenoh.Publisher, timeout_s: float) -> bool:
    """Wait until ``publisher`` has a matching subscriber; False on timeout (s)."""
    matched = threading.Event()

    def on_status(status: zenoh.MatchingStatus) -> None:
        if status.matching:
            matched.set()

    listener = publisher.declare_matching_listener(on_status)
    try:
        # The stub says bool but zenoh 1.10 returns a MatchingStatus object.
        current: Any = publisher.matching_status
        if getattr(current, "matching", current) is True:
            return True
        return matched.wait(timeout_s)
    finally:
        listener.undeclare()


def human_key(sid: str) -> str:
    """The tracked human's skeleton stream (``common.arm.human``): ``teleop/<sid>/human``."""
    check_chunk("sid", sid)
    return f"teleop/{sid}/human"


def put_when_matched(session: zenoh.Session, key: str, payload: bytes, timeout_s: float) -> bool:
    """Publish one ``payload`` on ``key`` once a subscriber matches; False if none within
    ``timeout_s`` (s), and then nothing is sent. For one-off messages such as commands."""
    publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        if not wait_matched(publisher, timeout_s):
            return False
        publisher.put(payload)
        return True
    finally:
        publisher.undeclare()


def declare_alive(
    session: zenoh.Session, sid: str, role: str, incarnation: int | None = None
) -> zenoh.LivelinessToken:
    """Declare this process's liveliness token; it vanishes when undeclared or the session dies.

    ``incarnation`` is the one this process stamps its messages with; None draws a fresh one
    (for processes whose messages carry none, such as the link). Keep the token referenced:
    Zenoh undeclares it as soon as it is garbage-collected.
    """
    inc = new_incarnation() if incarnation is None else incarnation
    return session.liveliness().declare_token(alive_key(sid, role, inc))


class LivelinessWatch:
    """Which roles (and which incarnations of them) of session ``sid`` hold a liveliness token.

    Zenoh reports one PUT when the first token of a key appears and one DELETE when the last
    goes (closed session, undeclared token, or lease expiry). Keys are per incarnation, so a
    restarted process (new token) and its dead predecessor (token gone) are told apart; a
    frozen process whose lease expired comes back with its old incarnation. Keys that are not
    ``<role>/<int >= 1>`` are ignored.
    """

    def __init__(self, session: zenoh.Session, sid: str, history: bool = True) -> None:
        check_chunk("sid", sid)
        self._prefix = f"teleop/{sid}/alive/"
        # role -> incarnations in the order their tokens appeared (dicts keep insertion order)
        self._alive: dict[str, dict[int, None]] = {}
        self._changed = threading.Condition()
        self._closed = False
        self._subscriber = session.liveliness().declare_subscriber(
            self._prefix + "*/*", self._on_sample, history=history
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        role, _, inc_text = str(sample.key_expr)[len(self._prefix) :].partition("/")
        if not inc_text.isdigit() or int(inc_text) < 1:
            return
        inc = int(inc_text)
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.setdefault(role, {})[inc] = None
            else:
                incs = self._alive.get(role, {})
                incs.pop(inc, None)
                if not incs:
                    self._alive.pop(role, None)
            self._changed.notify_all()

    def alive(self) -> set[str]:
        """A copy of the set of roles alive now."""
        with self._changed:
            return set(self._alive)

    def live_incarnation(self, role: str) -> int | None:
        """The incarnation of ``role`` whose token appeared last among those alive, or None."""
        with self._changed:
            incs = self._alive.get(role)
            return next(reversed(incs)) if incs else None

    def wait_for(self, roles: Iterable[str], timeout_s: float) -> bool:
        """Wait until every role in ``roles`` is alive; False if ``timeout_s`` (s) passes first."""
        wanted = set(roles)
        with self._changed:
            return self._changed.wait_for(lambda: wanted <= self._alive.keys(), timeout_s)

    def wait_gone(self, roles: Iterable[str], timeout_s: float) -> bool:
        """Wait until no role in ``roles`` is alive; False if ``timeout_s`` (s) passes first."""
        unwanted = set(roles)
        with self._changed:
            return self._changed.wait_for(lambda: not unwanted & self._alive.keys(), timeout_s)

    def close(self) -> None:
        """Undeclare the subscriber (idempotent; call from a loop, not from a callback)."""
        if not self._closed:
            self._closed = True
            self._subscriber.undeclare()

    def __enter__(self) -> LivelinessWatch:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


_PUT = zenoh.SampleKind.PUT


class Mailbox:
    """Hands samples from a subscriber callback to a control loop without blocking the callback.

    Holds at most ``maxlen`` samples; when full, the oldest is dropped (a control loop wants the
    newest state) and counted in ``dropped_overflow``. Receive times come from ``clock`` (s,
    monotonic by default), taken first thing in the callback (:func:`declare_state_subscriber`).
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        maxlen: int = 1024,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (isinstance(maxlen, int) and maxlen >= 1):
            raise NetConfigError(f"maxlen: {maxlen!r} must be an int >= 1")
        self._queue: collections.deque[tuple[bytes, float]] = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self._clock = clock
        self.received = 0
        self.dropped_overflow = 0
        self._closed = False
        self._subscriber = declare_state_subscriber(session, key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        received_at = self._clock()
        if sample.kind != _PUT:
            return
        payload = sample.payload.to_bytes()
        with self._lock:
            self.received += 1
            if len(self._queue) == self._queue.maxlen:
                self.dropped_overflow += 1
            self._queue.append((payload, received_at))

    def drain(self) -> list[tuple[bytes, float]]:
        """Take every waiting ``(payload, receive time [s])``, oldest first."""
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
        return items

    def close(self) -> None:
        """Undeclare the subscriber (idempotent; call from a loop, not from a callback)."""
        if not self._closed:
            self._closed = True
            self._subscriber.undeclare()

    def __enter__(self) -> Mailbox:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind port 0, read it, close).

    Another process may take it before it is used again; callers retry on "address in use".
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port
