"""``teleop export``: a run as MCAP with foxglove-sdk's typed schemas, and its Foxglove layout.

The file holds the channels of :mod:`common.record.foxglove_channels` (protobuf, as
foxglove-sdk writes them), fed from the nodes' telemetry rows (estimated and true ``g_co``,
forces, delays; at ``[run] telemetry_hz``) and from the camera streams a real-time run
recorded in ``images/<role>.msgpack`` (``[camera] stream_hz``, rendered cameras), plus each
node's raw rows as JSON on ``/<node>/telemetry`` as before. Messages are written in log-time
order (Unix ns of the rows' ``wall``), so every channel's timestamps are monotonic.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import foxglove
import foxglove.layouts as fl
import msgpack
import numpy as np

from zenoh_teleop.common.record.foxglove_channels import (
    ROLES,
    CameraModel,
    FoxgloveChannels,
    pose_from_row,
)
from zenoh_teleop.common.record.telemetry import TelemetryLog, _json_safe, read_telemetry
from zenoh_teleop.common.vision.image_message import decode_image_message

_JSON_OBJECT = {"type": "object", "additionalProperties": True}
Event = tuple[int, int, Callable[[], None]]  # log time ns, tie-break order, what to log


def image_stream_path(run_dir: Path, role: str) -> Path:
    """Where a real-time run records ``role``'s camera stream."""
    return run_dir / "images" / f"{role}.msgpack"


def _row_events(
    role: str, log: TelemetryLog, channels: FoxgloveChannels, poses: bool = True
) -> Iterator[Event]:
    """Events of a node's rows; ``poses`` False (the arm slave, whose ``p_co`` is its channel
    form) leaves out the camera poses."""
    cols = log.columns
    wall = cols.get("wall")
    if wall is None:
        return
    n = log.n_rows

    def col(name: str) -> np.ndarray:
        return cols.get(name, np.full((n, 3), np.nan))

    p, z, pt, zt = col("p_co"), col("zeta_co"), col("p_co_true"), col("zeta_co_true")
    wrench_names = [k for k in ("f_ext", "tau_ext", "f_ctrl", "tau_ctrl") if k in cols]
    delay = cols.get("peer_delay_s")
    for i in range(n):
        if not math.isfinite(float(wall[i])):
            continue
        ns = round(float(wall[i]) * 1e9)
        g_est = pose_from_row(p[i], z[i]) if poses else None
        g_true = pose_from_row(pt[i], zt[i]) if poses else None

        def emit(i: int = i, ns: int = ns, g_est: Any = g_est, g_true: Any = g_true) -> None:
            if g_est is not None:
                channels.estimate(role, g_est, ns)
            if g_true is not None:
                channels.truth(role, g_true, ns)
            channels.wrenches(role, {k: cols[k][i] for k in wrench_names}, ns)
            if delay is not None and math.isfinite(float(delay[i])):
                d_ms = 1e3 * float(delay[i])  # the peer's messages: the other direction
                channels.delays(
                    None if role == "master" else d_ms, d_ms if role == "master" else None, ns
                )

        yield ns, 0, emit


def _image_events(path: Path, channels: FoxgloveChannels) -> Iterator[Event]:
    if not path.exists():
        return
    with open(path, "rb") as f:
        unpacker = msgpack.Unpacker(f, raw=False)
        packer = msgpack.Packer()
        try:
            for obj in unpacker:
                msg = decode_image_message(packer.pack(obj))
                if msg is None:
                    continue
                ns = round(msg.t_wall_s * 1e9)
                yield ns, 1, functools.partial(channels.camera_frame, msg, ns)
        except (ValueError, msgpack.UnpackException):
            return  # a cut tail (a crash): the frames before it are kept


def _raw_events(node: str, path: Path, context: foxglove.Context) -> Iterator[Event]:
    log = read_telemetry(path)
    channel = foxglove.Channel(f"/{node}/telemetry", schema=_JSON_OBJECT, context=context)
    wall = log.columns.get("wall")
    if wall is None:
        return
    keys = list(log.columns)
    for i in range(log.n_rows):
        if not math.isfinite(float(wall[i])):
            continue
        ns = round(float(wall[i]) * 1e9)
        row = {k: _json_safe(_plain(log.columns[k][i])) for k in keys}
        yield ns, 2, functools.partial(channel.log, row, log_time=ns)


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def export_typed_mcap(
    run_dir: Path,
    logs: Mapping[str, Path],
    out_path: Path,
    cameras: Mapping[str, CameraModel] | None = None,
    arm_slave: bool = False,
) -> dict[str, int]:
    """Write ``out_path``; returns the number of messages per source (rows, images).

    ``arm_slave``: the slave is paper B's arm (its rows hold no camera pose)."""
    context = foxglove.Context()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    writer = foxglove.open_mcap(str(out_path), allow_overwrite=True, context=context)
    try:
        channels = FoxgloveChannels(context, cameras)
        events: list[Event] = []
        for node, path in logs.items():
            if node in ROLES:
                poses = not (node == "slave" and arm_slave)
                events.extend(_row_events(node, read_telemetry(path), channels, poses))
            events.extend(_raw_events(node, path, context))
        n_rows = len(events)
        for role in ROLES:
            events.extend(_image_events(image_stream_path(run_dir, role), channels))
        events.sort(key=lambda e: (e[0], e[1]))
        for _, _, emit in events:
            emit()
        channels.close()
    finally:
        writer.close()
    return {"rows": n_rows, "images": len(events) - n_rows}


def layout() -> fl.Layout:
    """3D (both robots' frames), both cameras with their corners, and forces and delays."""

    def image(role: str) -> fl.SplitItem:
        mode = fl.ImageModeConfig(
            image_topic=f"/{role}/image",
            annotations={f"/{role}/corners": fl.ImageAnnotationSettings(visible=True)},
        )
        panel = fl.ImagePanel(title=f"{role} camera", config=fl.ImageConfig(image_mode=mode))
        return fl.SplitItem(proportion=1, content=panel)

    def plot(title: str, paths: list[tuple[str, str]]) -> fl.SplitItem:
        series = [fl.PlotSeries(value=v, label=label) for v, label in paths]
        panel = fl.PlotPanel(title=title, config=fl.PlotConfig(paths=series, show_legend=True))
        return fl.SplitItem(proportion=1, content=panel)

    three_d = fl.ThreeDeePanel(
        title="robots: target -> camera (true) and camera_est",
        config=fl.ThreeDeeConfig(follow_tf="world"),
    )
    forces = plot(
        "force z on each robot: operator on master (f_op), environment on slave (−f_en), N",
        [("/master/wrench.f_ext[2]", "f_op z"), ("/slave/wrench.f_ext[2]", "−f_en z")],
    )
    delays = plot(
        "link delay per direction, ms",
        [("/link/delay.m2s_ms", "master -> slave"), ("/link/delay.s2m_ms", "slave -> master")],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=2, content=three_d),
                fl.SplitItem(
                    proportion=2,
                    content=fl.SplitContainer(
                        direction="column", items=[image("master"), image("slave")]
                    ),
                ),
                fl.SplitItem(
                    proportion=2,
                    content=fl.SplitContainer(direction="column", items=[forces, delays]),
                ),
            ],
        )
    )
