"""``teleop view``: a read-only Zenoh observer that serves a Foxglove live WebSocket.

It subscribes to a session's keys (``<role>/state``, ``<role>/image``, ``status/<role>``; in
the arm scenarios ``slave/arm`` and ``human``),
never publishes on Zenoh, and logs what arrives on the channels of
:mod:`common.record.foxglove_channels` to a foxglove-sdk WebSocket server (default
``ws://127.0.0.1:8765``). In a secured session it joins with the ``observer`` identity's
Zenoh config (``--zenoh-config``), whose ACL lets it subscribe and nothing else.

Rates: of the 500 Hz state streams, the first message after each ``STATE_PERIOD_S`` is
decoded (a bad one is counted and dropped, and the next one tried) and forwarded, the others
are counted only; images as they come (``[camera] stream_hz``); statuses at ~2 Hz. Zenoh
callbacks never block: a foxglove-sdk log call only queues; and never raise: a message that
fails while being forwarded is counted (``dropped``) and dropped, and the counts are the
view's exit line.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from zenoh_teleop.common.arm.arm_view_message import decode_arm_view
from zenoh_teleop.common.arm.human_stream import HumanInput
from zenoh_teleop.common.bilateral.messages import ROLES, StateDecoder
from zenoh_teleop.common.config import ConfigError, Scenario, load_scenario
from zenoh_teleop.common.math.geometry import pose_from_rotvec
from zenoh_teleop.common.runtime.realtime import status_key
from zenoh_teleop.common.transport.image_stream import image_key
from zenoh_teleop.common.transport.net import NetConfig, human_key, open_session, state_key
from zenoh_teleop.common.vision.image_message import decode_image_message

STATE_PERIOD_S = 0.02  # forward the states at 50 Hz: Foxglove draws at its frame rate
DEFAULT_PORT = 8765
EXTRA_HINT = "pip install 'zenoh-teleop[view]'"


class ViewUnavailable(ConfigError):
    """foxglove-sdk (the ``view`` extra) is not installed."""


def require_foxglove() -> Any:
    """The ``foxglove`` module, or :class:`ViewUnavailable` naming the extra."""
    try:
        import foxglove
    except ImportError:
        raise ViewUnavailable(
            f"the live view and the typed export need foxglove-sdk: {EXTRA_HINT}"
        ) from None
    return foxglove


def camera_models(scenario: Scenario) -> dict[str, Any]:
    """role -> :class:`~common.record.foxglove_channels.CameraModel` of the quadrotor nodes'
    observers (the intrinsics they are given, the target points), for predicted corners."""
    from zenoh_teleop.common.node.teleop_node import (
        make_camera,
        marker_layout,
        rendered_camera_spec,
        target_points,
    )
    from zenoh_teleop.common.record.foxglove_channels import CameraModel

    cam = scenario.camera
    if cam.mode == "rendered":
        from zenoh_teleop.common.sim.rendered_camera import (
            intrinsics_from_projection,
            projection_matrix,
            with_calibration_error,
        )
        from zenoh_teleop.common.vision.markers import corner_points

        spec = rendered_camera_spec(scenario)
        true = intrinsics_from_projection(projection_matrix(spec), spec.width, spec.height)
        model = CameraModel(
            with_calibration_error(true, spec), corner_points(marker_layout(scenario))
        )
    else:
        observer_camera = make_camera(scenario).with_calibration_error(
            cam.calibration_error_focal, cam.calibration_error_principal_px
        )
        model = CameraModel(observer_camera, target_points(scenario))
    roles = ("master",) if scenario.robot.slave == "arm" else ROLES
    return dict.fromkeys(roles, model)


@dataclass
class ViewCounters:
    """What the view received and forwarded, per stream (read by tests and the bench)."""

    states: int = 0
    images: int = 0
    statuses: int = 0
    rejected: int = 0  # failed to decode
    dropped: int = 0  # decoded, but raised while being forwarded (logged once per kind)
    forwarded_states: int = 0
    arm_frames: int = 0
    humans: int = 0
    last_state_ns: dict[str, int] = field(default_factory=dict)


class LiveView:
    """The Zenoh subscribers feeding one :class:`FoxgloveChannels` (see the module docstring).

    ``clock_ns``: log-time source (Unix ns); ``arm_slave``: the slave is paper B's arm (its
    state is no camera pose: its frames come from ``slave/arm``, which also tells). Call
    :meth:`close` to undeclare everything.
    """

    def __init__(
        self,
        session: zenoh.Session,
        sid: str,
        channels: Any,
        clock_ns: Callable[[], int] = time.time_ns,
        arm_slave: bool = False,
    ) -> None:
        self.sid = sid
        self.arm_slave = arm_slave  # the slave's state is the arm's channel form, not a pose
        self.channels = channels
        self.counters = ViewCounters()
        self._clock_ns = clock_ns
        self._lock = threading.Lock()
        self._decoders: dict[str, StateDecoder] = {role: StateDecoder(sid, role) for role in ROLES}
        self._next_state_ns: dict[str, int] = dict.fromkeys(ROLES, 0)
        self._delays: dict[str, float | None] = {"m2s_ms": None, "s2m_ms": None}
        self._reported: set[str] = set()
        handlers = [
            *((state_key(sid, r), self._state_handler(r)) for r in ROLES),
            *((image_key(sid, r), self._on_image) for r in ROLES),
            (f"teleop/{sid}/slave/arm", self._on_arm),
            (human_key(sid), self._on_human),
            (status_key(sid, "*"), self._on_status),
        ]
        self._subs = [session.declare_subscriber(k, self._guarded(h)) for k, h in handlers]

    def _guarded(self, handler: Callable[[zenoh.Sample], None]) -> Callable[[zenoh.Sample], None]:
        """``handler`` that never raises into Zenoh: a message it fails on is counted in
        ``dropped`` and dropped (the first failure of each kind is logged on stderr)."""

        def guarded(sample: zenoh.Sample) -> None:
            try:
                handler(sample)
            except Exception as exc:
                with self._lock:
                    self.counters.dropped += 1
                    first = type(exc).__name__ not in self._reported
                    self._reported.add(type(exc).__name__)
                if first:
                    print(
                        f"teleop view: dropped a message on {sample.key_expr}: "
                        f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}",
                        file=sys.stderr,
                        flush=True,
                    )

        return guarded

    def _state_handler(self, role: str) -> Callable[[zenoh.Sample], None]:
        def on_state(sample: zenoh.Sample) -> None:
            # decode only what is forwarded: the view shares the cores with the control loops
            now = self._clock_ns()
            with self._lock:
                self.counters.states += 1
                if now < self._next_state_ns[role]:
                    return
            msg = self._decoders[role].decode(sample.payload.to_bytes(), now * 1e-9)
            with self._lock:
                if msg is None:
                    self.counters.rejected += 1
                    return
                self._next_state_ns[role] = now + int(STATE_PERIOD_S * 1e9)
                self.counters.forwarded_states += 1
                self.counters.last_state_ns[role] = now
            if not (role == "slave" and (self.arm_slave or self.counters.arm_frames)):
                self.channels.estimate(role, pose_from_rotvec(msg.p, msg.zeta), now)
            # t_state_s (the node's send time, s) lets a client measure state -> WebSocket
            wrench = {"f_ext": list(msg.f), "tau_ext": list(msg.tau), "t_state_s": [msg.t]}
            self.channels.wrenches(role, wrench, now)

        return on_state

    def _on_image(self, sample: zenoh.Sample) -> None:
        msg = decode_image_message(sample.payload.to_bytes())
        with self._lock:
            if msg is None:
                self.counters.rejected += 1
                return
            self.counters.images += 1
        self.channels.camera_frame(msg, self._clock_ns())

    def _on_arm(self, sample: zenoh.Sample) -> None:
        msg = decode_arm_view(sample.payload.to_bytes())
        with self._lock:
            if msg is None:
                self.counters.rejected += 1
                return
            self.counters.arm_frames += 1
        self.channels.arm(msg, self._clock_ns())

    def _on_human(self, sample: zenoh.Sample) -> None:
        human = HumanInput()
        accepted = human.deliver(sample.payload.to_bytes(), 0.0)
        with self._lock:
            if not accepted:
                self.counters.rejected += 1
                return
            self.counters.humans += 1
        self.channels.human_capsules(human.capsules(), self._clock_ns())

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            status = json.loads(sample.payload.to_bytes())
        except ValueError:
            status = None
        role = status.get("role") if isinstance(status, dict) else None
        if role not in ROLES:
            with self._lock:
                self.counters.rejected += 1
            return
        now = self._clock_ns()
        with self._lock:
            self.counters.statuses += 1
            # a node's peer delay is the other direction's link delay
            self._delays["s2m_ms" if role == "master" else "m2s_ms"] = _number(
                status.get("peer_delay_ms")
            )
            delays = dict(self._delays)
        self.channels.node_status(role, status, now)
        self.channels.delays(delays["m2s_ms"], delays["s2m_ms"], now)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def _number(value: object) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None


@dataclass(frozen=True)
class ViewTarget:
    """Which session to watch and how to reach it."""

    sid: str
    net: NetConfig
    scenario: Scenario | None = None


def target_from_run(run_dir: Path, net: NetConfig) -> ViewTarget:
    """The session of a ``teleop run`` in progress (its ``session.json``; ``config.toml`` for
    the camera models); ``net``'s endpoints, if any, replace the file's."""
    path = run_dir / "session.json"
    try:
        info = json.loads(path.read_text())
        sid, endpoints = info["sid"], info["endpoints"]
        if not (isinstance(sid, str) and isinstance(endpoints, dict)):
            raise TypeError("sid must be a string and endpoints a map")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"--run: cannot read {path}: {exc}") from exc
    connect = net.connect or tuple(str(e) for e in endpoints.values())
    scenario = (
        load_scenario(str(run_dir / "config.toml")) if (run_dir / "config.toml").exists() else None
    )
    return ViewTarget(
        sid,
        NetConfig(
            mode=net.mode,
            connect=connect,
            config_file=net.config_file,
            multicast_scouting=net.multicast_scouting,
        ),
        scenario,
    )


def run_view(
    target: ViewTarget,
    host: str,
    port: int,
    stop: threading.Event,
    on_ready: Callable[[str], None] | None = None,
) -> int:
    """Serve the live view until ``stop`` is set; returns an exit code."""
    foxglove = require_foxglove()
    from zenoh_teleop.common.record.foxglove_channels import FoxgloveChannels

    context = foxglove.Context()
    cameras = camera_models(target.scenario) if target.scenario is not None else None
    channels = FoxgloveChannels(context, cameras)
    session = open_session(target.net)  # first: a session refused (credentials) serves nothing
    try:
        server = foxglove.start_server(
            name=f"zenoh-teleop {target.sid}", host=host, port=port, context=context
        )
    except Exception as exc:  # the SDK raises its own error types for a taken port
        session.close()
        raise ConfigError(f"--port {port}: cannot serve ws://{host}:{port}: {exc}") from None
    arm = target.scenario is not None and target.scenario.robot.slave == "arm"
    view = LiveView(session, target.sid, channels, arm_slave=arm)
    url = f"ws://{host}:{server.port}"
    if on_ready is not None:
        on_ready(url)
    try:
        stop.wait()
    finally:
        view.close()
        session.close()
        server.stop()
        channels.close()
    counts = {**view.counters.__dict__, "dropped_predictions": channels.dropped_predictions}
    print(f"teleop view: {json.dumps(counts)}", file=sys.stderr)
    return 0
