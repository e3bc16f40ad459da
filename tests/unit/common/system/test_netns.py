"""Tests of common.system.netns: the pure command list, the probe and stale-namespace removal
with a fake ``ip`` (run anywhere), and one real topology where namespaces are available."""

from __future__ import annotations

import ipaddress
import subprocess
import sys
from collections.abc import Sequence

import pytest

from zenoh_teleop.common.system.netns import (
    SUBNET,
    NetnsError,
    NetnsTopology,
    host_address,
    list_netns,
    netns_available,
    remove_stale,
    run_command,
    setup_commands,
)

NETNS_OK, NETNS_WHY = netns_available()


class FakeIp:
    """Records commands; ``fail`` makes the command starting with it exit 1."""

    def __init__(self, listing: str = "", fail: tuple[str, ...] = ()) -> None:
        self.calls: list[list[str]] = []
        self.listing = listing
        self.fail = fail

    def __call__(self, args: Sequence[str]) -> subprocess.CompletedProcess[str]:
        self.calls.append(list(args))
        if self.fail and list(args[: len(self.fail)]) == list(self.fail):
            return subprocess.CompletedProcess(args, 1, "", "RTNETLINK answers: no\n")
        out = self.listing if list(args) == ["ip", "netns", "list"] else ""
        return subprocess.CompletedProcess(args, 0, out, "")


def test_setup_never_touches_the_root_namespace() -> None:
    """Every command names a namespace (``-n NS`` or ``netns add NS``), all of the run's tag."""
    for args in setup_commands("zt1x00", ("master", "slave")):
        if args[:3] == ["ip", "netns", "add"]:
            assert args[3].startswith("zt1x00-")
        else:
            assert args[1] == "-n" and args[2].startswith("zt1x00-"), args


def test_setup_gives_each_host_an_address_of_the_subnet_and_loopback() -> None:
    commands = setup_commands("zt1x00", ("a", "b", "c"))
    addrs = [c[5] for c in commands if c[3:5] == ["addr", "add"]]
    assert addrs == [f"{host_address(i)}/24" for i in range(3)]
    assert all(ipaddress.ip_interface(a).network == ipaddress.ip_network(SUBNET) for a in addrs)
    for host in ("a", "b", "c"):
        assert ["ip", "-n", f"zt1x00-{host}", "link", "set", "dev", "lo", "up"] in commands


@pytest.mark.parametrize("hosts", [(), ("a", "a"), ("Master",), ("sw",), ("a" * 9,), ("a-b",)])
def test_bad_host_names_are_refused(hosts: tuple[str, ...]) -> None:
    with pytest.raises(ValueError, match="host"):
        NetnsTopology(hosts, runner=FakeIp())


def test_a_failed_build_deletes_what_it_made() -> None:
    fake = FakeIp(fail=("ip", "-n"))  # the first namespaced command fails
    topology = NetnsTopology(("a", "b"), runner=fake)
    with pytest.raises(NetnsError, match="RTNETLINK"), topology:
        pass
    assert fake.calls[-1] == ["ip", "netns", "delete", f"{topology.tag}-sw"]


def test_remove_stale_deletes_only_namespaces_of_dead_runs() -> None:
    listing = "zt11x0a-master (id: 3)\nzt22x0b-sw\nzt33x0c-slave\nmylab\nzt-other\n"
    fake = FakeIp(listing)
    removed = remove_stale(fake, alive=lambda pid: pid == 22)
    assert removed == ["zt11x0a-master", "zt33x0c-slave"]
    assert [c for c in fake.calls if c[2] == "delete"] == [
        ["ip", "netns", "delete", "zt11x0a-master"],
        ["ip", "netns", "delete", "zt33x0c-slave"],
    ]


@pytest.mark.parametrize(
    ("kwargs", "why"),
    [
        ({"platform": "darwin"}, "not Linux"),
        ({"is_root": lambda: False}, "not root"),
        ({"which": lambda _tool: None}, "'ip' not found"),
    ],
)
def test_the_probe_says_why_not(kwargs: dict[str, object], why: str) -> None:
    base: dict[str, object] = {"is_root": lambda: True, "which": lambda t: t, "platform": "linux"}
    ok, reason = netns_available(FakeIp(), **{**base, **kwargs})  # type: ignore[arg-type]
    assert not ok and reason.startswith("network namespaces unavailable: ") and why in reason


SERVE = (
    "import socket; s = socket.create_server(('0.0.0.0', 7447)); print('up', flush=True)\n"
    "while True: s.accept()[0].close()"
)
CONNECT = "import socket, sys; socket.create_connection((sys.argv[1], 7447), timeout=1.0)"


@pytest.mark.skipif(not NETNS_OK, reason=NETNS_WHY)
def test_a_real_topology_connects_its_hosts_and_leaves_nothing() -> None:
    with NetnsTopology(("h1", "h2")) as topology:
        server = subprocess.Popen(
            topology.exec_args("h2", [sys.executable, "-c", SERVE]),
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert server.stdout is not None and server.stdout.readline() == "up\n"
            connect = topology.exec_args(
                "h1", [sys.executable, "-c", CONNECT, topology.address("h2")]
            )
            assert run_command(connect).returncode == 0
            topology.set_link("h2", up=False)
            assert run_command(connect).returncode != 0
            topology.set_link("h2", up=True)
            assert run_command(connect).returncode == 0
        finally:
            server.kill()
            server.wait()
        made = topology.namespaces
        assert set(made) <= set(list_netns())
    assert not set(made) & set(list_netns())
