"""Position-based visual impedance (paper B, Fig. 3 and eq. 21): the compliant frame "c".

Between the planned tool frame "d" (from :mod:`common.arm.trajectory`, mapped through the EKF's
object estimate) and the measured contact wrench ``h``, a mechanical impedance yields the
compliant frame "c" that the inner motion loop (:mod:`common.arm.motion_control`) then tracks.

Translation (world frame "0", as eq. 21; ``Δp = p_c - p_d``)::

    M_p Δp̈ + D_p Δṗ + K_p Δp = f + f_extra

Rotation, the geometrically consistent unit-quaternion impedance (Caccavale, Natale, Siciliano
and Villani, IEEE Trans. Robot. Automat. 15(2), 1999), written in the planned frame "d"::

    M_o Δω̇ + D_o Δω + K'_o ε = R_dᵀ (μ + μ_extra),     K'_o = 2 E(η, ε)ᵀ K_o,
    E(η, ε) = η I - S(ε),   {η, ε} = quaternion of R_dc = R_dᵀ R_c,   Δω = R_dᵀ (ω_c - ω_d)

(``Δω̇`` is the rate of the d-frame components.) The spring term derives from the potential
``2 εᵀ K_o ε`` (``= k (1 - cos θ)`` for ``K_o = k I``), so for small angles ``K_o`` is a
stiffness in N·m/rad, and it is unchanged when ``{η, ε}`` flips sign: the dynamics do not
depend on which of the two quaternions represents ``R_dc``. At rest under a torque ``μ``,
``k sin θ = |μ|``. With ``h = 0`` the compliant frame is the planned frame (pose control, i.e.
position-based visual servoing in free space).

Conventions: ``h = [f; μ]`` (N, N·m) is the wrench that the *environment exerts on the tool*,
world components, about the tool point. Pressing into a surface therefore displaces "c" out of
the surface, and the steady force is ``K_p`` times the part of the planned penetration the
spring takes up (``K_p K_e/(K_p + K_e)`` times the planned depth against a spring surface of
stiffness ``K_e``; ``K_p`` times it against a rigid one).

``h_extra`` (same frame and sign) is an additional input for the teleoperation integration:
with ``K_p = 0`` (and/or ``K_o = 0``) the filter is an admittance ``M Δp̈ + D Δṗ = h + h_extra``,
where ``h_extra`` is the bilateral coupling force that replaces the spring.

Integration (1 kHz with the stiff gains): semi-implicit Euler per step ``dt`` — damping
implicit, spring and wrench at the start of the step, position from the *new* velocity. The
wrench is measured from the previous compliant pose, so the environment's stiffness ``K_e``
closes a loop around the filter; this symplectic form keeps that loop's damping at the
physical value (per-step contraction ``M/(M + dt D)``) for ``sqrt((K + K_e)/M) dt < 2``,
whereas an exact zero-order-hold discretisation of the filter alone nearly cancels it
(40 kg, 26.3 N·s/m, 10200 + 46000 N/m at 1 ms: 4e-5 instead of 3.3e-4 decay per step) and
explicit Euler is unstable; against a 100x stiffer surface both grow (2.8 % and 5.6 % a step).

Pure numpy (the step's 3-vector algebra on Python floats: at 1 kHz numpy's per-call cost
would dominate); explicit state; no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from zenoh_teleop.common.arm.trajectory import (
    FrameFloats,
    FrameState,
    all_finite,
    unchecked_instance,
)
from zenoh_teleop.common.math.checks import is_finite_real
from zenoh_teleop.common.math.geometry import Array, Vec3, cross
from zenoh_teleop.common.math.quaternion import (
    quat_from_rotvec_tuple,
    quat_multiply_tuple,
    quat_rotation_tuple,
    unit_tuple,
)


class ImpedanceError(ValueError):
    """An impedance gain, state or input is out of its allowed range."""


@dataclass(frozen=True)
class ImpedanceGains:
    """Diagonals of the impedance matrices (paper B, Section 6.1), SI units.

    ``M_p`` (kg), ``D_p`` (N·s/m), ``K_p`` (N/m) translational; ``M_o`` (kg·m²), ``D_o``
    (N·m·s/rad), ``K_o`` (N·m/rad) rotational. ``M`` and ``D`` must be > 0; ``K`` >= 0
    (0 = admittance, see the module docstring).

    ``K_p`` defaults to 10200 N/m: the raw text reads "10200" with one OCR-mangled digit (the
    notes transcribe 1020), and the paper chooses the 5 mm final penetration "to have a normal
    force of about 50 N" with this stiffness against a surface it calls rigid:
    10200 N/m x 5 mm = 51 N, whereas 1020 N/m would give 5 N. Against the measured 46000 N/m
    the series stiffness 8349 N/m gives 41.7 N for 5 mm.
    """

    M_p: Vec3 = (40.0, 40.0, 40.0)
    D_p: Vec3 = (26.3, 26.3, 26.3)
    K_p: Vec3 = (10200.0, 10200.0, 10200.0)
    M_o: Vec3 = (15.0, 15.0, 15.0)
    D_o: Vec3 = (17.4, 17.4, 17.4)
    K_o: Vec3 = (3.0, 3.0, 3.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            strict = f.name[0] in "MD"
            ok = (
                isinstance(value, tuple)
                and len(value) == 3
                and all(is_finite_real(x) and (x > 0.0 if strict else x >= 0.0) for x in value)
            )
            if not ok:
                bound = "> 0" if strict else ">= 0"
                raise ImpedanceError(
                    f"{f.name}={value!r}: must be 3 finite diagonal entries {bound}"
                )

    @classmethod
    def isotropic(
        cls,
        M_p: float = 40.0,
        D_p: float = 26.3,
        K_p: float = 10200.0,
        M_o: float = 15.0,
        D_o: float = 17.4,
        K_o: float = 3.0,
    ) -> ImpedanceGains:
        """All six matrices as scalar multiples of the identity."""
        return cls(
            M_p=(M_p,) * 3,
            D_p=(D_p,) * 3,
            K_p=(K_p,) * 3,
            M_o=(M_o,) * 3,
            D_o=(D_o,) * 3,
            K_o=(K_o,) * 3,
        )


@dataclass(frozen=True, eq=False)
class ImpedanceState:
    """Deviation of the compliant frame "c" from the planned frame "d".

    ``dp = p_c - p_d`` (m) and ``dv`` its rate (m/s), world frame; ``q_dc`` the unit quaternion
    of ``R_dᵀ R_c`` and ``dw = R_dᵀ (ω_c - ω_d)`` (rad/s), planned-frame components.
    """

    dp: Array = field(default_factory=lambda: np.zeros(3))
    dv: Array = field(default_factory=lambda: np.zeros(3))
    q_dc: Array = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    dw: Array = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name, size in (("dp", 3), ("dv", 3), ("q_dc", 4), ("dw", 3)):
            arr = _finite(name, getattr(self, name), size)
            object.__setattr__(self, name, arr)
        if abs(math.sqrt(float(self.q_dc @ self.q_dc)) - 1.0) > 1e-6:
            raise ImpedanceError(f"q_dc={self.q_dc!r}: must be a unit quaternion")

    @classmethod
    def unchecked(cls, dp: Array, dv: Array, q_dc: Array, dw: Array) -> ImpedanceState:
        """Build without validation: for states computed from validated ones (hot loops)."""
        return unchecked_instance(cls, dp=dp, dv=dv, q_dc=q_dc, dw=dw)


def _finite(name: str, value: object, size: int) -> Array:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (size,) or not all_finite(arr):
        raise ImpedanceError(f"{name}={value!r}: must be {size} finite numbers")
    return arr


def _finite_floats(name: str, value: object, size: int) -> list[float]:
    """:func:`_finite` as a list of floats."""
    if isinstance(value, np.ndarray) and value.dtype == np.float64:
        out: list[float] = value.ravel().tolist()
    elif isinstance(value, tuple | list) and all(type(v) is float for v in value):
        out = list(value)
    else:
        out = np.asarray(value, dtype=float).reshape(-1).tolist()
    if len(out) != size or not all(map(math.isfinite, out)):
        raise ImpedanceError(f"{name}={value!r}: must be {size} finite numbers")
    return out


def rotational_spring(K_o: Array, q_dc: Array) -> Array:
    """``K'_o ε = 2 E(η, ε)ᵀ K_o ε`` (N·m, planned frame), the same for ``q_dc`` and ``-q_dc``."""
    eta, eps = float(q_dc[0]), np.asarray(q_dc[1:], dtype=float)
    k_eps = K_o * eps
    # Eᵀ = η I + S(ε)
    return 2.0 * (eta * k_eps + cross(eps, k_eps))


def _spring_tuple(k: Sequence[float], q: Sequence[float]) -> tuple[float, float, float]:
    """:func:`rotational_spring` on floats: gains ``k`` (3), quaternion ``q`` (4)."""
    eta, e0, e1, e2 = q
    k0, k1, k2 = k[0] * e0, k[1] * e1, k[2] * e2
    return (
        2.0 * (eta * k0 + (e1 * k2 - e2 * k1)),
        2.0 * (eta * k1 + (e2 * k0 - e0 * k2)),
        2.0 * (eta * k2 + (e0 * k1 - e1 * k0)),
    )


def _translation_step(
    m: float, d: float, k: float, v: float, p: float, f: float, dt: float
) -> tuple[float, float, float]:
    """One axis of ``m Δp̈ + d Δṗ + k Δp = f``: new ``Δṗ``, ``Δp`` and ``Δp̈`` (module
    docstring's scheme: implicit damping, spring at the old deviation, position from the new
    speed)."""
    v_new = (m * v + dt * (f - k * p)) / (m + dt * d)
    p_new = p + dt * v_new
    return v_new, p_new, (f - d * v_new - k * p_new) / m


class ImpedanceFilter:
    """The compliant frame of paper B's position-based visual impedance (see module docstring).

    ``step`` advances the explicit :class:`ImpedanceState` by ``dt_s`` and returns the
    compliant frame for the planned frame given (the plan sampled at the end of the step).
    The state is kept on floats between steps; :attr:`state` reads it as arrays.
    """

    def __init__(self, gains: ImpedanceGains, state: ImpedanceState | None = None) -> None:
        self.gains = gains
        self.reset(state)

    def reset(self, state: ImpedanceState | None = None) -> None:
        """Restart from ``state`` (default: compliant frame = planned frame, at rest)."""
        s = state if state is not None else ImpedanceState()
        self._state: ImpedanceState | None = s
        self._dp: list[float] = s.dp.tolist()
        self._dv: list[float] = s.dv.tolist()
        self._q_dc: Sequence[float] = s.q_dc.tolist()
        self._dw: list[float] = s.dw.tolist()

    @property
    def state(self) -> ImpedanceState:
        """The deviation after the last step (arrays, built on demand)."""
        if self._state is None:
            self._state = ImpedanceState.unchecked(
                np.array(self._dp), np.array(self._dv), np.array(self._q_dc), np.array(self._dw)
            )
        return self._state

    @state.setter
    def state(self, value: ImpedanceState) -> None:
        self.reset(value)

    def step(
        self,
        dt_s: float,
        planned: FrameState,
        wrench: Array | Sequence[float],
        wrench_extra: Array | Sequence[float] | None = None,
    ) -> FrameState:
        """Advance by ``dt_s`` (s) under ``wrench`` (+ ``wrench_extra``); the compliant frame.

        ``wrench``/``wrench_extra``: ``[f; μ]`` (N, N·m) exerted on the tool, world frame,
        about the tool point; held over the step.
        """
        if not is_finite_real(dt_s) or not dt_s > 0.0:
            raise ImpedanceError(f"dt_s={dt_s!r}: must be a finite number > 0")
        # 3-vector algebra on Python floats: at 1 kHz numpy's per-call cost dominates here
        h = _finite_floats("wrench", wrench, 6)
        if wrench_extra is not None:
            extra = _finite_floats("wrench_extra", wrench_extra, 6)
            h = [a + b for a, b in zip(h, extra, strict=True)]
        dt = float(dt_s)
        g = self.gains
        f0, f1, f2, m0, m1, m2 = h

        # translation, per axis: M_p Δp̈ + D_p Δṗ + K_p Δp = f + f_extra
        (Mx, My, Mz), (Dx, Dy, Dz), (Kx, Ky, Kz) = g.M_p, g.D_p, g.K_p
        (vx, vy, vz), (px, py, pz) = self._dv, self._dp
        vx, px, ax = _translation_step(Mx, Dx, Kx, vx, px, f0, dt)
        vy, py, ay = _translation_step(My, Dy, Ky, vy, py, f1, dt)
        vz, pz, az = _translation_step(Mz, Dz, Kz, vz, pz, f2, dt)

        # rotation, same scheme on the quaternion; q_dc turns by dw expressed in "d":
        # M_o Δω̇ + D_o Δω + K'_o ε = R_dᵀ μ
        d = planned.floats
        q_d = d.q
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rotation_tuple(q_d)
        u0 = r00 * m0 + r10 * m1 + r20 * m2
        u1 = r01 * m0 + r11 * m1 + r21 * m2
        u2 = r02 * m0 + r12 * m1 + r22 * m2  # R_dᵀ μ
        (Mo0, Mo1, Mo2), (Do0, Do1, Do2) = g.M_o, g.D_o
        q_old = self._q_dc
        s0, s1, s2 = _spring_tuple(g.K_o, q_old)
        w0, w1, w2 = self._dw
        w0 = (Mo0 * w0 + dt * (u0 - s0)) / (Mo0 + dt * Do0)
        w1 = (Mo1 * w1 + dt * (u1 - s1)) / (Mo1 + dt * Do1)
        w2 = (Mo2 * w2 + dt * (u2 - s2)) / (Mo2 + dt * Do2)
        q_dc = unit_tuple(
            quat_multiply_tuple(quat_from_rotvec_tuple(w0 * dt, w1 * dt, w2 * dt), q_old)
        )
        if q_dc[0] < 0.0:  # same rotation; keeps the reported state on the short way
            q_dc = (-q_dc[0], -q_dc[1], -q_dc[2], -q_dc[3])
        s0, s1, s2 = _spring_tuple(g.K_o, q_dc)
        a0 = (u0 - Do0 * w0 - s0) / Mo0
        a1 = (u1 - Do1 * w1 - s1) / Mo1
        a2 = (u2 - Do2 * w2 - s2) / Mo2

        self._dp, self._dv, self._q_dc, self._dw = [px, py, pz], [vx, vy, vz], q_dc, [w0, w1, w2]
        self._state = None
        # the compliant frame: p_c = p_d + Δp, ω_c = ω_d + R_d Δω, α_c = α_d + R_d Δω̇ + ω_d × R_d Δω
        wx = r00 * w0 + r01 * w1 + r02 * w2
        wy = r10 * w0 + r11 * w1 + r12 * w2
        wz = r20 * w0 + r21 * w1 + r22 * w2
        (cx, cy, cz), (vdx, vdy, vdz), (ox, oy, oz) = d.p, d.v, d.omega
        (adx, ady, adz), (bx, by, bz) = d.a, d.alpha
        return FrameState.of_floats(
            FrameFloats(
                (cx + px, cy + py, cz + pz),
                unit_tuple(quat_multiply_tuple(q_d, q_dc)),
                (vdx + vx, vdy + vy, vdz + vz),
                (ox + wx, oy + wy, oz + wz),
                (adx + ax, ady + ay, adz + az),
                (
                    bx + (r00 * a0 + r01 * a1 + r02 * a2) + (oy * wz - oz * wy),
                    by + (r10 * a0 + r11 * a1 + r12 * a2) + (oz * wx - ox * wz),
                    bz + (r20 * a0 + r21 * a1 + r22 * a2) + (ox * wy - oy * wx),
                ),
            )
        )
