"""What every node kind offers its runtimes: :class:`EndpointNode` and the parts it is made of.

A node kind (the quadrotor in :mod:`.teleop_node`, the arm in ``slave.arm_node``) wires a world,
a feature source, an estimator and a :class:`CouplingEndpoint`; the runtimes (real-time and
lockstep) drive any of them through this interface only.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from zenoh_teleop.common.bilateral.endpoint import CouplingEndpoint
from zenoh_teleop.common.bilateral.messages import Role, StateDecoder, StateMessage
from zenoh_teleop.common.bilateral.models import Wrench
from zenoh_teleop.common.bilateral.safety import CouplingSupervisor
from zenoh_teleop.common.bilateral.stability import Verdict
from zenoh_teleop.common.math.geometry import Array, Floats, RigidMotion
from zenoh_teleop.common.vision.camera import FeatureFrame, PinholeCamera

TelemetrySink = Callable[[dict[str, Any]], None]


class ExternalWrench(Protocol):
    """What acts on the robot from outside the controller (operator or environment)."""

    def wrench(self, t_s: float, g_co_true: RigidMotion, V_true: Floats) -> Wrench:
        """``g_co_true``: the true relative pose as rotation rows and translation (m);
        ``V_true``: the true body velocity ``[v; ω]`` (six floats, m/s and rad/s)."""


class FeatureSource(Protocol):
    """A camera: features of the target for the true relative pose at time ``t_s``.

    ``camera`` is the intrinsics the observer is given and ``points_o`` (n, 3) the target
    points that ``FeatureFrame.ids`` index; a source with images also has ``last_image``,
    one that renders in a worker process ``send_held()`` (see ``EndpointNode.after_publish``).
    """

    camera: PinholeCamera
    points_o: Array

    def capture(self, g_co_true: Array, t_s: float) -> FeatureFrame: ...


class RobotWorld(Protocol):
    """The part of a simulated world a node uses (see ``zenoh_teleop.common.sim.quadrotor``)."""

    @property
    def time_s(self) -> float: ...

    def relative_pose(self) -> Array: ...

    def relative_motion(self) -> RigidMotion: ...

    def body_velocity(self) -> Floats: ...

    def apply_body_wrench(self, force_b: Floats, torque_b: Floats) -> None: ...

    def step(self, n: int = 1) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class CameraSnapshot:
    """One camera frame kept for the run's pictures: image, detected and predicted pixels."""

    t_s: float
    image: Array
    detected_px: Array
    predicted_px: Array


@dataclass
class NodeCounters:
    """Per-node counts (messages sent and received are the endpoint's)."""

    ticks: int = 0
    frames: int = 0
    frames_without_features: int = 0


class EndpointNode(ABC):
    """What every node kind (quadrotor here, arm in ``slave.arm_node``) offers its runtimes.

    The runtimes read ``decoder``, ``supervisor``, ``verdict``, ``warnings``, ``counters`` and
    ``status_p_co``, set ``peer_alive`` and ``incarnation``, and call :meth:`deliver`,
    :meth:`tick`, :meth:`after_publish` and :meth:`close`; a node kind provides the abstract
    members and ``endpoint``.
    """

    role: Role
    peer_role: Role
    dt_s: float  # control period (s)
    endpoint: CouplingEndpoint
    counters: NodeCounters
    camera_snapshots: list[CameraSnapshot]

    @property
    @abstractmethod
    def t_s(self) -> float:
        """Node (simulated) time (s)."""

    @property
    @abstractmethod
    def status_p_co(self) -> Floats:
        """The node's position in channel form (``p_co``, m), for status lines."""

    @abstractmethod
    def tick(self) -> bytes:
        """One control period; returns the encoded outgoing state message."""

    def after_publish(self) -> None:
        """Work the tick leaves until its messages are out (both runtimes call it right
        after handing over the tick's state message and side outputs): a camera worker's
        next render request, so the render does not share the CPU with the tick. Nothing by
        default."""
        return None

    @abstractmethod
    def close(self) -> None:
        """Release the node's world (and any helper process)."""

    @property
    def decoder(self) -> StateDecoder:
        return self.endpoint.decoder

    @property
    def supervisor(self) -> CouplingSupervisor:
        return self.endpoint.supervisor

    @property
    def verdict(self) -> Verdict:
        return self.endpoint.verdict

    @property
    def warnings(self) -> list[str]:
        return self.endpoint.warnings

    @property
    def peer_alive(self) -> bool:
        return self.endpoint.peer_alive

    @peer_alive.setter
    def peer_alive(self, alive: bool) -> None:
        self.endpoint.peer_alive = alive

    @property
    def incarnation(self) -> int:
        return self.endpoint.incarnation

    @incarnation.setter
    def incarnation(self, inc: int) -> None:
        self.endpoint.incarnation = inc

    def report_extra(self) -> dict[str, object]:
        """Node-kind specific entries of ``telemetry/<role>.json`` (none by default)."""
        return {}

    def side_inputs(self) -> Mapping[str, Callable[[object, float], object]]:
        """Streams besides the peer's state: name -> handler(payload, receive time s); the
        real-time runtime subscribes ``teleop/<sid>/<name>`` for each. None by default."""
        return {}

    def side_outputs(self) -> Mapping[str, Callable[[], bytes | None]]:
        """Streams the node puts besides its state: name -> producer called after every tick
        (None: nothing this tick); the real-time runtime publishes ``teleop/<sid>/<name>``."""
        return {}

    def status_extra(self) -> dict[str, object]:
        """Node-kind specific entries of the ~2 Hz JSON status (none by default)."""
        return {}

    def deliver(self, payload: object, recv_wall_s: float) -> StateMessage | None:
        """Hand a received payload to the node; bad or stale messages are counted and dropped.

        Returns the accepted message (it becomes the newest peer state), or None.
        """
        return self.endpoint.deliver(payload, recv_wall_s)
