"""common.runtime.realtime.StopFlag: SIGINT/SIGTERM set it; a repeated signal cannot deadlock."""

from __future__ import annotations

import signal
import threading

from zenoh_teleop.common.runtime.realtime import StopFlag


def test_a_signal_sets_the_flag_and_names_itself() -> None:
    stop = StopFlag()
    stop._handler(signal.SIGTERM, None)
    assert stop.is_set() and stop.signal_name == "SIGTERM"
    stop._handler(signal.SIGINT, None)
    assert stop.signal_name == "SIGTERM"  # the first signal is why it stopped


def test_a_second_signal_inside_the_first_handlers_set_returns_at_once() -> None:
    """A second SIGTERM arriving while the first handler is inside ``Event.set`` runs the
    handler again in the same thread, with the Event's lock held; it must not wait on that
    lock (seen: ``teleop link`` deadlocked after its launcher's kill -9, ended only by the
    parent-watch's ``os._exit``)."""
    stop = StopFlag()
    real_set = stop.set

    def set_with_a_second_signal() -> None:
        with stop._cond:  # the lock Event.set holds (CPython's threading.Event)
            stop._handler(signal.SIGTERM, None)
        real_set()

    stop.set = set_with_a_second_signal  # type: ignore[method-assign]
    thread = threading.Thread(target=stop._handler, args=(signal.SIGTERM, None), daemon=True)
    thread.start()
    thread.join(2.0)
    assert not thread.is_alive(), "the second handler waited on the Event's own lock"
    assert stop.is_set() and stop.signal_name == "SIGTERM"
