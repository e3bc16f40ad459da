"""Per-direction link emulation specs from a scenario's ``[link]`` section."""

from __future__ import annotations

from zenoh_teleop.common.config import Scenario
from zenoh_teleop.netem.policy import LinkDirectionSpec


def link_specs(scenario: Scenario) -> dict[str, LinkDirectionSpec]:
    """``{"m2s": ..., "s2m": ...}`` netem specs of the scenario's link."""
    link = scenario.link
    return {
        direction: LinkDirectionSpec(
            delay_s=delay_s,
            jitter_s=link.jitter_s,
            jitter_distribution=link.jitter_distribution,
            loss=link.loss,
            duplicate=link.duplicate,
        )
        for direction, delay_s in (("m2s", link.m2s_delay_s), ("s2m", link.s2m_delay_s))
    }
