"""common.system.lifetime: SIGTERM/SIGHUP as an interrupt; a child dies with its parent (issue
14)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.system.lifetime import (
    StopSignals,
    Terminated,
    deferred_stop_signals,
    interrupt_reason,
)

REPO = Path(__file__).resolve().parents[3]

# an intermediate parent that starts a child calling die_with_parent, prints its pid, waits;
# the child shares its stdout and says "ready" once armed
_PARENT = """
import subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", *sys.argv[1:]], start_new_session=True)
print(child.pid, flush=True)
time.sleep(600)
"""
_CHILD = """
import os, signal, sys, time
from zenoh_teleop.common.system.lifetime import die_with_parent
die_with_parent(os.getppid(), poll_s=0.1)
if sys.argv[1:] == ["hang"]:  # a clean stop that never ends: SIGTERM does nothing
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
print("ready", flush=True)
time.sleep(600)
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_stop_signals_raise_terminated_then_are_ignored_until_restored(
    sig: signal.Signals,
) -> None:
    previous = signal.getsignal(sig)
    stop = StopSignals()
    with pytest.raises(Terminated) as info, stop:
        os.kill(os.getpid(), sig)
        time.sleep(5)  # the handler raises before this ends
    assert interrupt_reason(info.value) == f"stopped by {sig.name}"
    assert signal.getsignal(sig) == signal.SIG_IGN  # cleanup cannot be cut short
    stop.restore()
    assert signal.getsignal(sig) == previous


def test_ctrl_c_reason() -> None:
    assert interrupt_reason(KeyboardInterrupt()) == "interrupted by the user (Ctrl-C)"


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("stop", ["clean", "hang"])
def test_a_child_dies_when_its_parent_is_killed_with_9(stop: str) -> None:
    """Within issue 14's 5 s, also when its clean stop hangs (ended GRACE_S after)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    argv = [sys.executable, "-c", _PARENT, _CHILD, *([] if stop == "clean" else [stop])]
    parent = subprocess.Popen(argv, stdout=subprocess.PIPE, env=env)
    child = None
    try:
        assert parent.stdout is not None
        child = pid = int(parent.stdout.readline())
        assert parent.stdout.readline().strip() == b"ready"  # the child armed its watch
        parent.kill()
        parent.wait()
        killed = time.monotonic()
        gone = wait_until(lambda: not _alive(pid), 5.0, poll_s=0.05)
        assert gone, "the child outlived its parent's kill -9 by 5 s"
        print(f"{stop}: gone {time.monotonic() - killed:.2f} s after the kill")
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        if child is not None and _alive(child):  # its own session: not the parent's group
            os.kill(child, signal.SIGKILL)


def test_deferred_stop_signals_act_when_the_block_ends() -> None:
    done = []
    stops = StopSignals()
    try:
        with stops, pytest.raises(Terminated), deferred_stop_signals():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)  # a signal that is not deferred would be raised here
            done.append("whole")
    finally:
        stops.restore()  # leaving the block ignores SIGTERM until then (children inherit it)
    assert done == ["whole"]
