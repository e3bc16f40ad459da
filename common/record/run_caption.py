"""The line that says which run a figure shows: scenario, coupling law, delays, run folder.

Every figure of a run carries it in its title and in its PNG ``Title`` metadata (tEXt chunk),
so a PNG copied out of its folder still says what it shows.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

from zenoh_teleop.common.config import ConfigError, Scenario, load_scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_caption(scenario: Scenario, run_dir: Path | None = None) -> str:
    """``<scenario> · law <law> · delay m2s <s> s, s2m <s> s · <run folder>``."""
    link = scenario.link
    parts = [
        scenario.name,
        f"law {scenario.control.law}",
        f"delay m2s {link.m2s_delay_s:.2f} s, s2m {link.s2m_delay_s:.2f} s",
    ]
    if run_dir is not None:
        parts.append(Path(run_dir).resolve().name)
    return " · ".join(parts)


def read_run_caption(run_dir: Path) -> str:
    """The caption of a run folder from its ``config.toml``; the folder name alone if that is
    missing or unreadable (a figure is still drawn)."""
    config = Path(run_dir) / "config.toml"
    try:
        return run_caption(load_scenario(str(config)), run_dir)
    except (ConfigError, OSError, ValueError):
        return Path(run_dir).resolve().name


def add_png_title(path: Path, title: str) -> None:
    """Insert a ``tEXt`` chunk ``Title`` right after the header of the PNG at ``path``
    (for PNGs not written by matplotlib; Latin-1, other characters replaced)."""
    data = Path(path).read_bytes()
    if not data.startswith(PNG_MAGIC):
        raise ValueError(f"{path} is not a PNG")
    ihdr_end = len(PNG_MAGIC) + 8 + struct.unpack(">I", data[8:12])[0] + 4
    body = b"Title\x00" + title.encode("latin-1", errors="replace")
    chunk = struct.pack(">I", len(body)) + b"tEXt" + body
    chunk += struct.pack(">I", zlib.crc32(b"tEXt" + body) & 0xFFFFFFFF)
    Path(path).write_bytes(data[:ihdr_end] + chunk + data[ihdr_end:])
