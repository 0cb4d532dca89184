"""The ROS 2 messages the adapter reads and writes, in CDR, through the ``rosbags`` type store.

ROS 2 puts messages on the wire as CDR (XCDR1): a 4-byte encapsulation header
(``00 01 00 00``: CDR, little-endian, no options) and the fields in order,
each aligned to its size relative to the end of the header. ``rosbags``
serialises and deserialises it from the message definitions of a ROS 2
distribution, and computes their RIHS01 type hashes (REP-2011) from the same
definitions, so nothing of the wire format is written by hand here.

Five messages are used: ``nav_msgs/msg/Odometry`` in, ``geometry_msgs/msg/Twist``
or ``geometry_msgs/msg/TwistStamped`` out, and the goals a robot is given in
ROS 2 (``geometry_msgs/msg/PoseStamped``, ``nav_msgs/msg/Path``), which
become missions. Their definitions are the same from Jazzy to Rolling, and so
are their hashes (``tests/test_ros2_codec.py`` checks them against rmw_zenoh's keys).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_JAZZY)

ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"

CMD_VEL_TYPES = {"Twist": TWIST, "TwistStamped": TWIST_STAMPED}
"""The fleet file's ``cmd_vel_type`` names and the ROS 2 types they stand for."""

TYPE_HASHES = {name: STORE.hash_rihs01(name) for name in (ODOMETRY, TWIST, TWIST_STAMPED, POSE_STAMPED, PATH)}
"""RIHS01 hash of each type, as rmw_zenoh puts it in keys and liveliness tokens."""

ENCAPSULATION = b"\x00\x01\x00\x00"
"""CDR little-endian, the header every payload starts with."""

_Time = STORE.types["builtin_interfaces/msg/Time"]
_Header = STORE.types["std_msgs/msg/Header"]
_Vector3 = STORE.types["geometry_msgs/msg/Vector3"]
_Twist = STORE.types[TWIST]
_TwistStamped = STORE.types[TWIST_STAMPED]


class CdrError(ValueError):
    """A payload that is not a valid message of the expected type; ``reason`` is the rejection's name."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class OdometrySample:
    """What the adapter takes from a ``nav_msgs/msg/Odometry``, in the robot's odom frame (REP-105).

    ``x``, ``y`` from ``pose.pose.position``; ``theta`` the yaw of ``pose.pose.orientation``;
    ``v`` = ``twist.twist.linear.x`` and ``omega`` = ``twist.twist.angular.z``, which REP-105 puts
    in the child (body) frame: forward speed and turn rate whatever the pose; ``stamp`` from
    ``header.stamp``, seconds since the Unix epoch.
    """

    stamp: float
    x: float
    y: float
    theta: float
    v: float
    omega: float


def yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """The rotation about z of a unit quaternion: atan2(2(w z + x y), 1 − 2(y² + z²)).

    The quaternion is normalised first, so a slightly denormalised one (float32 round trips) is read
    as what it means; a zero one has no yaw and is refused by the caller.
    """
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _deserialize(payload: bytes | memoryview, type_name: str) -> Any:
    """The message of a little-endian CDR payload of ``type_name``; ``CdrError`` (``bad_cdr``) for anything else."""
    if bytes(payload[:4]) != ENCAPSULATION:
        raise CdrError("bad_cdr", f"not little-endian CDR (header {bytes(payload[:4]).hex() or 'missing'})")
    try:
        return STORE.deserialize_cdr(payload, type_name)
    except (SerdeError, ValueError, IndexError, UnicodeDecodeError, OverflowError, MemoryError) as exc:
        raise CdrError("bad_cdr", f"not a {type_name}: {exc}") from None


def decode_odometry(payload: bytes | memoryview) -> OdometrySample:
    """The ``OdometrySample`` of a CDR ``nav_msgs/msg/Odometry``; ``CdrError`` for anything that is not one."""
    message: Any = _deserialize(payload, ODOMETRY)
    pose, twist = message.pose.pose, message.twist.twist
    q = pose.orientation
    values = (pose.position.x, pose.position.y, q.x, q.y, q.z, q.w, twist.linear.x, twist.angular.z)
    if not all(math.isfinite(v) for v in values):
        raise CdrError("non_finite", f"{ODOMETRY} with a NaN or infinite pose or twist")
    if q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w < 1e-12:
        raise CdrError("out_of_range", f"{ODOMETRY} with a zero orientation quaternion")
    stamp = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9
    return OdometrySample(
        stamp=stamp,
        x=pose.position.x,
        y=pose.position.y,
        theta=yaw(q.x, q.y, q.z, q.w),
        v=twist.linear.x,
        omega=twist.angular.z,
    )


UNIT_QUATERNION_TOLERANCE = 1e-3
"""How far from 1 a goal's quaternion norm may be: float32 round trips are ~1e-7; anything further is not a
rotation someone meant, and is refused rather than guessed at."""


@dataclass(frozen=True, slots=True)
class GoalPose:
    """A ``geometry_msgs/msg/PoseStamped`` goal: the pose (x m, y m, θ rad) in the frame ``frame_id``."""

    frame_id: str
    x: float
    y: float
    theta: float


@dataclass(frozen=True, slots=True)
class GoalPath:
    """A ``nav_msgs/msg/Path``: each pose's position, the last pose's heading, in the path's ``frame_id``."""

    frame_id: str
    points: list[tuple[float, float]]
    theta: float


def _goal_pose(type_name: str, pose: Any) -> tuple[float, float, float]:
    """(x, y, yaw) of a ``geometry_msgs/msg/Pose`` given as a goal: finite, its quaternion a unit one."""
    p, q = pose.position, pose.orientation
    if not all(math.isfinite(v) for v in (p.x, p.y, q.x, q.y, q.z, q.w)):
        raise CdrError("non_finite", f"{type_name} with a NaN or infinite pose")
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
        what = "a zero" if norm < 1e-6 else f"a non-unit (norm {norm:.6g})"
        raise CdrError("bad_quaternion", f"{type_name} with {what} orientation quaternion")
    return p.x, p.y, yaw(q.x, q.y, q.z, q.w)


def decode_pose_stamped(payload: bytes | memoryview) -> GoalPose:
    """The ``GoalPose`` of a CDR ``geometry_msgs/msg/PoseStamped``; ``CdrError`` (``bad_cdr``, ``non_finite``,
    ``bad_quaternion``) for anything that is not a goal."""
    message: Any = _deserialize(payload, POSE_STAMPED)
    x, y, theta = _goal_pose(POSE_STAMPED, message.pose)
    return GoalPose(frame_id=str(message.header.frame_id), x=x, y=y, theta=theta)


def decode_path(payload: bytes | memoryview, *, max_poses: int) -> GoalPath:
    """The ``GoalPath`` of a CDR ``nav_msgs/msg/Path``; ``CdrError`` as for a pose, and ``empty_path``,
    ``too_long`` (more than ``max_poses``) or ``mixed_frames`` (a pose stamped in a frame not the path's)."""
    message: Any = _deserialize(payload, PATH)
    frame_id = str(message.header.frame_id)
    if not message.poses:
        raise CdrError("empty_path", f"{PATH} without poses")
    if len(message.poses) > max_poses:
        raise CdrError("too_long", f"{PATH} of {len(message.poses)} poses, more than {max_poses}")
    points: list[tuple[float, float]] = []
    theta = 0.0
    for stamped in message.poses:
        own = str(stamped.header.frame_id)
        if own and own != frame_id:
            raise CdrError("mixed_frames", f"{PATH} in {frame_id!r} with a pose in {own!r}")
        x, y, theta = _goal_pose(PATH, stamped.pose)
        points.append((x, y))
    return GoalPath(frame_id=frame_id, points=points, theta=theta)


def _time(stamp: float) -> Any:
    sec = math.floor(stamp)
    nanosec = min(round((stamp - sec) * 1e9), 999_999_999)
    return _Time(sec=sec, nanosec=nanosec)


def encode_cmd_vel(type_name: str, *, v: float, omega: float, stamp: float, frame_id: str = "base_link") -> bytes:
    """A CDR ``Twist`` or ``TwistStamped`` (``type_name``) commanding forward speed ``v`` and turn rate ``omega``.

    Only ``linear.x`` and ``angular.z`` are set: a differential drive has no other degrees of freedom.
    A ``TwistStamped`` carries ``stamp`` (Unix seconds) and ``frame_id`` in its header.
    """
    twist = _Twist(linear=_Vector3(x=float(v), y=0.0, z=0.0), angular=_Vector3(x=0.0, y=0.0, z=float(omega)))
    if type_name == TWIST:
        return bytes(STORE.serialize_cdr(twist, TWIST))
    if type_name == TWIST_STAMPED:
        message = _TwistStamped(header=_Header(stamp=_time(stamp), frame_id=frame_id), twist=twist)
        return bytes(STORE.serialize_cdr(message, TWIST_STAMPED))
    raise ValueError(f"no velocity command type {type_name!r}")


def decode_cmd_vel(type_name: str, payload: bytes | memoryview) -> tuple[float, float, float | None]:
    """(v, ω, stamp or None) of a CDR ``Twist``/``TwistStamped``: what a robot does with a command."""
    message: Any = _deserialize(payload, type_name)
    if type_name == TWIST_STAMPED:
        stamp = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9
        return message.twist.linear.x, message.twist.angular.z, stamp
    return message.linear.x, message.angular.z, None
