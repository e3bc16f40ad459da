"""Both runtimes call a node's ``after_publish`` once per tick, after the tick's messages."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from zenoh_teleop.common.app.roles import build_role
from zenoh_teleop.common.config import Scenario, load_scenario
from zenoh_teleop.common.config.errors import ExitCode
from zenoh_teleop.common.node.base import EndpointNode
from zenoh_teleop.common.runtime import realtime
from zenoh_teleop.common.runtime.lockstep import run_lockstep
from zenoh_teleop.common.sim.camera_worker import WorkerFeatureSource

Events = list[tuple[str, str]]


def recording(node: EndpointNode, events: Events) -> EndpointNode:
    """``node`` with its tick and after_publish noting (role, what) in ``events``."""
    tick, after_publish = node.tick, node.after_publish

    def noted_tick() -> bytes:
        events.append((node.role, "tick"))
        return tick()

    def noted_after_publish() -> None:
        events.append((node.role, "after_publish"))
        after_publish()

    node.tick = noted_tick  # type: ignore[method-assign]
    node.after_publish = noted_after_publish  # type: ignore[method-assign]
    return node


def test_the_lockstep_runtime_calls_after_publish_after_each_tick(tmp_path: Path) -> None:
    events: Events = []

    def factory(role: str, scenario: Scenario, sid: str, clock: Any, sink: Any) -> EndpointNode:
        return recording(build_role(role, scenario, sid, clock, sink), events)  # type: ignore[arg-type]

    run_lockstep(load_scenario("paper-contact", duration_s=0.05), tmp_path, factory)
    for role in ("master", "slave"):
        mine = [what for r, what in events if r == role]
        assert mine == ["tick", "after_publish"] * 25, role


class _Recorder:
    """A publisher, mailbox, liveliness watch and telemetry writer that note what they see."""

    def __init__(self, events: Events, name: str) -> None:
        self.events, self.name = events, name

    def put(self, payload: bytes) -> None:
        self.events.append(("io", f"{self.name}.put"))

    def drain(self) -> list[tuple[bytes, float]]:
        return []

    def live_incarnation(self, role: str) -> None:
        return None

    def event(self, kind: str, **fields: object) -> None:
        pass


@pytest.mark.parametrize("camera", ["analytic", "rendered-in-a-worker"])
def test_the_real_time_loop_calls_after_publish_once_the_tick_s_messages_are_out(
    tmp_path: Path, camera: str
) -> None:
    events: Events = []
    overrides = ["camera.mode=analytic"] if camera == "analytic" else ["camera.worker=true"]
    scenario = load_scenario("paper-experiment", overrides, duration_s=0.02)
    node = recording(build_role("master", scenario, "t", time.time), events)
    worker = getattr(node, "features", None)
    assert isinstance(worker, WorkerFeatureSource) == (camera != "analytic")
    produce: Callable[[], bytes | None] = lambda: events.append(("io", "side")) or b"x"  # noqa: E731
    io = realtime._NodeIo(
        publisher=_Recorder(events, "state"),
        status_pub=_Recorder(events, "status"),
        mailbox=_Recorder(events, "mailbox"),  # type: ignore[arg-type]
        commands=_Recorder(events, "commands"),  # type: ignore[arg-type]
        watch=_Recorder(events, "watch"),  # type: ignore[arg-type]
        writer=_Recorder(events, "writer"),  # type: ignore[arg-type]
        side_outputs=[(_Recorder(events, "side"), produce)],
    )
    opts = realtime.NodeProcessOptions(role="master", sid="t", out_dir=tmp_path)
    record = realtime.LoopRecord()
    try:
        code, reason = realtime._loop(scenario, node, io, realtime.StopFlag(), opts, record)
        # the frame tick's render request went out in after_publish, not at the next frame
        assert not (isinstance(worker, WorkerFeatureSource) and worker.request_held)
    finally:
        node.close()
    assert (code, reason) == (ExitCode.OK, "completed")
    per_tick = [what for _, what in events if what != "status.put"]
    one = ["tick", "state.put", "side", "side.put", "after_publish"]
    assert per_tick == one * 10
    # each iteration's own time, and those of the ticks that took a frame (30 Hz: t = 0 only)
    loop = record.report()["loop"]
    assert loop["work_ms"]["count"] == 10 and loop["frame_tick_work_ms"]["count"] == 1
    assert 0.0 < loop["work_ms"]["median"] <= loop["work_ms"]["max"]
    assert loop["frame_tick_work_ms"]["median"] > 0.0
