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
