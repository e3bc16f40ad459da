"""Tests of the camera worker: same frames as in process, one frame late; errors; no orphans.

Every test starts real worker processes (spawn, ≈ 0.2 s each), so they are few. Poses are
``g_co`` (target in the camera frame, m / rad) at 1.6-2.4 m, where the default 160x120
camera sees all 16 corners.
"""

from __future__ import annotations

import math
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from zenoh_teleop.common.app.roles import build_role
from zenoh_teleop.common.config import load_scenario
from zenoh_teleop.common.math.geometry import make_pose, rotx, rotz
from zenoh_teleop.common.runtime.lockstep import run_lockstep
from zenoh_teleop.common.runtime.waiting import wait_until
from zenoh_teleop.common.sim.camera_worker import (
    CameraWorkerError,
    CameraWorkerSpecError,
    WorkerFeatureSource,
    WorldWithCamera,
)
from zenoh_teleop.common.sim.quadrotor import QuadrotorSpec, QuadrotorWorld
from zenoh_teleop.common.sim.rendered_camera import RenderedCameraSpec, RenderedFeatureSource
from zenoh_teleop.common.vision.markers import MarkerLayout, corner_points

LAYOUT = MarkerLayout()
NOISY = RenderedCameraSpec(noise_px=0.3, image_noise_std=3.0)  # both noise draws in play
POSES = [
    make_pose(rotz(0.3), np.array([0.1, -0.05, 2.0])),  # the initial pose
    make_pose(rotz(0.5), np.array([0.15, 0.0, 1.8])),
    make_pose(rotz(-0.4), np.array([-0.1, 0.1, 2.4])),
    make_pose(rotz(1.2), np.array([0.0, 0.05, 1.6])),
]
FRAME_DT = 1.0 / 30.0


def running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def in_process_frames(spec: RenderedCameraSpec, seed: int) -> list:
    """What RenderedFeatureSource sees at POSES, with one generator across them; each pose
    gets its own world so the robot is where the camera is (behind the lens)."""
    rng = np.random.default_rng(seed)
    out = []
    for k, g in enumerate(POSES):
        with QuadrotorWorld(QuadrotorSpec(), corner_points(LAYOUT), g) as world:
            src = RenderedFeatureSource(world, LAYOUT, spec, rng)
            out.append((src.capture(g, k * FRAME_DT), src.last_image))
    return out


@pytest.mark.parametrize("send_held", [True, False], ids=["sent-after-each", "sent-by-capture"])
def test_frames_equal_the_in_process_sources_one_frame_late(send_held: bool) -> None:
    expected = in_process_frames(NOISY, seed=7)
    with WorkerFeatureSource(LAYOUT, NOISY, np.random.default_rng(7), POSES[0]) as worker:
        got = []
        # capture k holds pose k+1 and returns the frame of the request before it: the
        # initial pose (rendered at start) first, then POSES[1], ...; a held request goes
        # out with send_held (a runtime's after_publish) or else with the next collect
        for k in range(1, len(POSES)):
            got.append(worker.capture(POSES[k], k * FRAME_DT))
            assert worker.request_held
            if send_held:
                worker.send_held()
                assert not worker.request_held
                worker.send_held()  # nothing held: nothing sent
            elif k == 1:
                with pytest.raises(CameraWorkerError, match="held"):
                    worker.submit(POSES[k], k * FRAME_DT)  # one request at a time
            if k == 2:
                image = worker.last_image
                assert image is not None
                np.testing.assert_array_equal(image, expected[1][1])
                assert worker.last_image is image  # fetched once per frame
        got.append(worker.collect())
        assert worker.frames == len(POSES) and worker.frames_without_features == 0
    for k, ((want, _), frame) in enumerate(zip(expected, got, strict=True)):
        assert frame.count == 16, k
        np.testing.assert_array_equal(frame.ids, want.ids)
        np.testing.assert_array_equal(frame.pixels, want.pixels)  # same image, same noise
        assert frame.t_s == want.t_s == pytest.approx(k * FRAME_DT)  # when the image was taken


def test_the_observer_is_given_the_in_process_intrinsics() -> None:
    spec = RenderedCameraSpec(calibration_error_focal=0.02, calibration_error_principal_px=(1, 0))
    with QuadrotorWorld(QuadrotorSpec(), corner_points(LAYOUT), POSES[0]) as world:
        local = RenderedFeatureSource(world, LAYOUT, spec, np.random.default_rng(0))
    with WorkerFeatureSource(LAYOUT, spec, np.random.default_rng(0), POSES[0]) as worker:
        assert worker.camera == local.camera and worker.true_camera == local.true_camera
        np.testing.assert_array_equal(worker.points_o, local.points_o)
        assert worker.last_image is None  # nothing returned yet
        timing = worker.timing_ms()
        assert math.isnan(timing["render_median_ms"])
        worker.capture(POSES[1], 0.0)
        timing = worker.timing_ms()
        assert timing["render_median_ms"] > 0.0 and timing["detect_median_ms"] > 0.0


def test_close_stops_the_worker_and_the_source_refuses_further_use() -> None:
    worker = WorkerFeatureSource(LAYOUT, RenderedCameraSpec(), np.random.default_rng(0), POSES[0])
    pid = worker.pid
    assert pid is not None and running(pid)
    worker.close()
    assert not running(pid)  # close() joined it: no zombie either
    worker.close()  # idempotent
    assert worker.closed and worker.last_image is None
    with pytest.raises(CameraWorkerError, match="after close"):
        worker.capture(POSES[1], 0.0)


def test_a_worker_that_dies_is_reported_as_a_clear_error() -> None:
    worker = WorkerFeatureSource(
        LAYOUT, RenderedCameraSpec(), np.random.default_rng(0), POSES[0], name="slave camera"
    )
    pid = worker.pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    assert wait_until(lambda: not running(pid), 10.0)
    # the frame already in the pipe may still come out; the one after it cannot
    with pytest.raises(CameraWorkerError, match=r"slave camera worker \(pid \d+\) died.*-9"):
        for k in range(3):
            worker.capture(POSES[1], k * FRAME_DT)
    assert worker.closed
    worker.close()


def test_an_exception_in_the_worker_is_raised_in_the_node_with_its_cause() -> None:
    tilted = make_pose(rotx(0.3), np.array([0.0, 0.0, 2.0]))  # the robot cannot roll
    cause = r"while building the scene: [\w.]*QuadrotorPoseError: .*rotation about z"
    with pytest.raises(CameraWorkerError, match=cause):
        WorkerFeatureSource(LAYOUT, RenderedCameraSpec(), np.random.default_rng(0), tilted)
    with WorkerFeatureSource(
        LAYOUT, RenderedCameraSpec(), np.random.default_rng(0), POSES[0]
    ) as worker:
        worker.collect()
        with pytest.raises(CameraWorkerError, match="4x4 pose"):
            worker.submit(np.eye(3), 0.0)  # refused before it reaches the worker
        # a fault inside the worker: a request it does not know (the pipe is private)
        worker._conn.send_bytes(b"P" + pickle.dumps(("bogus",)))
        worker.submit(POSES[1], 0.0)
        with pytest.raises(CameraWorkerError, match=r"failed while rendering: .*'bogus'"):
            worker.collect()
        assert worker.closed


def test_bad_parameters_are_rejected_before_a_process_starts() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(CameraWorkerSpecError, match="frame_timeout_s=0"):
        WorkerFeatureSource(LAYOUT, RenderedCameraSpec(), rng, POSES[0], frame_timeout_s=0)
    with pytest.raises(CameraWorkerSpecError, match="g_co_initial"):
        WorkerFeatureSource(LAYOUT, RenderedCameraSpec(), rng, np.eye(3))


_ORPHAN_PARENT = """
import sys, numpy as np
from zenoh_teleop.common.sim.camera_worker import WorkerFeatureSource
from zenoh_teleop.common.sim.rendered_camera import RenderedCameraSpec
from zenoh_teleop.common.vision.markers import MarkerLayout
from zenoh_teleop.common.math.geometry import make_pose, rotz
if __name__ == "__main__":
    g = make_pose(rotz(0.0), np.array([0.0, 0.0, 2.0]))
    worker = WorkerFeatureSource(MarkerLayout(), RenderedCameraSpec(), np.random.default_rng(0), g)
    print(worker.pid, flush=True)
    sys.stdin.read()  # until the test kills us
"""


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_the_worker_exits_when_its_parent_is_killed(tmp_path: Path) -> None:
    script = tmp_path / "parent.py"
    script.write_text(_ORPHAN_PARENT)
    parent = subprocess.Popen(
        [sys.executable, str(script)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert parent.stdout is not None
        worker_pid = int(parent.stdout.readline())
        assert running(worker_pid)
        parent.kill()  # SIGKILL: no atexit, no finalizer, nothing closes the worker
        parent.wait(10)
        assert wait_until(lambda: not running(worker_pid), 10.0), "orphaned camera worker"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(10)


def test_a_node_with_a_rendered_camera_runs_it_in_a_worker_that_close_stops() -> None:
    scenario = load_scenario(
        "paper-experiment", ["camera.mode=rendered", "camera.worker=true"], duration_s=0.2
    )
    node = build_role("master", scenario, "t", time.time)
    try:
        assert isinstance(node.features, WorkerFeatureSource)
        assert isinstance(node.world, WorldWithCamera)
        pid = node.features.pid
        assert pid is not None and running(pid)
        for k in range(40):  # 80 ms: 3 frames at 30 Hz
            node.tick()
            if k == 0:  # a frame tick: its render request waits for the message to be out
                assert node.features.request_held
            node.after_publish()
            assert not node.features.request_held
        assert node.counters.frames == 3 and node.counters.frames_without_features == 0
    finally:
        node.close()
    assert not running(pid) and node.features.closed


def test_simulated_time_runs_with_the_worker_are_deterministic(tmp_path: Path) -> None:
    # pixel and grey-level noise are drawn in the workers: same seed, same telemetry
    scenario = load_scenario(
        "paper-experiment",
        ["camera.mode=rendered", "camera.noise_px=0.3", "camera.image_noise_std=3.0"],
        duration_s=0.3,
    )
    runs = []
    for k in range(2):
        result = run_lockstep(scenario, tmp_path / str(k), build_role)
        assert all(n == 0 for n in result.frames_without_features.values())
        runs.append({r: p.read_bytes() for r, p in result.telemetry_paths.items()})
    assert runs[0] == runs[1]
