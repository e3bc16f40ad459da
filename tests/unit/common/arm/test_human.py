"""Tests for common.arm.human: HumanSkeleton validation, its wire codec under hostile input, and
the scripted arm of paper B (positions in m, times in s)."""

from __future__ import annotations

import contextlib
import math
from typing import Any, Literal

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.arm.human import (
    MAX_SEGMENTS,
    HumanSkeleton,
    HumanSkeletonError,
    ScriptedHuman,
)
from zenoh_teleop.common.arm.skeleton import Capsule, closest_proximities

coord = st.floats(-100.0, 100.0, allow_nan=False)
point = st.tuples(coord, coord, coord)
names = st.text(min_size=1, max_size=32)


@st.composite
def skeletons(draw: st.DrawFn) -> HumanSkeleton:
    labels = draw(st.lists(names, max_size=MAX_SEGMENTS, unique=True))
    caps = tuple(
        Capsule(draw(point), draw(point), draw(st.floats(0.0, 2.0)), label) for label in labels
    )
    return HumanSkeleton(draw(st.floats(-1e12, 1e12)), caps)


def _valid_wire() -> dict[str, Any]:
    return {
        "v": 1,
        "t": 12.5,
        "seg": [
            {"n": "upper_arm", "a": [0.0, 1.0, 0.8], "b": [0.0, 1.0, 0.5], "r": 0.06},
            {"n": "forearm", "a": [0.0, 1.0, 0.5], "b": [0.3, 1.0, 0.5], "r": 0.05},
            {"n": "torso", "a": [0.0, 1.2, 0.0], "b": [0.0, 1.2, 0.8], "r": 0.2},
        ],
    }


@settings(max_examples=100, deadline=None)
@given(skeletons())
def test_wire_round_trip_through_msgpack(sk: HumanSkeleton) -> None:
    data = msgpack.unpackb(msgpack.packb(sk.to_wire()))
    assert HumanSkeleton.from_wire(data) == sk


def test_from_wire_decodes_named_segments() -> None:
    sk = HumanSkeleton.from_wire(_valid_wire())
    assert sk.t_s == 12.5
    assert [c.name for c in sk.segments] == ["upper_arm", "forearm", "torso"]
    np.testing.assert_array_equal(sk.segment("forearm").b, [0.3, 1.0, 0.5])
    assert sk.segment("torso").radius_m == 0.2
    with pytest.raises(KeyError):
        sk.segment("head")


def _set(path: tuple[Any, ...], value: object) -> dict[str, Any]:
    wire = _valid_wire()
    node: Any = wire
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return wire


@pytest.mark.parametrize(
    ("wire", "field"),
    [
        (_set(("v",), 2), "v"),
        (_set(("v",), True), "v"),
        (_set(("t",), math.nan), "t"),
        (_set(("t",), math.inf), "t"),
        (_set(("t",), "12"), "t"),
        (_set(("t",), 10**400), "t"),
        (_set(("seg",), {"n": "x"}), "seg"),
        (_set(("seg",), [{"n": "a", "a": [0, 0, 0], "b": [0, 0, 0], "r": 0.1}] * 33), "seg"),
        (_set(("seg", 1), [1, 2, 3]), "seg[1]"),
        (_set(("seg", 1, "a"), [0.0, 1.0]), "seg[1].a"),
        (_set(("seg", 1, "a"), [0.0, 100.5, 0.0]), "seg[1].a[1]"),
        (_set(("seg", 1, "b"), [0.0, 1.0, -math.inf]), "seg[1].b[2]"),
        (_set(("seg", 1, "b"), [0.0, False, 0.0]), "seg[1].b[1]"),
        (_set(("seg", 1, "b"), [0.0, None, 0.0]), "seg[1].b[1]"),
        (_set(("seg", 2, "r"), 2.5), "seg[2].r"),
        (_set(("seg", 2, "r"), -0.01), "seg[2].r"),
        (_set(("seg", 2, "n"), "forearm"), "seg[2].n"),
        (_set(("seg", 2, "n"), ""), "seg[2].n"),
        (_set(("seg", 2, "n"), b"torso"), "seg[2].n"),
        (_set(("seg", 2, "n"), "x" * 33), "seg[2].n"),
        (_set(("seg", 0, "extra"), 1), "seg[0]"),
        (_set(("extra",), 1), "message"),
        ({"v": 1, "t": 0.0}, "seg"),
        ([1, 2, 3], "message"),
        (None, "message"),
        (b"\x93\x01", "message"),
    ],
)
def test_from_wire_rejects_bad_fields_naming_them(wire: object, field: str) -> None:
    with pytest.raises(HumanSkeletonError) as info:
        HumanSkeleton.from_wire(wire)
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: ")
    assert len(str(info.value)) < 200  # hostile values are shortened in the message


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**64), max_value=2**64)
    | st.floats()
    | st.text(max_size=40)
    | st.binary(max_size=10),
    lambda children: (
        st.lists(children, max_size=5)
        | st.dictionaries(
            st.text(max_size=5) | st.sampled_from(["v", "t", "seg", "n", "a", "b", "r"]),
            children,
            max_size=5,
        )
    ),
    max_leaves=30,
)


@settings(max_examples=500, deadline=None)
@given(msgpack_values)
def test_from_wire_raises_only_its_own_error_on_arbitrary_input(data: object) -> None:
    with contextlib.suppress(HumanSkeletonError):
        HumanSkeleton.from_wire(data)


@settings(max_examples=500, deadline=None)
@given(
    st.sampled_from(
        [
            ("v",),
            ("t",),
            ("seg",),
            ("seg", 0),
            ("seg", 1, "a"),
            ("seg", 1, "a", 2),
            ("seg", 2, "r"),
            ("seg", 2, "n"),
            ("seg", 0, "b"),
        ]
    ),
    msgpack_values,
)
def test_from_wire_survives_a_mutated_valid_message(path: tuple[Any, ...], value: object) -> None:
    try:
        sk = HumanSkeleton.from_wire(_set(path, value))
    except HumanSkeletonError:
        return
    for cap in sk.segments:  # whatever was accepted is within bounds
        assert np.all(np.abs(cap.a) <= 100.0) and np.all(np.abs(cap.b) <= 100.0)
        assert 0.0 <= cap.radius_m <= 2.0


def test_from_wire_nets_hostile_objects() -> None:
    class Exploding(dict[str, int]):
        def keys(self) -> Any:
            raise RuntimeError("boom")

    with pytest.raises(HumanSkeletonError, match=r"^message:"):
        HumanSkeleton.from_wire(Exploding(v=1))


def test_direct_construction_is_validated() -> None:
    arm = Capsule([0, 1, 0.5], [0.3, 1, 0.5], 0.05, "forearm")
    with pytest.raises(HumanSkeletonError, match=r"^t_s:"):
        HumanSkeleton(math.nan, (arm,))
    with pytest.raises(HumanSkeletonError, match=r"^segments\[1\]\.name:"):
        HumanSkeleton(0.0, (arm, arm))
    with pytest.raises(HumanSkeletonError, match=r"^segments\[0\]\.radius_m:"):
        HumanSkeleton(0.0, (Capsule([0, 0, 0], [0, 0, 1], 3.0, "torso"),))
    with pytest.raises(HumanSkeletonError, match=r"^segments\[0\]\.a\[2\]:"):
        HumanSkeleton(0.0, (Capsule([0, 0, 101], [0, 0, 1], 0.1, "torso"),))
    with pytest.raises(HumanSkeletonError, match=r"^segments:"):
        HumanSkeleton(0.0, [arm])  # type: ignore[arg-type]
    assert issubclass(HumanSkeletonError, ValueError)


# --- ScriptedHuman ------------------------------------------------------------------------------


def test_scripted_human_default_is_paper_arm() -> None:
    sk = ScriptedHuman().skeleton_at(3.0)
    assert sk.t_s == 3.0
    (arm,) = sk.segments
    assert arm.name == "forearm" and arm.radius_m == 0.05
    np.testing.assert_allclose(arm.a, [-0.3, 1.0, 0.5])
    np.testing.assert_allclose(arm.b, [0.3, 1.0, 0.5])
    assert arm.b[0] - arm.a[0] == pytest.approx(0.6)  # parallel to x


@pytest.mark.parametrize(("axis", "index"), [("x", 0), ("y", 1)])
def test_scripted_human_slides_between_start_and_stop(axis: Literal["x", "y"], index: int) -> None:
    human = ScriptedHuman(
        length_m=0.4, radius_m=0.04, slide_axis=axis, slide_speed_m_s=-0.1, start_s=2.0, stop_s=5.0
    )
    centre = {
        t: 0.5 * (human.skeleton_at(t).segments[0].a + human.skeleton_at(t).segments[0].b)
        for t in (0.0, 2.0, 3.0, 5.0, 9.0)
    }
    base = np.array([0.0, 1.0, 0.5])
    np.testing.assert_allclose(centre[0.0], base)
    np.testing.assert_allclose(centre[2.0], base)
    moved = base.copy()
    moved[index] -= 0.1
    np.testing.assert_allclose(centre[3.0], moved)
    moved[index] -= 0.2
    np.testing.assert_allclose(centre[5.0], moved)
    np.testing.assert_allclose(centre[9.0], moved)  # rests after stop_s
    arm = human.skeleton_at(3.0).segments[0]
    assert float(np.linalg.norm(arm.b - arm.a)) == pytest.approx(0.4)


def test_scripted_human_feeds_the_skeleton_algorithm() -> None:
    human = ScriptedHuman(slide_axis="y", slide_speed_m_s=-0.2, start_s=0.0, stop_s=2.0)
    tool = [Capsule([0, 0.5, 0.5], [0, 0.5, 0.5], 0.03, "tool")]
    before = closest_proximities(tool, human.skeleton_at(0.0).segments)[0].distance_m
    after = closest_proximities(tool, human.skeleton_at(2.0).segments)[0].distance_m
    assert before == pytest.approx(0.5 - 0.08)
    assert after == pytest.approx(0.1 - 0.08)  # the arm came 0.4 m closer


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"length_m": -0.1}, "length_m"),
        ({"radius_m": 2.1}, "radius_m"),
        ({"centre_m": (0.0, math.nan, 0.5)}, "centre_m[1]"),
        ({"centre_m": (0.0, 1.0)}, "centre_m"),
        ({"slide_axis": "z"}, "slide_axis"),
        ({"slide_speed_m_s": math.inf}, "slide_speed_m_s"),
        ({"start_s": 5.0, "stop_s": 1.0}, "stop_s"),
        ({"name": ""}, "name"),
        ({"slide_axis": "x", "slide_speed_m_s": 10.0, "stop_s": 100.0}, "centre_m"),
    ],
)
def test_scripted_human_rejects_bad_config(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(HumanSkeletonError) as info:
        ScriptedHuman(**kwargs)
    assert info.value.field == field


def test_scripted_human_rejects_non_finite_time() -> None:
    with pytest.raises(HumanSkeletonError, match=r"^t_s:"):
        ScriptedHuman().skeleton_at(math.nan)
