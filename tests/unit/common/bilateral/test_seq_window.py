"""One forged packet cannot lock the receiver out (issue 14, defect 5)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.bilateral.messages import Rejection, StateDecoder, StateMessage, encode
from zenoh_teleop.common.bilateral.seq_window import SeqWindow, SeqWindowSpec

SID = "run-1"
RATE_HZ = 500.0
DELAY_S = 0.54


def _msg(seq: int, t: float, inc: int = 7) -> bytes:
    z = np.zeros(3)
    return encode(StateMessage(SID, "master", seq, t, t, z, z, z, z, z, z, "engaged", {}, inc))


def _genuine(dec: StateDecoder, seqs: range, t0: float = 1000.0) -> int:
    """Feed the genuine 500 Hz stream (sent at t0 + seq/rate, received DELAY_S later);
    returns how many were accepted."""
    accepted = 0
    for seq in seqs:
        t = t0 + seq / RATE_HZ
        accepted += dec.decode(_msg(seq, t), t + DELAY_S) is not None
    return accepted


def test_forged_max_seq_is_rejected_and_the_genuine_stream_goes_on() -> None:
    dec = StateDecoder(SID, "master")
    dec.expect_incarnation(7)
    assert _genuine(dec, range(0, 100)) == 100
    now = 1000.0 + 100 / RATE_HZ + DELAY_S
    assert dec.decode(_msg(2**63 - 1, now - DELAY_S), now) is None
    assert dec.rejections == {Rejection.SEQ_JUMP.value: 1}
    assert _genuine(dec, range(100, 1100)) == 1000  # every genuine state after it accepted
    assert dec.last_seq == 1099


def test_a_forged_seq_within_the_window_locks_out_for_at_most_the_resync_time() -> None:
    spec = SeqWindowSpec()
    dec = StateDecoder(SID, "master", seq_window=spec)
    dec.expect_incarnation(7)
    _genuine(dec, range(0, 100))
    t = 1000.0 + 100 / RATE_HZ
    forged = 99 + 1000  # plausible: 2 s of sender time at 500 Hz
    assert dec.decode(_msg(forged, t + 0.5), t + DELAY_S) is not None
    accepted_from = None
    for seq in range(100, 3000):
        ts = 1000.0 + seq / RATE_HZ
        if dec.decode(_msg(seq, ts), ts + DELAY_S) is not None and accepted_from is None:
            accepted_from = seq
    assert accepted_from is not None
    lockout_s = (accepted_from - 100) / RATE_HZ
    assert spec.resync_after_s <= lockout_s <= spec.resync_after_s + 0.01
    assert dec.seq_resyncs == 1
    assert dec.last_seq == 2999  # the genuine stream is the anchor again


def test_far_future_timestamp_is_rejected_and_counted() -> None:
    dec = StateDecoder(SID, "master", max_future_s=5.0)
    now = 2000.0
    assert dec.decode(_msg(1, now + 3600.0), now) is None
    assert dec.rejections == {Rejection.FUTURE_TIMESTAMP.value: 1}
    assert dec.last_seq is None  # nothing adopted


def test_a_seq_beyond_the_senders_elapsed_time_is_a_jump() -> None:
    w = SeqWindow(SeqWindowSpec(max_rate_hz=1000.0, slack=64))
    w.accept(10, 100.0, 100.5)
    assert w.judge(10 + 1000 + 65, 101.0, 101.5) == "jump"  # 1 s at <= 1 kHz, plus slack
    assert w.judge(10 + 1000 + 64, 101.0, 101.5) is None


def test_a_backlog_then_current_states_is_no_jump() -> None:
    """A stall: states 3 s old arrive at once, then current ones a few ms later."""
    w = SeqWindow()
    w.accept(9, 0.018, 3.0)
    assert w.judge(1500, 3.0, 3.01) is None


def test_a_long_outage_is_no_jump() -> None:
    """60 s without messages (a lossy link): seq advanced with the sender's clock."""
    w = SeqWindow()
    w.accept(1000, 10.0, 10.5)
    assert w.judge(1000 + 30_000, 70.0, 70.5) is None


def test_reordered_messages_between_accepted_ones_never_resync() -> None:
    w = SeqWindow(SeqWindowSpec(resync_after_s=1.0, resync_min=10))
    now = 0.0
    for k in range(0, 5000, 2):  # pairs arrive swapped: k+1 first, then k (stale)
        now += 0.004
        assert w.judge(k + 1, k / 500, now) is None
        w.accept(k + 1, k / 500, now)
        assert w.judge(k, k / 500, now) == "stale"
    assert w.resyncs == 0


@settings(max_examples=60, deadline=None)
@given(
    rate=st.floats(50.0, 2000.0),
    gaps=st.lists(st.floats(0.0, 30.0), min_size=1, max_size=20),
    jitter=st.lists(st.floats(0.0, 0.9), min_size=21, max_size=21),
)
def test_a_genuine_stream_is_always_accepted(
    rate: float, gaps: list[float], jitter: list[float]
) -> None:
    """Any send rate up to 2 kHz, outages up to 30 s, delays varying by up to 0.9 s."""
    w = SeqWindow()
    seq, t, now = 0, 100.0, 100.1 + jitter[0]
    w.accept(seq, t, now)
    for gap, delay in zip(gaps, jitter[1:], strict=False):
        t += gap
        seq = max(seq + 1, int((t - 100.0) * rate))
        now = max(now, t + 0.1 + delay)  # in order: the receiver's clock never goes back
        assert w.judge(seq, t, now) is None
        w.accept(seq, t, now)
