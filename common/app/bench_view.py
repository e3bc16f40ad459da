"""``teleop bench --view``: what the live view and the image stream cost the control loops.

Two real-time runs of paper-experiment (rendered cameras) of the same length, one after the
other in this command: without the view and with ``[camera] stream_hz = 0``, then with
``--view`` and the default 10 Hz stream while a Foxglove WebSocket client (plain
``websockets``, JSON channels only) is subscribed. Reported: each node's loop overrun
fraction in both runs and their difference (points), and the latency from a node's state
(its send time ``t``) to the client's receipt of the ``/<role>/wrench`` message carrying it,
median and p99 (ms; same host, same clock).
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from zenoh_teleop.common.app.launcher import teleop_command
from zenoh_teleop.common.math.stats import median_p99
from zenoh_teleop.common.transport.net import free_tcp_port

_SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
_TOPICS = ("/master/wrench", "/slave/wrench")


async def _collect_latencies(url: str, until: Any, connect_deadline_s: float) -> list[float]:
    """Subscribe to the wrench channels; state -> receipt latencies (s) until ``until()``."""
    import websockets
    from websockets.typing import Subprotocol

    subprotocols = [Subprotocol(p) for p in _SUBPROTOCOLS]
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=subprotocols, max_size=None)
            break
        except OSError:
            if time.monotonic() > connect_deadline_s:
                return []
            await asyncio.sleep(0.2)  # the server is not listening yet
    latencies: list[float] = []
    async with ws:
        subscriptions: set[int] = set()
        while not until():
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except TimeoutError:
                continue
            except websockets.ConnectionClosed:
                break
            received = time.time()
            if isinstance(frame, str):
                op = json.loads(frame)
                if op.get("op") == "advertise":
                    subs = [
                        {"id": ch["id"], "channelId": ch["id"]}
                        for ch in op["channels"]
                        if ch["topic"] in _TOPICS
                    ]
                    subscriptions.update(s["id"] for s in subs)
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if frame[0] == 1 and int.from_bytes(frame[1:5], "little") in subscriptions:
                t_state = json.loads(frame[13:]).get("t_state_s")
                if t_state:
                    latencies.append(received - float(t_state[0]))
    return latencies


def _loop_of(summary: dict[str, Any]) -> dict[str, float]:
    loop = summary.get("loop", {})
    return {role: float(loop.get(role, {}).get("overrun_frac", float("nan"))) for role in loop}


def _run(seconds: float, out: Path, args: list[str]) -> subprocess.Popen[bytes]:
    cmd = [
        *teleop_command(), "run", "paper-experiment", "--duration", str(seconds), "--quiet",
        "--no-plots", "--out", str(out), *args,
    ]  # fmt: skip
    return subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )


def _finish(proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


def bench_view(seconds: float = 20.0) -> dict[str, Any]:
    """The JSON report of the module docstring."""
    timeout_s = seconds * 4 + 120
    with tempfile.TemporaryDirectory() as tmp:
        plain_out, viewed_out = Path(tmp) / "plain", Path(tmp) / "viewed"
        plain = _run(seconds, plain_out, ["--set", "camera.stream_hz=0"])
        _finish(plain, timeout_s)
        port = free_tcp_port()
        viewed = _run(seconds, viewed_out, ["--view", "--view-port", str(port)])
        latencies = asyncio.run(
            _collect_latencies(
                f"ws://127.0.0.1:{port}",
                lambda: viewed.poll() is not None,
                time.monotonic() + 60,
            )
        )
        _finish(viewed, timeout_s)
        without = _loop_of(json.loads((plain_out / "summary.json").read_text()))
        with_view = _loop_of(json.loads((viewed_out / "summary.json").read_text()))
    median_s, p99_s = median_p99(latencies)
    return {
        "seconds": seconds,
        "overrun_frac_without_view": without,
        "overrun_frac_with_view": with_view,
        "overrun_points_added": {
            role: 100.0 * (with_view[role] - without[role]) for role in with_view if role in without
        },
        "state_to_websocket_ms": {
            "median": 1e3 * median_s,
            "p99": 1e3 * p99_s,
            "samples": len(latencies),
        },
    }
