"""Tests of common.config: shipped scenarios, ``--set`` overrides, error messages, round trip.

Every :class:`ConfigError` must name the key, the offending value and what is allowed, so the
CLI can print one line. Values are SI (s, Hz, m, rad, N).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w

from zenoh_teleop.common.config import (
    ConfigError,
    ControlConfig,
    ObserverConfig,
    RunConfig,
    Scenario,
    apply_overrides,
    build_scenario,
    list_scenarios,
    load_scenario,
    load_scenario_data,
    parse_override,
)
from zenoh_teleop.common.math.geometry import pose_from_rotvec
from zenoh_teleop.common.vision.camera import PinholeCamera

SHIPPED = list_scenarios()


def test_the_paper_scenarios_are_shipped() -> None:
    assert {"paper-contact", "paper-coordination", "paper-experiment"} <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_loads(name: str) -> None:
    sc = load_scenario(name)
    assert isinstance(sc, Scenario)
    assert sc.name == name
    assert sc.description
    ratio = sc.run.physics_hz / sc.run.control_hz
    assert ratio == round(ratio) >= 1


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_initial_poses_see_every_target_point(name: str) -> None:
    sc = load_scenario(name)
    cam = PinholeCamera.from_fov(sc.camera.width, sc.camera.height, sc.camera.vertical_fov_deg)
    pts2 = np.array(sc.target.points_m)
    pts = np.column_stack([pts2, np.zeros(len(pts2))])
    for p, z in (
        (sc.initial.master_p_co, sc.initial.master_zeta_co),
        (sc.initial.slave_p_co, sc.initial.slave_zeta_co),
    ):
        assert cam.in_view(pose_from_rotvec(np.array(p), np.array(z)), pts).all(), (p, z)


def test_paper_contact_has_the_papers_gains() -> None:
    sc = load_scenario("paper-contact")
    assert sc.control.attitude == "bilateral"
    assert sc.control.K_p == (30.0,) * 3 and sc.control.K_v == (10.0,) * 3
    assert sc.control.K_zeta == (5.0,) * 3 and sc.control.K_omega == (10.0,) * 3
    assert sc.environment.K_sp == (10.0,) * 3 and sc.environment.B_sp == (0.0, 0.0, 1.0)
    assert sc.operator.f_op == (-5.0, 5.0, 10.0) and sc.operator.tau_op == (0.0, 0.0, 1.0)
    assert sc.initial.master_zeta_co[2] == pytest.approx(math.pi / 3)


def test_paper_experiment_has_the_measured_delays() -> None:
    sc = load_scenario("paper-experiment")
    assert (sc.link.m2s_delay_s, sc.link.s2m_delay_s) == (0.54, 0.88)
    assert sc.control.attitude == "coordination"


def test_defaults_fill_every_section() -> None:
    sc = build_scenario({})
    assert sc.name == "custom"
    assert sc.run.control_hz == 500.0 and sc.run.physics_hz == 1000.0
    assert sc.observer.K_e == (20.0,) * 6
    assert sc.environment.rest_p_co is None
    assert len(sc.target.points_m) == 8


# --- overrides -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("operator.f_op=[-5, 5, 10]", ("operator", "f_op", [-5, 5, 10])),
        ("control.attitude=coordination", ("control", "attitude", "coordination")),
        ('control.attitude="bilateral"', ("control", "attitude", "bilateral")),
        (" run.seed = 7 ", ("run", "seed", 7)),
        ("run.duration_s=2.5", ("run", "duration_s", 2.5)),
        ("observer.K_e=20", ("observer", "K_e", 20)),
        ("target.points_m=[[0, 0], [1, 0]]", ("target", "points_m", [[0, 0], [1, 0]])),
    ],
)
def test_parse_override_reads_toml_values(text: str, expected: tuple[str, str, Any]) -> None:
    assert parse_override(text) == expected


@pytest.mark.parametrize("text", ["run.seed", "seed=3", "a.b.c=1", ".seed=1", "run.=1"])
def test_parse_override_rejects_malformed_keys(text: str) -> None:
    with pytest.raises(ConfigError, match="--set"):
        parse_override(text)


def test_overrides_apply_on_top_of_a_shipped_scenario() -> None:
    sc = load_scenario(
        "paper-contact",
        ["operator.f_op=[-5, 5, 10.5]", "control.attitude=coordination", "observer.K_e=5"],
        duration_s=3.0,
    )
    assert sc.operator.f_op == (-5.0, 5.0, 10.5)
    assert all(isinstance(x, float) for x in sc.operator.f_op)
    assert sc.control.attitude == "coordination"
    assert sc.observer.K_e == (5.0,) * 6
    assert sc.run.duration_s == 3.0
    assert sc.control.K_p == (30.0,) * 3  # untouched keys keep the file's values


def test_apply_overrides_does_not_mutate_its_input() -> None:
    data = {"run": {"seed": 1}, "name": "x"}
    out = apply_overrides(data, [("run", "seed", 2), ("link", "m2s_delay_s", 0.1)])
    assert data == {"run": {"seed": 1}, "name": "x"}
    assert out["run"] == {"seed": 2} and out["link"] == {"m2s_delay_s": 0.1}


def test_override_into_a_non_section_is_an_error() -> None:
    with pytest.raises(ConfigError, match="name: not a section"):
        load_scenario("paper-contact", ["name.x=1"])


# --- errors name the key, the value and the range ---------------------------------------


@pytest.mark.parametrize(
    ("data", "fragments"),
    [
        ({"foo": {}}, ["foo", "unknown section", "run", "control"]),
        ({"run": 5}, ["run", "table"]),
        ({"run": {"bogus": 1}}, ["run.bogus", "unknown key", "duration_s", "control_hz"]),
        ({"run": {"duration_s": -1.0}}, ["run.duration_s", "-1.0", "[0.01, 86400.0]"]),
        ({"run": {"duration_s": math.nan}}, ["run.duration_s", "nan", "finite"]),
        ({"camera": {"noise_px": 51}}, ["camera.noise_px", "51", "[0.0, 50.0]"]),
        ({"control": {"K_p": [1.0, 2.0]}}, ["control.K_p", "[1.0, 2.0]", "list of 3"]),
        ({"observer": {"K_e": [1.0] * 5}}, ["observer.K_e", "list of 6"]),
        ({"control": {"K_p": [1.0, -2.0, 3.0]}}, ["control.K_p", "-2.0", "[0.0, 1000000.0]"]),
        ({"control": {"K_p": [1.0, True, 3.0]}}, ["control.K_p", "True", "numbers"]),
        ({"control": {"K_p": True}}, ["control.K_p", "True", "number"]),
        ({"run": {"duration_s": True}}, ["run.duration_s", "True", "number"]),
        ({"run": {"seed": False}}, ["run.seed", "False", "integer"]),
        ({"run": {"seed": 1.5}}, ["run.seed", "1.5", "integer", "[0, 2147483647]"]),
        ({"camera": {"width": 320.0}}, ["camera.width", "320.0", "integer"]),
        (
            {"control": {"attitude": "foo"}},
            ["control.attitude", "'foo'", "bilateral", "coordination"],
        ),
        ({"control": {"attitude": 1}}, ["control.attitude", "1", "bilateral"]),
        ({"operator": {"profile": "square"}}, ["operator.profile", "'square'", "piecewise"]),
        ({"run": {"control_hz": 300.0}}, ["run.physics_hz", "1000.0", "multiple", "300.0"]),
        (
            {"run": {"control_hz": 500.0, "physics_hz": 250.0}},
            ["run.physics_hz", "250.0", "multiple", "500.0"],
        ),
        (
            {"target": {"points_m": [[0, 0], [1, 0], [1, 1]]}},
            ["target.points_m", "3", "at least 4"],
        ),
        ({"target": {"points_m": [[0, 0, 0]] * 4}}, ["target.points_m", "[2 numbers]"]),
        ({"operator": {"profile": "piecewise"}}, ["operator.points", "at least one row"]),
        (
            {"operator": {"profile": "piecewise", "points": [[1, 0, 0, 0, 0, 0, 0]] * 2}},
            ["operator.points", "[1.0, 1.0]", "increase"],
        ),
        ({"environment": {"rest_p_co": [1.0, 2.0]}}, ["environment.rest_p_co", "list of 3"]),
        ({"environment": {"rest_p_co": 1000.0}}, ["environment.rest_p_co", "1000.0", "[-100.0"]),
        ({"environment": {"nope": 1.0}}, ["environment.nope", "unknown key", "K_sp"]),
    ],
)
def test_errors_name_key_value_and_range(data: dict[str, Any], fragments: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        build_scenario(data)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_config_error_is_a_value_error() -> None:
    assert issubclass(ConfigError, ValueError)


def test_unknown_scenario_lists_the_shipped_ones() -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario("no-such-scenario")
    message = str(info.value)
    assert "'no-such-scenario'" in message
    for name in SHIPPED:
        assert name in message


def test_missing_and_invalid_scenario_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_scenario(str(tmp_path / "absent.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("[run\nduration_s = 1\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_scenario(str(bad))


def test_a_scenario_file_by_path_takes_its_name_from_the_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text('[run]\nduration_s = 5.0\n[control]\nattitude = "coordination"\n')
    sc = load_scenario(str(path), ["run.seed=9"])
    assert sc.name == "mine"
    assert (sc.run.duration_s, sc.run.seed, sc.control.attitude) == (5.0, 9, "coordination")
    assert load_scenario_data(str(path))["name"] == "mine"


def test_a_bad_override_names_the_key_and_value() -> None:
    with pytest.raises(ConfigError, match=r"link\.m2s_delay_s = -0\.5: .*\[0\.0, 60\.0\]"):
        load_scenario("paper-experiment", ["link.m2s_delay_s=-0.5"])


# --- round trip ---------------------------------------------------------------------------


def _round_trip(sc: Scenario) -> Scenario:
    text = tomli_w.dumps(sc.to_toml_dict())
    return build_scenario(tomllib.loads(text))


@pytest.mark.parametrize("name", SHIPPED)
def test_to_toml_dict_round_trips_shipped_scenarios(name: str) -> None:
    sc = load_scenario(name)
    assert _round_trip(sc) == sc


def test_to_toml_dict_round_trips_every_kind_of_field() -> None:
    sc = build_scenario(
        {
            "name": "all-kinds",
            "description": "piecewise rows, optional vectors, ints and choices",
            "run": {"seed": 12345, "control_hz": 250, "physics_hz": 1000},
            "camera": {"width": 640, "height": 480, "noise_px": 0.5},
            "target": {"points_m": [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1], [0, 0.05]]},
            "observer": {"K_e": [1, 2, 3, 4, 5, 6], "velocity": "measured", "min_points": 5},
            "environment": {"rest_p_co": [0.0, 0.1, 2.0], "rest_zeta_co": 0.5},
            "operator": {
                "profile": "piecewise",
                "points": [[0, 0, 0, 0, 0, 0, 0], [2.5, 1, -1, 3, 0, 0, 0.25]],
            },
        }
    )
    back = _round_trip(sc)
    assert back == sc
    assert back.environment.rest_zeta_co == (0.5, 0.5, 0.5)
    assert back.operator.points[1] == (2.5, 1.0, -1.0, 3.0, 0.0, 0.0, 0.25)
    assert isinstance(back.run.seed, int)


@pytest.mark.parametrize(
    ("section", "kwargs"),
    [
        (RunConfig, {"duration_s": -1.0}),
        (ControlConfig, {"attitude": "bilaterl"}),
        (ControlConfig, {"K_p": (1.0, 2.0)}),
        (ObserverConfig, {"min_points": 2}),
    ],
)
def test_direct_construction_is_validated(section: type, kwargs: dict[str, Any]) -> None:
    with pytest.raises(ConfigError):
        section(**kwargs)
