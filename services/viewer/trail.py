"""A robot's fading trail: its recent positions, sampled at a fixed spacing of view frames.

The trail is a line strip in the world frame whose vertices carry their own
colour: the oldest point is transparent and each newer one more opaque, so the
line fades out behind the robot. Its last vertex is the robot's current
position, so the trail follows the robot smoothly between samples.

A 1,000-robot frame holds 1,000 trail entities of about 20 points: made and
encoded point by point every frame, they were the viewer's largest cost.
The sampled points change only at a sample, the colours only with the
count, and the rest of an entity never: ``TrailEntity`` keeps all of it
encoded, and a frame encodes one point per robot and puts the bytes
together. ``Trail.line`` and ``TrailEntity.entity`` are the same trail
as structs, the definition the bytes are checked against
(``tests/test_viewer_logic.py``).
"""

from __future__ import annotations

from collections import deque
from functools import cache

import msgspec

from zentrack.services.logs.foxglove import (
    IDENTITY,
    LINE_STRIP,
    Color,
    Duration,
    KeyValuePair,
    LinePrimitive,
    Point3,
    SceneEntity,
    Time,
)
from zentrack.services.logs.layout import WORLD_FRAME

_encode = msgspec.json.Encoder().encode

TRAIL_THICKNESS = 0.04
"""m: thinner than the reference path's 0.05, so both stay visible where they overlap."""


@cache
def fade(count: int, rgb: tuple[float, float, float]) -> tuple[Color, ...]:
    """``count`` colours of ``rgb`` from transparent (oldest) to opaque (newest); cached: the same every frame."""
    r, g, b = rgb
    return tuple(Color(r, g, b, round((i + 1) / count, 3)) for i in range(count))


class Trail:
    """The last ``points`` sampled positions of one robot."""

    __slots__ = ("_encoded", "_points", "_sampled", "rgb")

    def __init__(self, points: int, rgb: tuple[float, float, float]) -> None:
        self._points: deque[Point3] = deque(maxlen=points)
        self._encoded: deque[bytes] = deque(maxlen=points)  # each of them as JSON, encoded once
        self._sampled = b""  # all of them as JSON array items, each followed by a comma
        self.rgb = rgb

    def __len__(self) -> int:
        return len(self._points)

    def sample(self, x: float, y: float) -> None:
        """Keep this position (to the millimetre: a third of the digits to send); the oldest goes once full."""
        point = Point3(round(x, 3), round(y, 3), 0.0)
        self._points.append(point)
        self._encoded.append(_encode(point) + b",")
        self._sampled = b"".join(self._encoded)

    def points(self, x: float, y: float) -> list[Point3]:
        """The trail's vertices up to the current position ``(x, y)``, oldest first."""
        return [*self._points, Point3(round(x, 3), round(y, 3), 0.0)]

    def line(self, x: float, y: float) -> LinePrimitive:
        """The trail up to the current position ``(x, y)``, faded from its oldest point."""
        points = self.points(x, y)
        colors = list(fade(len(points), self.rgb))
        return LinePrimitive(LINE_STRIP, IDENTITY, TRAIL_THICKNESS, False, points, colors[-1], colors=colors)

    def line_json(self, x: float, y: float) -> bytes:
        """``line(x, y)`` encoded, from the parts kept encoded: one point is encoded here."""
        count = len(self._points) + 1
        head = _encode(Point3(round(x, 3), round(y, 3), 0.0))
        newest, colors = _encoded_colors(count, self.rgb)
        return b"".join((_LINE[0], self._sampled, head, _LINE[1], newest, _LINE[2], colors, _LINE[3]))


def _split(encoded: bytes, *markers: bytes) -> tuple[bytes, ...]:
    """``encoded`` cut at each marker in turn (each must be there, in order), the markers left out."""
    parts = []
    for marker in markers:
        before, found, encoded = encoded.partition(marker)
        if not found:
            raise AssertionError(f"{marker!r} not in the encoding of a template")  # msgspec changed its layout
        parts.append(before)
    return (*parts, encoded)


_NO_COLOR = Color(0.0, 0.0, 0.0, 0.0)


def _line_parts() -> tuple[bytes, bytes, bytes, bytes]:
    """A trail's line as JSON around its points, its newest colour and its colours: msgspec's own encoding
    of a template with none of them, cut where they go."""
    head, between, empty, tail = _split(
        _encode(LinePrimitive(LINE_STRIP, IDENTITY, TRAIL_THICKNESS, False, [], _NO_COLOR, colors=[])),
        b'"points":[', b'],"color":' + _encode(_NO_COLOR) + b',"colors":', b"[]",
    )  # fmt: skip
    if between or empty:
        raise AssertionError("the line's fields are not where they were")  # msgspec changed its layout
    return head + b'"points":[', b'],"color":', b',"colors":', tail


_LINE = _line_parts()


@cache
def _encoded_colors(count: int, rgb: tuple[float, float, float]) -> tuple[bytes, bytes]:
    """The newest colour and all the colours of a trail of ``count`` vertices, encoded once."""
    colors = fade(count, rgb)
    return _encode(colors[-1]), _encode(list(colors))


class TrailEntity:
    """A robot's trail as a ``foxglove.SceneEntity`` in the world frame (id ``<robot>/trail``)."""

    __slots__ = ("_after_stamp", "_tail", "robot_id")

    def __init__(self, robot_id: str) -> None:
        self.robot_id = robot_id
        start, after_stamp, tail = _split(
            _encode(self.entity(Time(0, 0), [])), b'{"timestamp":' + _ZERO_TIME, b'"lines":[]'
        )
        if start:
            raise AssertionError("an entity's timestamp is not its first field")  # msgspec changed its layout
        self._after_stamp, self._tail = after_stamp + b'"lines":[', b"]" + tail

    def entity(self, stamp: Time, lines: list[LinePrimitive]) -> SceneEntity:
        """The entity as a struct, with its ``lines`` (one: the trail)."""
        return SceneEntity(
            timestamp=stamp, frame_id=WORLD_FRAME, id=f"{self.robot_id}/trail", lifetime=Duration(0, 0),
            frame_locked=False, metadata=[KeyValuePair("robot_id", self.robot_id)], lines=lines,
        )  # fmt: skip

    def entity_json(self, stamp_json: bytes, line_json: bytes) -> bytes:
        """``entity`` encoded: its stamp and its one line given encoded."""
        return b"".join((b'{"timestamp":', stamp_json, self._after_stamp, line_json, self._tail))


_ZERO_TIME = _encode(Time(0, 0))
