"""Every shipped scenario, short and in simulated time, gives the summary recorded before issue 15.

Issue 15 restructured the control tick for speed; it must not change what a run computes.
``data/simtime_summaries.json`` holds, per command, every number and string of the
``summary.json`` it wrote on main before that work (timing figures left out: they measure the
machine). This test reruns each command in this process and compares leaf by leaf: strings,
booleans and None exactly, numbers within 1e-9 relative (1e-12 absolute near zero).

Regenerate the file only with a reason in the commit message (a change of the model, or
reordered floating-point math whose differences are listed):
``python tests/reproduction/test_simtime_regression.py --record``.
"""

from __future__ import annotations

import json
import math
import shlex
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from zenoh_teleop.common.app.cli import main as teleop
from zenoh_teleop.common.record.run_folder import read_summary

DATA = Path(__file__).resolve().parent / "data" / "simtime_summaries.json"
RELATIVE = 1e-9
ABSOLUTE = 1e-12

# Short but past the start-up ramp, the first contact and (delayed) the first round trip.
COMMANDS = (
    "teleop run paper-contact --sim-time --duration 6",
    "teleop run paper-coordination --sim-time --duration 6",
    "teleop run paper-contact-delayed --sim-time --duration 6",
    "teleop run paper-experiment --sim-time --duration 6",
    "teleop run arm-contact --sim-time --duration 4",
    "teleop run arm-avoidance --sim-time --duration 4",
    "teleop run arm-press --sim-time",
)
# what the machine's speed decides, not the run
TIMING_KEYS = ("speed_x_realtime", "wall_s", "arm.controller_step_us")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def flatten(value: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted key, leaf) of a JSON value; list items by index."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield from flatten(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from flatten(v, f"{prefix}.{i}")
    else:
        yield prefix, value


def figures(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary's leaves without the timing ones."""
    return {
        k: v
        for k, v in flatten(summary)
        if not any(k == t or k.startswith(t + ".") for t in TIMING_KEYS)
    }


def run_command(command: str, out: Path) -> dict[str, Any]:
    argv = shlex.split(command)[1:]
    teleop([*argv, "--quiet", "--no-plots", "--out", str(out)])
    return figures(read_summary(out))


def differences(recorded: dict[str, Any], measured: dict[str, Any]) -> list[str]:
    """One line per key whose value differs beyond the tolerance (or is missing)."""
    out = []
    for key in sorted(recorded.keys() | measured.keys()):
        if key not in measured or key not in recorded:
            out.append(f"{key}: only in {'recorded' if key in recorded else 'measured'}")
            continue
        a, b = recorded[key], measured[key]
        numbers = all(isinstance(x, int | float) and not isinstance(x, bool) for x in (a, b))
        if numbers:
            same = (math.isnan(a) and math.isnan(b)) or math.isclose(
                a, b, rel_tol=RELATIVE, abs_tol=ABSOLUTE
            )
        else:
            same = a == b
        if not same:
            out.append(f"{key}: recorded {a!r}, measured {b!r}")
    return out


def test_the_data_file_covers_every_shipped_scenario() -> None:
    from zenoh_teleop.common.config import list_scenarios

    recorded = json.loads(DATA.read_text())
    assert set(recorded) == set(COMMANDS)
    assert {shlex.split(c)[2] for c in COMMANDS} == set(list_scenarios())
    assert all(len(v) > 20 for v in recorded.values())


@pytest.mark.parametrize("command", COMMANDS)
def test_summary_matches_the_recorded_one(command: str, tmp_path: Path) -> None:
    recorded = json.loads(DATA.read_text())[command]
    measured = run_command(command, tmp_path / "run")
    assert differences(recorded, measured) == []


def test_differences_sees_a_change_beyond_the_tolerance() -> None:
    base = {"a": 1.0, "b": "x", "c": 0.0, "d": math.nan}
    assert differences(base, dict(base)) == []
    assert differences(base, {**base, "a": 1.0 + 5e-10}) == []
    assert differences(base, {**base, "a": 1.0 + 2e-9}) != []
    assert differences(base, {**base, "c": 1e-11}) != []
    assert differences(base, {**base, "b": "y"}) != []
    assert differences(base, {k: v for k, v in base.items() if k != "d"}) != []


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        data = {c: run_command(c, Path(tmp) / str(i)) for i, c in enumerate(COMMANDS)}
    DATA.parent.mkdir(exist_ok=True)
    DATA.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    print(f"wrote {DATA}")
