"""Errors a user can cause: exit status 2 and one clear line on stderr, never a traceback.

Each case runs the real ``teleop`` CLI as a child process (``teleop_cli`` fixture of
conftest.py). Node commands get ``--peer-wait 1`` so a regression that let them start would
end within a second (exit 3) instead of waiting a minute for a peer.
"""

from __future__ import annotations

import re
import socket
from collections.abc import Iterator
from typing import TYPE_CHECKING

import pytest

from zenoh_teleop.common.config import list_scenarios
from zenoh_teleop.common.config.errors import ExitCode

if TYPE_CHECKING:  # conftest is not importable at run time under --import-mode=importlib
    from conftest import CliProcess, TeleopCli

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

CLI_TIMEOUT_S = 30.0


def one_error_line(proc: CliProcess) -> str:
    """The single non-empty stderr line of a command that must fail with exit status 2."""
    stderr = proc.stderr()
    assert proc.popen.returncode == ExitCode.BAD_INPUT, (proc.popen.returncode, stderr)
    assert "Traceback" not in stderr, stderr
    lines = proc.stderr_lines()
    assert len(lines) == 1, lines
    return lines[0]


@pytest.fixture
def busy_port() -> Iterator[int]:
    """A loopback TCP port this test holds bound and listening, s.t. nobody else can take it."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield int(sock.getsockname()[1])


def test_unknown_scenario_names_it_and_the_shipped_ones(teleop_cli: TeleopCli) -> None:
    proc = teleop_cli.run("run", "no-such-scenario", "--quiet", timeout_s=CLI_TIMEOUT_S)
    line = one_error_line(proc)
    assert "no-such-scenario" in line
    shipped = list_scenarios()
    assert shipped, "no shipped scenarios to name"
    for name in shipped:
        assert name in line, (name, line)


def test_out_of_range_config_value_names_the_key_and_the_range(teleop_cli: TeleopCli) -> None:
    proc = teleop_cli.run(
        "run", "--set", "control.K_p=-1", "--duration", "1", "--quiet", timeout_s=CLI_TIMEOUT_S
    )
    line = one_error_line(proc)
    assert "control.K_p" in line
    assert "-1" in line
    # the allowed closed range, e.g. "[0.0, 1000000.0]"
    assert re.search(r"\[\s*0(\.0*)?\s*,\s*[0-9.e+]+\s*\]", line), line


def _master_listening_on(teleop_cli: TeleopCli, endpoint: str):  # type: ignore[no-untyped-def]
    """`teleop master` told to listen on ``endpoint``; it gives up on its peer after 1 s."""
    return teleop_cli.run(
        "master",
        "paper-experiment",
        "--sid",
        "clierr",
        "--out",
        "run",
        "--peer-wait",
        "1",
        "--listen",
        endpoint,
        timeout_s=CLI_TIMEOUT_S,
    )


def test_malformed_listen_endpoint_is_one_clear_line(teleop_cli: TeleopCli) -> None:
    proc = _master_listening_on(teleop_cli, "tcp/not-an-endpoint")
    line = one_error_line(proc)
    assert "tcp/not-an-endpoint" in line
    assert "listen" in line


def test_listen_port_in_use_says_in_use(teleop_cli: TeleopCli, busy_port: int) -> None:
    endpoint = f"tcp/127.0.0.1:{busy_port}"
    proc = _master_listening_on(teleop_cli, endpoint)
    line = one_error_line(proc)
    assert "in use" in line
    assert str(busy_port) in line
