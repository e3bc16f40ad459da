"""Tests of ArUco detection on synthetic images with exactly known corners, and of the PnP guard.

Pixels are OpenCV's: the centre of pixel (row r, column c) is (u, v) = (c, r). A black square
covering columns a .. a+n-1 therefore has its edges at u = a - 0.5 and u = a + n - 0.5.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from zenoh_teleop.common.math.geometry import inverse, make_pose, rotx, rotz, so3_log
from zenoh_teleop.common.vision.camera import FeatureFrame, PinholeCamera
from zenoh_teleop.common.vision.detect import (
    DetectorConfigError,
    MarkerDetector,
    initial_pose_from_frame,
    marker_texture,
    offset_quads,
    refine_edges,
)
from zenoh_teleop.common.vision.markers import MarkerLayout, corner_points

LAYOUT = MarkerLayout(ids=(3, 8), centers_m=((-0.2, 0.0), (0.2, 0.0)), size_m=0.25)
MODULE_PX = 10
CAMERA = PinholeCamera(fx=300.0, fy=300.0, cx=160.0, cy=120.0, width=320, height=240)


def canvas(width: int = 320, height: int = 240) -> np.ndarray:
    return np.full((height, width), 255, dtype=np.uint8)


def paste(image: np.ndarray, texture: np.ndarray, x0: int, y0: int, quarter_turns: int = 0) -> None:
    """Paste a texture at integer offset (x0, y0), turned counter-clockwise on screen."""
    tex = np.rot90(texture, quarter_turns)
    image[y0 : y0 + tex.shape[0], x0 : x0 + tex.shape[1]] = tex


def square_corners(a: float, b: float, n: float) -> np.ndarray:
    """True corners (TL, TR, BR, BL on screen) of a black square of n px at column a, row b."""
    return np.array([[a, b], [a + n, b], [a + n, b + n], [a, b + n]]) - 0.5


def test_marker_texture_has_a_white_quiet_zone_and_decodes_to_its_id() -> None:
    tex = marker_texture(LAYOUT, 1, MODULE_PX)
    side = (LAYOUT.bits + 2 + 2 * LAYOUT.border_modules) * MODULE_PX
    assert tex.shape == (side, side) and tex.dtype == np.uint8
    b = LAYOUT.border_modules * MODULE_PX
    for edge in (tex[:b], tex[-b:], tex[:, :b], tex[:, -b:]):
        assert np.all(edge == 255)
    assert np.all(tex[b : b + MODULE_PX, b:-b] == 0)  # the marker's own black border
    image = canvas()
    paste(image, tex, 100, 60)
    ids, _ = MarkerDetector(LAYOUT).detect(image)
    np.testing.assert_array_equal(ids, [4, 5, 6, 7])  # marker id 8 is layout position 1


def test_marker_texture_rejects_bad_arguments() -> None:
    with pytest.raises(DetectorConfigError, match="module_px"):
        marker_texture(LAYOUT, 0, 0)
    with pytest.raises(ValueError, match="marker_position"):
        marker_texture(LAYOUT, 2)
    with pytest.raises(DetectorConfigError, match="blur_modules"):
        marker_texture(LAYOUT, 0, 8, 0.6)


def test_blurred_texture_keeps_its_size_and_levels() -> None:
    sharp = marker_texture(LAYOUT, 0, 16)
    soft = marker_texture(LAYOUT, 0, 16, blur_modules=0.15)
    assert soft.shape == sharp.shape and soft.dtype == np.uint8
    assert soft.min() < 5 and soft.max() > 250  # plateaus survive a blur of 0.15 module
    assert np.count_nonzero((soft > 20) & (soft < 235)) > np.count_nonzero(
        (sharp > 20) & (sharp < 235)
    )


def test_upright_marker_corners_are_found_at_the_true_edges() -> None:
    image = canvas()
    paste(image, marker_texture(LAYOUT, 0, MODULE_PX), 40, 50)
    detector = MarkerDetector(LAYOUT)
    ids, px = detector.detect(image)
    np.testing.assert_array_equal(ids, [0, 1, 2, 3])
    assert ids.dtype == np.int64 and px.shape == (4, 2)
    a = 40 + MODULE_PX  # first black column (after the quiet zone)
    expected = square_corners(a, 50 + MODULE_PX, 6 * MODULE_PX)
    np.testing.assert_allclose(px, expected, atol=0.05)
    assert detector.last_detect_ms > 0.0


def test_without_the_edge_offset_contour_corners_sit_half_a_pixel_inside() -> None:
    # the bias the default edge offset removes: each side found 0.5 px inside the square
    image = canvas()
    paste(image, marker_texture(LAYOUT, 0, MODULE_PX), 40, 50)
    _, px = MarkerDetector(LAYOUT, "contour", edge_offset_px=0.0).detect(image)
    inward = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
    inset = square_corners(40 + MODULE_PX, 50 + MODULE_PX, 6 * MODULE_PX) + inward
    np.testing.assert_allclose(px, inset, atol=0.05)


@pytest.mark.parametrize("turns", [1, 2, 3])
def test_corner_labels_follow_a_turned_marker(turns: int) -> None:
    image = canvas()
    paste(image, marker_texture(LAYOUT, 1, MODULE_PX), 150, 70, quarter_turns=turns)
    ids, px = MarkerDetector(LAYOUT).detect(image)
    np.testing.assert_array_equal(ids, [4, 5, 6, 7])
    screen = square_corners(150 + MODULE_PX, 70 + MODULE_PX, 6 * MODULE_PX)  # TL TR BR BL
    # np.rot90 turns counter-clockwise: the drawing's top-left goes to screen bottom-left (k=1)
    where_corner0 = {1: 3, 2: 2, 3: 1}[turns]
    expected = np.roll(screen, -where_corner0, axis=0)
    np.testing.assert_allclose(px, expected, atol=0.05)


def test_two_markers_give_ids_sorted_by_point_index() -> None:
    image = canvas()
    paste(image, marker_texture(LAYOUT, 1, MODULE_PX), 20, 20)
    paste(image, marker_texture(LAYOUT, 0, MODULE_PX), 200, 120)
    ids, px = MarkerDetector(LAYOUT).detect(image)
    np.testing.assert_array_equal(ids, np.arange(8))
    assert np.all(px[:4, 0] > 190)  # marker position 0 is the one pasted on the right


def test_markers_outside_the_layout_are_ignored() -> None:
    other = MarkerLayout(ids=(7,), centers_m=((0.0, 0.0),), size_m=0.25)
    image = canvas()
    paste(image, marker_texture(other, 0, MODULE_PX), 20, 20)
    paste(image, marker_texture(LAYOUT, 0, MODULE_PX), 200, 120)
    ids, _ = MarkerDetector(LAYOUT).detect(image)
    np.testing.assert_array_equal(ids, [0, 1, 2, 3])


def test_a_marker_seen_twice_is_dropped() -> None:
    image = canvas()
    tex = marker_texture(LAYOUT, 0, MODULE_PX)
    paste(image, tex, 20, 20)
    paste(image, tex, 200, 120)
    paste(image, marker_texture(LAYOUT, 1, MODULE_PX), 200, 10)
    ids, _ = MarkerDetector(LAYOUT).detect(image)
    np.testing.assert_array_equal(ids, [4, 5, 6, 7])


def test_an_empty_image_gives_empty_arrays_of_the_right_shapes() -> None:
    ids, px = MarkerDetector(LAYOUT).detect(canvas())
    assert ids.shape == (0,) and ids.dtype == np.int64
    assert px.shape == (0, 2)


def test_colour_images_are_accepted_and_bad_images_rejected() -> None:
    image = canvas()
    paste(image, marker_texture(LAYOUT, 0, MODULE_PX), 40, 50)
    detector = MarkerDetector(LAYOUT)
    ids, _ = detector.detect(np.dstack([image] * 3))
    np.testing.assert_array_equal(ids, [0, 1, 2, 3])
    with pytest.raises(ValueError, match="uint8"):
        detector.detect(image.astype(np.float32))
    with pytest.raises(ValueError, match="shape"):
        detector.detect(np.zeros((4, 4, 2), dtype=np.uint8))


def test_detector_rejects_bad_settings() -> None:
    with pytest.raises(DetectorConfigError, match="corner_refinement"):
        MarkerDetector(LAYOUT, "apriltag")
    with pytest.raises(DetectorConfigError, match="edge_offset_px"):
        MarkerDetector(LAYOUT, edge_offset_px=3.0)
    assert MarkerDetector(LAYOUT, "subpix").edge_offset_px == 0.0
    assert MarkerDetector(LAYOUT, "none").edge_offset_px == 0.5
    assert MarkerDetector(LAYOUT).edge_offset_px == 0.5  # "edge", the default


def test_perspective_view_corners_within_a_few_tenths_of_a_pixel() -> None:
    # a marker warped by a homography (bilinear resampling, like a real camera's blur)
    tex = marker_texture(LAYOUT, 0, 16)
    b = 16 * LAYOUT.border_modules
    n = 6 * 16
    src = np.float32([[0, 0], [1, 0], [1, 1], [0, 1]]) * tex.shape[0] - 0.5
    dst = np.float32([[90, 40], [230, 60], [215, 200], [70, 185]])
    H = cv2.getPerspectiveTransform(src, dst)
    image = cv2.warpPerspective(tex, H, (320, 240), flags=cv2.INTER_LINEAR, borderValue=(255,))
    ids, px = MarkerDetector(LAYOUT).detect(image)
    np.testing.assert_array_equal(ids, [0, 1, 2, 3])
    black = np.float32([[b, b], [b + n, b], [b + n, b + n], [b, b + n]]) - 0.5
    expected = cv2.perspectiveTransform(black[None], H)[0]
    np.testing.assert_allclose(px, expected, atol=0.2)


def shifted_marker(
    shift: tuple[float, float], blur_modules: float
) -> tuple[np.ndarray, np.ndarray]:
    """A blurred marker scaled to 8 px a module, moved by a sub-pixel shift; true corners."""
    tex = marker_texture(LAYOUT, 0, 32, blur_modules)
    scale = 8 / 32
    H = np.array([[scale, 0.0, 60.0 + shift[0]], [0.0, scale, 40.0 + shift[1]], [0, 0, 1.0]])
    # texel centres at integers on both sides: texel x maps to pixel scale (x + 0.5) - 0.5
    H[:2, 2] += 0.5 * scale - 0.5
    image = cv2.warpPerspective(tex, H, (200, 150), flags=cv2.INTER_AREA, borderValue=(255,))
    b, n = 32 * LAYOUT.border_modules, 6 * 32
    black = np.float32([[b, b], [b + n, b], [b + n, b + n], [b, b + n]]) - 0.5
    return image, cv2.perspectiveTransform(black[None], H)[0]


@pytest.mark.parametrize("shift", [(0.0, 0.0), (0.3, 0.6), (0.5, 0.25), (0.8, 0.1), (0.25, 0.75)])
def test_edge_fit_finds_sub_pixel_corners_that_contours_quantise(
    shift: tuple[float, float],
) -> None:
    # sides along the pixel grid: contour corners can only land on half-pixel positions
    image, truth = shifted_marker(shift, blur_modules=0.15)
    ids, px = MarkerDetector(LAYOUT, "edge").detect(image)
    np.testing.assert_array_equal(ids, [0, 1, 2, 3])
    np.testing.assert_allclose(px, truth, atol=0.1)
    _, contour = MarkerDetector(LAYOUT, "contour").detect(image)
    assert np.abs(contour - truth).max() > 0.25  # the quantisation the edge fit removes


def test_edge_fit_keeps_the_initial_corners_without_contrast() -> None:
    quads = np.array([[[10.0, 10.0], [50.0, 10.0], [50.0, 50.0], [10.0, 50.0]]])
    flat = np.full((80, 80), 128, dtype=np.uint8)
    np.testing.assert_array_equal(refine_edges(flat, quads, 4), quads)
    assert refine_edges(flat, np.zeros((0, 4, 2)), 4).shape == (0, 4, 2)


def test_offset_quads_moves_every_side_outwards_whatever_the_winding() -> None:
    square = np.array([[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]])
    grown = np.array([[[-0.5, -0.5], [10.5, -0.5], [10.5, 10.5], [-0.5, 10.5]]])
    np.testing.assert_allclose(offset_quads(square, 0.5), grown)
    np.testing.assert_allclose(offset_quads(square[:, ::-1], 0.5), grown[:, ::-1])
    np.testing.assert_allclose(offset_quads(square, 0.0), square)
    assert offset_quads(np.zeros((0, 4, 2)), 0.5).shape == (0, 4, 2)
    # a rhombus: each side moves 0.5 along its own normal
    rhombus = np.array([[[0.0, 0.0], [4.0, 1.0], [5.0, 5.0], [1.0, 4.0]]])
    out = offset_quads(rhombus, 0.5)[0]
    for k in range(4):
        a, b = rhombus[0, k], rhombus[0, (k + 1) % 4]
        d = (b - a) / np.linalg.norm(b - a)
        normal = np.array([d[1], -d[0]])
        assert (out[k] - a) @ normal == pytest.approx(0.5)
        assert (out[(k + 1) % 4] - b) @ normal == pytest.approx(0.5)


# ------------------------------------------------------------------ PnP initialiser

POINTS = corner_points(MarkerLayout())


def frame_of(g_co: np.ndarray, noise_px: float = 0.0, seed: int = 0) -> FeatureFrame:
    px = CAMERA.project(g_co, POINTS)
    px = px + np.random.default_rng(seed).normal(0.0, noise_px, px.shape)
    return FeatureFrame(ids=np.arange(len(POINTS)), pixels=px, t_s=0.0)


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_initial_pose_recovers_the_true_pose(yaw: float) -> None:
    g = make_pose(rotz(yaw) @ rotx(0.2), np.array([0.1, -0.2, 2.0]))
    est = initial_pose_from_frame(frame_of(g), CAMERA, POINTS)
    assert est is not None
    err = inverse(est) @ g
    assert np.linalg.norm(err[:3, 3]) < 1e-6
    assert np.linalg.norm(so3_log(err[:3, :3])) < 1e-6


def test_initial_pose_from_a_subset_of_points() -> None:
    g = make_pose(rotz(0.4), np.array([0.0, 0.1, 1.5]))
    full = frame_of(g, noise_px=0.2)
    subset = FeatureFrame(ids=full.ids[4:8], pixels=full.pixels[4:8], t_s=0.0)
    est = initial_pose_from_frame(subset, CAMERA, POINTS)
    assert est is not None
    assert np.linalg.norm(est[:3, 3] - g[:3, 3]) < 0.05
    assert est[2, 3] > 0.0


def test_initial_pose_needs_four_points_and_a_consistent_frame() -> None:
    g = make_pose(np.eye(3), np.array([0.0, 0.0, 2.0]))
    f = frame_of(g)
    three = FeatureFrame(ids=f.ids[:3], pixels=f.pixels[:3], t_s=0.0)
    assert initial_pose_from_frame(three, CAMERA, POINTS) is None
    # the pixels of the four markers handed to the wrong corners: no rigid pose fits
    scrambled = FeatureFrame(ids=f.ids, pixels=f.pixels[np.random.default_rng(1).permutation(16)],
                             t_s=0.0)  # fmt: skip
    assert initial_pose_from_frame(scrambled, CAMERA, POINTS) is None
    # noise above the accepted reprojection error
    assert initial_pose_from_frame(frame_of(g, noise_px=3.0), CAMERA, POINTS, 0.5) is None
