"""Port energy bookkeeping and the channel monitor, on hand-made energy flows."""

from __future__ import annotations

import numpy as np
import pytest

from zenoh_teleop.common.bilateral.coupling import ChannelEnergyMonitor, PortEnergy


def test_port_energy_splits_input_and_output_and_lags_one_period() -> None:
    port = PortEnergy()
    port.step(np.array([1.0, 1.0, 0.0]), 0.1)  # nothing applied yet
    port.apply(np.array([-2.0, 3.0, 5.0]))  # resists x (input), drives y (output)
    assert sum(port.e_in) == 0.0  # the work is accounted once the period is over
    port.step(np.array([1.0, 2.0, 0.0]), 0.1)
    assert port.e_in == pytest.approx([0.2, 0.0, 0.0])
    assert port.e_out == pytest.approx([0.0, 0.6, 0.0])
    assert port.net == pytest.approx([0.2, -0.6, 0.0])
    assert port.fields() == {
        "e_in": pytest.approx((0.2, 0, 0)),
        "e_out": pytest.approx((0, 0.6, 0)),
    }
    assert port.elapsed_s == pytest.approx(0.2)


def _fields(e_in: float, e_out: float) -> dict[str, tuple[float, ...]]:
    return {"e_in": (e_in, 0.0, 0.0), "e_out": (e_out, 0.0, 0.0)}


def _own(e_in: float, e_out: float) -> PortEnergy:
    port = PortEnergy()
    port.e_in, port.e_out = (e_in, 0.0, 0.0), (e_out, 0.0, 0.0)
    return port


def test_monitor_compares_both_ports_at_the_peers_send_time() -> None:
    """1 J/s flows from the peer's port into ours with a 1 s delay: a lossless channel.

    At the report's time (2 s) the peer had put in 2 J and we had delivered 1 J: 1 J in transit.
    """
    mon = ChannelEnergyMonitor(tolerance_j=1e-6, relative_tolerance=0.0)
    for k in range(0, 31):
        t = 0.1 * k
        mon.record_own(t, _own(0.0, max(t - 1.0, 0.0)))  # delivers what the peer put in 1 s ago
    assert mon.record_peer(2.0, _fields(2.0, 0.0))
    assert mon.balance_j == pytest.approx(1.0)  # at t = 2 we had delivered 1 J of its 2 J
    assert not mon.flagged
    assert not mon.record_peer(1.5, _fields(1.5, 0.0))  # older report: ignored
    assert not mon.record_peer(2.5, {"e_in": (1.0,)})  # malformed: ignored


def test_monitor_interpolates_own_history_between_periods() -> None:
    mon = ChannelEnergyMonitor()
    mon.record_own(0.0, _own(0.0, 0.0))
    mon.record_own(1.0, _own(0.0, 1.0))
    assert mon.record_peer(0.25, _fields(1.0, 0.0))
    assert mon.balance_j == pytest.approx(0.75)


def test_monitor_flags_a_channel_that_delivers_more_than_it_received() -> None:
    mon = ChannelEnergyMonitor(tolerance_j=0.5, relative_tolerance=0.02)
    for k in range(11):
        mon.record_own(float(k), _own(0.0, 1.1 * k))  # delivers 10 % more than the peer gives
    assert mon.record_peer(1.0, _fields(1.0, 0.0))
    assert not mon.flagged  # -0.1 J: within 0.5 J + 2 % of 1 J
    assert mon.record_peer(10.0, _fields(10.0, 0.0))  # -1 J: beyond 0.5 J + 2 % of 10 J
    assert mon.flagged
    assert mon.worst_balance_j == pytest.approx(-1.0)


def test_monitor_rejects_bad_tolerances() -> None:
    with pytest.raises(ValueError, match=r"tolerance_j = -1\.0: must be a finite number >= 0"):
        ChannelEnergyMonitor(tolerance_j=-1.0)
