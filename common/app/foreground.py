"""``teleop run --operator``: the operator device loop in the foreground of a distributed run.

The launcher has started master, slave and link; :func:`run_foreground` waits until all are
alive (liveliness tokens), then runs the operator loop in this process (its terminal) while a
watcher thread sets ``stop`` as soon as any child exits. It returns why the run aborted ('' if
the operator quit or the nodes completed their duration), and the launcher stops everything.
"""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path
from typing import Any


def run_foreground(
    foreground: Any,
    session: Any,
    sid: str,
    procs: dict[str, subprocess.Popen[bytes]],
    watch: Any,
    out: Path,
    startup_timeout_s: float,
) -> str:
    deadline = time.monotonic() + startup_timeout_s
    while not watch.wait_for(procs, 0.2):
        dead = {role: p.poll() for role, p in procs.items() if p.poll() is not None}
        if dead:
            role, rc = next(iter(dead.items()))
            return f"{role} process died (exit code {rc}) — see {out / 'logs' / (role + '.log')}"
        if time.monotonic() > deadline:
            return f"processes not ready after {startup_timeout_s:.0f} s"
    stop = threading.Event()
    ended: dict[str, int] = {}

    def watcher() -> None:
        while not stop.is_set():
            for role, p in procs.items():
                rc = p.poll()
                if rc is not None:
                    ended[role] = rc
                    stop.set()
                    return
            stop.wait(0.1)

    thread = threading.Thread(target=watcher, name="children", daemon=True)
    thread.start()
    try:
        foreground(session, sid, stop)
    finally:
        stop.set()
        thread.join(1.0)
    for role, rc in ended.items():
        if rc != 0 or role not in ("master", "slave"):
            return f"{role} process died (exit code {rc}) — see {out / 'logs' / (role + '.log')}"
    return ""
