"""Operator commands' wire form and the bounded-rate log of dropped input."""

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from zenoh_teleop.common.transport.commands import (
    MAX_COMMAND_BYTES,
    RateLimitedLog,
    decode_command,
    encode_command,
)


def test_engage_round_trips() -> None:
    assert decode_command(encode_command("engage")) == ("engage", "", "")


def test_unknown_commands_cannot_be_sent() -> None:
    with pytest.raises(ValueError, match="'launch'"):
        encode_command("launch")


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xff\xfe", "not_json"),
        (b"{", "not_json"),
        (b"[1]", "bad_shape"),
        (json.dumps({"cmd": "engage", "x": 1}).encode(), "bad_shape"),
        (json.dumps({"cmd": "ENGAGE"}).encode(), "unknown_command"),
        (json.dumps({"cmd": 7}).encode(), "unknown_command"),
        (b" " * (MAX_COMMAND_BYTES + 1), "too_large"),
        (b"[" * 120 + b"]" * 120, "bad_shape"),
    ],
)
def test_bad_commands_name_their_reason(payload: bytes, reason: str) -> None:
    name, why, detail = decode_command(payload)
    assert (name, why) == (None, reason)
    assert detail


@given(st.binary(max_size=300))
def test_decoding_never_raises(payload: bytes) -> None:
    name, _, _ = decode_command(payload)
    assert name in (None, "engage")


def test_the_log_says_what_is_new_at_most_once_per_period() -> None:
    log = RateLimitedLog("messages", period_s=1.0)
    assert log.line(0.0, {}, "") is None
    first = log.line(0.0, {"stale_seq": 3}, "stale_seq: seq=4")
    assert first == "dropped 3 messages (stale_seq=3); last: stale_seq: seq=4"
    # a flood within the period: no line, the counts are kept for the next one
    assert log.line(0.5, {"stale_seq": 900, "not_msgpack": 5}, "x") is None
    second = log.line(1.0, {"stale_seq": 1000, "not_msgpack": 5}, "not_msgpack: y")
    assert second == "dropped 1002 messages (not_msgpack=5, stale_seq=997); last: not_msgpack: y"
    assert log.line(5.0, {"stale_seq": 1000, "not_msgpack": 5}, "z") is None  # nothing new
