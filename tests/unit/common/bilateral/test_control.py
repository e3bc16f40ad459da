"""Tests of common.bilateral.control: paper A's laws (eqs. 16-17, 38-39, 51-52) at hand-computed
inputs.

States are observer estimates in the camera frame: p_co (m), ζ_co (rad), v (m/s), ω (rad/s);
outputs are body force (N) and torque (N m). Gains are diagonals, chosen different per axis so
that a law that mixes axes fails.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from zenoh_teleop.common.bilateral.control import (
    AttitudeCoordinationLaw,
    BilateralController,
    RobotState,
)
from zenoh_teleop.common.config import ControlConfig
from zenoh_teleop.common.math.geometry import sk_vee


def _vec(x: Array) -> tuple[float, float, float]:
    return (float(x[0]), float(x[1]), float(x[2]))


class _PaperLawAdapter:
    """A fresh BilateralController (``law = "paper"``) that has received ``peer``."""

    cfg: ControlConfig

    def _wrench(self, own: RobotState, peer: RobotState | None):  # type: ignore[no-untyped-def]
        ctl = BilateralController(self.cfg, "master")
        if peer is not None:
            ctl.receive(peer, {}, 0.0)
        return ctl.wrench(own, 0.002)


class BilateralPositionLaw(_PaperLawAdapter):
    """Eqs. 51-52 as the product computes them (the position channel)."""

    def __init__(self, K_p: Array, K_v: Array, damping: Array) -> None:
        d = _vec(damping)
        self.cfg = ControlConfig(law="paper", K_p=_vec(K_p), K_v=_vec(K_v), damping_m=d)

    def force(self, own: RobotState, peer: RobotState | None) -> Array:
        return np.asarray(self._wrench(own, peer).force)


class BilateralAttitudeLaw(_PaperLawAdapter):
    """Eqs. 16-17 as the product computes them (the attitude channel, ``law = "paper"``)."""

    def __init__(self, K_zeta: Array, K_omega: Array, damping: Array) -> None:
        d = _vec(damping)
        self.cfg = ControlConfig(
            law="paper",
            attitude="bilateral",
            K_zeta=_vec(K_zeta),
            K_omega=_vec(K_omega),
            damping_m=d,
        )

    def torque(self, own: RobotState, peer: RobotState | None) -> Array:
        return np.asarray(self._wrench(own, peer).torque)


Array = NDArray[np.float64]

K_A = np.array([30.0, 20.0, 10.0])
K_B = np.array([10.0, 5.0, 2.0])
ZERO3 = np.zeros(3)


def state(
    p: tuple[float, ...] = (0.0, 0.0, 2.0),
    zeta: tuple[float, ...] = (0.0, 0.0, 0.0),
    v: tuple[float, ...] = (0.0, 0.0, 0.0),
    omega: tuple[float, ...] = (0.0, 0.0, 0.0),
) -> RobotState:
    return RobotState(np.array(p), np.array(zeta), np.array(v), np.array(omega))


def test_position_law_eqs_51_52_hand_computed() -> None:
    law = BilateralPositionLaw(K_p=K_A, K_v=K_B, damping=ZERO3)
    own = state(p=(1.0, 2.0, 3.0), v=(0.1, 0.0, -0.5))
    peer = state(p=(0.5, 1.0, 1.0), v=(0.0, 0.2, 0.5))
    # -K_v (v_own - v_peer) = -[10*0.1, 5*(-0.2), 2*(-1.0)] = [-1, 1, 2]
    # K_p (p_own - p_peer) = [30*0.5, 20*1, 10*2] = [15, 20, 20]
    np.testing.assert_allclose(law.force(own, peer), [14.0, 21.0, 22.0], atol=1e-12)


def test_bilateral_attitude_law_eqs_16_17_hand_computed() -> None:
    law = BilateralAttitudeLaw(K_zeta=K_A, K_omega=K_B, damping=ZERO3)
    own = state(zeta=(0.1, 0.0, 0.3), omega=(0.2, 0.0, 0.0))
    peer = state(zeta=(0.0, 0.2, 0.1), omega=(0.0, 0.4, -0.1))
    # -K_ω (ω_own - ω_peer) = -[10*0.2, 5*(-0.4), 2*0.1] = [-2, 2, -0.2]
    # K_ζ (ζ_own - ζ_peer) = [30*0.1, 20*(-0.2), 10*0.2] = [3, -4, 2]
    np.testing.assert_allclose(law.torque(own, peer), [1.0, -2.0, 1.8], atol=1e-12)


def test_coordination_law_eqs_38_39_hand_computed_about_x() -> None:
    # own rotated by a about x, peer at identity: R_peer r(R_own) = sin(a) x and
    # R_own r(R_ownᵀ) = -sin(a) x (x is fixed by R_own), so the coupling is 2 sin(a) x.
    a = 0.4
    law = AttitudeCoordinationLaw(K_r=K_A, K_omega=K_B, damping=ZERO3)
    own = state(zeta=(a, 0.0, 0.0), omega=(0.1, -0.2, 0.3))
    peer = state(omega=(5.0, 5.0, 5.0))  # the peer's velocity plays no part (local damping)
    expected = np.array([30.0 * 2.0 * math.sin(a), 0.0, 0.0]) - K_B * own.omega
    np.testing.assert_allclose(law.torque(own, peer), expected, atol=1e-12)


@pytest.mark.parametrize(("a", "b"), [(math.pi / 3, math.pi / 6), (0.1, 1.2), (-2.5, 2.5)])
def test_coordination_law_for_yaw_only_is_2_kr_sin_of_the_difference(a: float, b: float) -> None:
    K_r = np.array([4.0, 4.0, 25.0])
    law = AttitudeCoordinationLaw(K_r=K_r, K_omega=K_B, damping=ZERO3)
    tau = law.torque(state(zeta=(0.0, 0.0, a)), state(zeta=(0.0, 0.0, b)))
    np.testing.assert_allclose(tau, [0.0, 0.0, 2.0 * 25.0 * math.sin(a - b)], atol=1e-12)


def test_coordination_law_copies_its_gains_and_keeps_them_read_only() -> None:
    """torque() works on floats taken at construction: the gains can change neither through
    the caller's arrays nor through the law's attributes."""
    K_r, K_omega, d = np.array(K_A), np.array(K_B), np.array([0.5, 0.5, 0.5])
    law = AttitudeCoordinationLaw(K_r=K_r, K_omega=K_omega, damping=d)
    own, peer = state(zeta=(0.1, -0.2, 0.3), omega=(0.1, 0.2, -0.3)), state(zeta=(0.0, 0.2, 0.1))
    before = law.torque(own, peer)
    assert not any(np.shares_memory(a, b) for a, b in ((law.K_r, K_r), (law.K_omega, K_omega)))
    K_r *= 10.0  # the caller's arrays are not the law's
    K_omega[:] = 0.0
    for gains in (law.K_r, law.K_omega, law.damping):
        with pytest.raises(ValueError, match="read-only"):
            gains[0] = 1e3
    assert law.torque(own, peer) == before


def test_coordination_law_matches_2_sk_of_relative_rotation() -> None:
    # R_p sk(R_pᵀR_o)^∨ - R_o sk(R_oᵀR_p)^∨ = 2 sk(R_o R_pᵀ)^∨, using R sk(A)^∨ = sk(R A Rᵀ)^∨
    rng = np.random.default_rng(7)
    law = AttitudeCoordinationLaw(K_r=K_A, K_omega=K_B, damping=ZERO3)
    for _ in range(20):
        r_own, r_peer = Rotation.random(2, random_state=rng)
        own = state(zeta=tuple(r_own.as_rotvec()))
        peer = state(zeta=tuple(r_peer.as_rotvec()))
        rel = r_own.as_matrix() @ r_peer.as_matrix().T
        np.testing.assert_allclose(law.torque(own, peer), K_A * 2.0 * sk_vee(rel), atol=1e-12)


def _laws() -> list[BilateralPositionLaw | BilateralAttitudeLaw | AttitudeCoordinationLaw]:
    return [
        BilateralPositionLaw(K_p=K_A, K_v=K_B, damping=ZERO3),
        BilateralAttitudeLaw(K_zeta=K_A, K_omega=K_B, damping=ZERO3),
        AttitudeCoordinationLaw(K_r=K_A, K_omega=K_B, damping=ZERO3),
    ]


def _output(law: object, own: RobotState, peer: RobotState | None) -> Array:
    if isinstance(law, BilateralPositionLaw):
        return law.force(own, peer)
    assert isinstance(law, BilateralAttitudeLaw | AttitudeCoordinationLaw)
    return np.asarray(law.torque(own, peer))


@pytest.mark.parametrize("law", _laws(), ids=lambda law: type(law).__name__)
def test_master_and_slave_outputs_are_opposite_at_rest(law: object) -> None:
    m = state(p=(0.3, -0.2, 2.0), zeta=(0.1, -0.3, 1.0))
    s = state(p=(-0.1, 0.4, 2.5), zeta=(-0.2, 0.2, 0.4))
    f_master = _output(law, own=m, peer=s)
    f_slave = _output(law, own=s, peer=m)
    assert np.linalg.norm(f_master) > 1.0  # the states differ, so the coupling is not zero
    np.testing.assert_allclose(f_master, -f_slave, atol=1e-12)


def test_relative_damping_is_antisymmetric_in_velocities() -> None:
    law = BilateralPositionLaw(K_p=K_A, K_v=K_B, damping=ZERO3)
    m = state(v=(0.2, -0.1, 0.3))
    s = state(v=(-0.4, 0.0, 0.1))
    np.testing.assert_allclose(law.force(m, s), -law.force(s, m), atol=1e-12)
    np.testing.assert_allclose(law.force(m, s), -K_B * (m.v - s.v), atol=1e-12)


def test_damping_injection_adds_minus_d_v_own() -> None:
    d = np.array([1.0, 2.0, 3.0])
    own = state(p=(1.0, 2.0, 3.0), zeta=(0.1, 0.2, 0.3), v=(0.5, -0.5, 1.0), omega=(0.2, 0.4, -1.0))
    peer = state(p=(0.0, 1.0, 2.0), zeta=(0.0, 0.1, 0.2), v=(0.1, 0.1, 0.1), omega=(-0.3, 0.0, 0.5))
    pairs = [
        (BilateralPositionLaw(K_A, K_B, ZERO3), BilateralPositionLaw(K_A, K_B, d), own.v),
        (BilateralAttitudeLaw(K_A, K_B, ZERO3), BilateralAttitudeLaw(K_A, K_B, d), own.omega),
        (AttitudeCoordinationLaw(K_A, K_B, ZERO3), AttitudeCoordinationLaw(K_A, K_B, d), own.omega),
    ]
    for plain, damped, own_rate in pairs:
        np.testing.assert_allclose(
            _output(damped, own, peer) - _output(plain, own, peer), -d * own_rate, atol=1e-12
        )
        np.testing.assert_allclose(
            _output(damped, own, None) - _output(plain, own, None), -d * own_rate, atol=1e-12
        )


def test_peer_none_gives_only_local_terms() -> None:
    own = state(p=(1.0, 2.0, 3.0), zeta=(0.1, 0.2, 0.3), v=(0.5, -0.5, 1.0), omega=(0.2, 0.4, -1.0))
    # without damping the bilateral laws have no local term at all
    np.testing.assert_array_equal(BilateralPositionLaw(K_A, K_B, ZERO3).force(own, None), ZERO3)
    np.testing.assert_array_equal(BilateralAttitudeLaw(K_A, K_B, ZERO3).torque(own, None), ZERO3)
    # the coordination law's K_ω is local damping and stays
    np.testing.assert_allclose(
        AttitudeCoordinationLaw(K_A, K_B, ZERO3).torque(own, None), -K_B * own.omega, atol=1e-12
    )


def test_controller_picks_the_bilateral_attitude_law_and_its_gains() -> None:
    cfg = ControlConfig(
        attitude="bilateral",
        K_p=(30.0, 20.0, 10.0),
        K_v=(10.0, 5.0, 2.0),
        K_zeta=(5.0, 6.0, 7.0),
        K_omega=(1.0, 2.0, 3.0),
        K_r=(99.0, 99.0, 99.0),
        damping_m=(0.5, 0.5, 0.5),
        damping_s=(4.0, 4.0, 4.0),
    )
    ctl = BilateralController(cfg, "master")
    assert "att" in ctl.laws and ctl.coordination is None
    own = state(p=(1.0, 1.0, 3.0), zeta=(0.1, 0.2, 0.3), v=(1.0, 0.0, 0.0), omega=(0.0, 1.0, 0.0))
    peer = state(p=(0.0, 0.0, 2.0), zeta=(0.0, 0.0, 0.0))
    ctl.receive(peer, {}, 0.0)
    w = ctl.wrench(own, 0.002)
    np.testing.assert_allclose(w.force, [30.0 - 10.0 - 0.5, 20.0, 10.0], atol=1e-12)
    np.testing.assert_allclose(w.torque, [0.5, 1.2 - 2.0 - 0.5, 2.1], atol=1e-12)


def test_controller_picks_the_coordination_law_and_side_damping() -> None:
    cfg = ControlConfig(
        attitude="coordination",
        K_r=(1.0, 1.0, 25.0),
        K_omega=(2.5, 2.5, 2.5),
        damping_m=(1.0, 1.0, 1.0),
        damping_s=(10.0, 10.0, 10.0),
    )
    own = state(zeta=(0.0, 0.0, 0.5), v=(0.0, 0.0, 1.0), omega=(0.0, 0.0, 1.0))
    peer = state(zeta=(0.0, 0.0, 0.2))
    for side, d in (("master", 1.0), ("slave", 10.0)):
        ctl = BilateralController(cfg, side)
        assert isinstance(ctl.coordination, AttitudeCoordinationLaw)
        ctl.receive(peer, {}, 0.0)
        w = ctl.wrench(own, 0.002)
        tau_z = 2.0 * 25.0 * math.sin(0.3) - (2.5 + d) * 1.0
        np.testing.assert_allclose(w.torque, [0.0, 0.0, tau_z], atol=1e-12)
        np.testing.assert_allclose(w.force, [0.0, 0.0, -10.0 * 1.0 - d * 1.0], atol=1e-12)


def test_controller_rejects_an_unknown_side() -> None:
    with pytest.raises(ValueError, match="side='peer'"):
        BilateralController(ControlConfig(), "peer")


def test_controller_rejects_an_unknown_attitude_law() -> None:
    # the config already refuses it; bypass that to test the controller's own guard
    with pytest.raises(ValueError, match="attitude"):
        dataclasses.replace(ControlConfig(), attitude="bilaterl")
    cfg = ControlConfig()
    object.__setattr__(cfg, "attitude", "bilaterl")
    with pytest.raises(ValueError, match="attitude"):
        BilateralController(cfg, "master")


def test_each_channel_receives_its_own_fields_whatever_set_the_peer_sends() -> None:
    ctl = BilateralController(ControlConfig(attitude="bilateral", law="wave"), "slave")
    pos, att = ctl.laws["pos"], ctl.laws["att"]
    peer = state()
    full = {"pos.e_in": (1.0, 2.0, 3.0), "att.e_in": (4.0, 5.0, 6.0), "d_rx": 0.5, "x.e_in": 1.0}
    ctl.receive(peer, full, 1.0)
    assert pos.peer_e_in == (1.0, 2.0, 3.0) and att.peer_e_in == (4.0, 5.0, 6.0)
    # another field set from the same peer (the routes are kept per set), then the first again
    ctl.receive(peer, {"att.e_in": (7.0, 8.0, 9.0), "pos.e_out": (0.5, 0.5, 0.5)}, 2.0)
    assert pos.peer_e_in == (1.0, 2.0, 3.0) and pos.peer_e_out == (0.5, 0.5, 0.5)
    assert att.peer_e_in == (7.0, 8.0, 9.0)
    ctl.receive(peer, {**full, "pos.e_in": (0.0, 0.0, 1.0), "att.e_in": 3.0}, 3.0)
    assert pos.peer_e_in == (0.0, 0.0, 1.0) and att.peer_e_in == (7.0, 8.0, 9.0)  # 3.0 ignored
