"""Issue 17: the README's cheap figures are rerun and compared with what it prints.

The README section "Figures checked by a test" is a table of ``command | summary key | value``
rows; this test runs each command once (simulated time, plots off, a scratch ``--out``),
reads the key from its ``summary.json`` (dots into maps, integers into lists) and compares it
with the printed value within one unit of its last printed digit.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import RunCommand

ROOT = Path(__file__).resolve().parents[2]
SECTION = "#### Figures checked by a test"
ROW = re.compile(r"^\| `(teleop [^`]+)` \| `([\w.]+)` \| (-?[0-9.]+) \|")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def readme_figures() -> list[tuple[str, str, str]]:
    """(command, summary key, printed value) of every row of the README's table."""
    text = (ROOT / "README.md").read_text()
    assert SECTION in text, f"README.md has no {SECTION!r} section"
    section = text.split(SECTION, 1)[1].split("\n#", 1)[0]
    return [m.groups() for m in map(ROW.match, section.splitlines()) if m]  # type: ignore[misc]


def lookup(summary: Any, key: str) -> float:
    value = summary
    for part in key.split("."):
        value = value[int(part)] if isinstance(value, list) else value[part]
    return float(value)


def tolerance(printed: str) -> float:
    decimals = len(printed.split(".", 1)[1]) if "." in printed else 0
    return 10.0**-decimals


def _commands() -> Iterator[str]:
    seen: list[str] = []
    for command, _, _ in readme_figures():
        if command not in seen:
            seen.append(command)
            yield command


def test_the_table_has_the_figures_of_issue_17() -> None:
    rows = readme_figures()
    assert len(rows) >= 8
    keys = {k for _, k, _ in rows}
    assert {"arm.press_force_n", "arm.min_human_distance_m", "duration_s"} <= keys


@pytest.mark.parametrize("command", list(_commands()))
def test_readme_figure_reproduces(command: str, run_command: RunCommand) -> None:
    status, summary = run_command(command)
    assert status == (0 if summary["stable"] else 1)
    for cmd, key, printed in readme_figures():
        if cmd == command:
            measured = lookup(summary, key)
            assert measured == pytest.approx(float(printed), abs=tolerance(printed)), key
