"""The output folder of a run: resolved config, telemetry, summary, plots.

Layout (ARCHITECTURE.md): ``config.toml``, ``telemetry/<role>.msgpack``, ``summary.json``,
``plots/*.png``. The default folder is ``runs/<scenario>-<UTC timestamp to the ms>/``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import tomli_w

from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.record.json_file import write_json
from zenoh_teleop.common.record.run_claim import new_run_dir


def default_run_dir(scenario_name: str, root: Path = Path("runs")) -> Path:
    """A new, empty folder of this run's own (see :func:`common.record.run_claim.new_run_dir`)."""
    return new_run_dir(scenario_name, root)


def prepare_run_dir(out: Path, scenario: Scenario) -> Path:
    """Create the folder and write the fully resolved ``config.toml``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "telemetry").mkdir(exist_ok=True)
    (out / "config.toml").write_text(tomli_w.dumps(scenario.to_toml_dict()))
    return out


def telemetry_dir(out: Path) -> Path:
    return out / "telemetry"


def write_summary(out: Path, summary: Mapping[str, Any]) -> Path:
    """Write ``summary.json`` atomically (a reader never sees half a file)."""
    return write_json(out / "summary.json", summary)


def read_summary(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return data


def write_camera_pictures(out: Path, role: str, snapshots: Sequence[Any]) -> Path | None:
    """``plots/camera_<role>.png``: the kept frames with detected (green) and predicted (red)
    points drawn over them; None when the node kept no frame (analytic camera)."""
    if not snapshots:
        return None
    from zenoh_teleop.common.record.camera_pictures import (
        LEGEND,
        draw_overlay,
        save_snapshots,
        with_caption,
    )
    from zenoh_teleop.common.record.run_caption import add_png_title, read_run_caption

    images = [
        with_caption(
            draw_overlay(s.image, s.detected_px, s.predicted_px),
            [f"{role} camera, t = {s.t_s:.1f} s", LEGEND],
        )
        for s in snapshots
    ]
    path = out / "plots" / f"camera_{role}.png"
    save_snapshots(images, path)
    add_png_title(path, f"{role} camera frames | {read_run_caption(out)}")
    return path
