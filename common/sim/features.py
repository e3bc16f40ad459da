"""Analytic feature source: projects the target's points through the true camera pose.

It stands where a rendered camera with marker detection will stand (same interface:
``capture(g_co_true, t_s) -> FeatureFrame``). Points behind the camera or outside the
image are not seen; Gaussian pixel noise (std ``noise_px``) is added to the rest.
"""

from __future__ import annotations

import numpy as np

from zenoh_teleop.common.math.geometry import Array
from zenoh_teleop.common.vision.camera import FeatureFrame, PinholeCamera


class AnalyticFeatureSource:
    """Pinhole projection of known target points with seeded pixel noise."""

    def __init__(
        self,
        camera: PinholeCamera,
        target_points_o: Array,
        noise_px: float,
        rng: np.random.Generator,
        observer_camera: PinholeCamera | None = None,
    ) -> None:
        self.true_camera = camera
        # what the observer is told (differs from the truth for calibration-error experiments)
        self.camera = observer_camera if observer_camera is not None else camera
        self.points_o = np.asarray(target_points_o, dtype=float)
        self.noise_px = float(noise_px)
        self._rng = rng

    def capture(self, g_co_true: Array, t_s: float) -> FeatureFrame:
        """Features of the visible points at time ``t_s``."""
        ids, pixels = self.true_camera.visible(g_co_true, self.points_o)
        if self.noise_px > 0.0 and ids.size:
            pixels = pixels + self._rng.normal(0.0, self.noise_px, size=pixels.shape)
        return FeatureFrame(ids=ids, pixels=pixels, t_s=t_s)
