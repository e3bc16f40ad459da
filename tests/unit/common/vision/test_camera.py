"""Tests for common.vision.camera.PinholeCamera: projection, intrinsics, visibility, image Jacobian.

Frames as in common.math.geometry: ``g_co`` maps object-frame points (m) into the OpenCV camera
frame (x right, y down, z forward); features are pixels ``[u_1, v_1, ..., u_n, v_n]``.
Random scenes: a target of n = 4..16 points in a ±0.1 m box, 0.4..1.5 m in front of the
camera, in any orientation, so every point has depth >= 0.4 - 0.18 m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from zenoh_teleop.common.math.geometry import inverse, make_pose, se3_exp
from zenoh_teleop.common.vision.camera import PinholeCamera

Array = NDArray[np.float64]

CAMERA = PinholeCamera(fx=300.0, fy=310.0, cx=161.5, cy=118.0, width=320, height=240)


def random_scene(seed: int, n: int) -> tuple[Array, Array]:
    """A pose ``g_co`` with the target in front of the camera and n target points (n, 3), m."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    p = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.4, 1.5)])
    points = rng.uniform(-0.1, 0.1, size=(n, 3))
    return make_pose(R, p), points


scenes = st.builds(random_scene, st.integers(0, 2**32 - 1), st.integers(4, 16))


def finite_difference_jacobian(cam: PinholeCamera, g: Array, points: Array, eps: float) -> Array:
    """Central differences of ``features(g @ se3_exp(eps e_k))`` for k = 0..5, (2n, 6) px."""
    cols = []
    for k in range(6):
        e = np.zeros(6)
        e[k] = eps
        plus = cam.features(g @ se3_exp(e), points)
        minus = cam.features(g @ se3_exp(-e), points)
        cols.append((plus - minus) / (2.0 * eps))
    return np.column_stack(cols)


@given(
    st.integers(0, 2**32 - 1),
    st.floats(0.06, 50.0),
)
def test_point_on_optical_axis_projects_to_principal_point(seed: int, depth: float) -> None:
    g_co = make_pose(
        Rotation.random(random_state=seed).as_matrix(),
        np.random.default_rng(seed).uniform(-1.0, 1.0, 3),
    )
    # the object-frame point that the pose puts on the optical axis at this depth
    p_o = (inverse(g_co) @ np.array([0.0, 0.0, depth, 1.0]))[:3]
    uv = CAMERA.project(g_co, p_o[None, :])
    np.testing.assert_allclose(uv, [[CAMERA.cx, CAMERA.cy]], rtol=0.0, atol=1e-9)
    assert CAMERA.in_view(g_co, p_o[None, :]).tolist() == [True]


def test_projection_follows_the_pinhole_formula() -> None:
    points_c = np.array([[0.1, -0.05, 1.0], [-0.2, 0.3, 2.0]])
    uv = CAMERA.project(np.eye(4), points_c)
    expected = [
        [300.0 * 0.1 + 161.5, 310.0 * -0.05 + 118.0],
        [300.0 * -0.1 + 161.5, 310.0 * 0.15 + 118.0],
    ]
    np.testing.assert_allclose(uv, expected, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(CAMERA.features(np.eye(4), points_c), np.ravel(expected), atol=1e-12)


@pytest.mark.parametrize(
    ("width", "height", "fov_deg", "focal_px"),
    [(320, 240, 90.0, 120.0), (640, 480, 60.0, 240.0 * math.sqrt(3.0)), (160, 120, 45.0, None)],
)
def test_from_fov_focal_length_and_principal_point(
    width: int, height: int, fov_deg: float, focal_px: float | None
) -> None:
    cam = PinholeCamera.from_fov(width, height, fov_deg)
    expected = (
        0.5 * height / math.tan(math.radians(fov_deg) / 2.0) if focal_px is None else focal_px
    )
    assert cam.fy == pytest.approx(expected, rel=1e-12)
    assert cam.fx == cam.fy  # square pixels
    assert (cam.cx, cam.cy, cam.width, cam.height) == (width / 2.0, height / 2.0, width, height)
    # rays at ±fov/2 above/below the axis land on the top and bottom image edges
    t = math.tan(math.radians(fov_deg) / 2.0)
    edges = cam.project(np.eye(4), np.array([[0.0, -t, 1.0], [0.0, t, 1.0]]))
    np.testing.assert_allclose(edges[:, 1], [0.0, float(height)], rtol=0.0, atol=1e-9)


@given(scenes)
def test_image_jacobian_matches_central_differences(scene: tuple[Array, Array]) -> None:
    g, points = scene
    J = CAMERA.image_jacobian(g, points)
    assert J.shape == (2 * points.shape[0], 6)
    J_fd = finite_difference_jacobian(CAMERA, g, points, eps=1e-6)
    # relative to the largest entry: single entries can be ~0 by symmetry
    assert np.max(np.abs(J - J_fd)) <= 1e-5 * np.max(np.abs(J))


@given(scenes, st.integers(0, 2**32 - 1))
def test_first_order_model_of_the_observer(scene: tuple[Array, Array], seed: int) -> None:
    """For |e| = 1e-4, features(g exp(e)) - features(g) ≈ J e, and pinv(J) recovers e."""
    g, points = scene
    e = np.random.default_rng(seed).normal(size=6)
    e *= 1e-4 / np.linalg.norm(e)
    J = CAMERA.image_jacobian(g, points)
    df = CAMERA.features(g @ se3_exp(e), points) - CAMERA.features(g, points)
    # the neglected term is second order: ~|e| relative to J e (measured <= 4e-4 here)
    assert np.linalg.norm(df - J @ e) <= 1e-3 * np.linalg.norm(J @ e)
    e_hat = np.linalg.pinv(J) @ df
    assert np.linalg.norm(e_hat - e) <= 1e-3 * np.linalg.norm(e)


def test_in_view_masks_points_behind_the_camera_and_outside_the_image() -> None:
    points_c = np.array(
        [
            [0.0, 0.0, 1.0],  # on the axis: visible
            [0.0, 0.0, -1.0],  # behind; its formal projection is the principal point
            [0.1, 0.1, -0.5],  # behind
            [0.0, 0.0, 0.01],  # in front but nearer than min_depth_m
            [1.0, 0.0, 1.0],  # u = 461.5 > width - 1
            [-1.0, 0.0, 1.0],  # u < 0
            [0.0, 1.0, 1.0],  # v > height - 1
            [0.0, -1.0, 1.0],  # v < 0
            [(318.0 - 161.5) / 300.0, (1.0 - 118.0) / 310.0, 1.0],  # near a corner: visible
        ]
    )
    mask = CAMERA.in_view(np.eye(4), points_c)
    assert mask.dtype == bool
    assert mask.tolist() == [True, False, False, False, False, False, False, False, True]


def test_in_view_respects_min_depth_and_pose() -> None:
    # the camera looks at the object frame's origin from 1 m; rotating the camera half a turn
    # about its y axis puts the same points behind it
    g_co = make_pose(np.eye(3), np.array([0.0, 0.0, 1.0]))
    points_o = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.97]])
    assert CAMERA.in_view(g_co, points_o).tolist() == [True, False]
    assert CAMERA.in_view(g_co, points_o, min_depth_m=0.01).tolist() == [True, True]
    turned = make_pose(Rotation.from_euler("y", math.pi).as_matrix(), np.zeros(3)) @ g_co
    assert CAMERA.in_view(turned, points_o).tolist() == [False, False]


@given(scenes)
def test_in_view_agrees_with_project_for_points_in_front(scene: tuple[Array, Array]) -> None:
    g, points = scene
    uv = CAMERA.project(g, points)
    expected = (
        (uv[:, 0] >= 0.0)
        & (uv[:, 0] <= CAMERA.width - 1)
        & (uv[:, 1] >= 0.0)
        & (uv[:, 1] <= CAMERA.height - 1)
    )
    assert CAMERA.in_view(g, points).tolist() == expected.tolist()
