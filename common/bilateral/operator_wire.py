"""Wire schema of live teleoperation: the operator's input and the force feedback to the operator.

Two msgpack maps, versioned separately from the state messages
(``v`` = :data:`OPERATOR_SCHEMA_VERSION`).

**Input**, ``teleop/<sid>/operator/input``, put by an operator device process (``kind`` =
``"operator_input"``), at any rate (the master samples and holds the newest one at its control
rate):

========  ==================================================================  ======
key       meaning                                                             unit
========  ==================================================================  ======
``v``     schema version, int, = 1
``kind``  ``"operator_input"``
``sid``   session id, 1..64 chars of ``[A-Za-z0-9_-]``
``src``   name of the input source (device), 1..32 chars of ``[A-Za-z0-9_-]``
``inc``   sender incarnation, int in [1, 2**63 - 1], random per process start
``seq``   int >= 0, strictly increasing per incarnation
``t``     sender wall time (``time.time()``)                                  s
``f``     [3] operator force on the master, master body frame                N
``tau``   [3] operator torque on the master, master body frame               N m
========  ==================================================================  ======

The master body frame is its camera frame (OpenCV axes: x right, y down, z forward, i.e. along
the optical axis towards the target), see :mod:`common.math.geometry`.

**Feedback**, ``teleop/<sid>/operator/feedback``, put by the master every control period
(``kind`` = ``"operator_feedback"``):

==========  ===============================================================  ======
key         meaning                                                          unit
==========  ===============================================================  ======
``v``       schema version, int, = 1
``kind``    ``"operator_feedback"``
``sid``     session id
``seq``     int >= 0, one per master tick
``t``       master wall time when the tick's control was computed            s
``ts``      master simulated time of the tick                                s
``f``       [3] coupling force on the master this tick (what the operator    N
            should feel; the reflected environment force), body frame
``tau``     [3] coupling torque on the master, body frame                    N m
``f_op``    [3] operator force the master applied this tick, body frame      N
``tau_op``  [3] operator torque the master applied this tick, body frame     N m
``mode``    ``"engaged"`` | ``"hold"`` | ``"align"``
``alpha``   coupling gain of the supervisor, in [0, 1]
``op``      operator input state: ``"no_input"`` | ``"live"`` | ``"fading"``
            | ``"deadman"``
``d_s2m``   measured slave->master delay of the newest slave state, or nil   s
``d_m2s``   master->slave delay the slave measured (carried in its newest     s
            state), or nil
``gap``     ``‖p_com - p_cos‖`` (master estimate vs newest slave state),      m
            or nil
==========  ===============================================================  ======

:class:`OperatorInputDecoder` validates every input payload and never raises: a bad one is counted
under an :class:`InputRejection` reason and dropped. :func:`decode_feedback` (for device drivers)
returns None on a bad payload. Pure: msgpack and the standard library only.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

import msgpack

OPERATOR_SCHEMA_VERSION: Final = 1
INPUT_KIND: Final = "operator_input"
FEEDBACK_KIND: Final = "operator_feedback"
MAX_INPUT_BYTES: Final = 512
MAX_FEEDBACK_BYTES: Final = 1024
MAX_SEQ: Final = 2**63 - 1
# absurd magnitudes (the config's own bounds of f_op/tau_op): rejected, not clamped
ABSURD_FORCE_N: Final = 1e4
ABSURD_TORQUE_NM: Final = 1e3
OP_STATES: Final = ("no_input", "live", "fading", "deadman")
_MODES: Final = frozenset({"engaged", "hold", "align"})
_SID_RE: Final = re.compile(r"[A-Za-z0-9_-]{1,64}")
_SRC_RE: Final = re.compile(r"[A-Za-z0-9_-]{1,32}")
_INPUT_KEYS: Final = frozenset({"v", "kind", "sid", "src", "inc", "seq", "t", "f", "tau"})
_FEEDBACK_KEYS: Final = frozenset(
    {"v", "kind", "sid", "seq", "t", "ts", "f", "tau", "f_op", "tau_op", "mode", "alpha", "op"}
    | {"d_s2m", "d_m2s", "gap"}
)

Vec3 = tuple[float, float, float]


class InputRejection(StrEnum):
    """Why an operator input payload was dropped (the keys of the rejection counts)."""

    NOT_MSGPACK = "not_msgpack"
    TOO_LARGE = "too_large"
    NOT_A_MAP = "not_a_map"
    BAD_VERSION = "bad_version"
    BAD_SCHEMA = "bad_schema"  # wrong kind, missing or unknown keys, wrong types or lengths
    WRONG_SID = "wrong_sid"
    WRONG_SOURCE = "wrong_source"
    NOT_FINITE = "not_finite"
    OUT_OF_BOUNDS = "out_of_bounds"
    STALE = "stale"  # sender time older than max_age_s
    FUTURE = "future"  # sender time ahead of the receiver by more than max_future_s
    STALE_SEQ = "stale_seq"  # replayed or out of order


@dataclass(frozen=True, slots=True)
class OperatorInputMessage:
    """One operator wrench sample (units and frame in the module table)."""

    sid: str
    src: str
    inc: int
    seq: int
    t: float
    f: Vec3
    tau: Vec3


@dataclass(frozen=True, slots=True)
class OperatorFeedback:
    """One master tick's feedback to the operator (units and frame in the module table)."""

    sid: str
    seq: int
    t: float
    ts: float
    f: Vec3
    tau: Vec3
    f_op: Vec3
    tau_op: Vec3
    mode: str
    alpha: float
    op: str
    d_s2m: float | None
    gap: float | None
    d_m2s: float | None = None


def _vec(values: Sequence[float]) -> list[float]:
    out = [float(x) for x in values]
    if len(out) != 3:
        raise ValueError(f"expected 3 numbers, got {len(out)}")
    return out


def encode_input(msg: OperatorInputMessage) -> bytes:
    """msgpack bytes of an input sample (structure is the receiver's to check)."""
    wire = {
        "v": OPERATOR_SCHEMA_VERSION,
        "kind": INPUT_KIND,
        "sid": msg.sid,
        "src": msg.src,
        "inc": int(msg.inc),
        "seq": int(msg.seq),
        "t": float(msg.t),
        "f": _vec(msg.f),
        "tau": _vec(msg.tau),
    }
    return bytes(msgpack.packb(wire, use_bin_type=True))


def encode_feedback(fb: OperatorFeedback) -> bytes:
    wire = {
        "v": OPERATOR_SCHEMA_VERSION,
        "kind": FEEDBACK_KIND,
        "sid": fb.sid,
        "seq": int(fb.seq),
        "t": float(fb.t),
        "ts": float(fb.ts),
        "f": _vec(fb.f),
        "tau": _vec(fb.tau),
        "f_op": _vec(fb.f_op),
        "tau_op": _vec(fb.tau_op),
        "mode": fb.mode,
        "alpha": float(fb.alpha),
        "op": fb.op,
        "d_s2m": None if fb.d_s2m is None else float(fb.d_s2m),
        "d_m2s": None if fb.d_m2s is None else float(fb.d_m2s),
        "gap": None if fb.gap is None else float(fb.gap),
    }
    return bytes(msgpack.packb(wire, use_bin_type=True))


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _vector3(x: object) -> Vec3 | None:
    if not isinstance(x, list) or len(x) != 3 or not all(_is_num(e) for e in x):
        return None
    return (float(x[0]), float(x[1]), float(x[2]))


def _unpack(payload: object, max_bytes: int) -> tuple[object, InputRejection | None]:
    if not isinstance(payload, bytes | bytearray | memoryview):
        return None, InputRejection.NOT_MSGPACK
    if len(payload) > max_bytes:
        return None, InputRejection.TOO_LARGE
    try:
        data = msgpack.unpackb(
            bytes(payload), raw=False, strict_map_key=True, max_array_len=32, max_map_len=32
        )
    except Exception:  # whatever the bytes are: msgpack raises many kinds
        return None, InputRejection.NOT_MSGPACK
    return data, None


class OperatorInputDecoder:
    """Validates operator input payloads for one session; never raises.

    ``source``: accept only messages whose ``src`` equals it (``"any"``: every source).
    ``max_age_s``/``max_future_s``: a sample whose sender time ``t`` is older than
    ``max_age_s`` or ahead of the receiver's wall clock by more than ``max_future_s`` (s) is
    dropped (``stale``/``future``). Order: within one incarnation ``seq`` must increase; a
    sample of another incarnation (a restarted operator process) is accepted if its ``t`` is
    newer than the newest accepted one, so no single message can lock the input out for longer
    than ``max_future_s``.
    """

    def __init__(
        self, sid: str, source: str = "any", max_age_s: float = 0.3, max_future_s: float = 0.25
    ) -> None:
        self.sid = sid
        self.source = source
        self.max_age_s = max_age_s
        self.max_future_s = max_future_s
        self.accepted = 0
        self.rejections: dict[str, int] = {}
        self.last_rejection: tuple[str, str] | None = None
        self._last: tuple[int, int, float] | None = None  # inc, seq, t of the newest accepted

    @property
    def rejected_total(self) -> int:
        return sum(self.rejections.values())

    def _reject(self, reason: InputRejection, detail: str) -> None:
        self.rejections[reason.value] = self.rejections.get(reason.value, 0) + 1
        self.last_rejection = (reason.value, detail[:60])

    def decode(self, payload: object, now_wall_s: float) -> OperatorInputMessage | None:
        """The valid, fresh, in-order sample in ``payload`` (at receiver wall time
        ``now_wall_s``, s), or None (counted under its reason)."""
        try:
            return self._decode(payload, now_wall_s)
        except Exception as exc:  # pragma: no cover - a bug here must not stop the loop
            self._reject(InputRejection.BAD_SCHEMA, f"{type(exc).__name__}: {exc}")
            return None

    def _decode(self, payload: object, now: float) -> OperatorInputMessage | None:
        data, why = _unpack(payload, MAX_INPUT_BYTES)
        if why is not None:
            self._reject(why, "payload")
            return None
        if not isinstance(data, dict):
            self._reject(InputRejection.NOT_A_MAP, type(data).__name__)
            return None
        if data.get("v") != OPERATOR_SCHEMA_VERSION or not _is_int(data.get("v")):
            self._reject(InputRejection.BAD_VERSION, repr(data.get("v")))
            return None
        keys = set(data)
        if keys != _INPUT_KEYS or data["kind"] != INPUT_KIND:
            self._reject(InputRejection.BAD_SCHEMA, f"keys {sorted(map(str, keys))[:9]}")
            return None
        sid, src, inc, seq, t = data["sid"], data["src"], data["inc"], data["seq"], data["t"]
        f, tau = _vector3(data["f"]), _vector3(data["tau"])
        if (
            not isinstance(sid, str)
            or not isinstance(src, str)
            or _SRC_RE.fullmatch(src) is None
            or not (_is_int(inc) and 1 <= inc <= MAX_SEQ)
            or not (_is_int(seq) and 0 <= seq <= MAX_SEQ)
            or not _is_num(t)
            or f is None
            or tau is None
        ):
            self._reject(InputRejection.BAD_SCHEMA, "field types")
            return None
        if sid != self.sid:
            self._reject(InputRejection.WRONG_SID, sid)
            return None
        if self.source != "any" and src != self.source:
            self._reject(InputRejection.WRONG_SOURCE, src)
            return None
        if not all(math.isfinite(x) for x in (float(t), *f, *tau)):
            self._reject(InputRejection.NOT_FINITE, "t/f/tau")
            return None
        if max(map(abs, f)) > ABSURD_FORCE_N or max(map(abs, tau)) > ABSURD_TORQUE_NM:
            self._reject(InputRejection.OUT_OF_BOUNDS, f"f={f} tau={tau}")
            return None
        t = float(t)
        if t < now - self.max_age_s:
            self._reject(InputRejection.STALE, f"age {now - t:.3f} s")
            return None
        if t > now + self.max_future_s:
            self._reject(InputRejection.FUTURE, f"ahead {t - now:.3f} s")
            return None
        last = self._last
        if last is not None:
            last_inc, last_seq, last_t = last
            if (inc == last_inc and seq <= last_seq) or (inc != last_inc and t <= last_t):
                self._reject(InputRejection.STALE_SEQ, f"inc {inc} seq {seq}")
                return None
        self._last = (inc, seq, t)
        self.accepted += 1
        return OperatorInputMessage(sid, src, inc, seq, t, f, tau)


def decode_feedback(payload: object, sid: str | None = None) -> OperatorFeedback | None:
    """The feedback in ``payload`` (of session ``sid`` if given), or None if it is not one."""
    try:
        data, why = _unpack(payload, MAX_FEEDBACK_BYTES)
        if why is not None or not isinstance(data, dict) or set(data) != _FEEDBACK_KEYS:
            return None
        if data["v"] != OPERATOR_SCHEMA_VERSION or data["kind"] != FEEDBACK_KIND:
            return None
        if not isinstance(data["sid"], str) or (sid is not None and data["sid"] != sid):
            return None
        vecs = [_vector3(data[k]) for k in ("f", "tau", "f_op", "tau_op")]
        scalars = [data[k] for k in ("t", "ts", "alpha")]
        optional = [data[k] for k in ("d_s2m", "gap", "d_m2s")]
        if (
            any(v is None or not all(map(math.isfinite, v)) for v in vecs)
            or not all(_is_num(x) and math.isfinite(x) for x in scalars)
            or not all(x is None or (_is_num(x) and math.isfinite(x)) for x in optional)
            or not _is_int(data["seq"])
            or data["mode"] not in _MODES
            or data["op"] not in OP_STATES
        ):
            return None
        f, tau, f_op, tau_op = (v for v in vecs if v is not None)
        return OperatorFeedback(
            sid=data["sid"],
            seq=data["seq"],
            t=float(data["t"]),
            ts=float(data["ts"]),
            f=f,
            tau=tau,
            f_op=f_op,
            tau_op=tau_op,
            mode=data["mode"],
            alpha=float(data["alpha"]),
            op=data["op"],
            d_s2m=None if optional[0] is None else float(optional[0]),
            gap=None if optional[1] is None else float(optional[1]),
            d_m2s=None if optional[2] is None else float(optional[2]),
        )
    except Exception:  # a driver's loop must not die on a bad sample
        return None
