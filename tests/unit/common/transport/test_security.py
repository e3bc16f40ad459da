"""common.transport.security: generated files, their modes, what Zenoh reads from them, and the ACL.

No session is opened here (see tests/integration/test_secure_session.py); Zenoh only parses
the files. Certificate tests need the ``openssl`` tool and are skipped without it.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import stat
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import zenoh

from zenoh_teleop.common.app.secure_setup import (
    add_secure_setup_arguments,
    run_secure_setup_command,
)
from zenoh_teleop.common.runtime.realtime import status_key
from zenoh_teleop.common.transport.net import (
    NetConfig,
    alive_key,
    build_zenoh_config,
    command_key,
    lease_for_round_trip,
    net_state_key,
    state_key,
)
from zenoh_teleop.common.transport.security import (
    IDENTITIES,
    MODE_PUBLIC,
    MODE_SECRET,
    SecureSetupConfig,
    SecuritySetupError,
    access_control,
    client_endpoints,
    credentials_text,
    find_openssl,
    planned_files,
    write_secure_setup,
)

SID = "s1"
P = f"teleop/{SID}"
ZENOH_DEFAULT_LEASE_MS = 10000  # what a file that sets no lease gives
HAS_OPENSSL = shutil.which("openssl") is not None
needs_openssl = pytest.mark.skipif(not HAS_OPENSSL, reason="the openssl tool is not on PATH")

# (message, flow) -> key expressions, per identity: the policy written out by hand.
EXPECTED_ACL: dict[str, dict[tuple[str, str], set[str]]] = {
    "master": {
        ("put", "ingress"): {
            f"{P}/master/**",
            f"{P}/status/master",
            f"{P}/cmd/**",
            f"{P}/operator/feedback",
        },
        ("declare_subscriber", "egress"): {f"{P}/**"},
        ("declare_subscriber", "ingress"): {
            f"{P}/net/slave/**",
            f"{P}/slave/**",
            f"{P}/operator/input",
            f"{P}/cmd/master",
        },
        ("put", "egress"): {
            f"{P}/net/slave/**",
            f"{P}/slave/**",
            f"{P}/operator/input",
            f"{P}/cmd/master",
        },
        ("liveliness_token", "ingress"): {f"{P}/alive/master/*"},
        ("declare_liveliness_subscriber", "ingress"): {f"{P}/alive/*/*"},
        ("liveliness_token", "egress"): {f"{P}/alive/*/*"},
        # the clock offset exchange: answer on its own key, ask the peer's
        ("declare_queryable", "ingress"): {f"{P}/clock/master"},
        ("reply", "ingress"): {f"{P}/clock/master"},
        ("query", "egress"): {f"{P}/clock/master"},
        ("query", "ingress"): {f"{P}/clock/slave"},
        ("declare_queryable", "egress"): {f"{P}/clock/slave"},
        ("reply", "egress"): {f"{P}/clock/slave"},
    },
    "slave": {
        ("put", "ingress"): {f"{P}/slave/**", f"{P}/status/slave"},
        ("declare_subscriber", "egress"): {f"{P}/**"},
        ("declare_subscriber", "ingress"): {
            f"{P}/net/master/**",
            f"{P}/master/**",
            f"{P}/cmd/slave",
        },
        ("put", "egress"): {f"{P}/net/master/**", f"{P}/master/**", f"{P}/cmd/slave"},
        ("liveliness_token", "ingress"): {f"{P}/alive/slave/*"},
        ("declare_liveliness_subscriber", "ingress"): {f"{P}/alive/*/*"},
        ("liveliness_token", "egress"): {f"{P}/alive/*/*"},
        # the clock offset exchange: answer on its own key, ask the peer's
        ("declare_queryable", "ingress"): {f"{P}/clock/slave"},
        ("reply", "ingress"): {f"{P}/clock/slave"},
        ("query", "egress"): {f"{P}/clock/slave"},
        ("query", "ingress"): {f"{P}/clock/master"},
        ("declare_queryable", "egress"): {f"{P}/clock/master"},
        ("reply", "egress"): {f"{P}/clock/master"},
    },
    "link": {
        ("declare_subscriber", "ingress"): {f"{P}/master/state", f"{P}/slave/state"},
        ("put", "egress"): {f"{P}/master/state", f"{P}/slave/state"},
        ("put", "ingress"): {f"{P}/net/**"},
        ("declare_subscriber", "egress"): {f"{P}/**"},
        ("liveliness_token", "ingress"): {f"{P}/alive/link/*"},
    },
    "operator": {
        ("put", "ingress"): {f"{P}/operator/input"},
        ("declare_subscriber", "egress"): {f"{P}/**"},
        ("declare_subscriber", "ingress"): {f"{P}/operator/feedback", f"{P}/status/slave"},
        ("put", "egress"): {f"{P}/operator/feedback", f"{P}/status/slave"},
        ("liveliness_token", "ingress"): {f"{P}/alive/operator/*"},
    },
    "observer": {
        ("declare_subscriber", "ingress"): {f"{P}/**"},
        ("put", "egress"): {f"{P}/**"},
        ("declare_liveliness_subscriber", "ingress"): {f"{P}/alive/**"},
        ("liveliness_query", "ingress"): {f"{P}/alive/**"},
        ("liveliness_token", "egress"): {f"{P}/alive/**"},
        ("reply", "egress"): {f"{P}/alive/**"},
    },
}


def setup_for(out: Path, **kw: Any) -> SecureSetupConfig:
    return SecureSetupConfig(sid=SID, out_dir=out, **kw)


def zenoh_json(path: Path, key: str) -> Any:
    """What Zenoh itself read at ``key`` from the config file ``path``."""
    return json.loads(zenoh.Config.from_file(str(path)).get_json(key))


def grants_by_identity(acl: dict[str, Any]) -> dict[str, dict[tuple[str, str], set[str]]]:
    """Flatten an access_control block: identity (user name) -> (message, flow) -> keys."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    out: dict[str, dict[tuple[str, str], set[str]]] = {}
    for policy in acl["policies"]:
        for subject_id in policy["subjects"]:
            (user,) = subjects[subject_id]["usernames"]
            table = out.setdefault(user, {})
            for rule_id in policy["rules"]:
                rule = rules[rule_id]
                assert rule["permission"] == "allow"
                for message in rule["messages"]:
                    for flow in rule["flows"]:
                        table.setdefault((message, flow), set()).update(rule["key_exprs"])
    return out


def read_credentials(path: Path) -> dict[str, str]:
    return dict(line.split(":", 1) for line in path.read_text().splitlines())


def file_mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


# ---- options ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"sid": "a/b"}, "sid"),
        ({"sid": ""}, "sid"),
        ({"mtls": True}, "mtls"),
        ({"router_listen": ("tls/0.0.0.0:7447",)}, "router_listen"),
        ({"router_listen": ("tcp/0.0.0.0:7447",), "tls": True}, "router_listen"),
        ({"router_listen": ("tcp/0.0.0.0:0",)}, "router_listen"),
        ({"router_listen": ("tcp/0.0.0.0:7447?iface=lo",)}, "router_listen"),
        ({"router_listen": ()}, "router_listen"),
        ({"hosts": ("bad host",)}, "hosts"),
        ({"hosts": ()}, "hosts"),
        ({"cert_days": 0}, "cert_days"),
    ],
)
def test_bad_options_are_refused_naming_the_field(
    tmp_path: Path, kw: dict[str, Any], field: str
) -> None:
    args = {"sid": SID, "out_dir": tmp_path, **kw}
    with pytest.raises(SecuritySetupError, match=rf"^{field}: "):
        SecureSetupConfig(**args)


def test_client_endpoints_replace_wildcard_addresses_by_each_host() -> None:
    listen = ("tls/0.0.0.0:7447", "tls/10.0.0.5:7448", "tls/[::]:7449")
    got = client_endpoints(listen, ("router.example", "::1"))
    assert got == (
        "tls/router.example:7447",
        "tls/[::1]:7447",
        "tls/10.0.0.5:7448",
        "tls/router.example:7449",
        "tls/[::1]:7449",
    )


def test_credentials_refuse_a_colon() -> None:
    with pytest.raises(SecuritySetupError, match="password"):
        credentials_text({"master": "a:b"})


# ---- files ----------------------------------------------------------------------------------


def test_plain_setup_writes_every_file_with_its_mode(tmp_path: Path) -> None:
    out = tmp_path / "sec"
    files = write_secure_setup(setup_for(out))
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["credentials.txt", "router.json5", *(f"{i}.json5" for i in IDENTITIES)]
    )
    assert file_mode(out) == 0o700
    assert file_mode(files.credentials) == MODE_SECRET == 0o600
    assert file_mode(files.router_config) == MODE_PUBLIC
    for path in files.client_configs.values():
        assert file_mode(path) == MODE_SECRET  # holds a password
    assert not list(out.glob(".*.tmp"))


def test_passwords_differ_per_identity_and_per_run(tmp_path: Path) -> None:
    first = write_secure_setup(setup_for(tmp_path / "a"))
    second = write_secure_setup(setup_for(tmp_path / "b"))
    one, two = read_credentials(first.credentials), read_credentials(second.credentials)
    assert set(one) == set(two) == set(IDENTITIES)
    assert len(set(one.values())) == len(IDENTITIES)
    assert not set(one.values()) & set(two.values())
    assert all(len(pw) >= 32 for pw in one.values())


def test_each_client_config_holds_its_own_user_and_password(tmp_path: Path) -> None:
    files = write_secure_setup(setup_for(tmp_path))
    passwords = read_credentials(files.credentials)
    for identity, path in files.client_configs.items():
        usrpwd = zenoh_json(path, "transport/auth/usrpwd")
        assert (usrpwd["user"], usrpwd["password"]) == (identity, passwords[identity])
        assert zenoh_json(path, "mode") == "client"
        assert zenoh_json(path, "connect/endpoints") == ["tcp/localhost:7447", "tcp/127.0.0.1:7447"]
    assert zenoh_json(files.router_config, "transport/auth/usrpwd/dictionary_file") == str(
        files.credentials
    )
    assert zenoh_json(files.router_config, "listen/endpoints") == ["tcp/0.0.0.0:7447"]


def test_existing_files_are_not_replaced_without_force(tmp_path: Path) -> None:
    files = write_secure_setup(setup_for(tmp_path))
    before = files.credentials.read_text()
    with pytest.raises(SecuritySetupError, match=r"^out: .*credentials\.txt.*--force"):
        write_secure_setup(setup_for(tmp_path))
    assert files.credentials.read_text() == before
    write_secure_setup(setup_for(tmp_path, force=True))
    assert files.credentials.read_text() != before


def test_the_scenario_lease_wins_over_the_file(tmp_path: Path) -> None:
    files = write_secure_setup(setup_for(tmp_path))
    round_trip_s = 0.54 + 0.88
    for path in [files.router_config, *files.client_configs.values()]:
        assert zenoh_json(path, "transport/link/tx/lease") == ZENOH_DEFAULT_LEASE_MS
    net = NetConfig(mode="client", config_file=str(files.client_configs["master"]))
    config = build_zenoh_config(net, round_trip_s)
    lease_ms = json.loads(config.get_json("transport/link/tx/lease"))
    assert lease_ms == math.ceil(lease_for_round_trip(round_trip_s) * 1000) > 2000
    # the file's endpoints and credentials survive NetConfig's keys on top
    assert json.loads(config.get_json("connect/endpoints")) == [
        "tcp/localhost:7447",
        "tcp/127.0.0.1:7447",
    ]
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) == "master"


# ---- the ACL --------------------------------------------------------------------------------


def test_router_acl_as_zenoh_reads_it_denies_by_default_and_grants_exactly(tmp_path: Path) -> None:
    files = write_secure_setup(setup_for(tmp_path))
    acl = zenoh_json(files.router_config, "access_control")
    assert acl["enabled"] is True
    assert acl["default_permission"] == "deny"
    assert grants_by_identity(acl) == EXPECTED_ACL
    for subject in acl["subjects"]:
        assert subject["usernames"] == [subject["id"]]
        assert subject["cert_common_names"] is None  # not without mTLS


def includes(rule_keys: set[str], key: str) -> bool:
    return any(zenoh.KeyExpr(rule).includes(zenoh.KeyExpr(key)) for rule in rule_keys)


def test_acl_grants_cover_the_keys_the_nodes_use_and_no_others() -> None:
    table = grants_by_identity(access_control(SID, mtls=False))
    for role, peer in (("master", "slave"), ("slave", "master")):
        grants = table[role]
        assert includes(grants[("put", "ingress")], state_key(SID, role))
        assert includes(grants[("put", "ingress")], status_key(SID, role))
        assert not includes(grants[("put", "ingress")], state_key(SID, peer))
        assert not includes(grants[("put", "ingress")], net_state_key(SID, role))
        assert includes(grants[("declare_subscriber", "ingress")], net_state_key(SID, peer))
        assert includes(grants[("declare_subscriber", "ingress")], state_key(SID, peer))
        assert includes(grants[("liveliness_token", "ingress")], alive_key(SID, role, 12345))
        assert not includes(grants[("liveliness_token", "ingress")], alive_key(SID, peer, 12345))
        assert includes(grants[("declare_subscriber", "ingress")], command_key(SID, role))
        assert not includes(grants[("declare_subscriber", "ingress")], command_key(SID, peer))
        # only the operator's side may command the nodes
        assert includes(grants[("put", "ingress")], command_key(SID, peer)) == (role == "master")
    link = table["link"]
    for role in ("master", "slave"):
        assert includes(link[("declare_subscriber", "ingress")], state_key(SID, role))
        assert includes(link[("put", "ingress")], net_state_key(SID, role))
        assert not includes(link[("put", "ingress")], state_key(SID, role))
    assert includes(link[("liveliness_token", "ingress")], alive_key(SID, "link", 9))
    assert not includes(link[("put", "ingress")], command_key(SID, "slave"))
    observer = table["observer"]
    observer_sends = {message for (message, flow) in observer if flow == "ingress"}
    assert observer_sends == {
        "declare_subscriber",
        "declare_liveliness_subscriber",
        "liveliness_query",
    }  # it asks, it never puts or declares a token
    for grants in table.values():  # nothing outside this session
        for keys in grants.values():
            assert all(k.startswith(f"{P}/") for k in keys)


# ---- TLS and mTLS ---------------------------------------------------------------------------


def x509_text(path: Path) -> str:
    return subprocess.run(
        ["openssl", "x509", "-in", str(path), "-noout", "-text"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout


@needs_openssl
def test_mtls_setup_writes_a_ca_and_certificates_with_their_modes(tmp_path: Path) -> None:
    setup = setup_for(
        tmp_path,
        tls=True,
        mtls=True,
        router_listen=("tls/0.0.0.0:7447", "tls/10.1.2.3:7448"),
        hosts=("router.example", "127.0.0.1"),
    )
    files = write_secure_setup(setup)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        p.name for p in planned_files(setup)
    )
    for key in tmp_path.glob("*.key"):
        assert file_mode(key) == MODE_SECRET, key.name
        assert key.read_text().startswith("-----BEGIN PRIVATE KEY-----")  # PKCS#8
    for cert in [*tmp_path.glob("*.crt"), tmp_path / "ca.pem"]:
        assert file_mode(cert) == MODE_PUBLIC, cert.name
    router = x509_text(tmp_path / "router.crt")
    assert "DNS:router.example" in router
    assert "IP Address:127.0.0.1" in router
    assert "IP Address:10.1.2.3" in router  # an explicit listen address joins the SAN
    assert "TLS Web Server Authentication" in router
    assert "CA:TRUE" in x509_text(tmp_path / "ca.pem")
    for identity in IDENTITIES:
        text = x509_text(tmp_path / f"{identity}.crt")
        assert f"Subject: CN = {identity}" in text
        assert "TLS Web Client Authentication" in text
        assert "CA:FALSE" in text
    assert files.pki is not None


@needs_openssl
def test_mtls_configs_as_zenoh_reads_them(tmp_path: Path) -> None:
    setup = setup_for(tmp_path, tls=True, mtls=True, router_listen=("tls/0.0.0.0:7447",))
    files = write_secure_setup(setup)
    router_tls = zenoh_json(files.router_config, "transport/link/tls")
    assert router_tls["enable_mtls"] is True
    assert router_tls["root_ca_certificate"] == str(tmp_path / "ca.pem")
    assert router_tls["listen_certificate"] == str(tmp_path / "router.crt")
    assert zenoh_json(files.router_config, "transport/link/protocols") == ["tls"]
    for identity, path in files.client_configs.items():
        tls = zenoh_json(path, "transport/link/tls")
        assert tls["enable_mtls"] is True  # the client must say so too
        assert tls["connect_certificate"] == str(tmp_path / f"{identity}.crt")
        assert tls["connect_private_key"] == str(tmp_path / f"{identity}.key")
        assert zenoh_json(path, "transport/link/protocols") == ["tls"]
    acl = zenoh_json(files.router_config, "access_control")
    assert grants_by_identity(acl) == EXPECTED_ACL
    for subject in acl["subjects"]:  # user name AND certificate common name
        assert subject["cert_common_names"] == subject["usernames"] == [subject["id"]]


@needs_openssl
def test_tls_without_mtls_has_no_client_certificates(tmp_path: Path) -> None:
    files = write_secure_setup(setup_for(tmp_path, tls=True, router_listen=("tls/0.0.0.0:1",)))
    assert not list(tmp_path.glob("master.*[ky]"))
    router_tls = zenoh_json(files.router_config, "transport/link/tls")
    assert router_tls["enable_mtls"] is False
    assert router_tls["root_ca_certificate"] is None  # it checks no client certificate
    client_tls = zenoh_json(files.client_configs["link"], "transport/link/tls")
    assert client_tls["root_ca_certificate"] == str(tmp_path / "ca.pem")
    assert client_tls["connect_certificate"] is None


def test_tls_without_openssl_fails_naming_the_fix(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(shutil, "which", lambda _name: None)
    with pytest.raises(SecuritySetupError, match=r"openssl.*apt install openssl"):
        find_openssl()
    with pytest.raises(SecuritySetupError, match="openssl"):
        write_secure_setup(setup_for(tmp_path, tls=True, router_listen=("tls/0.0.0.0:1",)))


# ---- command line ---------------------------------------------------------------------------


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    add_secure_setup_arguments(parser)
    return run_secure_setup_command(parser.parse_args(argv))


def test_cli_writes_files_and_prints_one_command_per_host(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sec"
    argv = ["--sid", SID, "--out", str(out), "--hosts", "r.example", "--router-listen"]
    assert run_cli([*argv, "tcp/0.0.0.0:7500"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"teleop secure-setup: wrote 7 files to {out}"
    commands = [line for line in lines[1:] if line.startswith("teleop ")]
    assert commands == [
        f"teleop router --listen tcp/0.0.0.0:7500 --zenoh-config {out}/router.json5",
        f"teleop master --sid {SID} --mode client --zenoh-config {out}/master.json5",
        f"teleop slave --sid {SID} --mode client --zenoh-config {out}/slave.json5",
        f"teleop link --sid {SID} --mode client --zenoh-config {out}/link.json5",
        f"teleop operator --sid {SID} --mode client --zenoh-config {out}/operator.json5",
    ]
    assert zenoh_json(out / "slave.json5", "connect/endpoints") == ["tcp/r.example:7500"]


@needs_openssl
def test_cli_mtls_defaults_to_a_tls_endpoint(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_cli(["--sid", SID, "--out", str(tmp_path), "--mtls"]) == 0
    assert "teleop router --listen tls/0.0.0.0:7447 " in capsys.readouterr().out
    assert zenoh_json(tmp_path / "router.json5", "listen/endpoints") == ["tls/0.0.0.0:7447"]


def test_cli_error_is_one_line_and_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--sid", SID, "--out", str(tmp_path), "--tls", "--router-listen", "tcp/0.0.0.0:1"]
    assert run_cli(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("teleop secure-setup: error: router_listen: ")
    assert not list(tmp_path.iterdir())


def test_generating_files_does_not_import_zenoh() -> None:
    probe = "import sys, zenoh_teleop.common.transport.security; print('zenoh' in sys.modules)"
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=60
    )
    assert done.stdout.strip() == "False"
