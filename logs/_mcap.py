"""A small, fast MCAP writer: chunked (zstd/lz4), message indexes, summary with offsets.

``mcap.writer.Writer.add_message`` costs ~9 µs per message in Python; this writer appends the
message record to a ``bytearray`` and one index entry (~1 µs) and reuses ``mcap.records`` for
every other record, so the file layout is the one the reference writer produces. Offsets are
relative to where the writer started in ``stream``.
"""

from __future__ import annotations

import struct
import zlib
from typing import BinaryIO

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment, AttachmentIndex, Channel, ChunkIndex, DataEnd, Footer, Header, Metadata,
    MetadataIndex, Schema, Statistics, SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, seq, log, publish
_INDEX_HEADER = struct.Struct("<BQHI")  # opcode, record length, channel, records length
_CHUNK_HEADER = struct.Struct("<BQQQQII")  # opcode, length, start, end, size, crc, compression
COMPRESSIONS = ("zstd", "lz4", "none")


def _compressor(compression: str):
    if compression == "zstd":
        import zstandard

        # level 1: 1.7x faster than the default 3 on these chunks (~4 vs ~6.5 ms per MiB, about
        # 2.5 us per logged-at-100-Hz control tick), files ~2.5 % larger
        cctx = zstandard.ZstdCompressor(level=1)
        return cctx.compress
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress
    if compression == "none":
        return None
    raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")


def _record(rec) -> bytes:
    builder = RecordBuilder()
    rec.write(builder)
    return builder.end()


class McapWriter:
    """Write MCAP records to ``stream``; call :meth:`finish` once to write the summary."""

    def __init__(self, stream: BinaryIO, *, chunk_size: int = 1 << 20,
                 compression: str = "zstd", profile: str = "", library: str = "") -> None:
        self._stream = stream
        self._compress = _compressor(compression)
        self._compression = "" if compression == "none" else compression
        self._chunk_size = chunk_size
        self._pos = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._last_time: list[int] = [0]  # by channel id (ids start at 1)
        self._chunk = bytearray()
        self._committed = 0  # bytes of _chunk that belong to fully indexed records
        self._chunk_index: dict[int, list[int]] = {}  # channel -> [t0, off0, t1, off1, ...]
        self._chunk_messages = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._channel_counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._finished = False
        self._write(MAGIC + _record(Header(profile=profile, library=library)))

    # -- registration -------------------------------------------------------------------
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._chunk += _record(schema)
        self._committed = len(self._chunk)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, schema_id=schema_id,
                          message_encoding=message_encoding, metadata=dict(metadata or {}))
        self._channels.append(channel)
        self._last_time.append(0)
        self._chunk += _record(channel)
        self._committed = len(self._chunk)
        return channel.id

    # -- hot path -----------------------------------------------------------------------
    def add_message(self, channel_id: int, log_time: int, data: bytes) -> None:
        """Append one message (sequence 0, publish_time = log_time) to the open chunk.

        ``log_time`` never goes back on a channel (readers such as ``rerun mcap check`` want
        ordered chunks): a message older than its channel's last gets that last log_time.
        """
        last = self._last_time
        if log_time < last[channel_id]:
            log_time = last[channel_id]
        else:
            last[channel_id] = log_time
        chunk = self._chunk
        offset = len(chunk)
        if offset != self._committed:
            self._discard_uncommitted()
            offset = len(chunk)
        chunk += _MESSAGE_HEADER.pack(5, 22 + len(data), channel_id, 0, log_time, log_time) + data
        try:
            self._chunk_index[channel_id] += (log_time, offset)
        except KeyError:
            self._chunk_index[channel_id] = [log_time, offset]
        self._committed = offset = len(chunk)
        if offset > self._chunk_size:
            self.flush()

    def last_log_time(self, channel_id: int) -> int:
        """The log time of the channel's last message (0 before the first)."""
        return self._last_time[channel_id]

    def add_records(self, channel_id: int, log_times: np.ndarray, records: np.ndarray) -> None:
        """Append complete message records of one channel at once, row i of ``records``
        (uint8) at ``log_times[i]`` (int64 ns, non-decreasing, from ``last_log_time`` on): what
        :meth:`add_message` appends for each, built elsewhere (``_blocks.message_records``)."""
        rows, size = records.shape
        if rows == 0:
            return
        chunk = self._chunk
        if len(chunk) != self._committed:
            self._discard_uncommitted()
        entries = np.empty((rows, 2), np.int64)
        entries[:, 0] = log_times
        entries[:, 1] = np.arange(len(chunk), len(chunk) + rows * size, size)
        self._last_time[channel_id] = int(log_times[-1])
        chunk += records.data
        self._chunk_index.setdefault(channel_id, []).extend(entries.ravel().tolist())
        self._committed = offset = len(chunk)
        if offset > self._chunk_size:
            self.flush()

    def _discard_uncommitted(self) -> None:
        """Drop what an interrupted append left past the last complete, indexed record (its
        bytes and any index entries at or past it), so that a retried write is not there twice
        and no index entry points into the records that follow."""
        committed = self._committed
        del self._chunk[committed:]
        for flat in self._chunk_index.values():
            del flat[len(flat) & ~1:]  # an interrupt may have left half an entry
            while flat and flat[-1] >= committed:
                del flat[-2:]

    # -- records outside chunks -----------------------------------------------------------
    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        rec = _record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(rec), name=name))
        self._write(rec)

    def add_attachment(self, name: str, media_type: str, data: bytes,
                       log_time: int = 0, create_time: int = 0) -> None:
        rec = _record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                 media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=self._pos, length=len(rec), log_time=log_time, create_time=create_time,
            data_size=len(data), name=name, media_type=media_type))
        self._write(rec)

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and flush the stream."""
        self._finalize_chunk()
        flush = getattr(self._stream, "flush", None)
        if flush is not None:
            flush()

    def finish(self) -> None:
        """Write the last chunk, data end, summary, footer and closing magic (once)."""
        if self._finished:
            return
        self._finished = True
        self._finalize_chunk()
        self._write(_record(DataEnd(data_section_crc=0)))
        summary_start = self._pos
        summary = bytearray()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list) -> None:
            if not records:
                return
            start = len(summary)
            for rec in records:
                summary.extend(_record(rec))
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=len(summary) - start))

        stats = Statistics(
            message_count=self._message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_time or 0, message_end_time=self._end_time,
            channel_message_counts=dict(self._channel_counts))
        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + len(summary)
        for off in offsets:
            summary.extend(_record(off))
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        footer = _record(Footer(summary_start=summary_start,
                                summary_offset_start=summary_offset_start, summary_crc=crc))
        self._write(bytes(summary) + footer + MAGIC)
        flush = getattr(self._stream, "flush", None)
        if flush is not None:
            flush()

    # -- internals ------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def _finalize_chunk(self) -> None:
        self._discard_uncommitted()
        committed = self._committed
        indexes = [(channel_id, np.array(flat, np.int64).reshape(-1, 2))  # (log time, offset) rows
                   for channel_id, flat in self._chunk_index.items() if flat]
        if not indexes:
            return  # schemas/channels only: keep them for the next chunk
        start = min(int(entries[:, 0].min()) for _, entries in indexes)
        end = max(int(entries[:, 0].max()) for _, entries in indexes)
        # the Chunk record (`mcap.records.Chunk.write`'s bytes) and its message indexes, built
        # from views of the open chunk: one copy of the data, into the record
        compression = self._compression.encode()
        index_offsets: dict[int, int] = {}
        with memoryview(self._chunk)[:committed] as raw:
            data = raw if self._compress is None else self._compress(raw)
            head = _CHUNK_HEADER.pack(Opcode.CHUNK, 40 + len(compression) + len(data), start, end,
                                      committed, zlib.crc32(raw), len(compression))
            head += compression + struct.pack("<Q", len(data))
            chunk_offset = self._pos
            chunk_length = len(head) + len(data)
            parts = [head, data]
            position = chunk_offset + chunk_length
            for channel_id, entries in indexes:
                if np.any(entries[1:, 0] < entries[:-1, 0]):
                    entries = entries[np.argsort(entries[:, 0], kind="stable")]
                n = entries.size
                parts.append(_INDEX_HEADER.pack(Opcode.MESSAGE_INDEX, 6 + 8 * n, channel_id, 8 * n)
                             + entries.astype("<u8").tobytes())
                index_offsets[channel_id] = position
                position += len(parts[-1])
            blob = b"".join(parts)
            compressed_size = len(data)
        chunk_index = ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
            chunk_length=chunk_length, message_index_offsets=index_offsets,
            message_index_length=len(blob) - chunk_length, compression=self._compression,
            compressed_size=compressed_size, uncompressed_size=committed)
        # An interrupt (Ctrl-C) between these lines loses this chunk or leaves it unindexed,
        # but can neither write it twice nor index a chunk that is not in the file.
        self._chunk = bytearray()
        self._committed = 0
        self._chunk_index = {}
        self._write(blob)
        self._chunk_indexes.append(chunk_index)
        for channel_id, entries in indexes:
            count = len(entries)
            self._channel_counts[channel_id] = self._channel_counts.get(channel_id, 0) + count
            self._message_count += count
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)
