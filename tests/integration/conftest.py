"""Shared fixtures of the integration tests: the ``teleop`` CLI as real child processes.

Each command runs as ``python -m common.app.cli ...`` in the test's ``tmp_path``, in its own
session (process group), with stdout and stderr going to files (a pipe nobody reads could
fill and stall a long run). On teardown whatever is still running is killed: the process
group of each command and, because ``teleop run`` starts its children in sessions of their
own, the process group of each of its descendants too.

``node_rig`` starts master, slave and link one by one (``NodeRig``), for tests that freeze,
kill, restart or partition them one at a time.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.app.launcher import teleop_command
from zenoh_teleop.common.record.telemetry import TelemetryFormatError, TelemetryLog, read_telemetry
from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.transport.net import free_tcp_port
from zenoh_teleop.netem.tcp_proxy import send_control

# pybullet prints these on stdout/stderr when imported; they are not the CLI's own output.
PYBULLET_BANNER_PREFIXES = ("pybullet build time", "argv[0]=")


def child_pids(pid: int, live_only: bool = False) -> list[int]:
    """Direct children of ``pid``, from ``/proc/<n>/stat`` (no psutil here); ``live_only``
    leaves zombies out."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:  # the process ended while we looked
            continue
        # fields after "(comm)": state, ppid, ...; comm itself may hold spaces or parentheses
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[1]) == pid and not (live_only and fields[0] == "Z"):
            found.append(int(entry.name))
    return sorted(found)


def descendant_pids(pid: int) -> list[int]:
    """Children, grandchildren, ... of ``pid``."""
    out: list[int] = []
    todo = child_pids(pid)
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(child_pids(p))
    return out


def cmdline(pid: int) -> list[str]:
    """argv of a live process ([] if it is gone)."""
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return []
    return [a.decode(errors="replace") for a in raw.split(b"\0") if a]


def is_running(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


class ProcessTable:
    """The /proc helpers above for test modules (conftest itself is not importable)."""

    @staticmethod
    def live_children(pid: int) -> list[int]:
        return child_pids(pid, live_only=True)

    @staticmethod
    def is_running(pid: int) -> bool:
        return is_running(pid)

    @staticmethod
    def descendants(pid: int) -> list[int]:
        return descendant_pids(pid)


@pytest.fixture
def proc_table() -> ProcessTable:
    return ProcessTable()


def cli_lines(text: str) -> list[str]:
    """Non-empty lines of a CLI stream, pybullet's import banner left out."""
    return [
        line
        for line in text.splitlines()
        if line.strip() and not line.startswith(PYBULLET_BANNER_PREFIXES)
    ]


class CliProcess:
    """One running ``teleop`` command; stdout/stderr are files read back on demand."""

    def __init__(self, args: list[str], cwd: Path, name: str) -> None:
        self.args = args
        self.stdout_path = cwd / f"{name}.stdout"
        self.stderr_path = cwd / f"{name}.stderr"
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            self.popen = subprocess.Popen(
                [*teleop_command(), *args],
                cwd=cwd,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                start_new_session=True,
            )

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()

    def wait(self, timeout_s: float) -> int:
        """Exit status; fails the test (not hangs) if the command outlives ``timeout_s``."""
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"`teleop {' '.join(self.args)}` still running after {timeout_s} s")

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def stderr_lines(self) -> list[str]:
        """Non-empty stderr lines without pybullet's banner."""
        return cli_lines(self.stderr())

    def children(self) -> dict[int, list[str]]:
        """Live direct children of the command: pid -> argv."""
        return {p: cmdline(p) for p in child_pids(self.pid) if is_running(p)}

    def kill_tree(self) -> None:
        """SIGKILL this command's process group and every descendant's group."""
        if self.popen.poll() is not None:
            return
        groups = {self.pid}
        for p in descendant_pids(self.pid):
            with contextlib.suppress(ProcessLookupError):  # it ended meanwhile
                groups.add(os.getpgid(p))
        groups.discard(os.getpgrp())  # never pytest's own group
        for group in groups:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(group, signal.SIGKILL)
        self.popen.wait()


class TeleopCli:
    """Starts ``teleop`` commands in ``cwd`` and cleans up after them."""

    def __init__(self, cwd: Path) -> None:
        self.cwd = cwd
        self._started: list[CliProcess] = []

    def start(self, *args: str) -> CliProcess:
        proc = CliProcess(list(args), self.cwd, f"cli{len(self._started)}")
        self._started.append(proc)
        return proc

    def run(self, *args: str, timeout_s: float) -> CliProcess:
        """Start a command and wait for it to exit (``returncode`` on ``.popen``)."""
        proc = self.start(*args)
        proc.wait(timeout_s)
        return proc

    def close(self) -> None:
        for proc in self._started:
            proc.kill_tree()


@pytest.fixture
def teleop_cli(tmp_path: Path) -> Iterator[TeleopCli]:
    """Runs ``teleop`` commands in ``tmp_path``; kills leftovers on teardown."""
    cli = TeleopCli(tmp_path)
    try:
        yield cli
    finally:
        cli.close()


# --- master, slave and link started one by one, to be frozen, killed and restarted ----------


class NodeRig:
    """Master, slave and link of one session as separate ``teleop`` processes on loopback.

    Started like ``teleop run`` starts them (explicit endpoints, peer mode, full mesh, no
    multicast), but one by one through :class:`TeleopCli`, so a test can freeze, kill and
    restart each. ``topology="relay"``: the link is the Zenoh relay (master listens; slave
    listens and connects to master; link listens and connects to both). ``topology="proxy"``:
    the nodes run ``--direct`` and the master (a client) reaches the slave only through
    ``teleop link --tcp``, whose control port takes ``blackhole on|off``.

    Each start of a role writes to its own run folder ``<role><n>`` (the first start is
    ``<role>0``), so a restart never overwrites the telemetry of the process it replaces.
    """

    def __init__(
        self,
        cli: TeleopCli,
        sid: str,
        scenario_args: tuple[str, ...],
        topology: str,
        role_args: dict[str, tuple[str, ...]] | None = None,
    ) -> None:
        if topology not in ("relay", "proxy"):
            raise ValueError(f"topology={topology!r}: must be 'relay' or 'proxy'")
        self.cli = cli
        self.sid = sid
        self.scenario_args = scenario_args
        self.role_args = dict(role_args or {})
        self.topology = topology
        self.ports = {role: free_tcp_port() for role in ("master", "slave", "link")}
        self.procs: dict[str, CliProcess] = {}
        self.outs: dict[str, list[Path]] = {"master": [], "slave": [], "link": []}
        self.proxy_port: int | None = None
        self.control_port: int | None = None

    def endpoint(self, role: str) -> str:
        """The Zenoh endpoint ``role`` listens on (the relay topology)."""
        return f"tcp/127.0.0.1:{self.ports[role]}"

    def _args(self, role: str, out: str) -> list[str]:
        base = [role, *self.scenario_args, *self.role_args.get(role, ())]
        base += ["--sid", self.sid, "--out", out]
        if self.topology == "relay":
            connect = {"master": [], "slave": ["master"], "link": ["master", "slave"]}[role]
            args = [*base, "--listen", self.endpoint(role)]
            return args + [a for peer in connect for a in ("--connect", self.endpoint(peer))]
        if role == "slave":
            return [*base, "--direct", "--listen", self.endpoint("slave")]
        if role == "link":
            route = f"127.0.0.1:0=127.0.0.1:{self.ports['slave']}"
            return [*base, "--tcp", route, "--tcp-control", "0"]
        assert self.proxy_port is not None, "start the link (proxy) before the master"
        proxy = f"tcp/127.0.0.1:{self.proxy_port}"
        return [*base, "--direct", "--mode", "client", "--connect", proxy]

    def start(self, role: str, *extra_args: str) -> CliProcess:
        """Start (or restart) ``role`` in a fresh run folder, ``extra_args`` appended."""
        out = f"{role}{len(self.outs[role])}"
        self.outs[role].append(self.cli.cwd / out)
        proc = self.cli.start(*self._args(role, out), *extra_args)
        self.procs[role] = proc
        return proc

    def start_all(self, timeout_s: float = 30.0) -> None:
        """All three roles, in an order that lets each connect at its first attempt."""
        if self.topology == "relay":
            for role in ("master", "slave", "link"):
                self.start(role)
            return
        self.start("slave")
        wait_until(lambda: _port_open(self.ports["slave"]), timeout_s, "the slave's listener")
        link = self.start("link")
        ready = "teleop link: TCP proxy listening on "

        def proxy_ready() -> bool:
            assert link.poll() is None, ("link exited", link.stderr()[-2000:])
            return any(line.startswith(ready) for line in link.stdout().splitlines())

        wait_until(proxy_ready, timeout_s, "the TCP proxy's ports")
        line = next(x for x in link.stdout().splitlines() if x.startswith(ready))
        proxy, control = line[len(ready) :].split(", control port ")
        self.proxy_port, self.control_port = int(proxy), int(control)
        self.start("master")

    def blackhole(self, on: bool) -> None:
        """Partition (True) or heal (False) the proxied link."""
        assert self.control_port is not None, "blackhole needs topology='proxy'"
        send_control(self.control_port, "blackhole on" if on else "blackhole off")

    def signal(self, role: str, sig: signal.Signals) -> float:
        """Send ``sig`` to the current ``role`` process's group; returns the wall time (s)."""
        t = time.time()
        os.killpg(self.procs[role].pid, sig)
        return t

    def log(self, role: str, start: int = -1) -> TelemetryLog | None:
        """Telemetry of one start of a node so far (None while its file has no header)."""
        if not self.outs[role]:
            return None
        path = self.outs[role][start] / "telemetry" / f"{role}.msgpack"
        try:
            log = read_telemetry(path)
        except (OSError, TelemetryFormatError):
            return None
        return log if log.header and "mode" in log.columns else None

    def engaged_for(self, role: str, seconds: float, after_wall: float = -math.inf) -> bool:
        """True if ``role``'s rows so far end in ``seconds`` (s) of ``engaged``, counted from
        ``after_wall`` (a ``time.time()`` value) at the earliest."""
        log = self.log(role)
        if log is None or log.n_rows == 0:
            return False
        mode, wall = log.columns["mode"], log.columns["wall"]
        not_engaged = np.flatnonzero(mode != "engaged")
        first = int(not_engaged[-1]) + 1 if not_engaged.size else 0
        if first >= len(wall):
            return False
        return bool(wall[-1] - max(float(wall[first]), after_wall) >= seconds)

    def wait_engaged(self, seconds: float, timeout_s: float, after: float = -math.inf) -> None:
        """Wait until master and slave have both been engaged for ``seconds`` since ``after``;
        fails the test if a process exits or ``timeout_s`` passes first."""

        def both() -> bool:
            self.assert_running("master", "slave", "link")
            return all(self.engaged_for(role, seconds, after) for role in ("master", "slave"))

        wait_until(both, timeout_s, f"master and slave engaged for {seconds} s")

    def report(self, role: str, start: int = -1) -> dict[str, Any]:
        """``telemetry/<role>.json`` of one start ({} if not written)."""
        path = self.outs[role][start] / "telemetry" / f"{role}.json"
        try:
            data: dict[str, Any] = json.loads(path.read_text())
        except (OSError, ValueError):
            return {}
        return data

    def assert_running(self, *roles: str) -> None:
        for role in roles:
            proc = self.procs[role]
            rc = proc.poll()
            assert rc is None, (f"{role} exited with {rc}", proc.stderr()[-3000:])

    def stop_all(self, timeout_s: float = 20.0) -> dict[str, int]:
        """SIGTERM slave, master and link, each once the one before has exited; returns their
        exit codes (fails the test on a hang).

        The slave goes first so that its log and report end before its peer's death could put
        it into ``hold``.
        """
        codes = {}
        for role in ("slave", "master", "link"):
            proc = self.procs.get(role)
            if proc is None:
                continue
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
            codes[role] = proc.wait(timeout_s)
        return codes


def _port_open(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.5)
        return sock.connect_ex(("127.0.0.1", port)) == 0


class RigFactory:
    """Builds :class:`NodeRig` instances whose processes the fixture cleans up."""

    def __init__(self, cli: TeleopCli) -> None:
        self.cli = cli
        self._count = 0

    def __call__(
        self,
        scenario_args: tuple[str, ...],
        topology: str = "relay",
        role_args: dict[str, tuple[str, ...]] | None = None,
    ) -> NodeRig:
        """``role_args``: arguments for one role only (e.g. its own ``--set`` overrides)."""
        self._count += 1
        sid = f"rig{self._count}x{secrets.token_hex(4)}"
        return NodeRig(self.cli, sid, scenario_args, topology, role_args)


@pytest.fixture
def node_rig(teleop_cli: TeleopCli) -> RigFactory:
    """``node_rig(scenario_args, topology)`` -> a :class:`NodeRig`; leftovers killed on teardown."""
    return RigFactory(teleop_cli)
