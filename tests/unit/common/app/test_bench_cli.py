"""``teleop bench`` refuses a bad ``--seconds`` in one line, before any benchmark runs."""

from __future__ import annotations

import pytest

from zenoh_teleop.common.app import bench
from zenoh_teleop.common.app.cli import main


@pytest.mark.parametrize("seconds", ["-1", "0", "nan", "inf", "1e9"])
@pytest.mark.parametrize("which", ["--sim", "--transport", "--memory", "--operator"])
def test_a_bad_seconds_is_one_line_and_exit_2(
    seconds: str, which: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def ran(*args: object, **kwargs: object) -> None:
        raise AssertionError("a benchmark ran")

    monkeypatch.setattr(bench, "run_benchmarks", ran)
    assert main(["bench", which, "--seconds", seconds]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seconds" in err[0] and "[0.01, 86400.0]" in err[0], err
