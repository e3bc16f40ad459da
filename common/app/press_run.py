"""The ``arm-press`` run: paper B's autonomous press task (Section 6.1) as a run folder.

A scenario with ``[robot] slave = "arm"`` and ``[arm] task = "press"`` has no master and no
link: :func:`run_press` runs :func:`slave.arm_task.run_press_task` (settle, approach, press
``arm.press_depth_m`` along the *estimated* inward normal with the trapezoidal profile, hold
2 s, release, retreat) with the world and controller of ``[arm]`` (camera calibration error
keys included), and writes ``config.toml``, ``telemetry/arm.msgpack`` (rows at
``run.telemetry_hz``), ``summary.json`` and ``plots/press.png`` (paper B Figs. 5-6). The
plan fixes the run's length (``run.duration_s`` does not apply); ``arm.estimate_error_*`` is
the EKF's initial estimate error.

The summary's ``arm`` section (N, N m, mm, degrees; steady = mean over the last
``run.steady_window_s`` of the hold, before the release):

* ``press_force_n``: steady normal force of the surface on the tool (> 0 pressing; the paper
  plots it negative);
* ``press_target_force_n``: what a perfect estimate gives, the series law
  ``K_p K_s / (K_p + K_s) * depth`` with ``K_p`` the impedance stiffness along the tool axis
  (``arm.K_p[2]``) and ``K_s`` the surface stiffness (the paper's 50 N is ``K_p * depth`` on a
  surface taken as rigid);
* ``press_force_error_n = press_force_n - press_target_force_n`` (signed);
* ``press_moment_nm``: norm of the steady mean contact moment about the tip;
* ``peak_contact_force_n``; the EKF's steady errors ``estimate_position_err_mm``,
  ``estimate_rotation_err_deg``, ``surface_offset_err_mm`` (estimated plane above the true one
  at the tip) and ``surface_normal_err_deg``.

``stable`` is False when a series is not finite or the force leaves the F/T sensor's range.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.record.run_folder import prepare_run_dir, telemetry_dir, write_summary
from zenoh_teleop.common.record.telemetry import TelemetryWriter, read_telemetry
from zenoh_teleop.slave.arm_task import ArmTaskResult

SENSOR_RANGE_N = 130.0  # paper B's F/T sensor range (N)
_SCALARS = (
    "normal_force_n",
    "depth_m",
    "planned_depth_m",
    "plane_offset_error_m",
    "plane_normal_error_rad",
    "estimate_position_error_m",
    "estimate_rotation_error_rad",
)
_VECTORS = ("contact_moment_nm", "tool_p", "planned_p")


def is_press(scenario: Scenario) -> bool:
    """Whether the scenario is the autonomous press task (no master, no link)."""
    return scenario.robot.slave == "arm" and scenario.arm.task == "press"


def target_force_n(scenario: Scenario) -> float:
    """Series spring law of the impedance and the surface at the press depth (N)."""
    k_p, k_s = scenario.arm.K_p[2], scenario.arm.surface_stiffness_npm
    if k_p <= 0.0:
        return 0.0
    return k_p * k_s / (k_p + k_s) * scenario.arm.press_depth_m


def simulate_press(scenario: Scenario) -> ArmTaskResult:
    """Run the press task of ``scenario`` in this process (PyBullet, 1 kHz)."""
    from zenoh_teleop.common.math.geometry import inverse
    from zenoh_teleop.common.sim.arm import ArmWorld
    from zenoh_teleop.slave.arm_node import arm_controller_spec, arm_world_spec
    from zenoh_teleop.slave.arm_task import arm_press_config, offset_pose, run_press_task

    arm = scenario.arm
    world = arm_world_spec(scenario)
    with ArmWorld(world, np.random.default_rng(0)) as probe:  # the tool's start, seen as planned
        g_true, p_tool = probe.surface_pose(), probe.tool_pose()[:3, 3].copy()
    g0 = offset_pose(g_true, arm.estimate_error_m, arm.estimate_error_rotvec_rad)
    g_ow = inverse(g0)
    start = tuple(float(x) for x in g_ow[:3, :3] @ p_tool + g_ow[:3, 3])
    task = arm_press_config(start_o=start, depth_m=arm.press_depth_m)
    return run_press_task(
        world,
        arm_controller_spec(scenario),
        task,
        seed=scenario.run.seed,
        estimate_error_m=arm.estimate_error_m,
        estimate_error_rotvec_rad=arm.estimate_error_rotvec_rad,
        until=None,
    )


def write_press_telemetry(
    result: ArmTaskResult, path: Path, rate_hz: float, header: dict[str, Any]
) -> None:
    """Rows of ``result`` decimated to ``rate_hz`` (the phase start times go in the header)."""
    dt = float(result.t[1] - result.t[0]) if len(result.t) > 1 else 1.0
    every = max(1, round(1.0 / (rate_hz * dt)))
    writer = TelemetryWriter(path, header={**header, "phases": result.phases})
    try:
        for k in range(0, len(result.t), every):
            row: dict[str, Any] = {
                "t": float(result.t[k]),
                "in_contact": bool(result.in_contact[k]),
            }
            row.update({n: float(getattr(result, n)[k]) for n in _SCALARS})
            row.update({n: getattr(result, n)[k].tolist() for n in _VECTORS})
            writer.write(row)
    finally:
        writer.close()


def press_summary(scenario: Scenario, result: ArmTaskResult, wall_s: float) -> dict[str, Any]:
    """The run's summary (module docstring)."""
    release = result.phases.get("release", math.inf)
    t_end = min(release, float(result.t[-1]) + 1e-9) if len(result.t) else 0.0
    window = (t_end - scenario.run.steady_window_s, t_end)
    held = bool(len(result.t)) and release <= float(result.t[-1])
    nan = math.nan
    force = result.mean("normal_force_n", *window) if held else nan
    target = target_force_n(scenario)
    finite = all(np.isfinite(getattr(result, n)).all() for n in (*_SCALARS, *_VECTORS))
    peak = float(np.max(result.normal_force_n)) if len(result.t) else nan
    stable = finite and abs(peak) <= SENSOR_RANGE_N
    arm = {
        "estimator": scenario.arm.estimator,
        "press_depth_m": scenario.arm.press_depth_m,
        "K_p_npm": scenario.arm.K_p[2],
        "press_force_n": force,
        "press_target_force_n": target,
        "press_force_error_n": force - target,
        "press_moment_nm": result.mean("contact_moment_nm", *window) if held else nan,
        "peak_contact_force_n": peak,
        "estimate_position_err_mm": 1e3 * result.mean("estimate_position_error_m", *window),
        "estimate_rotation_err_deg": math.degrees(
            result.mean("estimate_rotation_error_rad", *window)
        ),
        "surface_offset_err_mm": 1e3 * result.mean("plane_offset_error_m", *window),
        "surface_normal_err_deg": math.degrees(result.mean("plane_normal_error_rad", *window)),
        "steady_window_s": list(window),
        "phases_s": result.phases,
        "controller_step_us": result.timing_stats()["controller_step_us"],
    }
    return {
        "scenario": scenario.name,
        "controller": "press",
        "runtime": "simtime",
        "duration_s": float(result.t[-1]) + (result.t[1] - result.t[0])
        if len(result.t) > 1
        else 0.0,
        "seed": scenario.run.seed,
        "stable": stable,
        "instability": "" if stable else f"force {peak:.1f} N or non-finite series",
        "arm": arm,
        "wall_s": wall_s,
    }


def run_press(scenario: Scenario, out: Path, plots: bool = True) -> dict[str, Any]:
    """Run the press task and write the run folder ``out`` (module docstring)."""
    prepare_run_dir(out, scenario)
    started = time.perf_counter()
    result = simulate_press(scenario)
    wall = time.perf_counter() - started
    header = {"role": "arm", "scenario": scenario.name, "runtime": "simtime", "sid": "press"}
    write_press_telemetry(
        result, telemetry_dir(out) / "arm.msgpack", scenario.run.telemetry_hz, header
    )
    summary = press_summary(scenario, result, wall)
    write_summary(out, summary)
    if plots:
        plot_press_run(out)
    return summary


def plot_press_run(run_dir: Path) -> list[Path]:
    """``plots/press.png`` of a press run folder, from its telemetry and summary."""
    import json

    from zenoh_teleop.common.record.press_plots import plot_press
    from zenoh_teleop.common.record.run_caption import read_run_caption

    log = read_telemetry(Path(run_dir) / "telemetry" / "arm.msgpack")
    summary = json.loads((Path(run_dir) / "summary.json").read_text())
    label = f"{summary['arm']['estimator']}"
    return [
        plot_press(
            {label: log},
            summary["arm"]["press_target_force_n"],
            Path(run_dir) / "plots" / "press.png",
            read_run_caption(Path(run_dir)),
        )
    ]


def run_press_point(scenario: Scenario, run_dir: Path, started: float) -> dict[str, Any]:
    """One sweep point (``common.app.sweep.run_point``): a press run folder in ``run_dir`` (no
    plots) and the sweep row's metrics."""
    from zenoh_teleop.common.app.sweep import summary_metrics

    summary = run_press(scenario, run_dir, plots=False)
    metrics = summary_metrics(summary)
    metrics["wall_s"] = time.perf_counter() - started
    return metrics


def plot_press_sweep(rows: Sequence[Mapping[str, Any]], sweep_dir: Path) -> Path:
    """``plots/press_force.png`` of a press sweep: every point's curves on one figure, each
    labelled with its grid values (read from the kept runs ``runs/<point_id>``)."""
    from zenoh_teleop.common.app.sweep import format_value
    from zenoh_teleop.common.record.press_plots import plot_press
    from zenoh_teleop.common.record.run_caption import read_run_caption

    logs, target = {}, math.nan
    for row in rows:
        run_dir = sweep_dir / "runs" / str(row["point_id"])
        path = telemetry_dir(run_dir) / "arm.msgpack"
        if not path.exists():
            continue
        grid = {k: v for k, v in row.items() if "." in k}
        label = ", ".join(f"{k}={format_value(v)}" for k, v in grid.items()) or str(row["index"])
        logs[label] = read_telemetry(path)
        target = _float(row.get("arm_press_target_force_n"), target)
    caption = f"sweep {Path(sweep_dir).resolve().name}"
    if logs:  # the grid varies; the scenario, law and delays are the first point's
        first = sweep_dir / "runs" / str(next(iter(rows))["point_id"])
        caption = f"{read_run_caption(first)} · {caption}"
    return plot_press(logs, target, sweep_dir / "plots" / "press_force.png", caption)


def _float(value: Any, default: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default
