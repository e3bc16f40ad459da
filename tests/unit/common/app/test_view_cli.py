"""``teleop view`` / ``run --view`` / ``export`` without foxglove-sdk, bad ports, bad input."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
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


def test_a_layout_that_cannot_be_written_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("foxglove")
    target = tmp_path / "nonexistent" / "l.json"
    assert main(["export", "--layout", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(target) in err[0] and "No such file" in err[0], err


def test_an_mcap_that_cannot_be_written_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("foxglove")
    run = _run_folder(tmp_path)
    (tmp_path / "file").write_text("")
    target = tmp_path / "file" / "run.mcap"  # its folder is a file
    assert main(["export", str(run), "--mcap", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "teleop export: cannot write" in err[0], err


def _image_stream(run: Path, ids: list[int]) -> None:
    """A recorded master camera stream of two frames detecting ``ids``, and the config of a
    rendered-camera scenario (16 marker points) so that the export predicts corners."""
    from zenoh_teleop.common.vision.image_message import ImageMessage, encode_image_message

    shipped = Path(__file__).parents[4] / "common" / "config" / "scenarios"
    (run / "config.toml").write_text((shipped / "paper-experiment.toml").read_text())
    (run / "images").mkdir()
    with open(run / "images" / "master.msgpack", "wb") as f:
        for k in range(2):
            msg = ImageMessage(
                "master", 1.7e9 + 0.05 + 0.1 * k, 0.1 * k, 64, 48, np.eye(4),
                np.array(ids), np.zeros((len(ids), 2)), b"",
            )  # fmt: skip
            f.write(encode_image_message(msg))


def test_export_of_frames_with_bad_ids_drops_their_prediction(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("foxglove")
    run = _run_folder(tmp_path)
    _image_stream(run, [3, 100])  # 100: no point of the 16-point marker layout
    assert main(["export", str(run)]) == 0, capsys.readouterr().err
    topics = _topics(run / "run.mcap")
    assert topics["/master/corners"] == 2 and topics["/master/pose_true"] == 20 + 2


def test_a_failing_export_leaves_no_half_written_mcap(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("foxglove")
    from zenoh_teleop.common.record import foxglove_channels

    run = _run_folder(tmp_path)
    _image_stream(run, [3])

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("a bug while logging a frame")

    monkeypatch.setattr(foxglove_channels.FoxgloveChannels, "camera_frame", broken)
    with pytest.raises(RuntimeError):
        main(["export", str(run)])
    assert not (run / "run.mcap").exists()


@pytest.mark.parametrize("port", ["0", "99999", "-1"])
def test_run_view_port_out_of_range_is_one_line_before_anything_starts(
    port: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("foxglove")
    out = tmp_path / "run"
    argv = ["run", "paper-contact", "--view", "--view-port", port, "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--view-port {port}" in err[0] and "1..65535" in err[0], err
    assert not out.exists()


def test_run_netns_with_view_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("foxglove")
    out = tmp_path / "run"
    assert main(["run", "paper-contact", "--netns", "--view", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--view with --netns is not supported" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "command", "words"),
    [
        (["run", "--duration", "abc"], "run", "--duration: invalid float value: 'abc'"),
        (["view", "--port", "x"], "view", "--port: invalid int value: 'x'"),
        (["export", "--mcap"], "export", "--mcap: expected one argument"),
    ],
)
def test_an_argument_argparse_refuses_is_one_line(
    argv: list[str], command: str, words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"teleop {command}: ") and words in err[0], err
    assert f"see teleop {command} --help" in err[0], err


def test_run_help_says_duration_bounds_real_time_runs_too(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "simulated duration" not in text
    assert "run length (s): simulated time with --sim-time, else real time" in text
