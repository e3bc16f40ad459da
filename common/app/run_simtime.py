"""``teleop run --sim-time``: one process, both nodes in lockstep, into a run folder."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from zenoh_teleop.common.app.roles import build_role
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.record.progress import ProgressBar
from zenoh_teleop.common.record.run_folder import prepare_run_dir, telemetry_dir, write_summary
from zenoh_teleop.common.record.summary import build_summary, delay_stats_ms
from zenoh_teleop.common.record.telemetry import read_telemetry
from zenoh_teleop.common.runtime.lockstep import LockstepResult, run_lockstep
from zenoh_teleop.common.system.lifetime import deferred_stop_signals, interrupt_reason


def summarize_lockstep(scenario: Scenario, result: LockstepResult) -> dict[str, Any]:
    """The summary of a simulated-time run (telemetry read back from its files)."""
    logs = {role: read_telemetry(path) for role, path in result.telemetry_paths.items()}
    reasons = [
        f"{r}: {v.reason} at t={v.t_s:.2f} s" for r, v in result.verdicts.items() if not v.stable
    ]
    link = {}
    for direction, counters in result.link.items():
        receiver = logs["slave" if direction == "m2s" else "master"]
        link[direction] = {
            "sent": counters.sent,
            "delivered": counters.delivered,
            "dropped": counters.dropped,
            "delay_ms": delay_stats_ms(receiver),
        }
    control_hz = scenario.run.control_hz
    loop = {role: {"rate_hz": control_hz, "overrun_frac": 0.0} for role in ("master", "slave")}
    return build_summary(
        scenario,
        "simtime",
        logs,
        stable=result.stable and not result.interrupted,
        instability="; ".join(reasons),
        link=link,
        loop=loop,
        rejected=result.rejected,
        extra={
            "frames_without_features": result.frames_without_features,
            "speed_x_realtime": result.speed_x_realtime,
            "warnings": result.warnings,
            "aborted": result.interrupted or None,
        },
    )


def run_simtime(
    scenario: Scenario, out: Path, show_progress: bool = True, plots: bool = True
) -> dict[str, Any]:
    """Run in simulated time and write config, telemetry, summary and plots into ``out``.

    Interrupted (Ctrl-C, SIGTERM), the partial summary and plots are written all the same
    and :class:`~zenoh_teleop.common.app.launcher.RunAborted` is raised; interrupted while
    the plots are drawn, the summary says so and the remaining plots are skipped.
    """
    prepare_run_dir(out, scenario)
    bar = ProgressBar(f"{scenario.name} (sim time)") if show_progress else None

    def progress(t_s: float, duration_s: float) -> None:
        if bar is not None:
            bar.update(t_s, duration_s, f"t={t_s:6.1f} s")

    result = run_lockstep(
        scenario, telemetry_dir(out), build_role, progress=progress, pictures_dir=out
    )
    if bar is not None:
        bar.update(result.sim_time_s, scenario.run.duration_s, f"t={result.sim_time_s:6.1f} s")
        bar.close()
    aborted = result.interrupted
    summary: dict[str, Any] | None = None
    try:
        with deferred_stop_signals():  # the summary is written whole, whatever arrives
            summary = summarize_lockstep(scenario, result)
            write_summary(out, summary)
        if plots:
            from zenoh_teleop.common.record.plots import plot_run

            plot_run(out)
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM after the run: stop drawing
        if summary is None:
            raise  # not reached: signals wait while the summary is built
        aborted = aborted or f"{interrupt_reason(exc)} while drawing the plots"
        with deferred_stop_signals():
            summary["aborted"] = aborted
            write_summary(out, summary)
    assert summary is not None
    if aborted:
        from zenoh_teleop.common.app.launcher import RunAborted

        raise RunAborted(f"{aborted} at t={result.sim_time_s:.2f} s", summary)
    return summary
