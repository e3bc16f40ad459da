"""The run's ``summary.json`` (v1 keys of ARCHITECTURE.md), computed from telemetry.

Every steady-state figure is computed from the observer's estimates, never from the ground
truth columns: ``steady.f_en``/``tau_en`` apply the environment model to the slave's
estimated pose and velocity (the wrench the slave exerts on the environment; paper sign),
``steady.dp_ms = p_com - p_cos``. ``steady.f_en_applied`` is the wrench the simulator really
applied (from the true pose), for comparison. "Steady" is the mean over the last
``run.steady_window_s`` seconds.

``expected`` holds the paper's steady-state formulas where they apply (constant operator
wrench): ``dp_ms = -K_p⁻¹ f_op``, ``dzeta_ms = -K_ζ⁻¹ τ_op`` (bilateral attitude law),
``f_en = f_op``, ``tau_en = tau_op``, ``deflection_p = K_sp⁻¹ f_op`` (Corollaries 1, 3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from zenoh_teleop.common.bilateral.models import rest_pose
from zenoh_teleop.common.bilateral.theory_report import theory_summary, theory_warnings
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.math.geometry import Array
from zenoh_teleop.common.math.stats import median_p99_dict
from zenoh_teleop.common.record.telemetry import TelemetryLog
from zenoh_teleop.common.record.verdict import classify_run

SUMMARY_VERSION = 1


def _steady_mask(t: Array, window_s: float) -> Array:
    if t.size == 0:
        return np.zeros(0, dtype=bool)
    return t >= t[-1] - window_s


def _mean(log: TelemetryLog, key: str, mask: Array) -> Array:
    col = np.asarray(log.columns[key], dtype=float)
    return col[mask].mean(axis=0) if mask.any() else np.full(col.shape[1:], math.nan)


def _final(log: TelemetryLog) -> dict[str, list[float]]:
    return {
        key_out: np.asarray(log.columns[key_in], dtype=float)[-1].tolist()
        for key_out, key_in in (
            ("p_co", "p_co"),
            ("zeta_co", "zeta_co"),
            ("v", "v"),
            ("omega", "omega"),
        )
    }


def steady_state(scenario: Scenario, master: TelemetryLog, slave: TelemetryLog) -> dict[str, Any]:
    """Last-window means of the quantities the paper's corollaries speak about."""
    window = scenario.run.steady_window_s
    mm = _steady_mask(np.asarray(master.columns["t"], dtype=float), window)
    ms = _steady_mask(np.asarray(slave.columns["t"], dtype=float), window)
    env = scenario.environment
    rest_p, rest_z = rest_pose(scenario)
    p_cos, z_cos = _mean(slave, "p_co", ms), _mean(slave, "zeta_co", ms)
    v_s, w_s = _mean(slave, "v", ms), _mean(slave, "omega", ms)
    # f_en: the wrench the slave exerts on the environment = -(environment's wrench on it)
    f_en = -(np.array(env.K_sp) * (p_cos - rest_p) - np.array(env.B_sp) * v_s)
    tau_en = -(np.array(env.K_sr) * (z_cos - rest_z) - np.array(env.B_sr) * w_s)
    out = {
        "f_op": _mean(master, "f_ext", mm).tolist(),
        "tau_op": _mean(master, "tau_ext", mm).tolist(),
        "f_en": f_en.tolist(),
        "tau_en": tau_en.tolist(),
        "f_en_applied": (-_mean(slave, "f_ext", ms)).tolist(),
        "tau_en_applied": (-_mean(slave, "tau_ext", ms)).tolist(),
        "dp_ms": (_mean(master, "p_co", mm) - p_cos).tolist(),
        "dzeta_ms": (_mean(master, "zeta_co", mm) - z_cos).tolist(),
        "deflection_p": (rest_p - p_cos).tolist(),
        "deflection_zeta": (rest_z - z_cos).tolist(),
        "p_com": _mean(master, "p_co", mm).tolist(),
        "p_cos": p_cos.tolist(),
        "zeta_com": _mean(master, "zeta_co", mm).tolist(),
        "zeta_cos": z_cos.tolist(),
    }
    if scenario.robot.slave == "arm":  # no spring-damper environment: its model keys mean nothing
        for key in ("f_en", "tau_en", "deflection_p", "deflection_zeta"):
            del out[key]
    return out


def arm_summary(scenario: Scenario, master: TelemetryLog, slave: TelemetryLog) -> dict[str, Any]:
    """Paper B's figures of an arm slave: force reflection, contact, EKF, human distance.

    ``operator_force_n``: |steady operator force|; ``contact_force_n``: steady mean normal
    force of the surface on the tool (N); ``force_reflection_error``: their relative
    difference; ``peak_contact_force_n``: the largest normal force (touch-down spike);
    ``position_gap_m``: |steady master - slave ``p_co``| in channel coordinates (what the
    operator's hand has travelled beyond the tool), ``master_travel_m``/``tool_travel_m``: how
    far each moved from its first row (m); ``min_human_distance_m``: the smallest
    robot-human capsule distance of the run.
    """
    window = scenario.run.steady_window_s
    mm = _steady_mask(np.asarray(master.columns["t"], dtype=float), window)
    ms = _steady_mask(np.asarray(slave.columns["t"], dtype=float), window)
    f_op = float(np.linalg.norm(_mean(master, "f_ext", mm)))
    normal = np.asarray(slave.columns["normal_force_n"], dtype=float)
    contact = float(normal[ms].mean()) if ms.any() else math.nan
    distance = np.asarray(slave.columns["human_distance_m"], dtype=float)
    step_us = np.asarray(slave.columns["step_us"], dtype=float)
    finite = distance[np.isfinite(distance)]
    return {
        **_travel(master, slave, mm, ms),
        "operator_force_n": f_op,
        "contact_force_n": contact,
        "force_reflection_error": abs(f_op - contact) / f_op if f_op > 0 else math.nan,
        "peak_contact_force_n": float(np.nanmax(normal)) if normal.size else math.nan,
        "in_contact_frac": float(np.mean(np.asarray(slave.columns["in_contact"]))),
        "surface_offset_err_mm": 1e3 * float(_mean(slave, "surface_offset_err_m", ms)),
        "surface_normal_err_deg": math.degrees(float(_mean(slave, "surface_normal_err_rad", ms))),
        "min_human_distance_m": float(finite.min()) if finite.size else math.nan,
        "avoidance_active_frac": float(np.mean(np.asarray(slave.columns["avoidance_active"]))),
        "controller_step_us": median_p99_dict(step_us),
    }


def _travel(
    master: TelemetryLog, slave: TelemetryLog, mm: np.ndarray, ms: np.ndarray
) -> dict[str, float]:
    """Steady master-slave gap and each side's travel from its first row (m)."""
    p_m, p_s = _mean(master, "p_co", mm), _mean(slave, "p_co", ms)
    first_m = np.asarray(master.columns["p_co"], dtype=float)[0]
    first_s = np.asarray(slave.columns["p_co"], dtype=float)[0]
    return {
        "position_gap_m": float(np.linalg.norm(p_m - p_s)),
        "master_travel_m": float(np.linalg.norm(p_m - first_m)),
        "tool_travel_m": float(np.linalg.norm(p_s - first_s)),
    }


def expected_steady_state(scenario: Scenario) -> dict[str, Any]:
    """The paper's formulas for a constant operator wrench; empty where they do not apply."""
    op, ctl, env = scenario.operator, scenario.control, scenario.environment
    if op.profile != "constant":
        return {}
    f_op, tau_op = np.array(op.f_op), np.array(op.tau_op)
    out: dict[str, Any] = {"f_en": f_op.tolist(), "tau_en": tau_op.tolist()}
    if all(k > 0 for k in ctl.K_p):
        out["dp_ms"] = (-f_op / np.array(ctl.K_p)).tolist()
    if ctl.attitude == "bilateral" and all(k > 0 for k in ctl.K_zeta):
        out["dzeta_ms"] = (-tau_op / np.array(ctl.K_zeta)).tolist()
    elif not tau_op.any():
        out["dzeta_ms"] = [0.0, 0.0, 0.0]
    if all(k > 0 for k in env.K_sp):
        out["deflection_p"] = (f_op / np.array(env.K_sp)).tolist()
    if all(k > 0 for k in env.K_sr):
        out["deflection_zeta"] = (tau_op / np.array(env.K_sr)).tolist()
    return out


def tracking(master: TelemetryLog, slave: TelemetryLog, time_key: str = "t") -> dict[str, float]:
    """Slave vs master relative poses at the same instants (slave interpolated)."""
    tm = np.asarray(master.columns[time_key], dtype=float)
    ts = np.asarray(slave.columns[time_key], dtype=float)
    nothing = {
        "rmse_m": math.nan,
        "max_err_m": math.nan,
        "rmse_rad": math.nan,
        "rmse_z_m": math.nan,
    }
    if tm.size < 2 or ts.size < 2:
        return nothing
    lo, hi = max(tm[0], ts[0]), min(tm[-1], ts[-1])
    sel = (tm >= lo) & (tm <= hi)
    if not sel.any():  # the two logs do not overlap in time
        return nothing
    t = tm[sel]
    pm = np.asarray(master.columns["p_co"], dtype=float)[sel]
    zm = np.asarray(master.columns["zeta_co"], dtype=float)[sel]
    ps = np.column_stack(
        [np.interp(t, ts, np.asarray(slave.columns["p_co"])[:, k]) for k in range(3)]
    )
    zs = np.column_stack(
        [np.interp(t, ts, np.asarray(slave.columns["zeta_co"])[:, k]) for k in range(3)]
    )
    err = np.linalg.norm(pm - ps, axis=1)
    return {
        "rmse_m": float(np.sqrt(np.mean(err**2))),
        "max_err_m": float(err.max()),
        "rmse_rad": float(np.sqrt(np.mean(np.sum((zm - zs) ** 2, axis=1)))),
        "rmse_z_m": float(np.sqrt(np.mean((pm[:, 2] - ps[:, 2]) ** 2))),
    }


ENERGY_TOLERANCE_J = 0.05  # numerical slack before a channel is said to generate energy


def channel_energy(master: TelemetryLog, slave: TelemetryLog) -> dict[str, Any]:
    """Energy through the coupling channel (J): what entered it at each port, the channel's
    balance (both ports) and whether it generated energy (balance below -tolerance) at any
    logged instant. A passive channel never does; the paper's law under delay does."""
    out: dict[str, Any] = {"tolerance_j": ENERGY_TOLERANCE_J, "generated": False}
    for channel in ("pos", "att"):
        key = f"energy_{channel}"
        if key not in master.columns or key not in slave.columns:
            continue
        em = np.asarray(master.columns[key], dtype=float)
        es = np.asarray(slave.columns[key], dtype=float)
        n = min(em.size, es.size)
        if n == 0:
            continue
        balance = em[:n] + es[:n]  # rows are aligned in simulated time (lockstep) or close to it
        worst = float(np.min(balance))
        generated = worst < -ENERGY_TOLERANCE_J
        out[channel] = {
            "master_in_j": float(em[-1]),
            "slave_in_j": float(es[-1]),
            "balance_j": float(balance[-1]),
            "worst_balance_j": worst,
            "generated": generated,
        }
        out["generated"] = out["generated"] or generated
    return out


def delay_stats_ms(log: TelemetryLog) -> dict[str, float]:
    """Median and p99 of the measured peer delay column, ms (finite values only)."""
    d = np.asarray(log.columns.get("peer_delay_s", np.zeros(0)), dtype=float)
    return median_p99_dict(d[np.isfinite(d)], scale=1e3)


def build_summary(
    scenario: Scenario,
    runtime: str,
    logs: Mapping[str, TelemetryLog],
    stable: bool,
    instability: str,
    link: Mapping[str, Mapping[str, Any]],
    loop: Mapping[str, Mapping[str, float]],
    rejected: Mapping[str, int],
    extra: Mapping[str, Any] | None = None,
    time_key: str = "t",
) -> dict[str, Any]:
    """Assemble the summary dictionary (JSON-ready; NaN becomes null when written).

    ``time_key`` aligns master and slave for tracking: ``t`` (simulated time, lockstep) or
    ``wall`` (real time, where each process starts its own simulated clock).
    """
    master, slave = logs["master"], logs["slave"]
    t_master = np.asarray(master.columns["t"], dtype=float)
    summary: dict[str, Any] = {
        "summary_version": SUMMARY_VERSION,
        "scenario": scenario.name,
        "controller": f"{scenario.control.law}/{scenario.control.attitude}",
        "runtime": runtime,
        "duration_s": float(t_master[-1]) if t_master.size else 0.0,
        "seed": scenario.run.seed,
        "delays_s": {"m2s": scenario.link.m2s_delay_s, "s2m": scenario.link.s2m_delay_s},
        "stable": bool(stable),
        "instability": instability,
        "final": {"master": _final(master), "slave": _final(slave)},
        "steady": steady_state(scenario, master, slave),
        "expected": expected_steady_state(scenario),
        "tracking": tracking(master, slave, time_key),
        "energy": channel_energy(master, slave),
        "link": dict(link),
        "loop": dict(loop),
        "rejected_messages": dict(rejected),
    }
    if scenario.robot.slave == "arm":
        summary["arm"] = arm_summary(scenario, master, slave)
    if extra:
        summary.update(extra)
    summary.update(verdict_entries(scenario, logs, stable, instability))
    summary["warnings"] = [
        *(summary.get("warnings") or []),
        *theory_warnings(summary["theory"], summary["verdict"]),
    ]
    return summary


def verdict_entries(
    scenario: Scenario, logs: Mapping[str, TelemetryLog], stable: bool, instability: str
) -> dict[str, Any]:
    """``verdict`` (stable/unstable/undetermined, :mod:`common.record.verdict`), its reason, the
    duration that could decide it, ``stable`` (true only for ``stable``) and ``theory``."""
    judged = classify_run(scenario, logs, stable, instability)
    return {
        "verdict": judged.verdict,
        "stable": judged.verdict == "stable",
        "verdict_reason": judged.reason,
        "verdict_needed_s": judged.needed_s,
        "theory": theory_summary(scenario),
    }
