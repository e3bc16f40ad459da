"""Paper B Fig. 7: the tool's path around the human's forearm (skeleton avoidance runs).

Side view in the world y-z plane (the scripted forearm lies along world x, so it shows as a
circle of its radius, with the protective distance ``d_ref`` around it) and top view x-y.
Input: slave telemetry with ``tool_p_w`` (tool tip, world frame, m) and the run's
``config.toml`` (``[human]`` and ``[avoidance]``). Several runs may share the axes (e.g. with and
without avoidance). matplotlib is imported inside, as in :mod:`zenoh_teleop.common.record.plots`.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from zenoh_teleop.common.record.plots import _figure, _save
from zenoh_teleop.common.record.telemetry import TelemetryLog, read_telemetry


def plot_tool_paths(
    paths: Mapping[str, np.ndarray],
    human: Mapping[str, Any],
    d_ref_m: float,
    out: Path,
    caption: str = "",
) -> Path:
    """``paths``: label -> (n, 3) tool positions (world, m); ``human``: the ``[human]`` table."""
    fig = _figure((10.0, 4.5))
    side, top = fig.subplots(1, 2)
    c = np.asarray(human["centre_m"], dtype=float)
    r, half = float(human["radius_m"]), 0.5 * float(human["length_m"])
    theta = np.linspace(0.0, 2.0 * np.pi, 200)
    side.fill(c[1] + r * np.cos(theta), c[2] + r * np.sin(theta), color="tan", label="forearm")
    for ax_, (a, b) in ((side, (1, 2)), (top, (0, 1))):
        for label, p in paths.items():
            ax_.plot(p[:, a], p[:, b], label=label)
    side.plot(c[1] + (r + d_ref_m) * np.cos(theta), c[2] + (r + d_ref_m) * np.sin(theta), "k--",
              lw=0.8, label=f"surface + d_ref = {d_ref_m:.2f} m")  # fmt: skip
    top.fill_between([c[0] - half, c[0] + half], c[1] - r, c[1] + r, color="tan", label="forearm")
    side.set_xlabel("world y (m)")
    side.set_ylabel("world z (m)")
    side.set_title("tool path around the forearm (side view, paper B Fig. 7)")
    side.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("world x (m)")
    top.set_ylabel("world y (m)")
    top.set_title("top view")
    top.set_aspect("equal", adjustable="datalim")
    for ax_ in (side, top):
        ax_.grid(True, alpha=0.3)
        ax_.legend(loc="best", fontsize=7)
    return _save(fig, out, "Tool path around the human's forearm", caption)


def _run_tool_path(run_dir: Path, slave: TelemetryLog) -> tuple[str, np.ndarray, dict] | None:
    """(label, tool path (n, 3), config) of an arm run with a human; None otherwise."""
    config_path = Path(run_dir) / "config.toml"
    tool = slave.columns.get("tool_p_w")
    if tool is None or not config_path.exists():
        return None
    config = tomllib.loads(config_path.read_text())
    if config.get("human", {}).get("source", "none") == "none":
        return None
    avoidance = config.get("avoidance", {})
    label = "with avoidance" if avoidance.get("enabled") else "without avoidance"
    if avoidance.get("enabled"):
        label += f", K = {avoidance['gain_per_s']:g} 1/s"
    return label, np.asarray(tool, dtype=float), config


def plot_run_tool_path(
    run_dir: Path, slave: TelemetryLog, caption: str = "", compare: Sequence[Path] = ()
) -> Path | None:
    """``plots/tool_path.png`` of an arm run with a human (None otherwise); the tool paths of
    the ``compare`` runs (e.g. the same scenario without avoidance) on the same axes."""
    own = _run_tool_path(run_dir, slave)
    if own is None:
        return None
    label, tool, config = own
    paths = {f"{label} ({Path(run_dir).resolve().name})": tool}
    for other in compare:
        log = read_telemetry(Path(other) / "telemetry" / "slave.msgpack")
        found = _run_tool_path(Path(other), log)
        if found is not None:
            paths[f"{found[0]} ({Path(other).resolve().name})"] = found[1]
    out = Path(run_dir) / "plots" / "tool_path.png"
    d_ref = config.get("avoidance", {})["d_ref_m"]
    return plot_tool_paths(paths, config["human"], d_ref, out, caption)
