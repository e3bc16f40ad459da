"""Command line of ``teleop operator`` (arguments and the one function they call)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from zenoh_teleop.common.config import ConfigError


def add_operator_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend",
        choices=("keyboard", "replay", "gamepad", "spacemouse"),
        default="keyboard",
        help="input device: keyboard (this terminal), replay (a --record file), gamepad or "
        "spacemouse (extra: pip install 'zenoh-teleop[devices]')",
    )
    p.add_argument("--file", type=Path, default=None, help="the recording to replay")
    p.add_argument("--record", type=Path, default=None, help="record the inputs to this file")
    p.add_argument("--rate", type=float, default=100.0, help="input messages per second (1..1000)")
    p.add_argument("--src", default=None, help="source name in the messages (default: backend)")
    p.add_argument("--step-n", type=float, default=2.0, help="keyboard force step (N)")
    p.add_argument("--step-nm", type=float, default=0.2, help="keyboard torque step (N m)")
    p.add_argument("--max-n", type=float, default=20.0, help="keyboard force level limit (N)")
    p.add_argument("--max-nm", type=float, default=2.0, help="keyboard torque level limit (N m)")


def add_run_operator_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--operator",
        choices=("keyboard", "replay", "gamepad", "spacemouse"),
        default=None,
        help="drive the master yourself: this backend runs in the foreground (sets "
        "operator.profile=live; the keyboard's quit key ends the run)",
    )
    p.add_argument(
        "--operator-file", type=Path, default=None, help="recording for --operator replay"
    )
    p.add_argument("--record", type=Path, default=None, help="record the operator's inputs here")


def run_foreground_operator(args: argparse.Namespace) -> Any:
    """The foreground callable of ``teleop run --operator`` (None without ``--operator``)."""
    if args.operator is None:
        return None
    from zenoh_teleop.common.app.operator import run_operator

    backend = _backend(args.operator, args.operator_file, 2.0, 0.2, 20.0, 2.0)
    record = args.record

    def foreground(session: Any, sid: str, stop: Any) -> str:
        _, stats = run_operator(session, sid, backend, stop, 100.0, None, record)
        return stats.reason

    return foreground


def _backend(
    kind: str, file: Path | None, step_n: float, step_nm: float, max_n: float, max_nm: float
) -> Any:
    from zenoh_teleop.master.operator_devices import (
        ForceLevels,
        KeyboardBackend,
        ReplayBackend,
        load_recording,
    )

    if kind in ("gamepad", "spacemouse"):
        from zenoh_teleop.master.operator_hw import GamepadBackend, SpaceMouseBackend

        hw = GamepadBackend if kind == "gamepad" else SpaceMouseBackend
        return hw(max_n=max_n, max_nm=max_nm)
    if kind == "replay":
        if file is None:
            raise ConfigError("the replay backend needs a file (written by --record)")
        return ReplayBackend(load_recording(file))
    return KeyboardBackend(ForceLevels(step_n, step_nm, max_n, max_nm))


def _check(name: str, value: float, lo: float, hi: float) -> None:
    if not (lo <= value <= hi):  # NaN fails too
        raise ConfigError(f"{name} = {value!r}: must be a finite number in [{lo}, {hi}]")


def run_operator_command(args: argparse.Namespace, net: Any) -> int:
    from zenoh_teleop.common.app.operator import run_operator
    from zenoh_teleop.common.runtime.realtime import StopFlag
    from zenoh_teleop.common.transport.net import open_session

    _check("--rate", args.rate, 1.0, 1000.0)
    for name, value, hi in (
        ("--step-n", args.step_n, 1e3),
        ("--step-nm", args.step_nm, 1e2),
        ("--max-n", args.max_n, 1e4),
        ("--max-nm", args.max_nm, 1e3),
    ):
        _check(name, value, 0.0, hi)
    backend = _backend(args.backend, args.file, args.step_n, args.step_nm, args.max_n, args.max_nm)
    stop = StopFlag()
    stop.install()
    session = open_session(net)
    try:
        code, stats = run_operator(
            session, args.sid, backend, stop, args.rate, args.src, args.record
        )
    finally:
        session.close()
    print(
        f"teleop operator: {stats.reason or 'ended'}; sent {stats.sent} inputs, "
        f"received {stats.feedback} feedback messages",
        file=sys.stderr,
    )
    return code


def add_master_operator_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--operator",
        choices=("keyboard", "replay", "gamepad", "spacemouse"),
        default=None,
        help="drive this master yourself: the node runs as a child process (operator.profile="
        "live) and this backend in the foreground; its quit key stops the node",
    )
    p.add_argument("--operator-file", type=Path, default=None, help="recording for replay")
    p.add_argument("--record", type=Path, default=None, help="record the operator's inputs here")
    p.add_argument(
        "--operator-zenoh-config",
        default=None,
        help="Zenoh config of the operator's session (secured: operator.json5)",
    )


_OPERATOR_OPTIONS = ("--operator", "--operator-file", "--record", "--operator-zenoh-config")


def _without_operator_options(argv: list[str]) -> list[str]:
    out: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
            continue
        name = arg.split("=", 1)[0]
        if name in _OPERATOR_OPTIONS:
            skip = "=" not in arg
            continue
        out.append(arg)
    return out


def run_master_with_operator(args: argparse.Namespace, net: Any) -> int:
    """``teleop master --operator BACKEND``: the master node as a child process (same
    arguments, ``operator.profile=live``, its output in ``<out>/logs/master.log``) and the
    operator backend in this terminal; the backend's quit (or the node's end) stops both.
    Returns the node's exit code."""
    import os
    import signal
    import subprocess
    import threading
    from dataclasses import replace

    from zenoh_teleop.common.app.launcher import teleop_command
    from zenoh_teleop.common.app.operator import run_operator
    from zenoh_teleop.common.runtime.realtime import StopFlag
    from zenoh_teleop.common.transport.net import open_session

    backend = _backend(args.operator, args.operator_file, 2.0, 0.2, 20.0, 2.0)
    out = args.out if args.out is not None else Path("runs") / f"master-{args.sid}"
    (out / "logs").mkdir(parents=True, exist_ok=True)
    child_argv = [*_without_operator_options(args.argv), "--set", "operator.profile=live"]
    if args.out is None:
        child_argv += ["--out", str(out)]
    # the operator joins where the master listens (on this host) and where it connects
    local = tuple(ep.replace("0.0.0.0", "127.0.0.1") for ep in args.listen)
    op_net = replace(
        net,
        mode="peer" if net.mode == "peer" else "client",
        listen=(),
        connect=local + tuple(args.connect),
        config_file=args.operator_zenoh_config or net.config_file,
    )
    with open(out / "logs" / "master.log", "wb") as log:
        child = subprocess.Popen(
            [*teleop_command(), *child_argv],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
    stop = StopFlag()
    stop.install()

    def watch_child() -> None:
        child.wait()
        stop.set()

    threading.Thread(target=watch_child, name="master", daemon=True).start()
    try:
        session = open_session(op_net)
        try:
            run_operator(session, args.sid, backend, stop, 100.0, None, args.record)
        finally:
            session.close()
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGTERM)
        code = child.wait(30.0)
    print(f"teleop master: node exited with {code} (log: {out / 'logs' / 'master.log'})")
    return code
