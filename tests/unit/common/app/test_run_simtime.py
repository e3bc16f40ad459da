"""``run_simtime``: a stop signal while the plots are drawn ends the run as aborted (exit 4),
with the summary written whole and saying why."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from zenoh_teleop.common.app.launcher import RunAborted
from zenoh_teleop.common.app.run_simtime import run_simtime
from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.common.record import plots
from zenoh_teleop.common.record.run_folder import read_summary
from zenoh_teleop.common.system.lifetime import StopSignals


def test_sigterm_while_plotting_aborts_with_the_summary_saying_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    drawn: list[Path] = []

    def slow_plots(out: Path) -> None:
        drawn.append(out)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5.0)  # interrupted at once by the handler
        drawn.append(out)

    monkeypatch.setattr(plots, "plot_run", slow_plots)
    scenario = load_scenario("paper-coordination", ["camera.mode=analytic"], 0.2)
    stops = StopSignals()
    try:
        with stops, pytest.raises(RunAborted) as err:
            run_simtime(scenario, tmp_path / "run", show_progress=False, plots=True)
    finally:
        stops.restore()  # leaving the block ignores SIGTERM until then (children inherit it)
    assert len(drawn) == 1
    summary = read_summary(tmp_path / "run")
    assert summary["aborted"] == "stopped by SIGTERM while drawing the plots"
    assert err.value.summary["aborted"] == summary["aborted"]
    assert summary["duration_s"] == pytest.approx(0.2, abs=0.02)  # the last telemetry row
