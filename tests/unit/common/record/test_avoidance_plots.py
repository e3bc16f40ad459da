"""common/avoidance_plots.py: the tool-path figure of an arm run with a human."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.common.record.avoidance_plots import plot_run_tool_path
from zenoh_teleop.common.record.run_folder import prepare_run_dir
from zenoh_teleop.common.record.telemetry import TelemetryWriter, read_telemetry


def _slave_log(run: Path, with_tool: bool) -> Path:
    path = run / "telemetry" / "slave.msgpack"
    writer = TelemetryWriter(path, header={"role": "slave"})
    for k in range(50):
        y = 0.8 + 0.01 * k
        row: dict[str, object] = {"t": 0.01 * k}
        if with_tool:
            row["tool_p_w"] = [0.0, y, 0.55 + 0.1 * np.exp(-((y - 1.0) ** 2) / 0.01)]
        writer.write(row)
    writer.close()
    return path


def test_arm_run_with_a_human_gets_a_tool_path_png(tmp_path: Path) -> None:
    run = prepare_run_dir(
        tmp_path / "av", load_scenario("arm-avoidance", ["human.source=scripted"])
    )
    out = plot_run_tool_path(run, read_telemetry(_slave_log(run, True)))
    assert out is not None and out.name == "tool_path.png" and out.stat().st_size > 10_000


def test_no_figure_without_a_human_or_without_the_tool_column(tmp_path: Path) -> None:
    run = prepare_run_dir(tmp_path / "c", load_scenario("arm-contact", []))
    assert plot_run_tool_path(run, read_telemetry(_slave_log(run, True))) is None
    run2 = prepare_run_dir(
        tmp_path / "a", load_scenario("arm-avoidance", ["human.source=scripted"])
    )
    assert plot_run_tool_path(run2, read_telemetry(_slave_log(run2, False))) is None
