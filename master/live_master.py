"""The master node driven by a live operator (``[operator] profile = "live"``).

A :class:`TeleopNode` whose external wrench is a :class:`LiveOperator` fed from the side input
``operator/input`` (``teleop/<sid>/operator/input``, subscribed by the real-time runtime), and
which produces one feedback message per tick on the side output ``operator/feedback``: the
coupling wrench the master applied in that tick (body frame, N and N m, exactly the
``f_ctrl``/``tau_ctrl`` of the telemetry row), the applied operator wrench, mode, coupling gain,
the measured slave->master delay and the master-slave gap (see
``common.bilateral.operator_wire``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from zenoh_teleop.common.bilateral.live_operator import LiveOperator
from zenoh_teleop.common.bilateral.messages import Role
from zenoh_teleop.common.bilateral.models import Wrench
from zenoh_teleop.common.bilateral.operator_wire import OperatorFeedback, encode_feedback
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.math.geometry import Floats, RigidMotion
from zenoh_teleop.common.node.base import FeatureSource, RobotWorld, TelemetrySink
from zenoh_teleop.common.node.teleop_node import TeleopNode

OPERATOR_INPUT = "operator/input"
OPERATOR_FEEDBACK = "operator/feedback"


def _vec3(a: Floats) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


class LiveMasterNode(TeleopNode):
    """The quadrotor master with live operator input and force feedback out."""

    def __init__(
        self,
        role: Role,
        sid: str,
        scenario: Scenario,
        world: RobotWorld,
        features: FeatureSource,
        external: Any,
        wall_clock: Callable[[], float],
        telemetry: TelemetrySink | None = None,
    ) -> None:
        if not isinstance(external, LiveOperator):
            raise TypeError("LiveMasterNode needs a LiveOperator as its external wrench")
        self.live = external
        self.sid = sid
        self.feedback_sent = 0
        self._tick_wall_s = math.nan
        self._tick_t_s = 0.0
        super().__init__(role, sid, scenario, world, features, external, wall_clock, telemetry)

    def tick(self) -> bytes:
        self._tick_wall_s, self._tick_t_s = self._wall(), self.t_s
        return super().tick()

    def side_inputs(self) -> Mapping[str, Callable[[object, float], object]]:
        return {OPERATOR_INPUT: self.live.deliver}

    def side_outputs(self) -> Mapping[str, Callable[[], bytes | None]]:
        return {**super().side_outputs(), OPERATOR_FEEDBACK: self.feedback_payload}

    def feedback(self) -> OperatorFeedback:
        """This tick's feedback (call after :meth:`tick`)."""
        ctrl: Wrench = self.endpoint.last_control
        op = self.last_external
        peer = self.endpoint.peer
        d_s2m = gap = None
        if peer is not None:
            d_s2m = float(self.endpoint.peer_received_wall_s - peer.t)
            d = self.observer.g_co[:3, 3] - peer.p
            gap = float(math.sqrt(float(d @ d)))
        return OperatorFeedback(
            sid=self.sid,
            seq=self.feedback_sent,
            t=self._tick_wall_s,
            ts=self._tick_t_s,
            f=_vec3(ctrl.force),
            tau=_vec3(ctrl.torque),
            f_op=_vec3(op.force),
            tau_op=_vec3(op.torque),
            mode=self.supervisor.mode,
            alpha=float(self.supervisor.alpha),
            op=self.live.state,
            d_s2m=d_s2m,
            d_m2s=self.endpoint.peer_measured_delay_s(),
            gap=gap,
        )

    def feedback_payload(self) -> bytes:
        payload = encode_feedback(self.feedback())
        self.feedback_sent += 1
        return payload

    def _row(self, t: float, g_true: RigidMotion, own: Any) -> dict[str, object]:
        row = super()._row(t, g_true, own)
        row["op_state"] = self.live.state
        row["op_gain"] = self.live.gain
        row["op_gain_wall"] = self.live.evaluated_wall_s  # the deadman ramp's clock (s)
        sample = self.live.last_sample  # the held input, as the operator sent it
        row["op_input_t"] = sample.t if sample is not None else math.nan
        row["op_input_f"] = list(sample.f) if sample is not None else [math.nan] * 3
        row["op_input_tau"] = list(sample.tau) if sample is not None else [math.nan] * 3
        return row

    def status_extra(self) -> dict[str, object]:
        live = self.live
        return {
            "operator": live.state,
            "operator_gain": live.gain,
            "operator_accepted": live.decoder.accepted,
            "operator_rejected": live.decoder.rejected_total,
        }

    def report_extra(self) -> dict[str, object]:
        d = self.live.decoder
        return {
            "operator": {
                "accepted": d.accepted,
                "rejections": dict(d.rejections),
                "rejected_total": d.rejected_total,
                "feedback_sent": self.feedback_sent,
                "final_state": self.live.state,
            }
        }
