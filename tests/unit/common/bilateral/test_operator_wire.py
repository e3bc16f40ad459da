"""Operator input and feedback messages: round trips, and every kind of bad input counted."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.bilateral.operator_wire import (
    MAX_INPUT_BYTES,
    InputRejection,
    OperatorFeedback,
    OperatorInputDecoder,
    OperatorInputMessage,
    decode_feedback,
    encode_feedback,
    encode_input,
)

NOW = 1_000_000.0


def sample(seq: int = 0, t: float = NOW, inc: int = 7, **kw: object) -> OperatorInputMessage:
    base: dict[str, object] = dict(
        sid="s1", src="keyboard", inc=inc, seq=seq, t=t, f=(0.0, 0.0, 5.0), tau=(0.0, 0.0, 0.5)
    )
    base.update(kw)
    return OperatorInputMessage(**base)  # type: ignore[arg-type]


def wire(**override: object) -> bytes:
    data = msgpack.unpackb(encode_input(sample()))
    data.update(override)
    for key in [k for k, v in override.items() if v is KeyError]:
        del data[key]
    return bytes(msgpack.packb(data))


def test_round_trip() -> None:
    dec = OperatorInputDecoder("s1")
    msg = dec.decode(encode_input(sample()), NOW)
    assert msg == sample()
    assert dec.accepted == 1 and dec.rejected_total == 0


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xc1\xc1garbage", InputRejection.NOT_MSGPACK),
        ("not bytes", InputRejection.NOT_MSGPACK),
        (b"\x00" * (MAX_INPUT_BYTES + 1), InputRejection.TOO_LARGE),
        (msgpack.packb([1, 2, 3]), InputRejection.NOT_A_MAP),
        (wire(v=2), InputRejection.BAD_VERSION),
        (wire(v=True), InputRejection.BAD_VERSION),
        (wire(kind="operator_feedback"), InputRejection.BAD_SCHEMA),
        (wire(extra=1), InputRejection.BAD_SCHEMA),
        (wire(tau=KeyError), InputRejection.BAD_SCHEMA),
        (wire(f=[1.0, 2.0]), InputRejection.BAD_SCHEMA),
        (wire(f=[True, 0.0, 0.0]), InputRejection.BAD_SCHEMA),
        (wire(seq=-1), InputRejection.BAD_SCHEMA),
        (wire(inc=0), InputRejection.BAD_SCHEMA),
        (wire(src="a b"), InputRejection.BAD_SCHEMA),
        (wire(sid="other"), InputRejection.WRONG_SID),
        (wire(f=[math.nan, 0.0, 0.0]), InputRejection.NOT_FINITE),
        (wire(tau=[0.0, math.inf, 0.0]), InputRejection.NOT_FINITE),
        (wire(t=math.nan), InputRejection.NOT_FINITE),
        (wire(f=[0.0, 0.0, 1e5]), InputRejection.OUT_OF_BOUNDS),
        (wire(tau=[-1e4, 0.0, 0.0]), InputRejection.OUT_OF_BOUNDS),
        (wire(t=NOW - 1.0), InputRejection.STALE),
        (wire(t=NOW + 1.0), InputRejection.FUTURE),
    ],
)
def test_bad_input_is_counted_by_reason_and_never_raises(
    payload: object, reason: InputRejection
) -> None:
    dec = OperatorInputDecoder("s1")
    assert dec.decode(payload, NOW) is None
    assert dec.rejections == {reason.value: 1}
    assert dec.accepted == 0


def test_source_filter() -> None:
    dec = OperatorInputDecoder("s1", source="gamepad")
    assert dec.decode(encode_input(sample()), NOW) is None
    assert dec.rejections == {"wrong_source": 1}
    assert dec.decode(encode_input(sample(src="gamepad")), NOW) is not None


def test_order_within_and_across_incarnations() -> None:
    dec = OperatorInputDecoder("s1")
    assert dec.decode(encode_input(sample(seq=5, t=NOW - 0.1)), NOW) is not None
    assert dec.decode(encode_input(sample(seq=5, t=NOW - 0.05)), NOW) is None  # replay
    assert dec.decode(encode_input(sample(seq=4, t=NOW - 0.05)), NOW) is None  # older seq
    # a new operator process (another incarnation) counts from 0: accepted when newer in time
    assert dec.decode(encode_input(sample(seq=0, inc=8, t=NOW - 0.2)), NOW) is None
    assert dec.decode(encode_input(sample(seq=0, inc=8, t=NOW - 0.01)), NOW) is not None
    assert dec.rejections == {"stale_seq": 3}


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_random_bytes_never_raise(payload: bytes) -> None:
    dec = OperatorInputDecoder("s1")
    dec.decode(payload, NOW)
    assert dec.accepted + dec.rejected_total == 1


@settings(max_examples=200, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["v", "kind", "sid", "src", "inc", "seq", "t", "f", "tau", "x"]),
        st.one_of(
            st.none(),
            st.booleans(),
            st.integers(-(2**64), 2**64),
            st.floats(allow_nan=True),
            st.text(max_size=5),
            st.lists(st.floats(allow_nan=True), max_size=4),
        ),
    )
)
def test_random_maps_never_raise(data: dict[str, object]) -> None:
    dec = OperatorInputDecoder("s1")
    try:
        payload = msgpack.packb(data)
    except (OverflowError, TypeError):
        return
    dec.decode(payload, NOW)
    assert dec.accepted + dec.rejected_total == 1


def feedback() -> OperatorFeedback:
    return OperatorFeedback(
        sid="s1",
        seq=3,
        t=NOW,
        ts=1.25,
        f=(0.1, -0.2, 0.3),
        tau=(0.0, 0.0, 0.01),
        f_op=(0.0, 0.0, 4.0),
        tau_op=(0.0, 0.0, 0.0),
        mode="engaged",
        alpha=1.0,
        op="live",
        d_s2m=0.88,
        gap=None,
        d_m2s=0.54,
    )


def test_feedback_round_trip_and_bad_feedback_is_none() -> None:
    fb = feedback()
    assert decode_feedback(encode_feedback(fb), "s1") == fb
    assert decode_feedback(encode_feedback(fb), "other") is None
    assert decode_feedback(b"\x93junk") is None
    data = msgpack.unpackb(encode_feedback(fb))
    data["f"] = [math.nan, 0.0, 0.0]
    assert decode_feedback(msgpack.packb(data)) is None
