"""A robot's active mission drawn in the scene: an arrow on its goal, and a waypoints mission's line through
its points (from the planner's ``MissionStatus``: the mission's ``spec``). A route's pieces start where the
reference was when it took effect, which the status does not say: it gets no drawing."""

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
    robot_id: str, rgb: tuple[float, float, float], status: MissionStatus, stamp: Time
) -> SceneEntity | None:
    """The entity of a robot's mission while it is active or queued; None when there is nothing to draw."""
    spec = status.spec
    if status.state not in DRAWN_STATES or not isinstance(spec, Goto | Waypoints):
        return None
    color = Color(*rgb, 1.0)
    if isinstance(spec, Goto):
        goal, heading, lines = (spec.x, spec.y), spec.theta, []
    else:
        points = [Point3(x, y, 0.02) for x, y in spec.points]
        goal = spec.points[-1]
        before = spec.points[-2] if len(spec.points) > 1 else spec.points[-1]
        heading = math.atan2(goal[1] - before[1], goal[0] - before[0]) if before != goal else 0.0
        lines = [LinePrimitive(LINE_STRIP, IDENTITY, 0.04, False, points, Color(*rgb, 0.6))]
    pose = Pose(Vector3(goal[0], goal[1], 0.05), Quaternion(0.0, 0.0, math.sin(heading / 2), math.cos(heading / 2)))
    return SceneEntity(
        timestamp=stamp, frame_id=WORLD_FRAME, id=mission_id(robot_id), lifetime=Duration(0, 0), frame_locked=False,
        metadata=[KeyValuePair("robot_id", robot_id), KeyValuePair("mission", status.mission),
                  KeyValuePair("kind", status.kind)],
        arrows=[ArrowPrimitive(pose, 0.8, 0.08, 0.3, 0.25, color)], lines=lines,
    )  # fmt: skip


def mission_deletion(robot_id: str, stamp: Time) -> dict[str, Any]:
    """A ``foxglove.SceneEntityDeletion`` of the robot's mission entity (type 0: the entity of that id)."""
    return {"timestamp": {"sec": stamp.sec, "nsec": stamp.nsec}, "type": 0, "id": mission_id(robot_id)}
