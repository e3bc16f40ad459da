"""Tests of netem.kernel_netem: tc argument construction, the availability probe, NetnsPair.

The pure parts and the probe's logic run anywhere (fake command runner). Tests that build real
namespaces need root and iproute2 and skip otherwise; the one that measures netem's delay skips
with :func:`netem_available`'s reason where the kernel has no netem (this workplace).
"""

from __future__ import annotations

import ipaddress
import statistics
import subprocess
import sys
import textwrap
from collections.abc import Sequence

import pytest

from zenoh_teleop.netem.kernel_netem import (
    DEFAULT_SUBNET,
    KernelNetemError,
    KernelSpecError,
    NetnsLayout,
    NetnsPair,
    netem_available,
    netns_setup_commands,
    netns_teardown_commands,
    run_command,
    tc_netem_args,
    tc_netem_commands,
)
from zenoh_teleop.netem.policy import LinkDirectionSpec as Spec

HEAD = ["tc", "qdisc", "replace", "dev", "veth-a", "root", "handle", "1:", "netem"]


def netem_part(spec: Spec) -> list[str]:
    args = tc_netem_args("veth-a", spec)
    assert args[: len(HEAD)] == HEAD
    return args[len(HEAD) :]


# --- tc_netem_args ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        (Spec(), []),
        (Spec(delay_s=0.54), ["delay", "540000us"]),
        (
            Spec(delay_s=0.54, jitter_s=0.02, jitter_distribution="uniform"),
            ["delay", "540000us", "20000us"],
        ),
        (
            Spec(delay_s=0.1, jitter_s=0.01),
            ["delay", "100000us", "10000us", "distribution", "normal"],
        ),
        (
            Spec(delay_s=0.1, jitter_s=0.01, jitter_distribution="pareto"),
            ["delay", "100000us", "10000us", "distribution", "pareto"],
        ),
        (
            Spec(delay_s=0.1, jitter_s=0.01, jitter_distribution="paretonormal"),
            ["delay", "100000us", "10000us", "distribution", "paretonormal"],
        ),
        (
            Spec(
                delay_s=0.1, jitter_s=0.01, jitter_correlation=0.25, jitter_distribution="uniform"
            ),
            ["delay", "100000us", "10000us", "25%"],
        ),
        (Spec(jitter_s=0.005, jitter_distribution="uniform"), ["delay", "0us", "5000us"]),
        (Spec(loss=0.015), ["loss", "random", "1.5%"]),
        (Spec(loss=1e-7), ["loss", "random", "0.00001%"]),
        (
            Spec(loss_model="gilbert_elliott", ge_p=0.01, ge_r=0.3, ge_loss_bad=0.9),
            ["loss", "gemodel", "1%", "30%", "90%", "0%"],
        ),
        (Spec(duplicate=0.05), ["duplicate", "5%"]),
        (Spec(delay_s=0.01, reorder=0.25), ["delay", "10000us", "reorder", "25%"]),
        (Spec(delay_s=0.01, reorder=0.25, reorder_gap=1), ["delay", "10000us", "reorder", "25%"]),
        (
            Spec(delay_s=0.01, reorder=0.25, reorder_gap=5),
            ["delay", "10000us", "reorder", "25%", "gap", "5"],
        ),
        (Spec(reorder_gap=5), []),  # gap without reorder: tc would refuse it, and it means nothing
        (Spec(rate_bps=2.5e6), ["rate", "2500000bit"]),
        (Spec(rate_bps=1e6, queue_limit=50), ["rate", "1000000bit", "limit", "50"]),
        (
            Spec(delay_s=0.2, loss=0.1, duplicate=0.01, rate_bps=1e8),
            [
                "delay",
                "200000us",
                "loss",
                "random",
                "10%",
                "duplicate",
                "1%",
                "rate",
                "100000000bit",
            ],
        ),
    ],
)
def test_tc_netem_args(spec: Spec, expected: list[str]) -> None:
    assert netem_part(spec) == expected


def test_tc_netem_args_in_a_namespace() -> None:
    args = tc_netem_args("veth-b", Spec(delay_s=0.001), netns="zt1-b")
    assert args[:3] == ["tc", "-n", "zt1-b"]
    assert args[-2:] == ["delay", "1000us"]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (Spec(jitter_s=0.01), "distribution only with delay_s > 0 and jitter_s > 0"),
        (Spec(reorder=0.1), "tc refuses reordering without a delay"),
    ],
)
def test_tc_netem_args_rejects_what_tc_refuses(spec: Spec, message: str) -> None:
    with pytest.raises(KernelSpecError, match=message):
        tc_netem_args("veth-a", spec)


@pytest.mark.parametrize("dev", ["", "a b", "x/y", "a-very-long-interface-name"])
def test_tc_netem_args_rejects_bad_interface_names(dev: str) -> None:
    with pytest.raises(KernelSpecError, match="dev="):
        tc_netem_args(dev, Spec())


def test_preserve_order_with_jitter_adds_a_fifo_child() -> None:
    spec = Spec(delay_s=0.1, jitter_s=0.05, preserve_order=True)
    netem, child = tc_netem_commands("veth-a", spec, netns="ns")
    assert netem == tc_netem_args("veth-a", spec, netns="ns")
    parent = ["tc", "-n", "ns", "qdisc", "replace", "dev", "veth-a", "parent", "1:1"]
    assert child == [*parent, "pfifo", "limit", "1000"]
    assert len(tc_netem_commands("veth-a", Spec(delay_s=0.1, preserve_order=True))) == 1
    assert len(tc_netem_commands("veth-a", Spec(delay_s=0.1, jitter_s=0.05))) == 1


# --- namespace layout and commands ------------------------------------------------------------


def test_setup_commands_stay_inside_the_namespaces_they_create() -> None:
    layout = NetnsLayout(ns_a="zt9-a", ns_b="zt9-b")
    commands = netns_setup_commands(layout, Spec(delay_s=0.54), Spec(delay_s=0.88, jitter_s=0.01))
    ours = {"zt9-a", "zt9-b"}
    for args in commands:
        if args[:3] == ["ip", "netns", "add"]:
            assert args[3] in ours
        else:
            # ip -n NS ... / tc -n NS ...: never the root namespace
            assert args[1] == "-n" and args[2] in ours, args
    subnet = ipaddress.ip_network(DEFAULT_SUBNET)
    addresses = [args[args.index("add") + 1] for args in commands if "addr" in args]
    assert [ipaddress.ip_interface(a).network for a in addresses] == [subnet, subnet]
    qdiscs = [i for i, args in enumerate(commands) if args[0] == "tc"]
    ups = [i for i, args in enumerate(commands) if args[-1] == "up" and "lo" not in args]
    assert len(qdiscs) == 2 and len(ups) == 2
    assert max(qdiscs) < min(ups), "netem must be in place before any packet can flow"
    assert netns_teardown_commands(layout) == [
        ["ip", "netns", "delete", "zt9-a"],
        ["ip", "netns", "delete", "zt9-b"],
    ]


def test_an_unimpaired_direction_gets_no_qdisc() -> None:
    layout = NetnsLayout(ns_a="a1", ns_b="b1")
    commands = netns_setup_commands(layout, Spec(), Spec(delay_s=0.01))
    assert [args[:3] for args in commands if args[0] == "tc"] == [["tc", "-n", "b1"]]
    assert not any(args[0] == "tc" for args in netns_setup_commands(layout, Spec(), Spec()))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"ns_a": "x", "ns_b": "x"}, "must differ"),
        ({"ns_a": "bad name", "ns_b": "b"}, "ns_a='bad name'"),
        ({"ns_a": "a", "ns_b": "b", "addr_a": "192.0.2.1"}, "need two different"),
        ({"ns_a": "a", "ns_b": "b", "addr_b": "198.51.100.2/24"}, "one subnet"),
        ({"ns_a": "a", "ns_b": "b", "addr_a": "not-an-ip/24"}, "addr_a='not-an-ip/24'"),
    ],
)
def test_layout_validation(kwargs: dict[str, str], message: str) -> None:
    with pytest.raises(KernelSpecError, match=message):
        NetnsLayout(**kwargs)


def test_a_spec_tc_would_refuse_fails_before_anything_is_made() -> None:
    calls: list[list[str]] = []
    with pytest.raises(KernelSpecError):
        NetnsPair(Spec(reorder=0.5), Spec(), runner=FakeRunner(calls))
    assert calls == []


# --- netem_available with a fake runner -------------------------------------------------------


class FakeRunner:
    """Records commands; fails those whose argv starts with a prefix in ``failures``."""

    def __init__(self, calls: list[list[str]], failures: dict[tuple[str, ...], str] | None = None):
        self.calls = calls
        self.failures = failures or {}

    def __call__(self, args: Sequence[str]) -> subprocess.CompletedProcess[str]:
        argv = list(args)
        self.calls.append(argv)
        for prefix, stderr in self.failures.items():
            if tuple(argv[: len(prefix)]) == prefix:
                return subprocess.CompletedProcess(argv, 2, "", stderr)
        return subprocess.CompletedProcess(argv, 0, "", "")


def probe(failures: dict[tuple[str, ...], str] | None = None, **kw: object) -> tuple[bool, str]:
    calls: list[list[str]] = []
    options: dict[str, object] = {
        "is_root": lambda: True,
        "which": lambda tool: f"/usr/sbin/{tool}",
        "platform": "linux",
    }
    options.update(kw)
    result = netem_available(FakeRunner(calls, failures), **options)  # type: ignore[arg-type]
    adds = [c for c in calls if c[:3] == ["ip", "netns", "add"]]
    deletes = [c for c in calls if c[:3] == ["ip", "netns", "delete"]]
    if adds and ("ip", "netns", "add") not in (failures or {}):
        assert [d[3] for d in deletes] == [a[3] for a in adds], "the probe namespace must go"
    return result


def test_probe_says_available_when_tc_accepts_netem() -> None:
    assert probe() == (True, "kernel netem available")


@pytest.mark.parametrize(
    ("failures", "kw", "reason"),
    [
        (None, {"platform": "darwin"}, "not Linux (platform 'darwin')"),
        (None, {"is_root": lambda: False}, "not root"),
        (None, {"which": lambda tool: None if tool == "tc" else "/sbin/ip"}, "'tc' not found"),
        (None, {"which": lambda tool: None}, "'ip' not found"),
        (
            {
                (
                    "ip",
                    "netns",
                    "add",
                ): "mount --make-shared /run/netns failed: Operation not permitted"
            },
            {},
            "cannot create a network namespace (mount --make-shared",
        ),
        (
            {("tc",): "Error: Specified qdisc kind is unknown."},
            {},
            "this kernel has no netem qdisc (tc: Error: Specified qdisc kind is unknown.)",
        ),
        ({("tc",): "RTNETLINK answers: Invalid argument"}, {}, "tc refused a netem qdisc"),
    ],
)
def test_probe_reports_why_netem_is_unavailable(
    failures: dict[tuple[str, ...], str] | None, kw: dict[str, object], reason: str
) -> None:
    available, message = probe(failures, **kw)
    assert available is False
    assert message.startswith("kernel netem unavailable: ")
    assert reason in message


def test_probe_on_this_machine_returns_a_plain_verdict() -> None:
    available, reason = netem_available()
    assert isinstance(available, bool) and isinstance(reason, str)
    if available:
        assert reason == "kernel netem available"
    else:
        assert reason.startswith("kernel netem unavailable: ") and len(reason) > 27


def test_failed_setup_deletes_what_it_made() -> None:
    calls: list[list[str]] = []
    runner = FakeRunner(calls, {("tc",): "Error: Specified qdisc kind is unknown."})
    pair = NetnsPair(Spec(delay_s=0.1), Spec(), runner=runner)
    with pytest.raises(KernelNetemError, match="this kernel has no netem qdisc") as info, pair:
        pytest.fail("must not get here")
    assert "tc -n " in str(info.value) and "netem delay 100000us" in str(info.value)
    deleted = sorted(c[3] for c in calls if c[:3] == ["ip", "netns", "delete"])
    assert deleted == sorted([pair.layout.ns_a, pair.layout.ns_b])


def test_exec_args_run_inside_a_namespace() -> None:
    pair = NetnsPair(Spec(), Spec(), layout=NetnsLayout(ns_a="na", ns_b="nb"))
    assert pair.exec_args("b", ["python", "-V"]) == ["ip", "netns", "exec", "nb", "python", "-V"]
    with pytest.raises(ValueError, match="side="):
        pair.exec_args("c", ["true"])


# --- real namespaces (root) -------------------------------------------------------------------


def netns_names() -> set[str]:
    out = run_command(["ip", "netns", "list"]).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


def require_netns() -> None:
    """Skip unless this host can make namespaces (with or without netem)."""
    available, reason = netem_available()
    # The probe makes a namespace before it tries netem: a netem failure means namespaces work.
    if not available and "netem qdisc" not in reason:
        pytest.skip(reason)


ECHO_SERVER = textwrap.dedent(
    """
    import socket, sys
    srv = socket.create_server((sys.argv[1], 0))
    print(srv.getsockname()[1], flush=True)
    srv.settimeout(20)
    conn, _ = srv.accept()
    with conn:
        while data := conn.recv(4096):
            conn.sendall(data)
    """
)

PINGER = textwrap.dedent(
    """
    import socket, sys, time
    sock = socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=10)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    for _ in range(7):
        t = time.monotonic()
        sock.sendall(b"x")
        assert sock.recv(1) == b"x"
        print(time.monotonic() - t, flush=True)
    """
)


def round_trips(pair: NetnsPair) -> list[float]:
    """TCP round trips (s) from a client in A to an echo server in B, over the veth."""
    server = subprocess.Popen(
        pair.exec_args("b", [sys.executable, "-c", ECHO_SERVER, pair.layout.ip_b]),
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert server.stdout is not None
        port = server.stdout.readline().strip()
        assert port.isdigit(), f"echo server in {pair.layout.ns_b} did not start"
        client = subprocess.run(
            pair.exec_args("a", [sys.executable, "-c", PINGER, pair.layout.ip_b, port]),
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        )
        return [float(line) for line in client.stdout.split()]
    finally:
        server.wait(10)


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_unimpaired_pair_connects_the_namespaces_and_cleans_up() -> None:
    require_netns()
    with NetnsPair(Spec(), Spec()) as pair:
        names = {pair.layout.ns_a, pair.layout.ns_b}
        assert names <= netns_names()
        addr = run_command(["ip", "-n", pair.layout.ns_a, "-br", "addr", "show", "veth-a"])
        assert "192.0.2.1/24" in addr.stdout
        assert statistics.median(round_trips(pair)) < 0.05
    assert not names & netns_names()


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_without_netem_the_pair_fails_clearly_and_leaves_nothing() -> None:
    require_netns()
    if netem_available()[0]:
        pytest.skip("this kernel has netem; the failure path cannot be reached")
    pair = NetnsPair(Spec(delay_s=0.05), Spec())
    with pytest.raises(KernelNetemError, match="no netem qdisc"), pair:
        pass
    assert not {pair.layout.ns_a, pair.layout.ns_b} & netns_names()


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_netem_delays_each_direction() -> None:
    available, reason = netem_available()
    if not available:
        pytest.skip(reason)
    with NetnsPair(Spec(delay_s=0.05), Spec(delay_s=0.1)) as pair:
        assert statistics.median(round_trips(pair)) == pytest.approx(0.15, abs=0.02)
        pair.set_netem(Spec(delay_s=0.02), Spec(delay_s=0.02))
        assert statistics.median(round_trips(pair)) == pytest.approx(0.04, abs=0.02)
