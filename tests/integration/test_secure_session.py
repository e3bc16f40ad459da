"""Real Zenoh sessions through a router configured by ``teleop secure-setup``
(common.transport.security).

A router session is opened from the generated ``router.json5`` on a free loopback port, and
clients from the generated ``<identity>.json5``, all through ``common.transport.net.open_session``
as
the ``teleop`` commands do. Every "never arrives" assertion waits first for a message that is
allowed on the same path, then gives the denied one a bounded grace period.
The mTLS variants need the ``openssl`` tool and are skipped without it.
"""

from __future__ import annotations

import json
import shutil
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from zenoh_teleop.common.runtime.realtime import status_key
from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.transport.net import (
    LivelinessWatch,
    Mailbox,
    NetConfig,
    NetError,
    alive_key,
    declare_alive,
    free_tcp_port,
    net_state_key,
    open_session,
    state_key,
    wait_matched,
)
from zenoh_teleop.common.transport.security import (
    SecureSetupConfig,
    SecureSetupFiles,
    write_secure_setup,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

SID = "sec1"
ARRIVE_S = 10.0  # deadline for an allowed message
DENIED_GRACE_S = 0.5  # after the allowed message on the same path arrived
PAPER_ROUND_TRIP_S = 0.54 + 0.88
HAS_OPENSSL = shutil.which("openssl") is not None
KINDS = [
    "tcp",
    pytest.param(
        "mtls",
        marks=pytest.mark.skipif(not HAS_OPENSSL, reason="mTLS needs the openssl tool (absent)"),
    ),
]


def read_config(path: Path) -> dict[str, Any]:
    """A generated config (JSON after ``//`` comment lines) as a dict."""
    lines = [line for line in path.read_text().splitlines() if not line.startswith("//")]
    data: dict[str, Any] = json.loads("\n".join(lines))
    return data


def edit(config: dict[str, Any], key: str, value: Any) -> None:
    """Set ``a/b/c`` in a nested dict; ``None`` deletes it."""
    *parents, last = key.split("/")
    for part in parents:
        config = config.setdefault(part, {})
    if value is None:
        config.pop(last, None)
    else:
        config[last] = value


@dataclass
class SecureNet:
    """A router from the generated files and the client sessions opened against it."""

    kind: str
    files: SecureSetupFiles
    endpoint: str
    router: zenoh.Session
    clients: list[zenoh.Session] = field(default_factory=list)

    def open(self, identity: str, **changes: Any) -> zenoh.Session:
        """A client from ``identity``'s config, with ``changes`` (key path -> value) applied."""
        path = self.files.client_configs[identity]
        if changes:
            config = read_config(path)
            for key, value in changes.items():
                edit(config, key, value)
            path = path.with_name(f"edited-{identity}-{len(self.clients)}.json5")
            path.write_text(json.dumps(config))
        net = NetConfig(mode="client", config_file=str(path))
        session = open_session(net, PAPER_ROUND_TRIP_S)
        self.clients.append(session)
        return session

    def close(self) -> None:
        for session in self.clients:
            session.close()
        self.router.close()


def local_setup(tmp_path: Path, kind: str) -> tuple[str, SecureSetupConfig]:
    """A router endpoint on a free loopback port and the setup of ``kind`` (usrpwd or mtls)."""
    proto = "tls" if kind == "mtls" else "tcp"
    endpoint = f"{proto}/127.0.0.1:{free_tcp_port()}"
    setup = SecureSetupConfig(
        sid=SID,
        out_dir=tmp_path / "sec",
        router_listen=(endpoint,),
        tls=kind == "mtls",
        mtls=kind == "mtls",
        hosts=("127.0.0.1",),
    )
    return endpoint, setup


def start_secure_net(tmp_path: Path, kind: str) -> SecureNet:
    endpoint, setup = local_setup(tmp_path, kind)
    files = write_secure_setup(setup)
    net = NetConfig(mode="router", listen=(endpoint,), config_file=str(files.router_config))
    return SecureNet(kind, files, endpoint, open_session(net))


@pytest.fixture(params=KINDS)
def secure(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[SecureNet]:
    net = start_secure_net(tmp_path, request.param)
    try:
        yield net
    finally:
        net.close()


def payloads(mailbox: Mailbox, seen: list[bytes]) -> list[bytes]:
    seen.extend(payload for payload, _t in mailbox.drain())
    return seen


def assert_owner_arrives_and_forger_does_not(
    secure: SecureNet,
    key: str,
    owner: zenoh.Session,
    forger: zenoh.Session,
    subscriber: zenoh.Session,
) -> None:
    seen: list[bytes] = []
    with Mailbox(subscriber, key) as mailbox:
        owner_pub = owner.declare_publisher(key)
        forger_pub = forger.declare_publisher(key)
        assert wait_matched(owner_pub, ARRIVE_S), "the owner's publisher never matched"
        wait_matched(forger_pub, 1.0)  # give a forger every chance to send
        forger_pub.put(b"forged")
        owner_pub.put(b"owner")
        assert wait_until(lambda: b"owner" in payloads(mailbox, seen), ARRIVE_S)
        wait_until(lambda: b"forged" in payloads(mailbox, seen), DENIED_GRACE_S)
    assert seen == [b"owner"], f"{secure.kind}: {key}: {seen}"


def test_a_client_without_valid_credentials_cannot_open(secure: SecureNet) -> None:
    for changes in (
        {"transport/auth/usrpwd": None},
        {"transport/auth/usrpwd/password": "not-the-password"},
        {"transport/auth/usrpwd/user": "intruder"},
    ):
        with pytest.raises(NetError, match="cannot connect"):
            secure.open("master", **changes)
    secure.open("master")  # the same config, untouched, gets in


@pytest.mark.parametrize(
    ("forger", "owner", "subscriber", "key"),
    [
        ("slave", "master", "link", state_key(SID, "master")),
        ("link", "master", "slave", state_key(SID, "master")),  # a --direct slave listens
        ("master", "link", "slave", net_state_key(SID, "master")),
        ("observer", "link", "master", net_state_key(SID, "slave")),
        ("slave", "master", "observer", status_key(SID, "master")),
        # live teleoperation: only the operator drives the master, only the master feeds back
        ("slave", "operator", "master", f"teleop/{SID}/operator/input"),
        ("observer", "operator", "master", f"teleop/{SID}/operator/input"),
        ("master", "operator", "observer", f"teleop/{SID}/operator/input"),
        ("operator", "master", "observer", f"teleop/{SID}/operator/feedback"),
    ],
)
def test_only_the_owner_of_a_key_can_put_on_it(
    secure: SecureNet, forger: str, owner: str, subscriber: str, key: str
) -> None:
    sessions = {name: secure.open(name) for name in {forger, owner, subscriber}}
    assert_owner_arrives_and_forger_does_not(
        secure, key, sessions[owner], sessions[forger], sessions[subscriber]
    )


def test_a_subscriber_gets_nothing_outside_its_grants(secure: SecureNet) -> None:
    master, link = secure.open("master"), secure.open("link")
    observer = secure.open("observer")
    seen: list[bytes] = []
    seen_by_observer: list[bytes] = []
    key = status_key(SID, "master")  # the link may only hear the two state keys
    with Mailbox(link, key) as denied, Mailbox(observer, key) as allowed:
        pub = master.declare_publisher(key)
        assert wait_matched(pub, ARRIVE_S)
        pub.put(b"status")
        assert wait_until(lambda: b"status" in payloads(allowed, seen_by_observer), ARRIVE_S)
        assert not wait_until(lambda: bool(payloads(denied, seen)), DENIED_GRACE_S)


def test_only_the_owner_can_declare_its_liveliness_token(secure: SecureNet) -> None:
    master, observer, link = secure.open("master"), secure.open("observer"), secure.open("link")
    fake = observer.liveliness().declare_token(alive_key(SID, "slave", 5))
    fake_by_link = link.liveliness().declare_token(alive_key(SID, "slave", 5))
    with LivelinessWatch(master, SID) as watch:
        real = declare_alive(link, SID, "link")
        assert watch.wait_for({"link"}, ARRIVE_S)
        assert not watch.wait_for({"slave"}, DENIED_GRACE_S)
        assert watch.alive() == {"link"}
        slave = secure.open("slave")
        token = declare_alive(slave, SID, "slave")
        assert watch.wait_for({"slave"}, ARRIVE_S)
    for t in (fake, fake_by_link, real, token):
        t.undeclare()


def test_the_observer_reads_liveliness_the_link_does_not(secure: SecureNet) -> None:
    master = secure.open("master")
    token = declare_alive(master, SID, "master", 77)
    observer, link = secure.open("observer"), secure.open("link")
    with LivelinessWatch(observer, SID) as watch:
        assert watch.wait_for({"master"}, ARRIVE_S)
    with LivelinessWatch(link, SID) as link_watch:
        assert not link_watch.wait_for({"master"}, DENIED_GRACE_S)
    # A fresh session: with usrpwd auth on (ACL or not), a liveliness get on a session that
    # has had a liveliness subscriber returned nothing in about 1 of 3 tries (zenoh 1.10).
    asker = secure.open("observer")
    replies = asker.liveliness().get(f"teleop/{SID}/alive/**", timeout=ARRIVE_S)
    keys = [str(r.ok.key_expr) for r in replies if r.ok is not None]
    assert keys == [alive_key(SID, "master", 77)]
    token.undeclare()


# ---- mTLS only --------------------------------------------------------------------------


@pytest.fixture
def mtls(tmp_path: Path) -> Iterator[SecureNet]:
    if not HAS_OPENSSL:
        pytest.skip("mTLS needs the openssl tool (absent)")
    net = start_secure_net(tmp_path, "mtls")
    try:
        yield net
    finally:
        net.close()


def test_mtls_refuses_clients_without_a_certificate_or_without_tls(mtls: SecureNet) -> None:
    tls = "transport/link/tls"
    for changes in (
        {f"{tls}/connect_certificate": None, f"{tls}/connect_private_key": None},
        {f"{tls}/enable_mtls": False},
        {"connect/endpoints": [mtls.endpoint.replace("tls/", "tcp/")], "transport/link": None},
    ):
        with pytest.raises(NetError, match="cannot connect"):
            mtls.open("master", **changes)


def test_mtls_a_certificate_does_not_lend_its_rights_to_another_user(mtls: SecureNet) -> None:
    """The slave's user with the master's certificate matches no ACL subject: it may do nothing."""
    assert mtls.files.pki is not None
    cert, key = mtls.files.pki.client_certs["master"]
    tls = "transport/link/tls"
    impostor = mtls.open(
        "slave", **{f"{tls}/connect_certificate": str(cert), f"{tls}/connect_private_key": str(key)}
    )
    master, link = mtls.open("master"), mtls.open("link")
    assert_owner_arrives_and_forger_does_not(mtls, state_key(SID, "master"), master, impostor, link)


def test_mtls_the_router_needs_tls_listen_endpoints(mtls: SecureNet) -> None:
    """``tls`` is the only protocol the generated router allows: a tcp listener fails to open."""
    net = NetConfig(
        mode="router",
        listen=(f"tcp/127.0.0.1:{free_tcp_port()}",),
        config_file=str(mtls.files.router_config),
    )
    with pytest.raises(NetError, match="tcp"):
        open_session(net).close()


# ---- the real commands ------------------------------------------------------------------


class KeysSeen:
    """Every key an observer session receives a put on (callback thread -> test thread)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._lock = threading.Lock()
        self._keys: set[str] = set()
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._keys.add(str(sample.key_expr))

    def keys(self) -> set[str]:
        with self._lock:
            return set(self._keys)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("kind", KINDS)
def test_teleop_commands_run_a_session_through_the_secured_router(
    teleop_cli: Any, tmp_path: Path, kind: str
) -> None:
    """The printed commands (router, master, slave, link) complete a short run under the ACL."""
    from zenoh_teleop.common.transport.security import setup_commands

    _, setup = local_setup(tmp_path, kind)
    files = write_secure_setup(setup)
    commands = [
        line.split()[1:] for line in setup_commands(setup, files) if line.startswith("teleop ")
    ]
    router = teleop_cli.start(*commands[0])
    assert wait_until(lambda: "listening" in router.stdout() or router.poll() is not None, 30)
    assert router.poll() is None, router.stderr()
    observer = open_session(
        NetConfig(mode="client", config_file=str(files.client_configs["observer"]))
    )
    try:
        seen = KeysSeen(observer, f"teleop/{SID}/**")
        run = ["--duration", "2", "--out", "run"]
        nodes = {argv[0]: teleop_cli.start(*argv, *run) for argv in commands[1:]}
        for role in ("master", "slave"):
            rc = nodes[role].wait(150)
            assert rc == 0, (role, nodes[role].stderr()[-2000:])
        nodes["link"].popen.terminate()
        assert nodes["link"].wait(30) == 0, nodes["link"].stderr()[-2000:]
        for role in ("master", "slave"):
            report = json.loads((tmp_path / "run" / "telemetry" / f"{role}.json").read_text())
            assert report["exit"] == "completed", report["exit"]
            assert report["counters"]["received"] > 0
        assert {
            state_key(SID, "master"),
            state_key(SID, "slave"),
            net_state_key(SID, "master"),
            net_state_key(SID, "slave"),
            status_key(SID, "master"),
            status_key(SID, "slave"),
        } <= seen.keys()
    finally:
        observer.close()
