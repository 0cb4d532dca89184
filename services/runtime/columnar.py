"""Encoding and decoding the columnar batch wire (schemas/columnar.py states the format): a ``FleetStep`` in
and out, every field validated on decode, no per-robot Python object on either side."""

from __future__ import annotations

import struct

import numpy as np

from ...schemas.columnar import (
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
from ...schemas.messages import MAX_BATCH_ITEMS, is_valid_name
from .fleet_step import COLUMNS, FleetStep, vias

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
    "decode",
    "decode_from",
    "encode",
    "encode_step",
    "is_columnar",
    "join_ids",
]  # fmt: skip

_U32 = struct.Struct("<I")
_MAX_IDS_BYTES = MAX_BATCH_ITEMS * 65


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


def encode_step(step: FleetStep) -> bytes:
    """The columnar batch of ``step`` (its sender's)."""
    return encode(step.kind, step.sender, step.ids_key, step.seq, step.values)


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


def decode(kind: ColumnarKind, payload: bytes) -> FleetStep:
    """The columnar batch of ``kind`` in ``payload`` as a step (``via``: COLUMNS), every field validated;
    ``ColumnarError`` if not."""
    if payload[:1] == b"{":
        raise ColumnarError(
            "malformed", "a JSON batch: zentrack's services send columnar batches (docs/protocol.md, \"Columnar "
            "batches\"); JSON batches are read in old recordings only"
        )  # fmt: skip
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
    # A list into tuple, not a generator: tuple(<generator>) makes a larger tuple and shrinks it, which
    # bypasses CPython's free list of small tuples on the way in but feeds it on the way out, so that
    # free list grew by a tuple a batch (to 2,000: 176 kB held by a receiver after as many batches).
    values = tuple([reader.array(name, n, "<f8") for name in kind.fields])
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
    return FleetStep(kind, sender, ids, ids_key, seq, values, vias(COLUMNS, n))


def decode_from(kind: ColumnarKind, sender: str, payload: bytes) -> FleetStep:
    """``decode``, and the batch must be from ``sender`` (its key's last chunk): ``key_mismatch`` if not."""
    step = decode(kind, payload)
    if step.sender != sender:
        raise ColumnarError("key_mismatch", f"sender {step.sender!r}")
    return step
