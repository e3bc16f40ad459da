"""Tests of common.record.plots: plot_run on synthetic logs writes real, non-blank PNGs."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from zenoh_teleop.common.record.plots import DPI, plot_link_delay, plot_run
from zenoh_teleop.common.record.telemetry import TelemetryWriter, read_telemetry

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def write_synthetic(path: Path, role: str, delay_s: float | None, n: int = 400) -> None:
    """A node log: a pose converging to a set point, a wrench and a delayed peer stream."""
    rng = np.random.default_rng(1 if role == "master" else 2)
    with TelemetryWriter(path, {"role": role}) as w:
        for i in range(n):
            t = 0.01 * i
            decay = math.exp(-t)
            p_true = [0.05 * decay, -0.02 * decay, 0.5 + 0.1 * decay]
            zeta_true = [0.0, 0.0, 0.3 * decay]
            delay = math.nan if delay_s is None or t < delay_s else delay_s + 0.01 * rng.random()
            w.write(
                {
                    "t": t,
                    "wall": 1.7e9 + t,
                    "p_co": (np.array(p_true) + 0.002 * rng.standard_normal(3)).tolist(),
                    "zeta_co": (np.array(zeta_true) + 0.005 * rng.standard_normal(3)).tolist(),
                    "p_co_true": p_true,
                    "zeta_co_true": zeta_true,
                    # the environment's reaction lags and rings, so the two wrenches differ
                    "f_ext": [2.0 * decay, 0.0, -1.0 + decay]
                    if role == "master"
                    else [2.0 * decay * math.cos(3.0 * t), 0.1 * rng.standard_normal(), -1.0],
                    "tau_ext": [0.0, 0.1 * decay, 0.0],
                    "peer_delay_s": delay,
                    "n_features": 4,
                    "mode": "engaged",
                }
            )


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    width, height = struct.unpack(">II", data[16:24])  # IHDR comes first
    return width, height


def assert_real_png(path: Path, min_bytes: int = 10_000) -> None:
    import matplotlib.image

    assert path.stat().st_size > min_bytes, path
    width, height = png_size(path)
    assert width > 3 * DPI and height > 3 * DPI  # figures are several inches at 150 dpi
    pixels = matplotlib.image.imread(path)
    assert pixels.std() > 0.01, f"{path} is blank"


def make_run(tmp_path: Path, master_delay: float | None, slave_delay: float | None) -> Path:
    run = tmp_path / "run"
    write_synthetic(run / "telemetry" / "master.msgpack", "master", master_delay)
    write_synthetic(run / "telemetry" / "slave.msgpack", "slave", slave_delay)
    return run


def test_plot_run_writes_three_pngs(tmp_path: Path) -> None:
    run = make_run(tmp_path, master_delay=0.88, slave_delay=0.54)
    paths = plot_run(run)
    assert [p.name for p in paths] == ["poses.png", "forces.png", "link_delay.png"]
    for path in paths:
        assert path.parent == run / "plots"
        assert_real_png(path)
    assert png_size(run / "plots" / "poses.png") == (12 * DPI, round(6.5 * DPI))


def test_log_without_finite_delays_still_plots_the_others(tmp_path: Path) -> None:
    run = make_run(tmp_path, master_delay=None, slave_delay=None)
    assert np.isnan(
        read_telemetry(run / "telemetry" / "master.msgpack").columns["peer_delay_s"]
    ).all()
    paths = plot_run(run)
    for path in paths:
        assert_real_png(path, min_bytes=5_000)


def test_plot_link_delay_handles_empty_and_missing_directions(tmp_path: Path) -> None:
    out = plot_link_delay(
        {"m2s": np.array([540.0, 541.0, np.inf]), "s2m": np.empty(0)}, tmp_path / "d.png"
    )
    assert_real_png(out, min_bytes=5_000)
    assert_real_png(plot_link_delay({}, tmp_path / "none.png"), min_bytes=2_000)


def test_missing_log_is_an_error(tmp_path: Path) -> None:
    run = tmp_path / "run"
    write_synthetic(run / "telemetry" / "master.msgpack", "master", 0.88, n=10)
    with pytest.raises(FileNotFoundError):
        plot_run(run)


def test_import_does_not_load_matplotlib_or_pyplot() -> None:
    code = (
        "import sys, zenoh_teleop.common.record.plots; assert 'matplotlib' not in sys.modules;"
        "from pathlib import Path; import numpy as np, tempfile;"
        "zenoh_teleop.common.record.plots.plot_link_delay("
        "{'a': np.ones(3)}, Path(tempfile.mkdtemp()) / 'x.png');"
        "print('matplotlib.pyplot' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_plot_link_delay_takes_a_constant_delay(tmp_path: Path) -> None:
    # simulated time: every sample is exactly the configured delay (numpy's "auto" bins fail)
    out = plot_link_delay(
        {"m2s": np.full(500, 540.0), "s2m": np.full(500, 880.0)}, tmp_path / "c.png"
    )
    assert_real_png(out, min_bytes=5_000)
