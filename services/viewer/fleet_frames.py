"""A fleet channel's message from columns: world → robot transforms, and the tracking errors of eq. 2.

``FleetTransforms`` makes a ``foxglove.FrameTransforms`` for any of a fleet's
frames (its robots, or their references) and ``FleetErrors`` a
``zentrack.TrackingErrorsBatch``, each for the robots at given indices, in
the bytes msgspec gives the struct (``encoded.py``; the struct forms,
``transform`` and ``TrackingErrors``, are what tests compare them to). The
rotation about z is the quaternion (0, 0, sin θ/2, cos θ/2), computed with
numpy for every robot at once, for the one-robot channels too, so a robot
shows the same numbers on either.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..logs.foxglove import FrameTransform, FrameTransforms, Quaternion, Time, Vector3
from ..logs.layout import WORLD_FRAME
from ..logs.messages import TrackingErrors, TrackingErrorsBatch
from .encoded import encode, numbers_json, records_json, split_template

_ZERO_TIME = encode(Time(0, 0))


def rotation_z(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The z and w components of the rotation by ``theta`` about z."""
    half = 0.5 * np.asarray(theta, dtype=float)
    return np.sin(half), np.cos(half)


def transform(stamp: Time, child: str, x: float, y: float, qz: float, qw: float) -> FrameTransform:
    """world → ``child`` as a struct (``qz``, ``qw`` from ``rotation_z``)."""
    return FrameTransform(stamp, WORLD_FRAME, child, Vector3(x, y, 0.0), Quaternion(0.0, 0.0, qz, qw))


def _wrapper(encoded_empty: bytes, field: bytes) -> tuple[bytes, bytes]:
    start, tail = split_template(encoded_empty, b'"' + field + b'":[]')
    return start + b'"' + field + b'":[', b"]" + tail


class FleetTransforms:
    """world → each of ``children`` (a fleet's frames, by robot index), encoded for any of them at once."""

    def __init__(self, children: Sequence[str]) -> None:
        self.children = list(children)
        self._open, self._close = _wrapper(encode(FrameTransforms([])), b"transforms")
        self._after_stamp: list[bytes] = []
        for child in self.children:
            start, after_stamp, *between, tail = split_template(
                encode(transform(Time(0, 0), child, 0.0, 0.0, 0.0, 1.0)),
                b'{"timestamp":' + _ZERO_TIME, b'"translation":{"x":0.0', b',"y":0.0',
                b',"z":0.0},"rotation":{"x":0.0,"y":0.0,"z":0.0', b',"w":1.0',
            )  # fmt: skip
            if start or any(between) or tail != b"}}":
                raise AssertionError("a transform's fields are not where they were")  # msgspec changed its layout
            self._after_stamp.append(after_stamp + b'"translation":{"x":')

    def json(self, stamp: Time, at: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> bytes:
        """``FrameTransforms`` of the frames at indices ``at``, from the fleet-wide columns ``x``, ``y``, ``theta``."""
        qz, qw = rotation_z(theta[at])
        after = self._after_stamp
        records = records_json(len(at), (
            b'{"timestamp":' + encode(stamp), [after[i] for i in at.tolist()], numbers_json(x[at]), b',"y":',
            numbers_json(y[at]), b',"z":0.0},"rotation":{"x":0.0,"y":0.0,"z":', numbers_json(qz), b',"w":',
            numbers_json(qw), b"}}",
        ))  # fmt: skip
        return self._open + records + self._close


class FleetErrors:
    """``TrackingErrors`` of each of ``robot_ids`` (by index), encoded for any of them at once."""

    def __init__(self, robot_ids: Sequence[str]) -> None:
        self._open, self._close = _wrapper(encode(TrackingErrorsBatch([])), b"items")
        self._before_seq: list[bytes] = []
        for robot_id in robot_ids:
            before_seq, *between, tail = split_template(
                encode(TrackingErrors(robot_id, 0, 0.0, 0.0, 0.0, 0.0, 0.0)),
                b'"seq":0', b',"stamp":0.0', b',"e_x":0.0', b',"e_y":0.0', b',"e_theta":0.0', b',"position_error":0.0',
            )  # fmt: skip
            if any(between) or tail != b"}":
                raise AssertionError("the errors' fields are not where they were")  # msgspec changed its layout
            self._before_seq.append(before_seq + b'"seq":')

    def json(self, at: np.ndarray, seq: np.ndarray, stamp: np.ndarray, e_x: np.ndarray, e_y: np.ndarray,
             e_theta: np.ndarray, distance: np.ndarray) -> bytes:  # fmt: skip
        """``TrackingErrorsBatch`` of the robots at indices ``at``; the other arrays have one entry per index."""
        before = self._before_seq
        records = records_json(len(at), (
            [before[i] for i in at.tolist()], numbers_json(seq), b',"stamp":', numbers_json(stamp), b',"e_x":',
            numbers_json(e_x), b',"e_y":', numbers_json(e_y), b',"e_theta":', numbers_json(e_theta),
            b',"position_error":', numbers_json(distance), b"}",
        ))  # fmt: skip
        return self._open + records + self._close
