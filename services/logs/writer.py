"""``LogWriter``: a fast chunked, zstd-compressed, indexed MCAP writer.

It writes the file with the ``mcap`` library's record types; only the two
records written once per message (Message, MessageIndex) and the ChunkIndex
are packed here directly, in the byte layout of the MCAP specification,
because the library's per-field writes cost more than the whole rest of the
recorder. Files are read back with the library's own readers (``reader``),
and ``recover`` rewrites a truncated file with the library's ``Writer``.
"""

from __future__ import annotations

import io
import os
import struct
import tempfile
import zlib
from array import array
from collections.abc import Mapping
from typing import IO, Any

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

from .errors import LogError
from .layout import DEFAULT_CHUNK_SIZE, MAX_CHANNELS, library_name

_COMPRESSION = "zstd"  # the chunks' compression, by its name in the MCAP specification
_COMPRESSION_NAME = _COMPRESSION.encode()
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MAX_TIME = (1 << 64) - 1


def _chunk_index(
    *, start: int, end: int, offset: int, length: int, index_offsets: bytes, index_length: int,
    compressed_size: int, uncompressed_size: int,
) -> bytes:  # fmt: skip
    """A ChunkIndex record, in the layout of ``mcap.records.ChunkIndex.write``.

    ``index_offsets`` is the packed map of channel id (uint16) to message index offset (uint64).
    """
    body = (
        struct.pack("<QQQQI", start, end, offset, length, len(index_offsets))
        + index_offsets
        + struct.pack("<QI", index_length, len(_COMPRESSION_NAME))
        + _COMPRESSION_NAME
        + struct.pack("<QQ", compressed_size, uncompressed_size)
    )
    return struct.pack("<BQ", Opcode.CHUNK_INDEX, len(body)) + body


def _record(record: Any) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return bytes(builder.end())  # type: ignore[no-untyped-call]


_HEADER_DTYPE = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"), ("bytes", "<u4")])
"""The fixed part of a MessageIndex record (15 bytes, unaligned: numpy packs it)."""
_OFFSET_DTYPE = np.dtype([("channel", "<u2"), ("offset", "<u8")])
"""One entry of a ChunkIndex's message index offsets (10 bytes)."""


CHUNK_INDEXES_IN_MEMORY = 1 << 20
"""Bytes of ChunkIndex records held in memory; beyond, they wait in a temporary file until ``finish``."""


class LogWriter:
    """A chunked, zstd-compressed, indexed MCAP writer built for sustained rates.

    Messages go into an open chunk in memory; a chunk is closed (compressed,
    written with its message indexes, and handed to the OS at once) when it
    reaches ``chunk_size`` bytes or when ``flush`` is called. So after
    ``flush`` everything written so far survives a SIGKILL of the process,
    and ``recover`` can rebuild the index of a file cut anywhere.

    Per message, ``add_message`` only appends the packed record and one
    (channel, log time, offset) entry; the message indexes of a chunk are
    built from those entries with numpy when it closes, however many
    channels the chunk has. (A writer thread for the compression was tried:
    on two cores it lost more to the GIL than it won, see docs/performance.md.)

    zstd level 1 by default: on the recorder's JSON it compresses twice as
    fast as level 3 *and* smaller (measured in docs/performance.md,
    *Recorder: derived rate*), the long runs of near-identical records
    being what its fast match finder is good at.
    """

    def __init__(
        self,
        stream: IO[bytes],
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression_level: int = 1,
        fsync: bool = False,
    ) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=compression_level)
        self._fsync = fsync
        self._position = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        # The summary lists every chunk, with where each channel's index is in it: some 10 kB a chunk for a
        # fleet of 1,000 robots (a status key each), about 1 MB a minute. It waits on disk, not in memory,
        # past the first MiB: the recorder's memory stays flat however long it runs.
        self._chunk_indexes = tempfile.SpooledTemporaryFile(max_size=CHUNK_INDEXES_IN_MEMORY)
        self._chunk_count = 0
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts = np.zeros(1 << 16, dtype=np.uint64)
        self._message_count = 0
        self._start_time = _MAX_TIME
        self._end_time = 0
        self._finished = False
        self._parts: list[bytes] = []
        self._entries = array("Q")  # channel id, log time, offset in the chunk: three per message
        self._size = 0

    def _write(self, data: bytes) -> int:
        offset = self._position
        self._stream.write(data)
        self._position += len(data)
        return offset

    def _flush_stream(self) -> None:
        self._stream.flush()
        if self._fsync:
            try:
                os.fsync(self._stream.fileno())
            except (OSError, io.UnsupportedOperation):
                pass

    def start(self, *, profile: str = "", library: str | None = None) -> None:
        self._write(MCAP0_MAGIC + _record(Header(profile=profile, library=library or library_name())))

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._write(_record(schema))
        return schema.id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str]) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            metadata=dict(metadata),
            schema_id=schema_id,
        )
        if channel.id > MAX_CHANNELS:
            raise LogError(f"an MCAP file holds at most {MAX_CHANNELS} channels")
        self._channels.append(channel)
        self._write(_record(channel))
        return channel.id

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        record = _record(Metadata(name=name, metadata=dict(data)))
        offset = self._write(record)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(record), name=name))

    def add_message(self, channel_id: int, log_time: int, publish_time: int, data: bytes, sequence: int = 0) -> None:
        """Append one message to the open chunk (the hot path: keep it short)."""
        size = self._size
        self._entries.extend((channel_id, log_time, size))
        self._parts += (_MESSAGE.pack(5, 22 + len(data), channel_id, sequence, log_time, publish_time), data)
        self._size = size = size + 31 + len(data)
        if size >= self._chunk_size:
            self.close_chunk()

    @property
    def channel_count(self) -> int:
        return len(self._channels)

    @property
    def message_count(self) -> int:
        return self._message_count + len(self._entries) // 3

    def close_chunk(self) -> None:
        """Close the open chunk: it is compressed and written, then its message indexes (one per channel in it)."""
        if not self._entries:
            return
        parts, entries = self._parts, self._entries
        self._parts, self._entries, self._size = [], array("Q"), 0
        self._write_chunk(parts, entries)

    def _write_chunk(self, parts: list[bytes], entry_array: array[int]) -> None:
        entries = np.frombuffer(entry_array, dtype=np.uint64).reshape(-1, 3)
        data = b"".join(parts)
        log_times = entries[:, 1]
        start, end = int(log_times.min()), int(log_times.max())
        compressed = self._compressor.compress(data)
        chunk = _record(
            Chunk(
                compression=_COMPRESSION,
                data=compressed,
                message_start_time=start,
                message_end_time=end,
                uncompressed_crc=zlib.crc32(data),
                uncompressed_size=len(data),
            )
        )
        chunk_offset = self._write(chunk)
        # Message indexes: the (log time, offset) entries grouped by channel (in order of arrival
        # within a channel), each group behind a 15-byte record header, laid out with numpy.
        order = np.argsort(entries[:, 0], kind="stable")
        grouped = entries[order]
        channels, first, counts = np.unique(grouped[:, 0], return_index=True, return_counts=True)
        n_channels, n_entries = len(channels), len(grouped)
        headers = np.zeros(n_channels, dtype=_HEADER_DTYPE)
        headers["opcode"] = Opcode.MESSAGE_INDEX
        headers["length"] = 6 + 16 * counts
        headers["channel"] = channels
        headers["bytes"] = 16 * counts
        header_at = 15 * np.arange(n_channels) + 16 * first  # where each record starts in the index block
        block = np.empty(15 * n_channels + 16 * n_entries, dtype=np.uint8)
        block[header_at[:, None] + np.arange(15)] = headers.view(np.uint8).reshape(n_channels, 15)
        group_of = np.repeat(np.arange(n_channels), counts)
        entry_at = 15 * (group_of + 1) + 16 * np.arange(n_entries)
        pairs = np.ascontiguousarray(grouped[:, 1:], dtype="<u8").view(np.uint8).reshape(n_entries, 16)
        block[entry_at[:, None] + np.arange(16)] = pairs
        index_start = self._write(block.tobytes())
        offsets = np.zeros(n_channels, dtype=_OFFSET_DTYPE)
        offsets["channel"] = channels
        offsets["offset"] = index_start + header_at
        self._chunk_indexes.write(
            _chunk_index(
                start=start, end=end, offset=chunk_offset, length=len(chunk), index_offsets=offsets.tobytes(),
                index_length=len(block), compressed_size=len(compressed), uncompressed_size=len(data),
            )
        )  # fmt: skip
        self._chunk_count += 1
        self._counts[channels] += counts.astype(np.uint64)
        self._message_count += n_entries
        self._start_time = min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        self._flush_stream()  # a closed chunk goes to the OS at once: a SIGKILL cannot take it back

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (fsync too, if asked)."""
        self.close_chunk()
        self._flush_stream()

    def _chunk_index_records(self) -> bytes:
        """Every ChunkIndex record written so far, in order (read back once, at ``finish``)."""
        self._chunk_indexes.seek(0)
        records = self._chunk_indexes.read()
        self._chunk_indexes.close()
        return records

    def finish(self) -> None:
        """Close the last chunk and write the summary section and footer (the file is then complete)."""
        if self._finished:
            return
        self.close_chunk()
        self._finished = True
        self._write(_record(DataEnd(data_section_crc=0)))
        summary_start = self._position
        groups: list[tuple[Opcode, bytes]] = [
            (Opcode.SCHEMA, b"".join(_record(s) for s in self._schemas)),
            (Opcode.CHANNEL, b"".join(_record(c) for c in self._channels)),
            (
                Opcode.STATISTICS,
                _record(
                    Statistics(
                        attachment_count=0,
                        channel_count=len(self._channels),
                        channel_message_counts={c.id: int(self._counts[c.id]) for c in self._channels},
                        chunk_count=self._chunk_count,
                        message_count=self._message_count,
                        message_end_time=self._end_time if self._message_count else 0,
                        message_start_time=self._start_time if self._message_count else 0,
                        metadata_count=len(self._metadata_indexes),
                        schema_count=len(self._schemas),
                    )
                ),
            ),
            (Opcode.CHUNK_INDEX, self._chunk_index_records()),
            (Opcode.METADATA_INDEX, b"".join(_record(i) for i in self._metadata_indexes)),
        ]
        summary = bytearray()
        offsets = []
        for opcode, body in groups:
            if body:
                offsets.append(
                    SummaryOffset(group_opcode=opcode, group_start=summary_start + len(summary),
                                  group_length=len(body))
                )  # fmt: skip
                summary += body
        summary_offset_start = summary_start + len(summary)
        for offset in offsets:
            summary += _record(offset)
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._write(bytes(summary))
        footer = Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc)
        self._write(_record(footer) + MCAP0_MAGIC)
        self._flush_stream()
