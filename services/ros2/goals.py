"""ROS 2 goals as fleet missions, apart from Zenoh: which frame a goal is in, and the mission it becomes.

A robot is given work in ROS 2 by a ``geometry_msgs/msg/PoseStamped`` on
``<namespace>/goal_pose`` (RViz's "2D Goal Pose", Foxglove's "Publish pose")
or a ``nav_msgs/msg/Path`` on ``<namespace>/plan``. The fleet's missions are
in the fleet's frame, so each goal is placed there by its ``header.frame_id``:

* ``map``, ``world`` or empty: the fleet's frame, taken as it is;
* ``odom`` or ``<namespace>/odom`` (the namespace without its leading ``/``,
  as tf frames are written, or with it): the robot's odom frame, moved into
  the fleet's by the robot's ``odom_origin`` as its odometry is;
* anything else: refused (``unknown_frame``), since no transform to it is known.

A pose becomes a ``goto``; a path ``waypoints`` through its poses' positions,
coming to rest at the last heading the last pose's.
"""

from __future__ import annotations

import math
import threading
from collections import Counter

from ...schemas.health import Ros2GoalCounts
from ...schemas.missions import MAX_WAYPOINTS, Goto, Mission, Waypoints
from ..core.angles import wrap_angle
from ..runtime.counters import Counters
from .cdr import POSE_STAMPED, CdrError, GoalPath, GoalPose, decode_path, decode_pose_stamped

FLEET_FRAMES = frozenset({"map", "world", ""})
"""Frame ids taken as the fleet's frame."""


def odom_frames(namespace: str) -> frozenset[str]:
    """The frame ids taken as robot ``namespace``'s odom frame: ``odom``, ``tb3/odom`` and ``/tb3/odom``."""
    inner = namespace.strip("/")
    return frozenset({"odom", f"{inner}/odom", f"/{inner}/odom"} if inner else {"odom", "/odom"})


class GoalFrames:
    """One robot's frames: the fleet's, its odom frame (at ``odom_origin`` in the fleet's), nothing else."""

    def __init__(self, namespace: str, odom_origin: tuple[float, float, float]) -> None:
        self.odom = odom_frames(namespace)
        self.x0, self.y0, self.theta0 = odom_origin
        self._c, self._s = math.cos(self.theta0), math.sin(self.theta0)

    def to_fleet(self, frame_id: str, x: float, y: float, theta: float) -> tuple[float, float, float]:
        """(x, y, θ) in ``frame_id`` as the fleet's frame has it; ``CdrError`` (``unknown_frame``) otherwise."""
        if frame_id in FLEET_FRAMES:
            return x, y, float(wrap_angle(theta))
        if frame_id in self.odom:
            return (
                self.x0 + self._c * x - self._s * y,
                self.y0 + self._s * x + self._c * y,
                float(wrap_angle(theta + self.theta0)),
            )
        known = ", ".join(repr(f) for f in sorted(FLEET_FRAMES | self.odom))
        raise CdrError("unknown_frame", f"frame_id {frame_id!r} is none of {known}")

    def goto(self, goal: GoalPose) -> Goto:
        """The ``goto`` a pose goal is: come to rest at it, in the fleet's frame."""
        x, y, theta = self.to_fleet(goal.frame_id, goal.x, goal.y, goal.theta)
        return Goto(x=x, y=y, theta=theta)

    def waypoints(self, path: GoalPath) -> Waypoints:
        """The ``waypoints`` a path is: through its positions, at rest at the last with the last pose's heading."""
        placed = [self.to_fleet(path.frame_id, x, y, 0.0) for x, y in path.points]
        _, _, theta = self.to_fleet(path.frame_id, 0.0, 0.0, path.theta)
        return Waypoints(points=[(x, y) for x, y, _ in placed], theta=theta)


def goal_mission(frames: GoalFrames, ros_type: str, payload: bytes | memoryview) -> Mission:
    """The mission a CDR goal of ``ros_type`` (PoseStamped or Path) is, in the fleet's frame; ``CdrError``
    with the refusal's reason for anything that is not a goal this robot can be given."""
    if ros_type == POSE_STAMPED:
        return frames.goto(decode_pose_stamped(payload))
    return frames.waypoints(decode_path(payload, max_poses=MAX_WAYPOINTS))


class GoalCounts:
    """Goals relayed as missions: accepted by the planner, and refused by reason (safe from any thread)."""

    def __init__(self, counters: Counters) -> None:
        self.counters = counters
        self._lock = threading.Lock()
        self.accepted = 0
        self.refused: Counter[str] = Counter()

    def accept(self) -> None:
        with self._lock:
            self.accepted += 1

    def tally(self, reason: str) -> None:
        """Count a goal refused for ``reason`` (its message already counted and logged as rejected)."""
        with self._lock:
            self.refused[reason] += 1

    def refuse(self, robot: str, source: str, reason: str, detail: str) -> None:
        """A goal that became no mission here (bad CDR, unknown frame, ...): counted as a goal refused and as
        a rejected message, logged; nothing is sent."""
        self.tally(reason)
        self.counters.reject(reason, f"{robot}: goal on {source} refused: {detail}")

    def health(self) -> Ros2GoalCounts:
        with self._lock:
            return Ros2GoalCounts(accepted=self.accepted, refused=dict(self.refused))
