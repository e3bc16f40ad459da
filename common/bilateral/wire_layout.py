"""Precompiled fixed byte layouts of state messages: one ``struct`` call to write or read one.

A state message of a given shape (session, role, mode, and the names and lengths of its extra
fields) always has the same bytes except for its numbers, when it is written canonically:
keys in the order of :data:`TOP_KEYS`, every float as msgpack float 64 (``0xcb``), ``seq`` and
``inc`` as uint 64 (``0xcf``), the shortest msgpack headers for strings, arrays and maps. That
is valid msgpack, which any decoder reads. A :class:`WireLayout` compiles such a shape into one
big-endian ``struct`` format that alternates a constant byte run and a number,
``s d s d ... s d s``: writing is one ``pack`` of the interleaved constants and numbers;
reading checks every constant byte at once (the message as one integer, masked, compared with
the layout's) and unpacks the numbers alone (the constant runs read as pad bytes).
Bytes that do not match a layout are left to the full decoder in
:mod:`common.bilateral.messages`, which also decides every rejection.

Pure: standard library and msgpack only.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from itertools import chain
from operator import itemgetter
from typing import Any

import msgpack

VECTOR_KEYS = ("p", "zeta", "vel", "omega", "f", "tau")
# canonical order of the top-level map; "x" (extra fields) last, when there is any
TOP_KEYS = ("v", "sid", "role", "mode", "seq", "inc", "t", "ts", *VECTOR_KEYS)
N_HEAD = 4  # numbers before the vectors: seq, inc, t, ts
N_VECTORS = 3 * len(VECTOR_KEYS)

_FLOAT = b"\xcb"  # msgpack float 64 marker; its 8 big-endian bytes follow
_UINT64 = b"\xcf"  # msgpack uint 64 marker

# shape of the extra fields: (name, n) per entry, n = -1 for a scalar, else the list length
ExtraShape = tuple[tuple[str, int], ...]


def _packed(obj: object) -> bytes:
    return bytes(msgpack.packb(obj, use_bin_type=True))


def _array_header(n: int) -> bytes:
    return bytes([0x90 | n]) if n < 16 else b"\xdc" + n.to_bytes(2, "big")


def _map_header(n: int) -> bytes:
    return bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big")


def is_list(value: object) -> bool:
    """Whether an extra field's value is a list of numbers (not one number)."""
    return hasattr(value, "__len__") and not isinstance(value, str | bytes)


def extra_shape(extra: Iterable[tuple[str, object]]) -> ExtraShape:
    """The shape of extra fields given as (name, float or sequence of floats) items."""
    return tuple((k, len(v) if is_list(v) else -1) for k, v in extra)  # type: ignore[arg-type]


@dataclass(frozen=True)
class WireLayout:
    """The compiled layout of one message shape (see the module docstring).

    ``consts`` are the constant byte runs (one more than the numbers), ``kinds`` each number's
    struct code (``Q`` or ``d``), ``packer`` the struct of the whole message; numbers are
    ``seq, inc, t, ts``, the six vectors' 18 values, then the extra fields' values in
    ``extra`` order.
    """

    sid: str
    role: str
    mode: str
    extra: ExtraShape
    consts: tuple[bytes, ...]
    kinds: str
    packer: struct.Struct

    @staticmethod
    def compile(sid: str, role: str, mode: str, extra: ExtraShape) -> WireLayout:
        """The layout of messages of this session, role, mode and extra shape."""
        consts: list[bytes] = []
        kinds: list[str] = []
        run = bytearray(_map_header(len(TOP_KEYS) + (1 if extra else 0)))
        run += _packed("v") + _packed(2) + _packed("sid") + _packed(sid)
        run += _packed("role") + _packed(role) + _packed("mode") + _packed(mode)

        def number(kind: str) -> None:
            run.extend(_UINT64 if kind == "Q" else _FLOAT)
            consts.append(bytes(run))
            kinds.append(kind)
            run.clear()

        for key, kind in (("seq", "Q"), ("inc", "Q"), ("t", "d"), ("ts", "d")):
            run += _packed(key)
            number(kind)
        for key in VECTOR_KEYS:
            run += _packed(key) + _array_header(3)
            for _ in range(3):
                number("d")
        if extra:
            run += _packed("x") + _map_header(len(extra))
            for key, n in extra:
                run += _packed(key)
                if n < 0:
                    number("d")
                    continue
                run += _array_header(n)
                for _ in range(n):
                    number("d")
        consts.append(bytes(run))
        fmt = ">" + "".join(f"{len(c)}s{k}" for c, k in zip(consts, kinds, strict=False))
        fmt += f"{len(consts[-1])}s"
        return WireLayout(sid, role, mode, extra, tuple(consts), "".join(kinds), struct.Struct(fmt))

    @property
    def size(self) -> int:
        """Bytes of every message of this layout."""
        return self.packer.size

    def pack(self, numbers: Sequence[float | int]) -> bytes:
        """The message bytes of these numbers (raises ``struct.error`` on a wrong type)."""
        if len(numbers) != len(self.consts) - 1:
            raise struct.error(f"{len(numbers)} numbers for a layout of {len(self.consts) - 1}")
        args: list[object] = list(self._interleaved)
        args[1::2] = numbers
        return self.packer.pack(*args)

    @cached_property
    def _interleaved(self) -> tuple[bytes | None, ...]:
        """The packer's arguments with the numbers left out: ``c0, _, c1, _, ..., c_n``."""
        return tuple(chain.from_iterable((c, None) for c in self.consts))[:-1]

    def unpack(self, data: bytes | bytearray | memoryview) -> tuple[float | int, ...] | None:
        """The numbers of ``data`` if it is a message of this layout, else None."""
        if len(data) != self.packer.size:
            return None
        # every constant byte at once: the message as one integer, the numbers masked out
        mask, constants = self._constant_bits
        if int.from_bytes(data, "big") & mask != constants:
            return None
        return self._reader.unpack(data)

    @cached_property
    def _reader(self) -> struct.Struct:
        """The numbers alone: the constant runs read as pad bytes."""
        runs = zip(self.consts[:-1], self.kinds, strict=True)
        fmt = "".join(f"{len(c)}x{k}" for c, k in runs)
        return struct.Struct(f">{fmt}{len(self.consts[-1])}x")

    @cached_property
    def _constant_bits(self) -> tuple[int, int]:
        """(mask, value): ``int.from_bytes(message) & mask == value`` for this layout's
        constants; the mask is zero over the numbers."""
        mask = bytearray()
        for const in self.consts[:-1]:
            mask += b"\xff" * len(const) + bytes(8)
        mask += b"\xff" * len(self.consts[-1])
        template = b"".join(c + bytes(8) for c in self.consts[:-1]) + self.consts[-1]
        m = int.from_bytes(mask, "big")
        return m, int.from_bytes(template, "big") & m

    def extra_values(
        self, numbers: tuple[float | int, ...]
    ) -> dict[str, float | tuple[float, ...]]:
        """The extra fields of a message's numbers (as :meth:`unpack` returns them): a float
        for a number, a tuple of floats for a list."""
        keys, read = self._extra_reader
        return dict(zip(keys, read(numbers), strict=True))

    @cached_property
    def _extra_reader(self) -> tuple[tuple[str, ...], Callable[[tuple[float | int, ...]], Any]]:
        """The extra fields' names, and a function of the numbers giving their values (one
        ``itemgetter`` of an index per number and a slice per list)."""
        places: list[int | slice] = []
        i = N_HEAD + N_VECTORS
        for _, n in self.extra:
            places.append(i if n < 0 else slice(i, i + n))
            i += 1 if n < 0 else n
        keys = tuple(key for key, _ in self.extra)
        if not places:
            return keys, lambda numbers: ()
        get = itemgetter(*places)
        if len(places) == 1:  # an itemgetter of one item returns it bare
            return keys, lambda numbers: (get(numbers),)
        return keys, get
