"""common.transport.net without a network: config validation, lease rule, key names, Zenoh config
values."""

from __future__ import annotations

import json
import re
import socket
from pathlib import Path
from typing import Any

import pytest

from zenoh_teleop.common.transport import net
from zenoh_teleop.common.transport.net import (
    NetConfig,
    NetConfigError,
    NetError,
    alive_key,
    build_zenoh_config,
    command_key,
    free_tcp_port,
    lease_for_round_trip,
    net_state_key,
    state_key,
)


def read(config: object, key: str) -> object:
    return json.loads(config.get_json(key))  # type: ignore[attr-defined]


# --- NetConfig validation ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "tcp/127.0.0.1:0",
        "udp/10.0.0.2:9000",
        "tcp/[::1]:7447",
        "tls/robot-1.example.org:7447",
        "quic/localhost:7447",
        "tcp/127.0.0.1:7447#iface=lo",
    ],
)
def test_valid_listen_endpoints_are_accepted(endpoint: str) -> None:
    assert NetConfig(listen=(endpoint,)).listen == (endpoint,)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"mode": "server"}, "mode: 'server' is not one of"),
        ({"listen": ("127.0.0.1:7447",)}, "listen: endpoint '127.0.0.1:7447' is not of the form"),
        ({"listen": ("tcp/127.0.0.1",)}, "listen: endpoint 'tcp/127.0.0.1' is not of the form"),
        (
            {"connect": ("ws/127.0.0.1:80",)},
            "connect: endpoint 'ws/127.0.0.1:80' has protocol 'ws'",
        ),
        ({"listen": ("tcp/127.0.0.1:70000",)}, "has port 70000; allowed: 0..65535"),
        ({"connect": ("tcp/127.0.0.1:0",)}, "has port 0; allowed: 1..65535"),
        ({"listen": ["tcp/127.0.0.1:7447"]}, "listen: must be a tuple"),
        (
            {"mode": "client", "listen": ("tcp/127.0.0.1:1",), "connect": ("tcp/127.0.0.1:2",)},
            "listen: a client does not listen",
        ),
        ({"mode": "client"}, "connect: a client with multicast scouting off needs"),
        ({"lease_s": 0.0}, "lease_s: 0.0 s is outside 0.1..3600 s"),
        ({"lease_s": float("inf")}, "lease_s: inf s"),
        ({"config_file": ""}, "config_file: empty path"),
    ],
)
def test_invalid_config_names_field_and_value(kwargs: dict[str, object], needle: str) -> None:
    with pytest.raises(NetConfigError) as info:
        NetConfig(**kwargs)  # type: ignore[arg-type]
    assert needle in str(info.value)
    assert isinstance(info.value, ValueError)


def test_client_may_rely_on_multicast_or_a_config_file() -> None:
    NetConfig(mode="client", multicast_scouting=True)
    NetConfig(mode="client", config_file="/etc/zenoh/client.json5")


# --- lease rule -------------------------------------------------------------------------------


def test_lease_has_a_two_second_floor() -> None:
    assert lease_for_round_trip(0.0) == 2.0
    assert lease_for_round_trip(0.5) == 2.0


def test_lease_for_the_papers_link_exceeds_twice_the_round_trip() -> None:
    rtt = 0.54 + 0.88
    lease = lease_for_round_trip(rtt)
    assert lease > 2.0 * rtt
    assert lease == pytest.approx(2.0 * rtt + 0.5)


def test_lease_grows_with_round_trip() -> None:
    leases = [lease_for_round_trip(r) for r in (0.0, 1.0, 2.0, 5.0, 10.0)]
    assert leases == sorted(leases)
    assert all(lease > rtt for lease, rtt in zip(leases, (0.0, 1.0, 2.0, 5.0, 10.0), strict=True))


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_lease_rejects_bad_round_trips(bad: float) -> None:
    with pytest.raises(ValueError, match="round_trip_s"):
        lease_for_round_trip(bad)


# --- key names --------------------------------------------------------------------------------


def test_key_helpers() -> None:
    assert state_key("s1", "master") == "teleop/s1/master/state"
    assert net_state_key("s1", "slave") == "teleop/s1/net/slave/state"
    assert alive_key("s1", "link", 42) == "teleop/s1/alive/link/42"
    assert command_key("s1", "slave") == "teleop/s1/cmd/slave"
    for bad in (0, -3, True, 1.5):
        with pytest.raises(NetConfigError, match="incarnation"):
            alive_key("s1", "link", bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", ["", "a/b", "*", "a**", "x$y", "q?", "h#", "two words"])
@pytest.mark.parametrize("helper", [state_key, net_state_key, command_key, alive_key])
def test_key_helpers_reject_non_chunks(helper: object, bad: str) -> None:
    extra = (7,) if helper is alive_key else ()
    with pytest.raises(NetConfigError, match="sid"):
        helper(bad, "master", *extra)  # type: ignore[operator]
    with pytest.raises(NetConfigError, match="role"):
        helper("s1", bad, *extra)  # type: ignore[operator]


# --- Zenoh config -----------------------------------------------------------------------------


def test_build_config_sets_our_keys() -> None:
    cfg = NetConfig(mode="peer", listen=("tcp/127.0.0.1:7447",), connect=("tcp/10.0.0.2:7447",))
    config = build_zenoh_config(cfg, round_trip_s=1.42)
    assert read(config, "mode") == "peer"
    assert read(config, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert read(config, "connect/endpoints") == ["tcp/10.0.0.2:7447"]
    assert read(config, "scouting/multicast/enabled") is False
    assert read(config, "transport/link/tx/lease") == 3340  # ms: 2 x 1.42 s + 0.5 s
    retry = read(config, "connect/retry")
    assert isinstance(retry, dict)
    assert retry["period_init_ms"] == 100
    assert retry["period_max_ms"] == 1000


def test_build_config_empty_listen_means_nowhere() -> None:
    # Zenoh's own peer default would listen on every interface (tcp/[::]:0).
    config = build_zenoh_config(NetConfig(), round_trip_s=0.0)
    assert read(config, "listen/endpoints") == []
    assert read(config, "connect/endpoints") == []
    assert read(config, "transport/link/tx/lease") == 2000


def test_build_config_explicit_lease_and_multicast() -> None:
    config = build_zenoh_config(
        NetConfig(mode="router", lease_s=2.5, multicast_scouting=True), round_trip_s=1.0
    )
    assert read(config, "mode") == "router"
    assert read(config, "transport/link/tx/lease") == 2500
    assert read(config, "scouting/multicast/enabled") is True


def test_build_config_rejects_a_lease_that_must_flap() -> None:
    with pytest.raises(NetConfigError, match=re.escape("lease_s: 1.0 s is below 4/3")):
        build_zenoh_config(NetConfig(lease_s=1.0), round_trip_s=1.42)


def test_config_file_is_applied_first_and_our_keys_on_top(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "{ mode: 'client', listen: { endpoints: ['tcp/127.0.0.1:9001'] },\n"
        "  connect: { endpoints: ['tcp/127.0.0.1:9002'] },\n"
        "  transport: { link: { tx: { lease: 60000, batch_size: 4096 } } } }\n"
    )
    cfg = NetConfig(mode="peer", connect=("tcp/127.0.0.1:9003",), config_file=str(path))
    config = build_zenoh_config(cfg, round_trip_s=0.0)
    assert read(config, "mode") == "peer"  # ours
    assert read(config, "connect/endpoints") == ["tcp/127.0.0.1:9003"]  # ours, non-empty
    assert read(config, "listen/endpoints") == ["tcp/127.0.0.1:9001"]  # file's (ours empty)
    assert read(config, "transport/link/tx/lease") == 2000  # ours
    assert read(config, "transport/link/tx/batch_size") == 4096  # file's, untouched


def test_unreadable_config_file_is_one_line_net_error(tmp_path: Path) -> None:
    missing = tmp_path / "missing.json5"
    with pytest.raises(NetError) as info:
        build_zenoh_config(NetConfig(config_file=str(missing)), 0.0)
    message = str(info.value)
    assert message.startswith(f"cannot read zenoh config file {missing}: ")
    assert "\n" not in message
    assert ".rs:" not in message


# --- error mapping (Zenoh 1.10 messages recorded on this machine) ------------------------------

_SRC = "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/io"


@pytest.mark.parametrize(
    ("cfg", "zenoh_message", "expected"),
    [
        (
            NetConfig(listen=("tcp/127.0.0.1:7447",)),
            "Can not create a new TCP listener bound to tcp/127.0.0.1:7447: [127.0.0.1:7447: "
            f"Address already in use (os error 98) at {_SRC}/zenoh-link-commons/src/tcp.rs:61.] "
            f"at {_SRC}/zenoh-links/zenoh-link-tcp/src/unicast.rs:338.",
            "cannot listen on tcp/127.0.0.1:7447: address in use",
        ),
        (
            NetConfig(listen=("udp/127.0.0.1:9000",)),
            "Can not create a new UDP listener bound to udp/127.0.0.1:9000: [Can not create a "
            "new UDP listener on 127.0.0.1:9000: Address already in use (os error 98) at "
            f"{_SRC}/zenoh-links/zenoh-link-udp/src/unicast.rs:418.] at {_SRC}/x/unicast.rs:53.",
            "cannot listen on udp/127.0.0.1:9000: address in use",
        ),
        (
            NetConfig(listen=("tcp/10.255.255.1:7000",)),
            "Can not create a new TCP listener bound to tcp/10.255.255.1:7000: [10.255.255.1:7000:"
            f" Cannot assign requested address (os error 99) at {_SRC}/tcp.rs:61.]"
            f" at {_SRC}/u.rs:3.",
            "cannot listen on tcp/10.255.255.1:7000: address not available on this host",
        ),
        (
            NetConfig(mode="client", connect=("tcp/127.0.0.1:7447",)),
            "Unable to connect to any of [Single(tcp/127.0.0.1:7447)]!  at "
            f"{_SRC}/zenoh/src/net/runtime/orchestrator.rs:447.",
            "cannot connect to tcp/127.0.0.1:7447: nothing answered (a client gives up at open;",
        ),
        (
            NetConfig(listen=("tls/127.0.0.1:7447",)),
            "Cannot create a new TLS listener on 127.0.0.1:7447. Missing TLS private key. at "
            f"{_SRC}/zenoh-link-tls/src/utils.rs:532. at {_SRC}/tls/src/unicast.rs:426.",
            "cannot listen on tls/127.0.0.1:7447: missing TLS private key",
        ),
        (
            NetConfig(listen=("tcp/no-such-host.invalid:7447",)),
            "failed to lookup address information: Name or service not known at "
            f"{_SRC}/zenoh-link-commons/src/lib.rs:62.",
            "bad endpoint in listen=['tcp/no-such-host.invalid:7447'] connect=[]: failed to lookup",
        ),
        (
            NetConfig(),
            f"something new\nover two lines at {_SRC}/a.rs:1.",
            "cannot open zenoh session (mode=peer, listen=[] connect=[]): something new over two",
        ),
    ],
)
def test_open_errors_map_to_one_clear_line(
    cfg: NetConfig, zenoh_message: str, expected: str
) -> None:
    line = net._describe_open_error(cfg, zenoh_message)
    assert line.startswith(expected)
    assert "\n" not in line
    assert ".rs:" not in line


def test_net_error_is_a_runtime_error_keeping_zenoh_detail() -> None:
    error = NetError("cannot listen on tcp/127.0.0.1:1: address in use", "raw zenoh text")
    assert isinstance(error, RuntimeError)
    assert error.detail == "raw zenoh text"


# --- ports ------------------------------------------------------------------------------------


def test_free_tcp_port_is_bindable_on_loopback() -> None:
    port = free_tcp_port()
    assert 1024 <= port <= 65535
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))


# --- subscriber declaration ---------------------------------------------------------------------


class _RecordingSession:
    """Stands in for a zenoh.Session: keeps what declare_subscriber was given."""

    def __init__(self) -> None:
        self.declared: list[tuple[str, object]] = []

    def declare_subscriber(self, key: str, handler: object) -> str:
        self.declared.append((key, handler))
        return "subscriber"


def test_state_subscriber_hands_the_callback_to_zenoh_as_is() -> None:
    session = _RecordingSession()
    seen: list[object] = []
    fake: Any = session
    sub = net.declare_state_subscriber(fake, "teleop/s/master/state", seen.append)
    assert sub == "subscriber"
    ((key, handler),) = session.declared
    assert key == "teleop/s/master/state"
    assert handler == seen.append  # zenoh-python's own hand-off to a subscriber thread
