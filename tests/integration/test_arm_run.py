"""``teleop run`` with paper B's arm slave: master, arm slave, link and the scripted human
tracker as real processes over Zenoh on loopback (issue 7, point 5).

The human's forearm reaches the arm only as ``teleop/<sid>/human`` messages from the
``teleop human`` process; the arm node counts what it accepted. The run is short (the operator
starts pushing after 1 s); the figures of the scenario itself are in
``tests/reproduction/test_arm_teleop.py``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import TeleopCli

DURATION_S = 6.0


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_arm_avoidance_runs_distributed_with_the_human_tracker_process(
    teleop_cli: TeleopCli, tmp_path: Path
) -> None:
    proc = teleop_cli.run(
        "run", "arm-avoidance", "--duration", str(DURATION_S), "--out", "run", timeout_s=150
    )
    run_dir = tmp_path / "run"
    # 6 s is too short to show it settled: undetermined (exit 5), never unstable
    assert proc.popen.returncode == 5, proc.stderr()[-2000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["verdict"] == "undetermined", summary.get("instability")
    assert summary["runtime"] == "realtime"
    assert summary["duration_s"] == pytest.approx(DURATION_S, abs=0.1)
    for role in ("master", "slave", "link", "human"):
        assert summary["processes"][role]["exit_code"] == 0, summary["processes"]
    # what `teleop engage --run` reads to join the session: one endpoint per process
    session = json.loads((run_dir / "session.json").read_text())
    assert session["sid"] == json.loads((run_dir / "telemetry" / "slave.json").read_text())["sid"]
    assert set(session["endpoints"]) == {"master", "slave", "link", "human"}
    slave = json.loads((run_dir / "telemetry" / "slave.json").read_text())
    human = json.loads((run_dir / "telemetry" / "human.json").read_text())
    # the slave waited for the tracker, so it saw the forearm from its first ticks on (30 Hz)
    assert slave["human"]["rejected"] == 0, slave["human"]
    assert slave["human"]["accepted"] >= 0.8 * 30.0 * DURATION_S, slave["human"]
    assert human["sent"] >= slave["human"]["accepted"]
    arm = summary["arm"]
    # the forearm is 10.7 cm from the tool at the start: the distance is tracked from tick 1
    assert 0.0 < arm["min_human_distance_m"] < 0.2, arm
    # the link's delays as configured; 5 ms (not paper-experiment's 2 ms) because the 1 kHz arm
    # loop runs late on this 2-core machine, and its messages leave late with it
    link = summary["link"]
    assert link["m2s"]["delay_ms"]["median"] == pytest.approx(540.0, abs=5.0)
    assert link["s2m"]["delay_ms"]["median"] == pytest.approx(880.0, abs=5.0)
