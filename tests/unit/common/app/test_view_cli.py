"""``teleop view`` / ``run --view`` / ``export --layout`` without foxglove-sdk, and bad ports."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from zenoh_teleop.common.app.cli import main


@pytest.fixture
def no_foxglove(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove -> ImportError


@pytest.mark.parametrize(
    "argv",
    [
        ["view", "--sid", "s1"],
        ["export", "--layout", "layout.json"],
        ["run", "paper-contact", "--view", "--duration", "1"],
    ],
)
def test_without_the_extra_one_line_names_it_and_exits_2(
    no_foxglove: None, argv: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    if argv[0] == "run":
        argv = [*argv, "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "zenoh-teleop[view]" in err[0], err
    assert not (tmp_path / "run").exists()  # nothing started or created


def test_a_port_out_of_range_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", "--sid", "s1", "--port", "70000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--port 70000" in err[0] and "0..65535" in err[0], err
