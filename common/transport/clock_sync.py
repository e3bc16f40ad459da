"""Clock offset to the peer over Zenoh: NTP-style exchanges on ``teleop/<sid>/clock/<role>``.

Every node answers queries on its own key (:class:`ClockServer`: a queryable whose callback
stamps receive and reply times with the node's wall clock and replies at once) and asks its
peer's key a few times a second from a background thread (:class:`ClockSync`), outside the
control tick. Each answered query is one four-timestamp exchange for
:class:`common.math.clock_offset.ClockOffsetEstimator`; :meth:`ClockSync.estimate` is what the
node reports (the peer's clock minus ours, s, with its uncertainty bound).

Wire: the query's payload is ``t1`` as one little-endian float64 (8 bytes); the reply's is
``t1, t2, t3`` (24 bytes). A reply of another size, or whose ``t1`` is not the one asked with,
is counted in ``bad_replies`` and dropped. Times are wall-clock seconds (``time.time()`` plus
the process's test offset, see :func:`clock_offset_from_env`).
"""

from __future__ import annotations

import math
import os
import struct
import threading
from collections.abc import Callable

import zenoh

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.clock_offset import ClockOffsetEstimator, OffsetEstimate

CLOCK_OFFSET_ENV = "TELEOP_TEST_CLOCK_OFFSET_S"  # test only: shifts this process's wall clock
MAX_TEST_OFFSET_S = 3600.0
QUERY_HZ = 4.0
QUERY_TIMEOUT_S = 1.0
CLOSE_WAIT_S = 0.1  # how long close() waits for the thread (it ends at once between queries)
_QUERY = struct.Struct("<d")
_REPLY = struct.Struct("<ddd")


def clock_key(sid: str, role: str) -> str:
    """The key ``role`` answers clock queries on."""
    return f"teleop/{sid}/clock/{role}"


def clock_offset_from_env(environ: dict[str, str] | None = None) -> float:
    """The artificial offset (s) of this process's wall clock (``TELEOP_TEST_CLOCK_OFFSET_S``).

    Test only: it moves every wall time the node stamps and reads, as if its host's clock
    were off by that much. A value that is not a number in [-3600, 3600] is a ConfigError
    naming the variable and the range.
    """
    text = (os.environ if environ is None else environ).get(CLOCK_OFFSET_ENV, "")
    if not text:
        return 0.0
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and abs(value) <= MAX_TEST_OFFSET_S):
        raise ConfigError(
            f"{CLOCK_OFFSET_ENV}={text!r}: must be a number of seconds in "
            f"[-{MAX_TEST_OFFSET_S:g}, {MAX_TEST_OFFSET_S:g}]"
        )
    return value


class ClockServer:
    """Answers clock queries on ``clock_key(sid, role)`` from Zenoh's callback thread."""

    def __init__(
        self, session: zenoh.Session, sid: str, role: str, wall: Callable[[], float]
    ) -> None:
        self._wall = wall
        self.answered = 0
        self.bad_queries = 0
        self._queryable = session.declare_queryable(clock_key(sid, role), self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        t2 = self._wall()
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if len(payload) != _QUERY.size:
            self.bad_queries += 1
            return
        (t1,) = _QUERY.unpack(payload)
        query.reply(query.key_expr, _REPLY.pack(t1, t2, self._wall()))
        self.answered += 1

    def close(self) -> None:
        self._queryable.undeclare()


class ClockSync:
    """Asks the peer's clock :data:`QUERY_HZ` times a second in a daemon thread."""

    def __init__(
        self,
        session: zenoh.Session,
        sid: str,
        peer_role: str,
        wall: Callable[[], float],
        rate_hz: float = QUERY_HZ,
    ) -> None:
        self._session = session
        self._key = clock_key(sid, peer_role)
        self._wall = wall
        self._period_s = 1.0 / rate_hz
        self._lock = threading.Lock()
        self._estimator = ClockOffsetEstimator()
        self.queries = 0
        self.bad_replies = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="clock-sync", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            t1 = self._wall()
            self.queries += 1
            try:
                replies = self._session.get(
                    self._key, payload=_QUERY.pack(t1), timeout=QUERY_TIMEOUT_S
                )
                for reply in replies:
                    t4 = self._wall()
                    if reply.ok is not None:
                        self._take(t1, reply.ok.payload.to_bytes(), t4)
            except zenoh.ZError:
                if self._stop.is_set():  # the session closed under us
                    return

    def _take(self, t1: float, payload: bytes, t4: float) -> None:
        if len(payload) != _REPLY.size:
            self.bad_replies += 1
            return
        echo, t2, t3 = _REPLY.unpack(payload)
        if echo != t1:
            self.bad_replies += 1
            return
        with self._lock:
            self._estimator.add(t1, t2, t3, t4)

    def estimate(self) -> OffsetEstimate | None:
        """The peer's clock minus ours (s) ± uncertainty, or None before a first exchange."""
        with self._lock:
            return self._estimator.estimate()

    def report(self) -> dict[str, object]:
        """For ``telemetry/<role>.json``: the estimate in ms and the exchange counts."""
        est = self.estimate()
        with self._lock:
            refused = self._estimator.refused
        return {
            "offset_ms": None if est is None else est.offset_s * 1e3,
            "uncertainty_ms": None if est is None else est.uncertainty_s * 1e3,
            "exchanges": 0 if est is None else est.samples,
            "queries": self.queries,
            "refused": refused,
            "bad_replies": self.bad_replies,
        }

    def close(self) -> None:
        """Ask the thread to stop (before the session closes).

        A query in flight is not waited for: when the peer is gone (a run stopping) it would
        hold the stop for its whole timeout; the session's close ends it, and the daemon
        thread then returns."""
        self._stop.set()
        self._thread.join(timeout=CLOSE_WAIT_S)
