"""Pinhole camera model: projection of target points and the observer's image Jacobian.

Frames follow :mod:`common.math.geometry`: ``g_co`` maps object-frame points into the OpenCV
camera frame (x right, y down, z forward). Pixels are ``u = fx x/z + cx``, ``v = fy y/z + cy``.
The feature vector of n points is ``[u_1, v_1, ..., u_n, v_n]`` (2n entries, px).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from zenoh_teleop.common.math.geometry import Array


@dataclass(frozen=True)
class FeatureFrame:
    """Image features of one camera frame.

    ``ids`` (k,) index the target's points (a visible subset, in any order); ``pixels`` (k, 2)
    are their measured pixel coordinates; ``t_s`` is the capture time (s, the node's clock).
    """

    ids: np.ndarray
    pixels: np.ndarray
    t_s: float

    @property
    def count(self) -> int:
        return int(self.ids.size)


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics: focal lengths ``fx, fy`` and principal point ``cx, cy`` in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def points_in_camera(self, g_co: Array, points_o: Array) -> Array:
        """Object-frame points (n, 3) expressed in the camera frame (n, 3), m."""
        return points_o @ g_co[:3, :3].T + g_co[:3, 3]

    def project(self, g_co: Array, points_o: Array) -> Array:
        """Pixel coordinates (n, 2) of object-frame points (n, 3) seen through ``g_co``."""
        return self._pixels(self.points_in_camera(g_co, points_o))

    def _pixels(self, pc: Array) -> Array:
        """Pinhole projection (n, 2) of camera-frame points (n, 3)."""
        z = pc[:, 2]
        uv = np.empty((pc.shape[0], 2))
        uv[:, 0] = self.fx * pc[:, 0] / z + self.cx
        uv[:, 1] = self.fy * pc[:, 1] / z + self.cy
        return uv

    def visible(
        self, g_co: Array, points_o: Array, min_depth_m: float = 0.05
    ) -> tuple[NDArray[np.intp], Array]:
        """Indices of the points in front of the camera and inside the image (as
        :meth:`in_view`), and their pixel coordinates (as :meth:`project`)."""
        ok, u, v = self._image_coordinates(self.points_in_camera(g_co, points_o), min_depth_m)
        ids = np.flatnonzero(ok)
        return ids, np.column_stack((u[ids], v[ids]))

    def features(self, g_co: Array, points_o: Array) -> Array:
        """Feature vector (2n,) of paper A, in pixels."""
        return self.project(g_co, points_o).reshape(-1)

    def in_view(self, g_co: Array, points_o: Array, min_depth_m: float = 0.05) -> NDArray[np.bool_]:
        """Boolean mask (n,) of points in front of the camera and inside the image."""
        return self._image_coordinates(self.points_in_camera(g_co, points_o), min_depth_m)[0]

    def _image_coordinates(
        self, pc: Array, min_depth_m: float
    ) -> tuple[NDArray[np.bool_], Array, Array]:
        """Mask (n,) of camera-frame points (n, 3) in front of the camera and inside the
        image, and every point's pixel coordinates u, v (those behind it projected at z = 1)."""
        z = pc[:, 2]
        ok = z > min_depth_m
        safe_z = np.where(ok, z, 1.0)
        u = self.fx * pc[:, 0] / safe_z + self.cx
        v = self.fy * pc[:, 1] / safe_z + self.cy
        ok &= (u >= 0) & (u <= self.width - 1) & (v >= 0) & (v <= self.height - 1)
        return ok, u, v

    def image_jacobian(self, g_co: Array, points_o: Array) -> Array:
        """Jacobian (2n, 6) of the features w.r.t. the observer's pose error ``e_e = [p; r]``.

        With ``g_co = ḡ_co exp(ê_e)`` and ``e_e`` small, each point moves in the camera
        frame by ``R̄ (p - p̂_o r)``; the chain rule through the pinhole projection gives
        ``J_i = ∂f_i/∂p_c · R̄ [I, -hat(p_oi)]`` (paper A, eq. 4).
        """
        return self.features_and_jacobian(g_co, points_o)[1]

    def features_and_jacobian(self, g_co: Array, points_o: Array) -> tuple[Array, Array]:
        """:meth:`features` (2n,) and :meth:`image_jacobian` (2n, 6), the points transformed
        once."""
        R = g_co[:3, :3]
        pc = self.points_in_camera(g_co, points_o)
        n = points_o.shape[0]
        inv_z = 1.0 / pc[:, 2]
        # ∂(u, v)/∂p_c for every point: (n, 2, 3)
        dproj = np.zeros((n, 2, 3))
        dproj[:, 0, 0] = self.fx * inv_z
        dproj[:, 0, 2] = -self.fx * pc[:, 0] * inv_z * inv_z
        dproj[:, 1, 1] = self.fy * inv_z
        dproj[:, 1, 2] = -self.fy * pc[:, 1] * inv_z * inv_z
        A = dproj @ R  # (n, 2, 3): derivative w.r.t. translation error
        # derivative w.r.t. rotation error r: A @ (-hat(p_o)) = cross(p_o, A_row) per row
        J = np.empty((n, 2, 6))
        J[:, :, :3] = A
        px, py, pz = (points_o[:, k : k + 1] for k in range(3))  # (n, 1) each
        ax, ay, az = A[:, :, 0], A[:, :, 1], A[:, :, 2]  # (n, 2) each
        J[:, :, 3] = py * az - pz * ay  # row a: a @ -hat(p) == cross(p, a)
        J[:, :, 4] = pz * ax - px * az
        J[:, :, 5] = px * ay - py * ax
        return self._pixels(pc).reshape(-1), J.reshape(2 * n, 6)

    def with_calibration_error(
        self, focal_rel: float, principal_px: tuple[float, float] = (0.0, 0.0)
    ) -> PinholeCamera:
        """Intrinsics as a miscalibrated observer believes them: focal lengths scaled by
        ``1 + focal_rel``, principal point shifted by ``principal_px`` (du, dv)."""
        scale = 1.0 + focal_rel
        return PinholeCamera(
            fx=self.fx * scale,
            fy=self.fy * scale,
            cx=self.cx + principal_px[0],
            cy=self.cy + principal_px[1],
            width=self.width,
            height=self.height,
        )

    @staticmethod
    def from_fov(width: int, height: int, vertical_fov_deg: float) -> PinholeCamera:
        """Square-pixel camera with the given vertical field of view, centred principal point."""
        fy = 0.5 * height / np.tan(np.radians(vertical_fov_deg) / 2.0)
        return PinholeCamera(
            fx=float(fy), fy=float(fy), cx=width / 2.0, cy=height / 2.0, width=width, height=height
        )
