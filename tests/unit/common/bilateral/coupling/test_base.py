"""Gains validation, the law factory and the message-field conventions shared by all laws."""

from __future__ import annotations

import numpy as np
import pytest

from zenoh_teleop.common.bilateral.control import RobotState
from zenoh_teleop.common.bilateral.coupling import (
    LAW_NAMES,
    ChannelSample,
    CouplingConfigError,
    CouplingGains,
    PaperLaw,
    make_law,
)


def _sample(q: list[float], qdot: list[float]) -> ChannelSample:
    return ChannelSample(np.array(q), np.array(qdot))


def test_gains_accept_scalars_and_sequences_as_float_tuples() -> None:
    g = CouplingGains(K_p=30, damping=[1, 2, 3], delay_hint_s=1)
    assert g.K_p == (30.0, 30.0, 30.0)
    assert g.damping == (1.0, 2.0, 3.0)
    assert g.delay_hint_s == 1.0 and isinstance(g.delay_hint_s, float)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"K_p": -1.0}, r"coupling\.K_p = -1\.0: .* in \[0, 1e\+06\]"),
        ({"wave_b": 0.0}, r"coupling\.wave_b = 0\.0: .* in \(0, 1e\+06\]"),
        ({"damping": (1.0, float("nan"), 1.0)}, r"coupling\.damping = .*nan"),
        ({"K_v": (1.0, 2.0)}, r"coupling\.K_v = \(1\.0, 2\.0\): must be a number or 3 numbers"),
        ({"popc_share": 1.5}, r"coupling\.popc_share = 1\.5: .* in \[0, 1\]"),
        ({"delay_hint_s": "1"}, r"coupling\.delay_hint_s = '1': must be a number"),
        ({"popc_mass": True}, r"coupling\.popc_mass = True"),
    ],
)
def test_gains_reject_bad_values_naming_field_value_and_range(
    kwargs: dict[str, object], message: str
) -> None:
    with pytest.raises(CouplingConfigError, match=message):
        CouplingGains(**kwargs)  # type: ignore[arg-type]


def test_make_law_builds_every_law_for_both_sides_and_rejects_unknowns() -> None:
    g = CouplingGains()
    for name in LAW_NAMES:
        for side in ("master", "slave"):
            assert make_law(name, side, g).side == side
    with pytest.raises(CouplingConfigError, match=r"coupling law = 'pd': must be one of paper"):
        make_law("pd", "master", g)
    with pytest.raises(CouplingConfigError, match=r"side = 'left': must be 'master' or 'slave'"):
        make_law("paper", "left", g)


@pytest.mark.parametrize("name", LAW_NAMES)
@pytest.mark.parametrize("side", ["master", "slave"])
def test_outgoing_fields_are_bare_short_and_round_trip_through_receive(
    name: str, side: str
) -> None:
    """Bare names (the caller prefixes them), 3 floats each, at most 4 per channel."""
    law = make_law(name, side, CouplingGains())
    law.update(_sample([0.1, 0.0, -0.2], [0.3, 0.0, 0.1]), 0.002)
    fields = law.outgoing()
    assert {"e_in", "e_out"} <= fields.keys()
    assert len(fields) <= 4
    for key, value in fields.items():
        assert "." not in key
        assert len(value) == 3 and all(isinstance(x, float) for x in value)
    peer = make_law(name, "slave" if side == "master" else "master", CouplingGains())
    peer.receive(fields, _sample([0.1, 0.0, -0.2], [0.3, 0.0, 0.1]), 0.0)
    assert peer.peer_e_in == pytest.approx(np.array(fields["e_in"]))


def test_receive_keeps_the_newest_message_and_counts_stale_ones() -> None:
    law = PaperLaw("master", CouplingGains())
    law.receive({"e_in": (1.0, 1.0, 1.0)}, _sample([1, 0, 0], [0, 0, 0]), sent_at_s=2.0)
    law.receive({"e_in": (0.5, 0.5, 0.5)}, _sample([9, 9, 9], [0, 0, 0]), sent_at_s=1.0)
    law.receive({"e_in": (7.0,)}, _sample([2, 0, 0], [0, 0, 0]), sent_at_s=3.0)  # malformed field
    law.receive({"e_in": 7.0}, _sample([2, 0, 0], [0, 0, 0]), sent_at_s=4.0)  # type: ignore[dict-item]
    assert law.stale_messages == 1
    assert law.peer is not None and law.peer.q[0] == 2.0
    assert law.peer_e_in == pytest.approx([1.0, 1.0, 1.0])  # kept: the newer field was bad


def test_update_rejects_a_non_positive_period() -> None:
    with pytest.raises(ValueError, match=r"dt_s = 0\.0: must be > 0"):
        PaperLaw("master", CouplingGains()).update(_sample([0, 0, 0], [0, 0, 0]), 0.0)


def test_paper_law_in_channel_coordinates_matches_common_control() -> None:
    """With q = -p_co and qdot = v, F_own equals control.py's eq. 51-52 force."""
    K_p, K_v, d = np.array([30.0, 20.0, 10.0]), np.array([10.0, 5.0, 1.0]), np.array([1.0, 2, 3])
    own = RobotState(
        np.array([0.1, -0.4, -2.0]), np.zeros(3), np.array([0.2, 0.1, -0.3]), np.zeros(3)
    )
    peer = RobotState(
        np.array([0.5, 0.2, -1.0]), np.zeros(3), np.array([-0.1, 0.0, 0.4]), np.zeros(3)
    )
    law = PaperLaw("master", CouplingGains(K_p=tuple(K_p), K_v=tuple(K_v), damping=tuple(d)))
    law.receive({}, ChannelSample(-peer.p_co, peer.v), 0.0)
    force = law.update(ChannelSample(-own.p_co, own.v), 0.002)
    # control.py's form of eq. 51-52: f = -K_v (v_own - v_peer) + K_p (p_own - p_peer) - d v_own
    ref = -K_v * (own.v - peer.v) + K_p * (own.p_co - peer.p_co) - d * own.v
    assert force == pytest.approx(ref)
