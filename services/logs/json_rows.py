"""JSON arrays of objects written from numpy columns, byte for byte what msgspec writes for the Structs.

A derived message of a 1,000-robot batch (``foxglove.FrameTransforms``,
``zentrack.TrackingErrorsBatch``) is an array of a thousand small objects.
Building a Struct per robot and encoding them costs more than the rest of
deriving it; here each numeric column is encoded by msgspec in one call
(``numbers``) and its values are interleaved with the constant text between
them (``objects``). The constants are taken from msgspec's own encoding of one
Struct (``template``), and a test holds the output equal to msgspec's for the
Structs (tests/test_recorder_columnar.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec
import numpy as np

from .foxglove import FrameTransform, Quaternion, Time, Vector3
from .messages import TrackingErrors

Piece = bytes | list[bytes]
"""Text of an object: the same in every row (bytes), or one per row (a list)."""

_MARK = "\x01"


def numbers(column: np.ndarray) -> list[bytes]:
    """Each value of ``column`` as msgspec encodes it (floats shortest round-trip, ints as ints)."""
    if not len(column):
        return []
    return msgspec.json.encode(column.tolist())[1:-1].split(b",")


def objects(count: int, pieces: Sequence[Piece]) -> bytes:
    """``count`` objects, each the concatenation of ``pieces`` (a row's values at its place), joined by ``,``
    into a JSON array."""
    if not count:
        return b"[]"
    width = len(pieces)
    out: list[bytes] = [b""] * (count * width)
    for j, piece in enumerate(pieces):
        out[j::width] = piece if isinstance(piece, list) else [piece] * count
    out[0] = out[0][1:]  # each row's first piece starts with the ``,`` between rows
    return b"[" + b"".join(out) + b"]"


def template(struct: msgspec.Struct, marks: int) -> list[bytes]:
    """The constant text between ``marks`` marked values of ``struct``'s encoding (strings equal to ``\\x01``,
    in field order), the first prefixed with ``,``: ``marks + 1`` pieces."""
    text = msgspec.json.encode(struct)
    parts = text.split(msgspec.json.encode(_MARK))
    if len(parts) != marks + 1:
        raise ValueError(f"{text!r} holds {len(parts) - 1} marks, not {marks}")
    return [b"," + parts[0], *parts[1:]]


_M = _MARK
_TRANSFORM = template(
    FrameTransform(Time(0, 0), "world", _M, Vector3(_M, _M, 0.0), Quaternion(0.0, 0.0, _M, _M)),  # type: ignore[arg-type]
    5,
)
# The timestamp is one for the whole message: its object is cut out of the first piece and put back per message.
_TIME_TEXT = msgspec.json.encode(Time(0, 0))
_BEFORE_TIME, _AFTER_TIME = _TRANSFORM[0].split(_TIME_TEXT)
_ERRORS = template(TrackingErrors(_M, _M, _M, _M, _M, _M, _M), 7)  # type: ignore[arg-type]


def frame_transforms(
    receive_ns: int, frames: list[bytes], x: np.ndarray, y: np.ndarray, theta: np.ndarray, *, parent: str = "world"
) -> bytes:
    """A ``foxglove.FrameTransforms`` of ``parent`` → each frame (``frames``: their ids, JSON-encoded) at
    (x, y) with heading ``theta``, stamped ``receive_ns``: what ``msgspec.json.encode`` gives for the Structs."""
    if parent != "world":
        raise ValueError("the derived transforms are from the world frame")
    half = 0.5 * np.asarray(theta, dtype=float)
    stamp = msgspec.json.encode(Time(receive_ns // 1_000_000_000, receive_ns % 1_000_000_000))
    first = _BEFORE_TIME + stamp + _AFTER_TIME
    pieces: list[Piece] = [first, frames, _TRANSFORM[1], numbers(np.asarray(x, dtype=float)), _TRANSFORM[2],
                           numbers(np.asarray(y, dtype=float)), _TRANSFORM[3], numbers(np.sin(half)), _TRANSFORM[4],
                           numbers(np.cos(half)), _TRANSFORM[5]]  # fmt: skip
    return b'{"transforms":' + objects(len(frames), pieces) + b"}"


def tracking_errors_batch(
    robot_ids: list[bytes], seq: np.ndarray, stamp: np.ndarray, e_x: np.ndarray, e_y: np.ndarray,
    e_theta: np.ndarray, position_error: np.ndarray,
) -> bytes:  # fmt: skip
    """A ``zentrack.TrackingErrorsBatch`` of these rows (``robot_ids`` JSON-encoded), as msgspec encodes it."""
    columns = (robot_ids, numbers(seq), numbers(stamp), numbers(e_x), numbers(e_y), numbers(e_theta),
               numbers(position_error))  # fmt: skip
    pieces: list[Piece] = []
    for constant, values in zip(_ERRORS, columns, strict=False):
        pieces += [constant, values]
    pieces.append(_ERRORS[-1])
    return b'{"items":' + objects(len(robot_ids), pieces) + b"}"
