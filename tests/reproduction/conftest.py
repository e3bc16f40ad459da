"""Simulated-time runs shared by the reproduction tests: each command runs once per session."""

from __future__ import annotations

import shlex
from collections.abc import Callable
from typing import Any

import pytest

from zenoh_teleop.common.app.cli import main as teleop
from zenoh_teleop.common.record.run_folder import read_summary

RunCommand = Callable[[str], tuple[int, dict[str, Any]]]


@pytest.fixture(scope="session")
def run_command(tmp_path_factory: pytest.TempPathFactory) -> RunCommand:
    """``run_command("teleop run ...")`` -> (exit status, summary.json), run once per command
    (``--quiet --no-plots --out DIR`` added), so two tests reading one run pay for it once."""
    done: dict[str, tuple[int, dict[str, Any]]] = {}

    def run(command: str) -> tuple[int, dict[str, Any]]:
        if command not in done:
            out = tmp_path_factory.mktemp("run") / "run"
            status = teleop([*shlex.split(command)[1:], "--quiet", "--no-plots", "--out", str(out)])
            done[command] = (status, read_summary(out))
        return done[command]

    return run
