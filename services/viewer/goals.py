"""A goal published from Foxglove, as a mission: which robot, and the ``Goto`` it asks for (no I/O here).

A Foxglove client (the 3D panel's publish tool) publishes a pose on
``/<robot>/goal_pose``, JSON-encoded, as a ``geometry_msgs/msg/PoseStamped``
(``{"header": {"frame_id": ...}, "pose": {...}}``) or a
``foxglove.PoseInFrame`` (``{"frame_id": ..., "pose": {...}}``). The
pose becomes a ``goto`` to (x, y) heading the quaternion's yaw. The frame
rule is the ROS 2 adapter's: ``map``, ``world`` (the scene's frame) or an
empty ``frame_id`` is the fleet's frame; anything else is refused, since no
transform to it is known. A refusal is a ``GoalRefusedError`` with its reason,
which the viewer counts (``REFUSALS``); nothing here raises anything else
on bad input.
"""

from __future__ import annotations

import json
import math
from typing import Any

import msgspec

from ...schemas.missions import Goto
from ..logs.layout import WORLD_FRAME

GOAL_TOPIC = "goal_pose"
"""The last part of the topic a goal is published on: ``/<robot>/goal_pose``."""
FLEET_FRAMES = frozenset({"", "map", WORLD_FRAME})
"""The ``frame_id``s that name the fleet's frame (the viewer's scene is drawn in ``world``)."""
POSE_IN_FRAME = "foxglove.PoseInFrame"
POSE_STAMPED = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/PoseStamped")
MAX_GOAL_BYTES = 65_536
"""A pose is a few hundred bytes: anything larger is refused unread."""

REFUSALS = (
    "unknown_topic",  # not /<robot>/goal_pose
    "unknown_robot",  # /<robot>/goal_pose for a robot not of the fleet
    "wrong_encoding",  # a channel not advertised as JSON, or an unknown schema
    "malformed",  # not JSON, or not the shape of its schema
    "not_finite",  # NaN or an infinity in the pose
    "zero_quaternion",  # an orientation of norm 0: no heading
    "unknown_frame",  # a frame_id that is not the fleet's frame
    "out_of_range",  # a position the missions refuse (schemas/missions.py)
    "busy",  # more goals waiting than the viewer holds
    "no_planner",  # no planner answered the mission
    "refused",  # the planner answered, and refused it
)
"""Every reason a goal is refused for, as counted in the viewer's health (``goals.refused``)."""


class GoalRefusedError(Exception):
    """A goal not taken: ``reason`` (one of ``REFUSALS``) and, for people, ``detail``."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class _Point(msgspec.Struct):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class _Orientation(msgspec.Struct):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0


class _Pose(msgspec.Struct):
    position: _Point
    orientation: _Orientation


class _Header(msgspec.Struct):
    frame_id: str = ""


class _PoseStamped(msgspec.Struct):
    header: _Header
    pose: _Pose


class _PoseInFrame(msgspec.Struct):
    pose: _Pose
    frame_id: str = ""


def goal_robot(topic: str, robots: frozenset[str]) -> str:
    """The robot a goal topic names (``/<robot>/goal_pose``); ``GoalRefusedError`` for any other topic."""
    parts = topic.strip("/").split("/")
    if len(parts) != 2 or parts[1] != GOAL_TOPIC or not parts[0]:
        raise GoalRefusedError("unknown_topic", f"{topic!r} is not /<robot>/{GOAL_TOPIC}")
    if parts[0] not in robots:
        raise GoalRefusedError("unknown_robot", f"{topic!r}: no robot {parts[0]!r} in the fleet")
    return parts[0]


def yaw_of(x: float, y: float, z: float, w: float) -> float:
    """The heading (rotation about z, in (-π, π]) of the quaternion (x, y, z, w), normalised first.

    ``GoalRefusedError`` (``zero_quaternion``) when its norm is 0 (or too small to normalise): it has no heading.
    """
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not norm > 1e-9:
        raise GoalRefusedError("zero_quaternion", f"orientation ({x}, {y}, {z}, {w}) has norm {norm}")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def decode_goal(data: bytes, *, schema_name: str = "", encoding: str = "json") -> Goto:
    """The ``goto`` a published pose asks for; ``GoalRefusedError`` with the reason when it is refused.

    ``schema_name`` is the client channel's: ``foxglove.PoseInFrame`` or a ``PoseStamped``; left empty,
    the shape tells (a ``header`` field: a PoseStamped).
    """
    if encoding != "json":
        raise GoalRefusedError("wrong_encoding", f"the channel's encoding is {encoding!r}, not json")
    if schema_name and schema_name != POSE_IN_FRAME and schema_name not in POSE_STAMPED:
        raise GoalRefusedError("wrong_encoding", f"schema {schema_name!r} is not a PoseStamped or {POSE_IN_FRAME}")
    if len(data) > MAX_GOAL_BYTES:
        raise GoalRefusedError("malformed", f"{len(data)} bytes: a pose is at most {MAX_GOAL_BYTES}")
    try:
        # The standard library reads NaN and Infinity, which msgspec's strict JSON would call malformed:
        # a pose that holds one is refused for what it is.
        document: Any = json.loads(data)
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError is a ValueError
        raise GoalRefusedError("malformed", f"not JSON: {exc}") from None
    stamped = schema_name in POSE_STAMPED or (not schema_name and isinstance(document, dict) and "header" in document)
    try:
        if stamped:
            stamped_pose = msgspec.convert(document, _PoseStamped)
            frame, pose = stamped_pose.header.frame_id, stamped_pose.pose
        else:
            in_frame = msgspec.convert(document, _PoseInFrame)
            frame, pose = in_frame.frame_id, in_frame.pose
    except msgspec.ValidationError as exc:
        raise GoalRefusedError("malformed", f"not a {'PoseStamped' if stamped else POSE_IN_FRAME}: {exc}") from None
    position, orientation = pose.position, pose.orientation
    numbers = (position.x, position.y, position.z, orientation.x, orientation.y, orientation.z, orientation.w)
    if not all(math.isfinite(n) for n in numbers):
        raise GoalRefusedError("not_finite", f"pose {numbers} holds NaN or an infinity")
    if frame not in FLEET_FRAMES:
        raise GoalRefusedError("unknown_frame", f"frame_id {frame[:100]!r} is not the fleet's (map, world or empty)")
    theta = yaw_of(orientation.x, orientation.y, orientation.z, orientation.w)
    try:
        return msgspec.convert({"kind": "goto", "x": position.x, "y": position.y, "theta": theta}, Goto)
    except msgspec.ValidationError as exc:
        raise GoalRefusedError("out_of_range", str(exc)) from None
