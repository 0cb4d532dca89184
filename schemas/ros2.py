"""The fleet file's ROS 2 tables: the robots' ROS 2 network (``[ros2]``) and each ROS 2 robot (``[robots.ros2]``).

    [ros2]                              # optional; defaults shown
    connect = ["tcp/127.0.0.1:7447"]    # the robots' rmw_zenohd router(s)
    domain_id = 0

    [[robots]]
    id = "tb3"
    [robots.ros2]
    namespace = "/tb3"                  # topics /tb3/odom and /tb3/cmd_vel
    cmd_vel_type = "TwistStamped"       # "Twist" | "TwistStamped" | "auto"

A robot with a ``[robots.ros2]`` table is not simulated: the ``ros2-adapter``
service reads its ``nav_msgs/msg/Odometry`` and drives it with velocity
commands (docs/ros2.md).
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Literal

import msgspec

from .errors import ConfigError

CmdVelType = Literal["Twist", "TwistStamped", "auto"]
"""The message a robot's base takes on its cmd_vel topic; ``auto`` reads it from the robot's subscription."""
VelocityFeedback = Literal["commanded", "measured"]
"""Which velocity the controller is told a tracking robot has: the one it is commanded, or its odometry's twist."""
KeyFormat = Literal["rmw_zenoh", "ros2dds"]
"""How ROS 2 topics appear on Zenoh: rmw_zenoh's keys (domain, type, hash), or zenoh-bridge-ros2dds's (the name)."""

DomainId = Annotated[int, msgspec.Meta(ge=0, le=232, description="ROS_DOMAIN_ID, 0-232")]

_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_NAMESPACE = re.compile(rf"^/(?:{_TOKEN}(?:/{_TOKEN})*)?$")
_TOPIC = re.compile(rf"^/?{_TOKEN}(?:/{_TOKEN})*$")


def _check_namespace(owner: str, namespace: str) -> None:
    """A ROS 2 namespace: absolute, tokens of letters, digits and underscores not starting with a digit."""
    if not _NAMESPACE.match(namespace):
        raise ConfigError(
            f"{owner}.namespace {namespace!r} is not a ROS 2 namespace: '/' or '/name[/name...]', each name of "
            "letters, digits and '_', not starting with a digit, no trailing '/'"
        )


def _check_topic(owner: str, field: str, topic: str) -> None:
    if "//" in topic or topic.startswith("~") or not _TOPIC.match(topic):
        raise ConfigError(
            f"{owner}.{field} {topic!r} is not a ROS 2 topic name: 'name[/name...]' relative to the namespace "
            "(or '/name...' absolute), each name of letters, digits and '_', not starting with a digit"
        )


class Ros2Network(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[ros2]``: where the robots' ROS 2 graph is reached (their rmw_zenohd router) and its domain."""

    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    """Zenoh endpoints of the robots' router(s); ``zentrack fleet launch --ros2-connect`` overrides them."""
    domain_id: DomainId = 0
    """ROS_DOMAIN_ID of the robots: the first chunk of every rmw_zenoh key."""
    mode: Literal["client", "peer"] = "client"
    """How the adapter's ROS 2 session joins the robots' router: as a client (all traffic through the
    router), or as a peer (rmw_zenoh's own mode: the router introduces it, then peers connect directly)."""
    zenoh_config: str | None = None
    """A Zenoh JSON5 config for the ROS 2 session (relative to the fleet file): TLS certificates or a
    user and password for a secured router; ``connect`` and ``mode`` above still apply over it."""

    def __post_init__(self) -> None:
        if not self.connect:
            raise ConfigError("ros2.connect needs at least one endpoint, e.g. 'tcp/192.168.1.20:7447'")
        for endpoint in self.connect:
            if not re.match(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$", endpoint):
                raise ConfigError(f"ros2.connect {endpoint!r} is not a Zenoh endpoint such as 'tcp/HOST:7447'")


class Ros2Robot(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[robots.ros2]``: one ROS 2 robot's topics, the type its base takes, and where its odom frame is."""

    namespace: str = "/"
    """The robot's namespace; its topics are ``<namespace>/<odom_topic>`` and ``<namespace>/<cmd_vel_topic>``."""
    odom_topic: str = "odom"
    """``nav_msgs/msg/Odometry`` topic, relative to the namespace (absolute when it starts with '/')."""
    cmd_vel_topic: str = "cmd_vel"
    """Velocity command topic, relative to the namespace (absolute when it starts with '/')."""
    cmd_vel_type: CmdVelType = "TwistStamped"
    """Jazzy's ``diff_drive_controller`` takes ``TwistStamped`` only; Nav2/TurtleBot setups often ``Twist``."""
    key_format: KeyFormat = "rmw_zenoh"
    odom_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Pose (x m, y m, θ rad) of the robot's odom frame in the fleet's frame."""
    goal_pose_topic: str = "goal_pose"
    """``geometry_msgs/msg/PoseStamped`` goals taken as ``goto`` missions ("" : none taken)."""
    plan_topic: str = "plan"
    """``nav_msgs/msg/Path`` goals taken as ``waypoints`` missions ("": none taken; a robot running Nav2
    publishes its own planner's path on ``plan``, so set another name or "" there)."""
    velocity_feedback: VelocityFeedback = "commanded"
    """The velocity (v, ω) the controller is told while the robot tracks: ``commanded`` (the law's own state,
    eq. 9; a base's lag stays out of the loop) or ``measured`` (the odometry's twist)."""

    def __post_init__(self) -> None:
        owner = "ros2"
        _check_namespace(owner, self.namespace)
        _check_topic(owner, "odom_topic", self.odom_topic)
        _check_topic(owner, "cmd_vel_topic", self.cmd_vel_topic)
        named = {"odom_topic": self.odom_topic, "cmd_vel_topic": self.cmd_vel_topic}
        for field in ("goal_pose_topic", "plan_topic"):
            topic = getattr(self, field)
            if topic:
                _check_topic(owner, field, topic)
                named[field] = topic
        seen: dict[str, str] = {}
        for field, topic in named.items():
            if topic in seen:
                raise ConfigError(f"{owner}: {seen[topic]} and {field} are both {topic!r}")
            seen[topic] = field
        if not all(math.isfinite(v) for v in self.odom_origin):
            raise ConfigError(f"{owner}.odom_origin must be three finite numbers (x, y, theta), got {self.odom_origin}")

    def topic(self, name: str) -> str:
        """The fully qualified name of ``name`` (relative to the namespace unless absolute)."""
        if name.startswith("/"):
            return name
        return f"{self.namespace.rstrip('/')}/{name}"

    @property
    def odom(self) -> str:
        return self.topic(self.odom_topic)

    @property
    def cmd_vel(self) -> str:
        return self.topic(self.cmd_vel_topic)

    @property
    def goal_pose(self) -> str | None:
        return self.topic(self.goal_pose_topic) if self.goal_pose_topic else None

    @property
    def plan(self) -> str | None:
        return self.topic(self.plan_topic) if self.plan_topic else None
