"""Every robot's fading trail: its recent positions, sampled at a fixed spacing of view frames.

A trail is a line strip in the world frame whose vertices carry their own
colour: the oldest point is transparent and each newer one more opaque, so
the line fades out behind the robot. Its last vertex is the robot's current
position, so the trail follows the robot smoothly between samples. Each is a
``foxglove.SceneEntity`` of its own (id ``<robot>/trail``), as in a
recording's scene.

A 1,000-robot frame holds 1,000 trail entities of about 20 points: made and
encoded point by point every frame, they were the viewer's largest cost.
So ``Trails`` keeps what does not change between frames encoded: each
sample of every robot's position (a point, encoded when sampled; an empty
string for a robot that had no odometry yet), each robot's colours for its
count, and everything around its line. A frame encodes one point per robot
and puts the bytes of all entities together in one join (``encoded.py``).
``Trails.line`` and ``Trails.entity`` are the same trails as structs, the
definition the bytes are checked against (``tests/test_viewer_logic.py``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from functools import cache

import numpy as np

from ..logs.foxglove import (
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
from ..logs.layout import WORLD_FRAME
from .encoded import encode, numbers_json, records_json, split_template

TRAIL_THICKNESS = 0.04
"""m: thinner than the reference path's 0.05, so both stay visible where they overlap."""

DECIMALS = 3
"""A trail's points are kept to the millimetre: a third of the digits to send."""


@cache
def fade(count: int, rgb: tuple[float, float, float]) -> tuple[Color, ...]:
    """``count`` colours of ``rgb`` from transparent (oldest) to opaque (newest); cached: the same every frame."""
    r, g, b = rgb
    return tuple(Color(r, g, b, round((i + 1) / count, 3)) for i in range(count))


@cache
def _encoded_colors(count: int, rgb: tuple[float, float, float]) -> tuple[bytes, bytes]:
    """The newest colour and all the colours of a trail of ``count`` vertices, encoded once."""
    colors = fade(count, rgb)
    return encode(colors[-1]), encode(list(colors))


_NO_COLOR = Color(0.0, 0.0, 0.0, 0.0)
_ZERO_TIME = encode(Time(0, 0))


def _line_parts() -> tuple[bytes, bytes, bytes, bytes]:
    """A trail's line as JSON around its points, its newest colour and its colours: msgspec's own encoding
    of a template with none of them, cut where they go."""
    head, between, empty, tail = split_template(
        encode(LinePrimitive(LINE_STRIP, IDENTITY, TRAIL_THICKNESS, False, [], _NO_COLOR, colors=[])),
        b'"points":[', b'],"color":' + encode(_NO_COLOR) + b',"colors":', b"[]",
    )  # fmt: skip
    if between or empty:
        raise AssertionError("the line's fields are not where they were")  # msgspec changed its layout
    return head + b'"points":[', b'],"color":', b',"colors":', tail


def _point_parts() -> tuple[bytes, bytes, bytes]:
    """A point as JSON around its x and its y."""
    start, between, tail = split_template(encode(Point3(0.0, 0.0, 0.0)), b'"x":0.0', b',"y":0.0')
    if between:
        raise AssertionError("a point's fields are not where they were")  # msgspec changed its layout
    return start + b'"x":', b',"y":', tail


_LINE = _line_parts()
_POINT = _point_parts()


def trail_entity(robot_id: str, stamp: Time, lines: list[LinePrimitive]) -> SceneEntity:
    """A robot's trail entity as a struct, with its ``lines`` (one: the trail)."""
    return SceneEntity(
        timestamp=stamp, frame_id=WORLD_FRAME, id=f"{robot_id}/trail", lifetime=Duration(0, 0),
        frame_locked=False, metadata=[KeyValuePair("robot_id", robot_id)], lines=lines,
    )  # fmt: skip


def _entity_parts(robot_id: str) -> tuple[bytes, bytes]:
    """A robot's trail entity as JSON between its stamp and its line, and after its line."""
    start, after_stamp, tail = split_template(
        encode(trail_entity(robot_id, Time(0, 0), [])), b'{"timestamp":' + _ZERO_TIME, b'"lines":[]'
    )
    if start:
        raise AssertionError("an entity's timestamp is not its first field")  # msgspec changed its layout
    return after_stamp + b'"lines":[', b"]" + tail


class Trails:
    """The last ``points`` sampled positions of each of a fleet's robots (by index), and their entities."""

    def __init__(self, robot_ids: Sequence[str], colors: Sequence[tuple[float, float, float]], points: int) -> None:
        if points < 1:
            raise ValueError(f"a trail holds at least one point, got {points}")
        count = len(robot_ids)
        self.robot_ids = list(robot_ids)
        self.colors = list(colors)
        self.capacity = points
        # Oldest first, each sample: every robot's point encoded (b"" where it had no odometry yet), whether it
        # had, and the rounded positions (the struct form's).
        self._samples: deque[tuple[list[bytes], np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=points)
        self._none = np.zeros(count, dtype=np.intp)
        # Around the stamp, the points and the colours, per robot: the line's head goes after the stamp's part.
        parts = [_entity_parts(rid) for rid in robot_ids]
        self._after_stamp = [after + _LINE[0] for after, _ in parts]
        self._after_colors = [_LINE[3] + tail for _, tail in parts]

    def __len__(self) -> int:
        return len(self.robot_ids)

    @property
    def counts(self) -> np.ndarray:
        """The samples each robot's trail holds."""
        held = [h for _, h, _, _ in self._samples]
        return np.asarray(np.sum(held, axis=0, dtype=np.intp)) if held else self._none

    def sample(self, held: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
        """Keep each robot's position (fleet-wide columns; only where ``held``); the oldest goes once full."""
        xs, ys = np.round(x, DECIMALS), np.round(y, DECIMALS)
        open_, between, close = _POINT
        encoded = [
            open_ + px + between + py + close + b"," if h else b""
            for h, px, py in zip(held.tolist(), numbers_json(xs), numbers_json(ys), strict=True)
        ]
        self._samples.append((encoded, held.copy(), xs, ys))  # the oldest goes once full (maxlen)

    def points(self, index: int, x: float, y: float) -> list[Point3]:
        """Robot ``index``'s trail vertices up to its current position ``(x, y)``, oldest first."""
        kept = [Point3(float(xs[index]), float(ys[index]), 0.0) for _, held, xs, ys in self._samples if held[index]]
        return [*kept, Point3(float(np.round(x, DECIMALS)), float(np.round(y, DECIMALS)), 0.0)]

    def line(self, index: int, x: float, y: float) -> LinePrimitive:
        """Robot ``index``'s trail up to its current position, faded from its oldest point: the struct form."""
        points = self.points(index, x, y)
        colors = list(fade(len(points), self.colors[index]))
        return LinePrimitive(LINE_STRIP, IDENTITY, TRAIL_THICKNESS, False, points, colors[-1], colors=colors)

    def entity(self, index: int, stamp: Time, x: float, y: float) -> SceneEntity:
        """Robot ``index``'s trail entity as a struct."""
        return trail_entity(self.robot_ids[index], stamp, [self.line(index, x, y)])

    def entities_json(self, stamp: Time, at: np.ndarray, x: np.ndarray, y: np.ndarray) -> bytes:
        """The trail entities of the robots at indices ``at`` up to their current positions (fleet-wide
        columns ``x``, ``y``), comma-separated: the bytes of ``entity`` for each, encoded."""
        picks = at.tolist()
        whole = len(picks) == len(self.robot_ids)  # every robot: the lists as they are, no picking

        def pick(values: list[bytes]) -> list[bytes]:
            return values if whole else [values[i] for i in picks]

        colors = [
            _encoded_colors(count + 1, self.colors[i]) for i, count in zip(picks, self.counts[at].tolist(), strict=True)
        ]
        open_, between, close = _POINT
        return records_json(len(picks), (
            b'{"timestamp":' + encode(stamp), pick(self._after_stamp), *(pick(sample[0]) for sample in self._samples),
            open_, numbers_json(np.round(x[at], DECIMALS)), between, numbers_json(np.round(y[at], DECIMALS)),
            close + _LINE[1], [newest for newest, _ in colors], _LINE[2], [every for _, every in colors],
            pick(self._after_colors),
        ))  # fmt: skip
