"""Visual motion observer (paper A, eqs. 3-8), integrated on SE(3).

The observer keeps an estimate ``ḡ_co`` of the target's pose in the camera frame. It is
driven by the camera's measured body velocity ``V^b_wc = [v; ω]`` (odometry/IMU, camera
frame) and corrected by image features; it never sees the true pose.

Continuous time (eq. 5): ``V̄^b_co = -Ad(ḡ_co⁻¹) V^b_wc + K_e e_e`` with the estimation
error ``e_e = J†(ḡ_co) (f - f̄)`` (eq. 4) measured from features ``f`` and predicted
features ``f̄``.

Discretisation (documented choice): features arrive at the camera rate (30 Hz) while the
observer runs at the control rate. At a frame, ``e_e`` is measured; between frames, the
correction velocity ``K_e e`` is applied while the error it removes is propagated,
``e ← exp(-K_e dt) e``. The error thus decays exactly as ``exp(-K_e t)`` whatever the frame
and control rates, so the paper's gain keeps its meaning and the update is stable for any
``K_e·T`` (the naive Euler step needs ``K_e·T < 2``). The pose part is exact too:
``ḡ ← exp(-V̂_wc dt) ḡ exp(ĉ)``, because the left (motion) and right (correction) flows of
``dḡ/dt = -V̂_wc ḡ + ḡ ĉ`` commute.
"""

from __future__ import annotations

import math
from itertools import repeat
from operator import mul
from typing import NamedTuple

import numpy as np

from zenoh_teleop.common.math.geometry import (
    Array,
    Floats,
    RigidMotion,
    Vec3,
    compose_rt,
    inverse,
    rt_matrix,
    rt_of,
    se3_exp_rt,
    so3_log,
    so3_log_rows,
)
from zenoh_teleop.common.vision.camera import FeatureFrame, PinholeCamera


class ObserverEstimate(NamedTuple):
    """What the observer tells the controller, all in the camera frame.

    ``p_co`` (m) and ``zeta_co`` (rad) describe ``ḡ_co`` (the observer's ``g_co``); ``v``
    (m/s) and ``omega`` (rad/s) are the camera body velocity recovered from the estimate's
    rate (eqs. 18-19, 53); three floats each.
    """

    p_co: Vec3
    zeta_co: Vec3
    v: Vec3
    omega: Vec3


class VisualMotionObserver:
    """Estimate of ``g_co`` from image features and the camera's body velocity."""

    def __init__(
        self,
        camera: PinholeCamera,
        target_points_o: Array,
        gain: Array,
        g_co_initial: Array,
        min_points: int = 4,
    ) -> None:
        self.camera = camera
        self.points_o = np.asarray(target_points_o, dtype=float)
        self.gain = np.asarray(gain, dtype=float).reshape(6)
        self.min_points = int(min_points)
        self._motion: RigidMotion = rt_of(np.asarray(g_co_initial, dtype=float))  # ḡ_co
        self._g_co: Array | None = None  # its 4x4 matrix, built when asked for
        # remaining estimation error e_e (six floats), predicted between frames
        self.error: list[float] = [0.0] * 6
        self.frames = 0
        self.frames_without_features = 0
        self.last_frame_ok = False
        self._gain = self.gain.tolist()
        self._correction_velocity = [0.0] * 6  # K_e e at the latest step (1/s units)
        self._decay_dt_s, self._decay = math.nan, [1.0] * 6  # exp(-K_e dt) of the last dt
        self._removed = [0.0] * 6  # 1 - exp(-K_e dt)

    def correct(self, frame: FeatureFrame) -> bool:
        """Measure ``e_e`` from a frame (eq. 4). Returns False if it had too few points.

        With too few points the observer keeps predicting from velocity alone and the
        previous error is dropped, so no stale correction is applied.
        """
        self.frames += 1
        if frame.ids.size < self.min_points:
            self.frames_without_features += 1
            self.last_frame_ok = False
            self.error = [0.0] * 6
            return False
        pts = self.points_o[frame.ids]
        predicted, J = self.camera.features_and_jacobian(self.g_co, pts)
        residual = frame.pixels.reshape(-1) - predicted
        # least squares through the normal equations: J has full column rank for >= 4
        # non-degenerate points, and a 6x6 solve is far cheaper than an SVD at 30 Hz
        JtJ = J.T @ J
        try:
            self.error = np.linalg.solve(JtJ, J.T @ residual).tolist()
        except np.linalg.LinAlgError:
            self.error = np.linalg.lstsq(J, residual, rcond=None)[0].tolist()
        self.last_frame_ok = True
        return True

    @property
    def g_co(self) -> Array:
        """``ḡ_co`` (4x4, read-only copy semantics: assign a new pose to change it)."""
        g = self._g_co
        if g is None:
            g = self._g_co = rt_matrix(self._motion)
            g.flags.writeable = False
        return g

    @g_co.setter
    def g_co(self, g: Array) -> None:
        self._motion = rt_of(g)
        self._g_co = None

    def predict(self, V_wc: Floats, dt_s: float) -> None:
        """Advance the estimate by ``dt_s`` with the camera body velocity ``V_wc = [v; ω]``
        (six floats, m/s and rad/s)."""
        if dt_s != self._decay_dt_s:  # the control period is fixed: one exp per run
            decay = np.exp(-self.gain * dt_s).tolist()
            self._decay_dt_s, self._decay = dt_s, decay
            self._removed = [1.0 - k for k in decay]
        error = self.error
        # elementwise products through map(mul, ...): C-level loops, cheaper than a
        # comprehension's bytecode on six floats
        # ∫ K_e e dt over the step, K_e e now, and the error propagated: e <- exp(-K_e dt) e
        correction = se3_exp_rt(tuple(map(mul, self._removed, error)))
        self._correction_velocity = list(map(mul, self._gain, error))
        self.error = list(map(mul, self._decay, error))
        motion = se3_exp_rt(tuple(map(mul, V_wc, repeat(-dt_s, 6))))  # -V dt
        self._motion = compose_rt(compose_rt(motion, self._motion), correction)
        self._g_co = None

    def estimate(self, V_wc: Floats) -> ObserverEstimate:
        """Current estimate, with the camera velocity recovered from ``dḡ_co/dt``.

        ``V̄^b_co = -Ad(ḡ⁻¹) V_wc + K_e e``; the camera velocity that explains it is
        ``-Ad(ḡ) V̄^b_co = V_wc - Ad(ḡ) K_e e`` (eq. 53 rewritten with the exact rate).
        """
        (row0, row1, row2), (p0, p1, p2) = self._motion
        c = self._correction_velocity
        # Ad(ḡ) [c_v; c_ω] = [R c_v + p × R c_ω; R c_ω]
        w0 = row0[0] * c[3] + row0[1] * c[4] + row0[2] * c[5]
        w1 = row1[0] * c[3] + row1[1] * c[4] + row1[2] * c[5]
        w2 = row2[0] * c[3] + row2[1] * c[4] + row2[2] * c[5]
        l0 = row0[0] * c[0] + row0[1] * c[1] + row0[2] * c[2] + (p1 * w2 - p2 * w1)
        l1 = row1[0] * c[0] + row1[1] * c[1] + row1[2] * c[2] + (p2 * w0 - p0 * w2)
        l2 = row2[0] * c[0] + row2[1] * c[1] + row2[2] * c[2] + (p0 * w1 - p1 * w0)
        V = V_wc
        return ObserverEstimate(  # p_co, zeta_co, v, omega
            (p0, p1, p2),
            so3_log_rows(row0, row1, row2),
            (V[0] - l0, V[1] - l1, V[2] - l2),
            (V[3] - w0, V[4] - w1, V[5] - w2),
        )

    def error_to(self, g_co_true: Array) -> tuple[float, float]:
        """Estimation error against a ground truth (for tests and telemetry only): m, rad."""
        g_ee = inverse(self.g_co) @ g_co_true
        return float(np.linalg.norm(g_ee[:3, 3])), float(np.linalg.norm(so3_log(g_ee[:3, :3])))
