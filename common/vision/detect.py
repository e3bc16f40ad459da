"""OpenCV ArUco side of the camera: marker images, corner detection and a guarded PnP.

Pixels follow OpenCV: ``(u, v)`` with the centre of the top-left pixel at ``(0, 0)``, u to
the right, v down. Detected corners come back as *point ids* of
:func:`common.vision.markers.corner_points` (``4 * position + corner``), so they index the
observer's target points directly. Poses follow :mod:`common.math.geometry` (``g_co``: object
frame to OpenCV camera frame, m).

Corner accuracy. The detector's corners come from contours of the thresholded image, and
OpenCV traces a contour through the centres of the region's boundary pixels: every side of
the black square is found half a pixel inside the true edge, so every corner sits about
0.7 px inside the marker. ``CORNER_REFINE_CONTOUR`` fits lines to those contour points, so
its corners carry this bias with little scatter; shifting each side outwards by
``CONTOUR_INSET_PX = 0.5`` removes it (the same inset affects contour corners of any image,
rendered or real). Contours are still quantised to whole pixels: when the sides run along
the pixel grid (a camera yawed by a multiple of 90° over the target) every corner is off by
up to ±0.5 px, coherently over the target, which biases depth by centimetres at 2-3 m.
The ``"edge"`` refinement (the default) removes that: along each side it samples the grey
level across the edge, locates the edge from the area under the profile normalised between
the black border and the white quiet zone, fits a line to those sub-pixel edge points and
intersects adjacent lines. It needs edges that are not binary, i.e. some blur, as every
real lens has (PyBullet point-samples, so the marker textures are blurred, see
:func:`marker_texture`). Median / p90 corner error against the true projection on
TinyRenderer images at 160x120, 1-3 m, textures blurred by 0.15 module:

    edge (contour + 0.5 px + edge fit)   0.05 / 0.10 px random yaw;  0.07 / 0.13 px yaw 0
    contour + 0.5 px, sharp textures     0.15 / 0.37 px random yaw;  0.44 / 0.61 px yaw 0
    subpix (cornerSubPix)                0.43 / 0.87 px random yaw;  0.54 / 0.88 px yaw 0
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.geometry import Array, make_pose
from zenoh_teleop.common.vision.camera import FeatureFrame, PinholeCamera
from zenoh_teleop.common.vision.markers import CORNERS_PER_MARKER, MarkerLayout, dictionary_bits

# name -> (OpenCV's corner refinement, whether the grey-level edge fit follows it)
CORNER_REFINEMENTS: dict[str, tuple[int, bool]] = {
    "none": (cv2.aruco.CORNER_REFINE_NONE, False),
    "subpix": (cv2.aruco.CORNER_REFINE_SUBPIX, False),
    "contour": (cv2.aruco.CORNER_REFINE_CONTOUR, False),
    "edge": (cv2.aruco.CORNER_REFINE_CONTOUR, True),
}
CONTOUR_INSET_PX = 0.5  # contour corners lie this far inside each side of the square (px)
# Edge fit: where along each side to sample (fractions of it, clear of the corners, which
# blur rounds); the half-width of each profile across the edge (modules: it must stay
# within the one-module black border and the one-module quiet zone) and its sample count;
# the grey-level contrast a profile needs; the usable profiles a side needs; how far
# (modules) a fitted corner may move from OpenCV's before the fit is distrusted.
_EDGE_T = np.linspace(0.15, 0.85, 12)
_EDGE_HALF_WIDTH_MODULES = 0.7
_EDGE_PROFILE_SAMPLES = 15
_EDGE_UNIT = np.linspace(-1.0, 1.0, _EDGE_PROFILE_SAMPLES)
_EDGE_UNIT_STEP = 2.0 / (_EDGE_PROFILE_SAMPLES - 1)
_EDGE_MIN_CONTRAST = 20.0
_EDGE_MIN_POINTS = 6
_EDGE_MAX_SHIFT_MODULES = 0.5
_NEXT = np.array([1, 2, 3, 0])  # corner k + 1 (cyclic); indexing beats np.roll at this size
_PREV = np.array([3, 0, 1, 2])  # corner k - 1
_MIN_PNP_POINTS = 4
_MIN_PNP_DEPTH_M = 1e-3  # every point of an accepted PnP pose must be this far in front


class DetectorConfigError(ConfigError):
    """A :class:`MarkerDetector` or :func:`marker_texture` parameter is out of range."""


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The predefined OpenCV dictionary of that name (validated like ``MarkerLayout``)."""
    dictionary_bits(name)
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def marker_texture(
    layout: MarkerLayout, marker_position: int, module_px: int = 8, blur_modules: float = 0.0
) -> NDArray[np.uint8]:
    """Grey image (uint8, square) of one marker with its white quiet zone.

    Row 0 is the marker's top (corners 0-1), column 0 its left (corners 0-3); each module is
    ``module_px`` pixels. The image's outer edge is the quad of
    :func:`zenoh_teleop.common.vision.markers.quad_corners`. ``blur_modules`` > 0 blurs it with a
    Gaussian of that standard deviation (in modules): a stand-in for lens blur in renderers
    that point-sample, whose binary edges would otherwise quantise corners to whole pixels.
    """
    if isinstance(module_px, bool) or not isinstance(module_px, int) or not 1 <= module_px <= 64:
        raise DetectorConfigError(f"module_px={module_px!r}: must be an int in [1, 64]")
    if not 0 <= marker_position < layout.marker_count:
        raise ValueError(
            f"marker_position={marker_position}: must be in [0, {layout.marker_count - 1}]"
        )
    if not 0.0 <= blur_modules <= 0.5:
        raise DetectorConfigError(f"blur_modules={blur_modules!r}: must be in [0, 0.5]")
    side = (layout.bits + 2) * module_px
    marker = cv2.aruco.generateImageMarker(
        aruco_dictionary(layout.dictionary), layout.ids[marker_position], side, borderBits=1
    )
    image = np.pad(marker, layout.border_modules * module_px, constant_values=255)
    if blur_modules > 0.0:
        image = cv2.GaussianBlur(
            image, (0, 0), blur_modules * module_px, borderType=cv2.BORDER_REPLICATE
        )
    return np.asarray(image, dtype=np.uint8)


def _outward_normals(q: Array) -> Array:
    """Unit normals (m, 4, 2) of side k (corner k to k + 1), pointing out of each quad."""
    side = q[:, _NEXT] - q
    normal = np.stack([side[..., 1], -side[..., 0]], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    outward = ((q + 0.5 * side - q.mean(axis=1, keepdims=True)) * normal).sum(-1)
    return np.asarray(normal * np.where(outward < 0.0, -1.0, 1.0)[..., None], dtype=float)


def offset_quads(quads: Array, offset_px: float) -> Array:
    """Quads (m, 4, 2) whose four sides are moved outwards by ``offset_px`` (px).

    Each corner moves to the intersection of its two shifted sides, so a square's corner
    moves ``offset_px · √2`` along its diagonal.
    """
    q = np.asarray(quads, dtype=float).reshape(-1, CORNERS_PER_MARKER, 2)
    if offset_px == 0.0 or q.shape[0] == 0:
        return q.copy()
    normal = _outward_normals(q)
    # corner k lies on sides k - 1 (normal a) and k (normal b): solve a·δ = b·δ = offset
    a, b = normal[:, _PREV], normal
    det = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    shift = np.stack([b[..., 1] - a[..., 1], a[..., 0] - b[..., 0]], axis=-1)
    return np.asarray(q + float(offset_px) * shift / det[..., None], dtype=float)


def refine_edges(gray: NDArray, quads: Array, bits: int) -> Array:
    """Corners (m, 4, 2) of dark squares on light ground, re-fitted to sub-pixel edges.

    ``quads`` are initial corners, good to a fraction of a module; ``bits + 2`` modules span
    a side. Along each side, profiles of the grey level across the edge are sampled
    (bilinear) over ``±h``; normalised between their dark and light ends, the area under a
    profile puts the edge at ``h (1 - area / h)`` from the initial side, exact for any
    symmetric blur. A line fitted to those edge points per side, and adjacent lines
    intersected, give the corners. A marker keeps its initial corners when a side has too
    few profiles with contrast or a corner would move more than half a module (occlusion,
    glare, an image border).
    """
    q = np.asarray(quads, dtype=float).reshape(-1, CORNERS_PER_MARKER, 2)
    m = q.shape[0]
    if m == 0:
        return q.copy()
    side = q[:, _NEXT] - q  # side k runs from corner k to corner k + 1
    normal = _outward_normals(q)
    module = np.sqrt((side * side).sum(-1)).mean(axis=1) / (bits + 2)  # (m,) px
    half = np.maximum(1.0, _EDGE_HALF_WIDTH_MODULES * module)  # (m,) px
    base = q[:, :, None, :] + _EDGE_T[None, None, :, None] * side[:, :, None, :]  # (m,4,T,2)
    across = half[:, None, None, None] * _EDGE_UNIT[None, None, :, None] * normal[:, :, None, :]
    samples = (base[:, :, :, None, :] + across[:, :, None, :, :]).astype(np.float32)
    flat = samples.reshape(-1, _EDGE_PROFILE_SAMPLES, 2)
    image = np.asarray(gray, dtype=np.float32)
    profile = cv2.remap(
        image, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    ).reshape(m, CORNERS_PER_MARKER, -1, _EDGE_PROFILE_SAMPLES)
    end = _EDGE_PROFILE_SAMPLES // 4
    dark = profile[..., :end].mean(axis=-1)  # inside the square (negative offsets)
    light = profile[..., -end:].mean(axis=-1)
    contrast = light - dark
    usable = contrast > _EDGE_MIN_CONTRAST
    frac = (profile - dark[..., None]) / np.where(usable, contrast, 1.0)[..., None]
    # trapezoid area over the unit interval [-1, 1] of offsets; a step at u has area 1 - u
    area = (frac.sum(axis=-1) - 0.5 * (frac[..., 0] + frac[..., -1])) * _EDGE_UNIT_STEP
    offset = (1.0 - area) * half[:, None, None]  # (m, 4, T) px along the outward normal
    points = base + offset[..., None] * normal[:, :, None, :]
    # weighted total-least-squares line per side: centroid and principal direction
    w = usable.astype(float)
    count = w.sum(axis=-1)  # (m, 4)
    centre = (points * w[..., None]).sum(axis=2) / np.maximum(count, 1.0)[..., None]
    d = points - centre[:, :, None, :]
    sxx = (w * d[..., 0] * d[..., 0]).sum(-1)
    syy = (w * d[..., 1] * d[..., 1]).sum(-1)
    sxy = (w * d[..., 0] * d[..., 1]).sum(-1)
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    direction = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    # corner k: intersection of side k - 1 (p1 + α d1) and side k (p2 + β d2)
    p1, d1 = centre[:, _PREV], direction[:, _PREV]
    d2 = direction
    det = d1[..., 1] * d2[..., 0] - d1[..., 0] * d2[..., 1]
    rhs = centre - p1
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = (rhs[..., 1] * d2[..., 0] - rhs[..., 0] * d2[..., 1]) / det
    fitted = p1 + alpha[..., None] * d1
    moved = np.sqrt(((fitted - q) ** 2).sum(-1))
    good = (
        np.all(count >= _EDGE_MIN_POINTS, axis=1)
        & np.all(np.isfinite(fitted), axis=(1, 2))
        & np.all(moved <= _EDGE_MAX_SHIFT_MODULES * module[:, None], axis=1)
    )
    return np.asarray(np.where(good[:, None, None], fitted, q), dtype=float)


class MarkerDetector:
    """Finds the layout's markers in a grey image and returns their corners as point ids.

    ``corner_refinement``: OpenCV's none | subpix | contour, or edge (contour, then the
    grey-level edge fit; the default). ``edge_offset_px`` moves the sides of each square
    OpenCV found outwards (px), by default 0.5 for the contour-based methods (none, contour,
    edge) and 0 for subpix (see the module docstring). Markers of other ids are ignored; an
    id detected more than once (a false detection somewhere) is dropped entirely, since
    which copy is real cannot be told. ``last_detect_ms`` is the wall time of the latest
    :meth:`detect` (ms, all of it).
    """

    def __init__(
        self,
        layout: MarkerLayout,
        corner_refinement: str = "edge",
        edge_offset_px: float | None = None,
    ) -> None:
        if corner_refinement not in CORNER_REFINEMENTS:
            raise DetectorConfigError(
                f"corner_refinement={corner_refinement!r}: must be one of "
                f"{sorted(CORNER_REFINEMENTS)}"
            )
        if edge_offset_px is None:
            edge_offset_px = 0.0 if corner_refinement == "subpix" else CONTOUR_INSET_PX
        if (
            isinstance(edge_offset_px, bool)
            or not isinstance(edge_offset_px, int | float)
            or not -2.0 <= edge_offset_px <= 2.0
        ):
            raise DetectorConfigError(f"edge_offset_px={edge_offset_px!r}: must be in [-2, 2] px")
        self.layout = layout
        self.edge_offset_px = float(edge_offset_px)
        method, self._edge_fit = CORNER_REFINEMENTS[corner_refinement]
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = method
        self._detector = cv2.aruco.ArucoDetector(aruco_dictionary(layout.dictionary), params)
        self._positions = {marker_id: k for k, marker_id in enumerate(layout.ids)}
        self.last_detect_ms = 0.0

    def detect(self, gray: NDArray) -> tuple[NDArray[np.int64], Array]:
        """Point ids (k,) sorted ascending and their pixels (k, 2) found in ``gray`` (H, W)."""
        image = np.asarray(gray)
        if image.ndim == 3 and image.shape[2] in (3, 4):
            code = cv2.COLOR_RGB2GRAY if image.shape[2] == 3 else cv2.COLOR_RGBA2GRAY
            image = cv2.cvtColor(image, code)
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(
                f"gray must be a (H, W) uint8 image, got shape {image.shape} dtype {image.dtype}"
            )
        started = time.perf_counter()
        try:
            corners, marker_ids, _ = self._detector.detectMarkers(image)
            if marker_ids is None or len(marker_ids) == 0:
                return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
            quads = offset_quads(np.asarray(corners, dtype=float), self.edge_offset_px)
            if self._edge_fit:
                quads = refine_edges(image, quads, self.layout.bits)
            return self._points(quads, marker_ids)
        finally:
            self.last_detect_ms = (time.perf_counter() - started) * 1e3

    def _points(self, quads: Array, marker_ids: Any) -> tuple[NDArray[np.int64], Array]:
        found = [int(v) for v in np.asarray(marker_ids).reshape(-1)]
        ids: list[NDArray[np.int64]] = []
        pixels: list[Array] = []
        for marker_id, quad in zip(found, quads, strict=True):
            position = self._positions.get(marker_id)
            if position is None or found.count(marker_id) > 1:
                continue
            ids.append(CORNERS_PER_MARKER * position + np.arange(CORNERS_PER_MARKER))
            pixels.append(quad)
        if not ids:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
        all_ids = np.concatenate(ids).astype(np.int64)
        all_px = np.vstack(pixels)
        order = np.argsort(all_ids, kind="stable")
        return all_ids[order], all_px[order]


def camera_matrix(camera: PinholeCamera) -> Array:
    """OpenCV's 3x3 intrinsic matrix ``K`` of a pinhole camera (px)."""
    return np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])


def initial_pose_from_frame(
    frame: FeatureFrame,
    camera: PinholeCamera,
    points_o: Array,
    max_reprojection_px: float = 5.0,
) -> Array | None:
    """A first estimate of ``g_co`` (4x4) from one frame of a planar target, or None.

    IPPE (``SOLVEPNP_IPPE``) returns both poses a planar target admits; a pose is accepted
    only if every point lies in front of the camera (the iterative solver can return a pose
    behind it for near-planar points) and its RMS reprojection error is at most
    ``max_reprojection_px``. The better of the accepted poses is returned. None when the
    frame has fewer than 4 points or no pose passes.
    """
    if frame.count < _MIN_PNP_POINTS:
        return None
    pts = np.asarray(points_o, dtype=float)[frame.ids]
    px = np.asarray(frame.pixels, dtype=float).reshape(-1, 2)
    try:
        _, rvecs, tvecs, errors = cv2.solvePnPGeneric(
            pts, px, camera_matrix(camera), None, flags=cv2.SOLVEPNP_IPPE
        )
    except cv2.error:  # degenerate input (collinear points, non-planar object)
        return None
    best: tuple[float, Array] | None = None
    for rvec, tvec, err in zip(rvecs, tvecs, np.asarray(errors).reshape(-1), strict=True):
        R = np.asarray(cv2.Rodrigues(np.asarray(rvec, dtype=float))[0], dtype=float)
        t = np.asarray(tvec, dtype=float).reshape(3)
        depth = pts @ R[2] + t[2]
        if np.min(depth) < _MIN_PNP_DEPTH_M or not float(err) <= max_reprojection_px:
            continue
        if best is None or float(err) < best[0]:
            best = (float(err), make_pose(R, t))
    return None if best is None else best[1]
