"""Object pose EKF of paper B (Section 4.2): vision, contact normal and tip position fused.

Frames: world ``w`` = robot base frame "0"; object frame ``o``; the camera ``c`` is fixed in the
world at the (possibly miscalibrated) pose ``g_wc`` it is told, OpenCV axes. Units: m, s, rad,
pixels for image features, N for forces.

State ``w = [o (3); q (4); v (3); ω (3)]`` (13): object origin in the world, unit quaternion
``q_wo`` (scalar first, :mod:`common.quaternion`), linear velocity of the origin and angular
velocity of the object, both in world coordinates. Constant-velocity model over ``dt``:
``o += dt v``, ``q = exp(ω dt) ⊗ q`` (world-frame rate, left product), ``v, ω`` unchanged.
``Q`` (the paper's, per sample ``T_s``) is scaled by ``dt / T_s`` (velocity random walk).

Quaternion covariance: the 4-D quaternion is kept additive, as in the paper. Every measurement
model reads the rotation of ``q / |q|``, so its Jacobian w.r.t. ``q`` is tangent to the unit
sphere (``H_q q = 0``). After each prediction and update ``q`` is normalised and the covariance
is pushed through the normalisation's Jacobian ``(I - q qᵀ)/|q|``; the radial direction then has
zero variance (a rank-deficient 13x13 ``P``, rank ≤ 12). The update uses the Joseph form and
``P`` is symmetrised, so it stays symmetric PSD.

Measurements (one stacked update, any part optional):

* image features ``f_i = project(g_cw g_wo p_i)`` of the visible landmark ids (``R_f`` px² per
  coordinate); analytic Jacobian by the chain rule through the pinhole projection (as in
  :meth:`common.camera.PinholeCamera.image_jacobian`), zero on the velocities;
* contact normal ``n_h = h / |h|`` with ``h`` the force the object exerts on the robot's tip
  (world frame), predicted as ``R_wo n°`` with ``n°`` the outward unit normal of the surface in
  the object frame (pointing out of the material, towards the robot) — ``R_n`` per component;
* ``δ_hq = n_hᵀ p_q`` (eq. 15), ``p_q`` the tip position from direct kinematics. The tip lies on
  the plane ``n°ᵀ p° = c`` (``c`` = ``surface_offset_m``), so ``δ`` is predicted as
  ``δ̂ = n̂ᵀ o + c`` with ``n̂ = R_wo n°`` and Jacobian ``[n̂ᵀ, oᵀ ∂n̂/∂q]``, which equals eq. 18
  on the plane. Because ``δ`` is computed from the same ``n_h``, its error contains
  ``μ_nᵀ p_q``; we account for that correlation exactly by decorrelating the pair
  ``(n_h, δ)`` with ``δ' = δ - p_qᵀ n_h``, which leaves the constraint residual
  ``ν = n̂ᵀ (p_q - o) - c`` with Jacobian ``H_δ - p_qᵀ H_n`` and noise ``R_δ`` only (the Kalman
  update is invariant under this invertible change of measurement coordinates).

Non-finite measurements are counted and skipped; the state is never touched by them.
Pure numpy; no simulator, no clock, no prints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.camera import PinholeCamera
from common.geometry import Array, hat, inverse, make_pose
from common.quaternion import quat_from_matrix, quat_to_matrix

STATE_DIM = 13
POSE_DIM = 7  # measurements depend on [o; q] only
_I13 = np.eye(STATE_DIM)

# The paper's Q: only the velocities get process noise, (m/s)² and (rad/s)² per sample.
PAPER_PROCESS_NOISE: tuple[float, ...] = (0.0,) * 7 + (1e-8,) * 3 + (1e-9,) * 3


class PoseEkfSpecError(ValueError):
    """A :class:`PoseEkfSpec` field is out of its allowed range."""


class PoseEkfError(ValueError):
    """Invalid arguments to the filter (shapes, ids, time steps): a caller bug."""


def _check_range(name: str, value: float, lo: float, hi: float, lo_open: bool) -> None:
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise PoseEkfSpecError(
            f"{name}={value!r} is outside the allowed range {bracket}{lo}, {hi}]"
        )


@dataclass(frozen=True)
class PoseEkfSpec:
    """Tuning of the pose EKF; defaults are the paper's (Section 6.1)."""

    sample_time_s: float = 0.038  # camera period T_s (26 Hz)
    process_noise_diag: tuple[float, ...] = PAPER_PROCESS_NOISE  # Q per T_s, 13 entries
    feature_variance_px2: float = 2.5  # R_f per image coordinate
    normal_variance: float = 5e-4  # R_n per component of the unit normal
    delta_variance_m2: float = 1e-6  # R_δ
    initial_position_std_m: float = 0.05
    initial_orientation_std_rad: float = 0.1
    initial_velocity_std_m_s: float = 1e-3
    initial_angular_velocity_std_rad_s: float = 1e-3
    min_contact_force_n: float = 0.5  # below this |h| the normal is noise: contact skipped
    min_depth_m: float = 0.01  # predicted landmarks closer to the camera plane are skipped

    def __post_init__(self) -> None:
        _check_range("sample_time_s", self.sample_time_s, 0.0, 1.0, lo_open=True)
        if len(self.process_noise_diag) != STATE_DIM:
            raise PoseEkfSpecError(
                f"process_noise_diag has {len(self.process_noise_diag)} entries, "
                f"allowed: exactly {STATE_DIM}"
            )
        for i, q in enumerate(self.process_noise_diag):
            _check_range(f"process_noise_diag[{i}]", float(q), 0.0, 1.0, lo_open=False)
        _check_range("feature_variance_px2", self.feature_variance_px2, 0.0, 1e4, lo_open=True)
        _check_range("normal_variance", self.normal_variance, 0.0, 1.0, lo_open=True)
        _check_range("delta_variance_m2", self.delta_variance_m2, 0.0, 1.0, lo_open=True)
        _check_range("initial_position_std_m", self.initial_position_std_m, 0.0, 10.0, True)
        _check_range(
            "initial_orientation_std_rad", self.initial_orientation_std_rad, 0.0, math.pi, True
        )
        _check_range("initial_velocity_std_m_s", self.initial_velocity_std_m_s, 0.0, 10.0, True)
        _check_range(
            "initial_angular_velocity_std_rad_s",
            self.initial_angular_velocity_std_rad_s,
            0.0,
            10.0,
            lo_open=True,
        )
        _check_range("min_contact_force_n", self.min_contact_force_n, 0.0, 1e4, lo_open=False)
        _check_range("min_depth_m", self.min_depth_m, 0.0, 10.0, lo_open=True)

    def initial_covariance(self, q: Array) -> Array:
        """13x13 ``P_0`` for the unit quaternion ``q``: isotropic rotation std mapped to the
        quaternion's tangent, ``(σ²/4)(I - q qᵀ)`` (a rotation θ moves ``q`` by θ/2)."""
        P = np.zeros((STATE_DIM, STATE_DIM))
        P[0:3, 0:3] = np.eye(3) * self.initial_position_std_m**2
        q = np.asarray(q, dtype=float)
        P[3:7, 3:7] = 0.25 * self.initial_orientation_std_rad**2 * (np.eye(4) - np.outer(q, q))
        P[7:10, 7:10] = np.eye(3) * self.initial_velocity_std_m_s**2
        P[10:13, 10:13] = np.eye(3) * self.initial_angular_velocity_std_rad_s**2
        return P


@dataclass(frozen=True)
class ContactMeasurement:
    """Wrist force sensor and kinematics while in contact, world frame.

    ``force_w`` (3,) N: the force the object exerts on the tip (along the outward normal for a
    frictionless contact). ``tip_w`` (3,) m: tip position from the joint positions.
    """

    force_w: Array
    tip_w: Array


@dataclass(frozen=True)
class UpdateStats:
    """Diagnostics of one update: ``nis = νᵀ S⁻¹ ν`` over ``dof`` stacked measurement rows."""

    nis: float = 0.0
    dof: int = 0
    features_used: int = 0
    features_rejected: int = 0
    contact_used: bool = False
    contact_rejected: bool = False


def state_from_pose(
    g_wo: Array, velocity_w: Array | None = None, angular_velocity_w: Array | None = None
) -> Array:
    """13-vector state from a pose (4x4) and optional velocities (m/s, rad/s; zero if None)."""
    w = np.zeros(STATE_DIM)
    w[0:3] = g_wo[:3, 3]
    w[3:7] = quat_from_matrix(g_wo[:3, :3])
    if velocity_w is not None:
        w[7:10] = velocity_w
    if angular_velocity_w is not None:
        w[10:13] = angular_velocity_w
    return w


def pose_from_state(w: Array) -> Array:
    """4x4 ``g_wo`` of a state (the quaternion is normalised)."""
    return make_pose(quat_to_matrix(w[3:7]), w[0:3])


def _left_matrix(a: Array) -> Array:
    """``L(a)`` with ``a ⊗ q = L(a) q``."""
    w, x, y, z = (float(v) for v in a)
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def _right_matrix(q: Array) -> Array:
    """``R(q)`` with ``a ⊗ q = R(q) a``."""
    w, x, y, z = (float(v) for v in q)
    return np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])


def _exp_quat_and_jacobian(zeta: Array) -> tuple[Array, Array]:
    """``δq = quat(exp ζ)`` and ``∂δq/∂ζ`` (4x3), smooth through ζ = 0."""
    theta = math.sqrt(float(zeta @ zeta))
    if theta < 1e-2:
        # series: cancellation in the closed forms would cost digits here
        t2 = theta * theta
        k = 0.5 - t2 / 48.0 + t2 * t2 / 3840.0
        dk_over_theta = -1.0 / 24.0 + t2 / 960.0
    else:
        half = 0.5 * theta
        k = math.sin(half) / theta
        dk_over_theta = (0.5 * theta * math.cos(half) - math.sin(half)) / (theta**3)
    dq = np.array([math.cos(0.5 * theta), k * zeta[0], k * zeta[1], k * zeta[2]])
    J = np.empty((4, 3))
    J[0] = -0.5 * k * zeta
    J[1:] = k * np.eye(3) + dk_over_theta * np.outer(zeta, zeta)
    return dq, J


def process_model(w: Array, dt_s: float) -> tuple[Array, Array]:
    """Constant-velocity step: the next state (quaternion not renormalised) and ``F = ∂w'/∂w``."""
    q = w[3:7]
    dq, dq_dzeta = _exp_quat_and_jacobian(w[10:13] * dt_s)
    w_next = w.copy()
    w_next[0:3] += dt_s * w[7:10]
    L = _left_matrix(dq)
    w_next[3:7] = L @ q
    F = _I13.copy()
    F[0:3, 7:10] = dt_s * np.eye(3)
    F[3:7, 3:7] = L
    F[3:7, 10:13] = dt_s * (_right_matrix(q) @ dq_dzeta)
    return w_next, F


def _rotation_and_tangent(q: Array) -> tuple[Array, Array]:
    """``R(q/|q|)`` and ``G = 4 Eᵀ`` (3x4) mapping a quaternion step to the body rotation.

    A tangent step ``δq = E δθ`` rotates by the body vector ``δθ = G δq`` (``EᵀE = I/4``); ``G``
    annihilates the radial step ``q``, as the normalisation demands.
    """
    w, x, y, z = (float(v) for v in q / math.sqrt(float(q @ q)))
    R = quat_to_matrix(np.array([w, x, y, z]))
    G = np.array([[-x, w, z, -y], [-y, -z, w, x], [-z, y, -x, w]])
    G *= 2.0
    return R, G


def _cross_rows(p: Array, A: Array) -> Array:
    """``cross(p_i, a) = a @ -hat(p_i)`` for every row ``a`` of ``A[i]``; p (k, 3), A (k, r, 3)."""
    p0, p1, p2 = p[:, None, 0], p[:, None, 1], p[:, None, 2]
    a0, a1, a2 = A[..., 0], A[..., 1], A[..., 2]
    return np.stack([p1 * a2 - p2 * a1, p2 * a0 - p0 * a2, p0 * a1 - p1 * a0], axis=-1)


def _features7(
    R: Array, G: Array, o: Array, pts: Array, camera: PinholeCamera, g_cw: Array
) -> tuple[Array, Array]:
    """Features (2k,) and their Jacobian w.r.t. ``[o; q]`` (2k, 7)."""
    R_cw = g_cw[:3, :3]
    R_co = R_cw @ R
    pc = pts @ R_co.T + (R_cw @ o + g_cw[:3, 3])
    iz = 1.0 / pc[:, 2]
    xz, yz = pc[:, 0] * iz, pc[:, 1] * iz
    k = pts.shape[0]
    f = np.empty((k, 2))
    f[:, 0] = camera.fx * xz + camera.cx
    f[:, 1] = camera.fy * yz + camera.cy
    # ∂f/∂p_c R_cw: the derivative w.r.t. the object's origin in the world
    H_o = np.empty((k, 2, 3))
    H_o[:, 0] = (camera.fx * iz)[:, None] * (R_cw[0] - xz[:, None] * R_cw[2])
    H_o[:, 1] = (camera.fy * iz)[:, None] * (R_cw[1] - yz[:, None] * R_cw[2])
    # a body rotation δθ moves a point by R (δθ x p) = -R hat(p) δθ, i.e. H_o R (-hat p)
    H_theta = _cross_rows(pts, H_o @ R)
    H = np.empty((2 * k, POSE_DIM))
    H[:, 0:3] = H_o.reshape(2 * k, 3)
    H[:, 3:7] = H_theta.reshape(2 * k, 3) @ G
    return f.reshape(-1), H


def _normal7(R: Array, G: Array, normal_o: Array) -> tuple[Array, Array]:
    """``R n°`` (3,) and its Jacobian w.r.t. ``[o; q]`` (3, 7): ``[0, -R hat(n°) G]``."""
    H = np.zeros((3, POSE_DIM))
    H[:, 3:7] = -(R @ hat(normal_o)) @ G
    return R @ normal_o, H


def _pad13(H7: Array) -> Array:
    H = np.zeros((*H7.shape[:-1], STATE_DIM))
    H[..., :POSE_DIM] = H7
    return H


def feature_model(
    w: Array, landmarks_o: Array, camera: PinholeCamera, g_cw: Array
) -> tuple[Array, Array]:
    """Predicted features (2k,) px of the landmarks (k, 3) and their Jacobian (2k, 13)."""
    R, G = _rotation_and_tangent(w[3:7])
    f, H7 = _features7(R, G, w[0:3], np.asarray(landmarks_o, dtype=float), camera, g_cw)
    return f, _pad13(H7)


def normal_model(w: Array, normal_o: Array) -> tuple[Array, Array]:
    """Predicted contact normal ``R_wo n°`` (3,) and its Jacobian (3, 13), eq. 10 and 14."""
    R, G = _rotation_and_tangent(w[3:7])
    n, H7 = _normal7(R, G, normal_o)
    return n, _pad13(H7)


def _delta7(n_hat: Array, Hn7: Array, o: Array, offset_m: float) -> tuple[float, Array]:
    H = o @ Hn7
    H[0:3] = n_hat
    return float(n_hat @ o) + offset_m, H


def delta_model(w: Array, normal_o: Array, offset_m: float = 0.0) -> tuple[float, Array]:
    """Predicted ``δ_hq`` for a tip on the plane ``n°ᵀ p° = c``: ``n̂ᵀ o + c``, and (13,) Jacobian.

    Equals eq. 18 of the paper: the tip's component along the normal is the plane's offset.
    """
    R, G = _rotation_and_tangent(w[3:7])
    n_hat, Hn7 = _normal7(R, G, normal_o)
    d, H7 = _delta7(n_hat, Hn7, w[0:3], offset_m)
    return d, _pad13(H7)


def _residual7(
    n_hat: Array, Hn7: Array, o: Array, tip_w: Array, offset_m: float
) -> tuple[float, Array]:
    d, Hd7 = _delta7(n_hat, Hn7, o, offset_m)
    return d - float(tip_w @ n_hat), Hd7 - tip_w @ Hn7


def contact_residual_model(
    w: Array, normal_o: Array, tip_w: Array, offset_m: float = 0.0
) -> tuple[float, Array]:
    """Decorrelated δ: ``h(w) = c - n̂ᵀ (p_q - o)`` (measured value 0) and its (13,) Jacobian.

    ``δ' = δ - p_qᵀ n_h`` of the paper's pair; ``H = H_δ - p_qᵀ H_n``.
    """
    R, G = _rotation_and_tangent(w[3:7])
    n_hat, Hn7 = _normal7(R, G, normal_o)
    h, H7 = _residual7(n_hat, Hn7, w[0:3], np.asarray(tip_w, dtype=float), offset_m)
    return h, _pad13(H7)


def _normalize_quaternion(w: Array, P: Array) -> None:
    """Normalise ``q`` in place and push ``P`` through the normalisation's Jacobian."""
    q = w[3:7]
    norm = math.sqrt(float(q @ q))
    u = q / norm
    G = (np.eye(4) - np.outer(u, u)) / norm
    w[3:7] = u
    # P ← T P Tᵀ with T = I except the quaternion block G
    P[3:7, :] = G @ P[3:7, :]
    P[:, 3:7] = P[:, 3:7] @ G.T
    P += P.T
    P *= 0.5


@dataclass
class _Counters:
    features_rejected: int = 0
    contacts_rejected: int = 0
    updates_rejected: int = 0


class ObjectPoseEkf:
    """EKF on the 13-vector state; ``predict`` once per sample, ``update`` with what arrived.

    ``landmarks_o`` (n, 3) m: landmark points in the object frame, indexed by feature ids.
    ``surface_normal_o`` (3,): outward normal of the contacted plane ``n°ᵀ p° = surface_offset_m``
    (normalised here). ``g_wc``: the camera pose the filter believes. ``x0``: initial state (13,)
    (see :func:`state_from_pose`); ``P_0`` from :meth:`PoseEkfSpec.initial_covariance`.
    """

    def __init__(
        self,
        spec: PoseEkfSpec,
        landmarks_o: Array,
        surface_normal_o: Array,
        camera: PinholeCamera,
        g_wc: Array,
        x0: Array,
        *,
        surface_offset_m: float = 0.0,
    ) -> None:
        lm = np.array(landmarks_o, dtype=float)
        if lm.ndim != 2 or lm.shape[1] != 3 or lm.shape[0] < 1 or not np.all(np.isfinite(lm)):
            raise PoseEkfError(f"landmarks_o must be finite (n>=1, 3), got shape {lm.shape}")
        n = np.array(surface_normal_o, dtype=float).reshape(-1)
        if n.size != 3 or not np.all(np.isfinite(n)) or not np.linalg.norm(n) > 1e-9:
            raise PoseEkfError(f"surface_normal_o must be a finite non-zero 3-vector, got {n}")
        g = np.array(g_wc, dtype=float)
        if g.shape != (4, 4) or not np.all(np.isfinite(g)):
            raise PoseEkfError(f"g_wc must be a finite 4x4 pose, got shape {g.shape}")
        w0 = np.array(x0, dtype=float).reshape(-1)
        if w0.size != STATE_DIM or not np.all(np.isfinite(w0)) or not np.linalg.norm(w0[3:7]):
            raise PoseEkfError(f"x0 must be a finite {STATE_DIM}-vector with a non-zero quaternion")
        if not math.isfinite(surface_offset_m):
            raise PoseEkfError(f"surface_offset_m={surface_offset_m!r} must be finite")
        w0[3:7] /= np.linalg.norm(w0[3:7])
        self.spec = spec
        self.camera = camera
        self.landmarks_o = lm
        self.surface_normal_o = n / np.linalg.norm(n)
        self.surface_offset_m = float(surface_offset_m)
        self.g_wc = g
        self._g_cw = inverse(g)
        self._w = w0
        self._P = spec.initial_covariance(w0[3:7])
        self._q_noise = np.asarray(spec.process_noise_diag, dtype=float)
        self._stats = UpdateStats()
        self._counters = _Counters()

    # -- read-only views ------------------------------------------------------------------
    @property
    def state(self) -> Array:
        """Copy of the 13-vector state."""
        return self._w.copy()

    @property
    def pose(self) -> Array:
        """Estimated ``g_wo`` (4x4)."""
        return pose_from_state(self._w)

    @property
    def covariance(self) -> Array:
        """Copy of the 13x13 covariance (rank ≤ 12: no variance along ``q`` itself)."""
        return self._P.copy()

    @property
    def innovation_stats(self) -> UpdateStats:
        """Diagnostics of the last update."""
        return self._stats

    @property
    def rejected_features(self) -> int:
        """Feature points skipped so far (non-finite pixels or predicted behind the camera)."""
        return self._counters.features_rejected

    @property
    def rejected_contacts(self) -> int:
        """Contact measurements skipped so far (non-finite, or ``|h|`` below the minimum)."""
        return self._counters.contacts_rejected

    @property
    def rejected_updates(self) -> int:
        """Whole updates dropped because the innovation covariance or result was not finite."""
        return self._counters.updates_rejected

    def surface_plane(self) -> tuple[Array, float]:
        """Estimated plane in the world: unit normal ``n`` (3,), offset ``d`` (m), ``nᵀp = d``."""
        n, _ = normal_model(self._w, self.surface_normal_o)
        return n, float(n @ self._w[0:3]) + self.surface_offset_m

    # -- filter steps ---------------------------------------------------------------------
    def predict(self, dt_s: float | None = None) -> None:
        """Propagate by ``dt_s`` seconds (default ``T_s``); ``Q`` scales with ``dt_s / T_s``."""
        dt = self.spec.sample_time_s if dt_s is None else float(dt_s)
        if not (math.isfinite(dt) and 0.0 <= dt <= 10.0):
            raise PoseEkfError(f"dt_s={dt_s!r} is outside the allowed range [0, 10] s")
        w_next, F = process_model(self._w, dt)
        P = F @ self._P @ F.T
        P.flat[:: STATE_DIM + 1] += self._q_noise * (dt / self.spec.sample_time_s)
        _normalize_quaternion(w_next, P)
        self._w, self._P = w_next, P

    def update(
        self,
        features_px: Array | None = None,
        ids: Sequence[int] | NDArray[np.integer[Any]] | None = None,
        contact: ContactMeasurement | None = None,
    ) -> UpdateStats:
        """Fuse the visible features (k, 2) px of landmark ``ids`` (k,) and, in contact, the
        force/kinematics measurement. Non-finite parts are skipped and counted."""
        blocks_nu: list[Array] = []
        blocks_H: list[Array] = []
        blocks_r: list[Array] = []
        used, rejected = 0, 0
        R, G = _rotation_and_tangent(self._w[3:7])  # one linearisation point for all parts
        if features_px is not None and ids is not None:
            nu, H, used, rejected = self._feature_rows(R, G, features_px, ids)
            if used:
                blocks_nu.append(nu)
                blocks_H.append(H)
                blocks_r.append(np.full(nu.size, self.spec.feature_variance_px2))
        contact_used = contact_rejected = False
        if contact is not None:
            rows = self._contact_rows(R, G, contact)
            if rows is None:
                contact_rejected = True
                self._counters.contacts_rejected += 1
            else:
                contact_used = True
                blocks_nu.append(rows[0])
                blocks_H.append(rows[1])
                blocks_r.append(
                    np.array([self.spec.normal_variance] * 3 + [self.spec.delta_variance_m2])
                )
        self._counters.features_rejected += rejected
        nis = 0.0
        dof = 0
        if blocks_nu:
            nu = np.concatenate(blocks_nu)
            H7 = np.concatenate(blocks_H)
            r = np.concatenate(blocks_r)
            result = self._apply(nu, H7, r)
            if result is None:
                self._counters.updates_rejected += 1
                used, contact_used = 0, False
            else:
                nis, dof = result, nu.size
        self._stats = UpdateStats(
            nis=nis,
            dof=dof,
            features_used=used,
            features_rejected=rejected,
            contact_used=contact_used,
            contact_rejected=contact_rejected,
        )
        return self._stats

    # -- internals ------------------------------------------------------------------------
    def _feature_rows(
        self, R: Array, G: Array, features_px: Array, ids: Sequence[int] | NDArray[np.integer[Any]]
    ) -> tuple[Array, Array, int, int]:
        px = np.asarray(features_px, dtype=float)
        idx = np.asarray(ids).reshape(-1)
        if px.ndim != 2 or px.shape[1] != 2 or px.shape[0] != idx.size:
            raise PoseEkfError(
                f"features_px must be (k, 2) matching ids ({idx.size},), got {px.shape}"
            )
        if idx.size and (
            not np.issubdtype(idx.dtype, np.integer)
            or idx.min() < 0
            or idx.max() >= self.landmarks_o.shape[0]
        ):
            raise PoseEkfError(
                f"ids must be integers in [0, {self.landmarks_o.shape[0]}), got {idx}"
            )
        finite = np.isfinite(px).all(axis=1)
        pts = self.landmarks_o[idx]
        # points predicted behind the camera would give a meaningless linearisation
        depth = pts @ (self._g_cw[2, :3] @ R) + (
            self._g_cw[2, :3] @ self._w[0:3] + self._g_cw[2, 3]
        )
        keep = finite & (depth > self.spec.min_depth_m)
        rejected = int(idx.size - np.count_nonzero(keep))
        if not keep.any():
            return np.empty(0), np.empty((0, POSE_DIM)), 0, rejected
        f, H = _features7(R, G, self._w[0:3], pts[keep], self.camera, self._g_cw)
        return px[keep].reshape(-1) - f, H, int(np.count_nonzero(keep)), rejected

    def _contact_rows(
        self, R: Array, G: Array, contact: ContactMeasurement
    ) -> tuple[Array, Array] | None:
        h = np.asarray(contact.force_w, dtype=float).reshape(-1)
        p = np.asarray(contact.tip_w, dtype=float).reshape(-1)
        if h.size != 3 or p.size != 3:
            raise PoseEkfError(
                f"contact force_w and tip_w must be 3-vectors, got {h.size}, {p.size}"
            )
        # a sum is non-finite iff some entry is (inf - inf is nan)
        if not math.isfinite(float(h.sum()) + float(p.sum())):
            return None
        h_norm = math.sqrt(float(h @ h))
        if not h_norm > max(self.spec.min_contact_force_n, 1e-12):
            return None
        n_pred, Hn = _normal7(R, G, self.surface_normal_o)
        c_pred, Hc = _residual7(n_pred, Hn, self._w[0:3], p, self.surface_offset_m)
        nu = np.empty(4)
        nu[0:3] = h / h_norm - n_pred
        nu[3] = 0.0 - c_pred  # the decorrelated δ' is identically zero
        H = np.empty((4, POSE_DIM))
        H[0:3] = Hn
        H[3] = Hc
        return nu, H

    def _apply(self, nu: Array, H7: Array, r: Array) -> float | None:
        """Joseph-form update with a Jacobian that is zero on the velocities; returns the NIS."""
        P = self._P
        PHt = P[:, :POSE_DIM] @ H7.T  # (13, m)
        S = H7 @ PHt[:POSE_DIM]
        S.flat[:: r.size + 1] += r
        try:
            sol = np.linalg.solve(S, np.column_stack([PHt.T, nu]))
        except np.linalg.LinAlgError:
            return None
        K = sol[:, :STATE_DIM].T  # S symmetric: K = P Hᵀ S⁻¹
        nis = float(nu @ sol[:, STATE_DIM])
        w = self._w + K @ nu
        IKH = _I13.copy()
        IKH[:, :POSE_DIM] -= K @ H7
        P_new = IKH @ P @ IKH.T + (K * r) @ K.T
        if not math.isfinite(nis + float(w.sum()) + float(P_new.sum())):
            return None
        if not float(w[3:7] @ w[3:7]) > 1e-18:
            return None
        _normalize_quaternion(w, P_new)
        self._w, self._P = w, P_new
        return nis
