"""Protobuf wire-format encoding of the recording's messages, by hand.

Building a message object and calling ``SerializeToString`` costs ~8 µs for an 18-muscle
``MuscleState``; concatenating pre-encoded tags, cached name lists and ``ndarray.tobytes()``
costs ~2 µs. The output parses with the generated classes in :mod:`.schemas` (tests check every
message type field by field). Scalars are always written, zeros included (valid proto3).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

WIRE_VARINT, WIRE_I64, WIRE_LEN = 0, 1, 2
_F8 = np.dtype("<f8")


def varint(value: int) -> bytes:
    """Unsigned varint; negative ints as 64-bit two's complement (int32/int64 semantics)."""
    if value < 0:
        value += 1 << 64
    if value < 0x80:
        return bytes((value,))
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def read_varint(data: bytes, pos: int) -> tuple[int, int]:
    """The unsigned varint at ``data[pos:]`` and the position after it (`varint`'s inverse)."""
    value = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, pos
        shift += 7


def tag(field: int, wire: int) -> bytes:
    return varint((field << 3) | wire)


def length_delimited(field: int, payload: bytes) -> bytes:
    return tag(field, WIRE_LEN) + varint(len(payload)) + payload


def string(field: int, value: str) -> bytes:
    return length_delimited(field, value.encode())


def strings(field: int, values: Sequence[str]) -> bytes:
    """A repeated string field."""
    return b"".join(string(field, str(v)) for v in values)


def double(field: int, value: float) -> bytes:
    return tag(field, WIRE_I64) + struct.pack("<d", value)


def packed_doubles(field: int, values) -> bytes:
    """A packed repeated double field (empty: nothing)."""
    raw = np.asarray(values, dtype=_F8).tobytes()
    if not raw:
        return b""
    return tag(field, WIRE_LEN) + varint(len(raw)) + raw


class DoublesHeader:
    """Per-field cache of ``tag + length`` for packed doubles of a given count."""

    __slots__ = ("_tag", "_cache")

    def __init__(self, field: int) -> None:
        self._tag = tag(field, WIRE_LEN)
        self._cache: dict[int, bytes] = {}

    def encode(self, values, count: int = -1, label: str = "values") -> bytes:
        """Encoded field; with ``count`` >= 0, raise ValueError unless there are that many."""
        raw = np.asarray(values, dtype=_F8).tobytes()
        n = len(raw)
        if count >= 0 and n != 8 * count:
            raise ValueError(f"{label}: {n // 8} values for {count} names")
        if not n:
            return b""
        head = self._cache.get(n)
        if head is None:
            head = self._cache[n] = self._tag + varint(n)
        return head + raw


class NamesCache:
    """Encoded repeated-string field for the last few name lists seen (names rarely change)."""

    __slots__ = ("_field", "_last", "_last_bytes", "_last_len", "_cache")

    def __init__(self, field: int) -> None:
        self._field = field
        self._last: object = None
        self._last_bytes = b""
        self._last_len = 0
        self._cache: dict[tuple[str, ...], tuple[bytes, int]] = {}

    def encode(self, names: Sequence[str]) -> tuple[bytes, int]:
        """(encoded field, number of names)."""
        if names is self._last:  # only tuples are remembered by identity (immutable)
            return self._last_bytes, self._last_len
        key = tuple(names)
        hit = self._cache.get(key)
        if hit is None:
            if len(self._cache) > 64:
                self._cache.clear()
            hit = self._cache[key] = (strings(self._field, key), len(key))
        if type(names) is tuple:
            self._last = names
            self._last_bytes, self._last_len = hit
        return hit
