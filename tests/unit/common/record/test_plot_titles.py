"""Every figure of every shipped scenario says which run it shows (title and PNG metadata).

Each scenario runs for a few tenths of a simulated second in this process (``teleop run
--sim-time``), with its plots; every PNG in ``plots/`` must carry the scenario's name, its
coupling law and both delays in its ``Title`` metadata, which is also the figure's title.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from zenoh_teleop.common.app.cli import main
from zenoh_teleop.common.config import list_scenarios, load_scenario
from zenoh_teleop.common.record.run_caption import run_caption

Image = pytest.importorskip("PIL.Image")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

EXPECTED = {  # the figures a run of each kind draws
    "quadrotor": {"poses.png", "forces.png", "link_delay.png"},
    "rendered": {"camera_master.png", "camera_slave.png"},
    "human": {"tool_path.png"},
    "arm": {"arm_contact.png"},
    "press": {"press.png"},
}


@pytest.mark.parametrize("name", list_scenarios())
def test_every_plot_names_scenario_law_and_delays(name: str, tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc = main(["run", name, "--sim-time", "--duration", "0.4", "--out", str(out), "--quiet"])
    assert rc in (0, 5), rc  # stable, or too short to tell
    scenario = load_scenario(name, (), 0.4)
    plots = {p.name: p for p in (out / "plots").glob("*.png")}
    if name == "arm-press":
        wanted = EXPECTED["press"]
    else:
        wanted = set(EXPECTED["quadrotor"])
        if scenario.camera.mode == "rendered" and scenario.robot.slave == "quadrotor":
            wanted |= EXPECTED["rendered"]
        if scenario.human.source != "none":
            wanted |= EXPECTED["human"]
        if scenario.robot.slave == "arm":
            wanted |= EXPECTED["arm"]
    assert wanted <= set(plots), sorted(plots)
    caption = run_caption(scenario, out)
    link = scenario.link
    for png in plots.values():
        with Image.open(png) as image:
            title = image.info.get("Title", "")
        assert caption in title, (png.name, title)
        for part in (name, f"law {scenario.control.law}", f"m2s {link.m2s_delay_s:.2f} s"):
            assert part in title, (png.name, part)
