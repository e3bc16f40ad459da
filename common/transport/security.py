"""Who may command the robots: credentials, certificates and Zenoh configs for one session.

``teleop secure-setup --sid SID --out DIR`` writes everything a teleoperation session over a
router needs so that only known identities can join and each may do only its job:

* ``credentials.txt``: the router's usrpwd dictionary (``user:password`` lines), one random
  password per identity (``master``, ``slave``, ``link``, ``observer``); mode 0600.
* ``router.json5``: router mode, listen endpoints, usrpwd auth with that dictionary, and an
  access-control list with ``default_permission: "deny"`` (see :func:`access_control`).
* ``<identity>.json5``: client mode, connect endpoints, that identity's user and password
  (mode 0600: they hold the password).
* with ``--tls``: a private CA (``ca.pem``, ``ca.key``), a router certificate whose SAN lists
  ``--hosts``, and TLS-only protocol whitelists; with ``--mtls`` also one client certificate
  per identity, and the ACL subjects then require the certificate common name as well as the
  user name (both must match).

What zenoh 1.10 does with these (measured with real sessions on loopback):

* A router with a usrpwd dictionary refuses a client without credentials, with a wrong
  password or an unknown user: ``zenoh.open`` of the client raises ("Unable to connect").
* The ACL runs in the router, per face: ``ingress`` filters what a client sends, ``egress``
  what the router forwards to it. A put reaches a subscriber only if the publisher's ingress
  ``put`` and the subscriber's egress ``put`` are both allowed.
* A client sends a put only if the router told it of a matching subscriber, so a publisher
  also needs ``declare_subscriber`` on egress (the "matched" grant), for every subscriber
  key it should serve; a rule key must *include* the declared key (a subscriber on
  ``teleop/<sid>/**`` needs a rule on ``teleop/<sid>/**``), so that grant covers the
  session's whole prefix.
* Nothing the ACL denies is reported to the sender: a denied put just vanishes. A session's
  own subscribers still get its own puts (local delivery does not pass the router).

The lease is not set here: ``common.transport.net.NetConfig`` applies the file first and its own
keys
(mode, lease from the scenario's round trip, scouting, retry) on top, so the scenario's lease
always wins. Paths inside the configs are absolute: copy DIR to the same path on every host.

Certificates come from the ``openssl`` command-line tool, not from a Python package: it is on
practically every Linux and macOS host and adds no dependency. Only long-standing commands are
used (``genpkey``, ``req``, ``x509 -req -extfile``, ``verify``; tested with OpenSSL 3.0), and
the extensions rustls insists on (X.509 v3, SAN, CA basic constraints, key usages) are written
out in an extension file rather than left to version-dependent defaults. Every certificate is
checked with ``openssl verify`` against the CA. Keys: EC P-256, PKCS#8 PEM. Durations: days.
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from zenoh_teleop.common.config.errors import ConfigError

IDENTITIES = ("master", "slave", "link", "observer", "operator")
NODE_PEERS = {"master": "slave", "slave": "master"}
# Operator commands (``teleop engage``) come from the operator's side only.
COMMANDERS = frozenset({"master"})
DEFAULT_LISTEN = {False: "tcp/0.0.0.0:7447", True: "tls/0.0.0.0:7447"}
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
WILDCARD_HOSTS = ("0.0.0.0", "[::]")
PASSWORD_BYTES = 24  # 32 url-safe characters, 192 bits
MODE_SECRET = 0o600
MODE_PUBLIC = 0o644

_ENDPOINT_RE = re.compile(
    r"^(?P<proto>[a-z]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(?P<port>\d{1,5})$"
)
_DNS_RE = re.compile(r"^(?=.{1,253}$)([A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?\.?)+$")
_KEY_CHUNK_FORBIDDEN = set("/*$?# ")


class SecuritySetupError(ConfigError):
    """A secure-setup option is invalid, or the files could not be produced."""


@dataclass(frozen=True)
class Grant:
    """What one identity may do on some key expressions, as one ACL rule."""

    name: str
    messages: tuple[str, ...]
    flows: tuple[str, ...]
    key_exprs: tuple[str, ...]


@dataclass(frozen=True)
class SecureSetupConfig:
    """Options of ``teleop secure-setup``.

    ``router_listen`` endpoints are ``tcp/HOST:PORT`` (``tls/HOST:PORT`` with ``tls``);
    ``hosts`` are the names and addresses clients use to reach the router (the router
    certificate's SAN, and the hosts substituted for a wildcard listen address in the
    clients' connect endpoints). ``mtls`` implies ``tls``. ``cert_days`` in 1..3650 days.
    """

    sid: str
    out_dir: Path
    router_listen: tuple[str, ...] = (DEFAULT_LISTEN[False],)
    tls: bool = False
    mtls: bool = False
    hosts: tuple[str, ...] = DEFAULT_HOSTS
    cert_days: int = 365
    force: bool = False

    def __post_init__(self) -> None:
        _check_chunk("sid", self.sid)
        if self.mtls and not self.tls:
            raise SecuritySetupError("mtls: True needs tls: True (mutual TLS is TLS)")
        if not isinstance(self.router_listen, tuple) or not self.router_listen:
            raise SecuritySetupError(
                f"router_listen: {self.router_listen!r} must be a non-empty tuple of endpoints"
            )
        want = "tls" if self.tls else "tcp"
        for endpoint in self.router_listen:
            proto, host, port = _split_endpoint("router_listen", endpoint)
            if proto != want:
                raise SecuritySetupError(
                    f"router_listen: endpoint {endpoint!r} has protocol {proto!r}; "
                    f"allowed with tls={self.tls}: {want!r} (use --tls for tls/ endpoints)"
                )
            if not 1 <= port <= 65535:
                raise SecuritySetupError(
                    f"router_listen: endpoint {endpoint!r} has port {port}; allowed: 1..65535"
                )
            if host not in WILDCARD_HOSTS:
                _check_host("router_listen", host.strip("[]"))
        if not isinstance(self.hosts, tuple) or not self.hosts:
            raise SecuritySetupError(f"hosts: {self.hosts!r} must be a non-empty tuple of names")
        for host in self.hosts:
            _check_host("hosts", host)
        if not (isinstance(self.cert_days, int) and 1 <= self.cert_days <= 3650):
            raise SecuritySetupError(f"cert_days: {self.cert_days!r} is outside 1..3650 days")


@dataclass(frozen=True)
class PkiFiles:
    """Paths of the CA, the router's and (with mTLS) each identity's certificate and key."""

    ca_cert: Path
    ca_key: Path
    router_cert: Path
    router_key: Path
    client_certs: Mapping[str, tuple[Path, Path]]  # identity -> (certificate, key)


@dataclass(frozen=True)
class SecureSetupFiles:
    """What :func:`write_secure_setup` wrote."""

    credentials: Path
    router_config: Path
    client_configs: Mapping[str, Path]  # identity -> its client config
    pki: PkiFiles | None


def _check_chunk(field: str, value: str) -> None:
    if not isinstance(value, str) or not value or _KEY_CHUNK_FORBIDDEN & set(value):
        raise SecuritySetupError(
            f"{field}: {value!r} must be a non-empty key chunk without any of '/ * $ ? #' or spaces"
        )


def _check_host(field: str, host: str) -> None:
    if not isinstance(host, str):
        raise SecuritySetupError(f"{field}: {host!r} is not a host name or IP address")
    try:
        ipaddress.ip_address(host)
        return
    except ValueError:
        pass
    if not _DNS_RE.match(host):
        raise SecuritySetupError(f"{field}: {host!r} is not a DNS name or an IP address")


def _split_endpoint(field: str, endpoint: str) -> tuple[str, str, int]:
    match = _ENDPOINT_RE.match(endpoint) if isinstance(endpoint, str) else None
    if match is None:
        raise SecuritySetupError(
            f"{field}: endpoint {endpoint!r} is not of the form '<proto>/<host>:<port>' "
            "(e.g. 'tcp/0.0.0.0:7447'; no metadata or config suffix)"
        )
    return match["proto"], match["host"], int(match["port"])


def _endpoint_host(host: str) -> str:
    """``host`` as written in an endpoint: IPv6 addresses in brackets."""
    try:
        if ipaddress.ip_address(host).version == 6:
            return f"[{host}]"
    except ValueError:
        pass
    return host


def client_endpoints(router_listen: Sequence[str], hosts: Sequence[str]) -> tuple[str, ...]:
    """Where clients connect: each listen endpoint, a wildcard address replaced by each host."""
    out: list[str] = []
    for endpoint in router_listen:
        proto, host, port = _split_endpoint("router_listen", endpoint)
        targets = [_endpoint_host(h) for h in hosts] if host in WILDCARD_HOSTS else [host]
        out.extend(f"{proto}/{target}:{port}" for target in targets)
    return tuple(dict.fromkeys(out))


def identity_grants(sid: str, identity: str) -> tuple[Grant, ...]:
    """The ACL rules of ``identity`` in session ``sid`` (key names as in
    ``common.transport.net``)."""
    _check_chunk("sid", sid)
    p = f"teleop/{sid}"
    # Egress declare_subscriber tells a publisher who listens; without it a client never
    # sends. It must include every subscriber's key (observer: p/**), hence the prefix.
    matched = Grant("matched", ("declare_subscriber",), ("egress",), (f"{p}/**",))
    if identity in NODE_PEERS:
        peer = NODE_PEERS[identity]
        peer_keys: tuple[str, ...] = (f"{p}/net/{peer}/**", f"{p}/{peer}/**")  # link or --direct
        own_commands = f"{p}/cmd/{identity}"
        own_clock, peer_clock = f"{p}/clock/{identity}", f"{p}/clock/{peer}"
        publish: tuple[str, ...] = (f"{p}/{identity}/**", f"{p}/status/{identity}")
        if identity in COMMANDERS:
            publish = (*publish, f"{p}/cmd/**")
        if identity == "master":  # live teleoperation: input from the operator, feedback to it
            publish = (*publish, f"{p}/operator/feedback")
            peer_keys = (*peer_keys, f"{p}/operator/input")
        return (
            Grant("publish", ("put",), ("ingress",), publish),
            matched,
            Grant("subscribe", ("declare_subscriber",), ("ingress",), (*peer_keys, own_commands)),
            Grant("receive", ("put",), ("egress",), (*peer_keys, own_commands)),
            Grant("token", ("liveliness_token",), ("ingress",), (f"{p}/alive/{identity}/*",)),
            Grant("watch", ("declare_liveliness_subscriber",), ("ingress",), (f"{p}/alive/*/*",)),
            Grant("see-tokens", ("liveliness_token",), ("egress",), (f"{p}/alive/*/*",)),
            # clock offset exchange (common.transport.clock_sync): answer on its own key,
            # ask the peer's
            Grant("clock-serve", ("declare_queryable", "reply"), ("ingress",), (own_clock,)),
            Grant("clock-asked", ("query",), ("egress",), (own_clock,)),
            Grant("clock-ask", ("query",), ("ingress",), (peer_clock,)),
            Grant("clock-answer", ("declare_queryable", "reply"), ("egress",), (peer_clock,)),
        )
    if identity == "link":
        states = (f"{p}/master/state", f"{p}/slave/state")
        return (
            Grant("subscribe", ("declare_subscriber",), ("ingress",), states),
            Grant("receive", ("put",), ("egress",), states),
            Grant("publish", ("put",), ("ingress",), (f"{p}/net/**",)),
            matched,
            Grant("token", ("liveliness_token",), ("ingress",), (f"{p}/alive/link/*",)),
        )
    if identity == "operator":  # the device process of `teleop operator`: alone puts input
        feedback = (f"{p}/operator/feedback", f"{p}/status/slave")  # + the m2s delay
        return (
            Grant("publish", ("put",), ("ingress",), (f"{p}/operator/input",)),
            matched,
            Grant("subscribe", ("declare_subscriber",), ("ingress",), feedback),
            Grant("receive", ("put",), ("egress",), feedback),
            Grant("token", ("liveliness_token",), ("ingress",), (f"{p}/alive/operator/*",)),
        )
    if identity == "observer":
        return (
            Grant("subscribe", ("declare_subscriber",), ("ingress",), (f"{p}/**",)),
            Grant("receive", ("put",), ("egress",), (f"{p}/**",)),
            Grant(
                "watch",
                ("declare_liveliness_subscriber", "liveliness_query"),
                ("ingress",),
                (f"{p}/alive/**",),
            ),
            Grant("see-tokens", ("liveliness_token", "reply"), ("egress",), (f"{p}/alive/**",)),
        )
    raise SecuritySetupError(f"identity: {identity!r} is not one of {IDENTITIES}")


def client_common_name(identity: str) -> str:
    """Common name of ``identity``'s client certificate (the ACL subject with mTLS)."""
    return identity


def access_control(sid: str, mtls: bool) -> dict[str, Any]:
    """The router's ``access_control`` block: deny by default, one policy per identity.

    Subjects match the usrpwd user name; with ``mtls`` also the client certificate's common
    name (zenoh ANDs the properties of one subject).
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for identity in IDENTITIES:
        ids = []
        for grant in identity_grants(sid, identity):
            rule_id = f"{identity}-{grant.name}"
            ids.append(rule_id)
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "messages": list(grant.messages),
                    "flows": list(grant.flows),
                    "key_exprs": list(grant.key_exprs),
                }
            )
        subject: dict[str, Any] = {"id": identity, "usernames": [identity]}
        if mtls:
            subject["cert_common_names"] = [client_common_name(identity)]
        subjects.append(subject)
        policies.append({"id": identity, "rules": ids, "subjects": [identity]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def generate_passwords(identities: Iterable[str] = IDENTITIES) -> dict[str, str]:
    """A fresh random password per identity (``secrets.token_urlsafe``: no ':' or newline)."""
    return {identity: secrets.token_urlsafe(PASSWORD_BYTES) for identity in identities}


def credentials_text(passwords: Mapping[str, str]) -> str:
    """The usrpwd dictionary file: one ``user:password`` line per identity."""
    for user, password in passwords.items():
        for field, value in (("user", user), ("password", password)):
            if not value or set(value) & set(":\n\r"):
                raise SecuritySetupError(f"{field}: {value!r} must be non-empty, without ':'")
    return "".join(f"{user}:{password}\n" for user, password in passwords.items())


def _tls_block(setup: SecureSetupConfig, pki: PkiFiles, identity: str | None) -> dict[str, Any]:
    """``transport/link/tls`` for the router (``identity`` None) or a client."""
    block: dict[str, Any] = {"root_ca_certificate": str(pki.ca_cert)}
    if identity is None:
        block["listen_certificate"] = str(pki.router_cert)
        block["listen_private_key"] = str(pki.router_key)
        if not setup.mtls:
            del block["root_ca_certificate"]  # the router verifies no client certificate
    elif setup.mtls:
        cert, key = pki.client_certs[identity]
        block["connect_certificate"] = str(cert)
        block["connect_private_key"] = str(key)
    block["enable_mtls"] = setup.mtls  # both sides must say so (measured with zenoh 1.10)
    return block


def _transport(
    setup: SecureSetupConfig, usrpwd: dict[str, str], pki: PkiFiles | None, identity: str | None
) -> dict[str, Any]:
    transport: dict[str, Any] = {"auth": {"usrpwd": usrpwd}}
    if pki is not None:
        # Whitelisting tls makes a stray tcp endpoint (a CLI default, a typo) fail to open
        # instead of quietly running in clear text.
        transport["link"] = {"protocols": ["tls"], "tls": _tls_block(setup, pki, identity)}
    return transport


def router_config(
    setup: SecureSetupConfig, credentials: Path, pki: PkiFiles | None
) -> dict[str, Any]:
    """The router's Zenoh config (a JSON-able dict; no lease: the CLI sets it)."""
    return {
        "mode": "router",
        "listen": {"endpoints": list(setup.router_listen)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": _transport(setup, {"dictionary_file": str(credentials)}, pki, None),
        "access_control": access_control(setup.sid, setup.mtls),
    }


def client_config(
    setup: SecureSetupConfig, identity: str, password: str, pki: PkiFiles | None
) -> dict[str, Any]:
    """``identity``'s client-mode Zenoh config (a JSON-able dict; no lease: the CLI sets it)."""
    if identity not in IDENTITIES:
        raise SecuritySetupError(f"identity: {identity!r} is not one of {IDENTITIES}")
    usrpwd = {"user": identity, "password": password}
    return {
        "mode": "client",
        "connect": {"endpoints": list(client_endpoints(setup.router_listen, setup.hosts))},
        "scouting": {"multicast": {"enabled": False}},
        "transport": _transport(setup, usrpwd, pki, identity),
    }


def json5_text(config: Mapping[str, Any], title: str) -> str:
    """A config as JSON5 text (JSON with a comment header)."""
    return f"// {title}\n// Generated by `teleop secure-setup`.\n{json.dumps(config, indent=2)}\n"


def write_file(path: Path, data: str | bytes, mode: int) -> None:
    """Write ``path`` atomically, with exactly ``mode`` from the first byte (no umask gap)."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as out:
            out.write(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


# ---- certificates (openssl) ---------------------------------------------------------------

_CA_EXT = """[req]
distinguished_name = dn
[dn]
[ext]
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
"""

_LEAF_EXT = """[req]
distinguished_name = dn
[dn]
[ext]
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = {usage}
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
{san}"""


def _openssl(binary: str, what: str, *parts: str | Path) -> bytes:
    """Run ``openssl``; each ``str`` part is split on spaces, each Path is one argument."""
    args = [a for part in parts for a in (part.split() if isinstance(part, str) else [str(part)])]
    try:
        done = subprocess.run(
            [binary, *args], capture_output=True, check=False, timeout=60, stdin=subprocess.DEVNULL
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SecuritySetupError(f"openssl: cannot {what}: {exc}") from None
    if done.returncode != 0:
        detail = " ".join(done.stderr.decode(errors="replace").split())[:400]
        raise SecuritySetupError(f"openssl: cannot {what}: {detail}")
    return done.stdout


def find_openssl() -> str:
    """Path of the ``openssl`` tool; SecuritySetupError naming the fix if it is missing."""
    found = shutil.which("openssl")
    if found is None:
        raise SecuritySetupError(
            "tls: the openssl command-line tool is not on PATH "
            "(install it, e.g. `apt install openssl`, or run without --tls/--mtls)"
        )
    return found


def _san_line(hosts: Iterable[str]) -> str:
    names = []
    for host in dict.fromkeys(hosts):
        try:
            names.append(f"IP:{ipaddress.ip_address(host)}")
        except ValueError:
            names.append(f"DNS:{host}")
    return f"subjectAltName = {', '.join(names)}\n"


def _serial() -> str:
    return str(secrets.randbits(120) | 1)  # positive, unique with overwhelming probability


def _new_key(binary: str, path: Path) -> None:
    # Key to stdout, then written 0600 ourselves: openssl's -out would create it 0644 first.
    pem = _openssl(
        binary,
        f"generate the key {path.name}",
        "genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -pkeyopt ec_param_enc:named_curve",
    )
    write_file(path, pem, MODE_SECRET)


@dataclass(frozen=True)
class _Leaf:
    """One certificate to issue: file stem, subject common name, extended key usage, SAN."""

    name: str
    common_name: str
    usage: str
    san_hosts: tuple[str, ...] = ()


def _issue(
    binary: str, work: Path, ca: tuple[Path, Path], leaf: _Leaf, days: int
) -> tuple[Path, Path]:
    """Key and certificate of ``leaf`` signed by ``ca`` = (cert, key), next to the CA files."""
    out_dir = ca[0].parent
    key, cert = out_dir / f"{leaf.name}.key", out_dir / f"{leaf.name}.crt"
    _new_key(binary, key)
    ext = work / f"{leaf.name}.cnf"
    san = _san_line(leaf.san_hosts) if leaf.san_hosts else ""
    ext.write_text(_LEAF_EXT.format(usage=leaf.usage, san=san))
    csr = work / f"{leaf.name}.csr"
    what = f"issue the certificate of {leaf.name}"
    _openssl(
        binary,
        what,
        "req -new -key",
        key,
        f"-subj /CN={leaf.common_name} -config",
        ext,
        "-out",
        csr,
    )
    pem = _openssl(
        binary,
        what,
        "x509 -req -in",
        csr,
        "-CA",
        ca[0],
        "-CAkey",
        ca[1],
        f"-set_serial {_serial()} -days {days} -extensions ext -extfile",
        ext,
    )
    write_file(cert, pem, MODE_PUBLIC)
    _openssl(binary, f"verify {cert.name}", "verify -CAfile", ca[0], cert)
    return cert, key


def create_pki(
    out_dir: Path,
    sid: str,
    router_hosts: Sequence[str],
    client_identities: Sequence[str],
    days: int,
) -> PkiFiles:
    """A private CA, a router certificate (SAN: ``router_hosts``) and client certificates.

    Client certificates (common name :func:`client_common_name`) are made for every identity
    in ``client_identities`` (empty without mTLS). Keys are written 0600, certificates 0644.
    """
    _check_chunk("sid", sid)
    binary = find_openssl()
    ca = (out_dir / "ca.pem", out_dir / "ca.key")
    with tempfile.TemporaryDirectory(prefix="teleop-pki-") as tmp:
        work = Path(tmp)
        _new_key(binary, ca[1])
        ext = work / "ca.cnf"
        ext.write_text(_CA_EXT)
        pem = _openssl(
            binary,
            "make the CA certificate",
            "req -new -x509 -key",
            ca[1],
            f"-subj /CN=teleop-{sid}-ca -days {days} -set_serial {_serial()}",
            "-extensions ext -config",
            ext,
        )
        write_file(ca[0], pem, MODE_PUBLIC)
        router = _Leaf("router", router_hosts[0], "serverAuth", tuple(router_hosts))
        router_cert, router_key = _issue(binary, work, ca, router, days)
        clients = {
            identity: _issue(
                binary, work, ca, _Leaf(identity, client_common_name(identity), "clientAuth"), days
            )
            for identity in client_identities
        }
    return PkiFiles(ca[0], ca[1], router_cert, router_key, clients)


# ---- the whole setup ----------------------------------------------------------------------


def planned_files(setup: SecureSetupConfig) -> list[Path]:
    """Every file :func:`write_secure_setup` writes for ``setup``."""
    out = setup.out_dir
    files = [out / "credentials.txt", out / "router.json5"]
    files += [out / f"{identity}.json5" for identity in IDENTITIES]
    if setup.tls:
        files += [out / "ca.pem", out / "ca.key", out / "router.crt", out / "router.key"]
    if setup.mtls:
        files += [out / f"{identity}.{ext}" for identity in IDENTITIES for ext in ("crt", "key")]
    return files


def _router_hosts(setup: SecureSetupConfig) -> list[str]:
    """SAN of the router certificate: ``hosts`` and any explicit listen address."""
    hosts = list(setup.hosts)
    for endpoint in setup.router_listen:
        host = _split_endpoint("router_listen", endpoint)[1]
        if host not in WILDCARD_HOSTS:
            hosts.append(host.strip("[]"))
    return list(dict.fromkeys(hosts))


def write_secure_setup(setup: SecureSetupConfig) -> SecureSetupFiles:
    """Write credentials, certificates and every config into ``setup.out_dir``.

    Refuses (SecuritySetupError) to overwrite existing files unless ``setup.force``: new
    passwords would lock out hosts that still have the old configs.
    """
    out = setup.out_dir.resolve()
    setup = replace(setup, out_dir=out)
    existing = [p.name for p in planned_files(setup) if p.exists()]
    if existing and not setup.force:
        raise SecuritySetupError(
            f"out: {out} already holds {', '.join(existing)}; use --force to replace them "
            "(hosts with the old configs will be locked out)"
        )
    try:
        out.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise SecuritySetupError(f"out: cannot create {out}: {exc.strerror}") from None
    pki = None
    if setup.tls:
        clients = IDENTITIES if setup.mtls else ()
        pki = create_pki(out, setup.sid, _router_hosts(setup), clients, setup.cert_days)
    passwords = generate_passwords()
    credentials = out / "credentials.txt"
    write_file(credentials, credentials_text(passwords), MODE_SECRET)
    router = out / "router.json5"
    title = f"Zenoh router of teleop session {setup.sid!r}"
    write_file(router, json5_text(router_config(setup, credentials, pki), title), MODE_PUBLIC)
    clients_written = {}
    for identity in IDENTITIES:
        path = out / f"{identity}.json5"
        config = client_config(setup, identity, passwords[identity], pki)
        title = f"Zenoh client {identity!r} of teleop session {setup.sid!r}; holds a password"
        write_file(path, json5_text(config, title), MODE_SECRET)
        clients_written[identity] = path
    return SecureSetupFiles(credentials, router, clients_written, pki)


def setup_commands(setup: SecureSetupConfig, files: SecureSetupFiles) -> list[str]:
    """The commands to run on each host, with the files each host needs, as printable lines."""
    listen = " ".join(f"--listen {endpoint}" for endpoint in setup.router_listen)
    out = files.router_config.parent
    tls = ["ca.pem"] if files.pki is not None else []

    def needs(identity: str) -> str:
        certs = [f"{identity}.crt", f"{identity}.key"] if setup.mtls else []
        return ", ".join([f"{identity}.json5", *tls, *certs])

    router_needs = ["router.json5", "credentials.txt"]
    if files.pki is not None:
        router_needs += ["router.crt", "router.key", *tls]
    lines = [
        f"# Copy these files to the same folder ({out}) on each host; keep ca.key offline.",
        f"# router host ({', '.join(router_needs)}):",
        f"teleop router {listen} --zenoh-config {files.router_config}",
    ]
    for role in ("master", "slave", "link", "operator"):
        lines += [
            f"# {role} host ({needs(role)}):",
            f"teleop {role} --sid {setup.sid} --mode client "
            f"--zenoh-config {files.client_configs[role]}",
        ]
    lines += [
        f"# read-only monitor ({needs('observer')}): open a Zenoh session with "
        f"zenoh.Config.from_file('{files.client_configs['observer']}')",
    ]
    return lines


def load_zenoh_configs(paths: Iterable[Path]) -> None:
    """Parse every file with ``zenoh.Config.from_file``; SecuritySetupError naming a bad one."""
    import zenoh  # only here: generating files needs no zenoh

    for path in paths:
        try:
            zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise SecuritySetupError(f"zenoh rejects {path}: {exc}") from None
