"""Figures of paper B's press task (Figs. 5-6): normal force and contact moment against time.

One or more runs on the same axes (a sweep over ``arm.estimator`` draws vision-only and fused
together). Input: press telemetry logs (``zenoh_teleop.common.app.press_run``): time ``t`` (s),
``normal_force_n`` (N, > 0 pressing), ``contact_moment_nm`` (N m about the tip, world axes).
matplotlib is imported inside, as in :mod:`zenoh_teleop.common.record.plots`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from zenoh_teleop.common.record.plots import _figure, _save
from zenoh_teleop.common.record.telemetry import TelemetryLog

_SMOOTH = 10  # rows of the moving average on the moment (the F/T noise hides it otherwise)


def plot_press(
    logs: Mapping[str, TelemetryLog],
    target_n: float,
    out: Path,
    caption: str = "",
    moment_column: str = "contact_moment_nm",
) -> Path:
    """Normal force (top, with the target unless it is NaN) and contact moment components
    (bottom, moving average over ``_SMOOTH`` rows, 0.1 s at 100 Hz) of each run;
    ``moment_column``: the rows' moment (N m, world axes; the arm slave's is ``m_contact_w``)."""
    fig = _figure((8.0, 6.0))
    ax_f, ax_m = fig.subplots(2, 1, sharex=True)
    for label, log in logs.items():
        t = np.asarray(log.columns["t"], dtype=float)
        ax_f.plot(t, np.asarray(log.columns["normal_force_n"], dtype=float), label=label)
        moment = np.asarray(log.columns[moment_column], dtype=float)
        color = ax_f.lines[-1].get_color()
        for axis, style in zip(range(3), ("-", "--", ":"), strict=True):
            smooth = np.convolve(moment[:, axis], np.ones(_SMOOTH) / _SMOOTH, mode="same")
            ax_m.plot(t, 1e3 * smooth, style, color=color, label=f"{label} {'xyz'[axis]}")
    if np.isfinite(target_n):
        ax_f.axhline(target_n, color="k", ls="--", lw=0.8, label=f"target {target_n:.1f} N")
    ax_f.set_ylabel("normal force (N)")
    ax_f.set_title("paper B Figs. 5-6: force along the true surface normal")
    ax_f.legend(loc="best")
    ax_m.set_ylabel("contact moment (mN m, world axes)")
    ax_m.set_xlabel("t (s)")
    ax_m.legend(loc="best")
    for ax in (ax_f, ax_m):
        ax.grid(True, alpha=0.3)
    return _save(fig, out, "Normal force and contact moment vs time", caption)
