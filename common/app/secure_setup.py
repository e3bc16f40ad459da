"""``teleop secure-setup``: its options, and the command that writes a secured session's files.

The files themselves (credentials, ACL, TLS material, Zenoh configs) are made by
``common.transport.security``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.transport.security import (
    DEFAULT_HOSTS,
    DEFAULT_LISTEN,
    SecureSetupConfig,
    SecuritySetupError,
    load_zenoh_configs,
    planned_files,
    setup_commands,
    write_secure_setup,
)


def add_secure_setup_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``teleop secure-setup`` to ``parser``."""
    parser.add_argument("--sid", required=True, help="session id the ACL is written for")
    parser.add_argument("--out", type=Path, required=True, help="folder for the generated files")
    parser.add_argument(
        "--router-listen",
        action="append",
        default=[],
        metavar="EP",
        help="router endpoint, repeatable (default tcp/0.0.0.0:7447, tls/0.0.0.0:7447 with --tls)",
    )
    parser.add_argument("--tls", action="store_true", help="TLS: private CA, router certificate")
    parser.add_argument(
        "--mtls", action="store_true", help="mutual TLS: also a client certificate per identity"
    )
    parser.add_argument(
        "--hosts",
        default=",".join(DEFAULT_HOSTS),
        help="comma-separated names/addresses clients use to reach the router "
        f"(certificate SAN, connect endpoints; default {','.join(DEFAULT_HOSTS)})",
    )
    parser.add_argument("--days", type=int, default=365, help="certificate validity (days)")
    parser.add_argument("--force", action="store_true", help="replace existing files in --out")


def secure_setup_from_args(args: argparse.Namespace) -> SecureSetupConfig:
    """The :class:`SecureSetupConfig` of parsed ``teleop secure-setup`` arguments."""
    tls = bool(args.tls or args.mtls)
    hosts = tuple(h.strip() for h in str(args.hosts).split(",") if h.strip())
    return SecureSetupConfig(
        sid=args.sid,
        out_dir=Path(args.out),
        router_listen=tuple(args.router_listen) or (DEFAULT_LISTEN[tls],),
        tls=tls,
        mtls=bool(args.mtls),
        hosts=hosts,
        cert_days=args.days,
        force=bool(args.force),
    )


def run_secure_setup_command(args: argparse.Namespace) -> int:
    """``teleop secure-setup``: write the files, check Zenoh parses them, print the commands.

    Returns 0, or 2 after one error line on stderr.
    """
    try:
        setup = secure_setup_from_args(args)
        files = write_secure_setup(setup)
        load_zenoh_configs([files.router_config, *files.client_configs.values()])
    except SecuritySetupError as exc:
        print(f"teleop secure-setup: error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    out = files.credentials.parent
    print(f"teleop secure-setup: wrote {len(planned_files(setup))} files to {out}")
    for line in setup_commands(setup, files):
        print(line)
    return ExitCode.OK
