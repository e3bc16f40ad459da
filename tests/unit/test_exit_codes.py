"""The README's exit-code table is the ExitCode enum, row for row."""

from __future__ import annotations

import re
from pathlib import Path

from zenoh_teleop.common.config.errors import ExitCode

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_table_lists_every_exit_code_by_name() -> None:
    rows = re.findall(r"^\| (\d+) \| `([A-Z_]+)` \|", README.read_text(), re.M)
    assert {name: int(code) for code, name in rows} == {c.name: c.value for c in ExitCode}
