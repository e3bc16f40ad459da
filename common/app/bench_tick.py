"""Where one node tick's time goes: a lockstep run with the node's parts timed per stage.

The nodes of a simulated-time run are built as usual; then their parts' methods are replaced,
on those instances only, by timed wrappers that add their duration to the stage of the tick
under way (the peer's message delivered before a tick counts in that tick). No code of the
tick itself changes. The wrappers cost about a microsecond per call, so the speed figures come
from an uninstrumented run and these from a second, shorter one.

Stages of a quadrotor node: ``observer`` (camera features, the observer's correct, estimate
and predict), ``coupling`` (the coupling laws' wrench and their intake of the peer's fields),
``supervisor_limits`` (the rest of the endpoint's control: supervisor, hold, limits),
``encode``, ``decode``, ``physics`` (PyBullet step, wrench, pose and velocity reads),
``telemetry`` (row and sink), ``other`` (the tick's remainder: stability monitor, glue).
The arm slave has ``ekf``, ``avoidance``, ``interaction_control`` (impedance and
operational-space law), ``arm_controller`` (the rest of its step), ``sensing`` (the world's
reads, also those of the telemetry row) in place of ``observer``.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from zenoh_teleop.common.app.roles import build_role
from zenoh_teleop.common.bilateral.messages import Role
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.math.stats import median_p99_dict
from zenoh_teleop.common.node.base import EndpointNode, TelemetrySink
from zenoh_teleop.common.runtime.lockstep import run_lockstep

_QUADROTOR_PARTS = {
    "observer": [
        ("features", "capture"),
        ("observer", "correct"),
        ("observer", "estimate"),
        ("observer", "predict"),
    ],
    "physics": [
        ("world", m)
        for m in ("step", "apply_body_wrench", "relative_pose", "relative_motion", "body_velocity")
    ],
}
_ARM_READS = (
    "tool_pose",
    "tool_quaternion",
    "ft_raw",
    "sensor_pose",
    "tool_jacobian",
    "joint_velocities",
    "mass_matrix",
    "jdot_qdot",
    "bias_torques",
    "landmark_features",
    "link_capsules",
)
_ARM_PARTS = {
    "ekf": [("controller.estimate", m) for m in ("update", "work_ahead", "smooth")],
    "avoidance": [("controller.avoidance", "step")],
    "interaction_control": [
        ("controller.impedance", "step"),
        ("controller.motion", "torque_unchecked"),
    ],
    "sensing": [("world", m) for m in _ARM_READS],
    "physics": [("world", "step"), ("world", "set_joint_torques")],
    "arm_controller": [("controller", "step")],
}
_SHARED_PARTS = {
    "coupling_law": [("endpoint.controller", "wrench")],
    "coupling_receive": [("endpoint.controller", "receive")],
    "control": [("endpoint", "control")],
    "encode": [("endpoint.encoder", "encode")],
    "decode": [("endpoint.decoder", "decode")],
    "telemetry": [("", "_row"), ("", "_telemetry")],
}


class TickStages:
    """Per-tick sums of the timed stages of one node (seconds)."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        self._current: dict[str, float] = {}
        self.ticks: list[dict[str, float]] = []

    def wrap(self, owner: object, method: str, stage: str) -> None:
        """Time ``owner.method`` (an instance attribute from now on) into ``stage``."""
        inner = getattr(owner, method, None)
        if inner is None:
            return
        current, clock = self._current, self._clock

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                current[stage] = current.get(stage, 0.0) + clock() - t0

        setattr(owner, method, timed)

    def instrument(self, node: EndpointNode) -> None:
        """Wrap the parts of ``node`` (quadrotor or arm) and its tick and deliver."""
        parts = {**_SHARED_PARTS, **(_ARM_PARTS if hasattr(node, "reference") else {})}
        if not hasattr(node, "reference"):
            parts.update(_QUADROTOR_PARTS)
        for stage, methods in parts.items():
            for path, method in methods:
                owner: object = node
                for name in filter(None, path.split(".")):
                    owner = getattr(owner, name)
                self.wrap(owner, method, stage)
        self.wrap(node, "deliver", "deliver")
        tick = node.tick
        clock = self._clock

        def timed_tick() -> bytes:
            t0 = clock()
            out = tick()
            self._current["tick"] = clock() - t0
            self.ticks.append(dict(self._current))
            self._current.clear()
            return out

        node.tick = timed_tick  # type: ignore[method-assign]

    def summary(self) -> dict[str, dict[str, float]]:
        """Median and p99 (µs) of each stage per tick, with the derived stages."""
        rows = [_derived(t) for t in self.ticks]
        names = sorted({k for r in rows for k in r})
        return {
            k: median_p99_dict([r.get(k, 0.0) for r in rows], scale=1e6, suffix="_us")
            for k in names
        }


def _derived(t: dict[str, float]) -> dict[str, float]:
    """A tick's stages as reported: nested ones taken apart, the remainder as ``other``."""
    out = {k: v for k, v in t.items() if k not in ("control", "coupling_law", "coupling_receive")}
    out["coupling"] = t.get("coupling_law", 0.0) + t.get("coupling_receive", 0.0)
    out["supervisor_limits"] = t.get("control", 0.0) - t.get("coupling_law", 0.0)
    arm = t.get("arm_controller")
    if arm is not None:
        inner = ("ekf", "avoidance", "interaction_control", "sensing")
        out["arm_controller"] = arm - sum(t.get(k, 0.0) for k in inner)
    total = t.get("tick", 0.0) + t.get("deliver", 0.0)
    leaves = (
        *("observer", "physics", "encode", "decode", "telemetry"),
        *("ekf", "avoidance", "interaction_control", "sensing"),
    )
    parts = sum(out.get(k, 0.0) for k in leaves) + out["coupling"] + out["supervisor_limits"]
    parts += out.get("arm_controller", 0.0)
    out["other"] = total - parts
    out["total"] = total
    out.pop("tick", None)
    out.pop("deliver", None)
    return out


def tick_stages(scenario: Scenario) -> dict[str, Any]:
    """Stage breakdown per node of a lockstep run of ``scenario`` (µs, median and p99)."""
    stages = {role: TickStages() for role in ("master", "slave")}

    def factory(
        role: Role,
        sc: Scenario,
        sid: str,
        wall: Callable[[], float],
        telemetry: TelemetrySink | None = None,
    ) -> EndpointNode:
        node = build_role(role, sc, sid, wall, telemetry)
        stages[role].instrument(node)
        return node

    with tempfile.TemporaryDirectory() as tmp:
        run_lockstep(scenario, Path(tmp), factory)
    return {
        "scenario": scenario.name,
        "sim_seconds": scenario.run.duration_s,
        **{role: s.summary() for role, s in stages.items()},
    }
