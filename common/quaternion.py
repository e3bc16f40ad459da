"""Unit quaternions for orientations (paper B's object pose and orientation impedance).

Convention: ``q = [w, x, y, z]`` (scalar first, as paper B writes ``φ = {η, ε}``), unit norm,
Hamilton product, and ``q`` represents the rotation ``R(q)`` that maps body coordinates to
world coordinates (``R_ab`` for ``q_ab``, like ``common.geometry``). ``q`` and ``-q`` are the
same rotation; :func:`quat_error` picks the short way round.

Pure numpy; nothing here imports a simulator.
"""

from __future__ import annotations

import math

import numpy as np

from common.geometry import Array, hat, so3_log


def quat_normalize(q: Array) -> Array:
    """``q / |q|``; raises ValueError for a (near) zero quaternion."""
    n = float(np.linalg.norm(q))
    if not n > 1e-12:
        raise ValueError(f"quaternion {q!r} has norm {n}, cannot be normalised")
    return np.asarray(q, dtype=float) / n


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a ⊗ b`` (``R(a ⊗ b) = R(a) @ R(b)``)."""
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conjugate(q: Array) -> Array:
    """Inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def quat_to_matrix(q: Array) -> Array:
    """Rotation matrix ``R(q)`` of a unit quaternion (normalised first)."""
    w, x, y, z = quat_normalize(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_matrix(R: Array) -> Array:
    """Unit quaternion with ``w >= 0`` of a rotation matrix (via the rotation vector)."""
    return quat_from_rotvec(so3_log(np.asarray(R, dtype=float)))


def quat_from_rotvec(zeta: Array) -> Array:
    """Quaternion of the rotation ``so3_exp(zeta)`` (rad), ``w >= 0`` for ``|zeta| <= π``."""
    theta = float(np.linalg.norm(zeta))
    half = 0.5 * theta
    # sin(θ/2)/θ with its series near 0 keeps the map smooth through the identity
    k = 0.5 - theta * theta / 48.0 if theta < 1e-6 else math.sin(half) / theta
    return np.array([math.cos(half), k * zeta[0], k * zeta[1], k * zeta[2]])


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
    e = quat_multiply(quat_conjugate(q_actual), q_desired)
    return -e[1:] if e[0] < 0.0 else e[1:]


def quat_integrate(q: Array, omega_body: Array, dt_s: float) -> Array:
    """Orientation after turning at constant body rate ``omega_body`` (rad/s) for ``dt_s``."""
    return quat_normalize(quat_multiply(q, quat_from_rotvec(np.asarray(omega_body) * dt_s)))


def quat_rate_matrix(q: Array) -> Array:
    """4x3 ``E(q)`` with ``q̇ = E(q) ω`` for the body angular velocity ``ω`` (rad/s)."""
    w = float(q[0])
    v = np.asarray(q[1:], dtype=float)
    return 0.5 * np.vstack([-v[None, :], w * np.eye(3) + hat(v)])
