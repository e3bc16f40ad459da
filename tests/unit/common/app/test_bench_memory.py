"""``teleop bench --memory`` finds the launcher's children by their argv."""

from __future__ import annotations

import os

from zenoh_teleop.common.app.bench_memory import role_of
from zenoh_teleop.common.app.launcher import teleop_command


def test_role_of_reads_the_argv_the_launcher_starts_children_with() -> None:
    argv = [os.fsencode(a) for a in [*teleop_command(), "slave", "paper-experiment"]]
    assert role_of(argv) == "slave"
    assert role_of([b"python", b"-m", b"zenoh_teleop.common.app.cli", b"link"]) == "link"


def test_role_of_is_none_for_other_processes() -> None:
    assert role_of([b"python", b"-m", b"pytest"]) is None
    assert role_of([b"python", b"-m", b"zenoh_teleop.common.app.cli"]) is None
    assert role_of([b"bash"]) is None
