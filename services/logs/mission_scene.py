"""A robot's active mission drawn in the scene: its path still to go and an arrow on its goal.

Both come from the planner's ``MissionStatus``: its ``path`` (points along
the planned path, start to end) and its ``spec`` (a goto's goal pose). The
live view draws the path from the point the robot's reference has reached
(``start``); a recording draws it whole from where the mission took effect.
A status without a path (an older planner's) draws a goto's goal and a
waypoints mission's line through its points.
"""

from __future__ import annotations

import math
from typing import Any

from ...schemas.missions import Goto, MissionStatus, Waypoints
from .foxglove import (
    IDENTITY,
    LINE_STRIP,
    ArrowPrimitive,
    Color,
    Duration,
    KeyValuePair,
    LinePrimitive,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    Time,
    Vector3,
)
from .layout import WORLD_FRAME

DRAWN_STATES = ("active", "queued")


def mission_id(robot_id: str) -> str:
    return f"{robot_id}/mission"


def mission_entity(
    robot_id: str, rgb: tuple[float, float, float], status: MissionStatus, stamp: Time, start: int = 0
) -> SceneEntity | None:
    """The entity of a robot's mission while it is active or queued, its path from point ``start`` on; None
    when there is nothing to draw."""
    spec, path = status.spec, status.path
    if status.state not in DRAWN_STATES or spec is None:
        return None
    color = Color(*rgb, 1.0)
    line: list[tuple[float, float]] = path[min(start, len(path) - 2) :] if len(path) >= 2 else []
    if isinstance(spec, Goto):
        goal, heading = (spec.x, spec.y), spec.theta
    elif len(path) >= 2:
        goal, heading = path[-1], _heading_at_end(path)
        if isinstance(spec, Waypoints) and spec.theta is not None:
            heading = spec.theta
    elif isinstance(spec, Waypoints):
        line = list(spec.points) if len(spec.points) > 1 else []
        goal = spec.points[-1]
        before = spec.points[-2] if len(spec.points) > 1 else spec.points[-1]
        heading = math.atan2(goal[1] - before[1], goal[0] - before[0]) if before != goal else 0.0
    else:
        return None
    lines = []
    if line:
        points = [Point3(x, y, 0.02) for x, y in line]
        lines = [LinePrimitive(LINE_STRIP, IDENTITY, 0.04, False, points, Color(*rgb, 0.6))]
    pose = Pose(Vector3(goal[0], goal[1], 0.05), Quaternion(0.0, 0.0, math.sin(heading / 2), math.cos(heading / 2)))
    return SceneEntity(
        timestamp=stamp, frame_id=WORLD_FRAME, id=mission_id(robot_id), lifetime=Duration(0, 0), frame_locked=False,
        metadata=[KeyValuePair("robot_id", robot_id), KeyValuePair("mission", status.mission),
                  KeyValuePair("kind", status.kind)],
        arrows=[ArrowPrimitive(pose, 0.8, 0.08, 0.3, 0.25, color)], lines=lines,
    )  # fmt: skip


def _heading_at_end(path: list[tuple[float, float]]) -> float:
    """The direction of the path's last stretch (from the last point before its end that differs)."""
    end = path[-1]
    for before in reversed(path[:-1]):
        if before != end:
            return math.atan2(end[1] - before[1], end[0] - before[0])
    return 0.0


def reached(path: list[tuple[float, float]], start: int, x: float, y: float, window: int = 20) -> int:
    """The point of ``path`` nearest to (x, y) among the ``window`` from ``start`` on: how far along its
    drawing a robot's reference is (searched forward only, so a path that crosses itself is not cut back)."""
    ahead = path[start : start + window]
    if not ahead:
        return start
    distances = [(px - x) ** 2 + (py - y) ** 2 for px, py in ahead]
    return start + distances.index(min(distances))


def mission_deletion(robot_id: str, stamp: Time) -> dict[str, Any]:
    """A ``foxglove.SceneEntityDeletion`` of the robot's mission entity (type 0: the entity of that id)."""
    return {"timestamp": {"sec": stamp.sec, "nsec": stamp.nsec}, "type": 0, "id": mission_id(robot_id)}
