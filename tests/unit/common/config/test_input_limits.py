"""Hostile configuration input is one ConfigError line, never a traceback (issue 14, defect 7)."""

from __future__ import annotations

from pathlib import Path

import pytest

from zenoh_teleop.common.config import ConfigError, load_scenario
from zenoh_teleop.common.config.input_limits import MAX_SCENARIO_BYTES, safe_name


def _file(tmp_path: Path, content: str | bytes, name: str = "s.toml") -> str:
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return str(path)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("[run]\nseed = " + "9" * 400 + "\n", r"run\.seed = <an integer of 400 digits>.*\[0, "),
        ("[run]\nseed = " + "9" * 5000 + "\n", r"invalid TOML: Exceeds the limit"),
        ("[run]\nseed = " + "[" * 5000 + "]" * 5000 + "\n", r"nested too deeply"),
        ("[run]\nseed = [[[[[1]]]]]\n", r"run\.seed: nested deeper than 4"),
        (b"\x80\x81\xfe binary \x00\xff", r"not UTF-8 text"),
        ('name = "a\\u0000b"\n', r"name = 'a\\x00b': must be 1\.\.100 characters"),
        ('name = "../../x"\n', r"name = '\.\./\.\./x'"),
        ('name = "/tmp/x"\n', r"name = '/tmp/x'"),
        ('name = ".."\n', r"name = '\.\.'"),
    ],
)
def test_hostile_scenario_file_is_one_config_error(
    tmp_path: Path, content: str | bytes, match: str
) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        load_scenario(_file(tmp_path, content))
    assert "\n" not in str(info.value)


def test_huge_scenario_file_is_refused_by_size(tmp_path: Path) -> None:
    path = _file(tmp_path, "# " + "x" * (MAX_SCENARIO_BYTES + 10) + "\n")
    with pytest.raises(ConfigError, match=f"larger than the limit of {MAX_SCENARIO_BYTES} bytes"):
        load_scenario(path)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("run.seed=" + "9" * 400, r"run\.seed = <an integer of 400 digits>: out of range"),
        ("run.seed=" + "9" * 5000, r"--set run\.seed: Exceeds the limit"),
        ("run.seed=" + "[" * 5000, r"--set run\.seed: nested too deeply"),
        ("run.duration_s=" + "9" * 400, r"run\.duration_s = <an integer of 400 digits>"),
    ],
)
def test_hostile_override_is_one_config_error(override: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_scenario("paper-contact", [override])


def test_a_bare_word_override_is_still_a_string() -> None:
    assert load_scenario("paper-contact", ["control.attitude=bilateral"]).control.attitude == (
        "bilateral"
    )


def test_a_file_name_that_is_no_valid_name_gives_a_safe_default(tmp_path: Path) -> None:
    sc = load_scenario(_file(tmp_path, "", name="my scenario (v2).toml"))
    assert sc.name == "my_scenario__v2_"
    assert safe_name("..") == "s_" and safe_name("-x") == "s-x"


def test_unknown_scenario_suggests_the_closest() -> None:
    with pytest.raises(ConfigError, match=r"did you mean 'paper-contact'\?"):
        load_scenario("paper-contat")
