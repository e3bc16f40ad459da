"""``teleop run --view``: a Foxglove WebSocket client watches one real run of paper-experiment.

The client speaks the Foxglove WebSocket protocol with plain ``websockets``: it takes the
server's channel advertisements, subscribes, and decodes binary ``messageData`` frames
(opcode 1, u32 subscription id, u64 log time ns, payload) with the protobuf schemas the
server advertised. One run (module-scoped) serves every assertion; the run's loop overruns
are printed beside those of the same-length run without the view (in the test report, not
asserted as a time).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import signal
import struct
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zenoh_teleop.common.app.launcher import teleop_command
from zenoh_teleop.common.transport.net import free_tcp_port

cv2 = pytest.importorskip("cv2")
websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")
pytest.importorskip("google.protobuf")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

RUN_S = 10.0  # the client has what it needs ≈ 2 s after the nodes engage
WIDTH, HEIGHT = 160, 120  # paper-experiment's [camera] width, height
FIRST_DATA_S = 5.0  # the acceptance bound: a transform of each robot and an image within 5 s
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@dataclass
class Received:
    """What the client decoded, per topic: the decoded protobuf messages or JSON objects."""

    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: dict[str, list[Any]] = field(default_factory=dict)
    subprotocol: str | None = None
    first_data_s: dict[str, float] = field(default_factory=dict)  # since connected, s
    started: float = 0.0  # monotonic time of the connection, s


WANTED_TOPICS = (
    "/tf",
    "/master/image",
    "/slave/image",
    "/master/corners",
    "/slave/corners",
    "/master/status",
)
WANTED_FRAMES = {"master/camera_est", "slave/camera_est", "master/camera", "slave/camera"}


def _frames(got: Received) -> set[str]:
    return {t.child_frame_id for m in got.messages.get("/tf", []) for t in m.transforms}


def _enough(got: Received) -> bool:
    """Every wanted topic 3 times, every robot frame seen, 2 s after the data started."""
    if not got.first_data_s or time.monotonic() - got.started - min(got.first_data_s.values()) < 2:
        return False
    return (
        all(len(got.messages.get(t, ())) >= 3 for t in WANTED_TOPICS)
        and (_frames(got)) >= WANTED_FRAMES
    )


async def _watch(url: str, deadline_s: float, protobuf_class: Any) -> Received:
    """Connect (retrying), subscribe to every channel advertised, and decode what arrives
    until :func:`_enough` or ``deadline_s`` (monotonic clock)."""
    got = Received()
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline_s:
                raise
            await asyncio.sleep(0.2)  # polling for the server to listen, bounded by deadline_s
    connected = got.started = time.monotonic()
    async with ws:
        got.subprotocol = ws.subprotocol
        classes: dict[int, Any] = {}
        topic_of_sub: dict[int, str] = {}
        while time.monotonic() < deadline_s and not _enough(got):
            try:
                left = max(0.05, deadline_s - time.monotonic())
                frame = await asyncio.wait_for(ws.recv(), timeout=left)
            except TimeoutError:
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                if op.get("op") == "advertise":
                    subs = []
                    for ch in op["channels"]:
                        sub_id = len(topic_of_sub) + 1
                        got.channels[ch["topic"]] = ch
                        topic_of_sub[sub_id] = ch["topic"]
                        if ch["encoding"] == "protobuf":
                            schema = base64.b64decode(ch["schema"])
                            classes[sub_id] = protobuf_class(ch["schemaName"], schema)
                        subs.append({"id": sub_id, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if frame[0] != 1:  # only messageData
                continue
            sub_id, _log_ns = struct.unpack_from("<IQ", frame, 1)
            payload = frame[13:]
            topic = topic_of_sub[sub_id]
            if sub_id in classes:
                message = classes[sub_id].FromString(payload)
            else:
                message = json.loads(payload)
            got.messages.setdefault(topic, []).append(message)
            got.first_data_s.setdefault(topic, time.monotonic() - connected)
    return got


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@dataclass
class ViewedRun:
    run_dir: Path
    returncode: int
    received: Received
    view_log: str


@pytest.fixture(scope="module")
def viewed_run(
    tmp_path_factory: pytest.TempPathFactory, protobuf_class: Any
) -> Iterator[ViewedRun]:
    tmp = tmp_path_factory.mktemp("view")
    run_dir = tmp / "run"
    port = free_tcp_port()
    cmd = [
        *teleop_command(), "run", "paper-experiment", "--duration", str(RUN_S), "--out",
        str(run_dir), "--quiet", "--no-plots", "--view", "--view-port", str(port),
    ]  # fmt: skip
    with open(tmp / "run.out", "wb") as out:
        proc = subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip
    try:
        # the view starts once session.json is written; data flows once the nodes engage
        url = f"ws://127.0.0.1:{port}"
        received = asyncio.run(_watch(url, time.monotonic() + 120, protobuf_class))
        rc = proc.wait(timeout=120)
        view_log = (run_dir / "logs" / "view.log").read_text(errors="replace")
        yield ViewedRun(run_dir, rc, received, view_log)
    finally:
        _kill_group(proc)


def test_the_client_is_offered_the_typed_channels(viewed_run: ViewedRun) -> None:
    got = viewed_run.received
    assert got.subprotocol in SUBPROTOCOLS
    for topic, schema in (
        ("/tf", "foxglove.FrameTransforms"),
        ("/master/image", "foxglove.CompressedImage"),
        ("/slave/image", "foxglove.CompressedImage"),
        ("/master/corners", "foxglove.ImageAnnotations"),
        ("/master/pose_est", "foxglove.PoseInFrame"),
    ):
        assert got.channels[topic]["schemaName"] == schema, topic
        assert got.channels[topic]["encoding"] == "protobuf"


def test_transforms_of_both_robots_and_images_arrive_within_5_s(viewed_run: ViewedRun) -> None:
    got = viewed_run.received
    counts = {topic: len(m) for topic, m in got.messages.items()}
    assert _frames(got) >= WANTED_FRAMES, counts
    # the nodes engage a few seconds after the view connects: time from the first message of
    # any channel, which is when data starts to flow
    start = min(got.first_data_s.values())
    for topic in ("/tf", "/master/image", "/slave/image"):
        assert got.first_data_s[topic] - start < FIRST_DATA_S, (topic, got.first_data_s)
    for role in ("master", "slave"):
        image = got.messages[f"/{role}/image"][-1]
        assert image.format == "jpeg"
        decoded = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert decoded is not None and decoded.shape[:2] == (HEIGHT, WIDTH), role
        corners = got.messages[f"/{role}/corners"][-1]
        assert len(corners.points) == 2  # detected and predicted
        assert len(corners.points[0].points) >= 4


def test_the_camera_transform_is_the_observed_pose(viewed_run: ViewedRun) -> None:
    """target -> camera is g_co⁻¹: its translation's length is the camera's distance to the
    target, the length of the streamed pose_true position."""
    got = viewed_run.received
    pose = got.messages["/master/pose_true"][-1].pose.position
    tf = [
        t for m in got.messages["/tf"] for t in m.transforms if t.child_frame_id == "master/camera"
    ][-1]
    d_pose = np.linalg.norm([pose.x, pose.y, pose.z])
    d_tf = np.linalg.norm([tf.translation.x, tf.translation.y, tf.translation.z])
    assert 0.3 < d_pose < 5.0
    assert d_tf == pytest.approx(d_pose, rel=0.2)  # a frame or so apart at most


def test_the_run_with_the_view_is_stable_and_reports_its_overruns(viewed_run: ViewedRun) -> None:
    assert viewed_run.returncode in (0, 5), viewed_run.run_dir  # stable, or too short to tell
    summary = json.loads((viewed_run.run_dir / "summary.json").read_text())
    assert summary.get("verdict") != "unstable", summary.get("instability")
    loop = summary["loop"]
    print(
        f"\nloop overruns with the view: master {loop['master']['overrun_frac']:.4f}, "
        f"slave {loop['slave']['overrun_frac']:.4f}"
    )
    assert "teleop view:" in viewed_run.view_log
    counters = json.loads(viewed_run.view_log.strip().splitlines()[-1].split("teleop view: ", 1)[1])
    assert counters["images"] > 0 and counters["states"] > 0
    assert counters["rejected"] == 0
    status = viewed_run.received.messages["/master/status"][-1]
    assert status["mode"] in ("engaged", "align", "hold") and 0.0 <= status["coupling_gain"] <= 1.0


@pytest.fixture(scope="module")
def exported(viewed_run: ViewedRun, protobuf_class: Any) -> dict[str, list[tuple[int, Any]]]:
    """``teleop export`` of the viewed run, read back: topic -> [(log ns, decoded message)]."""
    mcap_reader = pytest.importorskip("mcap.reader")
    out = viewed_run.run_dir / "typed.mcap"
    done = subprocess.run(
        [*teleop_command(), "export", str(viewed_run.run_dir), "--mcap", str(out)],
        capture_output=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr.decode(errors="replace")
    messages: dict[str, list[tuple[int, Any]]] = {}
    classes: dict[int, Any] = {}
    with open(out, "rb") as f:
        for schema, channel, message in mcap_reader.make_reader(f).iter_messages():
            if schema.encoding == "protobuf":
                if schema.id not in classes:
                    classes[schema.id] = protobuf_class(schema.name, schema.data)
                decoded = classes[schema.id].FromString(message.data)
            else:
                decoded = json.loads(message.data)
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
    return messages


def test_export_has_both_robots_transforms_images_and_the_raw_rows(
    exported: dict[str, list[tuple[int, Any]]], viewed_run: ViewedRun
) -> None:
    frames = {t.child_frame_id for _, m in exported["/tf"] for t in m.transforms}
    assert frames >= WANTED_FRAMES
    for topic, messages in exported.items():
        times = [ns for ns, _ in messages]
        assert times == sorted(times), topic  # monotonic per channel
    rows = len(exported["/master/telemetry"])
    assert len(exported["/master/pose_est"]) == rows > 100  # one pose per telemetry row
    for role in ("master", "slave"):
        images = exported[f"/{role}/image"]
        # [camera] stream_hz = 10 Hz of the node's clock over the RUN_S s run (on a loaded
        # machine a node may run slower than the wall clock, so wall time is not the measure)
        assert len(images) == pytest.approx(10.0 * RUN_S, rel=0.15), role
        jpeg = np.frombuffer(images[-1][1].data, np.uint8)
        assert cv2.imdecode(jpeg, cv2.IMREAD_UNCHANGED).shape[:2] == (HEIGHT, WIDTH)


def test_export_layout_names_the_panels(tmp_path: Path) -> None:
    out = tmp_path / "layout.json"
    done = subprocess.run(
        [*teleop_command(), "export", "--layout", str(out)], capture_output=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    text = out.read_text()
    for panel in ('"ThreeDee"', '"Image"', '"Plot"', '"/master/image"', '"/slave/corners"'):
        assert panel in text


# --- a secured session: the observer identity sees everything, no credentials nothing -------


def _put_states_and_images(session: Any, sid: str, stop: Any) -> None:
    """The master's side of a session: state messages at ~100 Hz and an image every 10th."""
    from zenoh_teleop.common.bilateral.messages import StateMessage, encode
    from zenoh_teleop.common.sim.frame_stream import encode_jpeg
    from zenoh_teleop.common.transport.image_stream import image_key
    from zenoh_teleop.common.transport.net import state_key
    from zenoh_teleop.common.vision.image_message import ImageMessage, encode_image_message

    state_pub = session.declare_publisher(state_key(sid, "master"))
    image_pub = session.declare_publisher(image_key(sid, "master"))
    jpeg = encode_jpeg(np.full((HEIGHT, WIDTH), 128, np.uint8))
    g = np.eye(4)
    g[2, 3] = 1.5
    seq = 0
    while not stop.wait(0.01):  # a producer's pacing, not a wait for a condition
        v = np.array([0.0, 0.0, 1.5])
        z = np.zeros(3)
        now = time.time()
        state_pub.put(encode(StateMessage(sid, "master", seq, now, 0.01 * seq, v, z, z, z, z, z)))
        if seq % 10 == 0:
            image = ImageMessage(
                "master", now, 0.01 * seq, WIDTH, HEIGHT, g, np.arange(0), np.zeros((0, 2)), jpeg
            )
            image_pub.put(encode_image_message(image))
        seq += 1


@pytest.fixture(scope="module")
def secure_net(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    import threading

    from zenoh_teleop.common.transport.net import NetConfig, open_session
    from zenoh_teleop.common.transport.security import SecureSetupConfig, write_secure_setup

    tmp = tmp_path_factory.mktemp("secure-view")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    files = write_secure_setup(
        SecureSetupConfig(sid="secview", out_dir=tmp / "sec", router_listen=(endpoint,))
    )
    router = open_session(
        NetConfig(mode="router", listen=(endpoint,), config_file=str(files.router_config))
    )
    master = open_session(
        NetConfig(mode="client", config_file=str(files.client_configs["master"])), 1.42
    )
    stop = threading.Event()
    producer = threading.Thread(target=_put_states_and_images, args=(master, "secview", stop))
    producer.start()
    try:
        yield files, tmp
    finally:
        stop.set()
        producer.join(10)
        master.close()
        router.close()


def _start_view(tmp: Path, config: Path, port: int, name: str) -> subprocess.Popen[bytes]:
    cmd = [
        *teleop_command(), "view", "--sid", "secview", "--mode", "client",
        "--zenoh-config", str(config), "--port", str(port),
    ]  # fmt: skip
    with open(tmp / f"{name}.out", "wb") as out:
        return subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip


def test_the_observer_identity_views_a_secured_session(
    secure_net: Any, protobuf_class: Any
) -> None:
    files, tmp = secure_net
    port = free_tcp_port()
    view = _start_view(tmp, files.client_configs["observer"], port, "observer")
    try:

        async def watch() -> Received:
            got = Received()
            deadline = time.monotonic() + 60
            while not got.messages.get("/master/image") and time.monotonic() < deadline:
                until = min(deadline, time.monotonic() + 5)
                got = await _watch(f"ws://127.0.0.1:{port}", until, protobuf_class)
            return got

        got = asyncio.run(watch())
    finally:
        _kill_group(view)
    assert "master/camera" in _frames(got) and "master/camera_est" in _frames(got)
    jpeg = np.frombuffer(got.messages["/master/image"][-1].data, np.uint8)
    assert cv2.imdecode(jpeg, cv2.IMREAD_UNCHANGED).shape[:2] == (HEIGHT, WIDTH)


def test_without_credentials_the_view_gets_nothing(secure_net: Any) -> None:
    files, tmp = secure_net
    lines = [
        line
        for line in files.client_configs["observer"].read_text().splitlines()
        if not line.startswith("//")
    ]
    config = json.loads("\n".join(lines))
    config.get("transport", {}).get("auth", {}).pop("usrpwd", None)
    bare = tmp / "no-credentials.json5"
    bare.write_text(json.dumps(config))
    port = free_tcp_port()
    view = _start_view(tmp, bare, port, "bare")
    try:
        rc = view.wait(timeout=60)
    finally:
        _kill_group(view)
    out = (tmp / "bare.out").read_text()
    assert rc == 2, out
    assert "network error" in out and "Traceback" not in out
    with pytest.raises(OSError):  # nothing was ever served
        asyncio.run(_watch(f"ws://127.0.0.1:{port}", time.monotonic(), None))
