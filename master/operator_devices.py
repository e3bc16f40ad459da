"""Operator device backends of ``teleop operator``: one small interface, keyboard and replay.

A backend is opened once, then read every period of the operator process (``read(t)`` with
``t`` the seconds since open -> a :class:`Reading`: the operator wrench in the master body
frame, N and N m, or quit), shown the newest feedback (``render``), and closed.

Master body frame = its camera frame (OpenCV: x right, y down, z along the optical axis
towards the target below). So *up* is ``-z``, *down* ``+z``, image-right ``+x``, image-up
``-y``.

**Keyboard** (stdlib only: termios raw mode). Terminals send no key-release events, so keys
set force *levels* that stay until changed:

=============  =====================================================
key            effect
=============  =====================================================
``w`` / ``s``  one step up / down (``f_z -= step`` / ``f_z += step``)
arrows         right/left: ``f_x ±= step``; up/down: ``f_y ∓= step``
``q`` / ``e``  yaw torque ``τ_z -= step_nm`` / ``τ_z += step_nm``
space          all levels to zero
Esc or ``x``   quit
=============  =====================================================

Each level is clamped to ``±max_n`` (``±max_nm``); the master applies its own limits again.

**Replay**: a recording written by :class:`Recorder` (``teleop operator --record FILE``): a
msgpack stream of one header map ``{"v": 1, "kind": "operator_recording", "src", "t0"}`` and
rows ``{"t": s since the start, "f": [3] N, "tau": [3] N m}``, replayed sample-and-hold on the
same clock; it quits after the last row.
"""

from __future__ import annotations

import bisect
import math
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final, Protocol

import msgpack
import numpy as np

from zenoh_teleop.common.bilateral.live_operator import limit_norm
from zenoh_teleop.common.bilateral.models import Wrench
from zenoh_teleop.common.bilateral.operator_wire import OperatorFeedback
from zenoh_teleop.common.config import ConfigError, OperatorConfig
from zenoh_teleop.common.math.geometry import Floats, RigidMotion, Vec3

RECORDING_KIND: Final = "operator_recording"
ZERO3: Final[Vec3] = (0.0, 0.0, 0.0)


class DeviceError(ConfigError):
    """A backend cannot start (no terminal, no file, no device): one line for the user."""


@dataclass(frozen=True)
class Reading:
    """What a backend read: the operator wrench (master body frame, N, N m), or quit."""

    f: Vec3 = ZERO3
    tau: Vec3 = ZERO3
    quit: bool = False


class OperatorBackend(Protocol):
    name: str

    def open(self) -> None: ...

    def read(self, t_s: float) -> Reading: ...

    def render(self, sent: Reading, feedback: OperatorFeedback | None) -> None: ...

    def close(self) -> None: ...


# --- keyboard ---------------------------------------------------------------------------------

_ARROWS: Final = {b"A": "up", b"B": "down", b"C": "right", b"D": "left"}
_KEYS: Final = {
    "w": "up_z",
    "s": "down_z",
    "q": "yaw_minus",
    "e": "yaw_plus",
    " ": "zero",
    "x": "quit",
    "X": "quit",
}


def parse_keys(data: bytes) -> list[str]:
    """Actions in a chunk of terminal input (``W``/``S``/``Q``/``E`` in either case).

    Arrow keys arrive as ``ESC [ A..D`` (or ``ESC O A..D``); an ``ESC`` not followed by
    ``[``/``O`` (a lone Esc key) is ``quit``. Anything else is ignored.
    """
    out: list[str] = []
    i = 0
    while i < len(data):
        b = data[i : i + 1]
        if b == b"\x1b":
            if data[i + 1 : i + 2] in (b"[", b"O") and i + 2 < len(data):
                arrow = _ARROWS.get(data[i + 2 : i + 3])
                if arrow is not None:
                    out.append(f"arrow_{arrow}")
                i += 3
                continue
            out.append("quit")
            i += 1
            continue
        ch = b.decode("latin-1")
        action = _KEYS.get(ch) or _KEYS.get(ch.lower())
        if action is not None:
            out.append(action)
        i += 1
    return out


@dataclass
class ForceLevels:
    """Force/torque levels set by key actions (body frame, N and N m)."""

    step_n: float = 2.0
    step_nm: float = 0.2
    max_n: float = 20.0
    max_nm: float = 2.0
    f: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    tau: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    quit: bool = False

    def apply(self, actions: Iterable[str]) -> None:
        moves = {
            "up_z": (self.f, 2, -self.step_n),
            "down_z": (self.f, 2, self.step_n),
            "arrow_right": (self.f, 0, self.step_n),
            "arrow_left": (self.f, 0, -self.step_n),
            "arrow_up": (self.f, 1, -self.step_n),
            "arrow_down": (self.f, 1, self.step_n),
            "yaw_minus": (self.tau, 2, -self.step_nm),
            "yaw_plus": (self.tau, 2, self.step_nm),
        }
        for action in actions:
            if action == "quit":
                self.quit = True
            elif action == "zero":
                self.f[:] = [0.0, 0.0, 0.0]
                self.tau[:] = [0.0, 0.0, 0.0]
            elif action in moves:
                vec, k, step = moves[action]
                limit = self.max_n if vec is self.f else self.max_nm
                vec[k] = min(limit, max(-limit, round(vec[k] + step, 9)))

    def reading(self) -> Reading:
        return Reading(
            (self.f[0], self.f[1], self.f[2]), (self.tau[0], self.tau[1], self.tau[2]), self.quit
        )


def _fmt(v: Sequence[float]) -> str:
    return "[" + " ".join(f"{x:+7.2f}" for x in v) + "]"


def status_lines(sent: Reading, fb: OperatorFeedback | None) -> list[str]:
    """The keyboard's status screen (also useful for any text front end)."""
    lines = [
        "teleop operator (keyboard)  W/S up/down  arrows x/y  Q/E yaw  space zero  Esc/x quit",
        f"applied force  (N)   {_fmt(sent.f)}   torque (N m) {_fmt(sent.tau)}",
    ]
    if fb is None:
        lines.append("felt force     (N)   (no feedback from the master yet)")
        return lines
    d = "n/a" if fb.d_s2m is None else f"{1e3 * fb.d_s2m:.0f} ms"
    d_m2s = "n/a" if fb.d_m2s is None else f"{1e3 * fb.d_m2s:.0f} ms"
    gap = "n/a" if fb.gap is None else f"{1e3 * fb.gap:.1f} mm"
    lines += [
        f"felt force     (N)   {_fmt(fb.f)}   torque (N m) {_fmt(fb.tau)}",
        f"master applies (N)   {_fmt(fb.f_op)}",
        f"mode {fb.mode:8s} coupling {fb.alpha:4.2f}  input {fb.op:8s}  "
        f"delay m->s {d_m2s} s->m {d}  gap {gap}",
    ]
    return lines


class KeyboardBackend:
    """Keys in the controlling terminal (raw mode, restored on close) -> force levels."""

    name = "keyboard"

    def __init__(
        self, levels: ForceLevels | None = None, stdin: IO[Any] | None = None, out: Any = None
    ) -> None:
        self.levels = levels or ForceLevels()
        self._stdin = stdin if stdin is not None else sys.stdin
        self._out = out if out is not None else sys.stdout
        self._saved: Any = None
        self._fd = -1
        self._next_render = 0.0

    def open(self) -> None:
        import termios
        import tty

        try:
            self._fd = self._stdin.fileno()
            if not os.isatty(self._fd):
                raise OSError("not a tty")
            self._saved = termios.tcgetattr(self._fd)
            tty.setcbreak(self._fd)  # keys without Enter; Ctrl-C still a signal
        except (OSError, ValueError, termios.error) as exc:
            raise DeviceError(
                f"operator backend keyboard: stdin is not a terminal ({exc}); run it in a "
                "terminal, or use --backend replay FILE"
            ) from exc
        os.set_blocking(self._fd, False)
        self._out.write("\x1b[?25l\x1b[2J")  # hide the cursor, clear

    def read(self, t_s: float) -> Reading:
        try:
            data = os.read(self._fd, 256)
        except BlockingIOError:
            data = b""
        if data:
            self.levels.apply(parse_keys(data))
        return self.levels.reading()

    def render(self, sent: Reading, feedback: OperatorFeedback | None) -> None:
        import time

        now = time.monotonic()
        if now < self._next_render:
            return
        self._next_render = now + 0.1  # 10 Hz is plenty for a human, and cheap
        text = "\x1b[H" + "".join(line + "\x1b[K\r\n" for line in status_lines(sent, feedback))
        self._out.write(text)
        self._out.flush()

    def close(self) -> None:
        if self._saved is not None:
            import termios

            os.set_blocking(self._fd, True)
            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
            self._saved = None
            self._out.write("\x1b[?25h\r\n")
            self._out.flush()


# --- record and replay ------------------------------------------------------------------------


class Recorder:
    """Writes the operator's readings with their times (s since start) as a msgpack stream."""

    def __init__(self, path: Path, src: str, t0_wall_s: float) -> None:
        try:
            self._file = path.open("wb")
        except OSError as exc:
            raise DeviceError(f"--record {path}: cannot write ({exc.strerror})") from exc
        self.rows = 0
        self._write({"v": 1, "kind": RECORDING_KIND, "src": src, "t0": t0_wall_s})

    def _write(self, obj: object) -> None:
        self._file.write(msgpack.packb(obj, use_bin_type=True))

    def add(self, t_s: float, reading: Reading) -> None:
        self._write({"t": float(t_s), "f": list(reading.f), "tau": list(reading.tau)})
        self.rows += 1
        if self.rows % 50 == 0:
            self._file.flush()  # at most ~1 s lost if the process is killed

    def close(self) -> None:
        self._file.close()


@dataclass(frozen=True)
class Recording:
    src: str
    t0_wall_s: float
    times_s: tuple[float, ...]
    rows: tuple[Reading, ...]


def _vec(x: object, what: str) -> Vec3:
    if (
        not isinstance(x, list)
        or len(x) != 3
        or not all(isinstance(e, int | float) and not isinstance(e, bool) for e in x)
        or not all(math.isfinite(e) for e in x)
    ):
        raise ValueError(f"{what} must be 3 finite numbers")
    return (float(x[0]), float(x[1]), float(x[2]))


def load_recording(path: Path) -> Recording:
    """Read a recording; a bad file is a :class:`DeviceError` naming the file and row."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DeviceError(f"replay file {path}: cannot read ({exc.strerror})") from exc
    times: list[float] = []
    rows: list[Reading] = []
    try:
        unpacker = msgpack.Unpacker(raw=False, strict_map_key=True)
        unpacker.feed(raw)
        items = list(unpacker)
        header = items[0] if items else None
        if not isinstance(header, dict) or header.get("kind") != RECORDING_KIND:
            raise ValueError("no operator_recording header")
        for n, row in enumerate(items[1:], start=1):
            if not isinstance(row, dict) or set(row) != {"t", "f", "tau"}:
                raise ValueError(f"row {n}: expected keys t, f, tau")
            t = row["t"]
            if not isinstance(t, int | float) or not math.isfinite(t) or (times and t < times[-1]):
                raise ValueError(f"row {n}: t must be finite and non-decreasing")
            times.append(float(t))
            rows.append(Reading(_vec(row["f"], f"row {n}: f"), _vec(row["tau"], f"row {n}: tau")))
        src = str(header.get("src", "replay"))
        t0 = float(header.get("t0", 0.0))
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        raise DeviceError(f"replay file {path}: {exc}") from exc
    if not rows:
        raise DeviceError(f"replay file {path}: no rows")
    return Recording(src, t0, tuple(times), tuple(rows))


class ReplayBackend:
    """A recording replayed on the operator process's clock, sample-and-hold; quits at its end."""

    name = "replay"

    def __init__(self, recording: Recording) -> None:
        self.recording = recording
        self._i = -1

    def open(self) -> None:
        self._i = -1

    def read(self, t_s: float) -> Reading:
        times = self.recording.times_s
        if t_s > times[-1]:
            return Reading(quit=True)
        while self._i + 1 < len(times) and times[self._i + 1] <= t_s:
            self._i += 1
        return self.recording.rows[self._i] if self._i >= 0 else Reading()

    def render(self, sent: Reading, feedback: OperatorFeedback | None) -> None:
        return None

    def close(self) -> None:
        return None


class RecordedOperator:
    """``[operator] profile = "replay"``: a recording as the master's operator wrench at node
    time ``t_s`` (s from the run's start = s from the recording's start), sample-and-hold, with
    the live profile's ``scale``, ``axis_mask`` and limits; zero after the last row (where the
    live master's deadman would have stopped the force). Deterministic, so it runs in simulated
    time (``--sim-time``, ``teleop sweep``) as well as in real time."""

    def __init__(self, recording: Recording, cfg: OperatorConfig) -> None:
        self.recording = recording
        self._times = list(recording.times_s)
        mask = np.array(cfg.axis_mask, dtype=float)
        self._rows = []
        for r in recording.rows:
            w = cfg.scale * mask * np.array([*r.f, *r.tau], dtype=float)
            self._rows.append(
                (limit_norm(w[:3], cfg.max_force_n), limit_norm(w[3:], cfg.max_torque_nm))
            )
        self._end_s = self._times[-1]

    def wrench(self, t_s: float, g_co_true: RigidMotion, V_true: Floats) -> Wrench:
        i = bisect.bisect_right(self._times, t_s + 1e-9) - 1
        if i < 0 or t_s > self._end_s + 1e-9:
            return Wrench(np.zeros(3), np.zeros(3))
        f, tau = self._rows[i]
        return Wrench(f.copy(), tau.copy())
