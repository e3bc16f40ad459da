"""The rendered camera in a process of its own, so render + detect run beside the control loop.

PyBullet holds the GIL while it renders (≈ 1.2 ms at 160x120) and detection takes ≈ 0.7 ms,
so :class:`common.sim.rendered_camera.RenderedFeatureSource` inside a 500 Hz tick (2 ms a
period) overruns the period at every frame. :class:`WorkerFeatureSource` is the same
feature source (``camera``, ``points_o``, ``capture(g_co_true, t_s) -> FeatureFrame``,
``last_image``) whose renderer and detector live in a worker process.

Latency: one frame, like a real camera. ``capture(g, t)`` returns the frame of the
*previous* request, stamped (``FeatureFrame.t_s``) with the time its image was taken, i.e.
the previous capture's ``t``, and holds ``(g, t)`` as the next request until
:meth:`~WorkerFeatureSource.send_held` hands it to the worker. The runtimes call that once
the tick's messages are out (``EndpointNode.after_publish``), so the worker renders while
the node sleeps instead of beside the rest of its tick (both nodes take their frames at the
same instants, so two renders would otherwise overlap two frame ticks). ``collect`` sends a
request still held first: a caller that never calls ``send_held`` gets the same frames,
only waiting for each render. The worker renders the initial pose as soon as it starts, so
the first capture returns the initial view (the camera was running before the first tick).
Put exactly: the k-th frame returned equals the k-th frame of an in-process
``RenderedFeatureSource`` (same spec, same generator state) fed the poses
``g_co_initial, g_0, g_1, ...``.

One code path for real and simulated time: ``capture`` always waits for the previous
request's result (it never skips one), so a simulated-time run is deterministic and its
seeded noise is drawn in the same order as in process. In real time the wait is normally
zero: a frame takes ≈ 2 ms of the worker's time and captures are 33 ms apart. The wait has
a deadline (``frame_timeout_s``) and a dead worker is seen at once (its process sentinel).

Scene. The worker owns a PyBullet DIRECT client holding a :class:`QuadrotorWorld` that is
never stepped and from which the robot and the target plate are removed: only the marker
quads (and the transparent floor) of :class:`RenderedFeatureSource` remain. The plate
reaches 2 cm beyond the outermost corner points, the markers' white quiet zones one module
(7.5 cm by default), so it is hidden behind them: without it the images are the same and a
frame renders up to 0.4 ms faster (1.06 instead of 1.48 ms at 1.7 m). The target is static
and the camera eye-in-hand, so a pose ``g_co`` is all the worker needs (camera at
``g_wc = g_wo g_co⁻¹``).

IPC. One duplex pipe. A request is the pose (16 float64) and time, a reply the ids, pixels
and the worker's render/detect times, both packed with ``struct`` (a few µs; pickle took
80-120 µs here); a capture costs the node ≈ 0.25 ms in all, once a frame. Images cross the
pipe only when ``last_image`` is read (a node's few pictures per run); the worker keeps the
images of its last two frames for that. Host-wide, workers take turns to render (a
``flock``, see :class:`_RenderTurn`). Units: s, ms where the name says so, px.

Process lifetime. ``spawn`` context: a fork would copy the parent's Zenoh session threads
and PyBullet client (as with any spawned process, a script that builds a rendered node must
keep its main code under ``if __name__ == "__main__":``; the error says so). The worker
starts its own session, so the launcher's SIGTERM to a node's process group (or a
terminal's Ctrl-C) stops the node, which then stops its camera after its last tick, rather
than the camera dying under a running node; and it lowers its priority (nice 10 for itself
and its autogroup): on a 2-core machine shared by two control loops and the link, a frame
has 33 ms of slack and a tick 2 ms. It exits on a ``stop`` request
(:meth:`WorkerFeatureSource.close`), at end-of-file on the pipe (the parent closed it or
died), or when its parent pid changes (checked every ``_PARENT_CHECK_S`` while idle): no
orphans. An exception in the worker is sent back with its traceback and raised in the node
as :class:`CameraWorkerError`; a worker that died is reported with its exit code.
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import math
import multiprocessing
import os
import pickle
import select
import struct
import sys
import tempfile
import time
import traceback
import weakref
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.geometry import Array, Floats, RigidMotion, make_pose, rotz
from zenoh_teleop.common.math.stats import median_p99
from zenoh_teleop.common.sim.frame_stream import (
    FrameStreamer,
    ImageSink,
    ImageStream,
    RecordingSink,
)
from zenoh_teleop.common.sim.quadrotor import QuadrotorSpec, QuadrotorWorld
from zenoh_teleop.common.sim.rendered_camera import (
    MIN_FEATURE_POINTS,
    RenderedCameraSpec,
    RenderedFeatureSource,
    intrinsics_from_projection,
    projection_matrix,
    with_calibration_error,
)
from zenoh_teleop.common.system.lifetime import die_with_parent
from zenoh_teleop.common.vision.camera import FeatureFrame, PinholeCamera
from zenoh_teleop.common.vision.markers import MarkerLayout, corner_points

__all__ = [
    "CameraWorkerError",
    "CameraWorkerSpecError",
    "WorkerFeatureSource",
    "WorldWithCamera",
    "bench_worker",
]

_PARENT_CHECK_S = 0.5  # how often an idle worker checks that its parent is alive
_STOP_TIMEOUT_S = 5.0  # close(): time the worker gets to exit before it is killed
_NICE = 10  # the worker's (and its autogroup's) nice value: a frame has 33 ms of slack
_IMAGES_KEPT = 2  # the frame last returned and the one being rendered
_TIMING_WINDOW = 4096


class CameraWorkerError(RuntimeError):
    """The camera worker failed, died, or gave no frame before the deadline."""


class CameraWorkerSpecError(ConfigError):
    """A :class:`WorkerFeatureSource` parameter is out of range."""


def _check_timeout(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CameraWorkerSpecError(f"{name}={value!r}: must be a number in (0, 3600] s")
    if not (math.isfinite(value) and 0.0 < value <= 3600.0):
        raise CameraWorkerSpecError(f"{name}={value!r}: must be in (0, 3600] s")
    return float(value)


# ------------------------------------------------------------------ wire format

# Frames cross the pipe both ways at 30 Hz, so they are packed by hand: pickling a small
# tuple holding a numpy array costs 80-120 µs on these VMs, struct + tobytes a few µs. The
# rare messages (ready, image, error, stop) are pickled. The first byte says which.
_FRAME, _PICKLED = b"F", b"P"
_REQUEST = struct.Struct("<qd")  # seq, t_s (s); then g_co as 16 float64, row-major
_REPLY = struct.Struct("<qdddq")  # seq, t_s, render_ms, detect_ms, n; n int64 ids, (n, 2) px


def _pack_request(seq: int, g_co: Array, t_s: float) -> bytes:
    g = np.ascontiguousarray(g_co, dtype=np.float64)
    if g.shape != (4, 4):
        raise CameraWorkerError(f"g_co_true: must be a 4x4 pose, got shape {g.shape}")
    return _FRAME + _REQUEST.pack(seq, t_s) + g.tobytes()


def _unpack_request(data: bytes) -> tuple[int, Array, float]:
    seq, t_s = _REQUEST.unpack_from(data, 1)
    g = np.frombuffer(data, dtype=np.float64, count=16, offset=1 + _REQUEST.size)
    return int(seq), g.reshape(4, 4), float(t_s)


def _pack_frame(seq: int, frame: FeatureFrame, render_ms: float, detect_ms: float) -> bytes:
    ids = np.ascontiguousarray(frame.ids, dtype=np.int64)
    pixels = np.ascontiguousarray(frame.pixels, dtype=np.float64).reshape(-1, 2)
    header = _REPLY.pack(seq, frame.t_s, render_ms, detect_ms, ids.size)
    return _FRAME + header + ids.tobytes() + pixels.tobytes()


def _unpack_frame(data: bytes) -> tuple[str, int, FeatureFrame, float, float]:
    seq, t_s, render_ms, detect_ms, n = _REPLY.unpack_from(data, 1)
    offset = 1 + _REPLY.size
    ids = np.frombuffer(data, dtype=np.int64, count=n, offset=offset).copy()
    pixels = np.frombuffer(data, dtype=np.float64, count=2 * n, offset=offset + 8 * n)
    frame = FeatureFrame(ids=ids, pixels=pixels.reshape(n, 2).copy(), t_s=float(t_s))
    return "frame", int(seq), frame, float(render_ms), float(detect_ms)


def _pack(message: tuple[Any, ...]) -> bytes:
    return _PICKLED + pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)


# ------------------------------------------------------------------ the worker process


def _serve(
    conn: Connection,
    parent_pid: int,
    layout: MarkerLayout,
    spec: RenderedCameraSpec,
    rng: np.random.Generator,
    g_co_initial: Array,
    stream: ImageStream | None = None,
) -> None:
    """Worker main: build the scene, then answer requests until stopped or orphaned."""
    die_with_parent(parent_pid)  # even while rendering, and when the node is killed with -9
    _yield_to_control_loops()
    try:
        world = QuadrotorWorld(QuadrotorSpec(), corner_points(layout), g_co_initial)
    except BaseException:
        _send_error(conn, "building the scene")
        return
    try:
        # only the markers are rendered: the robot would be in view where the world left it,
        # and the plate behind the markers costs up to 0.4 ms a frame and changes no feature
        world.client.removeBody(world.robot_id)
        world.client.removeBody(world.target_id)
        source = RenderedFeatureSource(world, layout, spec, rng)
        conn.send_bytes(_pack(("ready", os.getpid())))
        _answer(conn, parent_pid, source, _open_stream(stream))
    except (BrokenPipeError, ConnectionResetError, EOFError):
        pass  # the parent is gone
    except BaseException:
        _send_error(conn, "rendering")
    finally:
        world.close()
        conn.close()


def _yield_to_control_loops() -> None:
    """Make the worker the first to wait when the CPUs are contended (Linux; best effort).

    Its own session takes it out of the node's process group (a group signal stops the node,
    which then stops the worker) and into its own autogroup, whose nice value is what the
    scheduler weighs against the control loops' groups (a task's own nice only counts inside
    its group). One OpenCV thread keeps a detection on one core. Measured here with a 500 Hz
    loop beside two workers: nice 0 gave 9-24 % overruns, nice 10 or 19 3-8 % (1.4-2.2 %
    without the workers); SCHED_BATCH or SCHED_IDLE made it worse (6-9 %).
    """
    os.setsid()
    cv2.setNumThreads(1)
    with contextlib.suppress(OSError):
        Path("/proc/self/autogroup").write_text(f"{_NICE}\n")
    with contextlib.suppress(OSError):
        os.nice(_NICE)


class _RenderTurn:
    """A host-wide turn to render (``flock`` on one file per user in the temp directory).

    Nodes on one host start their frames at the same instants (both at 30 Hz from the
    engagement), so their workers would render at once and, on 2 cores, leave no core to
    the control loops for 2 ms. Taking turns staggers them by one render: measured with a
    500 Hz loop beside two workers, 3.5-4.8 % overruns rendering together, 2.0-3.2 %
    staggered, 1.5-1.9 % without workers. The kernel drops the lock of a worker that dies.
    Without a lock file (read-only temp directory) every worker renders when asked.
    """

    def __init__(self) -> None:
        path = Path(tempfile.gettempdir()) / f"teleop-camera-{os.getuid()}.lock"
        try:
            self._fd: int | None = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        except OSError:
            self._fd = None

    def __enter__(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_EX)

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _open_stream(stream: ImageStream | None) -> FrameStreamer | None:
    """The viewer stream, if any; one that cannot open is reported and left off (viewers
    are optional, the node's frames are not)."""
    if stream is None or stream.stream_hz <= 0.0:
        return None
    try:
        sink: ImageSink = stream.open()
        if stream.record_path is not None:
            sink = RecordingSink(sink, Path(stream.record_path))
        return FrameStreamer(sink, stream.role, stream.stream_hz)
    except Exception as exc:
        print(f"camera worker: image stream off: {exc}", file=sys.stderr, flush=True)
        return None


def _answer(
    conn: Connection,
    parent_pid: int,
    source: RenderedFeatureSource,
    streamer: FrameStreamer | None,
) -> None:
    images: collections.OrderedDict[int, NDArray[np.uint8]] = collections.OrderedDict()
    turn = _RenderTurn()
    try:
        _answer_requests(conn, parent_pid, source, images, turn, streamer)
    finally:
        turn.close()
        if streamer is not None:
            streamer.close()


def _answer_requests(
    conn: Connection,
    parent_pid: int,
    source: RenderedFeatureSource,
    images: collections.OrderedDict[int, NDArray[np.uint8]],
    turn: _RenderTurn,
    streamer: FrameStreamer | None,
) -> None:
    size = (source.spec.width, source.spec.height)
    while True:
        if not conn.poll(_PARENT_CHECK_S):
            if os.getppid() != parent_pid:
                return  # re-parented: the node died without closing the pipe's other end
            continue
        data = conn.recv_bytes()
        if data[:1] == _FRAME:
            seq, g_co, t_s = _unpack_request(data)
            with turn:
                frame = source.capture(g_co, t_s)
            images[seq] = source.last_image if source.last_image is not None else _no_image()
            while len(images) > _IMAGES_KEPT:
                images.popitem(last=False)
            conn.send_bytes(_pack_frame(seq, frame, source.last_render_ms, source.last_detect_ms))
            if streamer is not None and streamer.due(t_s):  # after the reply: the node waits not
                streamer.offer(t_s, g_co, frame, images[seq], size)
            continue
        request = pickle.loads(data[1:])
        if request[0] == "image":
            conn.send_bytes(_pack(("image", request[1], images.get(request[1]))))
        elif request[0] == "stop":
            return
        else:
            raise CameraWorkerError(f"unknown request {request[0]!r}")


def _no_image() -> NDArray[np.uint8]:
    return np.zeros((0, 0), dtype=np.uint8)


def _send_error(conn: Connection, during: str) -> None:
    """Send the exception being handled: its one-line summary first, then the traceback."""
    summary = traceback.format_exception_only(*sys.exc_info()[:2])[-1].strip()
    with contextlib.suppress(OSError):  # the parent is gone: nobody to tell
        conn.send_bytes(_pack(("error", f"while {during}: {summary}\n{traceback.format_exc()}")))


# ------------------------------------------------------------------ the node's side


class WorkerFeatureSource:
    """Rendered features from a worker process, one frame late (see the module docstring).

    ``camera`` is what the observer is given (with the spec's calibration error),
    ``true_camera`` the renderer's intrinsics, ``points_o`` the corner points (4k, 3).
    After each :meth:`capture`: ``last_frame``, ``last_render_ms``, ``last_detect_ms``
    (the worker's times for that frame), ``last_wait_ms`` (how long capture blocked);
    ``frames`` and ``frames_without_features`` (< 4 points) count returned frames.
    ``last_image`` fetches the returned frame's grey image from the worker (one round trip,
    the first time it is read per frame). ``rng`` is copied to the worker, which draws the
    noise. Call :meth:`close` (or use it as a context manager).
    """

    def __init__(
        self,
        layout: MarkerLayout,
        spec: RenderedCameraSpec,
        rng: np.random.Generator,
        g_co_initial: Array,
        t0_s: float = 0.0,
        name: str = "camera",
        start_timeout_s: float = 60.0,
        frame_timeout_s: float = 10.0,
        stream: ImageStream | None = None,
    ) -> None:
        self.name = name
        self.layout = layout
        self.spec = spec
        self.start_timeout_s = _check_timeout("start_timeout_s", start_timeout_s)
        self.frame_timeout_s = _check_timeout("frame_timeout_s", frame_timeout_s)
        g0 = np.array(g_co_initial, dtype=float)
        if g0.shape != (4, 4) or not np.all(np.isfinite(g0)):
            raise CameraWorkerSpecError(
                f"g_co_initial: must be a finite 4x4 pose, got shape {g0.shape}"
            )
        self.points_o = corner_points(layout)
        self.points_o.setflags(write=False)
        self.true_camera: PinholeCamera = intrinsics_from_projection(
            projection_matrix(spec), spec.width, spec.height
        )
        self.camera: PinholeCamera = with_calibration_error(self.true_camera, spec)
        self.last_frame: FeatureFrame | None = None
        self.last_render_ms = 0.0
        self.last_detect_ms = 0.0
        self.last_wait_ms = 0.0
        self.frames = 0
        self.frames_without_features = 0
        self._seq = 0
        self._pending: int | None = None  # seq of the request the worker is working on
        self._ready: tuple[Any, ...] | None = None  # its reply, if it came in early
        self._held: bytes | None = None  # the next request, packed, until send_held
        self._returned_seq: int | None = None
        self._image: NDArray[np.uint8] | None = None
        self._times: dict[str, collections.deque[float]] = {
            k: collections.deque(maxlen=_TIMING_WINDOW) for k in ("render", "detect", "wait")
        }
        context = multiprocessing.get_context("spawn")
        self._conn, child_conn = context.Pipe(duplex=True)
        self._process = context.Process(
            target=_serve,
            args=(child_conn, os.getpid(), layout, spec, rng, g0, stream),
            name=f"teleop-{name}".replace(" ", "-"),
            daemon=True,
        )
        self._process.start()
        child_conn.close()  # the worker holds its end; ours must go so EOF can be seen
        self._conn_fd = self._conn.fileno()
        self._poller = select.poll()
        for fd in (self._conn_fd, self._process.sentinel):
            self._poller.register(fd, select.POLLIN)
        self._close = weakref.finalize(self, _stop, self._process, self._conn)
        try:
            self._receive("ready", self.start_timeout_s)
        except CameraWorkerError as exc:
            self.close()
            if "died" not in str(exc):
                raise
            raise CameraWorkerError(
                f"{exc} while starting; its stderr says why (a script that builds a rendered "
                "camera must keep its main code under `if __name__ == '__main__':`, since the "
                "spawned worker imports the main module)"
            ) from exc
        except BaseException:
            self.close()
            raise
        self.submit(g0, t0_s)

    @property
    def pid(self) -> int | None:
        """Process id of the worker (None before it started)."""
        return self._process.pid

    @property
    def closed(self) -> bool:
        return not self._close.alive

    def submit(self, g_co_true: Array, t_s: float) -> None:
        """Hand the worker a pose to render; at most one request is outstanding, held or sent."""
        if self._held is not None:
            raise CameraWorkerError(f"{self.name} worker: a captured request is held")
        self._send_request(_pack_request(self._seq, g_co_true, float(t_s)))

    def _send_request(self, request: bytes) -> None:
        """Send a packed request (numbered ``self._seq``) and count it outstanding."""
        self._check_open()
        if self._pending is not None:
            raise CameraWorkerError(f"{self.name} worker: request {self._pending} still pending")
        try:
            self._conn.send_bytes(request)
        except OSError as exc:
            raise self._death(f"could not send a request ({exc})") from exc
        self._pending = self._seq
        self._seq += 1

    def collect(self) -> FeatureFrame:
        """Wait (up to ``frame_timeout_s``) for the outstanding request's frame (sending a
        held request first)."""
        self._check_open()
        self.send_held()
        if self._pending is None:
            raise CameraWorkerError(f"{self.name} worker: no request to collect")
        started = time.perf_counter()
        reply = self._ready or self._receive("frame", self.frame_timeout_s)
        self._ready = None
        self.last_wait_ms = (time.perf_counter() - started) * 1e3
        _, seq, frame, render_ms, detect_ms = reply
        self._pending = None
        self._returned_seq, self._image = seq, None
        self.last_frame = frame
        self.last_render_ms, self.last_detect_ms = render_ms, detect_ms
        for key, value in (("render", render_ms), ("detect", detect_ms)):
            self._times[key].append(value)
        self._times["wait"].append(self.last_wait_ms)
        self.frames += 1
        if frame.count < MIN_FEATURE_POINTS:
            self.frames_without_features += 1
        return frame

    def capture(self, g_co_true: Array, t_s: float) -> FeatureFrame:
        """The frame of the previous request (image time in ``t_s``); holds ``g_co_true`` at
        ``t_s`` as the next request, which :meth:`send_held` (or the next capture) sends."""
        frame = self.collect()
        # checked and numbered now: nothing else is sent while it is held (submit refuses)
        self._held = _pack_request(self._seq, g_co_true, float(t_s))
        return frame

    @property
    def request_held(self) -> bool:
        """Whether a capture's next request waits for :meth:`send_held`."""
        return self._held is not None

    def send_held(self) -> None:
        """Hand the worker the request the last capture held, if any."""
        held = self._held
        if held is not None:
            self._held = None
            self._send_request(held)

    @property
    def last_image(self) -> NDArray[np.uint8] | None:
        """Grey image (H, W) of the frame last returned, fetched from the worker (None before
        the first frame)."""
        if self._returned_seq is None or self.closed:
            return None
        if self._image is None:
            try:
                self._conn.send_bytes(_pack(("image", self._returned_seq)))
            except OSError as exc:
                raise self._death(f"could not send a request ({exc})") from exc
            reply = self._receive("image", self.frame_timeout_s)
            self._image = reply[2]
        return self._image

    def timing_ms(self) -> dict[str, float]:
        """Median and p99 (ms; NaN if none) of the worker's render and detect times and of
        the time capture waited for a frame, over the recent frames."""
        out: dict[str, float] = {}
        for name, samples in self._times.items():
            out[f"{name}_median_ms"], out[f"{name}_p99_ms"] = median_p99(samples)
        return out

    def close(self) -> None:
        """Stop the worker (a request, then a kill after ``_STOP_TIMEOUT_S``); idempotent."""
        self._close()

    def __enter__(self) -> WorkerFeatureSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -------------------------------------------------------------- replies

    def _check_open(self) -> None:
        if self.closed:
            raise CameraWorkerError(f"{self.name} worker: used after close()")

    def _receive(self, kind: str, timeout_s: float) -> tuple[Any, ...]:
        """The next reply of ``kind``; a frame reply met on the way is kept for collect()."""
        deadline = time.monotonic() + timeout_s
        while True:
            # one poll(2) on the pipe and the process sentinel: in real time the reply is
            # usually there already and this is the only system call before the read
            left_ms = max(deadline - time.monotonic(), 0.0) * 1e3
            events = dict(self._poller.poll(math.ceil(left_ms)))
            if self._conn_fd in events:
                try:
                    data = self._conn.recv_bytes()
                except (EOFError, OSError) as exc:
                    raise self._death(f"its pipe closed ({str(exc) or 'end of file'})") from exc
            elif events:
                raise self._death("it exited")
            elif time.monotonic() >= deadline:
                raise CameraWorkerError(
                    f"{self.name} worker (pid {self.pid}) gave no {kind} reply within "
                    f"{timeout_s:g} s"
                )
            else:
                continue
            reply = _unpack_frame(data) if data[:1] == _FRAME else pickle.loads(data[1:])
            if reply[0] == "error":
                self.close()
                raise CameraWorkerError(f"{self.name} worker failed {reply[1]}")
            if reply[0] == kind:
                return reply
            if reply[0] == "frame" and reply[1] == self._pending:
                self._ready = reply
                continue
            raise CameraWorkerError(f"{self.name} worker: unexpected reply {reply[0]!r}")

    def _death(self, what: str) -> CameraWorkerError:
        self._process.join(1.0)
        code = self._process.exitcode
        self.close()
        return CameraWorkerError(
            f"{self.name} worker (pid {self.pid}) died: {what}, exit code {code}"
        )


def _stop(process: Any, conn: Connection) -> None:
    """Ask the worker to stop, then kill it if it does not; close our end of the pipe."""
    try:
        if process.is_alive():
            with contextlib.suppress(OSError):  # a worker that died has closed its end
                conn.send_bytes(_pack(("stop",)))
            process.join(_STOP_TIMEOUT_S)
            if process.is_alive():
                process.kill()
                process.join(_STOP_TIMEOUT_S)
    finally:
        conn.close()


# ------------------------------------------------------------------ wiring into a node


class WorldWithCamera:
    """A node's world whose ``close()`` also stops its camera worker.

    :class:`common.node.teleop_node.TeleopNode` closes only its world, so
    ``build_node`` hands it
    this
    wrapper. The world's methods are bound once (no per-call forwarding cost); anything else
    is looked up on the world.
    """

    def __init__(self, world: QuadrotorWorld, camera: WorkerFeatureSource) -> None:
        self.wrapped = world
        self.camera = camera
        self.relative_pose: Callable[[], Array] = world.relative_pose
        self.relative_motion: Callable[[], RigidMotion] = world.relative_motion
        self.body_velocity: Callable[[], Floats] = world.body_velocity
        self.apply_body_wrench: Callable[[Floats, Floats], None] = world.apply_body_wrench
        self.step: Callable[..., None] = world.step

    @property
    def time_s(self) -> float:
        return self.wrapped.time_s

    def close(self) -> None:
        """Stop the camera worker, then close the world (idempotent)."""
        try:
            self.camera.close()
        finally:
            self.wrapped.close()

    def __getattr__(self, name: str) -> Any:
        if name == "wrapped":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.wrapped, name)


# ------------------------------------------------------------------ benchmark


def bench_worker(
    frames: int = 150, rate_hz: float = 30.0, g_co: Array | None = None
) -> dict[str, float]:
    """Round trip of one request paced at ``rate_hz`` (submit, then wait for its frame).

    ``round_trip_*_ms`` is submit-to-frame as the node's process sees it; ``compute_*_ms``
    the worker's render + detect; ``overhead_median_ms`` their difference of medians (pipe,
    pickling and the worker's wake-up); ``startup_s`` the time to start a worker.
    """
    if frames < 1:
        raise ValueError(f"frames={frames}: must be >= 1")
    if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= 1000.0):
        raise ValueError(f"rate_hz={rate_hz}: must be in (0, 1000]")
    pose = g_co if g_co is not None else make_pose(rotz(0.3), np.array([0.1, -0.1, 2.0]))
    started = time.perf_counter()
    source = WorkerFeatureSource(
        MarkerLayout(), RenderedCameraSpec(), np.random.default_rng(0), pose
    )
    with source:
        source.collect()
        startup = time.perf_counter() - started
        period = 1.0 / rate_hz
        round_trip: list[float] = []
        compute: list[float] = []
        points: list[int] = []
        next_t = time.perf_counter()
        for k in range(frames):
            next_t += period
            t0 = time.perf_counter()
            source.submit(pose, k * period)
            frame = source.collect()
            round_trip.append((time.perf_counter() - t0) * 1e3)
            compute.append(source.last_render_ms + source.last_detect_ms)
            points.append(frame.count)
            time.sleep(max(0.0, next_t - time.perf_counter()))  # pacing, as a camera would
    rt, cp = np.asarray(round_trip), np.asarray(compute)
    return {
        "frames": float(frames),
        "rate_hz": rate_hz,
        "startup_s": startup,
        "round_trip_median_ms": float(np.median(rt)),
        "round_trip_p99_ms": float(np.percentile(rt, 99)),
        "compute_median_ms": float(np.median(cp)),
        "compute_p99_ms": float(np.percentile(cp, 99)),
        "overhead_median_ms": float(np.median(rt) - np.median(cp)),
        "points_median": float(np.median(points)),
    }
