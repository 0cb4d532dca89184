"""The ``/derived/<fleet>/paths`` scene: each robot's reference path drawn as a line, with markers on it.

A line or a circle is the arc of constant (v_t, ω_t) from the robot's start
posture, sampled with ``core.paths`` (the exact motion of eqs. 10-11); one
that closes within ``PATH_HORIZON_S`` (a full turn) is drawn as the whole
circle, any other for that long at first (the recorder draws it further as
the run goes on). A route or a trajectory is drawn whole, at once: one lap of
a loop, or up to where it comes to rest.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Protocol

import numpy as np

from ...schemas.config import ControllerParams, RobotSpec
from ...schemas.fleet import FleetConfig
from ..core.paths import RobotPaths
from .foxglove import (
    IDENTITY,
    LINE_STRIP,
    ArrowPrimitive,
    Color,
    CubePrimitive,
    Duration,
    KeyValuePair,
    LinePrimitive,
    Point3,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Time,
    Vector3,
)
from .layout import WORLD_FRAME, reference_frame

PALETTE = (
    (0.12, 0.47, 0.71), (1.00, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81),
)  # fmt: skip

PATH_HORIZON_S = 120.0
"""An open path (a line, or an arc slower than one turn in this time) is first drawn for this long."""
CIRCLE_POINTS = 129


PIECEWISE_POINT_S = 0.05
"""A route or a trajectory is drawn with a point every this many seconds of it (at most MAX_POINTS)."""
MAX_POINTS = 4000


@functools.lru_cache(maxsize=256)
def _paths(spec: RobotSpec, params: ControllerParams | None) -> RobotPaths:
    """One robot's path (cached: the recorder asks again as the run goes on, a trajectory is a file)."""
    return RobotPaths([spec], params)


def path_duration(spec: RobotSpec, horizon: float, params: ControllerParams | None = None) -> tuple[float, bool]:
    """How long a robot's reference path is drawn for, and whether that is all of it (a full turn of a
    circle, a lap of a loop, a route or a trajectory up to its rest)."""
    if spec.path in ("route", "trajectory", "idle"):
        return _paths(spec, params).duration(0, math.inf), True
    omega = spec.angular_rate
    if omega != 0.0 and 2.0 * math.pi / abs(omega) <= horizon:
        return 2.0 * math.pi / abs(omega), True
    return horizon, False


def path_end(spec: RobotSpec, duration: float, params: ControllerParams | None = None) -> tuple[float, float]:
    """Where a robot's reference is after ``duration`` seconds."""
    end = _paths(spec, params).at(duration)
    return float(end.x[0]), float(end.y[0])


def path_points(spec: RobotSpec, horizon: float, params: ControllerParams | None = None) -> list[Point3]:
    duration, _ = path_duration(spec, horizon, params)
    if spec.path in ("route", "trajectory", "idle"):
        count = int(min(MAX_POINTS, max(2, math.ceil(duration / PIECEWISE_POINT_S) + 1)))
    else:
        count = 2 if spec.angular_rate == 0.0 else CIRCLE_POINTS
    points = _paths(spec, params).at(np.linspace(0.0, duration, count)[:, None])
    return [Point3(float(x), float(y), 0.0) for x, y in zip(points.x[:, 0], points.y[:, 0], strict=True)]


class DrawnPath(Protocol):
    """What of a robot's path is drawn: for how long, whether that is all of it, and where it ends."""

    horizon: float
    closed: bool
    path_end: tuple[float, float]


GROW_AT = 0.8
"""An open path is drawn further (its horizon doubled) once its reference is past this share of it."""


def grow_if_near_end(spec: RobotSpec, drawn: DrawnPath, x: float, y: float) -> bool:
    """Draw an open path further once its reference (x, y) nears the end drawn; True if it grew.

    The recorder and the live viewer both draw paths this way, so a recording and a live view agree.
    """
    if drawn.closed:
        return False
    reach = math.hypot(drawn.path_end[0] - spec.x0, drawn.path_end[1] - spec.y0)
    if math.hypot(x - spec.x0, y - spec.y0) <= GROW_AT * reach:
        return False
    drawn.horizon *= 2.0
    duration, drawn.closed = path_duration(spec, drawn.horizon)
    drawn.path_end = path_end(spec, duration)
    return True


def scene_update(fleet: FleetConfig, horizons: Mapping[str, float], stamp_ns: int) -> SceneUpdate:
    """Every robot's reference path as a line in the world frame, a box on the robot, a ball on its reference."""
    stamp = Time.of(stamp_ns)
    forever = Duration(0, 0)
    entities = []
    controllers = fleet.robot_controllers()  # one pass: controller_for per robot looks each one up, O(N^2)
    for i, spec in enumerate(fleet.robots):
        r, g, b = PALETTE[i % len(PALETTE)]
        color = Color(r, g, b, 1.0)
        kind = spec.path
        entities.append(
            SceneEntity(
                timestamp=stamp, frame_id=WORLD_FRAME, id=f"{spec.id}/path", lifetime=forever, frame_locked=False,
                metadata=[KeyValuePair("robot_id", spec.id), KeyValuePair("path", kind)],
                lines=[LinePrimitive(LINE_STRIP, IDENTITY, 0.05, False,
                                    path_points(spec, horizons[spec.id], controllers[spec.id]), color)],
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
