"""Operator backends: key parsing, force levels, keyboard on a real pseudo-terminal, replay."""

from __future__ import annotations

import io
import os
from pathlib import Path

import pytest

from zenoh_teleop.common.bilateral.operator_wire import OperatorFeedback
from zenoh_teleop.master.operator_devices import (
    DeviceError,
    ForceLevels,
    KeyboardBackend,
    Reading,
    Recorder,
    ReplayBackend,
    load_recording,
    parse_keys,
    status_lines,
)


def test_parse_keys() -> None:
    keys = ["up_z", "up_z", "down_z", "yaw_minus", "yaw_plus", "zero", "quit"]
    assert parse_keys(b"wWsqE x") == keys
    assert parse_keys(b"\x1b[A\x1b[B\x1b[C\x1b[D\x1bOA") == [
        "arrow_up",
        "arrow_down",
        "arrow_right",
        "arrow_left",
        "arrow_up",
    ]
    assert parse_keys(b"\x1b") == ["quit"]  # a lone Esc
    assert parse_keys(b"z1\x00") == []


def test_levels_step_clamp_and_zero() -> None:
    lv = ForceLevels(step_n=2.0, step_nm=0.5, max_n=5.0, max_nm=1.0)
    lv.apply(["up_z"] * 2 + ["arrow_right", "arrow_up", "yaw_plus"] * 1)
    assert lv.reading() == Reading((2.0, -2.0, -4.0), (0.0, 0.0, 0.5))
    lv.apply(["up_z"] * 10 + ["yaw_plus"] * 10)
    assert lv.f[2] == -5.0 and lv.tau[2] == 1.0
    lv.apply(["zero"])
    assert lv.reading() == Reading()
    lv.apply(["quit"])
    assert lv.reading().quit


def test_keyboard_in_a_real_pseudo_terminal() -> None:
    master_fd, slave_fd = os.openpty()
    try:
        out = io.StringIO()
        with os.fdopen(slave_fd, "rb", buffering=0, closefd=False) as tty_in:
            kb = KeyboardBackend(ForceLevels(step_n=1.0), stdin=tty_in, out=out)
            kb.open()
            try:
                assert kb.read(0.0) == Reading()
                os.write(master_fd, b"ss\x1b[C")
                r = kb.read(0.1)
                assert r.f == (1.0, 0.0, 2.0)
                kb.render(r, None)
                assert "applied force" in out.getvalue()
                os.write(master_fd, b" ")
                assert kb.read(0.2) == Reading()
                os.write(master_fd, b"x")
                assert kb.read(0.3).quit
            finally:
                kb.close()
    finally:
        os.close(master_fd)
        os.close(slave_fd)


def test_keyboard_without_a_terminal_is_one_clear_error(tmp_path: Path) -> None:
    with (
        (tmp_path / "f").open("w+b") as not_a_tty,
        pytest.raises(DeviceError, match="stdin is not a terminal"),
    ):
        KeyboardBackend(stdin=not_a_tty).open()


def test_status_screen_shows_the_felt_force() -> None:
    fb = OperatorFeedback(
        "s",
        1,
        0.0,
        0.0,
        (0.0, 0.0, -3.5),
        (0, 0, 0),
        (0, 0, 4.0),
        (0, 0, 0),
        "engaged",
        1.0,
        "live",
        0.88,
        0.01,
        d_m2s=0.541,
    )
    text = "\n".join(status_lines(Reading((0, 0, 4.0)), fb))
    assert "felt force" in text and "-3.50" in text
    assert "delay m->s 541 ms s->m 880 ms" in text


def test_record_then_replay_sample_and_hold(tmp_path: Path) -> None:
    path = tmp_path / "session.msgpack"
    rec = Recorder(path, "keyboard", 123.0)
    rec.add(0.0, Reading())
    rec.add(0.5, Reading((0.0, 0.0, 2.0)))
    rec.add(1.0, Reading((0.0, 0.0, 4.0), (0.0, 0.0, 0.2)))
    rec.close()
    recording = load_recording(path)
    assert recording.src == "keyboard" and recording.times_s == (0.0, 0.5, 1.0)
    rb = ReplayBackend(recording)
    rb.open()
    assert rb.read(0.49) == Reading()
    assert rb.read(0.5).f == (0.0, 0.0, 2.0)
    assert rb.read(0.99).f == (0.0, 0.0, 2.0)
    assert rb.read(1.0).tau == (0.0, 0.0, 0.2)
    assert rb.read(1.01).quit


@pytest.mark.parametrize(
    ("content", "match"),
    [(b"", "no operator_recording header"), (b"\x81\xa1a\x01", "no operator_recording header")],
)
def test_bad_recording_is_one_clear_error(tmp_path: Path, content: bytes, match: str) -> None:
    path = tmp_path / "bad.msgpack"
    path.write_bytes(content)
    with pytest.raises(DeviceError, match=match):
        load_recording(path)
    with pytest.raises(DeviceError, match="cannot read"):
        load_recording(tmp_path / "missing.msgpack")


def test_replay_profile_reproduces_the_recording_tick_for_tick(tmp_path: Path) -> None:
    from zenoh_teleop.common.config import load_scenario
    from zenoh_teleop.master.node import build_master

    path = tmp_path / "session.msgpack"
    rec = Recorder(path, "keyboard", 0.0)
    levels = [0.0, -2.0, -4.0, -6.0, 0.0, 2.0]
    times = [0.01 * k for k in range(60)]  # a 100 Hz recording, 0.6 s
    for k, t in enumerate(times):
        rec.add(t, Reading((0.0, 0.0, levels[k // 10]), (0.0, 0.0, 0.1 * (k // 10))))
    rec.close()
    scenario = load_scenario(
        "paper-experiment",
        ["camera.mode=analytic", "operator.profile=replay", f"operator.replay_file='{path}'"],
    )
    node = build_master(scenario, "s1", lambda: 0.0)
    try:
        applied = []
        for _ in range(350):  # 0.7 s at 500 Hz
            t = node.t_s
            node.tick()
            applied.append((t, node.last_external.force[2], node.last_external.torque[2]))
    finally:
        node.close()
    for t, fz, tz in applied:
        k = round(t * 1e6) // 10_000  # the newest row at or before t (rows every 10 ms)
        want = (levels[k // 10], 0.1 * (k // 10)) if t <= times[-1] + 1e-9 else (0.0, 0.0)
        assert (fz, tz) == pytest.approx(want, abs=1e-12), t


def test_replay_profile_needs_a_readable_file(tmp_path: Path) -> None:
    from zenoh_teleop.common.config import ConfigError, load_scenario
    from zenoh_teleop.master.node import build_master

    with pytest.raises(ConfigError, match=r"operator\.replay_file"):
        load_scenario("paper-experiment", ["operator.profile=replay"])
    scenario = load_scenario(
        "paper-experiment", ["operator.profile=replay", f"operator.replay_file='{tmp_path}/no'"]
    )
    with pytest.raises(DeviceError, match="cannot read"):
        build_master(scenario, "s1", lambda: 0.0)
