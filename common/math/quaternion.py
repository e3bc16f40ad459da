"""Unit quaternions for orientations (paper B's object pose and orientation impedance).

Convention: ``q = [w, x, y, z]`` (scalar first, as paper B writes ``φ = {η, ε}``), unit norm,
Hamilton product, and ``q`` represents the rotation ``R(q)`` that maps body coordinates to
world coordinates (``R_ab`` for ``q_ab``, like ``common.math.geometry``). ``q`` and ``-q`` are the
same rotation; :func:`quat_error` picks the short way round.

PyBullet's ``[x, y, z, w]`` order appears only at the simulator's API, through
:func:`quat_to_xyzw` and :func:`quat_from_xyzw`.

The ``*_tuple`` functions are the same operations on plain float tuples: the per-tick control
code (1 kHz) works on 3- and 4-vectors in Python floats, where a numpy call costs more than
the arithmetic.

Pure numpy; nothing here imports a simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from zenoh_teleop.common.math.geometry import Array, Vec3, hat

Quat = tuple[float, float, float, float]
Rows3x3 = tuple[float, float, float, float, float, float, float, float, float]


def _floats(v: Array | Sequence[float]) -> list[float]:
    out: list[float] = v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]
    return out


def quat_multiply_tuple(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product ``a ⊗ b`` of two float 4-sequences."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def unit_tuple(q: Sequence[float]) -> Quat:
    """``q / |q|`` of a non-zero float 4-sequence."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


def quat_rotation_tuple(q: Sequence[float]) -> Rows3x3:
    """Row-major entries of ``R(q / |q|)`` for a float 4-sequence; ValueError if ``q ≈ 0``."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 1e-12:
        raise ValueError(f"quaternion {q!r} has norm {n}, cannot be normalised")
    w, x, y, z = w / n, x / n, y / n, z / n
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def quat_normalize(q: Array) -> Array:
    """``q / |q|``; raises ValueError for a (near) zero quaternion."""
    n = float(np.linalg.norm(q))
    if not n > 1e-12:
        raise ValueError(f"quaternion {q!r} has norm {n}, cannot be normalised")
    return np.asarray(q, dtype=float) / n


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a ⊗ b`` (``R(a ⊗ b) = R(a) @ R(b)``)."""
    return np.array(quat_multiply_tuple(_floats(a), _floats(b)))


def quat_conjugate(q: Array) -> Array:
    """Inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def quat_to_matrix(q: Array | Sequence[float]) -> Array:
    """Rotation matrix ``R(q)`` of a unit quaternion (normalised first)."""
    return np.array(quat_rotation_tuple(_floats(q))).reshape(3, 3)


def quat_from_matrix(R: Array) -> Array:
    """Unit quaternion ``[w, x, y, z]`` (``w >= 0``) of a rotation matrix (Shepperd's method:
    it divides by the largest of the four candidates, so no cancellation near any half turn)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=float)[:3, :3].tolist()
    trace = m00 + m11 + m22
    # divide by the largest of the four candidates: no cancellation near any half turn
    if trace >= m00 and trace >= m11 and trace >= m22:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 0.0))
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 0.0))
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return np.array(unit_tuple(q))


def quat_to_xyzw(q: Array | Sequence[float]) -> list[float]:
    """PyBullet's ``[x, y, z, w]`` order of a scalar-first quaternion (the only other order
    used anywhere: at the simulator's API)."""
    w, x, y, z = _floats(q)
    return [x, y, z, w]


def quat_from_xyzw(q_xyzw: Sequence[float]) -> Quat:
    """Scalar-first ``(w, x, y, z)`` of a quaternion in PyBullet's ``[x, y, z, w]`` order."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return (w, x, y, z)


def quat_from_rotvec(zeta: Array) -> Array:
    """Quaternion of the rotation ``so3_exp(zeta)`` (rad), ``w >= 0`` for ``|zeta| <= π``."""
    zx, zy, zz = _floats(zeta)
    return np.array(quat_from_rotvec_tuple(zx, zy, zz))


def quat_from_rotvec_tuple(zx: float, zy: float, zz: float) -> Quat:
    """:func:`quat_from_rotvec` of the rotation vector ``(zx, zy, zz)`` (rad), as floats."""
    theta = math.sqrt(zx * zx + zy * zy + zz * zz)
    half = 0.5 * theta
    # sin(θ/2)/θ with its series near 0 keeps the map smooth through the identity
    k = 0.5 - theta * theta / 48.0 if theta < 1e-6 else math.sin(half) / theta
    return (math.cos(half), k * zx, k * zy, k * zz)


def quat_to_rotvec(q: Array) -> Array:
    """Rotation vector (rad, angle in [0, π]) of a unit quaternion."""
    q = quat_normalize(q)
    if q[0] < 0.0:
        q = -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    return (2.0 * math.atan2(s, float(q[0])) / s) * q[1:]


def quat_error(q_desired: Array, q_actual: Array) -> Array:
    """Vector part ``ε`` of ``q_de = q_actual⁻¹ ⊗ q_desired`` on the short way (w >= 0).

    Expressed in the *actual* (body) frame; ``2 ε ≈`` the rotation vector that turns the
    actual orientation into the desired one. Zero iff the orientations agree.
    """
    return np.array(quat_error_tuple(_floats(q_desired), _floats(q_actual)))


def quat_error_tuple(q_desired: Sequence[float], q_actual: Sequence[float]) -> Vec3:
    """:func:`quat_error` of two float 4-sequences."""
    aw, ax, ay, az = q_actual
    ew, ex, ey, ez = quat_multiply_tuple((aw, -ax, -ay, -az), q_desired)
    return (-ex, -ey, -ez) if ew < 0.0 else (ex, ey, ez)


def quat_integrate(q: Array, omega_body: Array, dt_s: float) -> Array:
    """Orientation after turning at constant body rate ``omega_body`` (rad/s) for ``dt_s``."""
    return quat_normalize(quat_multiply(q, quat_from_rotvec(np.asarray(omega_body) * dt_s)))


def quat_rate_matrix(q: Array) -> Array:
    """4x3 ``E(q)`` with ``q̇ = E(q) ω`` for the body angular velocity ``ω`` (rad/s)."""
    w = float(q[0])
    v = np.asarray(q[1:], dtype=float)
    return 0.5 * np.vstack([-v[None, :], w * np.eye(3) + hat(v)])
