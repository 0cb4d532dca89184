"""MCAP files of fleet runs: the channel layout, a fast chunked writer, reading, recovery, Foxglove messages.

A recording of fleet ``<fleet>`` holds these channels (docs/logs.md); every
message is JSON (message encoding ``json``) with a ``jsonschema`` schema:

* ``zentrack/<fleet>/<robot>/<kind>`` (``zentrack.<Message>``): what was
  received on that Zenoh key, byte for byte;
* ``zentrack/<fleet>/@batch/<kind>/<sender>`` (``zentrack.<Kind>Batch``):
  the batches received on that key, byte for byte;
* ``zentrack/<fleet>/@rejected`` (``zentrack.RejectedPayload``): every
  payload that failed validation;
* ``/derived/<fleet>/<robot>/tf`` and ``.../reference_tf``
  (``foxglove.FrameTransform``): world → ``<robot>`` per odometry, world →
  ``<robot>/reference`` per reference received on the robot's keys;
* ``/derived/<fleet>/<robot>/errors`` (``zentrack.TrackingErrors``): (e_x,
  e_y, e_θ) of eq. 2, one per control step of odometry on the robot's key;
* ``/derived/<fleet>/tf`` and ``/derived/<fleet>/reference_tf``
  (``foxglove.FrameTransforms``): the same transforms, one message per
  odometry or reference batch;
* ``/derived/<fleet>/errors`` (``zentrack.TrackingErrorsBatch``): the errors
  of batched odometry, one message per step (per message completing it);
* ``/derived/<fleet>/paths`` (``foxglove.SceneUpdate``): reference paths as
  lines, robot markers.

The per-robot derived channels are those of robots that talk on per-robot
keys; a batch gets one derived message per batch (not one per robot), on the
fleet-level channels, so that a 1,000-robot fleet costs the recorder a few
hundred MCAP messages a second rather than hundreds of thousands.

Channel metadata says where a channel comes from (``source`` = ``zenoh``,
``derived`` or ``rejected``), and names its ``fleet``, ``robot_id`` (or, for
a batch, ``sender``) and ``kind``. A metadata record ``zentrack`` holds the
fleet file, the clock and the software version; ``zentrack.recording``
(written when the recorder stops) its counters.

``LogWriter`` writes the file with the ``mcap`` library's record types; only
the two records written once per message (Message, MessageIndex) are packed
here directly, in the byte layout of the MCAP specification, because the
library's per-field writes cost more than the whole rest of the recorder.
Files are read back with the library's own readers, and ``recover`` rewrites
a truncated file with the library's ``Writer``.
"""

from __future__ import annotations

import io
import json
import math
import os
import struct
import zlib
from array import array
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from functools import cache
from importlib import metadata as importlib_metadata
from importlib import resources
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from zentrack.schemas.config import RobotSpec
from zentrack.schemas.errors import ZentrackError
from zentrack.schemas.fleet import FleetConfig, decode_fleet
from zentrack.schemas.json_schema import packaged_schema, schema_text
from zentrack.schemas.topics import ROOT, BatchTopic, Topic, parse_batch_key, parse_key
from zentrack.services.core.reference_path import ReferencePaths, posture_at

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
WORLD_FRAME = "world"
FRAME_TRANSFORM = "foxglove.FrameTransform"
FRAME_TRANSFORMS = "foxglove.FrameTransforms"
SCENE_UPDATE = "foxglove.SceneUpdate"
TRACKING_ERRORS = "zentrack.TrackingErrors"
TRACKING_ERRORS_BATCH = "zentrack.TrackingErrorsBatch"
REJECTED_PAYLOAD = "zentrack.RejectedPayload"
METADATA_RUN = "zentrack"
METADATA_RECORDING = "zentrack.recording"

SOURCE_ZENOH = "zenoh"
SOURCE_DERIVED = "derived"
SOURCE_REJECTED = "rejected"

REJECTED_KEEP_BYTES = 4096
"""A rejected payload is kept up to this many bytes (its full size is recorded)."""

DEFAULT_CHUNK_SIZE = 4 << 20
MAX_CHANNELS = 0xFFFF
"""Channel ids are uint16 in MCAP."""


class LogError(ZentrackError):
    """A file that is not a readable, indexed MCAP recording."""


def software_version() -> str:
    try:
        return importlib_metadata.version("zentrack")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def mcap_version() -> str:
    try:
        return importlib_metadata.version("mcap")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def library_name() -> str:
    return f"zentrack {software_version()} (mcap {mcap_version()})"


# -- channel layout --------------------------------------------------------------


def derived_topic(fleet: str, robot_id: str, name: str) -> str:
    return f"/derived/{fleet}/{robot_id}/{name}"


def fleet_derived_topic(fleet: str, name: str) -> str:
    """A derived channel of the whole fleet (one level above the robots', so no robot id can collide with it)."""
    return f"/derived/{fleet}/{name}"


def paths_topic(fleet: str) -> str:
    return fleet_derived_topic(fleet, "paths")


def rejected_topic(fleet: str) -> str:
    return f"{ROOT}/{fleet}/@rejected"


def reference_frame(robot_id: str) -> str:
    return f"{robot_id}/reference"


def to_nanoseconds(seconds: float) -> int:
    """A stamp as MCAP time (uint64 ns), clamped into range (stamps are finite but may be negative)."""
    if not seconds > 0.0:
        return 0
    if seconds >= 1.8e10:
        return (1 << 64) - 1
    return round(seconds * 1e9)


# -- schemas ---------------------------------------------------------------------


@cache
def topic_schema(topic: Topic | BatchTopic) -> bytes:
    """The JSON Schema of a protocol topic (per-robot or batch), as shipped with the package."""
    try:
        return packaged_schema(topic).encode()
    except FileNotFoundError:  # a topic newer than the shipped files: generate it
        return schema_text(topic).encode()


@cache
def foxglove_schema(name: str) -> bytes:
    """Foxglove's published JSON Schema for ``foxglove.<Name>`` (vendored under schemas/foxglove/)."""
    file_name = name.removeprefix("foxglove.") + ".json"
    return (resources.files("zentrack.schemas") / "foxglove" / file_name).read_bytes()


@cache
def struct_schema(struct_type: type[msgspec.Struct], title: str) -> bytes:
    """The JSON Schema of one of the recorder's own Structs, with the Structs it nests kept under ``$defs``."""
    schema = msgspec.json.schema(struct_type)
    defs: dict[str, Any] = dict(schema["$defs"])
    body: dict[str, Any] = dict(defs.pop(struct_type.__name__))
    body["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    body["title"] = title
    body["description"] = (struct_type.__doc__ or "").strip().splitlines()[0]
    if defs:
        body["$defs"] = defs
    return (json.dumps(body, indent=2, sort_keys=True) + "\n").encode()


class TrackingErrors(msgspec.Struct, frozen=True, gc=False):
    """The error posture (eq. 2) of one control step, derived by the recorder for plotting."""

    robot_id: str
    seq: int
    stamp: float
    e_x: float
    e_y: float
    e_theta: float
    position_error: float


class TrackingErrorsBatch(msgspec.Struct, frozen=True, gc=False):
    """The error postures (eq. 2) of the robots whose odometry came batched, at one control step."""

    items: list[TrackingErrors]


class RejectedPayload(msgspec.Struct, frozen=True, kw_only=True):
    """A payload received on a fleet key that did not validate; never written to a typed channel."""

    key: str
    reason: str
    detail: str
    size: int
    truncated: bool
    payload: bytes


# -- Foxglove messages (the fields of Foxglove's published schemas) -----------------
#
# The messages the recorder makes for every robot message are ``gc=False`` (as the protocol's are):
# they hold only numbers, strings and each other, so they can never be in a reference cycle, and a
# batch keeps thousands of them alive at once, which would otherwise cost ~10 % of the batched
# write path in the cyclic garbage collector's passes over them.


class Time(msgspec.Struct, gc=False):
    sec: int
    nsec: int

    @classmethod
    def of(cls, ns: int) -> Time:
        return cls(ns // 1_000_000_000, ns % 1_000_000_000)


class Vector3(msgspec.Struct, gc=False):
    x: float
    y: float
    z: float


class Quaternion(msgspec.Struct, gc=False):
    x: float
    y: float
    z: float
    w: float

    @classmethod
    def yaw(cls, theta: float) -> Quaternion:
        return cls(0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta))


class FrameTransform(msgspec.Struct, gc=False):
    timestamp: Time
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class FrameTransforms(msgspec.Struct, gc=False):
    transforms: list[FrameTransform]


class Point3(msgspec.Struct):
    x: float
    y: float
    z: float


class Color(msgspec.Struct):
    r: float
    g: float
    b: float
    a: float


class Pose(msgspec.Struct):
    position: Vector3
    orientation: Quaternion


IDENTITY = Pose(Vector3(0.0, 0.0, 0.0), Quaternion(0.0, 0.0, 0.0, 1.0))
LINE_STRIP = 0


class LinePrimitive(msgspec.Struct):
    type: int
    pose: Pose
    thickness: float
    scale_invariant: bool
    points: list[Point3]
    color: Color
    colors: list[Color] = msgspec.field(default_factory=list)
    indices: list[int] = msgspec.field(default_factory=list)


class CubePrimitive(msgspec.Struct):
    pose: Pose
    size: Vector3
    color: Color


class SpherePrimitive(msgspec.Struct):
    pose: Pose
    size: Vector3
    color: Color


class ArrowPrimitive(msgspec.Struct):
    pose: Pose
    shaft_length: float
    shaft_diameter: float
    head_length: float
    head_diameter: float
    color: Color


class KeyValuePair(msgspec.Struct):
    key: str
    value: str


class Duration(msgspec.Struct):
    sec: int
    nsec: int


class SceneEntity(msgspec.Struct):
    timestamp: Time
    frame_id: str
    id: str
    lifetime: Duration
    frame_locked: bool
    metadata: list[KeyValuePair] = msgspec.field(default_factory=list)
    arrows: list[ArrowPrimitive] = msgspec.field(default_factory=list)
    cubes: list[CubePrimitive] = msgspec.field(default_factory=list)
    spheres: list[SpherePrimitive] = msgspec.field(default_factory=list)
    cylinders: list[dict[str, Any]] = msgspec.field(default_factory=list)
    lines: list[LinePrimitive] = msgspec.field(default_factory=list)
    triangles: list[dict[str, Any]] = msgspec.field(default_factory=list)
    texts: list[dict[str, Any]] = msgspec.field(default_factory=list)
    models: list[dict[str, Any]] = msgspec.field(default_factory=list)


class SceneUpdate(msgspec.Struct):
    deletions: list[dict[str, Any]]
    entities: list[SceneEntity]


PALETTE = (
    (0.12, 0.47, 0.71), (1.00, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81),
)  # fmt: skip

PATH_HORIZON_S = 120.0
"""An open path (a line, or an arc slower than one turn in this time) is first drawn for this long."""
CIRCLE_POINTS = 129


def path_duration(spec: RobotSpec, horizon: float) -> tuple[float, bool]:
    """How long a robot's reference path is drawn for, and whether that closes it (a full turn)."""
    omega = spec.angular_rate
    if omega != 0.0 and 2.0 * math.pi / abs(omega) <= horizon:
        return 2.0 * math.pi / abs(omega), True
    return horizon, False


def path_end(spec: RobotSpec, duration: float) -> tuple[float, float]:
    """Where a robot's reference is after ``duration`` seconds."""
    end = posture_at(ReferencePaths.from_specs([spec]), duration)
    return float(end.x[0]), float(end.y[0])


def path_points(spec: RobotSpec, horizon: float) -> list[Point3]:
    duration, _ = path_duration(spec, horizon)
    count = 2 if spec.angular_rate == 0.0 else CIRCLE_POINTS
    paths = ReferencePaths.from_specs([spec])
    points = posture_at(paths, np.linspace(0.0, duration, count)[:, None])
    return [Point3(float(x), float(y), 0.0) for x, y in zip(points.x[:, 0], points.y[:, 0], strict=True)]


def scene_update(fleet: FleetConfig, horizons: Mapping[str, float], stamp_ns: int) -> SceneUpdate:
    """Every robot's reference path as a line in the world frame, a box on the robot, a ball on its reference."""
    stamp = Time.of(stamp_ns)
    forever = Duration(0, 0)
    entities = []
    for i, spec in enumerate(fleet.robots):
        r, g, b = PALETTE[i % len(PALETTE)]
        color = Color(r, g, b, 1.0)
        kind = "line" if spec.angular_rate == 0.0 else "circle"
        entities.append(
            SceneEntity(
                timestamp=stamp, frame_id=WORLD_FRAME, id=f"{spec.id}/path", lifetime=forever, frame_locked=False,
                metadata=[KeyValuePair("robot_id", spec.id), KeyValuePair("path", kind)],
                lines=[LinePrimitive(LINE_STRIP, IDENTITY, 0.05, False, path_points(spec, horizons[spec.id]), color)],
            )
        )  # fmt: skip
        entities.append(
            SceneEntity(
                timestamp=stamp, frame_id=spec.id, id=f"{spec.id}/body", lifetime=forever, frame_locked=True,
                metadata=[KeyValuePair("robot_id", spec.id)],
                cubes=[CubePrimitive(IDENTITY, Vector3(0.6, 0.4, 0.2), Color(r, g, b, 0.8))],
                arrows=[ArrowPrimitive(IDENTITY, 0.6, 0.06, 0.2, 0.15, Color(r, g, b, 1.0))],
            )
        )  # fmt: skip
        entities.append(
            SceneEntity(
                timestamp=stamp, frame_id=reference_frame(spec.id), id=f"{spec.id}/reference", lifetime=forever,
                frame_locked=True, metadata=[KeyValuePair("robot_id", spec.id)],
                spheres=[SpherePrimitive(IDENTITY, Vector3(0.25, 0.25, 0.25), Color(r, g, b, 0.5))],
            )
        )  # fmt: skip
    return SceneUpdate(deletions=[], entities=entities)


# -- the writer --------------------------------------------------------------------

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_INDEX = struct.Struct("<BQHI")  # opcode, record length, channel id, byte length of the entries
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
        + struct.pack("<QI", index_length, 4)
        + b"zstd"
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
    """

    def __init__(
        self,
        stream: IO[bytes],
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression_level: int = 3,
        fsync: bool = False,
    ) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=compression_level)
        self._fsync = fsync
        self._position = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[bytes] = []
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
    def open_bytes(self) -> int:
        """Uncompressed bytes in the chunk still in memory."""
        return self._size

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
                compression="zstd",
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
        self._chunk_indexes.append(
            _chunk_index(
                start=start, end=end, offset=chunk_offset, length=len(chunk), index_offsets=offsets.tobytes(),
                index_length=len(block), compressed_size=len(compressed), uncompressed_size=len(data),
            )
        )  # fmt: skip
        self._counts[channels] += counts.astype(np.uint64)
        self._message_count += n_entries
        self._start_time = min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        self._flush_stream()  # a closed chunk goes to the OS at once: a SIGKILL cannot take it back

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (fsync too, if asked)."""
        self.close_chunk()
        self._flush_stream()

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
                        chunk_count=len(self._chunk_indexes),
                        message_count=self._message_count,
                        message_end_time=self._end_time if self._message_count else 0,
                        message_start_time=self._start_time if self._message_count else 0,
                        metadata_count=len(self._metadata_indexes),
                        schema_count=len(self._schemas),
                    )
                ),
            ),
            (Opcode.CHUNK_INDEX, b"".join(self._chunk_indexes)),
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


# -- reading -----------------------------------------------------------------------


@dataclass(frozen=True)
class LogMessage:
    channel: Channel
    schema: Schema | None
    message: Message


class McapLog:
    """An indexed MCAP recording, read with the ``mcap`` library's seeking reader."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._file: IO[bytes] = path.open("rb")
        except OSError as exc:
            raise LogError(f"cannot read {path}: {exc.strerror}") from None
        try:
            self._reader = SeekingReader(self._file)
            summary = self._reader.get_summary()
        except (McapError, OSError, ValueError, struct.error) as exc:
            self._file.close()
            raise LogError(
                f"{path} is not a complete MCAP file ({exc}); if a recording was cut short, "
                f"run: zentrack log recover {path} -o FIXED.mcap"
            ) from None
        if summary is None or summary.statistics is None:
            self._file.close()
            raise LogError(f"{path} has no summary section; run: zentrack log recover {path} -o FIXED.mcap")
        self.summary = summary
        self.statistics: Statistics = summary.statistics
        self.channels: dict[int, Channel] = dict(summary.channels)
        self.schemas: dict[int, Schema] = dict(summary.schemas)
        self._metadata: dict[str, dict[str, str]] | None = None

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        if self._metadata is None:
            self._metadata = {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        return self._metadata

    @property
    def run(self) -> dict[str, str]:
        return self.metadata.get(METADATA_RUN, {})

    def fleet(self) -> FleetConfig:
        text = self.run.get("fleet_toml")
        if text is None:
            raise LogError(f"{self.path} has no '{METADATA_RUN}' metadata with the fleet file")
        return decode_fleet(text, source=f"{self.path} (metadata)")

    @property
    def clock(self) -> str:
        return self.run.get("clock", "real-time")

    @property
    def epoch(self) -> float | None:
        """Real time: the fleet's epoch (Unix time at which the paths start), when the recorder was told it."""
        text = self.run.get("epoch")
        return None if text is None else float(text)

    def schema_of(self, channel: Channel) -> Schema | None:
        return self.schemas.get(channel.schema_id)

    def count(self, channel: Channel) -> int:
        return int(self.statistics.channel_message_counts.get(channel.id, 0))

    def raw_channels(self) -> list[Channel]:
        """The channels of messages received on Zenoh keys, per-robot and batch ones (what replay republishes)."""
        return [
            c
            for c in self.channels.values()
            if c.metadata.get("source", SOURCE_ZENOH) == SOURCE_ZENOH
            and (parse_key(c.topic) is not None or parse_batch_key(c.topic) is not None)
        ]

    def batch_channels(self) -> list[Channel]:
        """The channels of batches received on ``zentrack/<fleet>/@batch/<kind>/<sender>`` keys."""
        return [c for c in self.raw_channels() if parse_batch_key(c.topic) is not None]

    def robots(self) -> list[str]:
        """Every robot with a message in the file: on its own keys, or inside a batch."""
        robots = {c.metadata["robot_id"] for c in self.channels.values() if c.metadata.get("robot_id")}
        if self.batch_channels():
            robots.update(self.batched_robots())
        return sorted(robots)

    def batched_robots(self) -> list[str]:
        """The robots recorded inside batches.

        The recorder lists them when it finishes the file, so that this needs
        no pass over the batches. A file without that record (recovered after
        a kill) gets the fleet's robots instead: every robot in a recorded
        batch is one of them (a batch with any other is rejected whole).
        """
        text = self.metadata.get(METADATA_RECORDING, {}).get("batched_robots")
        if text is None:
            text = self.run.get("robots", "")
        return [r for r in text.split(",") if r]

    def batch_items(self) -> dict[str, int] | None:
        """Items recorded per batch channel (topic), as the recorder counted them; None if the file does not say."""
        text = self.metadata.get(METADATA_RECORDING, {}).get("batch_items")
        if text is None:
            return None
        counts: dict[str, int] = json.loads(text)
        return counts

    @property
    def duration_s(self) -> float:
        if not self.statistics.message_count:
            return 0.0
        return (self.statistics.message_end_time - self.statistics.message_start_time) / 1e9

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LogMessage]:
        """Messages in the order they were written (the recorder's receive order)."""
        wanted = None if topics is None else list(topics)
        if wanted is not None and not wanted:
            return
        for schema, channel, message in self._reader.iter_messages(topics=wanted, log_time_order=False):
            yield LogMessage(channel, schema, message)


# -- recovery ----------------------------------------------------------------------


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
        if handle.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
            raise LogError(f"{source} is not an MCAP file (no MCAP magic at its start)")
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
