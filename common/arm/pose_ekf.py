"""Object pose EKF of paper B (Section 4.2): vision, contact normal and tip position fused.

Frames: world ``w`` = robot base frame "0"; object frame ``o``; the camera ``c`` is fixed in the
world at the (possibly miscalibrated) pose ``g_wc`` it is told, OpenCV axes. Units: m, s, rad,
pixels for image features, N for forces.

State ``w = [o (3); q (4); v (3); ω (3)]`` (13): object origin in the world, unit quaternion
``q_wo`` (scalar first, :mod:`common.math.quaternion`), linear velocity of the origin and angular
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
  :meth:`zenoh_teleop.common.vision.camera.PinholeCamera.image_jacobian`), zero on the velocities;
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
Cost (the filter runs inside a 1 kHz control loop, so a frame's work must fit in a fraction
of a millisecond): the normalisation's Jacobian is folded into the prediction's and the Joseph
update's products instead of a pass of its own; the landmarks' predictions and Jacobians come
from one product with a 4x24 "feature map" (:func:`_feature_map`), built on floats; ``S`` is
solved by Cholesky through LAPACK directly. :meth:`ObjectPoseEkf.prepare` computes the next
prediction and that linearisation ahead of time (a control loop calls it the tick before a
frame) without changing the filter; the results are bit-for-bit those without it.

numpy and SciPy's LAPACK wrappers; no simulator, no clock, no prints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.checks import in_range, range_text
from zenoh_teleop.common.math.geometry import Array, inverse, make_pose
from zenoh_teleop.common.math.quaternion import (
    Quat,
    Vec3,
    quat_from_matrix,
    quat_multiply_tuple,
    quat_rotation_tuple,
    quat_to_matrix,
)
from zenoh_teleop.common.vision.camera import PinholeCamera

Floats = tuple[float, ...]  # a small matrix, row-major, on floats

STATE_DIM = 13
POSE_DIM = 7  # measurements depend on [o; q] only
_SAME_DT_S = 1e-12  # a prepared prediction serves a predict() whose step is this close
_I13 = np.eye(STATE_DIM)

# The paper's Q: only the velocities get process noise, (m/s)² and (rad/s)² per sample.
PAPER_PROCESS_NOISE: tuple[float, ...] = (0.0,) * 7 + (1e-8,) * 3 + (1e-9,) * 3


class PoseEkfSpecError(ConfigError):
    """A :class:`PoseEkfSpec` field is out of its allowed range."""


class PoseEkfError(ValueError):
    """Invalid arguments to the filter (shapes, ids, time steps): a caller bug."""


def _check_range(name: str, value: float, lo: float, hi: float, lo_open: bool) -> None:
    if not in_range(value, lo, hi, lo_open):
        raise PoseEkfSpecError(
            f"{name}={value!r} is outside the allowed range {range_text(lo, hi, lo_open)}"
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


def _exp_quat_and_jacobian_tuple(
    zx: float, zy: float, zz: float
) -> tuple[Quat, tuple[Quat, Quat, Quat]]:
    """:func:`_exp_quat_and_jacobian` on floats: ``δq`` and the three columns of ``∂δq/∂ζ``."""
    theta = math.sqrt(zx * zx + zy * zy + zz * zz)
    if theta < 1e-2:
        t2 = theta * theta
        k = 0.5 - t2 / 48.0 + t2 * t2 / 3840.0
        dk = -1.0 / 24.0 + t2 / 960.0
    else:
        half = 0.5 * theta
        k = math.sin(half) / theta
        dk = (0.5 * theta * math.cos(half) - math.sin(half)) / (theta**3)
    dq = (math.cos(0.5 * theta), k * zx, k * zy, k * zz)
    h = -0.5 * k
    columns = (
        (h * zx, k + dk * (zx * zx), dk * (zy * zx), dk * (zz * zx)),
        (h * zy, dk * (zx * zy), k + dk * (zy * zy), dk * (zz * zy)),
        (h * zz, dk * (zx * zz), dk * (zy * zz), k + dk * (zz * zz)),
    )
    return dq, columns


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


def _normalisation(q: Sequence[float]) -> tuple[Quat, Array]:
    """``q / |q|`` and the normalisation's Jacobian ``(I - u uᵀ) / |q|`` (4x4)."""
    w, x, y, z = q
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    u = (w / norm, x / norm, y / norm, z / norm)
    T = np.array([[(i == j) - a * b for j, b in enumerate(u)] for i, a in enumerate(u)])
    T /= norm
    return u, T


def _frame_tuple(q: Sequence[float]) -> tuple[Floats, Floats]:
    """``R(q/|q|)`` and ``G = 4 Eᵀ`` (:func:`_rotation_and_tangent`) as row-major floats."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    G = (-x, w, z, -y, -y, -z, w, x, -z, y, -x, w)
    return quat_rotation_tuple((w, x, y, z)), tuple(2.0 * v for v in G)


def _rotation_and_tangent(q: Array) -> tuple[Array, Array]:
    """``R(q/|q|)`` and ``G = 4 Eᵀ`` (3x4) mapping a quaternion step to the body rotation.

    A tangent step ``δq = E δθ`` rotates by the body vector ``δθ = G δq`` (``EᵀE = I/4``); ``G``
    annihilates the radial step ``q``, as the normalisation demands.
    """
    R, G = _frame_tuple(q.tolist())
    return np.array(R).reshape(3, 3), np.array(G).reshape(3, 4)


def _feature_map(R: Floats, G: Floats, o: Sequence[float], g_cw: Array) -> Array:
    """``W`` (4, 24) with ``[1, pᵀ] W = [p_cᵀ, vec(D)ᵀ]`` for a landmark ``p`` (object frame):
    its camera-frame position ``p_c = R_co p + t_co`` and ``D = ∂p_c/∂[o; q]`` (3x7, row-major).

    A body rotation δθ moves the point by ``R (δθ × p) = -R hat(p) δθ``, so
    ``D = [R_cw, -R_co hat(p) G]``: affine in ``p``, hence one product serves all landmarks.
    Row ``k`` of ``-R_co hat(e_k) G`` is ``R_co[r] × G[:, j]`` for entry ``(r, j)``. Built on
    floats with one array allocation (it runs at the camera rate inside the 1 kHz loop).
    """
    (c00, c01, c02, tx), (c10, c11, c12, ty), (c20, c21, c22, tz), _ = g_cw.tolist()
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    ox, oy, oz = o
    # R_co = R_cw R, t_co = R_cw o + t_cw
    a00 = c00 * r00 + c01 * r10 + c02 * r20
    a01 = c00 * r01 + c01 * r11 + c02 * r21
    a02 = c00 * r02 + c01 * r12 + c02 * r22
    a10 = c10 * r00 + c11 * r10 + c12 * r20
    a11 = c10 * r01 + c11 * r11 + c12 * r21
    a12 = c10 * r02 + c11 * r12 + c12 * r22
    a20 = c20 * r00 + c21 * r10 + c22 * r20
    a21 = c20 * r01 + c21 * r11 + c22 * r21
    a22 = c20 * r02 + c21 * r12 + c22 * r22
    rows_co = ((a00, a01, a02), (a10, a11, a12), (a20, a21, a22))
    cols_g = tuple(zip(G[0:4], G[4:8], G[8:12], strict=True))  # the 4 columns of G
    W0 = [
        c00 * ox + c01 * oy + c02 * oz + tx,
        c10 * ox + c11 * oy + c12 * oz + ty,
        c20 * ox + c21 * oy + c22 * oz + tz,
        c00, c01, c02, 0.0, 0.0, 0.0, 0.0,
        c10, c11, c12, 0.0, 0.0, 0.0, 0.0,
        c20, c21, c22, 0.0, 0.0, 0.0, 0.0,
    ]  # fmt: skip
    Wk: list[list[float]] = [[a00, a10, a20], [a01, a11, a21], [a02, a12, a22]]  # R_coᵀ rows
    for x0, x1, x2 in rows_co:
        crosses = [
            (x1 * g2 - x2 * g1, x2 * g0 - x0 * g2, x0 * g1 - x1 * g0) for g0, g1, g2 in cols_g
        ]
        for k in range(3):
            Wk[k] += [0.0, 0.0, 0.0, *(c[k] for c in crosses)]
    return np.array([W0, *Wk])


def _project(rows: Array, camera: PinholeCamera) -> tuple[Array, Array]:
    """Features (2k,) px and their Jacobian w.r.t. ``[o; q]`` (2k, 7) from the rows
    ``[p_c, vec(D)]`` (k, 24) of :func:`_feature_map`."""
    k = rows.shape[0]
    iz = 1.0 / rows[:, 2]
    xz, yz = rows[:, 0] * iz, rows[:, 1] * iz
    f = np.empty((k, 2))
    f[:, 0] = camera.fx * xz + camera.cx
    f[:, 1] = camera.fy * yz + camera.cy
    D = rows[:, 3:].reshape(k, 3, POSE_DIM)
    # the pinhole's ∂f/∂p_c rows applied to D
    H = np.empty((k, 2, POSE_DIM))
    H[:, 0] = (camera.fx * iz)[:, None] * (D[:, 0] - xz[:, None] * D[:, 2])
    H[:, 1] = (camera.fy * iz)[:, None] * (D[:, 1] - yz[:, None] * D[:, 2])
    return f.reshape(-1), H.reshape(2 * k, POSE_DIM)


def _features7(
    R: Array, G: Array, o: Array, pts: Array, camera: PinholeCamera, g_cw: Array
) -> tuple[Array, Array]:
    """Features (2k,) and their Jacobian w.r.t. ``[o; q]`` (2k, 7)."""
    W = _feature_map(tuple(R.ravel().tolist()), tuple(G.ravel().tolist()), o.tolist(), g_cw)
    return _project(pts @ W[1:] + W[0], camera)


def _normal_rows(R: Floats, G: Floats, normal_o: Sequence[float]) -> tuple[Vec3, Floats]:
    """``n̂ = R n°`` and the quaternion part of its Jacobian, ``-R hat(n°) G`` (3x4 row-major)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    a, b, c = normal_o
    n_hat = (r00 * a + r01 * b + r02 * c, r10 * a + r11 * b + r12 * c, r20 * a + r21 * b + r22 * c)
    # M = R hat(n°), row by row
    m = (
        (r01 * c - r02 * b, r02 * a - r00 * c, r00 * b - r01 * a),
        (r11 * c - r12 * b, r12 * a - r10 * c, r10 * b - r11 * a),
        (r21 * c - r22 * b, r22 * a - r20 * c, r20 * b - r21 * a),
    )
    H = tuple(
        -(mi0 * G[j] + mi1 * G[4 + j] + mi2 * G[8 + j]) for mi0, mi1, mi2 in m for j in range(4)
    )
    return n_hat, H


def _normal7(R: Array, G: Array, normal_o: Array) -> tuple[Array, Array]:
    """``R n°`` (3,) and its Jacobian w.r.t. ``[o; q]`` (3, 7): ``[0, -R hat(n°) G]``."""
    n_hat, Hq = _normal_rows(
        tuple(R.ravel().tolist()), tuple(G.ravel().tolist()), normal_o.tolist()
    )
    H = np.zeros((3, POSE_DIM))
    H[:, 3:7] = np.array(Hq).reshape(3, 4)
    return np.array(n_hat), H


def _residual_row(
    n_hat: Vec3, Hq: Floats, o: Sequence[float], tip_w: Sequence[float], offset_m: float
) -> tuple[float, list[float]]:
    """The decorrelated δ' residual's prediction and (7,) Jacobian (:func:`_residual7`)."""
    ox, oy, oz = o
    px, py, pz = tip_w
    nx, ny, nz = n_hat
    d = (nx * ox + ny * oy + nz * oz) + offset_m
    row = [nx, ny, nz]
    for j in range(4):
        h0, h1, h2 = Hq[j], Hq[4 + j], Hq[8 + j]
        row.append((ox * h0 + oy * h1 + oz * h2) - (px * h0 + py * h1 + pz * h2))
    return d - (px * nx + py * ny + pz * nz), row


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
    n, H7 = _normal7(R, G, np.asarray(normal_o, dtype=float))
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
    n_hat, Hn7 = _normal7(R, G, np.asarray(normal_o, dtype=float))
    d, H7 = _delta7(n_hat, Hn7, w[0:3], offset_m)
    return d, _pad13(H7)


def contact_residual_model(
    w: Array, normal_o: Array, tip_w: Array, offset_m: float = 0.0
) -> tuple[float, Array]:
    """Decorrelated δ: ``h(w) = c - n̂ᵀ (p_q - o)`` (measured value 0) and its (13,) Jacobian.

    ``δ' = δ - p_qᵀ n_h`` of the paper's pair; ``H = H_δ - p_qᵀ H_n``.
    """
    R, G = _frame_tuple(w[3:7].tolist())
    n_hat, Hq = _normal_rows(R, G, np.asarray(normal_o, dtype=float).tolist())
    tip = np.asarray(tip_w, dtype=float).tolist()
    h, H7 = _residual_row(n_hat, Hq, w[0:3].tolist(), tip, offset_m)
    return h, _pad13(np.array(H7))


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
        self._normal_o: Vec3 = tuple(self.surface_normal_o.tolist())
        self._landmarks_h = np.hstack([np.ones((lm.shape[0], 1)), lm])  # [1, p] rows
        self._all_ids = list(range(lm.shape[0]))
        self.surface_offset_m = float(surface_offset_m)
        self.g_wc = g
        self._g_cw = inverse(g)
        self._w = w0
        self._P = spec.initial_covariance(w0[3:7])
        self._q_noise = np.asarray(spec.process_noise_diag, dtype=float)
        # Q's quaternion block goes through the normalisation's Jacobian, the rest does not
        self._q_noise_outside_q = self._q_noise.copy()
        self._q_noise_outside_q[3:7] = 0.0
        self._q_noise_q = self._q_noise[3:7].copy() if self._q_noise[3:7].any() else None
        self._noise_cache: dict[tuple[int, bool], Array] = {}
        self._linearization: _Linearization | None = None  # at the current state
        self._pending: _Prediction | None = None  # from prepare(), not yet taken by predict()
        self._covariance_job: _CovarianceUpdate | None = None  # of the last update, not yet done
        self._stats = UpdateStats()
        self._counters = _Counters()

    # -- read-only views ------------------------------------------------------------------
    @property
    def state(self) -> Array:
        """Copy of the 13-vector state (an update's state is there at once, its covariance
        after :meth:`finish_update`)."""
        return self._w.copy()

    @property
    def pose(self) -> Array:
        """Estimated ``g_wo`` (4x4)."""
        return pose_from_state(self._w)

    @property
    def covariance(self) -> Array:
        """Copy of the 13x13 covariance (rank ≤ 12: no variance along ``q`` itself)."""
        self.finish_update()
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
        self.finish_update()
        return self._counters.updates_rejected

    def surface_plane(self) -> tuple[Array, float]:
        """Estimated plane in the world: unit normal ``n`` (3,), offset ``d`` (m), ``nᵀp = d``."""
        n, _ = normal_model(self._w, self.surface_normal_o)
        return n, float(n @ self._w[0:3]) + self.surface_offset_m

    # -- filter steps ---------------------------------------------------------------------
    def predict(self, dt_s: float | None = None) -> None:
        """Propagate by ``dt_s`` seconds (default ``T_s``); ``Q`` scales with ``dt_s / T_s``.

        Takes the result of :meth:`prepare` when that was called for this state and this
        ``dt_s`` (within 1e-12 s).
        """
        dt = self._check_dt(dt_s)
        self.finish_update()
        pending, self._pending = self._pending, None
        if pending is not None and abs(pending.dt_s - dt) <= _SAME_DT_S:
            self._w, self._P, self._linearization = pending.w, pending.P, pending.linearization
        else:
            self._w, self._P = self._predicted(dt)
            self._linearization = None

    def prepare(self, dt_s: float | None = None) -> None:
        """Compute ahead of time what ``predict(dt_s)`` and the next :meth:`update`'s feature
        linearisation will need, without changing the filter (its state, covariance and
        statistics stay as they are until :meth:`predict` is called).

        A 1 kHz loop calls this the tick before a camera frame is due, so that tick and the
        frame's own tick share the filter's work; the results are the same as without it.
        """
        self.prepare_prediction(dt_s)
        self.prepare_linearization()

    def prepare_prediction(self, dt_s: float | None = None) -> None:
        """The first half of :meth:`prepare`: the state and covariance ``dt_s`` on."""
        dt = self._check_dt(dt_s)
        self.finish_update()
        w, P = self._predicted(dt)
        self._pending = _Prediction(dt, w, P, None)

    def prepare_linearization(self) -> bool:
        """The second half of :meth:`prepare`: the feature linearisation at the prepared
        state. False (nothing done) without a prepared prediction."""
        pending = self._pending
        if pending is None:
            return False
        if pending.linearization is None:
            self._pending = _Prediction(
                pending.dt_s, pending.w, pending.P, self._linearize(pending.w)
            )
        return True

    def _check_dt(self, dt_s: float | None) -> float:
        dt = self.spec.sample_time_s if dt_s is None else float(dt_s)
        if not (math.isfinite(dt) and 0.0 <= dt <= 10.0):
            raise PoseEkfError(f"dt_s={dt_s!r} is outside the allowed range [0, 10] s")
        return dt

    def _predicted(self, dt: float) -> tuple[Array, Array]:
        """The state and covariance ``dt`` seconds on (the filter is not changed)."""
        # process_model and the normalisation on floats, with T (the normalisation's Jacobian)
        # folded into F: P <- (T F) P (T F)ᵀ + T Q Tᵀ in two 13x13 products
        ox, oy, oz, qw, qx, qy, qz, vx, vy, vz, wx, wy, wz = self._w.tolist()
        dq, dq_dzeta = _exp_quat_and_jacobian_tuple(wx * dt, wy * dt, wz * dt)
        q = (qw, qx, qy, qz)
        q_next = quat_multiply_tuple(dq, q)  # exp(ω dt) ⊗ q
        # ∂q'/∂ζ = R(q) ∂δq/∂ζ: each column is that column ⊗ q
        c0, c1, c2 = (quat_multiply_tuple(col, q) for col in dq_dzeta)
        dw, dx, dy, dz = dq
        left_and_rate = np.array(
            [
                [dw, -dx, -dy, -dz, dt * c0[0], dt * c1[0], dt * c2[0]],
                [dx, dw, -dz, dy, dt * c0[1], dt * c1[1], dt * c2[1]],
                [dy, dz, dw, -dx, dt * c0[2], dt * c1[2], dt * c2[2]],
                [dz, -dy, dx, dw, dt * c0[3], dt * c1[3], dt * c2[3]],
            ]
        )  # [L(δq) | dt R(q) ∂δq/∂ζ]: rows 3:7 of F
        u, T_q = _normalisation(q_next)
        A = _I13.copy()
        A[0, 7] = A[1, 8] = A[2, 9] = dt
        TF_q = T_q @ left_and_rate
        A[3:7, 3:7] = TF_q[:, :4]
        A[3:7, 10:13] = TF_q[:, 4:]
        P = A @ self._P @ A.T
        scale = dt / self.spec.sample_time_s
        P.flat[:: STATE_DIM + 1] += self._q_noise_outside_q * scale
        if self._q_noise_q is not None:
            P[3:7, 3:7] += (T_q * (self._q_noise_q * scale)) @ T_q.T
        P += P.T
        P *= 0.5
        w = np.array([ox + dt * vx, oy + dt * vy, oz + dt * vz, *u, vx, vy, vz, wx, wy, wz])
        return w, P

    def _linearize(self, w: Array) -> _Linearization:
        """Every landmark's predicted feature and Jacobian at the state ``w``."""
        R, G = _frame_tuple(w[3:7].tolist())
        rows = self._landmarks_h @ _feature_map(R, G, w[0:3].tolist(), self._g_cw)
        # points predicted behind the camera would give a meaningless linearisation
        in_front = rows[:, 2] > self.spec.min_depth_m
        if in_front.all():
            f, H = _project(rows, self.camera)
            return _Linearization(R, G, rows, in_front, f, H)
        return _Linearization(R, G, rows, in_front, None, None)

    def update(
        self,
        features_px: Array | None = None,
        ids: Sequence[int] | NDArray[np.integer[Any]] | None = None,
        contact: ContactMeasurement | None = None,
    ) -> UpdateStats:
        """Fuse the visible features (k, 2) px of landmark ``ids`` (k,) and, in contact, the
        force/kinematics measurement. Non-finite parts are skipped and counted."""
        self._pending = None  # prepared for the state before this update
        self.finish_update()
        lin = self._linearization
        if lin is None:
            lin = self._linearization = self._linearize(self._w)
        blocks_nu: list[Array] = []
        blocks_H: list[Array] = []
        used, rejected = 0, 0
        if features_px is not None and ids is not None:
            nu, H, used, rejected = self._feature_rows(lin, features_px, ids)
            if used:
                blocks_nu.append(nu)
                blocks_H.append(H)
        contact_used = contact_rejected = False
        if contact is not None:
            rows = self._contact_rows(lin.R, lin.G, contact)
            if rows is None:
                contact_rejected = True
                self._counters.contacts_rejected += 1
            else:
                contact_used = True
                blocks_nu.append(rows[0])
                blocks_H.append(rows[1])
        self._counters.features_rejected += rejected
        nis = 0.0
        dof = 0
        if blocks_nu:
            if len(blocks_nu) == 1:
                nu, H7 = blocks_nu[0], blocks_H[0]
            else:
                nu, H7 = np.concatenate(blocks_nu), np.concatenate(blocks_H)
            result = self._apply(nu, H7, self._noise(2 * used, contact_used))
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
    def _noise(self, feature_rows: int, contact: bool) -> Array:
        """Diagonal of R for that many feature rows and, if ``contact``, the 4 contact rows."""
        key = (feature_rows, contact)
        r = self._noise_cache.get(key)
        if r is None:
            spec = self.spec
            parts = [spec.feature_variance_px2] * feature_rows
            if contact:
                parts += [spec.normal_variance] * 3 + [spec.delta_variance_m2]
            r = np.array(parts)
            r.setflags(write=False)
            self._noise_cache[key] = r
        return r

    def _feature_rows(
        self,
        lin: _Linearization,
        features_px: Array,
        ids: Sequence[int] | NDArray[np.integer[Any]],
    ) -> tuple[Array, Array, int, int]:
        px = np.asarray(features_px, dtype=float)
        idx = np.asarray(ids).reshape(-1)
        if px.ndim != 2 or px.shape[1] != 2 or px.shape[0] != idx.size:
            raise PoseEkfError(
                f"features_px must be (k, 2) matching ids ({idx.size},), got {px.shape}"
            )
        id_list = idx.tolist()
        n_landmarks = self.landmarks_o.shape[0]
        if id_list and (
            idx.dtype.kind not in "iu" or min(id_list) < 0 or max(id_list) >= n_landmarks
        ):
            raise PoseEkfError(f"ids must be integers in [0, {n_landmarks}), got {idx}")
        # a sum is non-finite iff some entry is (or it overflowed: then look row by row)
        finite = math.isfinite(float(px.sum()))
        f_all, H_all = lin.f, lin.H
        if finite and f_all is not None and H_all is not None and id_list == self._all_ids:
            # the usual frame: every landmark, in order, all in front of the camera
            return px.reshape(-1) - f_all, H_all, idx.size, 0
        keep = lin.in_front[idx]
        if not finite:
            keep &= np.isfinite(px).all(axis=1)
        n_keep = int(np.count_nonzero(keep))
        rejected = idx.size - n_keep
        if n_keep == 0:
            return np.empty(0), np.empty((0, POSE_DIM)), 0, rejected
        f, H = _project(lin.rows[idx[keep]], self.camera)
        return px[keep].reshape(-1) - f, H, n_keep, rejected

    def _contact_rows(
        self, R: Floats, G: Floats, contact: ContactMeasurement
    ) -> tuple[Array, Array] | None:
        h = np.asarray(contact.force_w, dtype=float).reshape(-1)
        p = np.asarray(contact.tip_w, dtype=float).reshape(-1)
        if h.size != 3 or p.size != 3:
            raise PoseEkfError(
                f"contact force_w and tip_w must be 3-vectors, got {h.size}, {p.size}"
            )
        hx, hy, hz = h.tolist()
        tip = p.tolist()
        # a sum is non-finite iff some entry is (inf - inf is nan)
        if not math.isfinite(hx + hy + hz + tip[0] + tip[1] + tip[2]):
            return None
        h_norm = math.sqrt(hx * hx + hy * hy + hz * hz)
        if not h_norm > max(self.spec.min_contact_force_n, 1e-12):
            return None
        n_pred, Hq = _normal_rows(R, G, self._normal_o)
        c_pred, Hc = _residual_row(n_pred, Hq, self._w[0:3].tolist(), tip, self.surface_offset_m)
        nx, ny, nz = n_pred
        # the decorrelated δ' is identically zero: its residual is -c_pred
        nu = np.array([hx / h_norm - nx, hy / h_norm - ny, hz / h_norm - nz, 0.0 - c_pred])
        H = np.array(
            [[0.0, 0.0, 0.0, *Hq[0:4]], [0.0, 0.0, 0.0, *Hq[4:8]], [0.0, 0.0, 0.0, *Hq[8:12]], Hc]
        )
        return nu, H

    def _apply(self, nu: Array, H7: Array, r: Array) -> float | None:
        """Joseph-form update with a Jacobian that is zero on the velocities; returns the NIS.

        The quaternion's normalisation ``T`` is folded into the Joseph products:
        ``P <- (T (I - K H)) P (T (I - K H))ᵀ + (T K) R (T K)ᵀ``.
        """
        P = self._P
        m = r.size
        rhs = np.empty((m, STATE_DIM + 1))
        rhs[:, :STATE_DIM] = H7 @ P[:POSE_DIM]  # (P Hᵀ)ᵀ, P symmetric
        rhs[:, STATE_DIM] = nu
        S = rhs[:, :POSE_DIM] @ H7.T
        S += np.diag(r)
        # S is symmetric positive definite: Cholesky (LAPACK directly, a few µs); LU if not
        _, sol, info = lapack.dposv(S, rhs)
        if info != 0:
            try:
                sol = np.linalg.solve(S, rhs)
            except np.linalg.LinAlgError:
                return None
        K = sol[:, :STATE_DIM].T  # S symmetric: K = P Hᵀ S⁻¹
        nis = float(nu @ sol[:, STATE_DIM])
        w = self._w + K @ nu
        # a finite K keeps the deferred covariance finite (short of an overflow)
        if not math.isfinite(nis + float(w.sum()) + float(K.sum())):
            return None
        q = w[3:7].tolist()
        if not q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] > 1e-18:
            return None
        qw, qx, qy, qz = q
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)  # as in _normalisation
        w[3:7] = (qw / norm, qx / norm, qy / norm, qz / norm)
        self._covariance_job = _CovarianceUpdate(P, K, H7, r, q)
        self._w = w
        self._linearization = None
        return nis

    def finish_update(self) -> bool:
        """The last update's covariance, ``P <- (T (I - K H)) P (T (I - K H))ᵀ + (T K) R (T K)ᵀ``
        (the state is updated at once; the covariance is needed only by the next prediction,
        so a control loop may call this on a later tick; every read of it calls it first).

        A non-finite result (an overflow: the update checked ``K``) keeps the covariance from
        before the update (counted in :attr:`rejected_updates`). True if there was one to do."""
        job, self._covariance_job = self._covariance_job, None
        if job is None:
            return False
        K, H7 = job.K, job.H7
        _, T_q = _normalisation(job.q)
        A = _I13.copy()
        A[:, :POSE_DIM] -= K @ H7
        A[3:7] = T_q @ A[3:7]
        TK = K.copy()
        TK[3:7] = T_q @ K[3:7]
        P_new = A @ job.P @ A.T + (TK * job.r) @ TK.T
        if not math.isfinite(float(P_new.sum())):
            self._counters.updates_rejected += 1
            return True
        P_new += P_new.T
        P_new *= 0.5
        self._P = P_new
        return True


@dataclass(frozen=True, eq=False)
class _CovarianceUpdate:
    """What :meth:`ObjectPoseEkf.finish_update` needs of an update: the covariance before it,
    the gain ``K`` (13, m), the Jacobian ``H`` (m, 7), the noise diagonal ``r`` (m,) and the
    updated quaternion before its normalisation ``q`` (4)."""

    P: Array
    K: Array
    H7: Array
    r: Array
    q: Sequence[float]


@dataclass(frozen=True, eq=False)
class _Linearization:
    """Every landmark's prediction at one state: ``R``, ``G`` (:func:`_frame_tuple`), the rows
    ``[p_c, vec D]`` (n, 24) of :func:`_feature_map`, which are in front of the camera, and
    (when all are) the features ``f`` (2n,) and Jacobian ``H`` (2n, 7)."""

    R: Floats
    G: Floats
    rows: Array
    in_front: NDArray[np.bool_]
    f: Array | None
    H: Array | None


@dataclass(frozen=True, eq=False)
class _Prediction:
    """A :meth:`ObjectPoseEkf.prepare` result: ``predict(dt_s)``'s state, covariance and the
    linearisation at that state."""

    dt_s: float
    w: Array
    P: Array
    linearization: _Linearization | None
