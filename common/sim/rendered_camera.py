"""Rendered eye-in-hand camera: PyBullet images of ArUco markers, detected with OpenCV.

A drop-in for :class:`common.sim.features.AnalyticFeatureSource`: ``capture(g_co_true, t_s)
-> FeatureFrame`` and ``.camera``, the intrinsics the observer is given. Here the features
come from an image rendered from the world's current camera pose and from marker detection,
so they carry the renderer's rasterisation and the detector's corner errors.

Frames and units. Camera frame = OpenCV (x right, y down, z forward), the robot's body frame
of :class:`common.sim.quadrotor.QuadrotorWorld`. PyBullet's view matrix uses OpenGL camera
axes (x right, y up, looking along -z), i.e. ``g_wgl = g_wc @ diag(1, -1, -1, 1)``, so the
view matrix is ``diag(1, -1, -1, 1) @ inverse(g_wc)``. Pixels: OpenCV's, centre of the
top-left pixel at (0, 0). Lengths in m, angles in degrees where the name says so.

Intrinsics. From the OpenGL projection matrix ``P``: ``fx = P00 W/2``, ``fy = P11 H/2``,
``cx = W/2 (1 - P02)``, ``cy = H/2 (1 + P12)``, plus TinyRenderer's pixel offset, fitted
here to detected corners over 25-30 poses at 160x120 and 320x240: (+0.000, -1.000) px,
±0.002 px. TinyRenderer samples each pixel at its integer corner (no half-pixel shift in u)
and flips rows as ``H - 1 - y``, hence the -1 in v.

Markers. Each marker is one textured quad (a single-sided OBJ, two triangles, normal towards
the camera side ``-z_o``) written with its PNG texture into a temporary directory that is
deleted as soon as PyBullet has loaded them (it reads both at load time). The quads lie on
the target plane ``z_o = 0``, in front of the world's target plate (1 mm behind the plane).
Textures are blurred by ``texture_blur_modules`` (0.15 module): TinyRenderer point-samples
without anti-aliasing, so sharp textures give binary edges whose corners are quantised to
whole pixels; the blur stands in for a lens and lets the detector's edge fit reach
0.05 px (see :mod:`common.vision.detect`). A floor (5 m square, 1 cm behind the plate) is
added with alpha 0 unless ``floor_visible``: TinyRenderer skips transparent shapes, while a
visible floor filling the image costs about 10 ms a frame at 320x240 (2.4 ms at 160x120).

Lens distortion. The image is rendered undistorted, the corners are detected, then moved by
OpenCV's model (k1, k2, p1, p2, k3) with the true intrinsics, as if the lens had bent the
image; corners pushed out of the image are dropped. This is exact for corner positions and
costs nothing per frame; what it omits is the detector's response to curved edges, which
only matters for distortion far larger than the observer is meant to tolerate. The observer
is given the distortion-free pinhole (plus the calibration error), so distortion acts as an
unmodelled lens.

Noise. ``image_noise_std`` adds Gaussian noise to the grey levels (0-255) before detection;
``noise_px`` adds Gaussian noise to the detected corners. Both come from the seeded ``rng``.

Cost and the default resolution (see :func:`bench_camera`; best of repeated runs on this
2-core machine, which other jobs load): render 0.85 ms at 160x120 with the target at 2.5 m,
1.45 ms at 1.7 m (the cost grows with the pixels the target covers; the world's plate behind
the markers is about a third of it); 3.3 and 5.7 ms at 320x240. Detection with the edge fit
0.5 ms at 160x120, 0.7-0.8 ms at 320x240. PyBullet holds the GIL while it renders, so a
render thread would not help. At 500 Hz (2 ms a period) a 320x240 frame overruns its
period every time (at 30 Hz that is 6 % of the periods), while a 160x120 frame (render +
detect + the rest of the tick ≈ 1.5 ms at 2.5 m) fits, up to ≈ 2.1 ms closer than 2 m
where it overruns too: hence the 160x120 default. Inside the ticks of ``teleop run`` even
160x120 costs 12-23 % loop overruns (analytic: 3-7 %), so nodes render in a camera process
of their own (:mod:`zenoh_teleop.common.sim.camera_worker`, one frame of latency; 4.5-12 %) unless
``[camera] worker`` is false; this class is what that process runs. The edge
fit keeps it accurate: median corner error 0.05 px; single-frame pose error median 2-3 mm
and 0.1° at 1.5-3 m (up to 2 cm in depth at 3 m), less once the observer averages frames.
"""

from __future__ import annotations

import collections
import functools
import math
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.checks import in_range, is_finite_real
from zenoh_teleop.common.math.geometry import Array, inverse, make_pose, rotz
from zenoh_teleop.common.math.quaternion import quat_from_matrix, quat_to_xyzw
from zenoh_teleop.common.math.stats import median_p99
from zenoh_teleop.common.sim.quadrotor import QuadrotorSpec, QuadrotorWorld
from zenoh_teleop.common.sim.quiet import silenced_c_output
from zenoh_teleop.common.vision.camera import FeatureFrame, PinholeCamera
from zenoh_teleop.common.vision.detect import (
    CORNER_REFINEMENTS,
    MarkerDetector,
    initial_pose_from_frame,
    marker_texture,
)
from zenoh_teleop.common.vision.markers import MarkerLayout, corner_points, quad_corners

with silenced_c_output():
    import pybullet

__all__ = [
    "RenderedCameraSpec",
    "RenderedCameraSpecError",
    "RenderedFeatureSource",
    "bench_camera",
    "distort_pixels",
    "initial_pose_from_frame",
    "intrinsics_from_projection",
    "projection_matrix",
    "view_matrix",
    "with_calibration_error",
]

RENDERERS = ("tiny",)
# TinyRenderer's offset of the image from the OpenGL pixel convention (px, u then v); see
# the module docstring for how it was measured.
TINY_PIXEL_OFFSET_PX = (0.0, -1.0)
MIN_FEATURE_POINTS = 4  # a frame with fewer corners counts in frames_without_features
_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes -> OpenGL camera axes
_FLOOR_HALF_EXTENT_M = 5.0
_FLOOR_BEHIND_M = 0.01  # floor plane this far behind the feature plane (object +z)
_FLOOR_RGBA = (0.35, 0.37, 0.35)
_TIMING_WINDOW = 4096  # frames kept for the timing statistics
# Flat lighting: mostly ambient, so the markers' white and black stay near 255 and 0 at any
# pose (diffuse shading only dims the white a little).
_LIGHT = {"lightAmbientCoeff": 0.6, "lightDiffuseCoeff": 0.35, "lightSpecularCoeff": 0.0}


class RenderedCameraSpecError(ConfigError):
    """A :class:`RenderedCameraSpec` field is out of range."""


def _check_range(name: str, value: object, low: float, high: float) -> None:
    if not (is_finite_real(value) and in_range(float(value), low, high)):
        raise RenderedCameraSpecError(f"{name}={value!r}: must be in [{low}, {high}]")


def _real_tuple(name: str, value: object, n: int, bound: float) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence) or len(value) != n:
        raise RenderedCameraSpecError(f"{name}={value!r}: must be a sequence of {n} numbers")
    for i, v in enumerate(value):
        _check_range(f"{name}[{i}]", v, -bound, bound)
    return tuple(float(v) for v in value)


@dataclass(frozen=True)
class RenderedCameraSpec:
    """Rendered camera: image size (px), field of view (deg), clip planes (m), noise, lens.

    ``noise_px``: std of Gaussian noise on detected corners (px). ``image_noise_std``: std of
    Gaussian noise on grey levels (0-255). ``distortion``: OpenCV (k1, k2, p1, p2, k3) applied
    to detected corners. ``calibration_error_focal``: relative error of the focal length
    given to the observer (0.02 = 2 % too long). ``calibration_error_principal_px``: error
    (du, dv) of the principal point given to the observer (px). ``corner_refinement``: the
    detector's (see :class:`common.vision.detect.MarkerDetector`). ``texture_module_px``:
    texture pixels per marker module. ``texture_blur_modules``: Gaussian blur of the marker
    textures (std, modules), the stand-in for lens blur. ``floor_visible``: draw the floor
    (costs render time, see the module docstring).
    """

    width: int = 160
    height: int = 120
    vertical_fov_deg: float = 70.0
    near_m: float = 0.05
    far_m: float = 20.0
    noise_px: float = 0.0
    image_noise_std: float = 0.0
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    calibration_error_focal: float = 0.0
    calibration_error_principal_px: tuple[float, float] = (0.0, 0.0)
    renderer: str = "tiny"
    corner_refinement: str = "edge"
    texture_module_px: int = 32
    texture_blur_modules: float = 0.15
    floor_visible: bool = False

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 16 <= value <= 4096:
                raise RenderedCameraSpecError(f"{name}={value!r}: must be an int in [16, 4096] px")
        _check_range("vertical_fov_deg", self.vertical_fov_deg, 1.0, 170.0)
        _check_range("near_m", self.near_m, 1e-4, 10.0)
        _check_range("far_m", self.far_m, 1e-3, 1e4)
        if not self.far_m > self.near_m:
            raise RenderedCameraSpecError(
                f"far_m={self.far_m!r}: must be greater than near_m={self.near_m!r}"
            )
        _check_range("noise_px", self.noise_px, 0.0, 50.0)
        _check_range("image_noise_std", self.image_noise_std, 0.0, 128.0)
        distortion = _real_tuple("distortion", self.distortion, 5, 10.0)
        _check_range("calibration_error_focal", self.calibration_error_focal, -0.5, 0.5)
        principal = _real_tuple(
            "calibration_error_principal_px", self.calibration_error_principal_px, 2, 1000.0
        )
        if self.renderer not in RENDERERS:
            raise RenderedCameraSpecError(
                f"renderer={self.renderer!r}: must be one of {list(RENDERERS)} (EGL on this "
                "machine's llvmpipe measured 11-17 ms a frame, slower than TinyRenderer)"
            )
        if self.corner_refinement not in CORNER_REFINEMENTS:
            raise RenderedCameraSpecError(
                f"corner_refinement={self.corner_refinement!r}: must be one of "
                f"{sorted(CORNER_REFINEMENTS)}"
            )
        m = self.texture_module_px
        if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= 64:
            raise RenderedCameraSpecError(f"texture_module_px={m!r}: must be an int in [1, 64]")
        _check_range("texture_blur_modules", self.texture_blur_modules, 0.0, 0.5)
        if not isinstance(self.floor_visible, bool):
            raise RenderedCameraSpecError(
                f"floor_visible={self.floor_visible!r}: must be true or false"
            )
        object.__setattr__(self, "distortion", distortion)
        object.__setattr__(self, "calibration_error_principal_px", principal)
        object.__setattr__(self, "vertical_fov_deg", float(self.vertical_fov_deg))
        object.__setattr__(self, "near_m", float(self.near_m))
        object.__setattr__(self, "far_m", float(self.far_m))


# ------------------------------------------------------------------ matrices and intrinsics


def projection_matrix(spec: RenderedCameraSpec) -> list[float]:
    """OpenGL projection (16 floats, column-major) of the spec, as PyBullet's
    ``computeProjectionMatrixFOV`` builds it but in double precision."""
    f = 1.0 / math.tan(math.radians(spec.vertical_fov_deg) / 2.0)
    aspect = spec.width / spec.height
    n, fa = spec.near_m, spec.far_m
    P = np.array(
        [
            [f / aspect, 0.0, 0.0, 0.0],
            [0.0, f, 0.0, 0.0],
            [0.0, 0.0, (fa + n) / (n - fa), 2.0 * fa * n / (n - fa)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    return [float(v) for v in P.T.reshape(-1)]


def view_matrix(g_wc: Array) -> list[float]:
    """PyBullet view matrix (16 floats, column-major) of an OpenCV camera at pose ``g_wc``."""
    V = _GL_FROM_CV @ inverse(np.asarray(g_wc, dtype=float))
    return [float(v) for v in V.T.reshape(-1)]


def intrinsics_from_projection(
    projection: Sequence[float],
    width: int,
    height: int,
    pixel_offset_px: tuple[float, float] = TINY_PIXEL_OFFSET_PX,
) -> PinholeCamera:
    """Pinhole intrinsics (px) of an OpenGL projection matrix (16 floats, column-major)
    rendered at ``width`` x ``height``, shifted by the renderer's ``pixel_offset_px``."""
    P = np.asarray(projection, dtype=float).reshape(4, 4).T
    return PinholeCamera(
        fx=float(0.5 * width * P[0, 0]),
        fy=float(0.5 * height * P[1, 1]),
        cx=float(0.5 * width * (1.0 - P[0, 2]) + pixel_offset_px[0]),
        cy=float(0.5 * height * (1.0 + P[1, 2]) + pixel_offset_px[1]),
        width=width,
        height=height,
    )


def with_calibration_error(camera: PinholeCamera, spec: RenderedCameraSpec) -> PinholeCamera:
    """The intrinsics the observer believes: focal lengths scaled by ``1 + error``,
    principal point shifted by ``calibration_error_principal_px``."""
    return camera.with_calibration_error(
        spec.calibration_error_focal, spec.calibration_error_principal_px
    )


def distort_pixels(pixels: Array, camera: PinholeCamera, distortion: Sequence[float]) -> Array:
    """Pixels (k, 2) of an ideal pinhole moved by OpenCV's lens model (k1, k2, p1, p2, k3)."""
    k1, k2, p1, p2, k3 = (float(v) for v in distortion)
    px = np.asarray(pixels, dtype=float).reshape(-1, 2)
    x = (px[:, 0] - camera.cx) / camera.fx
    y = (px[:, 1] - camera.cy) / camera.fy
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.column_stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy])


# ------------------------------------------------------------------ scene


def _quad_obj(corners_o: Array) -> str:
    """OBJ text of one textured quad; texture row 0 (OBJ ``vt`` v = 1) at corners 0-1."""
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in corners_o]
    lines += ["vt 0 1", "vt 1 1", "vt 1 0", "vt 0 0", "vn 0 0 -1"]
    # counter-clockwise as seen from the camera side (-z_o): 0-3-2 and 0-2-1
    lines += ["f 1/1/1 4/4/1 3/3/1", "f 1/1/1 3/3/1 2/2/1"]
    return "\n".join(lines) + "\n"


def _add_markers(
    client: Any, g_wo: Array, layout: MarkerLayout, module_px: int, blur_modules: float
) -> list[int]:
    """One static body per marker, posed at the object frame; returns their body ids."""
    position = [float(v) for v in g_wo[:3, 3]]
    orientation = quat_to_xyzw(quat_from_matrix(g_wo[:3, :3]))
    bodies = []
    with tempfile.TemporaryDirectory(prefix="teleop-markers-") as tmp:
        folder = Path(tmp)
        for k in range(layout.marker_count):
            png = folder / f"marker{k}.png"
            obj = folder / f"marker{k}.obj"
            texture_image = marker_texture(layout, k, module_px, blur_modules)
            if not cv2.imwrite(str(png), texture_image):
                raise OSError(f"could not write the marker texture {png}")
            obj.write_text(_quad_obj(quad_corners(layout, k)))
            shape = client.createVisualShape(pybullet.GEOM_MESH, fileName=str(obj))
            if shape < 0:
                raise RuntimeError(f"PyBullet could not load the marker mesh {obj}")
            body = client.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=-1,
                baseVisualShapeIndex=shape,
                basePosition=position,
                baseOrientation=orientation,
            )
            texture = client.loadTexture(str(png))
            if body < 0 or texture < 0:
                raise RuntimeError(f"PyBullet could not load marker {k}'s texture {png}")
            client.changeVisualShape(
                body, -1, textureUniqueId=texture, rgbaColor=[1.0, 1.0, 1.0, 1.0]
            )
            bodies.append(int(body))
    return bodies


def _add_floor(client: Any, g_wo: Array, visible: bool) -> int:
    centre = g_wo[:3, :3] @ np.array([0.0, 0.0, _FLOOR_BEHIND_M]) + g_wo[:3, 3]
    shape = client.createVisualShape(
        pybullet.GEOM_BOX,
        halfExtents=[_FLOOR_HALF_EXTENT_M, _FLOOR_HALF_EXTENT_M, 0.0005],
        rgbaColor=[*_FLOOR_RGBA, 1.0 if visible else 0.0],
    )
    return int(
        client.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=shape,
            basePosition=[float(v) for v in centre],
            baseOrientation=quat_to_xyzw(quat_from_matrix(g_wo[:3, :3])),
        )
    )


# ------------------------------------------------------------------ the feature source


class RenderedFeatureSource:
    """Features of the target from rendered images of its ArUco markers.

    Construction adds the marker quads and the floor to ``world``'s PyBullet client (they
    live as long as the world). ``camera`` is what the observer is given (with the spec's
    calibration error), ``true_camera`` the renderer's exact intrinsics, ``points_o`` the
    corner points (4k, 3) the frame ids index. After each :meth:`capture`:
    ``last_image`` (the grey image the detector saw), ``last_frame``, ``last_render_ms``,
    ``last_detect_ms``; ``frames`` and ``frames_without_features`` (< 4 points) count frames.
    """

    def __init__(
        self,
        world: QuadrotorWorld,
        layout: MarkerLayout,
        spec: RenderedCameraSpec,
        rng: np.random.Generator,
    ) -> None:
        self.world = world
        self.layout = layout
        self.spec = spec
        self._rng = rng
        self.points_o = corner_points(layout)
        self.points_o.setflags(write=False)
        self._projection = projection_matrix(spec)
        self.true_camera = intrinsics_from_projection(self._projection, spec.width, spec.height)
        self.camera = with_calibration_error(self.true_camera, spec)
        self.detector = MarkerDetector(layout, spec.corner_refinement)
        client = world.client
        g_wo = world.object_pose_world()
        self._g_wo = g_wo
        self.marker_body_ids = _add_markers(
            client, g_wo, layout, spec.texture_module_px, spec.texture_blur_modules
        )
        self.floor_body_id = _add_floor(client, g_wo, spec.floor_visible)
        # bound once: BulletClient builds a functools.partial on every attribute access
        self._render = functools.partial(
            pybullet.getCameraImage,
            spec.width,
            spec.height,
            projectionMatrix=self._projection,
            renderer=pybullet.ER_TINY_RENDERER,
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
            shadow=0,
            physicsClientId=client._client,
            **_LIGHT,
        )
        self._distorted = any(v != 0.0 for v in spec.distortion)
        self.last_image: NDArray[np.uint8] | None = None
        self.last_frame: FeatureFrame | None = None
        self.last_render_ms = 0.0
        self.last_detect_ms = 0.0
        self.frames = 0
        self.frames_without_features = 0
        self._render_ms: collections.deque[float] = collections.deque(maxlen=_TIMING_WINDOW)
        self._detect_ms: collections.deque[float] = collections.deque(maxlen=_TIMING_WINDOW)

    def render(self, g_wc: Array | None = None) -> NDArray[np.uint8]:
        """Grey image (H, W) from camera pose ``g_wc`` (default: the world's current camera
        pose), with the image noise."""
        started = time.perf_counter()
        if g_wc is None:
            g_wc = self.world.camera_pose_world()
        _, _, rgba, _, _ = self._render(viewMatrix=view_matrix(g_wc))
        image = np.asarray(rgba, dtype=np.uint8).reshape(self.spec.height, self.spec.width, 4)
        gray = cv2.cvtColor(image, cv2.COLOR_RGBA2GRAY)
        self.last_render_ms = (time.perf_counter() - started) * 1e3
        self._render_ms.append(self.last_render_ms)
        if self.spec.image_noise_std > 0.0:
            noisy = gray + self._rng.normal(0.0, self.spec.image_noise_std, size=gray.shape)
            gray = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return np.asarray(gray, dtype=np.uint8)

    def capture(self, g_co_true: Array, t_s: float) -> FeatureFrame:
        """Render at ``g_co_true``, detect, distort and add noise; the frame holds the
        detected corners only.

        The camera is put at ``g_wc = g_wo g_co_true⁻¹`` (the target is static), so a scene
        without a moving robot (the camera worker's) renders any pose; in a node's own world
        ``g_co_true`` is the world's relative pose, where its robot sits behind the lens.
        """
        gray = self.render(self._g_wo @ inverse(np.asarray(g_co_true, dtype=float)))
        ids, pixels = self.detector.detect(gray)
        self.last_detect_ms = self.detector.last_detect_ms
        self._detect_ms.append(self.last_detect_ms)
        if ids.size and self._distorted:
            pixels = distort_pixels(pixels, self.true_camera, self.spec.distortion)
            cam = self.true_camera
            inside = (
                (pixels[:, 0] >= 0.0)
                & (pixels[:, 0] <= cam.width - 1)
                & (pixels[:, 1] >= 0.0)
                & (pixels[:, 1] <= cam.height - 1)
            )
            ids, pixels = ids[inside], pixels[inside]
        if self.spec.noise_px > 0.0 and ids.size:
            pixels = pixels + self._rng.normal(0.0, self.spec.noise_px, size=pixels.shape)
        frame = FeatureFrame(ids=ids, pixels=pixels, t_s=t_s)
        self.frames += 1
        if frame.count < MIN_FEATURE_POINTS:
            self.frames_without_features += 1
        self.last_image = gray
        self.last_frame = frame
        return frame

    def timing_ms(self) -> dict[str, float]:
        """Median and p99 of render and detect times over the recent frames (ms; NaN if none)."""
        out: dict[str, float] = {}
        for name, samples in (("render", self._render_ms), ("detect", self._detect_ms)):
            out[f"{name}_median_ms"], out[f"{name}_p99_ms"] = median_p99(samples)
        return out


# ------------------------------------------------------------------ pictures


# ------------------------------------------------------------------ benchmark

# Camera poses of the benchmark: the shipped scenarios' range (1.7-3 m, lateral offsets up to
# 0.7 m at 1.7 m, some yaw); (x, y, z) of p_co in m and the yaw of R_co in rad.
_BENCH_POSES = (
    ((0.0, 0.0, 1.7), 0.0),
    ((0.7, 0.0, 1.7), 0.4),
    ((0.0, -0.5, 2.0), -0.8),
    ((0.2, 0.2, 2.5), 1.6),
    ((0.0, 0.0, 3.0), 0.0),
)


def bench_camera(
    frames_per_pose: int = 40,
    resolutions: Sequence[tuple[int, int]] = ((160, 120), (320, 240)),
    layout: MarkerLayout | None = None,
) -> dict[str, dict[str, float]]:
    """Render and detect time per frame at each resolution over the benchmark poses.

    Returns ``{"WxH": {render_median_ms, render_p99_ms, detect_median_ms, detect_p99_ms,
    frames, points_median}}`` (points_median: median number of corners detected a frame).
    """
    if frames_per_pose < 1:
        raise ValueError(f"frames_per_pose={frames_per_pose}: must be >= 1")
    layout = layout or MarkerLayout()
    points = corner_points(layout)
    result: dict[str, dict[str, float]] = {}
    for width, height in resolutions:
        spec = RenderedCameraSpec(width=width, height=height)
        counts: list[int] = []
        render_ms: list[float] = []
        detect_ms: list[float] = []
        for p_co, yaw in _BENCH_POSES:
            g_co = make_pose(rotz(yaw), np.array(p_co))
            with QuadrotorWorld(QuadrotorSpec(), points, g_co) as world:
                source = RenderedFeatureSource(world, layout, spec, np.random.default_rng(0))
                source.capture(g_co, 0.0)  # first render allocates the renderer's buffers
                for _ in range(frames_per_pose):
                    counts.append(source.capture(g_co, 0.0).count)
                    render_ms.append(source.last_render_ms)
                    detect_ms.append(source.last_detect_ms)
        result[f"{width}x{height}"] = {
            "render_median_ms": float(np.median(render_ms)),
            "render_p99_ms": float(np.percentile(render_ms, 99)),
            "detect_median_ms": float(np.median(detect_ms)),
            "detect_p99_ms": float(np.percentile(detect_ms, 99)),
            "frames": float(len(counts)),
            "points_median": float(np.median(counts)),
        }
    return result
