"""Encoding and decoding the columnar batch wire (schemas/columnar.py states the format): numpy arrays in
and out, every field validated on decode, no per-robot Python object on either side."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, ClassVar

import msgspec
import numpy as np

from zentrack.schemas.columnar import (
    COLUMNAR_KINDS,
    COMMAND_COLUMNS,
    ENCAPSULATION,
    MESSAGE_ENCODING,
    ODOMETRY_COLUMNS,
    REFERENCE_COLUMNS,
    SCHEMA_ENCODING,
    VERSION,
    ColumnarError,
    ColumnarKind,
    is_columnar,
    join_ids,
)
from zentrack.schemas.messages import (
    MAX_BATCH_ITEMS,
    AccelerationCommand,
    CommandBatch,
    Odometry,
    OdometryBatch,
    ReferenceBatch,
    ReferencePosture,
    is_valid_name,
)

__all__ = [  # the format's names too, so that a reader needs one module
    "COLUMNAR_KINDS",
    "COMMAND_COLUMNS",
    "MESSAGE_ENCODING",
    "ODOMETRY_COLUMNS",
    "REFERENCE_COLUMNS",
    "SCHEMA_ENCODING",
    "VERSION",
    "ColumnarError",
    "ColumnarKind",
    "Columns",
    "RobotMajorStream",
    "decode",
    "encode",
    "encode_columns",
    "first_item",
    "is_columnar",
    "join_ids",
    "to_batch",
    "to_items",
]  # fmt: skip

_U32 = struct.Struct("<I")
_MAX_IDS_BYTES = MAX_BATCH_ITEMS * 65


@dataclass(frozen=True, eq=False)
class Columns:
    """A decoded (or to-be-encoded) columnar batch: the sender, the robots and one array per field.

    ``ids_key`` is ``robot_ids`` as sent (joined by ``,``): receivers key
    their caches on it, since a sender sends the same robots step after step.
    Arrays from ``decode`` are read-only views of the payload.
    """

    kind: ColumnarKind
    sender: str
    robot_ids: tuple[str, ...]
    ids_key: bytes
    seq: np.ndarray
    values: tuple[np.ndarray, ...]

    is_columns: ClassVar[bool] = True

    def __len__(self) -> int:
        return len(self.robot_ids)

    def column(self, name: str) -> np.ndarray:
        return self.values[self.kind.fields.index(name)]

    def take(self, picked: np.ndarray, ids: tuple[str, ...], ids_key: bytes) -> Columns:
        """The entries at positions ``picked``, whose robots are ``ids`` (joined: ``ids_key``)."""
        return Columns(self.kind, self.sender, ids, ids_key, self.seq[picked], tuple(v[picked] for v in self.values))


def _string(text: bytes, at: int) -> tuple[bytes, int]:
    """A CDR string field of ``text`` placed at offset ``at``: its bytes with padding before, and the end."""
    pad = -at % 4
    field = b"\x00" * pad + _U32.pack(len(text) + 1) + text + b"\x00"
    return field, at + len(field)


def _sequence(data: bytes, count: int, at: int) -> tuple[bytes, int]:
    """A CDR sequence of ``count`` 8-byte values ``data`` at offset ``at``."""
    head = b"\x00" * (-at % 4) + _U32.pack(count)
    if count:  # an empty sequence has no first element to align (as Fast-CDR and rosbags write it)
        head += b"\x00" * (-(at + len(head)) % 8)
    return head + data, at + len(head) + len(data)


def encode(kind: ColumnarKind, sender: str, ids_key: bytes, seq: np.ndarray, values: tuple[np.ndarray, ...]) -> bytes:
    """The payload of a columnar batch of ``kind``: ``values`` in the order of ``kind.fields``.

    Not validated here (the publisher's values come from its model, and every
    receiver validates); the arrays must all have one entry per id.
    """
    count = len(seq)
    parts = [ENCAPSULATION, _U32.pack(VERSION)]
    at = 4
    for text in (sender.encode("ascii"), ids_key):
        field, at = _string(text, at)
        parts.append(field)
    field, at = _sequence(np.ascontiguousarray(seq, dtype="<i8").tobytes(), count, at)
    parts.append(field)
    for column in values:
        field, at = _sequence(np.ascontiguousarray(column, dtype="<f8").tobytes(), count, at)
        parts.append(field)
    return b"".join(parts)


def encode_columns(columns: Columns) -> bytes:
    return encode(columns.kind, columns.sender, columns.ids_key, columns.seq, columns.values)


class _Reader:
    """Reads CDR fields off a payload, with every length checked against what is left."""

    def __init__(self, payload: bytes) -> None:
        self.payload = payload
        self.at = 4  # offsets count from the byte after the encapsulation

    def u32(self, what: str) -> int:
        self.at += -(self.at - 4) % 4
        if self.at + 4 > len(self.payload):
            raise ColumnarError("malformed", f"columnar batch ends before its {what}")
        (value,) = _U32.unpack_from(self.payload, self.at)
        self.at += 4
        return int(value)

    def string(self, what: str, limit: int) -> bytes:
        length = self.u32(f"{what} length")
        if length < 1 or length > limit + 1 or self.at + length > len(self.payload):
            raise ColumnarError("malformed", f"columnar batch: {what} of length {length}")
        text = self.payload[self.at : self.at + length - 1]
        if self.payload[self.at + length - 1] != 0:
            raise ColumnarError("malformed", f"columnar batch: {what} not NUL-terminated")
        self.at += length
        return text

    def array(self, what: str, count: int, dtype: str) -> np.ndarray:
        n = self.u32(f"{what} count")
        if n != count:
            raise ColumnarError("malformed", f"columnar batch: {n} {what} values for {count} robots")
        if n:
            self.at += -(self.at - 4) % 8
        end = self.at + 8 * n
        if end > len(self.payload):
            raise ColumnarError("malformed", f"columnar batch ends inside its {what}")
        values = np.frombuffer(self.payload, dtype=dtype, count=n, offset=self.at)
        self.at = end
        return values


_IDS_CACHE: dict[bytes, tuple[str, ...]] = {}
_IDS_CACHE_MAX = 256


def _robot_ids(ids_key: bytes) -> tuple[str, ...]:
    """The ids of ``ids_key``, each checked to be a name; remembered, since a sender repeats them."""
    known = _IDS_CACHE.get(ids_key)
    if known is not None:
        return known
    if not ids_key:
        return ()
    try:
        ids = tuple(ids_key.decode("ascii").split(","))
    except UnicodeDecodeError:
        raise ColumnarError("bad_robot_id", "columnar batch: robot_ids not ASCII") from None
    bad = next((rid for rid in ids if not is_valid_name(rid)), None)
    if bad is not None:
        raise ColumnarError("bad_robot_id", f"columnar batch: robot id {bad[:70]!r} is not a name")
    if len(ids) > MAX_BATCH_ITEMS:
        raise ColumnarError("out_of_range", f"columnar batch of {len(ids)} robots (at most {MAX_BATCH_ITEMS})")
    if len(_IDS_CACHE) >= _IDS_CACHE_MAX:
        _IDS_CACHE.clear()  # garbage cannot grow it; a fleet's few senders fill it again at once
    _IDS_CACHE[ids_key] = ids
    return ids


def decode(kind: ColumnarKind, payload: bytes) -> Columns:
    """The columnar batch of ``kind`` in ``payload``, every field validated; ``ColumnarError`` if not."""
    if payload[:4] != ENCAPSULATION:
        raise ColumnarError("malformed", f"not a little-endian CDR payload (starts {payload[:4].hex()})")
    reader = _Reader(payload)
    version = reader.u32("version")
    if version != VERSION:
        raise ColumnarError("unsupported_version", f"columnar batch version {version} (this reads {VERSION})")
    sender_bytes = reader.string("sender", 64)
    sender = sender_bytes.decode("ascii", "replace")
    if not is_valid_name(sender):
        raise ColumnarError("bad_sender", f"columnar batch: sender {sender!r} is not a name")
    ids_key = reader.string("robot_ids", _MAX_IDS_BYTES)
    ids = _robot_ids(ids_key)
    n = len(ids)
    seq = reader.array("seq", n, "<i8")
    if n and int(seq.min()) < 0:
        raise ColumnarError("out_of_range", "columnar batch: a negative seq")
    values = tuple(reader.array(name, n, "<f8") for name in kind.fields)
    if reader.at != len(payload):
        raise ColumnarError("malformed", f"columnar batch: {len(payload) - reader.at} bytes after its last field")
    for name, bound, column in zip(kind.fields, kind.bounds, values, strict=True):
        if not bool((np.abs(column) <= bound).all()):  # NaN fails every comparison
            finite = bool(np.isfinite(column).all())
            where = int(np.flatnonzero(~(np.abs(column) <= bound))[0])
            raise ColumnarError(
                "out_of_range" if finite else "non_finite",
                f"columnar batch: {name} of {ids[where]!r} is {float(column[where])!r} (|{name}| <= {bound:g})",
            )
    return Columns(kind, sender, ids, ids_key, seq, values)


def to_items(columns: Columns) -> list[msgspec.Struct]:
    """The batch's entries as per-robot messages (``Odometry``, ``ReferencePosture`` or
    ``AccelerationCommand``), for tools that read robot by robot; the values are already valid."""
    message: Any = _ITEM_TYPES[columns.kind.name]
    ids, seq = columns.robot_ids, columns.seq.tolist()
    # Keywords written out: the log tools expand every batch of a recording, and ``**dict(...)`` costs five times
    # as much.
    if columns.kind.fields == ODOMETRY_COLUMNS.fields:  # a reference has the same fields
        stamp, x, y, theta, v, omega = (column.tolist() for column in columns.values)
        return [
            message(robot_id=r, seq=k, stamp=t, x=a, y=b, theta=c, v=d, omega=e)
            for r, k, t, a, b, c, d, e in zip(ids, seq, stamp, x, y, theta, v, omega, strict=True)
        ]
    stamp, linear, angular = (column.tolist() for column in columns.values)
    return [
        message(robot_id=r, seq=k, stamp=t, linear_accel=a, angular_accel=b)
        for r, k, t, a, b in zip(ids, seq, stamp, linear, angular, strict=True)
    ]


def first_item(columns: Columns) -> msgspec.Struct | None:
    """The batch's first entry as a per-robot message (None for an empty batch), without the others."""
    if not len(columns):
        return None
    values = {name: float(v[0]) for name, v in zip(columns.kind.fields, columns.values, strict=True)}
    return _ITEM_TYPES[columns.kind.name](robot_id=columns.robot_ids[0], seq=int(columns.seq[0]), **values)


def to_batch(columns: Columns) -> msgspec.Struct:
    """The JSON batch Struct (``OdometryBatch``, ``ReferenceBatch``, ``CommandBatch``) with the same content."""
    return _BATCH_TYPES[columns.kind.name](sender=columns.sender, items=to_items(columns))


_ITEM_TYPES: dict[str, type[msgspec.Struct]] = {
    ODOMETRY_COLUMNS.name: Odometry,
    REFERENCE_COLUMNS.name: ReferencePosture,
    COMMAND_COLUMNS.name: AccelerationCommand,
}
_BATCH_TYPES: dict[str, type[msgspec.Struct]] = {
    ODOMETRY_COLUMNS.name: OdometryBatch,
    REFERENCE_COLUMNS.name: ReferenceBatch,
    COMMAND_COLUMNS.name: CommandBatch,
}


def _offset(view: np.ndarray, payload: bytes) -> int:
    return int(view.__array_interface__["data"][0] - np.frombuffer(payload, np.uint8).__array_interface__["data"][0])


class RobotMajorStream:
    """One sender's columnar batches of the same robots, ``total`` of them at most, taken one at a time
    into robot-major arrays.

    Joining every payload of a channel to read it as one table would hold a 10-minute recording of 1,000
    robots (1.8 GB a kind) twice over. Here payloads are copied into a reused block of ``block`` rows, and
    each full block is validated in whole-block numpy passes (the same bytes as the first's wherever it
    holds no array value: its sender, robots and counts; every seq ≥ 0; every value within its bound)
    and transposed into its place in (robots, total) arrays allocated once: memory is the result plus
    one block. ``broken`` turns True at the first batch that does not fit the first's layout, fails a
    check or is one too many; the caller then reads that channel one batch at a time instead.
    """

    def __init__(self, kind: ColumnarKind, total: int, *, block: int = 512) -> None:
        self.kind = kind
        self.total = total
        self.block_rows = block
        self.broken = total <= 0
        self.first: Columns | None = None
        self.taken = 0  # batches validated and placed
        self._rows = np.zeros((0, 0), dtype=np.uint8)
        self._filled = 0
        self._out: list[np.ndarray] = []  # per field, seq first: (robots, total)
        self._fixed = np.zeros(0, dtype=bool)
        self._starts: list[int] = []

    def add(self, payload: bytes) -> None:
        if self.broken:
            return
        if self.first is None and not self._start(payload):
            return
        if len(payload) != self._rows.shape[1] or self.taken + self._filled >= self.total:
            self.broken = True
            return
        self._rows[self._filled] = np.frombuffer(payload, dtype=np.uint8)
        self._filled += 1
        if self._filled == self.block_rows:
            self._flush()

    def _start(self, payload: bytes) -> bool:
        try:
            first = decode(self.kind, payload)
        except ColumnarError:
            self.broken = True
            return False
        if len(first) == 0 or len(set(first.robot_ids)) != len(first.robot_ids):
            self.broken = True  # robot-major needs each robot once
            return False
        self.first, n = first, len(first)
        self._starts = [_offset(first.seq, payload), *(_offset(v, payload) for v in first.values)]
        self._fixed = np.ones(len(payload), dtype=bool)
        for start in self._starts:
            self._fixed[start : start + 8 * n] = False
        self._rows = np.empty((min(self.block_rows, self.total), len(payload)), dtype=np.uint8)
        self._out = [np.empty((n, self.total), dtype=np.int64 if j == 0 else np.float64)
                     for j in range(len(self._starts))]  # fmt: skip
        return True

    def _flush(self) -> None:
        m, rows = self._filled, self._rows[: self._filled]
        self._filled = 0
        if m == 0 or self.broken or self.first is None:
            return
        if not bool((rows[:, self._fixed] == rows[0, self._fixed]).all()):
            self.broken = True
            return
        n, size = len(self.first), rows.shape[1]

        def field(start: int, dtype: str) -> np.ndarray:
            return np.ndarray((m, n), dtype=dtype, buffer=rows.data, offset=start, strides=(size, 8))

        seq = field(self._starts[0], "<i8")
        values = [field(start, "<f8") for start in self._starts[1:]]
        if int(seq.min()) < 0 or not all(
            bool((np.abs(v) <= bound).all()) for v, bound in zip(values, self.kind.bounds, strict=True)
        ):
            self.broken = True
            return
        for out, column in zip(self._out, [seq, *values], strict=True):
            out[:, self.taken : self.taken + m] = column.T  # the block's transpose, into its place
        self.taken += m

    def robot_major(self) -> dict[str, np.ndarray]:
        """Every field (``seq`` and the kind's) as (robots, batches) arrays; call once, after the last ``add``."""
        self._flush()
        names = ("seq", *self.kind.fields)
        return {name: out[:, : self.taken] for name, out in zip(names, self._out, strict=True)}
