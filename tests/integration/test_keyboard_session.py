"""A keyboard session in a real terminal (tmux): ``teleop run --operator keyboard``.

The run is started in a detached tmux session (its own server socket, killed on teardown, with
every process of the run). Keys are sent with ``tmux send-keys``, the screen read with
``capture-pane``; the results are read from the run's telemetry:

* three presses of W (up: ``-z`` body force, 3 x 2 N) push the master up; the slave follows one
  m2s link delay or more later;
* space returns the operator force to zero;
* the status screen shows the felt force (the coupling force on the master) and both delays;
* ``x`` ends the run with exit 0 and a ``summary.json``; ``--record`` kept the inputs;
* the recording replayed with ``--sim-time`` (``operator.profile=replay``) is what the master
  applies at every telemetry row, sample for sample.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import select
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from zenoh_teleop.common.app.launcher import teleop_command
from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.record.telemetry import TelemetryFormatError, read_telemetry
from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.master.operator_devices import KeyboardBackend, Recorder, load_recording

# a short run finishes undetermined (too short to judge its stability): exit 5, not 0
FINISHED = (ExitCode.OK, ExitCode.UNDETERMINED)

SCENARIO = load_scenario("paper-experiment", ["camera.mode=analytic"])
STEP_N = 2.0


def _tmux(sock: str, *args: str) -> str:
    out = subprocess.run(
        ["tmux", "-L", sock, *args], capture_output=True, text=True, timeout=10, check=False
    )
    return out.stdout


def _pane_pids(sock: str) -> list[int]:
    text = _tmux(sock, "list-panes", "-a", "-F", "#{pane_pid}")
    return [int(x) for x in text.split()]


def replay_matches_recording(recording_path: Path, out: Path) -> np.ndarray:
    """Replay a recording with ``--sim-time`` (``operator.profile=replay``) and check that the
    master applied it at every telemetry row, sample and hold, aligned to the tick (the row's
    time is the tick's); returns the applied operator forces (rows x 3, N)."""
    recording = load_recording(recording_path)
    duration = recording.times_s[-1]
    replay = subprocess.run(
        [
            *teleop_command(),
            "run",
            "paper-experiment",
            "--sim-time",
            "--set",
            "camera.mode=analytic",
            "--set",
            "operator.profile=replay",
            "--set",
            f"operator.replay_file='{recording_path}'",
            "--duration",
            f"{duration:.3f}",
            "--out",
            str(out),
            "--no-plots",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=150,
        check=False,
    )
    assert replay.returncode in FINISHED, replay.stderr[-2000:]
    rlog = read_telemetry(out / "telemetry" / "master.msgpack")
    t_rows = np.asarray(rlog.columns["t"], dtype=float)
    f_rows = np.asarray(rlog.columns["f_ext"], dtype=float)
    row_period_s = 1.0 / SCENARIO.run.telemetry_hz
    assert t_rows[-1] >= duration - 2 * row_period_s, (t_rows[-1], duration)  # to the end
    times = np.asarray(recording.times_s)
    forces = np.asarray([r.f for r in recording.rows])
    idx = np.searchsorted(times, t_rows + 1e-9, side="right") - 1
    want = np.where((idx >= 0)[:, None], forces[np.maximum(idx, 0)], 0.0)
    np.testing.assert_allclose(f_rows, want, rtol=0, atol=1e-12)
    return f_rows


@pytest.mark.integration
@pytest.mark.timeout(180)
@pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux (apt-get install tmux)")
def test_keyboard_session_in_tmux(tmp_path: Path) -> None:
    sock = f"teleop-test-{os.getpid()}"
    cmd = " ".join(
        [
            *teleop_command(),
            "run",
            "paper-experiment",
            "--operator",
            "keyboard",
            "--set",
            "camera.mode=analytic",
            "--duration",
            "300",
            "--record",
            "rec.msgpack",
            "--out",
            "run",
        ]
    )
    script = tmp_path / "session.sh"
    script.write_text(f"cd {tmp_path}\n{cmd}\necho $? > rc\n")
    _tmux(sock, "new-session", "-d", "-s", "op", "-x", "160", "-y", "40", f"bash {script}")
    pids = _pane_pids(sock)
    try:
        screen = lambda: _tmux(sock, "capture-pane", "-p", "-t", "op")  # noqa: E731
        wait_until(lambda: "mode engaged" in screen(), 90.0, "the engaged status screen")
        log_path = tmp_path / "run" / "telemetry" / "master.msgpack"

        def rows() -> object:
            try:
                return read_telemetry(log_path)
            except (OSError, TelemetryFormatError):
                return None

        def master_wall() -> float:
            log = rows()
            if log is None or log.n_rows == 0:  # type: ignore[attr-defined]
                return -math.inf
            return float(log.columns["wall"][-1])  # type: ignore[attr-defined]

        t_push = time.time()
        _tmux(sock, "send-keys", "-t", "op", "w", "w", "w")
        wait_until(lambda: master_wall() > t_push + 4.0, 30.0, "4 s of push")
        pushed_screen = screen()
        t_zero = time.time()
        _tmux(sock, "send-keys", "-t", "op", "Space")
        wait_until(lambda: master_wall() > t_zero + 1.5, 30.0, "1.5 s after space")
        _tmux(sock, "send-keys", "-t", "op", "x")
        rc_file = tmp_path / "rc"
        wait_until(rc_file.exists, 60.0, "the run to end after the quit key")
        assert rc_file.read_text().strip() == "0", screen()
    finally:
        _tmux(sock, "kill-server")
        for pid in pids:  # the pane's shell started the run in its process group
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)

    assert "felt force" in pushed_screen
    felt = next(line for line in pushed_screen.splitlines() if line.startswith("felt force"))
    assert "[" in felt
    delays = re.search(r"delay m->s (\d+) ms s->m (\d+) ms", pushed_screen)
    assert delays is not None, pushed_screen
    m2s_ms, s2m_ms = int(delays[1]), int(delays[2])
    assert abs(m2s_ms - 1e3 * SCENARIO.link.m2s_delay_s) < 100, pushed_screen
    assert abs(s2m_ms - 1e3 * SCENARIO.link.s2m_delay_s) < 100, pushed_screen
    assert (tmp_path / "run" / "summary.json").is_file()
    assert list((tmp_path / "run" / "plots").glob("*.png")), "no plots"
    master = read_telemetry(tmp_path / "run" / "telemetry" / "master.msgpack")
    slave = read_telemetry(tmp_path / "run" / "telemetry" / "slave.msgpack")
    m_wall, s_wall = master.columns["wall"], slave.columns["wall"]
    f_ext = np.asarray(master.columns["f_ext"], dtype=float)
    pushing = (m_wall > t_push + 0.5) & (m_wall < t_zero)
    np.testing.assert_allclose(f_ext[pushing], [[0.0, 0.0, -3 * STEP_N]] * int(pushing.sum()))
    # the telemetry keeps the input as sent, with the operator's timestamp
    sent_f = np.asarray(master.columns["op_input_f"], dtype=float)
    np.testing.assert_array_equal(sent_f[pushing], f_ext[pushing])
    assert np.all(master.columns["op_input_t"][pushing] <= m_wall[pushing])
    released = m_wall > t_zero + SCENARIO.operator.input_timeout_s
    assert released.any() and not f_ext[released].any()
    # up = the camera moves away from the target below it: p_co z grows
    m_z = np.asarray(master.columns["p_co_true"], dtype=float)[:, 2]
    s_z = np.asarray(slave.columns["p_co_true"], dtype=float)[:, 2]
    m_base = float(np.median(m_z[m_wall < t_push]))
    s_base = float(np.median(s_z[s_wall < t_push]))
    level = 0.02
    m_up = np.flatnonzero((m_wall >= t_push) & (m_z - m_base >= level))
    s_up = np.flatnonzero((s_wall >= t_push) & (s_z - s_base >= level))
    assert m_up.size and s_up.size, (m_z.max() - m_base, s_z.max() - s_base)
    lag = float(s_wall[s_up[0]] - m_wall[m_up[0]])
    assert SCENARIO.link.m2s_delay_s - 0.05 <= lag < 5.0, lag
    # the recording kept the key levels with their times (the three presses may arrive in one
    # read of the terminal)
    recording = load_recording(tmp_path / "rec.msgpack")
    levels = {r.f[2] for r in recording.rows}
    assert {0.0, -3 * STEP_N} <= levels <= {0.0, -STEP_N, -2 * STEP_N, -3 * STEP_N}, levels
    # replay the recorded session in simulated time: the master applies the recording, sample
    # and hold, at every telemetry row (aligned to the tick: the row's time is the tick's)
    f_rows = replay_matches_recording(tmp_path / "rec.msgpack", tmp_path / "replay")
    assert np.abs(f_rows[:, 2]).max() == 3 * STEP_N
    print(
        "figures:",
        {
            "slave_lag_s": round(lag, 3),
            "rows_recorded": len(recording.rows),
            "replayed_rows": len(f_rows),
        },
    )


# A 30 s keyboard session in keyboard time: (time s, keys typed) at a human's pace
KEY_SCRIPT = (
    (0.5, b"w"),
    (2.0, b"w"),
    (4.0, b"ww"),
    (7.5, b"s"),
    (9.0, b"\x1b[A"),  # arrow up: +x
    (11.0, b"q"),
    (13.5, b" "),
    (15.0, b"s"),
    (16.0, b"s"),
    (19.0, b"\x1b[D\x1b[D"),  # arrow left twice
    (22.0, b"e"),
    (24.5, b"w"),
    (27.0, b" "),
)


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_a_30_s_keyboard_recording_replays_sample_for_sample(tmp_path: Path) -> None:
    """The keyboard backend reads keys from a real pseudo-terminal and the recorder keeps its
    readings at 100 Hz for 30 s (keyboard time stepped by the test, so the run is not 30 s of
    wall clock); the replay applies that trace at every master tick."""
    master_fd, slave_fd = os.openpty()
    path = tmp_path / "rec30.msgpack"
    with os.fdopen(slave_fd, "rb", buffering=0) as tty, open(os.devnull, "w") as screen:
        backend = KeyboardBackend(stdin=tty, out=screen)
        backend.open()
        try:
            rec = Recorder(path, backend.name, 0.0)
            script = list(KEY_SCRIPT)
            for k in range(3001):  # 0 .. 30 s at 100 Hz
                t = 0.01 * k
                typed = False
                while script and script[0][0] <= t:
                    os.write(master_fd, script.pop(0)[1])
                    typed = True
                if typed:  # the keys are read in this step, as a person's would be
                    wait_until(lambda: bool(select.select([tty], [], [], 0)[0]), 2.0, "keys")
                rec.add(t, backend.read(t))
            rec.close()
        finally:
            backend.close()
            os.close(master_fd)
    recording = load_recording(path)
    assert recording.times_s[-1] == pytest.approx(30.0)
    assert len({r.f for r in recording.rows}) >= 6  # the keys changed the levels many times
    f_rows = replay_matches_recording(path, tmp_path / "replay30")
    assert len(f_rows) >= 30 * SCENARIO.run.telemetry_hz
