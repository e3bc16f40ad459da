"""One recorded operator session rerun under every coupling law: ``teleop sweep`` with
``operator.profile=replay`` (simulated time, worker processes)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from zenoh_teleop.common.app.launcher import teleop_command
from zenoh_teleop.master.operator_devices import Reading, Recorder

LAWS = ("paper", "damping", "wave", "popc")


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_a_recorded_session_swept_over_the_laws(tmp_path: Path) -> None:
    recording = tmp_path / "session.msgpack"
    rec = Recorder(recording, "keyboard", 0.0)
    for k in range(200):  # 100 Hz: 0.3 s of nothing, then 6 N up
        rec.add(0.01 * k, Reading((0.0, 0.0, -6.0 if k >= 30 else 0.0)))
    rec.close()
    cmd = [
        *teleop_command(),
        "sweep",
        "paper-experiment",
        "--set",
        "camera.mode=analytic",
        "--set",
        "operator.profile=replay",
        "--set",
        f"operator.replay_file='{recording}'",
        "--grid",
        f"control.law={','.join(LAWS)}",
        "--duration",
        "2",
        "--workers",
        "2",
        "--out",
        str(tmp_path / "sweep"),
        "--no-plots",
        "--quiet",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=280, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    rows = report["rows"]
    assert sorted(r["control.law"] for r in rows) == sorted(LAWS)
    assert report["grid"] == [{"key": "control.law", "values": list(LAWS)}]
    # 2 s points are too short to call stable; none may be unstable
    assert all(r["verdict"] in ("stable", "undetermined") for r in rows), rows
    # the replayed human did work on the master under every law, and the laws differ
    assert all(r["energy_pos_master_in_j"] > 0.0 for r in rows), rows
    assert len({round(r["tracking_rmse_m"], 9) for r in rows}) > 1, rows
    print(
        "rows:",
        [(r["control.law"], r["duration_s"], r["tracking_rmse_m"], r["wall_s"]) for r in rows],
    )
