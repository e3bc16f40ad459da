"""Tests of the rendered eye-in-hand camera: matrices, calibration, detection, observer in the loop.

Worlds are QuadrotorWorld instances (target at the origin, camera = body frame, OpenCV axes);
the observer loop mimics a node: predict at 500 Hz with the world's body velocity, a frame
at 30 Hz. Errors are ``VisualMotionObserver.error_to`` figures (m, rad). Rendering is the
cost of these tests, so scenes are few and mostly at the default 160x120.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pybullet
import pytest

from zenoh_teleop.common.math.geometry import make_pose, pose_from_rotvec, rotz
from zenoh_teleop.common.record.camera_pictures import draw_overlay, save_snapshots
from zenoh_teleop.common.sim.quadrotor import QuadrotorSpec, QuadrotorWorld
from zenoh_teleop.common.sim.rendered_camera import (
    RenderedCameraSpec,
    RenderedCameraSpecError,
    RenderedFeatureSource,
    bench_camera,
    distort_pixels,
    initial_pose_from_frame,
    intrinsics_from_projection,
    projection_matrix,
    view_matrix,
)
from zenoh_teleop.common.vision.camera import PinholeCamera
from zenoh_teleop.common.vision.markers import MarkerLayout, corner_points
from zenoh_teleop.common.vision.observer import VisualMotionObserver

LAYOUT = MarkerLayout()
VGA_QUARTER = RenderedCameraSpec(width=320, height=240)
CONTROL_DT = 1.0 / 500.0
FRAME_DT = 1.0 / 30.0
SUBSTEPS = 2  # 1 kHz physics, 500 Hz control


def g_co(p: tuple[float, float, float], yaw: float = 0.0) -> np.ndarray:
    return make_pose(rotz(yaw), np.array(p, dtype=float))


def world_at(p: tuple[float, float, float], yaw: float = 0.0) -> QuadrotorWorld:
    return QuadrotorWorld(QuadrotorSpec(), corner_points(LAYOUT), g_co(p, yaw))


def source(
    world: QuadrotorWorld, spec: RenderedCameraSpec | None = None, seed: int = 0
) -> RenderedFeatureSource:
    return RenderedFeatureSource(
        world, LAYOUT, spec or RenderedCameraSpec(), np.random.default_rng(seed)
    )


# ------------------------------------------------------------------ spec


def test_default_spec() -> None:
    spec = RenderedCameraSpec()
    assert (spec.width, spec.height, spec.vertical_fov_deg) == (160, 120, 70.0)
    assert spec.renderer == "tiny" and spec.corner_refinement == "edge"
    assert spec.distortion == (0.0,) * 5


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"width": 8}, "width"),
        ({"height": 240.0}, "height"),
        ({"width": True}, "width"),
        ({"vertical_fov_deg": 180.0}, "vertical_fov_deg"),
        ({"near_m": 0.0}, "near_m"),
        ({"near_m": 1.0, "far_m": 0.5}, "far_m"),
        ({"noise_px": -0.1}, "noise_px"),
        ({"image_noise_std": float("nan")}, "image_noise_std"),
        ({"distortion": (0.1, 0.0)}, "distortion"),
        ({"distortion": (0.1, 0.0, 0.0, 0.0, float("inf"))}, r"distortion\[4\]"),
        ({"calibration_error_focal": 0.6}, "calibration_error_focal"),
        ({"calibration_error_principal_px": (1.0,)}, "calibration_error_principal_px"),
        ({"renderer": "egl"}, "renderer='egl'.*tiny"),
        ({"corner_refinement": "apriltag"}, "corner_refinement"),
        ({"texture_module_px": 0}, "texture_module_px"),
        ({"floor_visible": 1}, "floor_visible"),
    ],
)
def test_invalid_specs_are_rejected_naming_the_field(kwargs: dict, match: str) -> None:
    with pytest.raises(RenderedCameraSpecError, match=match):
        RenderedCameraSpec(**kwargs)
    assert issubclass(RenderedCameraSpecError, ValueError)


def test_spec_stores_lists_as_tuples() -> None:
    from_toml: dict = {"distortion": [0.1, 0, 0, 0, 0], "calibration_error_principal_px": [1, 2]}
    spec = RenderedCameraSpec(**from_toml)
    assert spec.distortion == (0.1, 0.0, 0.0, 0.0, 0.0)
    assert spec.calibration_error_principal_px == (1.0, 2.0)


# ------------------------------------------------------------------ matrices


def test_projection_matrix_matches_pybullet() -> None:
    spec = RenderedCameraSpec(width=320, height=200, vertical_fov_deg=60.0, near_m=0.1, far_m=9.0)
    ours = projection_matrix(spec)
    theirs = pybullet.computeProjectionMatrixFOV(60.0, 320 / 200, 0.1, 9.0)
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-7)


def test_intrinsics_match_the_field_of_view_with_the_tinyrenderer_offset() -> None:
    spec = RenderedCameraSpec(width=320, height=240)
    cam = intrinsics_from_projection(projection_matrix(spec), 320, 240)
    ideal = PinholeCamera.from_fov(320, 240, 70.0)
    assert cam.fx == pytest.approx(ideal.fx) and cam.fy == pytest.approx(ideal.fy)
    assert (cam.cx, cam.cy) == pytest.approx((160.0, 119.0))
    centred = intrinsics_from_projection(projection_matrix(spec), 320, 240, (0.0, 0.0))
    assert (centred.cx, centred.cy) == pytest.approx((160.0, 120.0))


def test_view_matrix_turns_opencv_axes_into_opengl_clip_space() -> None:
    # a camera somewhere, turned somehow; points along its +z (forward) land at the image
    # centre, +x_c to the right (+x_ndc) and +y_c downwards (-y_ndc)
    g_wc = make_pose(rotz(0.7) @ np.diag([1.0, -1.0, -1.0]), np.array([0.3, -0.2, 2.0]))
    V = np.array(view_matrix(g_wc)).reshape(4, 4).T
    P = np.array(projection_matrix(RenderedCameraSpec())).reshape(4, 4).T

    def ndc(p_c: list[float]) -> np.ndarray:
        p_w = g_wc @ np.array([*p_c, 1.0])
        clip = P @ V @ p_w
        assert clip[3] > 0.0  # in front of the camera
        return clip[:3] / clip[3]

    np.testing.assert_allclose(ndc([0.0, 0.0, 1.5])[:2], [0.0, 0.0], atol=1e-12)
    assert ndc([0.2, 0.0, 1.5])[0] > 0.0
    assert ndc([0.0, 0.2, 1.5])[1] < 0.0


def test_distort_pixels_follows_opencvs_lens_model() -> None:
    cam = PinholeCamera(fx=200.0, fy=210.0, cx=80.0, cy=59.0, width=160, height=120)
    px = np.random.default_rng(0).uniform([0, 0], [160, 120], size=(20, 2))
    np.testing.assert_allclose(distort_pixels(px, cam, (0.0,) * 5), px, atol=1e-12)
    coeffs = (0.08, -0.02, 0.001, -0.002, 0.01)
    normalised = np.column_stack(
        [(px[:, 0] - cam.cx) / cam.fx, (px[:, 1] - cam.cy) / cam.fy, np.ones(20)]
    )
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])
    expected, _ = cv2.projectPoints(normalised, np.zeros(3), np.zeros(3), K, np.array(coeffs))
    np.testing.assert_allclose(distort_pixels(px, cam, coeffs), expected.reshape(-1, 2), atol=1e-9)


# ------------------------------------------------------------------ rendering and detection


POSES = [
    ((0.0, 0.0, 1.0), 0.0),
    ((0.1, -0.15, 1.4), math.pi / 2),
    ((-0.2, 0.1, 1.8), math.pi),
    ((0.15, 0.2, 2.2), -2.2),
    ((0.0, -0.1, 2.5), 0.6),
]


def test_calibration_detected_corners_reproject_within_a_fraction_of_a_pixel() -> None:
    # 320x240, 1-2.5 m, yaws covering all four quarter turns: the derived intrinsics and the
    # corner order are right if the corners land where the pinhole model puts them
    errors = []
    for p, yaw in POSES:
        with world_at(p, yaw) as world:
            src = source(world, VGA_QUARTER)
            frame = src.capture(world.relative_pose(), 0.0)
            assert frame.count == 16, (p, yaw, frame.ids)
            predicted = src.camera.project(world.relative_pose(), src.points_o)[frame.ids]
            err = np.linalg.norm(frame.pixels - predicted, axis=1)
            assert err.max() < 1.5, (p, yaw, err)  # a swapped corner would be tens of px off
            errors.append(err)
    median = float(np.median(np.concatenate(errors)))
    assert median < 0.6, median  # the acceptance figure; the edge fit measures about 0.05 px
    assert median < 0.25, median  # so a regression of the corner fit shows here first


def test_default_resolution_sees_the_target_from_one_and_a_half_to_three_metres() -> None:
    for p, yaw in (((0.0, 0.0, 1.5), 0.3), ((0.7, 0.0, 1.7), 0.0), ((0.1, 0.1, 3.0), 1.0)):
        with world_at(p, yaw) as world:
            src = source(world)
            frame = src.capture(world.relative_pose(), 0.0)
            assert frame.count >= 8, (p, frame.ids)
            predicted = src.camera.project(world.relative_pose(), src.points_o)[frame.ids]
            assert np.median(np.linalg.norm(frame.pixels - predicted, axis=1)) < 0.6


def test_camera_carries_the_configured_calibration_error() -> None:
    spec = RenderedCameraSpec(calibration_error_focal=0.03, calibration_error_principal_px=(2, -1))
    with world_at((0.0, 0.0, 2.0)) as world:
        src = source(world, spec)
        true = src.true_camera
        assert src.camera.fx == pytest.approx(1.03 * true.fx)
        assert src.camera.fy == pytest.approx(1.03 * true.fy)
        assert (src.camera.cx, src.camera.cy) == pytest.approx((true.cx + 2, true.cy - 1))
        assert (true.width, true.height) == (160, 120)
        np.testing.assert_array_equal(src.points_o, corner_points(LAYOUT))


def test_noise_distortion_and_image_noise_act_on_the_frame() -> None:
    with world_at((0.1, 0.0, 1.6), 0.4) as world:
        g = world.relative_pose()
        clean = source(world).capture(g, 0.0)
        assert clean.count == 16
        noisy_src = source(world, RenderedCameraSpec(noise_px=0.5), seed=3)
        diffs = []
        for _ in range(4):
            f = noisy_src.capture(g, 0.0)
            np.testing.assert_array_equal(f.ids, clean.ids)
            diffs.append(f.pixels - clean.pixels)
        std = float(np.std(np.concatenate(diffs)))
        assert 0.35 < std < 0.65, std

        coeffs = (0.05, 0.01, 0.0, 0.0, 0.0)
        lens = source(world, RenderedCameraSpec(distortion=coeffs))
        bent = lens.capture(g, 0.0)
        np.testing.assert_array_equal(bent.ids, clean.ids)
        expected = distort_pixels(clean.pixels, lens.true_camera, coeffs)
        np.testing.assert_allclose(bent.pixels, expected, atol=1e-9)

        grainy = source(world, RenderedCameraSpec(image_noise_std=8.0), seed=5)
        frame = grainy.capture(g, 0.0)
        assert frame.count >= 12
        assert grainy.last_image is not None and grainy.last_image.shape == (120, 160)
        plain = source(world)
        plain.capture(g, 0.0)
        assert plain.last_image is not None
        assert np.std(grainy.last_image.astype(float) - plain.last_image) > 4.0


def test_target_out_of_view_gives_an_empty_frame() -> None:
    with world_at((3.0, 0.0, 1.5)) as world:
        src = source(world)
        frame = src.capture(world.relative_pose(), 0.25)
        assert frame.count == 0 and frame.pixels.shape == (0, 2) and frame.t_s == 0.25
        assert src.frames == 1 and src.frames_without_features == 1
        assert src.last_frame is frame


def test_an_occluder_hides_the_markers_behind_it() -> None:
    with world_at((0.0, 0.0, 1.5)) as world:
        client = world.client
        # a box 0.5 m below the camera over the markers at object y < 0 (world y > 0)
        box = client.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=[0.8, 0.25, 0.01], rgbaColor=[0.2, 0.3, 0.8, 1.0]
        )
        client.createMultiBody(baseMass=0.0, baseVisualShapeIndex=box, basePosition=[0, 0.3, 1.0])
        frame = source(world).capture(world.relative_pose(), 0.0)
        np.testing.assert_array_equal(frame.ids, np.arange(8, 16))  # markers 2, 3 (y_o > 0)


def test_capture_renders_at_the_pose_it_is_given() -> None:
    # the camera worker's scene has no robot to move: capture(g) must render g itself. The
    # world's robot sits 0.6 m above the requested camera, behind its lens, out of view.
    g = g_co((0.1, -0.05, 1.9), 0.4)
    with world_at((0.0, 0.0, 2.5)) as elsewhere, world_at((0.1, -0.05, 1.9), 0.4) as there:
        moved = source(elsewhere).capture(g, 0.0)
        here = source(there).capture(g, 0.0)
    assert moved.count == 16
    np.testing.assert_array_equal(moved.ids, here.ids)
    np.testing.assert_array_equal(moved.pixels, here.pixels)


def test_worlds_in_one_process_keep_their_own_markers() -> None:
    other_layout = MarkerLayout(ids=(10, 11, 12, 13))
    with world_at((0.0, 0.0, 2.0)) as first, world_at((0.0, 0.0, 2.0)) as second:
        a = source(first)
        b = RenderedFeatureSource(
            second, other_layout, RenderedCameraSpec(), np.random.default_rng(1)
        )
        assert a.capture(first.relative_pose(), 0.0).count == 16
        assert b.capture(second.relative_pose(), 0.0).count == 16
        # each detector knows only its own ids: the other world's markers are not in view
        assert a.detector.detect(b.render())[0].size == 0


def test_initial_pose_from_a_rendered_frame() -> None:
    with world_at((0.2, -0.1, 1.7), 2.0) as world:
        src = source(world, VGA_QUARTER)
        g = world.relative_pose()
        est = initial_pose_from_frame(src.capture(g, 0.0), src.camera, src.points_o)
        assert est is not None
        assert np.linalg.norm(est[:3, 3] - g[:3, 3]) < 0.02
        assert est[2, 3] > 0.0


# ------------------------------------------------------------------ observer in the loop


def run_observer(
    world: QuadrotorWorld,
    src: RenderedFeatureSource,
    observer: VisualMotionObserver,
    duration_s: float,
    force: Callable[[float], tuple[float, float, float]] | None = None,
    velocity_bias: Callable[[float, int], np.ndarray] | None = None,
) -> list[tuple[float, float, float, int]]:
    """Node-like loop; returns (t, position error m, angle error rad, points) per frame."""
    log = []
    t = 0.0
    next_frame = 0.0
    count = 0
    for _ in range(round(duration_s / CONTROL_DT)):
        if t + 1e-9 >= next_frame:
            frame = src.capture(world.relative_pose(), t)
            observer.correct(frame)
            count = frame.count
            e_p, e_r = observer.error_to(world.relative_pose())
            log.append((t, e_p, e_r, count))
            next_frame += FRAME_DT
        if force is not None:
            world.apply_body_wrench(np.array(force(t)), np.zeros(3))
        V0 = np.array(world.body_velocity())
        world.step(SUBSTEPS)
        V = 0.5 * (V0 + np.array(world.body_velocity()))
        if velocity_bias is not None:
            V = V + velocity_bias(t, count)
        observer.predict(V, CONTROL_DT)
        t += CONTROL_DT
    return log


def observer_for(src: RenderedFeatureSource, g_true: np.ndarray) -> VisualMotionObserver:
    """An observer (K_e = 10/s) started 5 cm and 3 deg off the true pose."""
    offset = pose_from_rotvec(
        np.array([1.0, -1.0, 1.0]) * 0.05 / math.sqrt(3.0), np.radians([1.8, -1.5, 1.8])
    )
    obs = VisualMotionObserver(src.camera, src.points_o, np.full(6, 10.0), g_true @ offset)
    e_p, e_r = obs.error_to(g_true)
    assert e_p == pytest.approx(0.05) and math.degrees(e_r) == pytest.approx(3.0, abs=0.1)
    return obs


@pytest.mark.parametrize(
    ("p", "yaw", "spec"),
    [
        ((0.05, -0.1, 1.2), 0.4, VGA_QUARTER),
        ((-0.2, 0.15, 1.9), -2.0, VGA_QUARTER),
        # yaw 0: marker sides along the pixel grid, the case contour corners get wrong
        ((0.0, 0.0, 1.5), 0.0, RenderedCameraSpec()),
    ],
)
def test_observer_converges_on_rendered_features_of_a_static_world(
    p: tuple[float, float, float], yaw: float, spec: RenderedCameraSpec
) -> None:
    with world_at(p, yaw) as world:
        src = source(world, spec)
        obs = observer_for(src, world.relative_pose())
        log = run_observer(world, src, obs, 1.0)
        _, e_p, e_r, count = log[-1]
        assert count == 16
        assert e_p < 0.005, e_p
        assert math.degrees(e_r) < 1.0, math.degrees(e_r)
        np.testing.assert_allclose(world.relative_pose(), g_co(p, yaw), atol=1e-12)  # static


def test_observer_keeps_tracking_a_moving_robot() -> None:
    with world_at((0.0, 0.1, 1.6), 0.3) as world:
        src = source(world)
        obs = observer_for(src, world.relative_pose())
        run_observer(world, src, obs, 0.5)
        start = world.relative_pose()

        def push(t: float) -> tuple[float, float, float]:
            return (0.8, -0.6, 0.5) if t < 0.6 else (-0.8, 0.6, -0.5)

        log = run_observer(world, src, obs, 1.2, force=push)
        moved = np.linalg.norm(world.relative_pose()[:3, 3] - start[:3, 3])
        assert moved > 0.2, moved  # the robot went somewhere (about 0.36 m)
        assert min(count for *_, count in log) >= 8  # at most a row of markers leaves the image
        assert max(e_p for _, e_p, _, _ in log) < 0.005
        assert max(math.degrees(e_r) for _, _, e_r, _ in log) < 1.0


def test_observer_predicts_through_a_loss_of_view_and_reconverges() -> None:
    # bang-bang pushes along body x take the target out of the image and back; while it is
    # out of view the odometry drifts (+4 cm/s), so the estimate must be pulled back after
    with world_at((0.0, 0.0, 1.5)) as world:
        src = source(world)
        obs = observer_for(src, world.relative_pose())
        run_observer(world, src, obs, 0.5)
        leg = 0.65  # s; 6 N on 1 kg covers 6 leg² ≈ 2.5 m out, then the same back

        def push(t: float) -> tuple[float, float, float]:
            phase = int(t // leg)
            return ((6.0, 0.0, 0.0), (-6.0, 0.0, 0.0), (-6.0, 0.0, 0.0), (6.0, 0.0, 0.0),
                    (0.0, 0.0, 0.0))[min(phase, 4)]  # fmt: skip

        def drift(_t: float, count: int) -> np.ndarray:
            return np.array([0.04, 0.0, 0.0, 0.0, 0.0, 0.0]) if count < 4 else np.zeros(6)

        log = run_observer(world, src, obs, 4 * leg + 0.6, force=push, velocity_bias=drift)
        blind = [entry for entry in log if entry[3] == 0]
        assert len(blind) >= 5  # frames with nothing in view: no crash, no correction
        assert src.frames_without_features >= len(blind)
        assert max(e_p for _, e_p, _, _ in blind) > 0.02  # the estimate drifted while blind
        np.testing.assert_allclose(world.relative_pose()[:3, 3], [0.0, 0.0, 1.5], atol=0.02)
        _, e_p, e_r, count = log[-1]
        assert count == 16
        assert e_p < 0.005, e_p
        assert math.degrees(e_r) < 1.0


# ------------------------------------------------------------------ pictures and benchmark


def test_overlay_draws_green_detections_and_red_predictions() -> None:
    gray = np.full((40, 60), 128, dtype=np.uint8)
    out = draw_overlay(gray, np.array([[10.0, 10.0]]), np.array([[45.0, 25.0], [np.nan, 1.0]]))
    assert out.shape == (80, 120, 3) and out.dtype == np.uint8
    green = (out[..., 1] > 180) & (out[..., 0] < 100)
    red = (out[..., 0] > 180) & (out[..., 1] < 100)
    gy, gx = np.nonzero(green)
    ry, rx = np.nonzero(red)
    assert gx.size and ry.size
    assert abs(gx.mean() / 2 - 10) < 1.5 and abs(gy.mean() / 2 - 10) < 1.5
    assert abs(rx.mean() / 2 - 45) < 1.5 and abs(ry.mean() / 2 - 25) < 1.5
    assert draw_overlay(gray, np.zeros((0, 2)), np.zeros((0, 2)), scale=1).shape == (40, 60, 3)
    np.testing.assert_array_equal(gray, 128)  # the input is left alone


def test_snapshots_are_written_as_one_png(tmp_path: Path) -> None:
    frames = [np.full((30, 40), v, dtype=np.uint8) for v in (0, 80, 160, 240)]
    path = save_snapshots(frames, tmp_path / "plots" / "camera_master.png")
    image = cv2.imread(str(path))
    assert image.shape == (2 * 30 + 4, 2 * 40 + 4, 3)
    assert image[0, 0, 0] == 0 and image[-1, -1, 0] == 240
    row = save_snapshots(frames[:2], tmp_path / "row.png")
    assert cv2.imread(str(row)).shape == (30, 2 * 40 + 4, 3)
    with pytest.raises(ValueError, match="1 to 4"):
        save_snapshots(frames * 2, tmp_path / "x.png")
    with pytest.raises(ValueError, match="one shape"):
        save_snapshots([frames[0], np.zeros((10, 10), np.uint8)], tmp_path / "y.png")


def test_bench_camera_reports_render_and_detect_times() -> None:
    result = bench_camera(frames_per_pose=1, resolutions=((64, 48),))
    assert set(result) == {"64x48"}
    figures = result["64x48"]
    for key in ("render_median_ms", "render_p99_ms", "detect_median_ms", "detect_p99_ms"):
        assert 0.0 < figures[key] < 1000.0
    assert figures["render_p99_ms"] >= figures["render_median_ms"]
    assert figures["frames"] == 5.0
