"""Waiting on a condition with a deadline (never a fixed sleep): processes, peers, files."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(
    condition: Callable[[], object],
    timeout_s: float,
    what: str | None = None,
    poll_s: float = 0.01,
) -> bool:
    """Poll ``condition`` every ``poll_s`` (s) until it is true or ``timeout_s`` (s) passes.

    Returns True as soon as it holds (it is checked once more at the deadline). At the
    deadline it returns False, or, if ``what`` names the awaited thing, raises TimeoutError
    ``"timed out after <timeout_s> s waiting for <what>"``.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        if condition():
            return True
        if time.monotonic() >= deadline:
            if what is not None:
                raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")
            return False
        time.sleep(poll_s)
