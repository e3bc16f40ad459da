"""wait_until: true as soon as the condition holds, False or TimeoutError at the deadline."""

from __future__ import annotations

import time

import pytest

from zenoh_teleop.common.runtime.waiting import wait_until


def test_returns_true_once_the_condition_holds() -> None:
    calls = iter([False, False, True])
    assert wait_until(lambda: next(calls), timeout_s=5.0, poll_s=0.0)


def test_returns_false_at_the_deadline_without_what() -> None:
    started = time.monotonic()
    assert wait_until(lambda: False, timeout_s=0.05, poll_s=0.01) is False
    assert time.monotonic() - started >= 0.05


def test_raises_naming_what_it_waited_for() -> None:
    with pytest.raises(TimeoutError, match="waiting for the peer"):
        wait_until(lambda: False, timeout_s=0.01, what="the peer", poll_s=0.001)
