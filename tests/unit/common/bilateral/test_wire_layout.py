"""The precompiled message layouts: canonical msgpack, and a fixed-layout decode that agrees with
the full decoder on every message (accepted or rejected, and why)."""

from __future__ import annotations

import math
import struct
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.bilateral.messages import (
    StateDecoder,
    StateEncoder,
    StateMessage,
    encode,
)
from zenoh_teleop.common.bilateral.wire_layout import WireLayout, extra_shape

SID = "lay-1"
NOW = 1.7e9
EXTRA = {"pos.e_in": (1.0, 2.0, 3.0), "pos.e_out": (0.5, 0.0, 0.25), "att.k": 4.0}


def message(seq: int = 0, **changes: Any) -> StateMessage:
    fields: dict[str, Any] = {
        "sid": SID,
        "role": "master",
        "seq": seq,
        "t": NOW - 1.0 + seq * 0.002,
        "ts": seq * 0.002,
        "p": np.array([0.1, -0.2, 2.5]),
        "zeta": np.array([0.0, 0.0, 1.0]),
        "vel": np.array([0.01, 0.0, -0.3]),
        "omega": np.zeros(3),
        "f": np.array([-5.0, 5.0, 10.0]),
        "tau": np.array([0.0, 0.0, 1.0]),
        "mode": "engaged",
        "extra": EXTRA,
        "inc": 77,
    }
    fields.update(changes)
    return StateMessage(**fields)


def test_canonical_bytes_are_the_same_msgpack_map() -> None:
    msg = message(3)
    data = StateEncoder().encode(msg)
    obj = msgpack.unpackb(data, raw=False)
    assert list(obj)[:4] == ["v", "sid", "role", "mode"]
    assert obj["seq"] == 3 and obj["inc"] == 77 and obj["t"] == msg.t
    assert obj["p"] == msg.p.tolist() and obj["x"]["pos.e_in"] == list(EXTRA["pos.e_in"])
    assert obj["x"]["att.k"] == 4.0
    assert data == encode(msg)  # the cached and the one-off encoder write the same bytes
    assert data[data.index(b"\xa3seq") + 4] == 0xCF  # uint 64, whatever its value


def test_layout_packs_and_unpacks_its_numbers() -> None:
    layout = WireLayout.compile(SID, "slave", "hold", extra_shape(EXTRA.items()))
    numbers = [5, 9, 1.5, 2.5, *range(18), 1.0, 2.0, 3.0, 0.5, 0.0, 0.25, 4.0]
    data = layout.pack(numbers)
    assert len(data) == layout.size
    assert layout.unpack(data) == tuple(numbers)
    assert layout.unpack(data[:-1]) is None
    tampered = bytearray(data)
    tampered[3] ^= 1  # inside the constant "sid" run
    assert layout.unpack(bytes(tampered)) is None


def test_unpack_checks_every_constant_byte_and_no_number_byte() -> None:
    layout = WireLayout.compile(SID, "master", "engaged", extra_shape(EXTRA.items()))
    data = layout.pack([5, 9, 1.5, 2.5, *map(float, range(18)), 1.0, 2.0, 3.0, 0.5, 0.0, 0.25, 4.0])
    number_bytes: set[int] = set()
    offset = 0
    for const in layout.consts[:-1]:
        offset += len(const)
        number_bytes.update(range(offset, offset + 8))
        offset += 8
    for i in range(len(data)):
        tampered = bytearray(data)
        tampered[i] ^= 0x40
        numbers = layout.unpack(bytes(tampered))
        if i in number_bytes:
            assert numbers is not None and numbers != layout.unpack(data), i
        else:
            assert numbers is None, i


def test_later_messages_take_the_fixed_layout() -> None:
    enc, dec = StateEncoder(), StateDecoder(SID, "master")
    first = dec.decode(enc.encode(message(0)), NOW)
    assert first is not None
    assert len(dec._by_size) == 1  # learned from the first, fully checked message
    calls = []
    full = dec._decode_full
    dec._decode_full = lambda *a: calls.append(a) or full(*a)  # type: ignore[method-assign]
    second = dec.decode(enc.encode(message(1)), NOW)
    assert second is not None and calls == []
    assert second.seq == 1 and second.mode == "engaged" and second.inc == 77
    assert second.extra == EXTRA and type(second.p) is tuple  # immutable, like the extra
    np.testing.assert_array_equal(second.f, [-5.0, 5.0, 10.0])


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"p": np.array([math.nan, 0.0, 0.0])}, "not_finite"),
        ({"f": np.array([0.0, math.inf, 0.0])}, "not_finite"),
        ({"t": math.nan}, "not_finite"),
        ({"ts": -1.0}, "out_of_bounds"),
        ({"p": np.array([1e3, 0.0, 0.0])}, "out_of_bounds"),
        ({"extra": {**EXTRA, "att.k": math.nan}}, "not_finite"),
        ({"extra": {**EXTRA, "att.k": 2e6}}, "out_of_bounds"),
        ({"t": NOW + 60.0}, "future_timestamp"),
        ({"seq": 0}, "stale_seq"),
        ({"inc": 5}, "other_incarnation"),
    ],
)
def test_a_bad_message_of_a_learned_layout_is_rejected_by_reason(
    changes: dict[str, Any], reason: str
) -> None:
    enc, dec = StateEncoder(), StateDecoder(SID, "master")
    dec.expect_incarnation(77)
    assert dec.decode(enc.encode(message(0)), NOW) is not None
    assert dec.decode(enc.encode(message(**{"seq": 1, **changes})), NOW) is None
    assert dec.rejections == {reason: 1}
    assert dec.decode(enc.encode(message(2)), NOW) is not None  # and the stream goes on


finite = st.floats(-200.0, 200.0, allow_nan=False)
number = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.floats(-1e7, 1e7))


@settings(max_examples=100, deadline=None)
@given(
    values=st.lists(number, min_size=25, max_size=25),
    seq=st.integers(0, 2**64 - 1),
    t=st.one_of(st.floats(0.0, NOW + 10.0), st.just(-1.0), st.just(math.nan)),
)
def test_fixed_and_full_decoders_agree(values: list[float], seq: int, t: float) -> None:
    """Any numbers in a learned layout: same accept/reject, same reason, same message."""
    layout = WireLayout.compile(SID, "master", "align", extra_shape(EXTRA.items()))
    data = layout.pack([seq, 77, t, 1.0, *values[:18], *values[18:]])
    fast, full = StateDecoder(SID, "master"), StateDecoder(SID, "master")
    fast._by_size[layout.size] = layout
    a, b = fast.decode(data, NOW), full.decode(data, NOW)  # `full` has no layout yet
    assert fast.rejections == full.rejections
    if a is None or b is None:
        assert a is None and b is None
        return
    for name in ("sid", "role", "seq", "t", "ts", "mode", "inc"):
        assert getattr(a, name) == getattr(b, name)
    for name in ("p", "zeta", "vel", "omega", "f", "tau"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert dict(a.extra) == dict(b.extra)


def test_an_encoder_error_still_names_the_field() -> None:
    with pytest.raises(ValueError, match="extra"):
        StateEncoder().encode(message(0, extra={"pos.e_in": ("a", 1.0, 2.0)}))
    enc = StateEncoder()
    enc.encode(message(0))
    with pytest.raises(ValueError, match="extra"):
        enc.encode(message(1, extra={**EXTRA, "att.k": "x"}))
    assert struct.calcsize(">d") == 8


def test_extra_values_of_layouts_with_none_one_and_several_extra_fields() -> None:
    head = [5, 9, 1.5, 2.5, *map(float, range(18))]
    for shape, tail, expected in (
        ((), [], {}),
        ((("d_rx", -1),), [0.5], {"d_rx": 0.5}),
        ((("pos.e_in", 3),), [1.0, 2.0, 3.0], {"pos.e_in": (1.0, 2.0, 3.0)}),
        (
            (("pos.e_in", 3), ("d_rx", -1)),
            [1.0, 2.0, 3.0, 0.5],
            {"pos.e_in": (1.0, 2.0, 3.0), "d_rx": 0.5},
        ),
    ):
        layout = WireLayout.compile(SID, "master", "engaged", shape)
        numbers = layout.unpack(layout.pack([*head, *tail]))
        assert numbers is not None and layout.extra_values(numbers) == expected
