"""Tests of the v1 wire schema: exact round trip, one test per rejection reason, fuzzing."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.bilateral.messages import (
    MAX_EXTRA_ENTRIES,
    MAX_EXTRA_LIST_LEN,
    MAX_SEQ,
    SCHEMA_VERSION,
    MessageConfigError,
    MessageEncodeError,
    PhysicalBounds,
    Rejection,
    StateDecoder,
    StateEncoder,
    StateMessage,
    encode,
    new_incarnation,
)

SID = "run-42_a"
NOW = 1.7e9  # receiver wall clock used throughout (s)
VECTOR_KEYS = ("p", "zeta", "vel", "omega", "f", "tau")
NUMERIC_KEYS = ("seq", "inc", "t", "ts")
STRING_KEYS = ("sid", "role", "mode")


def make_message(seq: Any = 0, **changes: Any) -> StateMessage:
    fields: dict[str, Any] = {
        "sid": SID,
        "role": "master",
        "seq": seq,
        "t": NOW - 0.5,
        "ts": 12.25,
        "p": np.array([0.01, -0.02, 0.35]),
        "zeta": np.array([0.1, -0.2, 3.0]),
        "vel": np.array([0.001, 0.0, -0.05]),
        "omega": np.array([0.0, 0.3, -0.1]),
        "f": np.array([1.5, -2.0, 9.81]),
        "tau": np.array([0.01, 0.02, -0.03]),
        "mode": "engaged",
        "extra": {},
    }
    fields.update(changes)
    return StateMessage(**fields)


def wire(**changes: Any) -> dict[str, Any]:
    """A valid v2 wire map (seq 0); keyword arguments replace (or, set to DROP, remove) keys."""
    out: dict[str, Any] = msgpack.unpackb(encode(make_message()))
    for key, value in changes.items():
        if value is DROP:
            del out[key]
        else:
            out[key] = value
    return out


DROP = object()


def pack(obj: object) -> bytes:
    return bytes(msgpack.packb(obj, use_bin_type=True))


def decoder(**kwargs: Any) -> StateDecoder:
    return StateDecoder(SID, "master", **kwargs)


def assert_same(a: StateMessage, b: StateMessage) -> None:
    for name in StateMessage._fields:
        x, y = getattr(a, name), getattr(b, name)
        if name in VECTOR_KEYS:
            # decoded vectors are tuples of three floats, equal to what was sent
            assert type(y) is tuple and len(y) == 3 and all(type(e) is float for e in y)
            assert [float(e) for e in x] == list(y), name  # exact, not approximate
        elif name == "extra":
            assert dict(x) == dict(y)
        else:
            assert x == y, name
            assert type(x) is type(y), name


# ---------------------------------------------------------------- round trip


def test_round_trip_is_exact() -> None:
    msg = make_message(seq=7, extra={"u": 0.125, "w": (1.0, -2.5, 1e-300)}, mode="align")
    out = decoder().decode(encode(msg), NOW)
    assert out is not None
    assert_same(msg, out)
    assert out.extra["w"] == (1.0, -2.5, 1e-300)


def _component(bound: float) -> st.SearchStrategy[float]:
    # Components below bound/sqrt(3) keep the Euclidean norm inside the bound.
    lim = 0.999 * bound / math.sqrt(3.0)
    return st.floats(-lim, lim, allow_nan=False, allow_infinity=False)


def _vec(bound: float) -> st.SearchStrategy[np.ndarray]:
    return st.tuples(_component(bound), _component(bound), _component(bound)).map(np.array)


_b = PhysicalBounds()
messages = st.builds(
    StateMessage,
    sid=st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True),
    role=st.sampled_from(["master", "slave"]),
    seq=st.integers(0, 2**63 - 1),
    t=st.floats(0.0, NOW, allow_nan=False),
    ts=st.floats(0.0, 1e7, allow_nan=False),
    p=_vec(_b.position_m),
    zeta=_vec(_b.rotation_rad),
    vel=_vec(_b.speed_mps),
    omega=_vec(_b.angular_speed_radps),
    f=_vec(_b.force_n),
    tau=_vec(_b.torque_nm),
    mode=st.sampled_from(["engaged", "hold", "align"]),
    extra=st.dictionaries(
        st.text(min_size=1, max_size=8),
        st.floats(-1e6, 1e6)
        | st.lists(st.floats(-1e6, 1e6), max_size=MAX_EXTRA_LIST_LEN).map(tuple),
        max_size=MAX_EXTRA_ENTRIES,
    ),
    inc=st.integers(1, 2**63 - 1),
)


@given(messages)
@settings(max_examples=200)
def test_round_trip_property(msg: StateMessage) -> None:
    out = StateDecoder(msg.sid, msg.role).decode(encode(msg), NOW)
    assert out is not None
    assert_same(msg, out)


def test_decoded_message_is_immutable() -> None:
    out = decoder().decode(encode(make_message(extra={"u": 1.0})), NOW)
    assert out is not None
    with pytest.raises(AttributeError):
        out.seq = 3  # type: ignore[misc]
    with pytest.raises(TypeError):
        out.p[0] = 1.0  # type: ignore[index]
    with pytest.raises(TypeError):
        out.extra["u"] = 2.0  # type: ignore[index]


def test_accepts_bytearray_memoryview_and_integer_numbers() -> None:
    dec = decoder()
    data = encode(make_message(seq=1))
    assert dec.decode(bytearray(data), NOW) is not None
    assert dec.decode(memoryview(encode(make_message(seq=2))), NOW) is not None
    # Another implementation may send integral values as msgpack ints.
    out = dec.decode(pack(wire(seq=3, t=1_700_000_000, ts=0, f=[0, 1, -2], x={"k": 3})), NOW)
    assert out is not None
    assert out.f == (0.0, 1.0, -2.0) and all(type(e) is float for e in out.f)
    assert type(out.t) is float and type(out.ts) is float
    assert out.extra == {"k": 3.0}
    assert dec.accepted == 3


def test_wire_keys_are_the_documented_schema() -> None:
    keys = set(msgpack.unpackb(encode(make_message(extra={"a": 1.0}))))
    assert keys == {"v", "sid", "role", "seq", "inc", "t", "ts", *VECTOR_KEYS, "mode", "x"}
    assert "x" not in msgpack.unpackb(encode(make_message()))
    assert msgpack.unpackb(encode(make_message()))["v"] == SCHEMA_VERSION == 2


# ---------------------------------------------------------- one test per reason


class HostileBytes(bytes):
    def __len__(self) -> int:
        raise RuntimeError("hostile")


class Case(NamedTuple):
    reason: Rejection
    data: Callable[[StateDecoder], object]  # may feed the decoder first (STALE_SEQ)


def _with_binary_key() -> bytes:
    obj: dict[Any, Any] = wire()
    obj[b"p"] = 1
    return pack(obj)


def _stale(dec: StateDecoder) -> object:
    assert dec.decode(encode(make_message(seq=5)), NOW) is not None
    return encode(make_message(seq=5))


def _forged_max_seq(dec: StateDecoder) -> object:
    assert dec.decode(encode(make_message(seq=5)), NOW) is not None
    return encode(make_message(seq=2**63 - 1))


def _other_incarnation(dec: StateDecoder) -> object:
    dec.expect_incarnation(2)
    return encode(make_message(seq=6, inc=1))


CASES: dict[str, Case] = {
    "str": Case(Rejection.NOT_BYTES, lambda d: "hello"),
    "none": Case(Rejection.NOT_BYTES, lambda d: None),
    "int": Case(Rejection.NOT_BYTES, lambda d: 12),
    "too_large": Case(Rejection.TOO_LARGE, lambda d: b"\xc0" * 4097),
    "too_large_valid_looking": Case(
        Rejection.TOO_LARGE, lambda d: pack(wire(x={"a": [0.5] * 16, "b" * 4000: 0.0}))
    ),
    "empty": Case(Rejection.NOT_MSGPACK, lambda d: b""),
    "truncated": Case(Rejection.NOT_MSGPACK, lambda d: encode(make_message())[:-1]),
    "trailing": Case(Rejection.NOT_MSGPACK, lambda d: encode(make_message()) + b"\x00"),
    "reserved_byte": Case(Rejection.NOT_MSGPACK, lambda d: b"\xc1"),
    "deep_nesting": Case(Rejection.NOT_MSGPACK, lambda d: b"\x91" * 4000 + b"\xc0"),
    "huge_array_claim": Case(Rejection.NOT_MSGPACK, lambda d: b"\xdd\xff\xff\xff\xff"),
    "huge_map_claim": Case(Rejection.NOT_MSGPACK, lambda d: b"\xdf\xff\xff\xff\xff"),
    "container_over_64": Case(Rejection.NOT_MSGPACK, lambda d: pack(wire(x={"k": [0.0] * 65}))),
    "int_map_key": Case(Rejection.NOT_MSGPACK, lambda d: pack({1: 2})),
    "bad_utf8": Case(Rejection.NOT_MSGPACK, lambda d: b"\xa2\xff\xfe"),
    "list": Case(Rejection.NOT_A_MAP, lambda d: pack([1, 2, 3])),
    "nil": Case(Rejection.NOT_A_MAP, lambda d: pack(None)),
    "version_1": Case(Rejection.UNKNOWN_VERSION, lambda d: pack(wire(v=1))),
    "version_3": Case(Rejection.UNKNOWN_VERSION, lambda d: pack(wire(v=3))),
    "version_0": Case(Rejection.UNKNOWN_VERSION, lambda d: pack(wire(v=0))),
    "no_version": Case(Rejection.MISSING_FIELD, lambda d: pack(wire(v=DROP))),
    "no_tau": Case(Rejection.MISSING_FIELD, lambda d: pack(wire(tau=DROP))),
    "unknown_key": Case(Rejection.UNKNOWN_FIELD, lambda d: pack(wire(zz=1.0))),
    "binary_key": Case(Rejection.UNKNOWN_FIELD, lambda d: _with_binary_key()),
    "version_float": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(v=1.0))),
    "version_bool": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(v=True))),
    "sid_bytes": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(sid=SID.encode()))),
    "role_int": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(role=1))),
    "mode_none": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(mode=None))),
    "seq_bool": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(seq=True))),
    "seq_float": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(seq=3.0))),
    "t_str": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(t="now"))),
    "ts_bool": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(ts=False))),
    "p_str": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(p="abc"))),
    "p_map": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(p={"x": 1.0}))),
    "f_bool": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(f=[1.0, True, 0.0]))),
    "f_nested": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(f=[1.0, [0.0], 0.0]))),
    "x_list": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(x=[1.0]))),
    "x_bytes_key": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(x={b"k": 1.0}))),
    "x_str_value": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(x={"k": "1.0"}))),
    "x_bool_in_list": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(x={"k": [1.0, False]}))),
    "x_nested": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(x={"k": [[1.0]]}))),
    "p_two": Case(Rejection.WRONG_LENGTH, lambda d: pack(wire(p=[0.0, 0.0]))),
    "p_four": Case(Rejection.WRONG_LENGTH, lambda d: pack(wire(p=[0.0] * 4))),
    "x_17_entries": Case(
        Rejection.WRONG_LENGTH, lambda d: pack(wire(x={f"k{i}": 0.0 for i in range(17)}))
    ),
    "x_17_values": Case(Rejection.WRONG_LENGTH, lambda d: pack(wire(x={"k": [0.0] * 17}))),
    "zeta_nan": Case(Rejection.NOT_FINITE, lambda d: pack(wire(zeta=[0.0, math.nan, 0.0]))),
    "vel_inf": Case(Rejection.NOT_FINITE, lambda d: pack(wire(vel=[-math.inf, 0.0, 0.0]))),
    "t_nan": Case(Rejection.NOT_FINITE, lambda d: pack(wire(t=math.nan))),
    "ts_inf": Case(Rejection.NOT_FINITE, lambda d: pack(wire(ts=math.inf))),
    "x_nan": Case(Rejection.NOT_FINITE, lambda d: pack(wire(x={"k": [0.0, math.nan]}))),
    "p_far": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(p=[60.0, 60.0, 60.0]))),
    "zeta_big": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(zeta=[0.0, 0.0, 4.01]))),
    "vel_fast": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(vel=[0.0, -51.0, 0.0]))),
    "omega_fast": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(omega=[50.1, 0.0, 0.0]))),
    "f_big": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(f=[1e4, 1e4, 0.0]))),
    "tau_big": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(tau=[0.0, 0.0, 1e300]))),
    "p_huge_int": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(p=[2**64 - 1, 0, 0]))),
    "seq_negative": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(seq=-1))),
    "seq_uint64": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(seq=2**64 - 1))),
    "inc_zero": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(inc=0))),
    "inc_float": Case(Rejection.WRONG_TYPE, lambda d: pack(wire(inc=1.0))),
    "no_inc": Case(Rejection.MISSING_FIELD, lambda d: pack(wire(inc=DROP))),
    "t_negative": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(t=-1.0))),
    "ts_negative": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(ts=-1e-9))),
    "x_list_big": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(x={"k": [0.0, 2e6]}))),
    "x_list_neg_inf": Case(Rejection.NOT_FINITE, lambda d: pack(wire(x={"k": [-math.inf]}))),
    "x_scalar_inf": Case(Rejection.NOT_FINITE, lambda d: pack(wire(x={"k": math.inf}))),
    "x_big": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(x={"k": -1.5e6}))),
    "x_empty_key": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(x={"": 0.0}))),
    "x_long_key": Case(Rejection.OUT_OF_BOUNDS, lambda d: pack(wire(x={"k" * 65: 0.0}))),
    "other_session": Case(Rejection.WRONG_SESSION, lambda d: pack(wire(sid="run-43"))),
    "session_case": Case(Rejection.WRONG_SESSION, lambda d: pack(wire(sid=SID.upper()))),
    "from_slave": Case(Rejection.WRONG_ROLE, lambda d: pack(wire(role="slave"))),
    "unknown_role": Case(Rejection.WRONG_ROLE, lambda d: pack(wire(role="observer"))),
    "mode_dance": Case(Rejection.BAD_MODE, lambda d: pack(wire(mode="dance"))),
    "mode_case": Case(Rejection.BAD_MODE, lambda d: pack(wire(mode="Engaged"))),
    "future": Case(Rejection.FUTURE_TIMESTAMP, lambda d: pack(wire(t=NOW + 5.001))),
    "duplicate": Case(Rejection.STALE_SEQ, _stale),
    "forged_max_seq": Case(Rejection.SEQ_JUMP, _forged_max_seq),
    "dead_incarnation": Case(Rejection.OTHER_INCARNATION, _other_incarnation),
    "hostile_object": Case(Rejection.UNEXPECTED, lambda d: HostileBytes(b"\x80")),
}


def test_every_reason_has_a_case() -> None:
    assert {case.reason for case in CASES.values()} == set(Rejection)


@pytest.mark.parametrize("name", list(CASES))
def test_rejection_reason(name: str) -> None:
    case = CASES[name]
    dec = decoder()
    data = case.data(dec)
    primed = dec.accepted
    assert dec.decode(data, NOW) is None
    assert dec.rejections == {case.reason.value: 1}
    assert dec.rejected_total == 1
    assert dec.accepted == primed
    assert dec.last_rejection is not None
    reason, detail = dec.last_rejection
    assert reason is case.reason
    assert isinstance(detail, str) and 0 < len(detail) <= 200


def test_boundaries_are_inclusive_and_future_margin_is_configurable() -> None:
    dec = decoder(max_future_s=0.0)
    assert dec.decode(pack(wire(seq=1, zeta=[0.0, 0.0, 4.0], t=NOW)), NOW) is not None
    assert dec.decode(pack(wire(seq=2, t=NOW + 1e-3)), NOW) is None
    assert dec.last_rejection is not None
    assert dec.last_rejection[0] is Rejection.FUTURE_TIMESTAMP
    tight = decoder(bounds=PhysicalBounds(force_n=1.0))
    assert tight.decode(pack(wire(f=[0.0, 0.0, 1.5])), NOW) is None
    assert tight.rejections == {"out_of_bounds": 1}


def test_default_clock_is_wall_time() -> None:
    dec = decoder()
    assert dec.decode(encode(make_message(seq=1, t=time.time())), None) is not None
    assert dec.decode(encode(make_message(seq=2, t=time.time() + 60.0))) is None
    assert dec.rejections == {"future_timestamp": 1}


def test_detail_is_short_even_for_huge_values() -> None:
    dec = decoder()
    assert dec.decode(pack(wire(sid="x" * 3000)), NOW) is None
    assert dec.last_rejection is not None
    assert dec.last_rejection[0] is Rejection.WRONG_SESSION
    assert len(dec.last_rejection[1]) < 100


def test_rejections_is_a_copy() -> None:
    dec = decoder()
    dec.decode(b"", NOW)
    counts = dec.rejections
    counts["not_msgpack"] = 99
    assert dec.rejections == {"not_msgpack": 1}


# ------------------------------------------------------------------- sequence


def test_sequence_ordering() -> None:
    dec = decoder()
    outcomes = [
        dec.decode(encode(make_message(seq)), NOW) is not None
        for seq in (0, 1, 2, 2, 1, 3, 10, 5, 10, 11)
    ]
    assert outcomes == [True, True, True, False, False, True, True, False, False, True]
    assert dec.last_seq == 11
    assert dec.rejections == {"stale_seq": 4}


def test_rejected_message_does_not_advance_sequence() -> None:
    dec = decoder()
    assert dec.decode(pack(wire(seq=100, mode="dance")), NOW) is None
    assert dec.last_seq is None
    assert dec.decode(encode(make_message(seq=50)), NOW) is not None
    assert dec.last_seq == 50


def test_a_new_incarnation_restarts_the_sequence_and_the_dead_one_is_dropped() -> None:
    dec = decoder()
    dec.expect_incarnation(7)
    assert dec.decode(encode(make_message(seq=900, inc=7)), NOW) is not None
    assert dec.decode(encode(make_message(seq=0, inc=7)), NOW) is None  # stale within inc 7
    assert dec.expect_incarnation(8) is True  # the peer's token now names incarnation 8
    assert dec.last_seq is None
    # the dead incarnation's last states still in the link: dropped, even with a higher seq
    assert dec.decode(encode(make_message(seq=901, inc=7)), NOW) is None
    assert dec.last_rejection is not None
    assert dec.last_rejection[0] is Rejection.OTHER_INCARNATION
    assert dec.decode(encode(make_message(seq=0, inc=8)), NOW) is not None  # accepted at once
    assert dec.decode(encode(make_message(seq=0, inc=8)), NOW) is None
    # the same incarnation again (a frozen peer's token came back): its seq filter is kept
    assert dec.expect_incarnation(8) is False
    assert dec.last_seq == 0
    assert dec.decode(encode(make_message(seq=0, inc=8)), NOW) is None
    assert dec.decode(encode(make_message(seq=2, inc=8)), NOW) is not None
    assert dec.rejections == {"stale_seq": 3, "other_incarnation": 1}
    assert dec.accepted == 3


def test_without_an_expected_incarnation_any_is_accepted() -> None:
    dec = decoder()
    assert dec.expected_incarnation is None
    assert dec.decode(encode(make_message(seq=0, inc=3)), NOW) is not None
    assert dec.decode(encode(make_message(seq=1, inc=5)), NOW) is not None


@pytest.mark.parametrize("inc", [0, -1, 2**63, True, 1.0])
def test_an_incarnation_outside_its_range_cannot_be_encoded(inc: Any) -> None:
    with pytest.raises(MessageEncodeError, match="inc"):
        encode(make_message(inc=inc))


def test_new_incarnations_are_valid_and_distinct() -> None:
    incs = {new_incarnation() for _ in range(100)}
    assert len(incs) == 100
    assert all(1 <= i <= MAX_SEQ for i in incs)


# -------------------------------------------------------------------- fuzzing


def _check_counts(dec: StateDecoder, calls: int) -> None:
    assert dec.accepted + dec.rejected_total == calls
    assert sum(dec.rejections.values()) == dec.rejected_total
    # The safety net is for hostile objects; every byte string gets a named reason.
    assert Rejection.UNEXPECTED.value not in dec.rejections, dec.last_rejection


@given(st.lists(st.binary(max_size=600), max_size=8))
@settings(max_examples=300)
def test_fuzz_arbitrary_bytes_never_raise(blobs: list[bytes]) -> None:
    dec = decoder()
    for blob in blobs:
        assert dec.decode(blob, NOW) is None
    _check_counts(dec, len(blobs))


msgpackable = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.binary(max_size=20),
    lambda children: (
        st.lists(children, max_size=6)
        | st.dictionaries(st.text(max_size=6) | st.binary(max_size=6), children, max_size=6)
    ),
    max_leaves=40,
)


@given(st.lists(msgpackable, max_size=6))
@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
def test_fuzz_arbitrary_msgpack_objects_never_raise(objs: list[object]) -> None:
    dec = decoder()
    for obj in objs:
        dec.decode(pack(obj), NOW)
    _check_counts(dec, len(objs))


@given(st.sampled_from(sorted(wire())), msgpackable)
@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
def test_fuzz_one_field_replaced_never_raises(key: str, value: object) -> None:
    dec = decoder()
    out = dec.decode(pack(wire(**{key: value})), NOW)
    _check_counts(dec, 1)
    # Only a value of the right kind survives (hypothesis readily finds v=2, seq=0, t=0.0,
    # or another valid vector such as [0, 0, 0]); an accepted vector is read back exactly.
    if out is None or key in ("v", "seq", "inc", "t", "ts") or value == wire()[key]:
        return
    assert key in ("p", "zeta", "vel", "omega", "f", "tau"), (key, value)
    assert isinstance(value, list | tuple) and len(value) == 3
    assert np.array_equal(getattr(out, key), np.asarray(value, dtype=float))


@given(
    (msgpackable | st.builds(object) | st.lists(st.integers())).filter(
        lambda x: not isinstance(x, bytes)
    )
)
def test_fuzz_non_bytes_never_raise(data: object) -> None:
    dec = decoder()
    assert dec.decode(data, NOW) is None
    _check_counts(dec, 1)


@pytest.mark.parametrize(
    "view",
    [
        np.zeros((2, 2)).data,
        np.zeros(8, dtype=np.int32).data[::2],
        memoryview(b"\x80\x81"),
    ],
)
def test_odd_memoryviews_never_raise(view: memoryview) -> None:
    dec = decoder()
    assert dec.decode(view, NOW) is None
    _check_counts(dec, 1)


# ----------------------------------------------------------------- mutations


@given(st.sampled_from(sorted(wire())))
def test_mutation_drop_key(key: str) -> None:
    dec = decoder()
    assert dec.decode(pack(wire(**{key: DROP})), NOW) is None
    assert dec.rejections == {"missing_field": 1}


_WRONG_TYPES: dict[str, list[object]] = {
    "numeric": ["1.0", None, True, [1.0], {"a": 1.0}, b"\x00"],
    "string": [1, 1.0, None, True, ["master"], b"master"],
    "vector": [1.0, "abc", None, {"a": 1.0}, [1.0, "x", 2.0], [True, 0.0, 0.0], [None] * 3],
}


def _wrong_type_cases() -> list[tuple[str, object]]:
    cases: list[tuple[str, object]] = []
    for key in ("v", *NUMERIC_KEYS):
        cases += [(key, value) for value in _WRONG_TYPES["numeric"]]
    for key in STRING_KEYS:
        cases += [(key, value) for value in _WRONG_TYPES["string"]]
    for key in VECTOR_KEYS:
        cases += [(key, value) for value in _WRONG_TYPES["vector"]]
    return cases


@pytest.mark.parametrize(("key", "value"), _wrong_type_cases())
def test_mutation_change_type(key: str, value: object) -> None:
    dec = decoder()
    assert dec.decode(pack(wire(**{key: value})), NOW) is None
    assert dec.rejections == {"wrong_type": 1}


@given(
    st.sampled_from(VECTOR_KEYS),
    st.integers(0, 2),
    st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_mutation_insert_non_finite(key: str, index: int, bad: float) -> None:
    vec = list(wire()[key])
    vec[index] = bad
    dec = decoder()
    assert dec.decode(pack(wire(**{key: vec})), NOW) is None
    assert dec.rejections == {"not_finite": 1}


def test_mutation_truncate_at_every_length() -> None:
    data = encode(make_message(extra={"w": (0.5, 0.25)}))
    dec = decoder()
    for n in range(len(data)):
        assert dec.decode(data[:n], NOW) is None
    assert dec.rejections == {"not_msgpack": len(data)}
    assert dec.decode(data, NOW) is not None
    _check_counts(dec, len(data) + 1)


@given(st.data())
def test_mutation_flip_a_byte_never_raises(data: st.DataObject) -> None:
    blob = bytearray(encode(make_message(extra={"w": (0.5,)})))
    i = data.draw(st.integers(0, len(blob) - 1))
    blob[i] = data.draw(st.integers(0, 255).filter(lambda b: b != blob[i]))
    dec = decoder()
    dec.decode(bytes(blob), NOW)
    _check_counts(dec, 1)


def test_counts_add_up_over_a_mixed_stream() -> None:
    dec = decoder()
    stream: list[object] = []
    for seq in range(50):
        stream.append(encode(make_message(seq)))
        stream.append(encode(make_message(seq)))  # duplicate
        stream.append(b"\xc1" if seq % 2 else None)
    for item in stream:
        dec.decode(item, NOW)
    assert dec.accepted == 50
    assert dec.rejections == {"stale_seq": 50, "not_msgpack": 25, "not_bytes": 25}
    _check_counts(dec, len(stream))


# --------------------------------------------------------- encoder and config


@pytest.mark.parametrize(
    ("changes", "field_name"),
    [
        ({"sid": "bad sid"}, "sid"),
        ({"sid": ""}, "sid"),
        ({"sid": "x" * 65}, "sid"),
        ({"role": "observer"}, "role"),
        ({"mode": "dance"}, "mode"),
        ({"seq": -1}, "seq"),
        ({"seq": True}, "seq"),
        ({"seq": 2**63}, "seq"),
        ({"t": "now"}, "t"),
        ({"p": np.zeros(2)}, "p"),
        ({"tau": np.zeros((2, 3))}, "tau"),
        ({"vel": "abc"}, "vel"),
        ({"p": ("a", "b", "c")}, "p"),
        ({"zeta": 1.0}, "zeta"),
        ({"f": None}, "f"),
        ({"extra": {f"k{i}": 0.0 for i in range(17)}}, "extra"),
        ({"extra": {"k": [0.0] * 17}}, "extra"),
        ({"extra": {"": 0.0}}, "extra"),
        ({"extra": {"k": "str"}}, "extra"),
        ({"extra": {"k": [None]}}, "extra"),
    ],
)
def test_encode_rejects_malformed_messages(changes: dict[str, Any], field_name: str) -> None:
    with pytest.raises(MessageEncodeError, match=field_name):
        encode(make_message(**changes))


@pytest.mark.parametrize(
    ("changes", "field_name"),
    [
        ({"p": ("a", "b", "c")}, "p"),
        ({"zeta": 1.0}, "zeta"),
        ({"vel": (1.0, 2.0)}, "vel"),
        ({"f": None}, "f"),
        ({"seq": -1}, "seq"),
        ({"extra": {"k": "str"}}, "extra"),
    ],
)
def test_an_encoder_that_learned_a_layout_still_names_a_malformed_field(
    changes: dict[str, Any], field_name: str
) -> None:
    encoder = StateEncoder()
    encoder.encode(make_message(extra={"k": 1.0}))  # compiles the layout the fast path uses
    with pytest.raises(MessageEncodeError, match=field_name):
        encoder.encode(make_message(**{"extra": {"k": 1.0}, **changes}))


def test_encode_accepts_array_likes() -> None:
    msg = make_message(p=[0.0, 1.0, 2.0], f=np.array([1, 2, 3]), seq=np.int64(4))
    out = decoder().decode(encode(msg), NOW)
    assert out is not None
    assert out.p == (0.0, 1.0, 2.0) and out.f == (1.0, 2.0, 3.0)
    assert out.seq == 4


def test_encode_leaves_values_to_the_receiver() -> None:
    data = encode(make_message(p=np.array([math.nan, 0.0, 0.0])))  # a diverged estimate
    dec = decoder()
    assert dec.decode(data, NOW) is None
    assert dec.rejections == {"not_finite": 1}


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"position_m": 0.0}, "position_m"),
        ({"rotation_rad": -1.0}, "rotation_rad"),
        ({"force_n": math.inf}, "force_n"),
        ({"torque_nm": math.nan}, "torque_nm"),
        ({"speed_mps": True}, "speed_mps"),
        ({"extra_abs": "1"}, "extra_abs"),
        ({"max_bytes": 10}, "max_bytes"),
        ({"max_bytes": 4096.0}, "max_bytes"),
    ],
)
def test_physical_bounds_validation(kwargs: dict[str, Any], name: str) -> None:
    with pytest.raises(MessageConfigError, match=name):
        PhysicalBounds(**kwargs)


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        (("bad sid", "master"), {}, "sid"),
        ((SID, "operator"), {}, "role"),
        ((SID, "slave"), {"max_future_s": -1.0}, "max_future_s"),
        ((SID, "slave"), {"max_future_s": math.nan}, "max_future_s"),
    ],
)
def test_decoder_config_validation(
    args: tuple[Any, ...], kwargs: dict[str, Any], name: str
) -> None:
    with pytest.raises(MessageConfigError, match=name):
        StateDecoder(*args, **kwargs)


def test_config_errors_are_value_errors() -> None:
    assert issubclass(MessageConfigError, ValueError)
    assert issubclass(MessageEncodeError, ValueError)


def test_module_is_pure() -> None:
    code = (
        "import sys, zenoh_teleop.common.bilateral.messages; "
        "bad = {'zenoh', 'pybullet', 'cv2', 'matplotlib'} & set(sys.modules); "
        "print(sorted(bad))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "[]"
