"""Tests of common.record.telemetry: round trip, crash tolerance, flush timing, kill -9, MCAP
export."""

from __future__ import annotations

import gc
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenoh_teleop.common.record.telemetry import (
    _MISSING,
    TelemetryClosedError,
    TelemetryConfigError,
    TelemetryError,
    TelemetryFormatError,
    TelemetryWriter,
    _column,
    _column_general,
    _columns,
    export_mcap,
    read_telemetry,
)


class FakeClock:
    """Monotonic clock that moves only when told to (s)."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def make_row(i: int, wall0: float = 1.7e9) -> dict[str, object]:
    """A row shaped like the nodes' rows, with values that depend on i."""
    return {
        "t": 0.01 * i,
        "wall": wall0 + 0.01 * i,
        "p_co": np.array([0.1 * i, -0.2, 0.5 + 0.001 * i]),
        "zeta_co": [0.0, 0.0, 0.01 * i],
        "f_ext": (1.0, 2.0 * i, -3.0),
        "peer_delay_s": math.nan if i % 3 == 0 else 0.54 + 0.001 * i,
        "n_features": np.int64(4 + i % 2),
        "mode": "engaged" if i % 2 else "hold",
    }


def write_log(path: Path, n_rows: int) -> None:
    with TelemetryWriter(path, {"role": "master", "seed": 7}) as w:
        for i in range(n_rows):
            w.write(make_row(i))
            if i == n_rows // 2:
                w.event("mode_change", t=0.01 * i, wall=1.7e9 + 0.01 * i, to="engaged")


def test_round_trip_shapes_values_and_strings(tmp_path: Path) -> None:
    path = tmp_path / "deep" / "dir" / "master.msgpack"  # parents are created
    write_log(path, 10)
    log = read_telemetry(path)
    assert log.header == {"schema": 1, "role": "master", "seed": 7}
    assert not log.truncated
    assert log.n_rows == 10
    c = log.columns
    assert c["t"].shape == (10,) and c["t"].dtype == np.float64
    np.testing.assert_allclose(c["t"], 0.01 * np.arange(10))
    assert c["p_co"].shape == (10, 3)
    np.testing.assert_allclose(c["p_co"][:, 0], 0.1 * np.arange(10))
    np.testing.assert_allclose(c["zeta_co"][:, 2], 0.01 * np.arange(10))
    np.testing.assert_allclose(c["f_ext"][:, 1], 2.0 * np.arange(10))
    assert np.isnan(c["peer_delay_s"][::3]).all()
    assert c["peer_delay_s"][1] == pytest.approx(0.541)
    assert c["n_features"].dtype == np.int64
    assert c["n_features"].tolist() == [4, 5] * 5
    assert c["mode"].dtype == object
    assert c["mode"].tolist() == ["hold", "engaged"] * 5
    assert log.events == [{"name": "mode_change", "t": 0.05, "wall": 1.7e9 + 0.05, "to": "engaged"}]


def test_fields_missing_from_some_rows_are_nan_or_none(tmp_path: Path) -> None:
    path = tmp_path / "log.msgpack"
    with TelemetryWriter(path, {}) as w:
        w.write({"t": 0.0, "n_features": 3, "mode": "hold"})
        w.write({"t": 0.01, "p_co": [1.0, 2.0, 3.0]})
    c = read_telemetry(path).columns
    assert np.isnan(c["p_co"][0]).all() and c["p_co"][1].tolist() == [1.0, 2.0, 3.0]
    assert c["n_features"].dtype == np.float64 and np.isnan(c["n_features"][1])
    assert c["mode"].tolist() == ["hold", None]


def same_column(a: np.ndarray, b: np.ndarray) -> bool:
    """Same dtype, shape and values (NaN equal to NaN; object cells the very same objects)."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype == object:
        return all(x is y for x, y in zip(a, b, strict=True))
    return bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))


FLOATS = st.floats(allow_nan=True)
INTS = st.integers(min_value=-(2**70), max_value=2**70)  # int64 overflows to float
ANY_VALUE = st.one_of(
    FLOATS,
    INTS,
    st.booleans(),
    st.text(max_size=3),
    st.none(),
    st.just(_MISSING),
    st.lists(FLOATS, max_size=3),
    st.lists(st.text(max_size=2), min_size=1, max_size=2),
)


@st.composite
def column_values(draw: st.DrawFn) -> list[object]:
    """One column's values: all of one kind (the fast path) or of any kinds mixed."""
    width = draw(st.integers(0, 3))
    kind = draw(
        st.sampled_from(
            [
                FLOATS,
                INTS,
                st.booleans(),
                st.text(max_size=3),
                st.lists(FLOATS, min_size=width, max_size=width),
                st.lists(FLOATS, max_size=3),  # ragged
                st.lists(st.text(alphabet="1.5x", max_size=2), min_size=width, max_size=width),
                st.lists(st.lists(FLOATS, min_size=2, max_size=2), min_size=2, max_size=2),
                st.one_of(FLOATS, INTS, st.booleans()),
                ANY_VALUE,  # missing fields and None included: the general path
            ]
        )
    )
    return draw(st.lists(kind, min_size=1, max_size=6))


@settings(max_examples=500, deadline=None)
@given(values=column_values())
def test_fast_and_general_column_paths_agree(values: list[object]) -> None:
    assert same_column(_column(values), _column_general(values)), values


def test_rows_with_the_same_fields_give_the_columns_of_the_general_path() -> None:
    rows = [
        {**make_row(i), "p_co": [0.1 * i, -0.2, 0.5], "n_features": 4 + i % 2} for i in range(7)
    ]
    rows = [{k: v for k, v in row.items() if not isinstance(v, tuple | np.ndarray)} for row in rows]
    general = {key: _column_general([row.get(key, _MISSING) for row in rows]) for key in rows[0]}
    fast = _columns(rows)
    assert list(fast) == list(general)
    assert all(same_column(fast[key], general[key]) for key in general)
    # as many fields in every row but not the same ones: the general path, keys in order
    swapped = [*rows[:3], {("other" if k == "mode" else k): v for k, v in rows[3].items()}]
    columns = _columns(swapped)
    assert list(columns) == [*rows[0], "other"]
    assert columns["mode"].tolist() == ["hold", "engaged", "hold", None]
    assert columns["other"].tolist() == [None, None, None, "engaged"]
    assert _columns([{}, {}]) == {} and _columns([]) == {}


def test_reading_leaves_the_garbage_collector_as_it_was(tmp_path: Path) -> None:
    path, png = tmp_path / "log.msgpack", tmp_path / "x.png"
    write_log(path, 3)
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 100)
    assert gc.isenabled()
    assert read_telemetry(path).n_rows == 3 and gc.isenabled()
    with pytest.raises(TelemetryFormatError):
        read_telemetry(png)
    assert gc.isenabled()
    gc.disable()
    try:
        assert read_telemetry(path).n_rows == 3 and not gc.isenabled()
    finally:
        gc.enable()


def record_ends(path: Path) -> list[tuple[int, dict[str, object]]]:
    """Byte offset just past each record, with the record."""
    out = []
    with open(path, "rb") as f:
        unpacker = msgpack.Unpacker(f, raw=False)
        for obj in unpacker:
            out.append((unpacker.tell(), obj))
    return out


def test_cut_at_any_byte_keeps_every_complete_record(tmp_path: Path) -> None:
    full = tmp_path / "full.msgpack"
    write_log(full, 6)  # every offset of ~1.3 kB: header, rows and an event all get cut
    ends = record_ends(full)
    complete = read_telemetry(full)
    data = full.read_bytes()
    assert ends[-1][0] == len(data)
    cut_path = tmp_path / "cut.msgpack"
    for cut in range(len(data)):
        shutil.copyfile(full, cut_path)
        os.truncate(cut_path, cut)
        log = read_telemetry(cut_path)
        done = [rec for end, rec in ends if end <= cut]
        n_rows = sum(rec["kind"] == "row" for rec in done)
        n_events = sum(rec["kind"] == "event" for rec in done)
        assert log.n_rows == n_rows, cut
        assert len(log.events) == n_events, cut
        assert log.truncated == (cut not in {end for end, _ in ends}), cut
        if n_rows:
            np.testing.assert_array_equal(log.columns["p_co"], complete.columns["p_co"][:n_rows])
            assert log.columns["mode"].tolist() == complete.columns["mode"][:n_rows].tolist()
        if done:
            assert log.header == complete.header
        else:
            assert log.header == {} and log.truncated


def test_garbage_tail_is_truncated_not_an_error(tmp_path: Path) -> None:
    path = tmp_path / "log.msgpack"
    write_log(path, 5)
    with open(path, "ab") as f:
        f.write(b"\x00" * 64)  # what a filesystem may leave after a power cut
    log = read_telemetry(path)
    assert log.n_rows == 5 and log.truncated


def test_not_a_log_or_wrong_schema_raises(tmp_path: Path) -> None:
    png = tmp_path / "x.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 100)
    with pytest.raises(TelemetryFormatError):
        read_telemetry(png)
    rowfirst = tmp_path / "rowfirst.msgpack"
    rowfirst.write_bytes(msgpack.packb({"kind": "row", "t": 0.0}))
    with pytest.raises(TelemetryFormatError, match="not a header"):
        read_telemetry(rowfirst)
    future = tmp_path / "future.msgpack"
    future.write_bytes(msgpack.packb({"kind": "header", "schema": 99}))
    with pytest.raises(TelemetryFormatError, match="schema 99"):
        read_telemetry(future)


def test_flush_by_interval_with_fake_clock(tmp_path: Path) -> None:
    clock = FakeClock()
    path = tmp_path / "log.msgpack"
    w = TelemetryWriter(path, {"role": "slave"}, flush_interval_s=1.0, clock=clock)
    # The header reaches the OS at once, so a reader sees an empty, complete log.
    log = read_telemetry(path)
    assert log.header["role"] == "slave" and log.n_rows == 0 and not log.truncated
    for i in range(99):  # 0.00 .. 0.98 s: still inside the first interval
        clock.now = 0.01 * i
        w.write({"i": i})
    assert read_telemetry(path).n_rows == 0
    clock.now = 1.0
    w.write({"i": 99})  # interval elapsed: this row and all before it are handed over
    assert read_telemetry(path).columns["i"].tolist() == list(range(100))
    clock.now = 1.5
    w.write({"i": 100})
    assert read_telemetry(path).n_rows == 100
    w.event("fault", reason="test")  # events flush at once, taking buffered rows along
    log = read_telemetry(path)
    assert log.n_rows == 101 and log.events == [{"name": "fault", "reason": "test"}]
    clock.now = 1.6
    w.write({"i": 101})
    assert read_telemetry(path).n_rows == 101
    w.close()
    w.close()  # idempotent
    assert read_telemetry(path).n_rows == 102 and w.closed
    with pytest.raises(TelemetryClosedError):
        w.write({"i": 102})


def test_stalled_clock_still_bounds_the_buffer(tmp_path: Path) -> None:
    path = tmp_path / "log.msgpack"
    w = TelemetryWriter(path, {}, clock=FakeClock())
    for i in range(5000):  # ~1.5 MB of rows, clock never advances
        w.write({"i": i, "pad": "x" * 300})
    assert read_telemetry(path).n_rows > 0
    w.close()


def test_reserved_keys_and_bad_interval_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(TelemetryConfigError, match="flush_interval_s"):
        TelemetryWriter(tmp_path / "a", {}, flush_interval_s=-1.0)
    with pytest.raises(TelemetryConfigError, match="'kind'"):
        TelemetryWriter(tmp_path / "b", {"kind": "x"})
    with TelemetryWriter(tmp_path / "c", {}) as w:
        with pytest.raises(TelemetryError, match="'kind'"):
            w.write({"kind": "row"})
        with pytest.raises(TypeError):
            w.write({"x": object()})  # type: ignore[dict-item]


def test_import_pulls_in_neither_matplotlib_nor_mcap() -> None:
    code = (
        "import sys, zenoh_teleop.common.record.telemetry;"
        "print(sorted({'matplotlib', 'mcap'} & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


CHILD = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from zenoh_teleop.common.record.telemetry import TelemetryWriter

    w = TelemetryWriter(Path(sys.argv[1]), {"role": "child"}, flush_interval_s=1.0)
    i = 0
    next_t = time.monotonic()
    while True:  # a 100 Hz node that never closes its log
        wall = time.time()
        w.write({"i": i, "wall": wall, "p_co": [0.0, 0.0, 0.5]})
        print(i, repr(wall), flush=True)
        i += 1
        next_t += 0.01
        time.sleep(max(0.0, next_t - time.monotonic()))
    """
)


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_kill_9_leaves_a_readable_log_up_to_the_last_second(tmp_path: Path) -> None:
    path = tmp_path / "child.msgpack"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        seen_i, seen_wall = -1, 0.0
        while seen_i < 250:  # 2.5 s of rows, so at least two flushes have happened
            line = proc.stdout.readline()
            assert line, "child exited early"
            i_text, wall_text = line.split()
            seen_i, seen_wall = int(i_text), float(wall_text)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    log = read_telemetry(path)
    assert log.header["role"] == "child"
    i = log.columns["i"]
    assert i.tolist() == list(range(len(i)))  # contiguous, nothing garbled
    # One interval (1 s) plus one 10 ms period may be lost; rows after the one seen may exist.
    assert log.columns["wall"][-1] >= seen_wall - 1.0 - 0.05
    assert len(i) < seen_i + 200


def test_mcap_export_round_trip(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    master, slave = tmp_path / "master.msgpack", tmp_path / "slave.msgpack"
    write_log(master, 20)
    with TelemetryWriter(slave, {"role": "slave"}) as w:
        for i in range(15):
            w.write({**make_row(i, wall0=1.7e9 + 0.005), "tau_ext": [0.0, 0.0, 0.1 * i]})
    out = tmp_path / "run.mcap"
    export_mcap({"master": master, "slave": slave}, out)

    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 20 + 1 + 15
        topics = {c.topic for c in summary.channels.values()}
        assert topics == {
            "/master/telemetry",
            "/master/events",
            "/slave/telemetry",
            "/slave/events",
        }
        counts = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
        assert counts["/master/telemetry"] == 20 and counts["/slave/telemetry"] == 15
        for channel in summary.channels.values():
            assert channel.message_encoding == "json"
            assert summary.schemas[channel.schema_id].encoding == "jsonschema"
        messages = list(reader.iter_messages(log_time_order=False))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}

    by_topic: dict[str, list[tuple[int, dict[str, object]]]] = {}
    for schema, channel, message in messages:
        assert schema is not None
        by_topic.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    # Written in log-time order across nodes.
    log_times = [m.log_time for _, _, m in messages]
    assert log_times == sorted(log_times)

    slave_schema = json.loads(next(s for s in summary.schemas.values() if "slave" in s.name).data)
    props = slave_schema["properties"]
    assert props["p_co"]["type"] == "array" and props["p_co"]["maxItems"] == 3
    assert props["mode"]["type"] == "string"
    assert props["n_features"]["type"] == "integer"
    assert "tau_ext" in props and "s" in props["peer_delay_s"]["description"]

    rows = by_topic["/slave/telemetry"]
    log_time, first = rows[3]
    assert log_time == round((1.7e9 + 0.005 + 0.03) * 1e9)
    assert first["peer_delay_s"] is None  # NaN has no JSON form
    assert first["tau_ext"] == [0.0, 0.0, pytest.approx(0.3)]
    assert first["mode"] == "engaged"
    ((event_time, event),) = by_topic["/master/events"]
    assert event["name"] == "mode_change" and event_time == round((1.7e9 + 0.1) * 1e9)
    assert json.loads(metadata["master/header"]["role"]) == "master"
