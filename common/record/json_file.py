"""Strict JSON files written atomically: summaries, node and link reports, sweep records.

Values are made JSON-plain first (NaN and ±inf become ``null``, numpy scalars and arrays become
Python numbers and lists), then written with ``allow_nan=False`` to a temporary file that
replaces the target in one rename: a reader never sees half a file, and no temporary file is
left behind when the write fails.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from zenoh_teleop.common.system.disk import write_text_atomic


def to_json_ready(value: Any) -> Any:
    """``value`` with NaN/inf replaced by None and numpy types by Python ones, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: to_json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_json_ready(value.tolist())
    if isinstance(value, np.generic):
        return to_json_ready(value.item())
    return value


def write_json(path: Path, data: Mapping[str, Any]) -> Path:
    """Write ``data`` to ``path`` as strict, indented JSON, atomically; returns ``path``."""
    text = json.dumps(to_json_ready(dict(data)), indent=2, allow_nan=False) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(path, text)
