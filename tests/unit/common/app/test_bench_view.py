"""``teleop bench --view`` kills the process group of each run on every way out."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from zenoh_teleop.common.app import bench_view

_FAKE_RUN = """
import subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
open(sys.argv[1], "w").write(f"{child.pid}\\n")
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie (not yet reaped by init) is dead
        return f.read().split()[2] != "Z"


def test_an_interrupt_kills_the_run_and_its_children(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pids = tmp_path / "pids"
    script = tmp_path / "fake_run.py"
    script.write_text(_FAKE_RUN)
    monkeypatch.setattr(bench_view, "teleop_command", lambda: [sys.executable, str(script), pids])
    real_wait = subprocess.Popen.wait
    interrupted: list[int] = []

    def wait(self: subprocess.Popen[bytes], timeout: float | None = None) -> int:
        if not interrupted:  # the first wait for the run: Ctrl-C once it has a child
            deadline = time.monotonic() + 30
            while not (pids.exists() and pids.read_text().endswith("\n")):
                assert time.monotonic() < deadline
                time.sleep(0.05)
            interrupted.append(self.pid)
            raise KeyboardInterrupt
        return real_wait(self, timeout)

    monkeypatch.setattr(subprocess.Popen, "wait", wait)
    with pytest.raises(KeyboardInterrupt):
        bench_view.bench_view(1.0)
    child = int(pids.read_text())
    deadline = time.monotonic() + 10
    while (_alive(interrupted[0]) or _alive(child)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(interrupted[0]) and not _alive(child)
