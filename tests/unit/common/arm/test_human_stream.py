"""The tracked-human stream: scripted source and the slave's validating input."""

from __future__ import annotations

import msgpack
import pytest

from zenoh_teleop.common.arm.human_stream import (
    HumanInput,
    ScriptedHumanSource,
    encode_skeleton,
    scripted_human,
)
from zenoh_teleop.common.config import ConfigError, HumanConfig


def test_the_source_sends_at_its_rate_and_the_input_takes_it() -> None:
    source = ScriptedHumanSource(HumanConfig(source="scripted", rate_hz=30.0))
    sent = [p for k in range(1000) if (p := source.due(k * 1e-3)) is not None]
    assert len(sent) == 30 == source.sent  # one second at 30 Hz
    human = HumanInput()
    assert all(human.deliver(p, 0.0) for p in sent)
    assert human.accepted == 30 and human.rejected == 0
    (forearm,) = human.capsules()
    assert forearm.a[1] == pytest.approx(1.0) and forearm.a[2] == pytest.approx(0.5)


@pytest.mark.parametrize(
    "payload",
    [b"\x00garbage", "not bytes", b"\xc1", msgpack.packb({"v": 1, "t": 0.0}), b"x" * 20000],
)
def test_bad_payloads_are_counted_and_keep_the_last_skeleton(payload: object) -> None:
    human = HumanInput()
    good = encode_skeleton(scripted_human(HumanConfig()).skeleton_at(1.0))
    assert human.deliver(good, 1.0)
    assert not human.deliver(payload, 2.0)
    assert human.rejected == 1 and human.last_error
    assert len(human.capsules()) == 1 and not human.stale(1.5)


def test_an_older_skeleton_is_dropped_and_an_old_one_is_stale() -> None:
    human = HumanInput(stale_after_s=1.0)
    scripted = scripted_human(HumanConfig())
    assert human.stale(0.0)  # nothing yet
    assert human.deliver(encode_skeleton(scripted.skeleton_at(2.0)), 2.0)
    assert not human.deliver(encode_skeleton(scripted.skeleton_at(1.0)), 2.1)
    assert human.stale(3.5) and not human.stale(2.5)


def test_an_impossible_script_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="stop_s"):
        scripted_human(HumanConfig(slide_axis="x", slide_speed_mps=1.0, start_s=5.0, stop_s=1.0))
