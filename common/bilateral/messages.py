"""Versioned msgpack wire schema of the per-period state message, and its validating decoder.

Each node (master or slave) publishes one :class:`StateMessage` every control period (500 Hz).
On the wire it is a msgpack map with short keys (schema version 2):

==========  =======================================================================  ==========
key         meaning                                                                  unit
==========  =======================================================================  ==========
``v``       schema version, int, = :data:`SCHEMA_VERSION`
``sid``     session id, 1..64 chars of ``[A-Za-z0-9_-]``
``role``    sender role, ``"master"`` | ``"slave"``
``seq``     sequence number, int >= 0, strictly increasing per sender incarnation
``inc``     sender incarnation, int in [1, 2**63 - 1], drawn at random per process start
``t``       sender wall time (the clock the receiver compares against, see below)    s
``ts``      sender simulated time                                                    s
``p``       [3] estimated target position in the sender's camera frame (OpenCV)      m
``zeta``    [3] rotation vector of the estimated ``g_co``                            rad
``vel``     [3] camera body linear velocity ``v``                                    m/s
``omega``   [3] camera body angular velocity ``ω``                                   rad/s
``f``       [3] external force on the sender's robot                                 N
``tau``     [3] external torque on the sender's robot                                N m
``mode``    ``"engaged"`` | ``"hold"`` | ``"align"``
``x``       optional: map str -> float | list[float] (<= 16 entries, lists <= 16),
            controller-specific fields such as wave variables (``pos.*``, ``att.*``)
            and ``d_rx``: the one-way delay the sender measured on its peer's states (s)
==========  =======================================================================  ==========

Frames follow :mod:`common.math.geometry` (``g_co`` maps object coordinates to camera coordinates,
body velocities are ``[v; ω]``).

:class:`StateDecoder` validates everything (type, version, session, role, lengths, finiteness,
physical bounds, incarnation, sequence order, timestamps) and never raises: a bad message is
counted under a :class:`Rejection` reason and dropped. Validation runs on Python floats
(``math.hypot``) and hands the vectors over as tuples of floats, because decode sits on the
500 Hz control path. :class:`StateEncoder` writes the canonical form of
:mod:`common.bilateral.wire_layout` (valid msgpack); once the decoder has accepted one message
of a shape in full, the next ones of that shape are read with its precompiled layout (one
``struct`` call, the constant bytes compared at once) and only their numbers are checked
against the same bounds; anything else, or a number out of range, takes the full path, which
names the rejection.

Incarnations (schema 2): a restarted process counts ``seq`` from 0 again, while its dead
predecessor's last states may still be in the link. Every process start draws a new
incarnation (:func:`new_incarnation`), carries it in every message and in its liveliness
token's key; the receiver follows the peer's *live* incarnation
(:meth:`StateDecoder.expect_incarnation`) and drops the others as ``other_incarnation``.

This module is pure: it imports numpy and msgpack only (and ``secrets`` for incarnations).
"""

from __future__ import annotations

import math
import re
import secrets
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType
from typing import Final, Literal, NamedTuple, cast

import msgpack
import numpy as np

from zenoh_teleop.common.bilateral.seq_window import SeqWindow, SeqWindowSpec
from zenoh_teleop.common.bilateral.wire_layout import (
    N_HEAD,
    N_VECTORS,
    ExtraShape,
    WireLayout,
    extra_shape,
    is_list,
)
from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.geometry import Floats

SCHEMA_VERSION: Final = 2

Role = Literal["master", "slave"]
ROLES: Final[tuple[Role, ...]] = ("master", "slave")
MODES: Final = frozenset({"engaged", "hold", "align"})
MAX_SID_LEN: Final = 64
MAX_EXTRA_ENTRIES: Final = 16
MAX_EXTRA_LIST_LEN: Final = 16
MAX_EXTRA_KEY_LEN: Final = 64
MAX_SEQ: Final = 2**63 - 1  # int64 so that any msgpack implementation can carry it

_SID_RE: Final = re.compile(r"[A-Za-z0-9_-]{1,64}")
_VECTOR_KEYS: Final = ("p", "zeta", "vel", "omega", "f", "tau")
_REQUIRED_KEYS: Final = frozenset(
    {"v", "sid", "role", "seq", "inc", "t", "ts", "mode", *_VECTOR_KEYS}
)
_ALLOWED_KEYS: Final = _REQUIRED_KEYS | {"x"}
_EMPTY_EXTRA: Final[Mapping[str, float | tuple[float, ...]]] = MappingProxyType({})
_DETAIL_CHARS: Final = 60  # keeps a log line short whatever the peer sent
_MAX_LAYOUTS: Final = 32  # compiled layouts kept per encoder or decoder

Vector = Floats  # three floats: a tuple when decoded, also a (3,) array when encoded
Extra = Mapping[str, float | tuple[float, ...]]


class MessageConfigError(ConfigError):
    """A decoder or bounds parameter is outside its allowed range."""


class MessageEncodeError(ValueError):
    """A :class:`StateMessage` cannot be put on the wire (a programming error of the sender)."""


class StateMessage(NamedTuple):
    """One node's state for one control period (units in the module table).

    Vectors are three floats each: decoded messages hold tuples (immutable, like the
    read-only ``extra``); the encoder also takes numpy arrays of shape (3,).
    """

    sid: str
    role: str
    seq: int
    t: float
    ts: float
    p: Vector
    zeta: Vector
    vel: Vector
    omega: Vector
    f: Vector
    tau: Vector
    mode: str = "engaged"
    extra: Extra = MappingProxyType({})
    inc: int = 1


def new_incarnation() -> int:
    """A fresh random incarnation id for a process start, in [1, MAX_SEQ]."""
    return secrets.randbelow(MAX_SEQ) + 1


def _encode_vector(name: str, a: Vector) -> Floats:
    if type(a) is tuple and len(a) == 3 and all(type(e) is float for e in a):
        return a  # the tick's vectors
    if type(a) is np.ndarray and a.shape == (3,) and a.dtype.kind == "f":
        return a.tolist()
    try:
        x, y, z = np.asarray(a, dtype=np.float64).reshape(-1).tolist()
    except (TypeError, ValueError) as exc:
        raise MessageEncodeError(f"{name}: expected 3 numbers, got {_short(a)}") from exc
    return [x, y, z]


def _encode_extra(extra: Extra) -> dict[str, float | list[float]]:
    if len(extra) > MAX_EXTRA_ENTRIES:
        raise MessageEncodeError(f"extra: {len(extra)} entries, allowed <= {MAX_EXTRA_ENTRIES}")
    out: dict[str, float | list[float]] = {}
    for key, value in extra.items():
        if not isinstance(key, str) or not 1 <= len(key) <= MAX_EXTRA_KEY_LEN:
            raise MessageEncodeError(
                f"extra: key {_short(key)} must be a str of 1..{MAX_EXTRA_KEY_LEN} chars"
            )
        try:
            if isinstance(value, tuple | list | np.ndarray):
                items = [float(e) for e in value]
                if len(items) > MAX_EXTRA_LIST_LEN:
                    raise MessageEncodeError(
                        f"extra[{key!r}]: {len(items)} values, allowed <= {MAX_EXTRA_LIST_LEN}"
                    )
                out[key] = items
            else:
                out[key] = float(value)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, MessageEncodeError):
                raise
            raise MessageEncodeError(
                f"extra[{key!r}]: expected a float or a list of floats, got {_short(value)}"
            ) from exc
    return out


def _check_header(msg: StateMessage) -> tuple[int, int, float, float]:
    """``seq, inc, t, ts`` of ``msg`` after its structural checks (see :func:`encode`)."""
    if not isinstance(msg.sid, str) or _SID_RE.fullmatch(msg.sid) is None:
        raise MessageEncodeError(
            f"sid: {_short(msg.sid)} must be 1..{MAX_SID_LEN} chars of [A-Za-z0-9_-]"
        )
    if msg.role not in ROLES:
        raise MessageEncodeError(f"role: {_short(msg.role)} must be one of {sorted(ROLES)}")
    if msg.mode not in MODES:
        raise MessageEncodeError(f"mode: {_short(msg.mode)} must be one of {sorted(MODES)}")
    seq = msg.seq
    if not isinstance(seq, int | np.integer) or isinstance(seq, bool) or not 0 <= seq <= MAX_SEQ:
        raise MessageEncodeError(f"seq: {_short(seq)} must be an int in [0, {MAX_SEQ}]")
    inc = msg.inc
    if not isinstance(inc, int | np.integer) or isinstance(inc, bool) or not 1 <= inc <= MAX_SEQ:
        raise MessageEncodeError(f"inc: {_short(inc)} must be an int in [1, {MAX_SEQ}]")
    try:
        t, ts = float(msg.t), float(msg.ts)
    except (TypeError, ValueError) as exc:
        raise MessageEncodeError(f"t/ts: expected floats, got {_short((msg.t, msg.ts))}") from exc
    return int(seq), int(inc), t, ts


class StateEncoder:
    """Writes state messages through precompiled layouts (:mod:`.wire_layout`), one per shape.

    The bytes are the canonical msgpack form of the message: keys in a fixed order, floats as
    float 64, ``seq``/``inc`` as uint 64. The first message of a shape (session, role, mode,
    extra field names and lengths) is checked in full and compiles the layout; later ones
    check ``seq``, ``inc`` and the extra lengths, and ``struct`` checks the numbers' types.
    """

    def __init__(self) -> None:
        self._layouts: dict[tuple[str, str, str, tuple[str, ...]], WireLayout] = {}

    def encode(self, msg: StateMessage) -> bytes:
        """``msg`` as bytes; raises :class:`MessageEncodeError` naming a malformed field."""
        sid, role, seq, t, ts, p, zeta, vel, omega, f, tau, mode, extra, inc = msg
        layout = self._layouts.get((sid, role, mode, tuple(extra)))
        if (
            layout is None
            or type(seq) is not int
            or type(inc) is not int
            or not (0 <= seq <= MAX_SEQ and 1 <= inc <= MAX_SEQ)
        ):
            return self._encode_checked(msg)
        try:
            three = len(p) == len(zeta) == len(vel) == len(omega) == len(f) == len(tau) == 3
        except TypeError:  # not a sequence
            three = False
        if not three:
            return self._encode_checked(msg)  # names the vector
        numbers: list[float | int] = [seq, inc, t, ts, *p, *zeta, *vel, *omega, *f, *tau]
        for (_, n), value in zip(layout.extra, extra.values(), strict=True):
            if n < 0:
                numbers.append(value)  # type: ignore[arg-type]
            elif (type(value) is tuple or is_list(value)) and len(value) == n:  # type: ignore[arg-type]
                numbers += value  # type: ignore[arg-type]
            else:
                return self._encode_checked(msg)  # another shape under the same names
        try:
            return layout.pack(numbers)
        except (struct.error, OverflowError, TypeError):
            return self._encode_checked(msg)  # names the field

    def _encode_checked(self, msg: StateMessage) -> bytes:
        """Every structural check, then the layout of the message's shape (compiled once)."""
        seq, inc, t, ts = _check_header(msg)
        numbers: list[float | int] = [seq, inc, t, ts]
        for name in ("p", "zeta", "vel", "omega", "f", "tau"):
            numbers += _encode_vector(name, getattr(msg, name))
        checked = _encode_extra(msg.extra)  # names a bad field
        for value in checked.values():
            numbers += value if isinstance(value, list) else (value,)
        shape = extra_shape(checked.items())
        layout = WireLayout.compile(msg.sid, msg.role, msg.mode, shape)
        if len(self._layouts) >= _MAX_LAYOUTS:
            self._layouts.clear()
        self._layouts[(msg.sid, msg.role, msg.mode, tuple(checked))] = layout
        return layout.pack(numbers)


def encode(msg: StateMessage) -> bytes:
    """Serialise ``msg`` to msgpack bytes (canonical form, see :class:`StateEncoder`).

    Checks structure only (sid, role, mode, seq, vector lengths, extra sizes) and raises
    :class:`MessageEncodeError` naming the field. Values (NaN, bounds) are the receiver's
    policy: a sender whose estimate diverged keeps running and the peer drops its messages.
    A node encodes through one :class:`StateEncoder`, which keeps its compiled layouts.
    """
    return StateEncoder().encode(msg)


@dataclass(frozen=True)
class PhysicalBounds:
    """Generous physical limits on the Euclidean norm of each vector; beyond them, reject.

    position_m: |p| (m). rotation_rad: |zeta| (rad); a rotation vector has |zeta| <= π, so
    4.0 leaves a margin for numerical noise. speed_mps: |vel| (m/s). angular_speed_radps:
    |omega| (rad/s). force_n: |f| (N). torque_nm: |tau| (N m). extra_abs: |value| of every
    number in ``x``. max_bytes: size of the encoded message (a v2 message is ~260 bytes).
    """

    position_m: float = 100.0
    rotation_rad: float = 4.0
    speed_mps: float = 50.0
    angular_speed_radps: float = 50.0
    force_n: float = 1e4
    torque_nm: float = 1e3
    extra_abs: float = 1e6
    max_bytes: int = 4096

    def __post_init__(self) -> None:
        for name in (
            "position_m",
            "rotation_rad",
            "speed_mps",
            "angular_speed_radps",
            "force_n",
            "torque_nm",
            "extra_abs",
        ):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value) and value > 0)
            ):
                raise MessageConfigError(
                    f"PhysicalBounds.{name} = {value!r}: must be a finite number > 0"
                )
        if (
            isinstance(self.max_bytes, bool)
            or not isinstance(self.max_bytes, int)
            or not 64 <= self.max_bytes <= 1 << 20
        ):
            raise MessageConfigError(
                f"PhysicalBounds.max_bytes = {self.max_bytes!r}: must be an int in [64, 1048576]"
            )


class Rejection(StrEnum):
    """Why :meth:`StateDecoder.decode` dropped a message (checked in this order)."""

    NOT_BYTES = "not_bytes"  # data is not bytes, bytearray or memoryview
    TOO_LARGE = "too_large"  # more than PhysicalBounds.max_bytes
    NOT_MSGPACK = "not_msgpack"  # unpacking failed: truncated, malformed, too nested, extra data
    NOT_A_MAP = "not_a_map"  # valid msgpack whose top level is not a map
    UNKNOWN_VERSION = "unknown_version"  # `v` is an int other than SCHEMA_VERSION
    MISSING_FIELD = "missing_field"
    UNKNOWN_FIELD = "unknown_field"
    WRONG_TYPE = "wrong_type"  # includes bool where a number is expected
    WRONG_LENGTH = "wrong_length"  # vector not of 3; x too many entries or a list too long
    NOT_FINITE = "not_finite"  # NaN or ±inf
    OUT_OF_BOUNDS = "out_of_bounds"  # PhysicalBounds, negative seq/t/ts, inc < 1, bad sid/x key
    WRONG_SESSION = "wrong_session"
    WRONG_ROLE = "wrong_role"
    BAD_MODE = "bad_mode"
    FUTURE_TIMESTAMP = "future_timestamp"  # t > receiver wall clock + max_future_s
    OTHER_INCARNATION = "other_incarnation"  # inc is not the live one (a dead predecessor)
    STALE_SEQ = "stale_seq"  # seq <= last accepted seq (duplicate or reordered)
    SEQ_JUMP = "seq_jump"  # seq or t beyond the bounded window of the last accepted message
    UNEXPECTED = "unexpected"  # safety net: an exception none of the checks foresaw


class _Rejected(Exception):
    """Internal control flow of the decoder; never leaves :meth:`StateDecoder.decode`."""

    def __init__(self, reason: Rejection, detail: str) -> None:
        super().__init__(reason, detail)
        self.reason = reason
        self.detail = detail


def _short(value: object) -> str:
    """repr of a peer-supplied value, truncated for a log line."""
    try:
        text = repr(value)
    except Exception:  # a hostile __repr__ must not break the error path
        text = f"<{type(value).__name__}>"
    return text if len(text) <= _DETAIL_CHARS else text[: _DETAIL_CHARS - 3] + "..."


def _is_number(x: object) -> bool:
    # bool is an int subclass: exact type checks keep True/False out of numeric fields.
    return type(x) is float or type(x) is int


class StateDecoder:
    """Validating decoder of the peer's state messages; never raises from :meth:`decode`.

    ``sid`` is our session, ``role`` the role we expect from the sender. ``max_future_s`` (s)
    is how far ahead of the receiver's wall clock the sender's ``t`` may be (clock skew).

    Sequence numbers must increase strictly within one sender incarnation, and by no more than
    the bounded window of :class:`~common.bilateral.seq_window.SeqWindow` allows (a forged huge
    ``seq``
    is dropped as ``seq_jump``, never adopted). The runtime tells
    the decoder the peer's live incarnation (from its liveliness token
    ``teleop/<sid>/alive/<role>/<inc>``) with :meth:`expect_incarnation`; messages of any other
    incarnation (a dead predecessor's states still in the link) are dropped, and a new
    incarnation starts the seq filter afresh. While no token is alive the last live
    incarnation stays expected: its last states still arrive, harmlessly (the supervisor holds
    on the missing token). Until told (simulated time), any incarnation passes.
    """

    def __init__(
        self,
        sid: str,
        role: str,
        bounds: PhysicalBounds | None = None,
        max_future_s: float = 5.0,
        seq_window: SeqWindowSpec | None = None,
    ) -> None:
        if not isinstance(sid, str) or _SID_RE.fullmatch(sid) is None:
            raise MessageConfigError(
                f"StateDecoder.sid = {sid!r}: must be 1..{MAX_SID_LEN} chars of [A-Za-z0-9_-]"
            )
        if role not in ROLES:
            raise MessageConfigError(
                f"StateDecoder.role = {role!r}: must be one of {sorted(ROLES)}"
            )
        if (
            isinstance(max_future_s, bool)
            or not isinstance(max_future_s, int | float)
            or not (math.isfinite(max_future_s) and max_future_s >= 0)
        ):
            raise MessageConfigError(
                f"StateDecoder.max_future_s = {max_future_s!r}: must be a finite number >= 0"
            )
        self._sid = sid
        self._role = role
        self._bounds = bounds if bounds is not None else PhysicalBounds()
        self._max_future_s = float(max_future_s)
        b = self._bounds
        self._vector_bounds = (
            ("p", b.position_m),
            ("zeta", b.rotation_rad),
            ("vel", b.speed_mps),
            ("omega", b.angular_speed_radps),
            ("f", b.force_n),
            ("tau", b.torque_nm),
        )
        self._counts: dict[Rejection, int] = {}
        self._rejected_total = 0
        self._accepted = 0
        self._window = SeqWindow(seq_window)
        self._expected_inc: int | None = None
        self._accept_any_inc = True
        self._last_rejection: tuple[Rejection, str] | None = None
        # layouts of accepted canonical messages (wire_layout): by shape, and by size for lookup
        self._by_shape: dict[tuple[str, ExtraShape], WireLayout] = {}
        self._by_size: dict[int, WireLayout] = {}

    @property
    def rejections(self) -> dict[str, int]:
        """Count per rejection reason seen so far (a copy; reasons never seen are absent)."""
        return {reason.value: n for reason, n in self._counts.items()}

    @property
    def rejected_total(self) -> int:
        """Number of rejected messages."""
        return self._rejected_total

    @property
    def accepted(self) -> int:
        """Number of accepted messages."""
        return self._accepted

    @property
    def last_seq(self) -> int | None:
        """Sequence number of the last accepted message (None before the first one)."""
        return self._window.last_seq

    @property
    def seq_resyncs(self) -> int:
        """How often the seq window re-anchored on a stream it had judged stale."""
        return self._window.resyncs

    @property
    def last_rejection(self) -> tuple[Rejection, str] | None:
        """Reason and a short human-readable detail of the latest rejection, for a log line."""
        return self._last_rejection

    @property
    def expected_incarnation(self) -> int | None:
        """The last live peer incarnation the decoder was told of (None: never told)."""
        return self._expected_inc

    def expect_incarnation(self, inc: int) -> bool:
        """Accept only messages of incarnation ``inc`` from now on; True if it is a new one.

        A new incarnation forgets the last accepted seq, so the restarted process's seq 0 is
        accepted; the same one again (a frozen process whose token came back) keeps it.
        """
        self._accept_any_inc = False
        if inc == self._expected_inc:
            return False
        self._expected_inc = inc
        self._window.reset()
        return True

    def decode(self, data: object, now_wall_s: float | None = None) -> StateMessage | None:
        """Validate and decode ``data``; return None (and count why) if it is rejected.

        ``now_wall_s`` (s) is the receiver's clock for the future-timestamp check; pass the
        clock the peer stamps ``t`` with (the simulated clock in the lockstep runtime).
        None reads ``time.time()``.
        """
        try:
            msg = self._decode(data, now_wall_s)
        except _Rejected as rej:
            self._reject(rej.reason, rej.detail)
            return None
        except Exception as exc:  # never raise into the control loop, whatever arrives
            self._reject(Rejection.UNEXPECTED, f"{type(exc).__name__}: {_short(exc)}")
            return None
        self._accepted += 1
        return msg

    def _reject(self, reason: Rejection, detail: str) -> None:
        self._counts[reason] = self._counts.get(reason, 0) + 1
        self._rejected_total += 1
        self._last_rejection = (reason, detail)

    def _decode(self, data: object, now_wall_s: float | None) -> StateMessage:
        if type(data) is bytes:
            layout = self._by_size.get(len(data))
            if layout is not None:
                numbers = layout.unpack(data)
                if numbers is not None:
                    msg = self._decode_fixed(layout, numbers, now_wall_s)
                    if msg is not None:
                        return msg
        return self._decode_full(data, now_wall_s)

    def _decode_full(self, data: object, now_wall_s: float | None) -> StateMessage:
        max_bytes = self._bounds.max_bytes
        if isinstance(data, bytes | bytearray):
            size = len(data)
        elif isinstance(data, memoryview):
            size = data.nbytes
        else:
            raise _Rejected(Rejection.NOT_BYTES, f"got {type(data).__name__}")
        if size > max_bytes:
            raise _Rejected(Rejection.TOO_LARGE, f"{size} bytes > {max_bytes}")
        try:
            # Explicit limits: a 5-byte header may claim 2**32 elements; nothing legitimate
            # in v2 exceeds 16 array items or 16 map entries, so 64 is generous.
            obj = msgpack.unpackb(
                data,
                raw=False,
                use_list=False,
                strict_map_key=True,
                max_str_len=max_bytes,
                max_bin_len=max_bytes,
                max_ext_len=max_bytes,
                max_array_len=64,
                max_map_len=64,
            )
        except Exception as exc:  # ExtraData, FormatError, StackError, UnicodeDecodeError, ...
            raise _Rejected(Rejection.NOT_MSGPACK, f"{type(exc).__name__}: {_short(exc)}") from None
        if type(obj) is not dict:
            raise _Rejected(Rejection.NOT_A_MAP, f"top level is {type(obj).__name__}")

        # Version first: another version may have other fields.
        if "v" not in obj:
            raise _Rejected(Rejection.MISSING_FIELD, "v")
        version = obj["v"]
        if type(version) is not int:
            raise _Rejected(Rejection.WRONG_TYPE, f"v: {_short(version)}")
        if version != SCHEMA_VERSION:
            raise _Rejected(Rejection.UNKNOWN_VERSION, f"v={version}, expected {SCHEMA_VERSION}")
        keys = obj.keys()
        if keys != _REQUIRED_KEYS and keys != _ALLOWED_KEYS:  # fast path: two set compares
            missing = _REQUIRED_KEYS - keys
            if missing:
                raise _Rejected(Rejection.MISSING_FIELD, ",".join(sorted(missing)))
            unknown = keys - _ALLOWED_KEYS
            raise _Rejected(Rejection.UNKNOWN_FIELD, _short(sorted(map(repr, unknown))))

        sid = obj["sid"]
        if type(sid) is not str:
            raise _Rejected(Rejection.WRONG_TYPE, f"sid: {_short(sid)}")
        if sid != self._sid:
            raise _Rejected(Rejection.WRONG_SESSION, f"sid={_short(sid)}")
        role = obj["role"]
        if type(role) is not str:
            raise _Rejected(Rejection.WRONG_TYPE, f"role: {_short(role)}")
        if role != self._role:
            raise _Rejected(Rejection.WRONG_ROLE, f"role={_short(role)}, expected {self._role}")
        mode = obj["mode"]
        if type(mode) is not str:
            raise _Rejected(Rejection.WRONG_TYPE, f"mode: {_short(mode)}")
        if mode not in MODES:
            raise _Rejected(Rejection.BAD_MODE, f"mode={_short(mode)}")

        seq = obj["seq"]
        if type(seq) is not int:
            raise _Rejected(Rejection.WRONG_TYPE, f"seq: {_short(seq)}")
        if not 0 <= seq <= MAX_SEQ:
            raise _Rejected(Rejection.OUT_OF_BOUNDS, f"seq={seq}")
        inc = obj["inc"]
        if type(inc) is not int:
            raise _Rejected(Rejection.WRONG_TYPE, f"inc: {_short(inc)}")
        if not 1 <= inc <= MAX_SEQ:
            raise _Rejected(Rejection.OUT_OF_BOUNDS, f"inc={inc}")
        t = self._time(obj, "t")
        ts = self._time(obj, "ts")

        rows = []
        for key, bound in self._vector_bounds:
            vec = obj[key]
            # Fast path inline (six vectors at 500 Hz); _vector_rejection explains a failure.
            if type(vec) is tuple and len(vec) == 3:
                a, b, c = vec
                if (
                    (type(a) is float or type(a) is int)
                    and (type(b) is float or type(b) is int)
                    and (type(c) is float or type(c) is int)
                    and math.hypot(a, b, c) <= bound  # False for NaN and inf too
                ):
                    rows.append(vec)
                    continue
            raise self._vector_rejection(key, vec, bound)
        extra = self._extra(obj["x"]) if "x" in obj else _EMPTY_EXTRA

        self._admit(seq, inc, t, now_wall_s)
        p, zeta, vel, omega, f, tau = (tuple(map(float, row)) for row in rows)
        msg = StateMessage(sid, role, seq, t, ts, p, zeta, vel, omega, f, tau, mode, extra, inc)
        if type(data) is bytes:
            self._learn(msg, data)
        return msg

    def _admit(self, seq: int, inc: int, t: float, now_wall_s: float | None) -> None:
        """The checks against the receiver's state (clock, incarnation, seq window); on
        success the message is taken into the seq window."""
        now = time.time() if now_wall_s is None else now_wall_s
        if t > now + self._max_future_s:
            raise _Rejected(
                Rejection.FUTURE_TIMESTAMP, f"t={t:.3f} is {t - now:.3f} s ahead of the receiver"
            )
        # Order last: a malformed message is reported as malformed even when also stale.
        if not self._accept_any_inc and inc != self._expected_inc:
            raise _Rejected(Rejection.OTHER_INCARNATION, f"inc={inc}, live is {self._expected_inc}")
        verdict = self._window.judge(seq, t, now)
        if verdict is not None:
            reason = Rejection.STALE_SEQ if verdict == "stale" else Rejection.SEQ_JUMP
            raise _Rejected(reason, self._window.detail(seq, t))
        self._window.accept(seq, t, now)

    def _learn(self, msg: StateMessage, data: bytes) -> None:
        """Keep the layout of an accepted message if ``data`` is its canonical form, so that
        the next messages of that shape take :meth:`_decode_fixed`."""
        shape = extra_shape(msg.extra.items())
        key = (msg.mode, shape)
        layout = self._by_shape.get(key)
        if layout is None:
            if len(self._by_shape) >= _MAX_LAYOUTS:
                self._by_shape.clear()
                self._by_size.clear()
            layout = self._by_shape[key] = WireLayout.compile(msg.sid, msg.role, msg.mode, shape)
        numbers: list[float | int] = [msg.seq, msg.inc, msg.t, msg.ts]
        for vec in (msg.p, msg.zeta, msg.vel, msg.omega, msg.f, msg.tau):
            numbers += vec
        for value in msg.extra.values():
            numbers += value if isinstance(value, tuple) else (value,)
        if layout.pack(numbers) == data:
            self._by_size[layout.size] = layout

    def _decode_fixed(
        self, layout: WireLayout, numbers: tuple[float | int, ...], now_wall_s: float | None
    ) -> StateMessage | None:
        """A message of a learned layout: the same checks as :meth:`_decode_full`, on the
        numbers only (the layout fixes everything else). Returns None where the full decoder
        must decide (a number out of its range: it names the reason)."""
        # the layout reads seq and inc as ints (uint 64), t and ts as floats: no conversion
        seq, inc, t, ts = cast(tuple[int, int, float, float], numbers[:N_HEAD])
        (p0, p1, p2, z0, z1, z2, v0, v1, v2, w0, w1, w2, f0, f1, f2, u0, u1, u2) = cast(
            tuple[float, ...], numbers[N_HEAD : N_HEAD + N_VECTORS]
        )
        b = self._bounds
        hypot = math.hypot
        if not (
            seq <= MAX_SEQ
            and 1 <= inc <= MAX_SEQ
            and 0.0 <= t < math.inf
            and 0.0 <= ts < math.inf
            and hypot(p0, p1, p2) <= b.position_m  # False for NaN and inf too
            and hypot(z0, z1, z2) <= b.rotation_rad
            and hypot(v0, v1, v2) <= b.speed_mps
            and hypot(w0, w1, w2) <= b.angular_speed_radps
            and hypot(f0, f1, f2) <= b.force_n
            and hypot(u0, u1, u2) <= b.torque_nm
        ):
            return None
        extra: Extra = _EMPTY_EXTRA
        if layout.extra:
            # |each| <= limit follows from the norm; a larger norm goes to the full check
            if not math.hypot(*numbers[N_HEAD + N_VECTORS :]) <= b.extra_abs:
                return None
            extra = MappingProxyType(layout.extra_values(numbers))
        self._admit(seq, inc, t, now_wall_s)
        return StateMessage(
            layout.sid, layout.role, seq, t, ts,
            (p0, p1, p2), (z0, z1, z2), (v0, v1, v2), (w0, w1, w2), (f0, f1, f2), (u0, u1, u2),
            layout.mode, extra, inc,
        )  # fmt: skip

    @staticmethod
    def _time(obj: dict[str, object], key: str) -> float:
        value = obj[key]
        if not _is_number(value):
            raise _Rejected(Rejection.WRONG_TYPE, f"{key}: {_short(value)}")
        assert isinstance(value, int | float)  # for mypy; _is_number checked the exact type
        if not math.isfinite(value):
            raise _Rejected(Rejection.NOT_FINITE, f"{key}={value}")
        if value < 0:
            raise _Rejected(Rejection.OUT_OF_BOUNDS, f"{key}={value} < 0")
        return float(value)

    @staticmethod
    def _vector_rejection(key: str, vec: object, bound: float) -> _Rejected:
        """Why ``vec`` failed the fast check in :meth:`_decode`."""
        if type(vec) is not tuple:
            return _Rejected(Rejection.WRONG_TYPE, f"{key}: {_short(vec)}")
        if len(vec) != 3:
            return _Rejected(Rejection.WRONG_LENGTH, f"{key}: {len(vec)} values, expected 3")
        if not all(_is_number(e) for e in vec):
            return _Rejected(Rejection.WRONG_TYPE, f"{key}: {_short(vec)}")
        if not all(math.isfinite(e) for e in vec):
            return _Rejected(Rejection.NOT_FINITE, f"{key}: {_short(vec)}")
        return _Rejected(Rejection.OUT_OF_BOUNDS, f"|{key}|={math.hypot(*vec):.6g} > {bound:g}")

    def _extra(self, x: object) -> Extra:
        if type(x) is not dict:
            raise _Rejected(Rejection.WRONG_TYPE, f"x: {_short(x)}")
        if len(x) > MAX_EXTRA_ENTRIES:
            raise _Rejected(
                Rejection.WRONG_LENGTH, f"x: {len(x)} entries, allowed <= {MAX_EXTRA_ENTRIES}"
            )
        limit = self._bounds.extra_abs
        out: dict[str, float | tuple[float, ...]] = {}
        for key, value in x.items():
            if type(key) is not str:
                raise _Rejected(Rejection.WRONG_TYPE, f"x key: {_short(key)}")
            if not 1 <= len(key) <= MAX_EXTRA_KEY_LEN:
                raise _Rejected(Rejection.OUT_OF_BOUNDS, f"x key of {len(key)} chars")
            if type(value) is tuple:
                if len(value) > MAX_EXTRA_LIST_LEN:
                    raise _Rejected(
                        Rejection.WRONG_LENGTH,
                        f"x[{key!r}]: {len(value)} values, allowed <= {MAX_EXTRA_LIST_LEN}",
                    )
                for e in value:
                    # Chained comparison is False for NaN and ±inf: one test per number.
                    if not ((type(e) is float or type(e) is int) and -limit <= e <= limit):
                        raise self._extra_rejection(key, e, limit)
                out[key] = tuple(map(float, value))
            elif (type(value) is float or type(value) is int) and -limit <= value <= limit:
                out[key] = float(value)
            else:
                raise self._extra_rejection(key, value, limit)
        return MappingProxyType(out)

    @staticmethod
    def _extra_rejection(key: str, value: object, limit: float) -> _Rejected:
        """Why ``value`` (a number of ``x``) failed the fast check in :meth:`_extra`."""
        if not _is_number(value):
            return _Rejected(Rejection.WRONG_TYPE, f"x[{key!r}]: {_short(value)}")
        assert isinstance(value, int | float)  # for mypy; _is_number checked the exact type
        if not math.isfinite(value):
            return _Rejected(Rejection.NOT_FINITE, f"x[{key!r}]={value}")
        return _Rejected(Rejection.OUT_OF_BOUNDS, f"|x[{key!r}]|={abs(value):g} > {limit:g}")


def peer_of(role: Role) -> Role:
    """The other side of the bilateral pair."""
    return "slave" if role == "master" else "master"
