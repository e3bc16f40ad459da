"""Tests of zenoh_teleop.common.record.summary on synthetic telemetry logs with known columns.

Logs are :class:`common.record.telemetry.TelemetryLog` objects built in memory: ``t`` (s), ``p_co``
(m), ``zeta_co`` (rad), ``v`` (m/s), ``omega`` (rad/s), ``f_ext`` (N), ``tau_ext`` (N m). The
scenario is paper-contact's (K_p = 30, K_ζ = 5, K_sp = K_sr = 10, B = diag(0, 0, 1),
f_op = [-5, 5, 10] N, τ_op = [0, 0, 1] N m, rest pose = the slave's initial pose).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from zenoh_teleop.common.config import Scenario, build_scenario, load_scenario
from zenoh_teleop.common.record.json_file import to_json_ready
from zenoh_teleop.common.record.summary import (
    SUMMARY_VERSION,
    build_summary,
    delay_stats_ms,
    expected_steady_state,
    rest_pose,
    steady_state,
    tracking,
)
from zenoh_teleop.common.record.telemetry import TelemetryLog

Array = NDArray[np.float64]
Signal = Callable[[Array], Array]

F_OP = np.array([-5.0, 5.0, 10.0])
TAU_OP = np.array([0.0, 0.0, 1.0])
REST_P = np.array([0.0, 0.0, 3.0])
REST_Z = np.array([0.0, 0.0, math.pi / 3])


def contact() -> Scenario:
    return load_scenario("paper-contact")


def const(value: Array) -> Signal:
    return lambda t: np.tile(np.asarray(value, dtype=float), (t.size, 1))


def make_log(t: Array, **signals: Signal) -> TelemetryLog:
    columns: dict[str, np.ndarray] = {"t": t}
    for key in ("p_co", "zeta_co", "v", "omega", "f_ext", "tau_ext"):
        columns[key] = signals.pop(key, const(np.zeros(3)))(t)
    for key, fn in signals.items():
        columns[key] = fn(t)
    return TelemetryLog(header={}, columns=columns, events=[], truncated=False)


def steady_then(value: Array, slope: Array, before: float = 1e3) -> Signal:
    """Garbage before t = 9 s, then value + slope (t - 9.5): its mean over [9, 10] is value."""

    def fn(t: Array) -> Array:
        out = np.asarray(value) + np.outer(t - 9.5, slope)
        out[t < 9.0 - 1e-9] = before
        return out

    return fn


def time_grid(t0: float, t1: float, hz: float) -> Array:
    return t0 + np.arange(round((t1 - t0) * hz) + 1) / hz


def paper_equilibrium_logs() -> tuple[TelemetryLog, TelemetryLog]:
    """Master and slave sitting at the equilibria of eqs. 32-33 and 63-64 (rest pose shifted)."""
    p_cos = REST_P - F_OP / 10.0
    z_cos = REST_Z - TAU_OP / 10.0
    p_com = p_cos - F_OP / 30.0
    z_com = z_cos - TAU_OP / 5.0
    t = time_grid(0.0, 10.0, 100.0)
    master = make_log(
        t, p_co=const(p_com), zeta_co=const(z_com), f_ext=const(F_OP), tau_ext=const(TAU_OP)
    )
    slave = make_log(
        t, p_co=const(p_cos), zeta_co=const(z_cos), f_ext=const(-F_OP), tau_ext=const(-TAU_OP)
    )
    return master, slave


def test_rest_pose_defaults_to_the_slave_initial_pose_unless_set() -> None:
    p, z = rest_pose(contact())
    np.testing.assert_allclose(p, REST_P)
    np.testing.assert_allclose(z, REST_Z)
    sc = build_scenario({"environment": {"rest_p_co": [0.0, 0.1, 2.0], "rest_zeta_co": 0.0}})
    p, z = rest_pose(sc)
    np.testing.assert_allclose(p, [0.0, 0.1, 2.0])
    np.testing.assert_allclose(z, [0.0, 0.0, 0.0])


def test_steady_state_averages_the_last_window_only() -> None:
    sc = contact()
    assert sc.run.steady_window_s == 1.0
    tm = time_grid(0.0, 10.0, 100.0)
    ts = time_grid(0.0, 10.0, 200.0)  # different rate: each side gets its own window
    ramp = np.array([0.3, -0.2, 0.1])
    defl = np.array([0.5, -0.5, 1.0])
    master = make_log(
        tm,
        p_co=steady_then(np.array([0.6, -0.7, 1.6]), ramp),
        zeta_co=steady_then(np.array([0.0, 0.0, 0.7]), ramp),
        f_ext=steady_then(F_OP, ramp),
        tau_ext=steady_then(TAU_OP, ramp),
    )
    slave = make_log(
        ts,
        p_co=steady_then(REST_P - defl, ramp),
        zeta_co=steady_then(REST_Z - np.array([0.0, 0.0, 0.1]), ramp),
        v=steady_then(np.array([0.4, 0.4, 0.2]), ramp),
        omega=steady_then(np.array([0.0, 0.3, -0.5]), ramp),
        f_ext=steady_then(np.array([4.0, -6.0, -9.0]), ramp),
        tau_ext=steady_then(np.array([0.0, 0.0, -0.9]), ramp),
    )
    st = steady_state(sc, master, slave)
    np.testing.assert_allclose(st["f_op"], F_OP, atol=1e-9)
    np.testing.assert_allclose(st["tau_op"], TAU_OP, atol=1e-9)
    # f_en = -(K_sp (p_cos - rest) - B_sp v) = K_sp·defl + B_sp v, with B_sp = diag(0, 0, 1)
    np.testing.assert_allclose(st["f_en"], [5.0, -5.0, 10.2], atol=1e-9)
    np.testing.assert_allclose(st["tau_en"], [0.0, 0.0, 1.0 - 0.5], atol=1e-9)
    np.testing.assert_allclose(st["f_en_applied"], [-4.0, 6.0, 9.0], atol=1e-9)
    np.testing.assert_allclose(st["tau_en_applied"], [0.0, 0.0, 0.9], atol=1e-9)
    np.testing.assert_allclose(st["deflection_p"], defl, atol=1e-9)
    np.testing.assert_allclose(st["deflection_zeta"], [0.0, 0.0, 0.1], atol=1e-9)
    np.testing.assert_allclose(st["p_com"], [0.6, -0.7, 1.6], atol=1e-9)
    np.testing.assert_allclose(st["p_cos"], REST_P - defl, atol=1e-9)
    np.testing.assert_allclose(st["dp_ms"], np.array([0.6, -0.7, 1.6]) - (REST_P - defl), atol=1e-9)
    np.testing.assert_allclose(st["dzeta_ms"], [0.0, 0.0, 0.7 - (math.pi / 3 - 0.1)], atol=1e-9)
    np.testing.assert_allclose(st["zeta_com"], [0.0, 0.0, 0.7], atol=1e-9)
    for value in st.values():
        assert isinstance(value, list) and len(value) == 3


def test_steady_state_window_follows_the_scenario() -> None:
    sc = build_scenario({"run": {"steady_window_s": 5.0}})
    t = time_grid(0.0, 10.0, 100.0)
    # p_co_x = t: the mean over [5, 10] is 7.5 (over the default last second it would be 9.5)
    master = make_log(t, p_co=lambda t: np.column_stack([t, 0 * t, 0 * t]))
    slave = make_log(t)
    st = steady_state(sc, master, slave)
    assert st["p_com"][0] == pytest.approx(7.5)


def test_expected_steady_state_has_the_papers_formulas() -> None:
    ex = expected_steady_state(contact())
    np.testing.assert_allclose(ex["f_en"], F_OP)
    np.testing.assert_allclose(ex["tau_en"], TAU_OP)
    np.testing.assert_allclose(ex["dp_ms"], -F_OP / 30.0)
    np.testing.assert_allclose(ex["dzeta_ms"], -TAU_OP / 5.0)
    np.testing.assert_allclose(ex["deflection_p"], F_OP / 10.0)
    np.testing.assert_allclose(ex["deflection_zeta"], TAU_OP / 10.0)
    # with the rest pose at the origin these are the published equilibria
    p_cos = -np.array(ex["deflection_p"])
    np.testing.assert_allclose(p_cos, [0.5, -0.5, -1.0])
    np.testing.assert_allclose(p_cos + np.array(ex["dp_ms"]), [2 / 3, -2 / 3, -4 / 3])
    z_cos = -np.array(ex["deflection_zeta"])
    np.testing.assert_allclose(np.abs(z_cos + np.array(ex["dzeta_ms"])), [0.0, 0.0, 0.3])


def test_a_log_at_the_papers_equilibrium_meets_the_expected_values() -> None:
    sc = contact()
    master, slave = paper_equilibrium_logs()
    st = steady_state(sc, master, slave)
    ex = expected_steady_state(sc)
    assert set(ex) == {"f_en", "tau_en", "dp_ms", "dzeta_ms", "deflection_p", "deflection_zeta"}
    for key, value in ex.items():
        np.testing.assert_allclose(st[key], value, atol=1e-12, err_msg=key)
    np.testing.assert_allclose(st["f_en_applied"], st["f_op"], atol=1e-12)


def test_expected_steady_state_where_formulas_do_not_apply() -> None:
    assert expected_steady_state(load_scenario("paper-contact", ["operator.profile=step"])) == {}
    coord = expected_steady_state(load_scenario("paper-coordination"))
    # coordination law, no operator torque: attitudes coincide; no spring: no deflection
    assert coord["dzeta_ms"] == [0.0, 0.0, 0.0]
    assert "deflection_p" not in coord and "deflection_zeta" not in coord
    assert coord["dp_ms"] == [0.0, 0.0, 0.0]
    twisted = expected_steady_state(
        load_scenario(
            "paper-coordination", ["operator.tau_op=[0, 0, 1]", "control.K_p=[30, 30, 0]"]
        )
    )
    assert "dzeta_ms" not in twisted  # the coordination law has no K_ζ formula
    assert "dp_ms" not in twisted  # K_p = 0 on one axis: no finite gap


def test_tracking_compares_at_master_times_over_the_overlap() -> None:
    tm = time_grid(0.0, 10.0, 100.0)
    ts = time_grid(2.0, 12.0, 37.0)  # another rate and start: interpolated, overlap [2, 10]

    def master_p(t: Array) -> Array:
        out = np.column_stack([0.1 * t, -0.05 * t, 2.0 + 0.02 * t])
        out[t < 2.0] = 100.0  # outside the overlap: must be ignored
        return out

    def slave_p(t: Array) -> Array:  # linear, so interpolation is exact
        return np.column_stack([0.1 * t + 0.03, -0.05 * t, 2.0 + 0.02 * t + 0.01 * (t - 2.0)])

    def zeta(offset: float) -> Signal:
        return lambda t: np.column_stack([0 * t, 0 * t, 0.5 + 0.01 * t + offset])

    master = make_log(tm, p_co=master_p, zeta_co=zeta(0.0))
    slave = make_log(ts, p_co=slave_p, zeta_co=zeta(0.1))
    out = tracking(master, slave)
    t = tm[tm >= 2.0]
    dz = 0.01 * (t - 2.0)
    err = np.sqrt(0.03**2 + dz**2)
    assert out["rmse_m"] == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-9)
    assert out["max_err_m"] == pytest.approx(math.hypot(0.03, 0.08), rel=1e-9)
    assert out["rmse_z_m"] == pytest.approx(float(np.sqrt(np.mean(dz**2))), rel=1e-9)
    assert out["rmse_rad"] == pytest.approx(0.1, rel=1e-9)


def test_tracking_can_align_on_wall_time() -> None:
    # real-time runs: each node starts its own sim clock; the slave started 0.5 s later
    t = time_grid(0.0, 10.0, 100.0)

    def p_of_wall(wall: Array) -> Array:
        return np.column_stack([0 * wall, 0 * wall, 2.0 + 0.1 * (wall - 1000.0)])

    master = make_log(t, wall=lambda t: 1000.0 + t, p_co=lambda t: p_of_wall(1000.0 + t))
    slave = make_log(t, wall=lambda t: 1000.5 + t, p_co=lambda t: p_of_wall(1000.5 + t))
    assert tracking(master, slave, time_key="wall")["rmse_m"] == pytest.approx(0.0, abs=1e-12)
    assert tracking(master, slave)["rmse_m"] == pytest.approx(0.05, rel=1e-9)


def test_tracking_of_identical_logs_is_zero_and_of_short_logs_is_nan() -> None:
    master, _ = paper_equilibrium_logs()
    out = tracking(master, master)
    assert out == {"rmse_m": 0.0, "max_err_m": 0.0, "rmse_rad": 0.0, "rmse_z_m": 0.0}
    short = make_log(np.array([0.0]))
    for value in tracking(short, master).values():
        assert math.isnan(value)


def test_delay_stats_ignore_non_finite_values() -> None:
    delays = np.array([math.nan, 0.5, 0.6, 0.7, math.inf, 0.8])
    log = make_log(np.arange(6.0), peer_delay_s=lambda t: delays)
    stats = delay_stats_ms(log)
    assert stats["median"] == pytest.approx(650.0)
    assert stats["p99"] == pytest.approx(float(np.percentile([500, 600, 700, 800], 99)))
    empty = delay_stats_ms(make_log(np.arange(3.0), peer_delay_s=lambda t: np.full(3, math.nan)))
    assert math.isnan(empty["median"]) and math.isnan(empty["p99"])


def test_to_json_ready_replaces_nan_and_inf_by_none() -> None:
    value: dict[str, Any] = {
        "a": math.nan,
        "b": [1.0, math.inf, -math.inf, (2.0, math.nan)],
        "c": {"d": np.float64("nan"), "e": np.float32(1.5), "f": np.int64(3), "g": np.bool_(True)},
        "h": "nan",
        "i": None,
        "j": 7,
    }
    out = to_json_ready(value)
    assert out == {
        "a": None,
        "b": [1.0, None, None, [2.0, None]],
        "c": {"d": None, "e": 1.5, "f": 3, "g": True},
        "h": "nan",
        "i": None,
        "j": 7,
    }
    assert type(out["c"]["f"]) is int and type(out["c"]["g"]) is bool
    json.dumps(out, allow_nan=False)


def test_build_summary_has_the_v1_keys_and_is_json_ready() -> None:
    sc = contact()
    master, slave = paper_equilibrium_logs()
    link = {"m2s": {"sent": 10, "delivered": 9, "dropped": 1, "delay_ms": {"median": math.nan}}}
    loop = {"master": {"rate_hz": 500.0, "overrun_frac": 0.0}}
    summary = build_summary(
        sc, "simtime", {"master": master, "slave": slave}, True, "", link, loop, {"master": 0}
    )
    v1 = {
        "summary_version", "scenario", "controller", "runtime", "duration_s", "seed", "delays_s",
        "stable", "instability", "final", "steady", "expected", "tracking", "link", "loop",
        "rejected_messages",
    }  # fmt: skip
    assert v1 <= set(summary)
    assert summary["summary_version"] == SUMMARY_VERSION
    assert summary["controller"] == "paper/bilateral"
    assert summary["duration_s"] == 10.0
    assert set(summary["final"]) == {"master", "slave"}
    np.testing.assert_allclose(summary["final"]["slave"]["p_co"], REST_P - F_OP / 10.0)
    text = json.dumps(to_json_ready(summary), allow_nan=False)
    assert json.loads(text)["link"]["m2s"]["delay_ms"]["median"] is None


@pytest.mark.filterwarnings("ignore:Mean of empty slice:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_tracking_of_logs_that_do_not_overlap_is_nan() -> None:
    master = make_log(time_grid(0.0, 1.0, 100.0))
    slave = make_log(time_grid(2.0, 3.0, 100.0))
    out = tracking(master, slave)
    assert set(out) == {"rmse_m", "max_err_m", "rmse_rad", "rmse_z_m"}
    for value in out.values():
        assert math.isnan(value)


def test_write_json_is_strict_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    from zenoh_teleop.common.record.json_file import write_json

    path = write_json(tmp_path / "r.json", {"a": math.nan, "b": np.float64(2.5), "c": np.ones(2)})
    assert path.read_text() == '{\n  "a": null,\n  "b": 2.5,\n  "c": [\n    1.0,\n    1.0\n  ]\n}\n'
    with pytest.raises(TypeError):
        write_json(tmp_path / "bad.json", {"x": object()})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]
