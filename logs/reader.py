"""Read a recording back into NumPy arrays, one :class:`Topic` per channel.

The file is scanned record by record (no index needed), so a file cut short by a crash still
yields every complete chunk before the cut; ``Recording.truncated`` says so and a
:class:`RecordingTruncatedWarning` is issued. Messages are decoded with
``mcap-protobuf-support`` from the schemas embedded in the file, so topics written by any
protobuf writer stack the same way.
"""

from __future__ import annotations

import io
import itertools
import os
import struct
import warnings
import zlib
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Metadata, Schema
from mcap_protobuf.decoder import DecoderFactory

from . import _wire

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")


class RecordingError(ValueError):
    """A recording that cannot be read; the message names the path and the problem."""


class RecordingTruncatedWarning(UserWarning):
    """The file ends early (crash or copy cut short); what was complete has been read."""


@dataclass
class Topic:
    """One channel's messages stacked over time.

    ``fields``: numeric fields, scalars as ``(n,)``, repeated ones as ``(n, k)`` (a list of
    arrays if ``k`` varies). ``names``: repeated string fields (the first message's list).
    ``strings``: scalar string fields, ``(n,)`` str arrays. ``messages``: the decoded messages
    of schemas with nested messages (e.g. ``foxglove.SceneUpdate``); ``/world/transforms`` is
    stacked as ``translation`` ``(n, k, 3)`` and ``rotation`` ``(n, k, 4)`` (x, y, z, w) with
    ``names["child_frame_id"]``.
    """

    topic: str
    schema: str
    log_time: np.ndarray
    fields: dict[str, Any] = field(default_factory=dict)
    names: dict[str, list[str]] = field(default_factory=dict)
    strings: dict[str, np.ndarray] = field(default_factory=dict)
    messages: list[Any] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.log_time)

    def __getitem__(self, key: str) -> Any:
        for group in (self.fields, self.strings, self.names):
            if key in group:
                return group[key]
        raise KeyError(f"{self.topic} has no field {key!r}")

    def __contains__(self, key: str) -> bool:
        return key in self.fields or key in self.strings or key in self.names


@dataclass
class Recording:
    """A whole recording: topics, the ``run`` metadata, other metadata, attachments."""

    path: str | None
    topics: dict[str, Topic]
    run: dict[str, str]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    truncated: bool = False
    problems: list[str] = field(default_factory=list)
    library: str = ""

    @property
    def model_xml(self) -> str | None:
        data = self.attachments.get("model.xml")
        return None if data is None else data.decode()

    def __getitem__(self, topic: str) -> Topic:
        try:
            return self.topics[topic]
        except KeyError:
            raise KeyError(f"{self.path or 'recording'} has no topic {topic!r}; "
                           f"topics: {sorted(self.topics)}") from None

    def __contains__(self, topic: str) -> bool:
        return topic in self.topics


def read_recording(path: str | os.PathLike | bytes | io.IOBase, *,
                   strict: bool = False, topics: Collection[str] | None = None) -> Recording:
    """Read a recording from a path, raw bytes or a binary stream.

    ``strict=True`` raises :class:`RecordingError` on a truncated file instead of warning.
    ``topics``: decode only these (``None``: all); the others are absent from ``.topics``.
    Decoding is most of the reading time (≈ 37 s for a 330-MB ``exo-baseline`` recording,
    of which ``/world/transforms`` alone ≈ 10 s).
    """
    label, data = _load(path)
    scan = _Scan(label, data, None if topics is None else frozenset(topics))
    scan.run()
    if scan.truncated:
        msg = f"{label}: truncated ({scan.problems[-1]}); read {scan.chunks} complete chunks"
        if strict:
            raise RecordingError(msg)
        warnings.warn(msg, RecordingTruncatedWarning, stacklevel=2)
    topics = {}
    factory = DecoderFactory()
    for channel_id, channel in scan.channels.items():
        if channel_id not in scan.messages or channel_id in scan.skipped:
            continue
        times, payloads = scan.messages[channel_id]
        schema = scan.schemas.get(channel.schema_id)
        try:
            decoder = factory.decoder_for(channel.message_encoding, schema)
        except Exception as exc:  # noqa: BLE001 - a bad schema must not hide the other topics
            decoder = None
            scan.problems.append(f"{channel.topic}: cannot build a decoder ({exc})")
        topics[channel.topic] = _stack(channel.topic, schema, decoder, times, payloads,
                                       scan.problems)
    return Recording(path=label if isinstance(path, (str, os.PathLike)) else None,
                     topics=topics, run=scan.metadata.get("run", {}), metadata=scan.metadata,
                     attachments=scan.attachments, truncated=scan.truncated,
                     problems=scan.problems, library=scan.library)


def _load(path: Any) -> tuple[str, bytes]:
    if isinstance(path, (bytes, bytearray, memoryview)):
        return "<bytes>", bytes(path)
    if isinstance(path, io.IOBase) or hasattr(path, "read"):
        return getattr(path, "name", "<stream>"), path.read()
    label = os.fspath(path)
    try:
        with open(label, "rb") as f:
            return label, f.read()
    except FileNotFoundError:
        raise RecordingError(f"{label}: no such file") from None
    except IsADirectoryError:
        raise RecordingError(f"{label}: is a directory, not an MCAP file") from None
    except OSError as exc:
        raise RecordingError(f"{label}: cannot read ({exc.strerror or exc})") from None


class _Scan:
    """Walk the records of an MCAP byte string, collecting what the reader needs."""

    def __init__(self, label: str, data: bytes, topics: frozenset[str] | None = None) -> None:
        self.label = label
        self.data = memoryview(data)
        self.topics = topics  # the topics whose messages are kept; None: all
        # channel ids of the other topics; their chunked messages are kept, dropped at decoding
        self.skipped: set[int] = set()
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: dict[int, tuple[list[int], list[bytes]]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.problems: list[str] = []
        self.truncated = False
        self.chunks = 0
        self.library = ""

    def run(self) -> None:
        data = self.data
        if len(data) == 0:
            raise RecordingError(f"{self.label}: empty file, not an MCAP recording")
        if bytes(data[:8]) != MAGIC:
            raise RecordingError(f"{self.label}: not an MCAP file (no MCAP magic at the start)")
        complete = False
        for opcode, body in self._records(data, 8, top_level=True):
            if opcode == Opcode.FOOTER:
                complete = True
                break
            self._handle(opcode, body)
        if not complete and not self.truncated:
            self._truncate(len(data), "no footer")
        if complete and bytes(data[-8:]) != MAGIC:
            self._truncate(len(data), "no closing magic after the footer")

    def _truncate(self, offset: int, why: str) -> None:
        self.truncated = True
        self.problems.append(f"{why} at byte {offset}")

    def _records(self, data: memoryview, pos: int,
                 top_level: bool = False) -> Iterator[tuple[int, memoryview]]:
        end = len(data)
        while pos < end:
            if pos + 9 > end:
                if top_level:
                    self._truncate(pos, "record header cut off")
                return
            opcode, length = _RECORD_HEAD.unpack_from(data, pos)
            if pos + 9 + length > end:
                if top_level:
                    self._truncate(pos, f"record (opcode {opcode:#x}) cut off")
                else:
                    self.problems.append(f"chunk record overruns the chunk at {pos}")
                return
            yield opcode, data[pos + 9:pos + 9 + length]
            pos += 9 + length

    def _handle(self, opcode: int, body: memoryview) -> None:
        if opcode == Opcode.MESSAGE:
            channel_id, _, log_time, _ = _MESSAGE_HEAD.unpack_from(body)
            if channel_id in self.skipped:
                return
            slot = self.messages.get(channel_id)
            if slot is None:
                slot = self.messages[channel_id] = ([], [])
            slot[0].append(log_time)
            slot[1].append(bytes(body[22:]))
        elif opcode == Opcode.CHUNK:
            self._chunk(body)
        elif opcode == Opcode.SCHEMA:
            schema = Schema.read(_stream(body))
            self.schemas.setdefault(schema.id, schema)
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(_stream(body))
            self.channels.setdefault(channel.id, channel)
            if self.topics is not None and channel.topic not in self.topics:
                self.skipped.add(channel.id)
        elif opcode == Opcode.METADATA:
            meta = Metadata.read(_stream(body))
            self.metadata[meta.name] = dict(meta.metadata)
        elif opcode == Opcode.ATTACHMENT:
            att = Attachment.read(_stream(body))
            self.attachments[att.name] = bytes(att.data)
        elif opcode == Opcode.HEADER:
            (n,) = struct.unpack_from("<I", body, 0)
            (m,) = struct.unpack_from("<I", body, 4 + n)
            self.library = bytes(body[8 + n:8 + n + m]).decode(errors="replace")

    def _chunk(self, body: memoryview) -> None:
        _, _, size, crc = _CHUNK_HEAD.unpack_from(body)
        (n,) = struct.unpack_from("<I", body, 28)
        compression = bytes(body[32:32 + n]).decode()
        (length,) = struct.unpack_from("<Q", body, 32 + n)
        payload = body[40 + n:40 + n + length]
        try:
            if compression == "zstd":
                import zstandard

                raw = zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
            elif compression == "lz4":
                import lz4.frame

                raw = lz4.frame.decompress(bytes(payload))
            elif compression == "":
                raw = bytes(payload)
            else:
                self.problems.append(f"chunk with unknown compression {compression!r} skipped")
                return
        except Exception as exc:  # noqa: BLE001 - corrupt chunk: say so, keep the rest
            self.problems.append(f"corrupt {compression} chunk skipped ({exc})")
            return
        if crc and zlib.crc32(raw) != crc:
            self.problems.append("chunk CRC mismatch, chunk skipped")
            return
        self.chunks += 1
        view, messages, pos, end = memoryview(raw), self.messages, 0, len(raw)
        while pos + 9 <= end:
            opcode, length = _RECORD_HEAD.unpack_from(raw, pos)
            stop = pos + 9 + length
            if stop > end:
                self.problems.append(f"chunk record overruns the chunk at {pos}")
                return
            if opcode == Opcode.MESSAGE:  # the hot path, inlined
                channel_id, _, log_time, _ = _MESSAGE_HEAD.unpack_from(raw, pos + 9)
                slot = messages.get(channel_id)
                if slot is None:
                    slot = messages[channel_id] = ([], [])
                slot[0].append(log_time)
                slot[1].append(raw[pos + 31:stop])
            else:
                self._handle(opcode, view[pos + 9:stop])
            pos = stop


def _stream(body: memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(bytes(body)))


def _stack(topic: str, schema: Schema | None, decoder: Any, times: list[int],
           payloads: list[bytes], problems: list[str]) -> Topic:
    order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
    log_time = np.asarray(times, dtype=np.int64)[order] / 1e9
    name = schema.name if schema is not None else ""
    out = Topic(topic=topic, schema=name, log_time=log_time)
    if decoder is None:
        out.messages = [payloads[i] for i in order]
        return out
    try:
        first = decoder(payloads[order[0]]) if len(order) else None
        if first is not None and _stack_fixed_layout(out, first, [payloads[i] for i in order]):
            return out
        parse = type(first).FromString if first is not None else decoder
        msgs = [parse(payloads[i]) for i in order]
    except Exception as exc:  # noqa: BLE001
        problems.append(f"{topic}: messages do not decode as {name} ({exc})")
        out.messages = [payloads[i] for i in order]
        return out
    if name == "foxglove.FrameTransforms":
        _stack_transforms(out, msgs)
        return out
    desc = msgs[0].DESCRIPTOR if msgs else None
    if desc is None or any(f.message_type is not None for f in desc.fields):
        out.messages = msgs
        return out
    for f in desc.fields:
        repeated = _is_repeated(f)
        values = [getattr(m, f.name) for m in msgs]
        if f.type == f.TYPE_STRING:
            if repeated:
                first = out.names[f.name] = list(values[0])
                if any(v != first for v in values):
                    problems.append(f"{topic}: {f.name} changes between messages; "
                                    "names hold the first message's list")
            else:
                out.strings[f.name] = np.asarray(values, dtype=str)
        elif f.type == f.TYPE_BYTES:
            out.messages = msgs
        elif repeated:
            lengths = {len(v) for v in values}
            if len(lengths) == 1:
                k = lengths.pop()
                flat = np.fromiter(itertools.chain.from_iterable(values), dtype=_dtype(f),
                                   count=len(values) * k)
                out.fields[f.name] = flat.reshape(len(values), k)
            else:
                out.fields[f.name] = [np.asarray(v, dtype=_dtype(f)) for v in values]
        else:
            out.fields[f.name] = np.asarray(values, dtype=_dtype(f))
    return out


def _stack_fixed_layout(out: Topic, first: Any, payloads: list[bytes]) -> bool:
    """Stack ``payloads`` into ``out`` with NumPy when they share one byte layout; False if not.

    The recorder writes most topics as doubles and packed doubles behind the same tags, lengths
    and names in every message (``Recorder``'s packed encoders), so each double sits at one
    offset in every payload. Where that holds (equal lengths, only double, packed-double and
    string fields, and every byte that is not a double the same in all payloads), the doubles
    are read at those offsets: the values protobuf's per-message decode gives, without it.
    """
    desc = first.DESCRIPTOR
    size = len(payloads[0])
    if (any(f.message_type is not None for f in desc.fields)
            or any(len(p) != size for p in payloads)):
        return False
    data, pos = payloads[0], 0
    doubles: dict[str, tuple[int, int]] = {}  # field -> (offset, count); count -1: a scalar
    value_mask = np.zeros(size, dtype=bool)
    while pos < size:
        key, pos = _wire.read_varint(data, pos)
        f = desc.fields_by_number.get(key >> 3)
        wire = key & 7
        if f is None or f.name in doubles:
            return False
        repeated = _is_repeated(f)
        if wire == _wire.WIRE_I64 and f.type == f.TYPE_DOUBLE and not repeated:
            doubles[f.name] = (pos, -1)
            value_mask[pos:pos + 8] = True
            pos += 8
        elif wire == _wire.WIRE_LEN:
            length, pos = _wire.read_varint(data, pos)
            if f.type == f.TYPE_DOUBLE and repeated and length % 8 == 0:
                doubles[f.name] = (pos, length // 8)
                value_mask[pos:pos + length] = True
            elif f.type != f.TYPE_STRING:
                return False
            pos += length
        else:
            return False
    if pos != size:
        return False
    n = len(payloads)
    rows = np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(n, size)
    template = rows[:, ~value_mask]
    if not (template == template[0]).all():  # tags, lengths and names differ somewhere
        return False
    for f in desc.fields:
        if f.type == f.TYPE_STRING:
            value = getattr(first, f.name)
            if _is_repeated(f):
                out.names[f.name] = list(value)
            else:
                out.strings[f.name] = np.asarray([value] * n, dtype=str)
        elif f.name in doubles:
            offset, count = doubles[f.name]
            width = 8 if count < 0 else 8 * count
            values = np.ascontiguousarray(rows[:, offset:offset + width]).view("<f8")
            out.fields[f.name] = values.reshape(n) if count < 0 else values.reshape(n, count)
        elif _is_repeated(f):  # absent from every payload: empty
            out.fields[f.name] = np.zeros((n, 0), dtype=_dtype(f))
        else:
            out.fields[f.name] = np.zeros(n, dtype=_dtype(f))
    return True


def _is_repeated(f: Any) -> bool:
    flag = getattr(f, "is_repeated", None)
    if flag is not None:
        return bool(flag)
    return f.label == f.LABEL_REPEATED


def _dtype(f: Any) -> Any:
    if f.type in (f.TYPE_DOUBLE, f.TYPE_FLOAT):
        return np.float64
    if f.type == f.TYPE_BOOL:
        return np.bool_
    if f.type in (f.TYPE_UINT32, f.TYPE_UINT64, f.TYPE_FIXED32, f.TYPE_FIXED64):
        return np.uint64
    return np.int64


def _stack_transforms(out: Topic, msgs: list[Any]) -> None:
    names = [tf.child_frame_id for tf in msgs[0].transforms] if msgs else []
    out.names["child_frame_id"] = names
    out.strings["parent_frame_id"] = np.asarray(
        [tf.parent_frame_id for tf in msgs[0].transforms] if msgs else [], dtype=str)
    k = len(names)
    if any([tf.child_frame_id for tf in m.transforms] != names for m in msgs):
        out.messages = msgs
        return
    flat = [c for m in msgs for tf in m.transforms
            for v, q in ((tf.translation, tf.rotation),)
            for c in (v.x, v.y, v.z, q.x, q.y, q.z, q.w)]
    poses = np.asarray(flat, dtype=np.float64).reshape(len(msgs), k, 7)
    out.fields["translation"] = poses[:, :, :3].copy()
    out.fields["rotation"] = poses[:, :, 3:].copy()
