"""Network hosts on one Linux machine: one network namespace per host, veth pairs to a bridge.

:class:`NetnsTopology` makes, for hosts ``h1 .. hn`` of a run:

* a *switch* namespace ``<tag>-sw`` holding the bridge ``br0`` (up, no address);
* per host a namespace ``<tag>-<host>`` with loopback up and ``eth0``, one end of a veth pair
  whose other end (``p<i>`` in the switch namespace) is a port of ``br0``;
* addresses from :data:`SUBNET` (``10.231.0.0/24``, host ``i`` gets ``10.231.0.(10 + i)``),
  which exists only inside these namespaces: nothing is created in the root namespace, so the
  machine's own interfaces, routes and firewall are never touched, and two topologies (their
  own switches) never see each other's addresses.

``tag`` is ``zt<pid>x<hex>``: unique per run, and the pid lets a later topology delete what a
crashed one (SIGKILL) left behind (:func:`remove_stale`). :meth:`NetnsTopology.close` deletes
every namespace it made (a namespace's veth ends go with it); the processes inside are the
caller's to stop first (``ip netns exec`` execs in place, so a child's pid is the process's).

Without Linux, root or ``ip netns``, :func:`netns_available` says why in one line.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import secrets
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence

from zenoh_teleop.common.system.commands import Runner, first_line, run_command

SUBNET = "10.231.0.0/24"  # private (RFC 1918) and only inside the namespaces of a topology
PREFIX_LEN = 24
FIRST_HOST = 10
HOST_DEV = "eth0"
BRIDGE = "br0"
_TAG_RE = re.compile(r"^zt(\d+)x[0-9a-f]+-")
_HOST_RE = re.compile(r"^[a-z][a-z0-9]{0,7}$")
_CLONE_NEWNET = 0x40000000  # linux/sched.h


class NetnsError(RuntimeError):
    """Building or changing a topology failed; ``str()`` names the command and ip's message."""


def netns_available(
    runner: Runner = run_command,
    *,
    is_root: Callable[[], bool] = lambda: os.geteuid() == 0,
    which: Callable[[str], str | None] = shutil.which,
    platform: str = sys.platform,
) -> tuple[bool, str]:
    """``(True, "network namespaces available")`` or ``(False, "... unavailable: <why>")``.

    Checks Linux, root (``ip netns`` needs CAP_SYS_ADMIN and CAP_NET_ADMIN), ``ip`` on PATH and
    that a throwaway namespace can be made and deleted. The keyword arguments are for tests.
    """

    def unavailable(reason: str) -> tuple[bool, str]:
        return False, f"network namespaces unavailable: {reason}"

    if not platform.startswith("linux"):
        return unavailable(f"not Linux (platform {platform!r})")
    if not is_root():
        return unavailable("not root (ip netns needs CAP_SYS_ADMIN and CAP_NET_ADMIN)")
    if which("ip") is None:
        return unavailable("'ip' not found on PATH (Debian package iproute2)")
    probe = f"zt{os.getpid()}x{secrets.token_hex(3)}-probe"
    try:
        made = runner(["ip", "netns", "add", probe])
    except (OSError, subprocess.SubprocessError) as exc:
        return unavailable(f"cannot run ip: {exc}")
    if made.returncode != 0:
        return unavailable(f"cannot create a network namespace ({first_line(made.stderr)})")
    runner(["ip", "netns", "delete", probe])
    return True, "network namespaces available"


def list_netns(runner: Runner = run_command) -> list[str]:
    """Names of the machine's named network namespaces (``ip netns list``)."""
    result = runner(["ip", "netns", "list"])
    return [line.split()[0] for line in result.stdout.splitlines() if line.strip()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(
    runner: Runner = run_command, alive: Callable[[int], bool] = _pid_alive
) -> list[str]:
    """Delete the namespaces of topologies whose process is gone; returns their names."""
    stale = []
    for name in list_netns(runner):
        match = _TAG_RE.match(name)
        if match and not alive(int(match.group(1))):
            runner(["ip", "netns", "delete", name])
            stale.append(name)
    return stale


def host_address(index: int) -> str:
    """The address of host number ``index`` (0-based) in :data:`SUBNET`."""
    if not 0 <= index < 240:
        raise ValueError(f"index={index}: a topology holds at most 240 hosts")
    return f"10.231.0.{FIRST_HOST + index}"


def setup_commands(tag: str, hosts: Sequence[str]) -> list[list[str]]:
    """Every ``ip`` command that builds the topology of ``hosts`` under ``tag`` (pure)."""
    switch = f"{tag}-sw"
    commands = [
        ["ip", "netns", "add", switch],
        ["ip", "-n", switch, "link", "set", "dev", "lo", "up"],
        ["ip", "-n", switch, "link", "add", BRIDGE, "type", "bridge"],
        ["ip", "-n", switch, "link", "set", "dev", BRIDGE, "up"],
    ]
    for i, host in enumerate(hosts):
        ns, port = f"{tag}-{host}", f"p{i}"
        veth = ["type", "veth", "peer", "name", HOST_DEV, "netns", ns]
        commands += [
            ["ip", "netns", "add", ns],
            ["ip", "-n", ns, "link", "set", "dev", "lo", "up"],
            ["ip", "-n", switch, "link", "add", port, *veth],
            ["ip", "-n", switch, "link", "set", "dev", port, "master", BRIDGE],
            ["ip", "-n", switch, "link", "set", "dev", port, "up"],
            ["ip", "-n", ns, "addr", "add", f"{host_address(i)}/{PREFIX_LEN}", "dev", HOST_DEV],
            ["ip", "-n", ns, "link", "set", "dev", HOST_DEV, "up"],
        ]
    return commands


class NetnsTopology:
    """Hosts on a private bridged subnet, one network namespace each (see the module doc).

    Use as a context manager: a failure while building deletes what was made and raises
    :class:`NetnsError`; leaving deletes everything. Host names: 1-8 of ``[a-z0-9]``,
    starting with a letter, all different.
    """

    def __init__(self, hosts: Sequence[str], *, runner: Runner = run_command) -> None:
        hosts = tuple(hosts)
        for host in hosts:
            if not _HOST_RE.match(host) or host == "sw":
                raise ValueError(f"host={host!r}: must be 1-8 of [a-z0-9] from a letter, not 'sw'")
        if len(set(hosts)) != len(hosts) or not hosts:
            raise ValueError(f"hosts={hosts!r}: need one or more different names")
        self.hosts = hosts
        self.tag = f"zt{os.getpid()}x{secrets.token_hex(3)}"
        self._runner = runner
        self._made: list[str] = []

    def netns(self, host: str) -> str:
        """The namespace name of ``host``."""
        self._index(host)
        return f"{self.tag}-{host}"

    @property
    def namespaces(self) -> list[str]:
        """Every namespace of the topology (hosts and the switch)."""
        return [f"{self.tag}-sw", *(self.netns(h) for h in self.hosts)]

    def _index(self, host: str) -> int:
        try:
            return self.hosts.index(host)
        except ValueError:
            raise ValueError(f"host={host!r}: not one of {self.hosts}") from None

    def address(self, host: str) -> str:
        """``host``'s IPv4 address on the subnet."""
        return host_address(self._index(host))

    def exec_args(self, host: str, argv: Sequence[str]) -> list[str]:
        """``ip netns exec NS argv...``: run ``argv`` on ``host``."""
        return ["ip", "netns", "exec", self.netns(host), *argv]

    def _run(self, args: Sequence[str]) -> None:
        try:
            result = self._runner(args)
        except (OSError, subprocess.SubprocessError) as exc:
            raise NetnsError(f"{' '.join(args)}: {exc}") from None
        if result.returncode != 0:
            detail = first_line(result.stderr) or f"exit status {result.returncode}"
            raise NetnsError(f"{' '.join(args)}: {detail}")

    def __enter__(self) -> NetnsTopology:
        remove_stale(self._runner)
        try:
            for args in setup_commands(self.tag, self.hosts):
                self._run(args)
                if args[:3] == ["ip", "netns", "add"]:
                    self._made.append(args[3])
        except BaseException:
            self.close()
            raise
        return self

    def set_link(self, host: str, up: bool) -> None:
        """Take ``host``'s interface down or bring it up again (``ip link set eth0 down|up``)."""
        state = "up" if up else "down"
        self._run(["ip", "-n", self.netns(host), "link", "set", "dev", HOST_DEV, state])

    def close(self) -> None:
        """Delete every namespace this topology made (idempotent). One that cannot be deleted
        is named on stderr (and ``remove_stale`` of a later topology tries again)."""
        while self._made:
            ns = self._made.pop()
            try:
                result = self._runner(["ip", "netns", "delete", ns])
                failed = first_line(result.stderr) if result.returncode != 0 else ""
            except (OSError, subprocess.SubprocessError) as exc:
                failed = str(exc)
            if failed:
                print(f"teleop: network namespace {ns} not deleted: {failed}", file=sys.stderr)

    def __exit__(self, *_exc: object) -> None:
        self.close()


@contextlib.contextmanager
def entered(netns_name: str) -> Iterator[None]:
    """Move the calling thread into namespace ``netns_name`` (by its ``/run/netns`` file) for
    the block, and back to where it was after.

    Threads and processes the thread starts inside inherit the namespace: open sessions and
    start their runtimes inside the block.
    """
    libc = ctypes.CDLL(None, use_errno=True)
    with (
        open("/proc/thread-self/ns/net", "rb") as home,
        open(f"/run/netns/{netns_name}", "rb") as target,
    ):
        if libc.setns(target.fileno(), _CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise NetnsError(f"setns {netns_name}: {os.strerror(err)}")
        try:
            yield
        finally:
            if libc.setns(home.fileno(), _CLONE_NEWNET) != 0:  # the thread would stay inside
                err = ctypes.get_errno()
                raise NetnsError(f"setns back from {netns_name}: {os.strerror(err)}")
