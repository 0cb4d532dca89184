"""Checks of MCAP files shared by the recorder and log-tool tests (made with the mcap library's records), and
synthetic fleet traffic on either wire for them."""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import msgspec
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader

from zentrack.schemas.columnar import COLUMNAR_KINDS, join_ids
from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.messages import (
    AccelerationCommand,
    CommandBatch,
    Odometry,
    OdometryBatch,
    ReferenceBatch,
    ReferencePosture,
)
from zentrack.services.runtime.columnar import encode as encode_columns

FOOTER_AND_MAGIC = 29 + 8


def summary_start(raw: bytes) -> int:
    """The Footer's summary_start (the footer record is the last 29 bytes before the magic)."""
    return int(struct.unpack_from("<Q", raw[-FOOTER_AND_MAGIC:], 9)[0])


def assert_message_indexes_point_at_messages(path: Path) -> None:
    """Every chunk index is the library's own serialisation, and every message index entry is a message."""
    raw = path.read_bytes()
    with path.open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None and summary.statistics is not None
    indexed = 0
    for chunk_index in summary.chunk_indexes:
        builder = RecordBuilder()
        chunk_index.write(builder)
        assert builder.end() in raw[summary_start(raw) :]
        start = chunk_index.chunk_start_offset
        chunk = Chunk.read(ReadDataStream(io.BytesIO(raw[start + 9 : start + chunk_index.chunk_length])))
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        index_bytes = 0
        for channel_id, offset in chunk_index.message_index_offsets.items():
            opcode, length = struct.unpack_from("<BQ", raw, offset)
            assert opcode == 0x07
            index = MessageIndex.read(ReadDataStream(io.BytesIO(raw[offset + 9 : offset + 9 + length])))
            assert index.channel_id == channel_id
            index_bytes += 9 + length
            for log_time, at in index.records:
                op, _, channel, _, message_log_time, _ = struct.unpack_from("<BQHIQQ", data, at)
                assert (op, channel, message_log_time) == (0x05, channel_id, log_time)
                indexed += 1
        assert index_bytes == chunk_index.message_index_length
    assert indexed == summary.statistics.message_count


def assert_summary_crc(raw: bytes) -> None:
    """The Footer's summary CRC: over the summary section and the footer's fields before the CRC."""
    footer = len(raw) - FOOTER_AND_MAGIC
    start, _, crc = struct.unpack_from("<QQI", raw, footer + 9)
    assert crc == zlib.crc32(raw[start : footer + 1 + 8 + 8 + 8])


def assert_valid_mcap(path: Path) -> None:
    """Complete (footer, summary CRC), every chunk CRC-clean, and indexed."""
    with path.open("rb") as handle:
        records = list(StreamReader(handle, validate_crcs=True).records)
    assert type(records[0]).__name__ == "Header" and type(records[-1]).__name__ == "Footer"
    assert_summary_crc(path.read_bytes())
    assert_message_indexes_point_at_messages(path)


# -- synthetic fleet traffic, on either wire ----------------------------------------

Item = tuple[int, str, bytes]
"""What the recorder's Zenoh callback queues: receive time (ns), key, payload."""

KINDS = ("reference", "odom", "cmd")
BATCH_TYPES: dict[str, type[msgspec.Struct]] = {"odom": OdometryBatch, "reference": ReferenceBatch, "cmd": CommandBatch}
SENDERS = {"odom": "robot-sim", "reference": "planner", "cmd": "controller"}
ENCODE = msgspec.json.Encoder().encode


def step_messages(fleet: FleetConfig, k: int, *, stamp: float) -> dict[str, list[msgspec.Struct]]:
    """Every robot's reference, odometry and command of step ``k``, values that differ by robot and step."""
    out: dict[str, list[msgspec.Struct]] = {kind: [] for kind in KINDS}
    for i, robot in enumerate(fleet.robots):
        rid, t = robot.id, 0.02 * k
        out["reference"].append(ReferencePosture(robot_id=rid, seq=k, stamp=stamp, x=t, y=robot.y0, theta=0.01 * i,
                                                 v=1.0, omega=0.05 * i))  # fmt: skip
        out["odom"].append(Odometry(robot_id=rid, seq=k, stamp=stamp, x=t - 0.1 * i, y=robot.y0 + 0.3,
                                    theta=0.1 + 0.002 * k, v=0.9, omega=0.0))  # fmt: skip
        out["cmd"].append(AccelerationCommand(robot_id=rid, seq=k, stamp=stamp, linear_accel=0.1 * i,
                                              angular_accel=-0.2))  # fmt: skip
    return out


def columnar_batch(kind: str, messages: list[msgspec.Struct], sender: str | None = None) -> bytes:
    """``messages`` of one kind as one columnar batch (schemas/columnar.py) from its usual sender."""
    columns = COLUMNAR_KINDS[kind]
    ids = [m.robot_id for m in messages]  # type: ignore[attr-defined]
    seq = np.array([m.seq for m in messages], dtype=np.int64)  # type: ignore[attr-defined]
    values = tuple(np.array([getattr(m, f) for m in messages], dtype=float) for f in columns.fields)
    return encode_columns(columns, sender or SENDERS[kind], join_ids(ids), seq, values)


def json_batch(kind: str, messages: list[msgspec.Struct], sender: str | None = None) -> bytes:
    """``messages`` of one kind as one JSON batch: what recordings made before the columnar batch was the only
    batch wire hold (the log readers still read them)."""
    return ENCODE(BATCH_TYPES[kind](sender=sender or SENDERS[kind], items=messages))  # type: ignore[call-arg]


def wire_items(fleet: str, kind: str, messages: list[msgspec.Struct], at: int, *, batched: bool) -> list[Item]:
    """``messages`` of one kind as the recorder receives them: one columnar batch, or one payload per robot, from
    ``at`` ns."""
    if batched:
        return [(at, f"zentrack/{fleet}/@batch/{kind}/{SENDERS[kind]}", columnar_batch(kind, messages))]
    return [(at + i, f"zentrack/{fleet}/{m.robot_id}/{kind}", ENCODE(m)) for i, m in enumerate(messages)]  # type: ignore[attr-defined]


def traffic(fleet: FleetConfig, clock: str, wire: dict[str, bool], steps: int = 12) -> list[Item]:
    """``steps`` control steps with the orders a network produces: reference or odometry first, a step overtaken
    by the next one, a resent odometry; ``wire`` says which robots talk in columnar batches (the others, per
    robot)."""
    start = 1_700_000_000_000_000_000
    items: list[Item] = []
    steps_messages = [
        step_messages(fleet, k, stamp=0.02 * k if clock == "lockstep" else 1.7e9 + 0.02 * k) for k in range(steps)
    ]
    order: list[tuple[int, str]] = []
    for k in range(steps):
        kinds = ("odom", "reference", "cmd") if k % 3 == 0 else KINDS  # odometry first, or its reference
        order += [(k, kind) for kind in kinds]
    order[12:15], order[15:18] = order[15:18], order[12:15]  # step 5 arrives before step 4
    order.insert(6, (1, "odom"))  # step 1's odometry resent after its step was paired (before step 2, as lockstep)
    at = start
    for k, kind in order:
        messages = steps_messages[k][kind]
        batched = [m for m in messages if wire[m.robot_id]]  # type: ignore[attr-defined]
        single = [m for m in messages if not wire[m.robot_id]]  # type: ignore[attr-defined]
        if batched:
            items += wire_items(fleet.name, kind, batched, at, batched=True)
        items += wire_items(fleet.name, kind, single, at + 1000, batched=False)
        at += 1_000_000
    return items


def as_json_batch_recording(
    data: bytes, *, kind_spelling: dict[str, str] | None = None, before: int | None = None
) -> bytes:
    """A recording as one made before the columnar batch was zentrack's only batch wire: ``data`` rewritten with
    the mcap library, every columnar batch channel a JSON one (``zentrack.OdometryBatch``, ... with their JSON
    Schemas) holding the JSON batch of the same content, every other record as it is (with ``before``, only the
    batches received before that time: a sender restarted from JSON onto columnar batches, a channel of each on
    its key). ``kind_spelling`` renames the channels' ``kind`` metadata (older versions spelled some kinds
    otherwise), which no reader may go by."""
    from mcap.writer import CompressionType, Writer

    from zentrack.schemas.topics import BATCH_TOPIC_BY_KIND
    from zentrack.services.logs.layout import topic_schema
    from zentrack.services.runtime import columnar

    spelling = kind_spelling or {}
    out = io.BytesIO()
    writer = Writer(out, compression=CompressionType.ZSTD)
    writer.start()
    reader = make_reader(io.BytesIO(data))
    schemas: dict[tuple[str, str, bytes], int] = {}
    channels: dict[tuple[int, bool], int] = {}

    def schema_id(name: str, encoding: str, body: bytes) -> int:
        if (name, encoding, body) not in schemas:
            schemas[name, encoding, body] = writer.register_schema(name, encoding, body)
        return schemas[name, encoding, body]

    for schema, channel, message in reader.iter_messages(log_time_order=False):
        metadata = dict(channel.metadata)
        kind = metadata.get("kind", "")
        cdr = channel.message_encoding == columnar.MESSAGE_ENCODING and (before is None or message.log_time < before)
        if (channel.id, cdr) not in channels:
            if "kind" in metadata:
                metadata["kind"] = spelling.get(kind, kind)
            if cdr:
                metadata.pop("wire", None)
                topic = BATCH_TOPIC_BY_KIND[kind]
                sid = schema_id(topic.schema_name, "jsonschema", topic_schema(topic))
                channels[channel.id, cdr] = writer.register_channel(channel.topic, "json", sid, metadata)
            else:
                assert schema is not None
                sid = schema_id(schema.name, schema.encoding, schema.data)
                channels[channel.id, cdr] = writer.register_channel(
                    channel.topic, channel.message_encoding, sid, metadata
                )
        body = message.data
        if cdr:
            step = columnar.decode(COLUMNAR_KINDS[kind], body)
            body = json_batch(kind, step.messages(), step.sender)
        writer.add_message(channels[channel.id, cdr], message.log_time, body, message.publish_time, message.sequence)
    for record in make_reader(io.BytesIO(data)).iter_metadata():
        writer.add_metadata(record.name, dict(record.metadata))
    writer.finish()  # type: ignore[no-untyped-call]
    return out.getvalue()
