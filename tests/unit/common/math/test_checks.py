"""The shared range predicates of zenoh_teleop.common.math.checks."""

import math

import pytest

from zenoh_teleop.common.math.checks import in_range, is_finite_real, range_text


@pytest.mark.parametrize(
    ("value", "lo_open", "inside"),
    [(0.0, False, True), (0.0, True, False), (1.0, True, True), (1.0 + 1e-12, False, False),
     (math.nan, False, False), (math.inf, False, False), (0.5, True, True)],
)  # fmt: skip
def test_in_range_closed_or_open_at_the_bottom(value: float, lo_open: bool, inside: bool) -> None:
    assert in_range(value, 0.0, 1.0, lo_open) is inside


def test_range_text_says_which_end_is_open() -> None:
    assert range_text(0.0, 5.0) == "[0.0, 5.0]"
    assert range_text(0, 5, lo_open=True) == "(0, 5]"


@pytest.mark.parametrize("value", [True, "1", None, math.nan, -math.inf, [1.0]])
def test_is_finite_real_rejects_bools_non_numbers_and_non_finite(value: object) -> None:
    assert not is_finite_real(value)
