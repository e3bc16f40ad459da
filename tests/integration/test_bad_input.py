"""Careless users and crashing machines (issue 14, defects 3, 4, 7, 8): one clear line and a
documented exit status, never a traceback; run folders never shared or mixed.

Real ``teleop`` processes (``teleop_cli`` fixture); mounts need root (skipped otherwise).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from zenoh_teleop.common.config.errors import ExitCode

# a short run finishes undetermined (too short to judge its stability): exit 5, not 0
FINISHED = (ExitCode.OK, ExitCode.UNDETERMINED)

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import CliProcess, TeleopCli

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

CLI_TIMEOUT_S = 60.0
SHORT_SIM = ("paper-contact", "--sim-time", "--duration", "0.2", "--quiet", "--no-plots")


def one_line(proc: CliProcess, code: int = ExitCode.BAD_INPUT) -> str:
    stderr = proc.stderr()
    assert proc.popen.returncode == code, (proc.popen.returncode, stderr)
    assert "Traceback" not in stderr, stderr
    lines = proc.stderr_lines()
    assert len(lines) == 1, lines
    return lines[0]


@contextlib.contextmanager
def tmpfs(where: Path, options: str) -> Iterator[Path]:
    where.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
        capture_output=True,
        check=False,
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {result.stderr.decode().strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def test_version(teleop_cli: TeleopCli) -> None:
    proc = teleop_cli.run("--version", timeout_s=CLI_TIMEOUT_S)
    assert proc.popen.returncode in FINISHED
    assert proc.stdout().strip() == "teleop 0.1.0"


def test_unknown_command_suggests_the_closest(teleop_cli: TeleopCli) -> None:
    line = one_line(teleop_cli.run("rnu", "--quiet", timeout_s=CLI_TIMEOUT_S))
    assert line == "teleop: unknown command 'rnu'; did you mean 'run'?"


def test_unknown_scenario_suggests_the_closest(teleop_cli: TeleopCli) -> None:
    line = one_line(teleop_cli.run("run", "paper-contat", timeout_s=CLI_TIMEOUT_S))
    assert "did you mean 'paper-contact'?" in line


@pytest.mark.parametrize("command", ["plot", "export"])
def test_plot_and_export_of_a_missing_folder(teleop_cli: TeleopCli, command: str) -> None:
    line = one_line(teleop_cli.run(command, "nowhere", timeout_s=CLI_TIMEOUT_S))
    assert "nowhere is not a run folder" in line


@pytest.mark.parametrize("command", ["plot", "export"])
def test_plot_and_export_of_garbage_telemetry(teleop_cli: TeleopCli, command: str) -> None:
    tele = teleop_cli.cwd / "junk" / "telemetry"
    tele.mkdir(parents=True)
    for role in ("master", "slave"):
        (tele / f"{role}.msgpack").write_bytes(os.urandom(4000))
    line = one_line(teleop_cli.run(command, "junk", timeout_s=CLI_TIMEOUT_S))
    assert f"teleop {command}: cannot" in line and "not a telemetry log" in line
    assert not (teleop_cli.cwd / "junk" / "run.mcap").exists()


def test_hostile_scenario_file_is_one_line(teleop_cli: TeleopCli) -> None:
    (teleop_cli.cwd / "bin.toml").write_bytes(b"\x80\xfe\x00binary")
    (teleop_cli.cwd / "esc.toml").write_text('name = "../../x"\n')
    assert "not UTF-8" in one_line(teleop_cli.run("run", "bin.toml", timeout_s=CLI_TIMEOUT_S))
    line = one_line(teleop_cli.run("run", "esc.toml", "--sim-time", timeout_s=CLI_TIMEOUT_S))
    assert "name = '../../x'" in line
    assert not (teleop_cli.cwd.parent.parent / "x").exists()


def test_out_on_a_file_and_under_a_file(teleop_cli: TeleopCli) -> None:
    (teleop_cli.cwd / "f").write_text("x")
    line = one_line(teleop_cli.run("run", *SHORT_SIM, "--out", "f", timeout_s=CLI_TIMEOUT_S))
    assert line == "teleop: run folder: --out f: exists and is not a folder"
    line = one_line(teleop_cli.run("run", *SHORT_SIM, "--out", "f/r", timeout_s=CLI_TIMEOUT_S))
    assert "a part of the path is a file" in line


def test_out_on_a_read_only_mount(teleop_cli: TeleopCli) -> None:
    with tmpfs(teleop_cli.cwd / "ro", "size=1m,ro"):
        proc = teleop_cli.run("run", *SHORT_SIM, "--out", "ro/run", timeout_s=CLI_TIMEOUT_S)
        assert "read-only file system" in one_line(proc)


def test_reused_out_is_refused_then_cleaned_with_force(teleop_cli: TeleopCli) -> None:
    out = teleop_cli.cwd / "run"
    assert (
        teleop_cli.run("run", *SHORT_SIM, "--out", "run", timeout_s=90).popen.returncode in FINISHED
    )
    (out / "stale-from-a-crash.json").write_text("{}")
    line = one_line(teleop_cli.run("run", *SHORT_SIM, "--out", "run", timeout_s=90))
    assert "--out run: not empty" in line and "--force" in line
    proc = teleop_cli.run("run", *SHORT_SIM, "--out", "run", "--force", timeout_s=90)
    assert proc.popen.returncode in FINISHED, proc.stderr()
    assert not (out / "stale-from-a-crash.json").exists()


def test_a_second_run_into_a_running_runs_folder_is_refused(teleop_cli: TeleopCli) -> None:
    first = teleop_cli.start(
        "run", "paper-contact", "--sim-time", "--duration", "600", "--out", "x", "--quiet"
    )
    deadline = time.monotonic() + 60
    while not (teleop_cli.cwd / "x" / "telemetry" / "master.msgpack").exists():
        assert first.poll() is None and time.monotonic() < deadline, first.stderr()
        time.sleep(0.1)
    second = teleop_cli.run("run", *SHORT_SIM, "--out", "x", "--force", timeout_s=90)
    assert "--out x: in use by another run" in one_line(second)
    os.kill(first.pid, signal.SIGINT)
    assert first.wait(60) == ExitCode.ABORTED
    assert json.loads((teleop_cli.cwd / "x" / "summary.json").read_text())["aborted"]


@pytest.mark.timeout(300)
def test_six_runs_started_at_once_get_six_folders(teleop_cli: TeleopCli) -> None:
    procs = [teleop_cli.start("run", *SHORT_SIM) for _ in range(6)]
    for proc in procs:
        assert proc.wait(240) in FINISHED, proc.stderr()[-2000:]
    folders = {line.split(": ", 1)[1] for p in procs for line in p.stdout().splitlines()
               if line.startswith("run folder: ")}  # fmt: skip
    assert len(folders) == 6, folders
    for folder in folders:
        assert (teleop_cli.cwd / folder / "summary.json").is_file()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_full_disk_is_one_line_exit_6_and_no_temp_file(teleop_cli: TeleopCli) -> None:
    with tmpfs(teleop_cli.cwd / "full", "size=2m") as mount:
        proc = teleop_cli.run(
            "run", "--duration", "20", "--out", "full/run", "--quiet", "--no-plots", timeout_s=240
        )
        stderr = proc.stderr()
        assert proc.popen.returncode == ExitCode.DISK_FULL, (proc.popen.returncode, stderr[-2000:])
        assert "Traceback" not in stderr, stderr[-3000:]
        lines = proc.stderr_lines()
        assert lines[0] == "teleop: disk full: no space left on the device of full/run", lines
        if not (mount / "run" / "summary.json").exists():  # it did not fit: on stderr
            assert json.loads(lines[1])["aborted"], lines[1:]
        assert not list(mount.rglob("*.tmp")), list(mount.rglob("*"))
