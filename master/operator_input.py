"""The human operator's hand on the master: a scripted force/torque profile."""

from __future__ import annotations

from zenoh_teleop.common.bilateral.models import OperatorModel, Wrench
from zenoh_teleop.common.config import OperatorConfig
from zenoh_teleop.common.math.geometry import Floats, RigidMotion


class OperatorInput:
    """External wrench on the master: the operator model at the node's time."""

    def __init__(self, cfg: OperatorConfig) -> None:
        self.model = OperatorModel(cfg)

    def wrench(self, t_s: float, g_co_true: RigidMotion, V_true: Floats) -> Wrench:
        return self.model.wrench(t_s)
