"""Rigid-body geometry on SO(3) and SE(3): plain functions on numpy arrays.

Conventions (the only place they are written down; every module follows them):

* A pose ``g_ab`` is a 4x4 homogeneous matrix that maps coordinates in frame *b* to
  coordinates in frame *a*: ``p_a = R_ab @ p_b + p_ab``. So ``g_co`` is the pose of the
  object (target) frame seen from the camera frame, as in paper A.
* Composition is matrix product: ``g_ac = g_ab @ g_bc``; ``inverse(g_ab) = g_ba``.
* Twists are 6-vectors ordered ``[v; ω]`` (linear first, SI units m/s and rad/s).
  ``hat6(ξ)`` is the 4x4 matrix in se(3); ``se3_exp(ξ)`` its exponential.
* A body velocity ``V^b_ab`` satisfies ``ġ_ab = g_ab @ hat6(V^b_ab)``.
* ``adjoint(g)`` maps twists: ``hat6(adjoint(g) @ ξ) = g @ hat6(ξ) @ inverse(g)``.
* Rotation vectors ``ζ = ξ θ`` (unit axis times angle, rad) with θ in [0, π].
* Camera frame: OpenCV (x right, y down, z forward along the optical axis).

All functions are pure and allocate their result; nothing here imports a simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
# a few floats (a 3- or 6-vector): a tuple on the control tick's path, or an array
Floats = Sequence[float] | Array
Vec3 = tuple[float, float, float]
# A rigid motion on floats, for the control tick: rotation rows and translation (m)
RotationRows = Sequence[Sequence[float]]
RigidMotion = tuple[RotationRows, Vec3]


def as_vec3(x: Floats) -> Vec3:
    """The three floats of a 3-vector (tuple, list or array)."""
    a, b, c = x
    return (float(a), float(b), float(c))


_SMALL_ANGLE = 1e-6  # below this, Taylor series replace the closed forms (rad)


def hat(w: Array) -> Array:
    """Skew-symmetric matrix of a 3-vector: ``hat(w) @ x == cross(w, x)``."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(W: Array) -> Array:
    """Inverse of :func:`hat` (reads the skew part of ``W``)."""
    return np.array([W[2, 1], W[0, 2], W[1, 0]], dtype=float)


def cross(a: Array, b: Array) -> Array:
    """Cross product of two 3-vectors (a few times faster than ``np.cross`` at this size)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def hat6(xi: Array) -> Array:
    """4x4 se(3) matrix of a twist ``[v; ω]``."""
    out = np.zeros((4, 4))
    out[:3, :3] = hat(xi[3:])
    out[:3, 3] = xi[:3]
    return out


def vee6(X: Array) -> Array:
    """Inverse of :func:`hat6`."""
    return np.concatenate([X[:3, 3], vee(X[:3, :3])])


def sk(R: Array) -> Array:
    """Skew part ``(R - Rᵀ) / 2`` used by the observer's error vector (paper A, eq. 4)."""
    return 0.5 * (R - R.T)


def sk_vee(R: Array) -> Array:
    """``sk(R)^∨ = sin(θ) ξ``: the rotation error vector of paper A."""
    return 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def _exp_coefficients(theta2: float) -> tuple[float, float, float]:
    """``sin θ/θ``, ``(1-cos θ)/θ²``, ``(θ-sin θ)/θ³``, accurate for every θ.

    The second uses the half-angle form ``½ (sin(θ/2)/(θ/2))²`` (no cancellation); the third
    its Taylor series below 1e-3 rad, where ``θ - sin θ`` would lose digits.
    """
    if theta2 < _SMALL_ANGLE * _SMALL_ANGLE:
        return 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0
    theta = math.sqrt(theta2)
    half = 0.5 * theta
    sinc_half = math.sin(half) / half
    a = math.sin(theta) / theta
    b = 0.5 * sinc_half * sinc_half
    if theta < 1e-3:
        c = 1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0
    else:
        c = (theta - math.sin(theta)) / (theta2 * theta)
    return a, b, c


def _rotation_rows(x: float, y: float, z: float, a: float, b: float) -> list[list[float]]:
    """Rows of ``I + a ŵ + b ŵ²`` written with ``ŵ² = w wᵀ - θ² I``."""
    c = 1.0 - b * (x * x + y * y + z * z)
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return [
        [c + b * x * x, bxy - a * z, bxz + a * y],
        [bxy + a * z, c + b * y * y, byz - a * x],
        [bxz - a * y, byz + a * x, c + b * z * z],
    ]


def so3_exp(w: Floats) -> Array:
    """Rotation matrix of the rotation vector ``w`` (Rodrigues' formula)."""
    return np.array(so3_exp_rows(w))


def so3_exp_rows(w: Floats) -> list[list[float]]:
    """:func:`so3_exp` as rows of floats (the tick's path)."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    a, b, _ = _exp_coefficients(x * x + y * y + z * z)
    return _rotation_rows(x, y, z, a, b)


def rows_apply(rows: RotationRows, v: Floats) -> Vec3:
    """``R v`` for a 3x3 matrix given by its rows, on floats."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = rows
    x, y, z = v
    return (a0 * x + a1 * y + a2 * z, b0 * x + b1 * y + b2 * z, c0 * x + c1 * y + c2 * z)


def sk_vee_of_relative(rows_a: RotationRows, rows_b: RotationRows) -> Vec3:
    """``sk(Aᵀ B)^∨`` (:func:`sk_vee` of ``Aᵀ B``, B's rotation relative to A's) for
    rotations given by their rows, on floats."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = rows_a
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = rows_b
    # (Aᵀ B)_ij = Σ_k A_ki B_kj
    m01 = a00 * b01 + a10 * b11 + a20 * b21
    m02 = a00 * b02 + a10 * b12 + a20 * b22
    m10 = a01 * b00 + a11 * b10 + a21 * b20
    m12 = a01 * b02 + a11 * b12 + a21 * b22
    m20 = a02 * b00 + a12 * b10 + a22 * b20
    m21 = a02 * b01 + a12 * b11 + a22 * b21
    return (0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01))


def so3_log(R: Array) -> Array:
    """Rotation vector ``ξθ`` of a rotation matrix, θ in [0, π], accurate near 0 and π."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R)[:3, :3].tolist()
    return np.array(so3_log_rows((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)))


def so3_log_rows(
    row0: Sequence[float], row1: Sequence[float], row2: Sequence[float]
) -> tuple[float, float, float]:
    """:func:`so3_log` of the rotation with these rows (the first three entries of each), on
    floats: the tick's path, where a 4x4 pose comes as nested lists."""
    r00, r01, r02 = row0[0], row0[1], row0[2]
    r10, r11, r12 = row1[0], row1[1], row1[2]
    r20, r21, r22 = row2[0], row2[1], row2[2]
    # min(1.0, max(-1.0, ·)) written out (NaN gives -1.0 alike): builtin calls cost more
    trace_cos = 0.5 * (r00 + r11 + r22 - 1.0)
    trace_cos = trace_cos if trace_cos > -1.0 else -1.0
    cos_theta = trace_cos if trace_cos < 1.0 else 1.0
    # s = sk(R)^∨ = sin(θ) ξ
    s0, s1, s2 = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    sin_theta = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    theta = math.atan2(sin_theta, cos_theta)
    if theta < _SMALL_ANGLE:
        k = 1.0 + theta * theta / 6.0
        return (s0 * k, s1 * k, s2 * k)
    if math.pi - theta > 1e-3:
        k = theta / sin_theta
        return (s0 * k, s1 * k, s2 * k)
    # Near π the skew part vanishes; read the axis from the symmetric part
    # R + Rᵀ = 2 cosθ I + 2 (1 - cosθ) ξ ξᵀ, taking the best-conditioned column.
    R = np.array([[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]])
    B = 0.5 * (R + R.T) - cos_theta * np.eye(3)
    k_col = int(np.argmax(np.diag(B)))
    axis = B[:, k_col] / math.sqrt(max(B[k_col, k_col], 1e-300))
    axis /= np.linalg.norm(axis)
    if float(axis @ np.array([s0, s1, s2])) < 0.0:  # keep the sign the skew part still carries
        axis = -axis
    x, y, z = (axis * theta).tolist()
    return (x, y, z)


def _left_jacobian_inv(w: Array) -> Array:
    theta = math.sqrt(float(w @ w))
    W = hat(w)
    if theta < _SMALL_ANGLE:
        c = 1.0 / 12.0 + theta * theta / 720.0
    else:
        half = 0.5 * theta
        c = (1.0 - half * math.cos(half) / math.sin(half)) / (theta * theta)
    return np.eye(3) - 0.5 * W + c * (W @ W)


def se3_exp(xi: Floats) -> Array:
    """Pose ``exp(hat6(ξ))`` of a twist ``ξ = [v; ω]`` integrated for unit time (4x4)."""
    return rt_matrix(se3_exp_rt(xi))


def se3_exp_rt(xi: Floats) -> RigidMotion:
    """:func:`se3_exp` as rotation rows and translation.

    The translation is ``V v`` with the left Jacobian
    ``V = I + b ŵ + c ŵ² = (1 - c θ²) I + b ŵ + c w wᵀ``.
    """
    x, y, z = float(xi[3]), float(xi[4]), float(xi[5])
    v0, v1, v2 = float(xi[0]), float(xi[1]), float(xi[2])
    theta2 = x * x + y * y + z * z
    a, b, c = _exp_coefficients(theta2)
    rows = _rotation_rows(x, y, z, a, b)
    d = 1.0 - c * theta2
    wv = c * (x * v0 + y * v1 + z * v2)
    p = (
        d * v0 + b * (y * v2 - z * v1) + wv * x,
        d * v1 + b * (z * v0 - x * v2) + wv * y,
        d * v2 + b * (x * v1 - y * v0) + wv * z,
    )
    return rows, p


def compose_rt(first: RigidMotion, second: RigidMotion) -> RigidMotion:
    """``first ∘ second`` (the product of the 4x4 matrices, ``g1 @ g2``) on floats."""
    ((a00, a01, a02), (a10, a11, a12), (a20, a21, a22)), (pa0, pa1, pa2) = first
    ((b00, b01, b02), (b10, b11, b12), (b20, b21, b22)), (pb0, pb1, pb2) = second
    rows = (
        (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21,
         a00 * b02 + a01 * b12 + a02 * b22),
        (a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21,
         a10 * b02 + a11 * b12 + a12 * b22),
        (a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21,
         a20 * b02 + a21 * b12 + a22 * b22),
    )  # fmt: skip
    p = (
        a00 * pb0 + a01 * pb1 + a02 * pb2 + pa0,
        a10 * pb0 + a11 * pb1 + a12 * pb2 + pa1,
        a20 * pb0 + a21 * pb1 + a22 * pb2 + pa2,
    )
    return rows, p


def rt_matrix(motion: RigidMotion) -> Array:
    """The 4x4 homogeneous matrix of a rigid motion given as rows and translation."""
    rows, (p0, p1, p2) = motion
    return np.array([[*rows[0], p0], [*rows[1], p1], [*rows[2], p2], [0.0, 0.0, 0.0, 1.0]])


def rt_of(g: Array) -> RigidMotion:
    """Rotation rows and translation of a 4x4 pose."""
    (r00, r01, r02, p0), (r10, r11, r12, p1), (r20, r21, r22, p2), _ = np.asarray(g).tolist()
    return ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)), (p0, p1, p2)


def se3_log(g: Array) -> Array:
    """Twist ``[v; ω]`` with ``se3_exp(twist) == g`` (θ in [0, π])."""
    w = so3_log(g[:3, :3])
    return np.concatenate([_left_jacobian_inv(w) @ g[:3, 3], w])


def make_pose(R: Array, p: Array) -> Array:
    """Homogeneous matrix from a rotation matrix and a translation (m)."""
    g = np.eye(4)
    g[:3, :3] = R
    g[:3, 3] = p
    return g


def pose_from_rotvec(p: Floats, zeta: Floats) -> Array:
    """Pose from a translation (m) and a rotation vector (rad)."""
    return make_pose(so3_exp(np.asarray(zeta, dtype=float)), np.asarray(p, dtype=float))


def inverse(g: Array) -> Array:
    """``g⁻¹`` using the rotation's transpose (exact for rigid motions)."""
    out = np.eye(4)
    Rt = g[:3, :3].T
    out[:3, :3] = Rt
    out[:3, 3] = -Rt @ g[:3, 3]
    return out


def adjoint(g: Array) -> Array:
    """6x6 adjoint of ``g`` acting on twists ``[v; ω]``: ``[[R, p̂R], [0, R]]``."""
    R, p = g[:3, :3], g[:3, 3]
    out = np.zeros((6, 6))
    out[:3, :3] = R
    out[:3, 3:] = hat(p) @ R
    out[3:, 3:] = R
    return out


def adjoint_apply(g: Array, xi: Array) -> Array:
    """``adjoint(g) @ ξ`` without forming the 6x6 matrix."""
    R = g[:3, :3]
    w = R @ xi[3:]
    lin = R @ xi[:3]
    p0, p1, p2 = float(g[0, 3]), float(g[1, 3]), float(g[2, 3])
    w0, w1, w2 = float(w[0]), float(w[1]), float(w[2])
    return np.array(
        [
            lin[0] + p1 * w2 - p2 * w1,
            lin[1] + p2 * w0 - p0 * w2,
            lin[2] + p0 * w1 - p1 * w0,
            w0,
            w1,
            w2,
        ]
    )


def rotz(angle_rad: float) -> Array:
    """Rotation about z by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotx(angle_rad: float) -> Array:
    """Rotation about x by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
