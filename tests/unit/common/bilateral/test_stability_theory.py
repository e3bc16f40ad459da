"""Tests of common.bilateral.stability_theory: the quasi-polynomial of one channel axis and its
roots.

Reference figures (issue 19, from an independent computation of the same quasi-polynomial):
simulation-1 gains K_p = 30, K_v = 10, m = 1 kg, K_sp = 10; the rightmost root without damping
has real part +0.19, +0.16, +0.10, +0.10 1/s for round trips 0.88, 1.28, 1.68, 2.08 s (x/y,
B = 0); the critical equal damping for T = 1.42 s is 1.52 (x/y, B = 0) and 1.06 (z, B = 1).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.bilateral import stability_theory
from zenoh_teleop.common.bilateral.stability_theory import (
    AxisModel,
    critical_damping,
    predict,
    rightmost_roots,
)


def sim1(T: float, B: float = 0.0, d: float = 0.0) -> AxisModel:
    return AxisModel(m_m=1.0, m_s=1.0, K=30.0, K_v=10.0, d_m=d, d_s=d, K_e=10.0, B_e=B, T=T)


@pytest.mark.parametrize(("T", "growth"), [(0.88, 0.19), (1.28, 0.16), (1.68, 0.10), (2.08, 0.10)])
def test_growth_rates_without_damping_match_the_issue(T: float, growth: float) -> None:
    p = predict(sim1(T))
    assert p.verdict == "unstable"
    assert p.growth_per_s == pytest.approx(growth, rel=0.05)
    assert p.frequency_hz > 0.3  # an oscillation, not a real root


def test_critical_damping_for_the_paper_link_matches_the_issue() -> None:
    assert critical_damping(sim1(1.42, B=0.0)) == pytest.approx(1.52, abs=0.03)
    assert critical_damping(sim1(1.42, B=1.0)) == pytest.approx(1.06, abs=0.03)


def test_damping_just_above_and_below_the_critical_value() -> None:
    d = critical_damping(sim1(1.42))
    assert predict(sim1(1.42, d=d + 0.05)).verdict == "stable"
    assert predict(sim1(1.42, d=d - 0.05)).verdict == "unstable"


def test_no_delay_roots_are_the_polynomial_roots() -> None:
    m = sim1(0.0, B=1.0)
    p0, p1 = m.polynomials()
    expected = max(np.roots(np.polyadd(p0, p1)).real)
    assert predict(m).growth_per_s == pytest.approx(expected, abs=1e-9)


def test_free_pair_has_a_drift_mode_set_apart() -> None:
    m = AxisModel(1.0, 1.0, 30.0, 10.0, 10.0, 10.0, 0.0, 0.0, 1.42)
    p = predict(m)
    assert p.drift_mode
    assert p.verdict == "stable"
    assert abs(m.chi(0.0)) == 0.0


def test_pd_without_environment_and_damping_is_stable_without_delay() -> None:
    # a stable pair: relative damping only, the environment spring and damper hold the slave
    assert predict(AxisModel(1.0, 1.0, 30.0, 10.0, 0.0, 0.0, 10.0, 1.0, 0.0)).verdict == "stable"


@settings(max_examples=25, deadline=None)
@given(
    m=st.floats(0.3, 3.0),
    K=st.floats(1.0, 60.0),
    K_v=st.floats(0.0, 20.0),
    d=st.floats(0.0, 20.0),
    K_e=st.floats(0.0, 50.0),
    T=st.floats(0.05, 2.5),
)
def test_every_reported_root_is_a_root(
    m: float, K: float, K_v: float, d: float, K_e: float, T: float
) -> None:
    model = AxisModel(m, m, K, K_v, d, d, K_e, 0.5, T)
    roots, _ = rightmost_roots(model)
    assert roots
    for r in roots:
        assert abs(model.chi(r)) <= 1e-7 * max(1.0, abs(r)) ** 4
    reals = [r.real for r in roots]
    assert reals == sorted(reals, reverse=True)


@settings(max_examples=15, deadline=None)
@given(K=st.floats(5.0, 60.0), K_e=st.floats(0.0, 50.0), T=st.floats(0.2, 2.0))
def test_no_root_right_of_the_rightmost_by_the_argument_principle(
    K: float, K_e: float, T: float
) -> None:
    """Winding number of χ around a box right of the reported rightmost root: 0 roots inside
    (1 when the box holds the drift root s = 0 of a pair without environment spring)."""
    model = AxisModel(1.0, 1.0, K, 10.0, 1.0, 1.0, K_e, 0.0, T)
    p = predict(model)
    left, right, top = p.growth_per_s + 0.02, 20.0, 60.0
    path = np.concatenate(
        [
            np.linspace(complex(left, -top), complex(right, -top), 4000),
            np.linspace(complex(right, -top), complex(right, top), 4000),
            np.linspace(complex(right, top), complex(left, top), 4000),
            np.linspace(complex(left, top), complex(left, -top), 40000),
        ]
    )
    p0, p1 = model.polynomials()
    values = np.polyval(p0, path) + np.polyval(p1, path) * np.exp(-path * T)
    winding = np.sum(np.diff(np.unwrap(np.angle(values)))) / (2 * math.pi)
    inside = 1 if p.drift_mode and left < 0.0 else 0
    assert abs(winding - inside) < 0.5


@pytest.mark.parametrize("T", [0.0, 0.1, 0.4, 0.9, 1.42, 2.0])
@pytest.mark.parametrize(
    ("K", "K_v", "d", "K_e", "B_e"),
    [(30.0, 10.0, 0.0, 10.0, 0.0), (30.0, 0.0, 7.875, 10.0, 1.0), (5.0, 0.0, 1.3125, 0.0, 0.0)],
)
def test_reduced_generator_finds_the_roots_of_the_full_one(
    monkeypatch: pytest.MonkeyPatch,
    T: float,
    K: float,
    K_v: float,
    d: float,
    K_e: float,
    B_e: float,
) -> None:
    """Same roots (to 1e-12) and drift flag from the reduced matrix and from the full one, for
    the rightmost roots a summary reports and the growth rate the critical damping scans."""
    model = AxisModel(1.0, 1.0, K, K_v, d, d, K_e, B_e, T)
    fast = [rightmost_roots(model, count) for count in (6, 2)]
    if T > 0.0:  # the reduced matrix alone found them (the full one is its fallback)
        assert [len(roots) for roots, _ in fast] == [6, 2]
        monkeypatch.setattr(
            stability_theory, "_spectral_roots", stability_theory._full_generator_roots
        )
    full = [rightmost_roots(model, count) for count in (6, 2)]
    for (roots_fast, drift_fast), (roots_full, drift_full) in zip(fast, full, strict=True):
        assert drift_fast == drift_full
        assert len(roots_fast) == len(roots_full)
        for a, b in zip(roots_fast, roots_full, strict=True):
            assert abs(a - b) <= 1e-12 * max(1.0, abs(b))


def test_bad_model_values_name_the_field() -> None:
    with pytest.raises(ValueError, match="m_m"):
        AxisModel(0.0, 1.0, 30.0, 10.0, 0.0, 0.0, 10.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="T"):
        AxisModel(1.0, 1.0, 30.0, 10.0, 0.0, 0.0, 10.0, 0.0, -1.0)


def test_blas_runs_on_one_thread_inside_nested_limits_and_as_before_after() -> None:
    from threadpoolctl import threadpool_info

    def blas_threads() -> list[int]:
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    before = blas_threads()
    with stability_theory._one_blas_thread():
        with stability_theory._one_blas_thread():
            inner = blas_threads()
        middle = blas_threads()
    assert set(inner) <= {1} and set(middle) <= {1}
    assert blas_threads() == before


@pytest.mark.parametrize(("T", "full"), [(0.02, True), (0.5, False)])
def test_the_full_generator_is_searched_only_when_the_reduced_one_falls_short(
    monkeypatch: pytest.MonkeyPatch, T: float, full: bool
) -> None:
    calls: list[float] = []
    full_roots = stability_theory._full_generator_roots

    def recorded(p0: np.ndarray, p1: np.ndarray, T: float, N: int) -> np.ndarray:
        calls.append(T)
        return full_roots(p0, p1, T, N)

    monkeypatch.setattr(stability_theory, "_full_generator_roots", recorded)
    model = AxisModel(1.0, 1.0, 5.0, 0.0, 0.0, 0.0, 10.0, 1.0, T)
    roots, _ = rightmost_roots(model)
    assert bool(calls) == full
    assert all(abs(model.chi(r)) <= 1e-7 * max(1.0, abs(r)) ** 4 for r in roots)
