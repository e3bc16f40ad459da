"""``teleop bench --transport``'s decode-after-pause figure."""

from __future__ import annotations

import time

import pytest

from zenoh_teleop.common.app import bench


@pytest.mark.parametrize("kind", ["sleep", "spin"])
def test_a_pause_lasts_at_least_its_period(kind: str) -> None:
    started = time.perf_counter()
    bench._pause(kind, 0.003)
    assert time.perf_counter() - started >= 0.003


def test_no_pause_returns_at_once() -> None:
    started = time.perf_counter()
    bench._pause("none", 10.0)
    assert time.perf_counter() - started < 1.0


def test_every_pause_decodes_its_share_of_accepted_messages(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pauses: list[str] = []
    monkeypatch.setattr(bench, "_pause", lambda kind, seconds: pauses.append(kind))
    report = bench.bench_decode_after_pause(n=60, period_s=0.001)
    # 50 untimed, then blocks of 50, alternating: 50 none, 50 sleep, 50 spin, 10 more of each
    assert pauses[:200] == ["warm-up"] * 50 + ["none"] * 50 + ["sleep"] * 50 + ["spin"] * 50
    assert pauses[200:] == ["none"] * 10 + ["sleep"] * 10 + ["spin"] * 10
    assert report["messages_per_pause"] == 60 and report["pause_s"] == 0.001
    for kind in bench._PAUSES:
        stats = report[f"after_{kind}"]
        assert 0.0 < stats["median_us"] <= stats["p99_us"]


def test_a_rejected_bench_message_is_an_error_not_a_figure(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from zenoh_teleop.common.bilateral import messages

    monkeypatch.setattr(bench, "_pause", lambda kind, seconds: None)
    monkeypatch.setattr(messages.StateDecoder, "decode", lambda self, data, now=None: None)
    with pytest.raises(RuntimeError, match="rejected"):
        bench.bench_decode_after_pause(n=5)
