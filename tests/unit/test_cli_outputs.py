"""`teleop run --sim-time`, `teleop plot` and `teleop export` produce what they promise."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from zenoh_teleop.common.app.cli import main as teleop
from zenoh_teleop.common.record.run_folder import read_summary


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "run"
    status = teleop(
        ["run", "paper-coordination", "--sim-time", "--duration", "2", "--quiet", "--out", str(out)]
    )
    assert status == 5  # 2 s cannot show it settled: undetermined (exit 5), summary written
    return out


def test_run_folder_has_config_summary_telemetry_and_plots(run_dir: Path) -> None:
    for rel in (
        "config.toml",
        "summary.json",
        "telemetry/master.msgpack",
        "telemetry/slave.msgpack",
    ):
        assert (run_dir / rel).is_file(), rel
    for name in ("poses", "forces", "link_delay"):
        assert (run_dir / "plots" / f"{name}.png").stat().st_size > 1000
    summary = read_summary(run_dir)
    assert summary["runtime"] == "simtime"
    assert summary["duration_s"] == pytest.approx(2.0, abs=0.02)


def test_plot_redraws_from_the_telemetry(run_dir: Path) -> None:
    for png in (run_dir / "plots").glob("*.png"):
        png.unlink()
    assert teleop(["plot", str(run_dir)]) == 0
    assert (run_dir / "plots" / "poses.png").is_file()


def test_export_writes_an_mcap_with_both_nodes(run_dir: Path) -> None:
    out = run_dir / "x.mcap"
    assert teleop(["export", str(run_dir), "--mcap", str(out)]) == 0
    with out.open("rb") as f:
        topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
    assert {"/master/telemetry", "/slave/telemetry"} <= topics


def test_export_of_a_folder_without_telemetry_fails_clearly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert teleop(["export", str(tmp_path)]) == 2
    assert "no telemetry" in capsys.readouterr().err


def test_the_summary_has_the_three_valued_verdict_and_the_theory(run_dir: Path) -> None:
    summary = read_summary(run_dir)
    assert summary["verdict"] == "undetermined" and summary["stable"] is False
    assert "needs about" in summary["verdict_reason"]
    assert summary["theory"]["method"] == "roots"
