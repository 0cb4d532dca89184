"""A robot that shared space holds back, drawn in the scene: its disc in a waiting colour with why, and the
section it waits for (docs/traffic.md).

Both come from the ``traffic`` of the planner's ``MissionStatus``: the disc (the robot's
``robot_radius``) and its label (``waiting for r7``, ``deadlock: waiting for r7``) are locked to the
robot's frame, so they move with it as it brakes; the section is a line in ``world`` along the robot's
own path, from where it stops to where the section ends. A status without a hold deletes both. The
live view and the recording draw them alike (``viewer/logic.py``, ``recorder/logic.py``).
"""

from __future__ import annotations

from typing import Any

from ...schemas.missions import MissionStatus
from .foxglove import IDENTITY, LINE_STRIP, Color, Duration, KeyValuePair, LinePrimitive, Point3, SceneEntity, Time
from .layout import WORLD_FRAME

WAITING_RGB = (1.0, 0.65, 0.0)
"""Amber: a robot that waits for another to pass."""
DEADLOCK_RGB = (0.9, 0.1, 0.1)
"""Red: a robot of a deadlock (no wait of it can end by itself)."""


def hold_id(robot_id: str) -> str:
    """The entity of a held robot's disc and label (in its own frame)."""
    return f"{robot_id}/traffic"


def section_id(robot_id: str) -> str:
    """The entity of the section a held robot waits for (in ``world``)."""
    return f"{robot_id}/traffic_section"


def _label(text: str, rgb: tuple[float, float, float]) -> dict[str, Any]:
    """A ``foxglove.TextPrimitive`` above the robot, facing the camera."""
    return {
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.6}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "billboard": True, "font_size": 14.0, "scale_invariant": True,
        "color": {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": 1.0}, "text": text,
    }  # fmt: skip


def _disc(radius: float, rgb: tuple[float, float, float]) -> dict[str, Any]:
    """A ``foxglove.CylinderPrimitive``: the robot's footprint, flat on the ground."""
    return {
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.01}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "size": {"x": 2.0 * radius, "y": 2.0 * radius, "z": 0.02}, "bottom_scale": 1.0, "top_scale": 1.0,
        "color": {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": 0.55},
    }  # fmt: skip


def traffic_entities(robot_id: str, radius: float, status: MissionStatus, stamp: Time) -> list[SceneEntity]:
    """The entities of a held robot (its disc and label; the section it waits for, when the status has
    one), or none when shared space does not hold it back."""
    hold = status.traffic
    if hold is None:
        return []
    rgb = DEADLOCK_RGB if hold.deadlock else WAITING_RGB
    metadata = [KeyValuePair("robot_id", robot_id), KeyValuePair("waits_for", hold.waits_for),
                KeyValuePair("deadlock", ",".join(hold.deadlock))]  # fmt: skip
    forever = Duration(0, 0)
    out = [
        SceneEntity(
            timestamp=stamp, frame_id=robot_id, id=hold_id(robot_id), lifetime=forever, frame_locked=True,
            metadata=metadata, cylinders=[_disc(radius, rgb)], texts=[_label(hold.reason, rgb)],
        )
    ]  # fmt: skip
    if len(hold.section) >= 2:
        points = [Point3(x, y, 0.03) for x, y in hold.section]
        line = LinePrimitive(LINE_STRIP, IDENTITY, 0.12, False, points, Color(*rgb, 0.8))
        out.append(SceneEntity(timestamp=stamp, frame_id=WORLD_FRAME, id=section_id(robot_id), lifetime=forever,
                               frame_locked=False, metadata=metadata, lines=[line]))  # fmt: skip
    return out


def traffic_deletions(robot_id: str, stamp: Time, *, keep: list[SceneEntity]) -> list[dict[str, Any]]:
    """``foxglove.SceneEntityDeletion`` of the robot's hold entities that ``keep`` does not draw again (for a
    robot drawn held before)."""
    drawn = {entity.id for entity in keep}
    return [
        {"timestamp": {"sec": stamp.sec, "nsec": stamp.nsec}, "type": 0, "id": entity}
        for entity in (hold_id(robot_id), section_id(robot_id))
        if entity not in drawn
    ]
