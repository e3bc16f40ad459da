"""Running system commands (``ip``, ``tc``) without a shell, and reading their messages."""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Sequence

# what the command-running helpers take, so tests can pass a fake
Runner = Callable[[Sequence[str]], "subprocess.CompletedProcess[str]"]

COMMAND_TIMEOUT_S = 10.0


def run_command(args: Sequence[str]) -> subprocess.CompletedProcess[str]:
    """Run ``args`` (no shell) with text output captured; never raises on a non-zero exit."""
    return subprocess.run(
        list(args), capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S, check=False
    )


def first_line(text: str) -> str:
    """The first non-blank line of a command's output, stripped ('' if none)."""
    return next((line.strip() for line in text.splitlines() if line.strip()), "")
