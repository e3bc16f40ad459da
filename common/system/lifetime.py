"""Process lifetime: no process of a run outlives the process that started it (issue 14).

- :class:`StopSignals` turns SIGTERM and SIGHUP (what ``timeout``, systemd, ``docker stop``
  and a closed terminal send) into :class:`Terminated`, a ``KeyboardInterrupt``, in the main
  thread of ``teleop run``: the launcher stops its children and writes the summary exactly as
  for Ctrl-C.
- :func:`die_with_parent` is called first thing in every child (node, link, human tracker,
  camera worker). On Linux it asks the kernel for ``PR_SET_PDEATHSIG`` (SIGTERM when the
  parent dies, even by SIGKILL) and, because the parent may already be gone before that
  call, compares ``os.getppid()`` with the pid the parent passed. On every OS a daemon thread
  also polls the parent every :data:`PARENT_POLL_S`; when it has gone it sends SIGTERM to
  this process (a clean stop: telemetry closed, report written) and, if the process is still
  alive :data:`GRACE_S` later, ends it with ``os._exit``.

The parent's pid travels in the environment variable :data:`PARENT_ENV` (set by the launcher
for its children; a camera worker gets it as an argument).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from types import FrameType
from typing import Any

PARENT_ENV = "TELEOP_PARENT_PID"
PARENT_POLL_S = 0.5
# A clean stop takes 0.3-2.4 s (nodes, link; a loaded 2-core machine); one that hangs is
# ended so that detection (<= PARENT_POLL_S) plus this stays within issue 14's bound: nothing
# alive 5 s after kill -9. (The hang seen, a repeated SIGTERM deadlocking the stop flag's
# handler, is fixed in StopFlag; this bounds whatever else may hang.)
GRACE_S = 3.5
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP received; handled wherever Ctrl-C is."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


def interrupt_reason(exc: KeyboardInterrupt) -> str:
    """The ``aborted`` line of a summary for an interrupt."""
    if isinstance(exc, Terminated):
        return f"stopped by {exc.signal_name}"
    return "interrupted by the user (Ctrl-C)"


class StopSignals:
    """SIGTERM/SIGHUP raise :class:`Terminated` in the main thread inside ``with``.

    Leaving the block ignores them (a second signal must not cut the stopping of children
    and the writing of the summary short) until :meth:`restore` puts the old handlers back.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._raise)
        return self

    def __exit__(self, *_exc: object) -> None:
        for sig in self._previous:
            signal.signal(sig, signal.SIG_IGN)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    @staticmethod
    def _raise(signum: int, _frame: FrameType | None) -> None:
        raise Terminated(signal.Signals(signum).name)


STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM, signal.SIGHUP})


@contextlib.contextmanager
def deferred_stop_signals() -> Iterator[None]:
    """Ctrl-C, SIGTERM and SIGHUP wait until the block ends, then act as usual.

    For short work that must not be cut in half (writing a run's summary). Main thread only;
    elsewhere the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []  # a thread mask would not do: Zenoh's threads would take them
    previous = {sig: signal.signal(sig, lambda n, _f: pending.append(n)) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            if handler is not None:
                signal.signal(sig, handler)
        if pending:
            signal.raise_signal(pending[0])  # now handled as it would have been


def parent_pid_from_env() -> int | None:
    """The pid the launcher put in :data:`PARENT_ENV` (None if absent or not a pid)."""
    text = os.environ.get(PARENT_ENV, "")
    return int(text) if text.isdigit() and int(text) > 1 else None


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """Linux ``prctl(PR_SET_PDEATHSIG, sig)``; False where it is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return bool(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False


def die_with_parent(parent_pid: int | None, poll_s: float = PARENT_POLL_S) -> bool:
    """End this process when ``parent_pid`` dies (see the module doc); False if no parent."""
    if parent_pid is None:
        return False
    set_parent_death_signal(signal.SIGTERM)
    if os.getppid() != parent_pid:  # died before the prctl: nobody will signal us
        _stop_self()
    thread = threading.Thread(
        target=_watch_parent, args=(parent_pid, poll_s), name="parent-watch", daemon=True
    )
    thread.start()
    return True


def _watch_parent(parent_pid: int, poll_s: float) -> None:
    while os.getppid() == parent_pid:
        time.sleep(poll_s)  # a poll period, not a wait for a condition
    _stop_self()


def _stop_self() -> None:
    """SIGTERM to this process now, and ``os._exit`` after :data:`GRACE_S` if still alive."""
    with contextlib.suppress(OSError):
        os.kill(os.getpid(), signal.SIGTERM)
    timer = threading.Timer(GRACE_S, os._exit, args=(143,))
    timer.daemon = True
    timer.start()
