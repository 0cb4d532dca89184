"""A robot's fading trail: its recent positions, sampled at a fixed spacing of view frames.

The trail is a line strip in the world frame whose vertices carry their own
colour: the oldest point is transparent and each newer one more opaque, so the
line fades out behind the robot. Its last vertex is the robot's current
position, so the trail follows the robot smoothly between samples.

A 1,000-robot frame holds 1,000 trails of about 20 points: made and encoded
point by point every frame, they were the viewer's largest cost. The
sampled points change only at a sample, and the colours only with the
count, so both are kept encoded (``msgspec.Raw``, written verbatim by the
encoder) and a frame encodes one point per robot: the same bytes as the
line encoded whole (``tests/test_viewer_logic.py``).
"""

from __future__ import annotations

from collections import deque
from functools import cache
from typing import cast

import msgspec

from zentrack.services.logs.foxglove import IDENTITY, LINE_STRIP, Color, LinePrimitive, Point3

_encode = msgspec.json.Encoder().encode

TRAIL_THICKNESS = 0.04
"""m: thinner than the reference path's 0.05, so both stay visible where they overlap."""


@cache
def fade(count: int, rgb: tuple[float, float, float]) -> tuple[Color, ...]:
    """``count`` colours of ``rgb`` from transparent (oldest) to opaque (newest); cached: the same every frame."""
    r, g, b = rgb
    return tuple(Color(r, g, b, round((i + 1) / count, 3)) for i in range(count))


@cache
def encoded_fade(count: int, rgb: tuple[float, float, float]) -> bytes:
    """``fade(count, rgb)`` as JSON: the colours of a trail of ``count`` vertices, encoded once."""
    return _encode(list(fade(count, rgb)))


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
        """The trail up to the current position ``(x, y)``, faded from its oldest point.

        Its points and colours are pre-encoded JSON (``msgspec.Raw``, cast to the fields' types): the line is
        for encoding, where msgspec writes them verbatim, not for reading back (``points`` is).
        """
        count = len(self._points) + 1
        head = _encode(Point3(round(x, 3), round(y, 3), 0.0))
        points = msgspec.Raw(b"[" + self._sampled + head + b"]")
        colors = msgspec.Raw(encoded_fade(count, self.rgb))
        newest = fade(count, self.rgb)[-1]
        return LinePrimitive(
            LINE_STRIP, IDENTITY, TRAIL_THICKNESS, False, cast(list[Point3], points), newest,
            colors=cast(list[Color], colors),
        )  # fmt: skip
