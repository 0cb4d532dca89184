"""Recovery: a recording cut short (e.g. by a SIGKILL) rewritten as a complete, indexed MCAP file."""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from .errors import LogError
from .layout import DEFAULT_CHUNK_SIZE, library_name
from .magic import read_head, refuse_unless_mcap


@dataclass
class Recovery:
    """What ``recover`` found in a file and wrote to the new one."""

    messages: int = 0
    channels: int = 0
    schemas: int = 0
    chunks: int = 0
    metadata: int = 0
    complete: bool = False  # the source had its footer: nothing was cut
    dropped_bytes: int = 0
    stopped_by: str = ""
    per_topic: dict[str, int] = field(default_factory=dict)


def _read_record(opcode: int, body: bytes) -> Any:
    stream = ReadDataStream(io.BytesIO(body))
    readers: dict[int, Any] = {
        Opcode.HEADER: Header.read,
        Opcode.SCHEMA: Schema.read,
        Opcode.CHANNEL: Channel.read,
        Opcode.CHUNK: Chunk.read,
        Opcode.METADATA: Metadata.read,
        Opcode.DATA_END: DataEnd.read,
        Opcode.FOOTER: Footer.read,
    }
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    reader = readers.get(opcode)
    return None if reader is None else reader(stream)


def recover(source: Path, target: Path, *, chunk_size: int = DEFAULT_CHUNK_SIZE) -> Recovery:
    """Rewrite the readable part of ``source`` (e.g. cut by a SIGKILL) as a complete, indexed file.

    Records are read in order; reading stops at the first one that is cut
    short or does not parse (a chunk must decompress and match its CRC), and
    everything before it is kept. The new file is written by the ``mcap``
    library's ``Writer``.
    """
    result = Recovery()
    try:
        size = source.stat().st_size
        handle = source.open("rb")
    except OSError as exc:
        raise LogError(f"cannot read {source}: {exc.strerror}") from None
    with handle:
        refuse_unless_mcap(source, read_head(handle))
        handle.seek(len(MCAP0_MAGIC))
        header = Header(profile="", library=library_name())
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        metadata: list[Metadata] = []
        messages: list[Message] = []
        position = len(MCAP0_MAGIC)
        while True:
            head = handle.read(9)
            if len(head) < 9:
                result.stopped_by = "end of file" if not head else "a record cut short"
                break
            opcode, length = struct.unpack("<BQ", head)
            if length > size - position - 9:
                result.stopped_by = f"a {_opcode_name(opcode)} record cut short"
                break
            body = handle.read(length)
            try:
                record = _read_record(opcode, body)
                inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else None
            except Exception as exc:  # any damage ends the readable part
                result.stopped_by = f"an unreadable {_opcode_name(opcode)} record ({exc})"
                break
            position += 9 + length
            if isinstance(record, Header):
                header = record
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                metadata.append(record)
            elif isinstance(record, Message):
                messages.append(record)
            elif inner is not None:
                result.chunks += 1
                for item in inner:
                    if isinstance(item, Schema):
                        schemas[item.id] = item
                    elif isinstance(item, Channel):
                        channels[item.id] = item
                    elif isinstance(item, Message):
                        messages.append(item)
            elif isinstance(record, (DataEnd, Footer)):
                result.complete = True
                result.stopped_by = "the end of the data section"
                break
        result.dropped_bytes = 0 if result.complete else size - position

    target.parent.mkdir(parents=True, exist_ok=True)
    with target.open("wb") as out:
        writer = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile=header.profile, library=header.library)
        schema_ids = {0: 0}
        for old_id in sorted(schemas):
            s = schemas[old_id]
            schema_ids[old_id] = writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        channel_ids: dict[int, int] = {}
        for old_id in sorted(channels):
            c = channels[old_id]
            if c.schema_id not in schema_ids:
                continue  # its schema was lost: its messages cannot be read back
            channel_ids[old_id] = writer.register_channel(
                topic=c.topic, message_encoding=c.message_encoding, schema_id=schema_ids[c.schema_id],
                metadata=dict(c.metadata),
            )  # fmt: skip
        for m in metadata:
            writer.add_metadata(m.name, dict(m.metadata))
        for message in messages:
            new_id = channel_ids.get(message.channel_id)
            if new_id is None:
                continue
            writer.add_message(
                channel_id=new_id, log_time=message.log_time, data=message.data,
                publish_time=message.publish_time, sequence=message.sequence,
            )  # fmt: skip
            topic = channels[message.channel_id].topic
            result.per_topic[topic] = result.per_topic.get(topic, 0) + 1
            result.messages += 1
        writer.finish()  # type: ignore[no-untyped-call]
    result.channels = len(channel_ids)
    result.schemas = len(schemas)
    result.metadata = len(metadata)
    return result


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"unknown (opcode {opcode:#x})"
