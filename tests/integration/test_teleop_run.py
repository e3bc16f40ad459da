"""``teleop run`` end to end: master, slave and link as real processes over Zenoh on loopback.

Runs are shortened (20-25 s of a 500 Hz loop on a shared 2-core machine); every wait is a
condition polled against a deadline. The run folder layout and the summary keys checked here
are those of ARCHITECTURE.md ("Outputs of a run").
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.record.telemetry import (
    TelemetryLog,
    last_row_time_s,
    read_telemetry,
)
from zenoh_teleop.common.runtime.waiting import wait_until

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import CliProcess, TeleopCli

NODES = ("master", "slave")
PLOTS = ("poses.png", "forces.png", "link_delay.png")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# paper-experiment's link: 0.54 s master->slave, 0.88 s slave->master (ms). The measured
# one-way delay adds both Zenoh hops and the receiver's timestamp to the link's hold: medians
# 540.3-541.1 ms on a quiet machine, 542.2 ms once on a busy one (relay p99 late by 24 ms).
M2S_MS, S2M_MS, DELAY_TOL_MS = 540.0, 880.0, 3.0
# Operator: 8 N sine at 0.1 Hz, the master moves about +-0.5 m along z. Measured rmse_z_m:
# 0.081, 0.081, 0.082 m in three real-time 20 s runs, 0.082 m in simulated time; it is the
# slave lagging 0.54 s behind the master. A slave that did not follow would give ~0.35 m
# (rms of the master's own motion); 0.15 m leaves ~2x margin for load on a shared machine.
RMSE_Z_BOUND_M = 0.15
# The contact scenario damped (B = 5 on every axis) so all axes settle within 25 s.
CONTACT_ARGS = (
    "paper-contact",
    "--set",
    "environment.B_sp=[5.0, 5.0, 5.0]",
    "--set",
    "environment.B_sr=[5.0, 5.0, 5.0]",
    "--duration",
    "40",  # real-time and sim-time transients start a few ms apart; 40 s lets both settle
)
AGREE_REL = 0.02
ENGAGED_BEFORE_KILL_S = 4.0


def load_summary(run_dir: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    return data


def assert_finished_run(proc: CliProcess, run_dir: Path) -> dict[str, Any]:
    """Finished, the run folder printed, not unstable; returns the summary.

    These runs are seconds long: too short to show a settled state, so their verdict is
    ``undetermined`` (exit 5) unless it is ``stable`` (exit 0), and never ``unstable``.
    """
    rc = proc.popen.returncode
    assert rc in (ExitCode.OK, ExitCode.UNDETERMINED), (rc, proc.stderr()[-2000:])
    assert f"run folder: {run_dir.name}" in proc.stdout()
    summary = load_summary(run_dir)
    assert summary["verdict"] in ("stable", "undetermined"), summary.get("instability")
    assert summary["stable"] is (summary["verdict"] == "stable")
    assert rc == (ExitCode.OK if summary["verdict"] == "stable" else ExitCode.UNDETERMINED)
    return summary


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_default_scenario_runs_distributed_and_writes_a_full_run_folder(
    teleop_cli: TeleopCli, tmp_path: Path
) -> None:
    duration_s = 20.0
    run_dir = tmp_path / "run"
    proc = teleop_cli.run(
        "run", "paper-experiment", "--duration", str(duration_s), "--out", "run", timeout_s=120
    )
    summary = assert_finished_run(proc, run_dir)

    assert summary["runtime"] == "realtime"
    assert summary["scenario"] == "paper-experiment"
    assert summary["duration_s"] == pytest.approx(duration_s, abs=0.1)
    assert summary["aborted"] is None
    link = summary["link"]
    assert link["m2s"]["delay_ms"]["median"] == pytest.approx(M2S_MS, abs=DELAY_TOL_MS)
    assert link["s2m"]["delay_ms"]["median"] == pytest.approx(S2M_MS, abs=DELAY_TOL_MS)
    for direction in ("m2s", "s2m"):
        assert link[direction]["delivered"] > 0
        assert link[direction]["dropped"] == 0  # the scenario's link has no loss
    assert summary["tracking"]["rmse_z_m"] < RMSE_Z_BOUND_M, summary["tracking"]
    for role in NODES:
        rate = summary["loop"][role]["rate_hz"]
        # 500 Hz nominal; half of it means the loop is starved, not paced
        assert isinstance(rate, float) and 250.0 < rate <= 510.0, (role, rate)
    for role in ("master", "slave", "link"):
        assert summary["processes"][role]["exit_code"] == 0, summary["processes"]

    for name in PLOTS:
        png = run_dir / "plots" / name
        assert png.is_file(), png
        assert png.read_bytes()[:8] == PNG_MAGIC, png
    assert (run_dir / "config.toml").is_file()
    for role in NODES:
        log = read_telemetry(run_dir / "telemetry" / f"{role}.msgpack")
        assert not log.truncated, role
        assert log.header["role"] == role
        assert log.header["runtime"] == "realtime"
        t = np.asarray(log.columns["t"], dtype=float)
        assert t[-1] == pytest.approx(duration_s, abs=0.1), role
        assert np.all(np.diff(t) > 0), role
        names = [e["name"] for e in log.events]
        assert "engaged" in names and names[-1] == "finished", (role, names)
        assert log.events[-1]["reason"] == "completed", log.events[-1]


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_real_time_and_sim_time_reach_the_same_steady_state(
    teleop_cli: TeleopCli, tmp_path: Path
) -> None:
    sim = teleop_cli.run("run", *CONTACT_ARGS, "--sim-time", "--out", "sim", timeout_s=60)
    sim_summary = assert_finished_run(sim, tmp_path / "sim")
    real = teleop_cli.run("run", *CONTACT_ARGS, "--no-plots", "--out", "real", timeout_s=120)
    real_summary = assert_finished_run(real, tmp_path / "real")

    assert sim_summary["runtime"] == "simtime"
    assert real_summary["runtime"] == "realtime"
    for key in ("f_en", "tau_en", "dp_ms", "dzeta_ms"):
        s = np.asarray(sim_summary["steady"][key], dtype=float)
        r = np.asarray(real_summary["steady"][key], dtype=float)
        assert np.linalg.norm(s) > 0.1, (key, s)  # the comparison below is not 0 vs 0
        rel = float(np.linalg.norm(r - s) / np.linalg.norm(s))
        assert rel <= AGREE_REL, (key, s.tolist(), r.tolist(), rel)


def pids_of(proc: CliProcess, command: str) -> list[int]:
    """The launcher's children running ``python -P -m common.app.cli <command> ...``."""
    return [
        pid
        for pid, argv in proc.children().items()
        if argv[1:5] == ["-P", "-m", "zenoh_teleop.common.app.cli", command]
    ]


def process_gone(pid: int) -> bool:
    """True if ``pid`` no longer runs (gone, or a zombie nobody reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat[stat.rindex(")") + 2] == "Z"


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_killing_the_link_aborts_the_run_and_keeps_the_telemetry(
    teleop_cli: TeleopCli, tmp_path: Path
) -> None:
    run_dir = tmp_path / "run"
    tele = run_dir / "telemetry"
    proc = teleop_cli.start(
        "run", "paper-experiment", "--duration", "60", "--out", "run", "--quiet", "--no-plots"
    )

    def engaged_for_a_while() -> bool:
        assert proc.poll() is None, ("launcher exited early", proc.stderr()[-2000:])
        return all(
            last_row_time_s(tele / f"{role}.msgpack") >= ENGAGED_BEFORE_KILL_S for role in NODES
        )

    # Rows reach the file once a second: killing only after several flushes lets the test
    # tell "the rows up to the kill survived" from "only the first flush survived".
    wait_until(
        engaged_for_a_while, 60.0, f"both nodes' telemetry to pass t={ENGAGED_BEFORE_KILL_S} s"
    )
    children = {cmd: pids_of(proc, cmd) for cmd in ("master", "slave", "link")}
    assert all(len(p) == 1 for p in children.values()), children
    (link_pid,) = children["link"]

    kill_wall = time.time()
    os.kill(link_pid, signal.SIGKILL)
    rc = proc.wait(30.0)

    stderr = proc.stderr()
    assert rc == ExitCode.ABORTED, (rc, stderr[-2000:])
    assert "link process died" in stderr, stderr
    assert "Traceback" not in stderr, stderr
    assert len(proc.stderr_lines()) == 1, stderr
    for pids in children.values():  # the launcher left no child behind
        assert all(process_gone(p) for p in pids), children

    summary = load_summary(run_dir)
    assert summary["aborted"] and "link process died" in summary["aborted"], summary["aborted"]
    assert summary["stable"] is False
    assert summary["processes"]["link"]["exit_code"] == -signal.SIGKILL
    for role in NODES:  # stopped by the launcher (SIGTERM), not left running or killed
        assert summary["processes"][role]["exit_code"] == 0, summary["processes"]
    for role in NODES:
        log: TelemetryLog = read_telemetry(tele / f"{role}.msgpack")
        assert not log.truncated, role  # the node closed its log cleanly
        wall = np.asarray(log.columns["wall"], dtype=float)
        assert wall.size > 0 and np.all(np.isfinite(wall)), role
        assert kill_wall - wall[0] >= ENGAGED_BEFORE_KILL_S - 0.5, (role, kill_wall - wall[0])
        # the launcher stops the nodes right after the kill; nothing of the last second is lost
        assert abs(wall[-1] - kill_wall) < 1.5, (role, wall[-1] - kill_wall)
