"""Crash-safe per-node telemetry log: an append-only msgpack stream, its reader, MCAP export.

File format (``schema`` 1): a concatenation of msgpack maps, each with a ``kind`` key: one
``header`` record first, then ``row`` records (one per control period) and ``event`` records.
msgpack objects are self-delimiting, so every prefix of a file decodes to exactly the complete
records before the cut; :func:`read_telemetry` reports a cut or garbled tail as ``truncated``.

Durability: rows are packed into an in-process buffer that is handed to the OS (``write(2)``,
no fsync) once ``flush_interval_s`` has elapsed since the previous hand-over. A ``kill -9``
therefore loses at most that interval (what reached the page cache survives the process);
events are handed over at once. A clean :meth:`TelemetryWriter.close` also fsyncs.

Row fields written by the nodes (all SI; "body" is the camera frame, OpenCV axes) are listed
with their units in :data:`ROW_FIELDS`; a row may hold any other scalar, string or float list.
"""

from __future__ import annotations

import contextlib
import gc
import heapq
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import Any

import msgpack
import numpy as np

from zenoh_teleop.common.config.errors import ConfigError

SCHEMA_VERSION = 1

ROW_FIELDS: Mapping[str, str] = MappingProxyType(
    {
        "t": "sim time of the node, s",
        "wall": "sender wall time (Unix), s",
        "p_co": "observer's estimate of the target position in the camera frame [3], m",
        "zeta_co": "observer's estimate of the target rotation vector in the camera frame [3], rad",
        "v": "estimated body linear velocity [3], m/s",
        "omega": "estimated body angular velocity [3], rad/s",
        "p_co_true": "ground-truth target position in the camera frame [3], m",
        "zeta_co_true": "ground-truth target rotation vector in the camera frame [3], rad",
        "f_ext": "external force on the robot (operator on master, environment on slave) [3], N",
        "tau_ext": "external torque on the robot [3], N m",
        "f_ctrl": "control force [3], N",
        "tau_ctrl": "control torque [3], N m",
        "peer_p_co": "last peer p_co received [3], m",
        "peer_zeta_co": "last peer zeta_co received [3], rad",
        "peer_delay_s": "receive time - peer send time of the newest peer message (NaN if none), s",
        "n_features": "number of image features used by the observer",
        "mode": "controller mode (engaged | hold | align)",
    }
)

_KINDS = ("header", "row", "event")
# Hand the buffer to the OS early if the clock stalls (a frozen fake clock, a paused sim) so
# memory stays bounded whatever the interval.
_MAX_BUFFER_BYTES = 1 << 20

Scalar = float | int | str
RowValue = float | int | str | Sequence[float]


class TelemetryError(ValueError):
    """Base class of telemetry errors."""


class TelemetryConfigError(TelemetryError, ConfigError):
    """A writer argument is out of range."""


class TelemetryClosedError(TelemetryError):
    """A record was written to a closed writer."""


class TelemetryFormatError(TelemetryError):
    """A file is not a telemetry log of a known schema."""


def _to_builtin(obj: object) -> object:
    """msgpack fallback for numpy values (np.float64 is a float and needs none)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"telemetry cannot store a value of type {type(obj).__name__}: {obj!r}")


class TelemetryWriter:
    """Appends header, row and event records to one node's log file.

    Parameters
    ----------
    path : file to create (truncated if it exists); parent directories are created.
    header : run metadata stored in the first record (must not use ``kind`` or ``schema``).
    flush_interval_s : longest time rows stay in the process before reaching the OS, s.
    clock : monotonic time source, s (injectable for tests).
    """

    def __init__(
        self,
        path: Path,
        header: Mapping[str, object],
        flush_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(flush_interval_s) and flush_interval_s >= 0.0):
            raise TelemetryConfigError(
                f"flush_interval_s={flush_interval_s!r} must be a finite number >= 0 s"
            )
        for reserved in ("kind", "schema"):
            if reserved in header:
                raise TelemetryConfigError(f"header key {reserved!r} is reserved")
        self.path = Path(path)
        self._interval = flush_interval_s
        self._clock = clock
        self._packer = msgpack.Packer(default=_to_builtin)
        self._buffer = bytearray()
        self._closed = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Unbuffered: self._buffer is the only buffer, so what flush() hands over is exact.
        self._file = open(self.path, "wb", buffering=0)  # noqa: SIM115 - owned until close()
        self._buffer += self._packer.pack({"kind": "header", "schema": SCHEMA_VERSION, **header})
        self._last_flush = clock()
        self.flush()

    def write(self, record: Mapping[str, RowValue]) -> None:
        """Append one row; hands buffered rows to the OS when the flush interval has elapsed."""
        if self._closed:
            raise TelemetryClosedError(f"write to closed telemetry log {self.path}")
        if "kind" in record:
            raise TelemetryError("row key 'kind' is reserved")
        self._buffer += self._packer.pack({"kind": "row", **record})
        if (
            self._clock() - self._last_flush >= self._interval
            or len(self._buffer) >= _MAX_BUFFER_BYTES
        ):
            self.flush()

    def event(self, name: str, **fields: object) -> None:
        """Append an event (pass ``t=`` and ``wall=`` to place it in time) and flush at once."""
        if self._closed:
            raise TelemetryClosedError(f"event on closed telemetry log {self.path}")
        if "kind" in fields:
            raise TelemetryError("event key 'kind' is reserved")
        self._buffer += self._packer.pack({"kind": "event", "name": name, **fields})
        self.flush()

    def flush(self) -> None:
        """Hand every buffered record to the OS (no fsync)."""
        if self._closed:
            return
        if self._buffer:
            with memoryview(self._buffer) as view:
                written = 0
                while written < len(view):  # raw writes may be partial
                    written += self._file.write(view[written:]) or 0
            self._buffer.clear()
        self._last_flush = self._clock()

    def close(self) -> None:
        """Flush, fsync and close the file; later calls do nothing."""
        if self._closed:
            return
        try:
            self.flush()
            os.fsync(self._file.fileno())
        finally:
            self._closed = True
            self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> TelemetryWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass
class TelemetryLog:
    """A decoded log: scalars -> (N,), lists of k floats -> (N, k), strings -> object (N,).

    A row that lacks a field holds NaN (numbers) or None (strings) there; ``truncated`` is True
    when the file ended inside a record or in bytes that are no record (a crash).
    """

    header: dict[str, Any]
    columns: dict[str, np.ndarray]
    events: list[dict[str, Any]]
    truncated: bool

    @property
    def n_rows(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0


class _RecordStream:
    """Iterates the records of a file; afterwards ``truncated`` and ``corrupt`` say how it ended."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.truncated = False
        self.corrupt = False

    def __iter__(self) -> Iterator[dict[str, Any]]:
        self.truncated = self.corrupt = False
        with open(self.path, "rb") as f:
            unpacker = msgpack.Unpacker(f, raw=False)
            end = 0  # offset just past the last complete record
            try:
                for obj in unpacker:
                    if not (isinstance(obj, dict) and obj.get("kind") in _KINDS):
                        self.corrupt = True
                        break
                    end = unpacker.tell()
                    yield obj
            except (msgpack.UnpackException, ValueError):
                self.corrupt = True
            # Bytes read past the last complete record are a partial record (the unpacker's own
            # tell() at the end also counts a partly parsed one, so it cannot tell).
            self.truncated = self.corrupt or end < f.tell()


def _iter_log(path: Path) -> tuple[_RecordStream, dict[str, Any], Iterator[dict[str, Any]]]:
    """Opens a log: its stream, its header (empty if cut inside it) and the remaining records."""
    stream = _RecordStream(path)
    records = iter(stream)
    first = next(records, None)
    if first is None:
        if stream.corrupt:
            raise TelemetryFormatError(f"{path} is not a telemetry log")
        return stream, {}, records
    if first["kind"] != "header":
        raise TelemetryFormatError(f"{path}: first record is a {first['kind']!r}, not a header")
    header = {k: v for k, v in first.items() if k != "kind"}
    if header.get("schema") != SCHEMA_VERSION:
        raise TelemetryFormatError(
            f"{path}: schema {header.get('schema')!r} is not the supported {SCHEMA_VERSION}"
        )
    return stream, header, records


def read_telemetry(path: Path) -> TelemetryLog:
    """Reads a log written by :class:`TelemetryWriter`, closed cleanly or cut by a crash."""
    with _collector_paused():  # the rows are freed when _read_log returns, before the resume
        return _read_log(path)


def _read_log(path: Path) -> TelemetryLog:
    stream, header, records = _iter_log(path)
    rows: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    for record in records:
        kind = record.pop("kind")
        if kind == "row":
            rows.append(record)
        elif kind == "event":
            events.append(record)
        else:  # a second header is no part of schema 1: treat the rest as garbage
            stream.truncated = True
            break
    truncated = stream.truncated or not header
    return TelemetryLog(header, _columns(rows), events, truncated)


@contextlib.contextmanager
def _collector_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off inside (unless it was off already): a log decodes
    into thousands of acyclic dicts and lists, whose allocation only triggers collector passes
    that find nothing. The collector is off for every thread of the process meanwhile (tens
    of ms per log)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


_MISSING = object()


def last_row_time_s(path: Path) -> float:
    """Sim time ``t`` (s) of the last row of a log that may still be being written: -inf if the
    file or its header is not there yet, or it has no row."""
    try:
        t = read_telemetry(path).columns.get("t")
    except (OSError, TelemetryFormatError):
        return -math.inf
    return float(t[-1]) if t is not None and t.size else -math.inf


def _columns(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Columns of the rows, keys in order of first appearance (see :class:`TelemetryLog`)."""
    if not rows:
        return {}
    keys = list(rows[0])
    if set(map(len, rows)) == {len(keys)}:  # the nodes' logs: every row has the same fields
        try:
            return {key: _column(list(map(itemgetter(key), rows))) for key in keys}
        except KeyError:  # same number of fields, not the same ones
            pass
    union: dict[str, None] = {}
    for row in rows:
        union.update(dict.fromkeys(row))
    return {key: _column([row.get(key, _MISSING) for row in rows]) for key in union}


def _object_column(values: list[Any]) -> np.ndarray:
    out = np.empty(len(values), dtype=object)
    for i, value in enumerate(values):  # element-wise: slice assignment would broadcast lists
        out[i] = None if value is _MISSING else value
    return out


_NUMBERS = frozenset({bool, int, float})


def _column(values: list[Any]) -> np.ndarray:
    """One column from per-row values (``_MISSING`` where a row lacks the field).

    Values all of one exact kind the nodes write (floats, ints, bools, strings, or lists of
    one length) take a fast path; anything else (missing fields, None, mixed kinds) the rules
    of :func:`_column_general`, which the fast path matches.
    """
    types = set(map(type, values))
    if types == {list}:
        widths = set(map(len, values))
        if len(widths) != 1:
            return _object_column(values)
        try:
            return np.asarray(values, dtype=float).reshape(len(values), widths.pop())
        except (TypeError, ValueError):  # lists of strings or nested lists
            return _object_column(values)
    if types == {str}:
        out = np.empty(len(values), dtype=object)
        out[:] = values
        return out
    if not types or not types <= _NUMBERS:
        return _column_general(values)
    if types == {bool}:
        return np.asarray(values, dtype=bool)
    if types == {int}:
        try:
            return np.asarray(values, dtype=np.int64)
        except OverflowError:
            return np.asarray(values, dtype=float)
    return np.asarray(values, dtype=float)  # mixed numbers (bool counts as a number)


def _column_general(values: list[Any]) -> np.ndarray:
    """:func:`_column` for any values: all missing -> NaN; lists of one length -> (N, k) float
    (NaN rows where missing), ragged or non-numeric lists -> object; bools or ints in every row
    -> bool or int64 (float if too large); numbers -> float (NaN where missing); else object
    (None where missing)."""
    present = [v for v in values if v is not _MISSING and v is not None]
    complete = len(present) == len(values)
    if not present:
        return np.full(len(values), np.nan)
    if all(isinstance(v, list) for v in present):
        widths = {len(v) for v in present}
        if len(widths) != 1:
            return _object_column(values)
        width = widths.pop()
        try:
            if complete:
                return np.asarray(values, dtype=float).reshape(len(values), width)
            out = np.full((len(values), width), np.nan)
            for i, v in enumerate(values):
                if isinstance(v, list):
                    out[i] = v
            return out
        except (TypeError, ValueError):  # lists of strings or nested lists
            return _object_column(values)
    if all(isinstance(v, bool) for v in present) and complete:
        return np.asarray(values, dtype=bool)
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present) and complete:
        try:
            return np.asarray(values, dtype=np.int64)
        except OverflowError:
            return np.asarray(values, dtype=float)
    if all(isinstance(v, int | float) for v in present):
        return np.asarray(
            [np.nan if v is _MISSING or v is None else v for v in values], dtype=float
        )
    return _object_column(values)


# --- MCAP export -------------------------------------------------------------------------


def json_safe(value: Any) -> Any:
    """JSON has no NaN or infinity: they become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, bytes):
        return value.hex()
    return value


def _json_type(value: Any) -> dict[str, Any]:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float):
        return {"type": ["number", "null"]}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    ):
        return {
            "type": "array",
            "items": {"type": ["number", "null"]},
            "minItems": len(value),
            "maxItems": len(value),
        }
    return {}


def _merge_json_types(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    if a == b:
        return a
    numeric = ({"type": "integer"}, {"type": ["number", "null"]})
    if a in numeric and b in numeric:
        return {"type": ["number", "null"]}
    if a.get("type") == b.get("type") == "array":  # lists of varying length
        return {"type": "array", "items": {"type": ["number", "null"]}}
    return {}


def _row_schema(node: str, path: Path) -> dict[str, Any]:
    """JSON Schema of a node's rows, from the values every row holds (first pass)."""
    _, _, records = _iter_log(path)
    properties: dict[str, dict[str, Any]] = {}
    for record in records:
        if record["kind"] != "row":
            continue
        for key, value in record.items():
            if key == "kind":
                continue
            kind = _json_type(value)
            properties[key] = (
                _merge_json_types(properties[key], kind) if key in properties else kind
            )
    for key, prop in properties.items():
        if key in ROW_FIELDS:
            prop["description"] = ROW_FIELDS[key]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"{node} telemetry row",
        "type": "object",
        "properties": properties,
    }


_EVENT_SCHEMA: Mapping[str, object] = MappingProxyType(
    {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "telemetry event",
        "type": "object",
        "properties": {"name": {"type": "string"}},
        "required": ["name"],
        "additionalProperties": True,
    }
)


def _time_ns(record: Mapping[str, Any], fallback_ns: int) -> int:
    """Log time of a record: its ``wall`` field, s -> ns; the fallback if it has none."""
    value = record.get("wall")
    if isinstance(value, int | float) and math.isfinite(value):
        return max(0, round(value * 1e9))
    return fallback_ns


def _timed_messages(
    path: Path, row_channel: int, event_channel: int
) -> Iterator[tuple[int, int, int, bytes]]:
    """(log_time ns, channel id, sequence, JSON bytes) of a log's rows and events, in order."""
    _, _, records = _iter_log(path)
    last_ns = 0
    sequence = {row_channel: 0, event_channel: 0}
    for record in records:
        kind = record.pop("kind")
        if kind == "header":
            break
        channel = row_channel if kind == "row" else event_channel
        last_ns = _time_ns(record, last_ns)
        data = json.dumps(json_safe(record), allow_nan=False, separators=(",", ":")).encode()
        yield last_ns, channel, sequence[channel], data
        sequence[channel] += 1


def export_mcap(logs: Mapping[str, Path], out_path: Path) -> None:
    """Writes node logs (name -> path) to one MCAP file that opens in Foxglove.

    Each node gets channels ``/<name>/telemetry`` (rows) and ``/<name>/events``, JSON messages
    with a JSON Schema; log time is the record's ``wall`` time (s -> ns); a record without a
    finite ``wall`` (events usually) takes the time of the record before it.
    Node headers are stored as metadata ``<name>/header`` (JSON-encoded values).
    """
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import Writer

    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with open(out_path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="zenoh-teleop")
        streams = []
        for node, path in logs.items():
            _, header, _ = _iter_log(path)
            writer.add_metadata(
                f"{node}/header",
                {str(k): json.dumps(json_safe(v), allow_nan=False) for k, v in header.items()},
            )
            row_schema = writer.register_schema(
                name=f"zenoh_teleop.{node}.TelemetryRow",
                encoding=SchemaEncoding.JSONSchema,
                data=json.dumps(_row_schema(node, path)).encode(),
            )
            event_schema = writer.register_schema(
                name="zenoh_teleop.TelemetryEvent",
                encoding=SchemaEncoding.JSONSchema,
                data=json.dumps(dict(_EVENT_SCHEMA)).encode(),
            )
            rows = writer.register_channel(f"/{node}/telemetry", MessageEncoding.JSON, row_schema)
            events = writer.register_channel(f"/{node}/events", MessageEncoding.JSON, event_schema)
            streams.append(_timed_messages(Path(path), rows, events))
        # Interleave the nodes by log time so readers that stream the file see it in order.
        for log_ns, channel, seq, data in heapq.merge(*streams, key=lambda m: m[0]):
            writer.add_message(
                channel_id=channel, log_time=log_ns, data=data, publish_time=log_ns, sequence=seq
            )
        writer.finish()
