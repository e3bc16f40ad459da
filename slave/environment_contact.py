"""The remote environment touching the slave: a spring-damper around its rest pose."""

from __future__ import annotations

from zenoh_teleop.common.bilateral.models import EnvironmentModel, Wrench, rest_pose
from zenoh_teleop.common.config import Scenario
from zenoh_teleop.common.math.geometry import Floats, RigidMotion, so3_log_rows


class EnvironmentContact:
    """External wrench on the slave from its TRUE relative pose and body velocity."""

    def __init__(self, scenario: Scenario) -> None:
        rest_p, rest_zeta = rest_pose(scenario)
        self.model = EnvironmentModel(scenario.environment, rest_p, rest_zeta)

    def wrench(self, t_s: float, g_co_true: RigidMotion, V_true: Floats) -> Wrench:
        (row0, row1, row2), p_co = g_co_true
        return self.model.force_on_robot(
            p_co, so3_log_rows(row0, row1, row2), V_true[:3], V_true[3:]
        )
