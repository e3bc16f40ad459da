"""The linear-theory prediction of a scenario (``summary.json`` ``theory``) and its check.

Maps a scenario's ``[control]``, ``[robot]``, ``[environment]`` and ``[link]`` onto the axis
models of :mod:`common.bilateral.stability_theory`, per channel (``pos``, ``att``) and axis:

* ``paper``: PD coupling ``K_p, K_v`` (attitude ``K_zeta, K_omega``), local damping
  ``damping_m/s``; ``damping`` (P+d): ``K_v = 0`` and the law's own damping (tuned to its
  delay bound when none is configured); attitude ``coordination`` (eqs. 38-39), linearised at
  coincident attitudes: a P+d coupling with stiffness ``2 K_r`` and local damping
  ``K_omega + damping``, computed for the z axis (rotation about the optical axis, the paper's
  case; x and y are coupled through the rotation about z and not computed).
* ``wave``, ``popc``: passive for any constant delay by construction (wave variables; the
  time-domain passivity controller is nonlinear, with no closed form): predicted ``stable``
  with ``method = "passivity"`` and no roots.
* Not applicable (``method = "none"``): the arm slave (impedance-controlled arm in contact),
  or jitter/loss on the link (the theory needs constant delays).

Per axis: ``verdict``, ``growth_per_s`` (1/s), ``frequency_hz``, ``drift_mode`` and, for
``paper`` and ``damping``, ``critical_damping`` (equal ``d_m = d_s``, N s/m or N m s/rad,
that makes the axis stable at this delay). Overall ``verdict`` is the worst axis's.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace
from typing import Any

import numpy as np

from zenoh_teleop.common.bilateral.control import channel_gains
from zenoh_teleop.common.bilateral.stability_theory import (
    MARGINAL_TOL,
    AxisModel,
    critical_damping,
    predict,
)
from zenoh_teleop.common.config import Scenario

AXES = ("x", "y", "z")
#: growth rates (1/s) closer to 0 than this are too near the boundary to call a disagreement
DISAGREEMENT_MARGIN = 0.02


def _axis_models(scenario: Scenario) -> dict[str, dict[str, AxisModel]]:
    """``{channel: {axis: model}}`` for the laws with a linear closed form."""
    ctl, env, robot, link = scenario.control, scenario.environment, scenario.robot, scenario.link
    T = link.m2s_delay_s + link.s2m_delay_s
    mass = np.full(3, robot.mass_kg)
    inertia = np.array(robot.inertia, dtype=float)
    out: dict[str, dict[str, AxisModel]] = {}
    channels = [("pos", mass, env.K_sp, env.B_sp)]
    if ctl.attitude == "bilateral":
        channels.append(("att", inertia, env.K_sr, env.B_sr))
    for channel, m, K_e, B_e in channels:
        gm = channel_gains(ctl, "master", channel, m, T)
        gs = channel_gains(ctl, "slave", channel, m, T)
        out[channel] = {
            axis: AxisModel(
                m_m=float(m[i]),
                m_s=float(m[i]),
                K=gm.K_p[i],
                K_v=gm.K_v[i] if ctl.law == "paper" else 0.0,
                d_m=gm.damping[i],
                d_s=gs.damping[i],
                K_e=float(K_e[i]),
                B_e=float(B_e[i]),
                T=T,
            )
            for i, axis in enumerate(AXES)
        }
    if ctl.attitude == "coordination":
        d_m, d_s = (ctl.K_omega[2] + ctl.damping_m[2]), (ctl.K_omega[2] + ctl.damping_s[2])
        out["att"] = {
            "z": AxisModel(
                float(inertia[2]),
                float(inertia[2]),
                2.0 * ctl.K_r[2],
                0.0,
                d_m,
                d_s,
                float(env.K_sr[2]),
                float(env.B_sr[2]),
                T,
            )
        }
    return out


@functools.lru_cache(maxsize=512)
def _axis_entry(model: AxisModel, with_critical: bool) -> dict[str, Any]:
    p = predict(model)
    entry: dict[str, Any] = {
        "verdict": p.verdict,
        "growth_per_s": p.growth_per_s,
        "frequency_hz": p.frequency_hz,
        "drift_mode": p.drift_mode,
        "roots": [[r.real, r.imag] for r in p.roots[:3]],
    }
    if with_critical:
        # the critical damping replaces the local damping; coordination's K_omega stays local
        entry["critical_damping"] = critical_damping(replace(model, d_m=0.0, d_s=0.0))
    return entry


def _not_applicable(scenario: Scenario) -> str:
    if scenario.robot.slave == "arm":
        return "arm slave: impedance-controlled arm in contact, no linear model here"
    link = scenario.link
    if link.jitter_s > 0 or link.loss > 0 or link.duplicate > 0:
        return "jitter, loss or duplication on the link: the theory needs constant delays"
    return ""


def theory_summary(scenario: Scenario, with_critical: bool = True) -> dict[str, Any]:
    """The ``theory`` entry of ``summary.json`` (module docstring); ``with_critical=False``
    skips the critical damping (the costly part: a root search per damping tried)."""
    ctl, link = scenario.control, scenario.link
    base: dict[str, Any] = {
        "round_trip_s": link.m2s_delay_s + link.s2m_delay_s,
        "law": ctl.law,
    }
    reason = _not_applicable(scenario)
    if reason:
        return {**base, "method": "none", "verdict": "not applicable", "reason": reason}
    if ctl.law in ("wave", "popc"):
        return {
            **base,
            "method": "passivity",
            "verdict": "stable",
            "reason": f"{ctl.law}: passive for any constant delay (no linear closed form used)",
        }
    with_critical = with_critical and ctl.law in ("paper", "damping")
    channels: dict[str, dict[str, Any]] = {}
    for channel, axes in _axis_models(scenario).items():
        entries = {}
        for axis, model in axes.items():
            critical = with_critical and not (channel == "att" and ctl.attitude == "coordination")
            entries[axis] = _axis_entry(model, critical)
        channels[channel] = entries
    entries_all = [e for ch in channels.values() for e in ch.values()]
    growth = max(e["growth_per_s"] for e in entries_all)
    verdicts = {e["verdict"] for e in entries_all}
    verdict = next(v for v in ("unstable", "marginal", "stable") if v in verdicts)
    return {
        **base,
        "method": "roots",
        "verdict": verdict,
        "growth_per_s": growth,
        "channels": channels,
    }


def theory_warnings(theory: dict[str, Any], verdict: str) -> list[str]:
    """A warning when the simulated verdict and a computed linear prediction disagree."""
    if theory.get("method") != "roots" or verdict not in ("stable", "unstable"):
        return []
    growth = float(theory.get("growth_per_s", math.nan))
    if not math.isfinite(growth) or abs(growth) < max(DISAGREEMENT_MARGIN, MARGINAL_TOL):
        return []
    predicted = "unstable" if growth > 0 else "stable"
    if predicted == verdict:
        return []
    return [
        f"simulation says {verdict} but the linear theory predicts {predicted} "
        f"(rightmost root {growth:+.3g} 1/s): model mismatch, detector, observer or "
        "discretisation effects; one of them is wrong"
    ]


def theory_columns(theory: dict[str, Any]) -> dict[str, Any]:
    """The sweep row's theory columns: verdict, growth rate, worst critical damping."""
    critical = [
        e["critical_damping"]
        for ch in (theory.get("channels") or {}).values()
        for e in ch.values()
        if "critical_damping" in e
    ]
    finite = [c for c in critical if isinstance(c, float) and not math.isnan(c)]
    return {
        "theory_verdict": str(theory.get("verdict", "")),
        "theory_growth_per_s": float(theory.get("growth_per_s", math.nan)),
        "theory_critical_damping": max(finite) if finite else math.nan,
    }
