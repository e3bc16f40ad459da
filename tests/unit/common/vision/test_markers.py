"""Tests of the pure marker-layout geometry: validation, corner points and their order.

Object frame Σo: markers in its x-y plane, z_o away from the camera; corner order is
OpenCV's ArUco order (top-left, top-right, bottom-right, bottom-left of the marker drawing).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zenoh_teleop.common.math.geometry import make_pose, rotz
from zenoh_teleop.common.vision.camera import PinholeCamera
from zenoh_teleop.common.vision.markers import (
    MarkerLayout,
    MarkerLayoutError,
    corner_points,
    dictionary_bits,
    point_index,
    quad_corners,
)

CAMERA = PinholeCamera(fx=200.0, fy=200.0, cx=160.0, cy=120.0, width=320, height=240)


def test_default_layout_has_four_markers_and_sixteen_corners_in_the_plane() -> None:
    layout = MarkerLayout()
    pts = corner_points(layout)
    assert layout.dictionary == "DICT_4X4_50"
    assert layout.ids == (0, 1, 2, 3)
    assert pts.shape == (16, 3) == (layout.point_count, 3)
    np.testing.assert_array_equal(pts[:, 2], 0.0)
    assert len({tuple(p) for p in pts}) == 16


def test_corners_follow_aruco_order_top_left_clockwise() -> None:
    layout = MarkerLayout(ids=(7,), centers_m=((0.1, -0.2),), size_m=0.3)
    pts = corner_points(layout)
    h = 0.15
    expected = [[0.1 - h, -0.2 - h], [0.1 + h, -0.2 - h], [0.1 + h, -0.2 + h], [0.1 - h, -0.2 + h]]
    np.testing.assert_allclose(pts[:, :2], expected)


def test_with_identity_rotation_the_camera_sees_corner0_top_left_and_the_order_clockwise() -> None:
    # The ArUco convention as a camera sees it: with R_co = I the drawing is upright, so
    # corner 0 is the top-left one in the image and the four go clockwise (y down).
    layout = MarkerLayout()
    px = CAMERA.project(make_pose(np.eye(3), np.array([0.0, 0.0, 2.0])), corner_points(layout))
    for m in range(layout.marker_count):
        quad = px[4 * m : 4 * m + 4]
        assert np.argmin(quad.sum(axis=1)) == 0  # smallest u + v: top-left
        assert np.argmax(quad.sum(axis=1)) == 2  # bottom-right
        for k in range(4):
            a, b, c = quad[k], quad[(k + 1) % 4], quad[(k + 2) % 4]
            turn = (b - a)[0] * (c - b)[1] - (b - a)[1] * (c - b)[0]
            assert turn > 0.0  # clockwise on screen with v pointing down


def test_yaw_about_the_optical_axis_rotates_the_labels_with_the_marker() -> None:
    # Corner labels belong to the marker, not the image: after a 90° yaw of R_co, corner 0 is
    # where corner 3 was (the drawing turned a quarter about the optical axis).
    layout = MarkerLayout(ids=(0,), centers_m=((0.0, 0.0),), size_m=0.4)
    pts = corner_points(layout)
    p = np.array([0.0, 0.0, 2.0])
    upright = CAMERA.project(make_pose(np.eye(3), p), pts)
    turned = CAMERA.project(make_pose(rotz(np.pi / 2), p), pts)
    np.testing.assert_allclose(turned, upright[[1, 2, 3, 0]], atol=1e-9)


def test_point_index_addresses_rows_of_corner_points() -> None:
    layout = MarkerLayout()
    pts = corner_points(layout)
    h = 0.5 * layout.size_m
    for m, (x, y) in enumerate(layout.centers_m):
        np.testing.assert_allclose(pts[point_index(m, 0)], [x - h, y - h, 0.0])
        np.testing.assert_allclose(pts[point_index(m, 2)], [x + h, y + h, 0.0])
    assert point_index(0, 0) == 0
    assert point_index(3, 3) == 15
    assert point_index(2, 1) == 9


@pytest.mark.parametrize("args", [(-1, 0), (0, 4), (0, -1), (1.0, 0), (True, 0), (0, 1.5)])
def test_point_index_rejects_bad_arguments(args: tuple[object, object]) -> None:
    with pytest.raises(ValueError):
        point_index(*args)  # type: ignore[arg-type]


def test_quad_corners_add_the_quiet_zone_in_the_same_order() -> None:
    layout = MarkerLayout(size_m=0.3, border_modules=2)
    assert layout.module_m == pytest.approx(layout.size_m / 6)
    assert layout.border_m == pytest.approx(2 * layout.size_m / 6)
    quad = quad_corners(layout, 1)
    x, y = layout.centers_m[1]
    r = 0.5 * layout.size_m + layout.border_m
    np.testing.assert_allclose(quad[:, :2], [[x - r, y - r], [x + r, y - r], [x + r, y + r],
                                             [x - r, y + r]])  # fmt: skip
    with pytest.raises(ValueError, match="marker_position"):
        quad_corners(layout, 4)


def test_layout_helpers() -> None:
    layout = MarkerLayout(ids=(5, 9), centers_m=((-0.3, 0.0), (0.3, 0.0)), size_m=0.3)
    assert layout.position_of(9) == 1
    assert layout.position_of(5) == 0
    assert layout.position_of(0) is None
    assert layout.bits == 4
    assert layout.half_extent_m() == pytest.approx(0.3 + 0.15 + 0.05)
    assert dictionary_bits("DICT_6X6_250") == (6, 250)


def test_lists_from_toml_are_stored_as_tuples() -> None:
    from_toml: dict = {"ids": [1, 2], "centers_m": [[0.0, 0.0], [1.0, 0.0]], "size_m": 0.2}
    layout = MarkerLayout(**from_toml)
    assert layout.ids == (1, 2)
    assert layout.centers_m == ((0.0, 0.0), (1.0, 0.0))
    assert hash(layout) == hash(MarkerLayout(ids=(1, 2), centers_m=((0, 0), (1, 0)), size_m=0.2))


def test_layout_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        MarkerLayout().size_m = 1.0  # type: ignore[misc]


def test_quiet_zones_may_touch() -> None:
    # 0.3 m markers with 0.05 m quiet zones: 0.4 m squares, centres 0.4 m apart
    MarkerLayout(ids=(0, 1), centers_m=((0.0, 0.0), (0.4, 0.0)), size_m=0.3)
    # and markers in different rows may share x
    MarkerLayout(ids=(0, 1), centers_m=((0.0, 0.0), (0.0, 0.4)), size_m=0.3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dictionary": "DICT_4X4_51"}, "dictionary"),
        ({"dictionary": "DICT_4X5_50"}, "dictionary"),
        ({"ids": (0, 1, 2, 50)}, r"ids\[3\]=50.*\[0, 49\]"),
        ({"ids": (0, 1, 1, 2)}, "unique"),
        ({"ids": (0, 1, 2, -1)}, r"ids\[3\]"),
        ({"ids": (0, 1, 2, 3.0)}, r"ids\[3\]"),
        ({"ids": ()}, "non-empty"),
        ({"ids": (0, 1, 2)}, "must match"),
        ({"size_m": 0.0}, "size_m"),
        ({"size_m": float("nan")}, "size_m"),
        ({"size_m": True}, "size_m"),
        ({"border_modules": 0}, "border_modules"),
        ({"centers_m": ((0, 0), (1, 0), (0, 1), (1, float("inf")))}, r"centers_m\[3\]"),
        ({"centers_m": ((0, 0), (1, 0), (0, 1), (1,))}, r"centers_m\[3\]"),
        ({"centers_m": ((0, 0), (0.5, 0), (0, 1), (1, 1))}, "markers 0 at .* and 1 at .* overlap"),
    ],
)
def test_invalid_layouts_are_rejected_naming_the_field(kwargs: dict, match: str) -> None:
    with pytest.raises(MarkerLayoutError, match=match):
        MarkerLayout(**kwargs)


def test_layout_errors_are_value_errors() -> None:
    assert issubclass(MarkerLayoutError, ValueError)


@given(
    n_cols=st.integers(1, 4),
    n_rows=st.integers(1, 3),
    size=st.floats(0.05, 0.5),
    spacing=st.floats(1.0, 2.0),
)
def test_grid_layouts_give_squares_of_the_marker_size(
    n_cols: int, n_rows: int, size: float, spacing: float
) -> None:
    pitch = spacing * size * 8 / 6  # at least the quiet-zone square of a 4x4 marker
    centers = [(c * pitch, r * pitch) for r in range(n_rows) for c in range(n_cols)]
    layout = MarkerLayout(ids=tuple(range(len(centers))), centers_m=tuple(centers), size_m=size)
    pts = corner_points(layout).reshape(-1, 4, 3)
    sides = np.linalg.norm(np.roll(pts, -1, axis=1) - pts, axis=2)
    np.testing.assert_allclose(sides, size, rtol=1e-12)
    np.testing.assert_allclose(pts.mean(axis=1)[:, :2], centers, atol=1e-12)
