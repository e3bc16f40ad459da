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


def _run_folder(tmp_path: Path) -> Path:
    """A run folder with short master and slave logs (no config: no camera models)."""
    from zenoh_teleop.common.record.telemetry import TelemetryWriter

    run = tmp_path / "run"
    for role in ("master", "slave"):
        with TelemetryWriter(run / "telemetry" / f"{role}.msgpack", {"role": role}) as writer:
            for k in range(20):
                writer.write(
                    {
                        "t": 0.01 * k,
                        "wall": 1.7e9 + 0.01 * k,
                        "p_co": [0.0, 0.0, 1.5],
                        "zeta_co": [0.0, 0.0, 0.01 * k],
                        "p_co_true": [0.0, 0.0, 1.5],
                        "zeta_co_true": [0.0, 0.0, 0.0],
                        "f_ext": [0.0, 0.0, 1.0],
                        "tau_ext": [0.0, 0.0, 0.0],
                        "peer_delay_s": 0.5,
                    }
                )
    return run


def _topics(path: Path) -> dict[str, int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = summary.statistics.channel_message_counts
    return {c.topic: counts.get(cid, 0) for cid, c in summary.channels.items()}


def test_export_writes_typed_channels_and_the_raw_rows(tmp_path: Path) -> None:
    pytest.importorskip("foxglove")
    run = _run_folder(tmp_path)
    assert main(["export", str(run)]) == 0
    topics = _topics(run / "run.mcap")
    assert topics["/tf"] == 2 * 2 * 20  # estimate and truth of both robots, every row
    assert topics["/master/pose_est"] == topics["/slave/pose_true"] == 20
    assert topics["/master/telemetry"] == topics["/slave/telemetry"] == 20


def test_export_without_the_extra_keeps_the_json_rows(
    no_foxglove: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _run_folder(tmp_path)
    assert main(["export", str(run)]) == 0
    assert "zenoh-teleop[view]" in capsys.readouterr().err
    topics = _topics(run / "run.mcap")
    assert topics["/master/telemetry"] == 20 and "/tf" not in topics
