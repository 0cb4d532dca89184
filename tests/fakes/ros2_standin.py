"""A stand-in ROS 2 robot that speaks rmw_zenoh's wire protocol, written only with zenoh-python and rosbags.

It is the independent other side of zentrack's ROS 2 bridge, so it must not import anything from ``zentrack``.
It behaves on the wire like a ROS 2 node using rmw_zenoh (Jazzy >= 0.2.4, Kilted, Rolling):

* data keys ``<domain>/<fully qualified topic without leading '/'>/<dds type>/<RIHS01 hash>``;
* CDR little-endian payloads with the 4-byte encapsulation header ``00 01 00 00``;
* a 33-byte attachment on every sample: zenoh-ext serialization of (int64 seq from 1, int64 source timestamp ns,
  16-byte gid as a LEB128-length-prefixed sequence); samples without a valid one are dropped and counted;
* liveliness tokens ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/...`` with ``/`` mangled to ``%``;
* a peer session connected to the router, multicast scouting off, timestamping on;
* an advanced publisher (reliable, congestion control DROP) and an advanced subscriber on the exact key.

The base is a unicycle whose velocity follows the last command through a first-order lag (time constant ``--lag``)
and the base's own acceleration limits, with a command timeout like diff_drive_controller's ``cmd_vel_timeout``.

Run: ``python tests/fakes/ros2_standin.py --connect tcp/127.0.0.1:7447 --duration 3 --out /tmp/robot.json``.
It prints ``READY <zid>`` once its tokens, publisher and subscriber are declared, and writes ``--out`` at exit
(also on SIGINT/SIGTERM), atomically.

Importable pieces: the type/hash constants, :func:`mangle`, :func:`data_key`, :func:`node_token`,
:func:`entity_token`, :func:`make_attachment`, :func:`parse_attachment`, :func:`encode_twist`,
:func:`decode_twist`, :func:`encode_odometry`, :func:`decode_odometry`, :func:`encode_pose_stamped`,
:func:`encode_path`, :func:`session_config`,
:class:`StandInConfig` and :class:`StandInRobot`.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from types import FrameType
from typing import Any, Literal

import numpy as np
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

# --------------------------------------------------------------------------------------------------------------------
# Types, hashes and names
# --------------------------------------------------------------------------------------------------------------------

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"

# RIHS01 hashes as rmw_zenoh (rosidl) computes them for Jazzy/Kilted/Rolling; checked against rosbags below.
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
TWIST_STAMPED_HASH = "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
ODOMETRY_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
POSE_STAMPED_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
PATH_HASH = "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b"

TYPE_HASHES: dict[str, str] = {
    TWIST: TWIST_HASH, TWIST_STAMPED: TWIST_STAMPED_HASH, ODOMETRY: ODOMETRY_HASH,
    POSE_STAMPED: POSE_STAMPED_HASH, PATH: PATH_HASH,
}  # fmt: skip
for _name, _hash in TYPE_HASHES.items():
    if TYPESTORE.hash_rihs01(_name) != _hash:  # pragma: no cover - only if rosbags' definitions drift
        raise RuntimeError(f"rosbags computes {TYPESTORE.hash_rihs01(_name)} for {_name}, expected {_hash}")

CMD_VEL_TYPES: dict[str, str] = {"Twist": TWIST, "TwistStamped": TWIST_STAMPED}


def dds_type_name(ros_type: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_`` (rmw_zenoh's ``_create_type_name``)."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


DDS_TYPE_NAMES: dict[str, str] = {name: dds_type_name(name) for name in TYPE_HASHES}
TWIST_DDS = DDS_TYPE_NAMES[TWIST]
TWIST_STAMPED_DDS = DDS_TYPE_NAMES[TWIST_STAMPED]
ODOMETRY_DDS = DDS_TYPE_NAMES[ODOMETRY]

ADMIN_SPACE = "@ros2_lv"
NODE_KIND = "NN"
PUBLISHER_KIND = "MP"
SUBSCRIPTION_KIND = "MS"
# reliable, volatile, keep-last depth 10, everything else default (rmw_zenoh >= jazzy 0.2.3 elides defaults).
QOS_RELIABLE_VOLATILE_KEEP_LAST_10 = "::,10:,:,:,,"
DEFAULT_ENCLAVE = "/"

GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
CDR_LE_HEADER = b"\x00\x01\x00\x00"
REJECT_REASONS = ("no_attachment", "bad_attachment", "bad_cdr", "non_finite")


def mangle(name: str) -> str:
    """rmw_zenoh's ``mangle_name``: every ``/`` becomes ``%``."""
    return name.replace("/", "%")


def fully_qualified(namespace: str, topic: str) -> str:
    """``("/tb3", "odom")`` -> ``/tb3/odom``; an absolute topic (leading ``/``) ignores the namespace."""
    if topic.startswith("/"):
        return topic
    ns = "/" + namespace.strip("/")
    return (ns.rstrip("/") + "/" + topic.strip("/")) if ns != "/" else "/" + topic.strip("/")


def _strip_slashes(name: str) -> str:
    """rmw_zenoh's ``strip_slashes``: drop ONE leading and ONE trailing ``/``."""
    if name.startswith("/"):
        name = name[1:]
    if name.endswith("/"):
        name = name[:-1]
    return name


def data_key(domain: int, topic: str, ros_type: str) -> str:
    """``<domain>/<fully qualified topic w/o leading '/'>/<dds type>/<hash>``; ``topic`` must be fully qualified."""
    return f"{domain}/{_strip_slashes(topic)}/{dds_type_name(ros_type)}/{TYPE_HASHES[ros_type]}"


def _namespace_part(namespace: str) -> str:
    return mangle("/" + namespace.strip("/")) if namespace.strip("/") else "%"


def _entity_prefix(
    domain: int, zid: str, node_id: int, entity_id: int, kind: str, enclave: str, namespace: str, node_name: str
) -> list[str]:
    """The parts every liveliness token of a node starts with: admin space, domain, session, node, entity, kind,
    then the node's enclave, namespace and name (mangled)."""
    ids = [ADMIN_SPACE, str(domain), zid, str(node_id), str(entity_id), kind]
    return [*ids, mangle(enclave), _namespace_part(namespace), mangle(node_name)]


def node_token(
    domain: int, zid: str, node_id: int, namespace: str, node_name: str, enclave: str = DEFAULT_ENCLAVE
) -> str:
    """``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node name>`` (all mangled): a node is
    its own entity."""
    return "/".join(_entity_prefix(domain, zid, node_id, node_id, NODE_KIND, enclave, namespace, node_name))


def entity_token(
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: str,
    namespace: str,
    node_name: str,
    topic: str,
    ros_type: str,
    qos: str = QOS_RELIABLE_VOLATILE_KEEP_LAST_10,
    enclave: str = DEFAULT_ENCLAVE,
) -> str:
    """Publisher (``kind="MP"``) or subscription (``"MS"``) token; ``topic`` is fully qualified (``/tb3/odom``):
    the node's prefix, then the topic, its DDS type, the type hash and the QoS."""
    prefix = _entity_prefix(domain, zid, node_id, entity_id, kind, enclave, namespace, node_name)
    typed = [mangle(topic), mangle(dds_type_name(ros_type)), mangle(TYPE_HASHES[ros_type])]
    return "/".join([*prefix, *typed, qos])


def gid_for(token: str) -> bytes:
    """A stable 16-byte gid for an entity (rmw_zenoh hashes the token with XXH3-128; any stable 16 bytes do)."""
    return hashlib.blake2b(token.encode(), digest_size=GID_SIZE).digest()


# --------------------------------------------------------------------------------------------------------------------
# Attachment
# --------------------------------------------------------------------------------------------------------------------


class AttachmentError(ValueError):
    """The attachment is not rmw_zenoh's (int64 seq, int64 ts, 16-byte gid)."""


def make_attachment(seq: int, ts: int, gid: bytes) -> bytes:
    """zenoh-ext serialization of (Int64 seq, Int64 source timestamp ns, 16 gid bytes as a sequence): 33 bytes."""
    if len(gid) != GID_SIZE:
        raise AttachmentError(f"gid must be {GID_SIZE} bytes, got {len(gid)}")
    # Plain ints would be serialized as int32: the Int64 wrapper is required.
    out: bytes = zenoh.ext.z_serialize((zenoh.ext.Int64(seq), zenoh.ext.Int64(ts), bytes(gid))).to_bytes()
    return out


def parse_attachment(data: bytes | bytearray | memoryview | zenoh.ZBytes) -> tuple[int, int, bytes]:
    """Parse an rmw_zenoh attachment into (seq, source timestamp ns, gid); raise :class:`AttachmentError`.

    ``z_deserialize`` in zenoh-python 1.10 ignores trailing bytes, so the result is re-serialized and compared
    with the input: exactly 16 gid bytes and nothing left over (nor a non-canonical length prefix).
    """
    raw = data.to_bytes() if isinstance(data, zenoh.ZBytes) else bytes(data)
    try:
        seq, ts, gid = zenoh.ext.z_deserialize(tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], zenoh.ZBytes(raw))
    except (zenoh.ext.ZDeserializeError, ValueError, TypeError) as exc:
        raise AttachmentError(f"undecodable attachment ({len(raw)} bytes): {exc}") from exc
    if len(gid) != GID_SIZE:
        raise AttachmentError(f"gid has {len(gid)} bytes, expected {GID_SIZE}")
    if make_attachment(int(seq), int(ts), bytes(gid)) != raw:
        raise AttachmentError(f"attachment has {len(raw)} bytes, expected exactly {ATTACHMENT_SIZE}")
    return int(seq), int(ts), bytes(gid)


# --------------------------------------------------------------------------------------------------------------------
# Messages
# --------------------------------------------------------------------------------------------------------------------


def _time_msg(stamp_ns: int) -> Any:
    return TYPESTORE.types["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )


def _header(stamp_ns: int, frame_id: str) -> Any:
    return TYPESTORE.types["std_msgs/msg/Header"](stamp=_time_msg(stamp_ns), frame_id=frame_id)


def _vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return TYPESTORE.types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def _twist(v: float, omega: float) -> Any:
    return TYPESTORE.types[TWIST](linear=_vector3(v), angular=_vector3(z=omega))


def encode_twist(v: float, omega: float, ros_type: str = TWIST, stamp_ns: int = 0, frame_id: str = "") -> bytes:
    """CDR (with encapsulation header) of a Twist, or a TwistStamped with ``stamp_ns``/``frame_id``."""
    if ros_type == TWIST:
        msg = _twist(v, omega)
    elif ros_type == TWIST_STAMPED:
        msg = TYPESTORE.types[TWIST_STAMPED](header=_header(stamp_ns, frame_id), twist=_twist(v, omega))
    else:
        raise ValueError(f"not a cmd_vel type: {ros_type}")
    return bytes(TYPESTORE.serialize_cdr(msg, ros_type))


def decode_twist(payload: bytes, ros_type: str = TWIST) -> tuple[float, float, int | None]:
    """(v = linear.x, omega = angular.z, header stamp ns or None for Twist); raises on bad CDR."""
    msg: Any = TYPESTORE.deserialize_cdr(payload, ros_type)
    if ros_type == TWIST_STAMPED:
        stamp = msg.header.stamp
        return (
            float(msg.twist.linear.x),
            float(msg.twist.angular.z),
            int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
        )
    return float(msg.linear.x), float(msg.angular.z), None


def yaw_to_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``theta`` about z."""
    return 0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def encode_odometry(
    stamp_ns: int,
    x: float,
    y: float,
    theta: float,
    v: float,
    omega: float,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
) -> bytes:
    """CDR of nav_msgs/msg/Odometry as the base publishes it (zero covariances, twist in the child frame)."""
    t = TYPESTORE.types
    qx, qy, qz, qw = yaw_to_quaternion(theta)
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    msg = t[ODOMETRY](
        header=_header(stamp_ns, frame_id),
        child_frame_id=child_frame_id,
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36, dtype=np.float64)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=_twist(v, omega), covariance=np.zeros(36, dtype=np.float64)
        ),
    )
    return bytes(TYPESTORE.serialize_cdr(msg, ODOMETRY))


def _pose_stamped(stamp_ns: int, frame_id: str, x: float, y: float, theta: float) -> Any:
    t = TYPESTORE.types
    qx, qy, qz, qw = yaw_to_quaternion(theta)
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    return t[POSE_STAMPED](header=_header(stamp_ns, frame_id), pose=pose)


def encode_pose_stamped(stamp_ns: int, frame_id: str, x: float, y: float, theta: float) -> bytes:
    """CDR of geometry_msgs/msg/PoseStamped as RViz's "2D Goal Pose" sends it on ``goal_pose``."""
    return bytes(TYPESTORE.serialize_cdr(_pose_stamped(stamp_ns, frame_id, x, y, theta), POSE_STAMPED))


def encode_path(stamp_ns: int, frame_id: str, poses: Sequence[tuple[float, float, float]]) -> bytes:
    """CDR of nav_msgs/msg/Path: each pose stamped in the path's frame, as Nav2's planners publish it."""
    stamped = [_pose_stamped(stamp_ns, frame_id, x, y, theta) for x, y, theta in poses]
    message = TYPESTORE.types[PATH](header=_header(stamp_ns, frame_id), poses=stamped)
    return bytes(TYPESTORE.serialize_cdr(message, PATH))


def decode_odometry(payload: bytes) -> dict[str, Any]:
    """Decode an Odometry payload into ``{stamp_ns, frame_id, child_frame_id, x, y, theta, v, omega}``."""
    msg: Any = TYPESTORE.deserialize_cdr(payload, ODOMETRY)
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    return {
        "stamp_ns": int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec),
        "frame_id": str(msg.header.frame_id),
        "child_frame_id": str(msg.child_frame_id),
        "x": float(p.x),
        "y": float(p.y),
        "theta": quaternion_to_yaw(float(q.x), float(q.y), float(q.z), float(q.w)),
        "v": float(tw.linear.x),
        "omega": float(tw.angular.z),
    }


# --------------------------------------------------------------------------------------------------------------------
# Session
# --------------------------------------------------------------------------------------------------------------------


def session_config(connect: Sequence[str], listen: Sequence[str] = ("tcp/localhost:0",)) -> zenoh.Config:
    """rmw_zenoh's peer session essentials: peer mode, the router endpoint(s), multicast scouting off."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("timestamping/enabled", "true")
    return conf


# --------------------------------------------------------------------------------------------------------------------
# The robot
# --------------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class StandInConfig:
    """What the stand-in robot is and how its base moves; the CLI's flags are these fields' names."""

    connect: list[str] = dataclasses.field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = dataclasses.field(default_factory=lambda: ["tcp/localhost:0"])
    """Zenoh endpoints: the router it connects to; its own listener (rmw_zenoh's default)."""
    domain: int = 0
    namespace: str = "/tb3"
    node_name: str = "turtlebot3_node"
    """The ROS 2 domain, and the node's namespace and name as its liveliness tokens carry them."""
    odom_topic: str = "odom"
    cmd_vel_topic: str = "cmd_vel"
    cmd_vel_type: Literal["Twist", "TwistStamped"] = "Twist"
    rate: float = 50.0
    """Its topics (relative to the namespace unless absolute), cmd_vel's type, and the odometry rate (Hz)."""
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_velocity: tuple[float, float] = (0.0, 0.0)
    """The posture x, y, θ (m, m, rad) and the velocities v, ω (m/s, rad/s) it starts from."""
    lag: float = 0.1
    a_limit: float = 2.0
    beta_limit: float = 6.0
    cmd_timeout: float = 0.5
    """The base: first-order lag (s, 0: none), acceleration limits (m/s², rad/s², <= 0: none), and the time
    without a valid command after which it targets rest (s, <= 0: never)."""
    duration: float | None = None
    out: str | None = None
    substep: float = 0.001
    """Exit after this many seconds (None: at a signal), the JSON results file, the integration substep (s)."""
    key_format: Literal["rmw_zenoh", "ros2dds"] = "rmw_zenoh"
    """``rmw_zenoh``, or ``ros2dds``: the robot as zenoh-bridge-ros2dds shows it (key = topic name, no attachment,
    the bridge's own liveliness token for the cmd_vel subscription)."""
    position_noise: float = 0.0
    heading_noise: float = 0.0
    noise_seed: int = 0
    """Gaussian noise on the odometry's reported x, y (σ, m) and heading (σ, rad), seeded: a wheel-odometry
    base's, the true pose kept in the results."""


def _approach(current: float, target: float, dt: float, tau: float, limit: float) -> float:
    """One substep of dv/dt = (target - v)/tau (exact over dt), clipped to |dv/dt| <= limit (<= 0: unlimited)."""
    step = (target - current) * (-math.expm1(-dt / tau)) if tau > 0 else target - current
    if limit > 0 and math.isfinite(limit):
        step = max(-limit * dt, min(limit * dt, step))
    return current + step


def _wrap(theta: float) -> float:
    return math.atan2(math.sin(theta), math.cos(theta))


class StandInRobot:
    """The node: session, tokens, odometry publisher, cmd_vel subscriber and the simulated base.

    Use ``start()``, then ``stop()`` (idempotent; undeclares everything and closes the session), or ``run()``.
    Times in the records are wall-clock seconds; the base integrates on the monotonic clock in ``substep`` steps.
    ``theta`` in the odometry records is wrapped to (-pi, pi], as it comes out of the published quaternion.
    The base's target velocity starts as (v0, omega0), as if commanded at start; ``cmd_timeout <= 0`` disables
    the timeout.
    """

    NODE_ID = 0
    ODOM_PUBLISHER_ID = 1
    CMD_VEL_SUBSCRIPTION_ID = 2

    def __init__(self, config: StandInConfig) -> None:
        if config.cmd_vel_type not in CMD_VEL_TYPES:
            raise ValueError(f"--cmd-vel-type must be one of {sorted(CMD_VEL_TYPES)}")
        self.config = config
        self._noise = np.random.default_rng(config.noise_seed)
        self.cmd_vel_ros_type = CMD_VEL_TYPES[config.cmd_vel_type]
        self.odom_topic = fully_qualified(config.namespace, config.odom_topic)
        self.cmd_vel_topic = fully_qualified(config.namespace, config.cmd_vel_topic)
        self.bridge = config.key_format == "ros2dds"
        if self.bridge:
            self.odom_key, self.cmd_vel_key = _strip_slashes(self.odom_topic), _strip_slashes(self.cmd_vel_topic)
        else:
            self.odom_key = data_key(config.domain, self.odom_topic, ODOMETRY)
            self.cmd_vel_key = data_key(config.domain, self.cmd_vel_topic, self.cmd_vel_ros_type)

        self._lock = threading.Lock()
        self._stop_event = threading.Event()
        self._stopped = False
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []  # undeclared in reverse order
        self._publisher: Any = None
        self._sim_thread: threading.Thread | None = None

        self.zid = ""
        self.tokens: list[str] = []
        self.gid = b""
        self._seq = 0

        # Base state (monotonic time of the state, pose, velocity, target, time of the last valid command).
        self._t = 0.0
        self._x, self._y, self._theta = config.start
        self._v, self._omega = config.start_velocity
        self._target = config.start_velocity
        self._last_cmd = 0.0

        self.commands: list[list[float]] = []
        self.command_meta: list[dict[str, Any]] = []
        self.odometry: list[list[float]] = []
        self.rejected: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
        self._last_seq: dict[bytes, int] = {}
        self._first_seq: dict[bytes, int] = {}
        self.seq_gaps = 0
        self.publish_errors = 0

    # ---------------------------------------------------------------------------------------------------- lifecycle

    def start(self) -> str:
        """Open the session and declare everything; return the zid (``READY`` may be printed afterwards)."""
        cfg = self.config
        session = zenoh.open(session_config(cfg.connect, cfg.listen))
        self._session = session
        try:
            self.zid = str(session.info.zid())
            node = node_token(cfg.domain, self.zid, self.NODE_ID, cfg.namespace, cfg.node_name)
            pub = entity_token(
                cfg.domain,
                self.zid,
                self.NODE_ID,
                self.ODOM_PUBLISHER_ID,
                PUBLISHER_KIND,
                cfg.namespace,
                cfg.node_name,
                self.odom_topic,
                ODOMETRY,
            )
            sub = entity_token(
                cfg.domain,
                self.zid,
                self.NODE_ID,
                self.CMD_VEL_SUBSCRIPTION_ID,
                SUBSCRIPTION_KIND,
                cfg.namespace,
                cfg.node_name,
                self.cmd_vel_topic,
                self.cmd_vel_ros_type,
            )
            if self.bridge:
                # zenoh-bridge-ros2dds: no rmw_zenoh graph; its token for a DDS subscription it routes
                # (zenoh-plugin-ros2dds liveliness_mgt.rs): @/<zid>/@ros2_lv/MS/<key with §>/<type with §>/<qos>
                bridge_sub = (
                    f"@/{self.zid}/@ros2_lv/MS/{self.cmd_vel_key.replace('/', '§')}/"
                    f"{self.cmd_vel_ros_type.replace('/', '§')}/:1:1,10"
                )
                self.tokens = [bridge_sub]
                self._publisher = session.declare_publisher(self.odom_key)
                self._entities.append(self._publisher)
                with self._lock:
                    self._t = time.monotonic()
                    self._last_cmd = self._t
                self._entities.append(session.declare_subscriber(self.cmd_vel_key, self._on_cmd_vel))
                self._entities.append(session.liveliness().declare_token(bridge_sub))
            else:
                self.tokens = [node, pub, sub]
                self.gid = gid_for(pub)
                # rmw_zenoh declares the node token, then per entity the zenoh entity followed by its token.
                self._entities.append(session.liveliness().declare_token(node))
                self._publisher = zenoh.ext.declare_advanced_publisher(
                    session,
                    self.odom_key,
                    congestion_control=zenoh.CongestionControl.DROP,
                    reliability=zenoh.Reliability.RELIABLE,
                )
                self._entities.append(self._publisher)
                self._entities.append(session.liveliness().declare_token(pub))
                with self._lock:
                    self._t = time.monotonic()
                    self._last_cmd = self._t
                self._entities.append(
                    zenoh.ext.declare_advanced_subscriber(session, self.cmd_vel_key, self._on_cmd_vel)
                )
                self._entities.append(session.liveliness().declare_token(sub))
        except BaseException:
            self.stop()
            raise
        self._sim_thread = threading.Thread(target=self._sim_loop, name="standin-base", daemon=True)
        self._sim_thread.start()
        return self.zid

    def stop(self) -> None:
        """Stop the base, undeclare every entity and close the session (idempotent, never holds the lock)."""
        if self._stopped:
            return
        self._stopped = True
        self._stop_event.set()
        if self._sim_thread is not None and self._sim_thread is not threading.current_thread():
            self._sim_thread.join(timeout=5.0)
        while self._entities:
            entity = self._entities.pop()
            try:
                entity.undeclare()
            except Exception as exc:
                print(f"ros2_standin: undeclare failed: {exc!r}", file=sys.stderr)
        if self._session is not None:
            try:
                self._session.close()  # type: ignore[no-untyped-call]
            except Exception as exc:
                print(f"ros2_standin: session close failed: {exc!r}", file=sys.stderr)
            self._session = None

    def request_stop(self) -> None:
        self._stop_event.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for a stop request (or ``timeout``); return True if stop was requested."""
        return self._stop_event.wait(timeout)

    # ---------------------------------------------------------------------------------------------------- base model

    def _advance(self, now: float) -> None:
        """Integrate the base up to monotonic ``now``; caller holds the lock."""
        cfg = self.config
        while self._t < now:
            dt = min(cfg.substep, now - self._t)
            if dt <= 0:
                break
            target_v, target_w = self._target
            if cfg.cmd_timeout > 0 and self._t - self._last_cmd > cfg.cmd_timeout:
                target_v = target_w = 0.0
            v_old, w_old = self._v, self._omega
            self._v = _approach(v_old, target_v, dt, cfg.lag, cfg.a_limit)
            self._omega = _approach(w_old, target_w, dt, cfg.lag, cfg.beta_limit)
            v, w = 0.5 * (v_old + self._v), 0.5 * (w_old + self._omega)
            th = self._theta
            if abs(w * dt) > 1e-9:
                self._x += v / w * (math.sin(th + w * dt) - math.sin(th))
                self._y -= v / w * (math.cos(th + w * dt) - math.cos(th))
            else:
                self._x += v * dt * math.cos(th + 0.5 * w * dt)
                self._y += v * dt * math.sin(th + 0.5 * w * dt)
            self._theta = th + w * dt
            self._t += dt

    def state(self) -> tuple[float, float, float, float, float]:
        """Current (x, y, theta unwrapped, v, omega), integrated up to now."""
        with self._lock:
            self._advance(time.monotonic())
            return self._x, self._y, self._theta, self._v, self._omega

    def _sim_loop(self) -> None:
        period = 1.0 / self.config.rate
        next_pub = time.monotonic()
        while not self._stop_event.is_set():
            delay = next_pub - time.monotonic()
            if delay > 0 and self._stop_event.wait(delay):
                break
            self._publish_odometry()
            next_pub += period
            if next_pub < time.monotonic():  # fell behind: skip, do not burst
                next_pub = time.monotonic() + period

    def _publish_odometry(self) -> None:
        with self._lock:
            self._advance(time.monotonic())
            stamp_ns = time.time_ns()
            x, y, theta, v, w = self._x, self._y, _wrap(self._theta), self._v, self._omega
            self._seq += 1
            seq = self._seq
        c = self.config
        if c.position_noise > 0 or c.heading_noise > 0:  # reported, not true: the results keep the true pose
            dx, dy, dtheta = self._noise.normal(0.0, 1.0, 3) * (c.position_noise, c.position_noise, c.heading_noise)
            payload = encode_odometry(stamp_ns, x + dx, y + dy, _wrap(theta + dtheta), v, w)
        else:
            payload = encode_odometry(stamp_ns, x, y, theta, v, w)
        try:
            attachment = None if self.bridge else make_attachment(seq, time.time_ns(), self.gid)
            self._publisher.put(payload, attachment=attachment)
        except Exception as exc:
            self.publish_errors += 1
            print(f"ros2_standin: publish failed: {exc!r}", file=sys.stderr)
            return
        with self._lock:
            self.odometry.append([stamp_ns / 1e9, x, y, theta, v, w])

    # ---------------------------------------------------------------------------------------------------- cmd_vel

    def _reject(self, reason: str) -> None:
        with self._lock:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _on_cmd_vel(self, sample: zenoh.Sample) -> None:
        t_wall = time.time()
        try:
            attachment = sample.attachment
            if self.bridge:
                seq, ts, gid = 0, 0, b""  # the bridge's samples carry no attachment
            elif attachment is None:
                self._reject("no_attachment")
                return
            else:
                try:
                    seq, ts, gid = parse_attachment(attachment)
                except AttachmentError:
                    self._reject("bad_attachment")
                    return
            try:
                v, w, stamp = decode_twist(sample.payload.to_bytes(), self.cmd_vel_ros_type)
            except Exception:
                self._reject("bad_cdr")
                return
            if not (math.isfinite(v) and math.isfinite(w)):
                self._reject("non_finite")
                return
            with self._lock:
                self._advance(time.monotonic())
                self._target = (v, w)
                self._last_cmd = self._t
                last = self._last_seq.get(gid)
                if self.bridge:
                    pass
                elif last is None:
                    self._first_seq[gid] = seq
                elif seq != last + 1:
                    self.seq_gaps += 1
                self._last_seq[gid] = seq
                self.commands.append([t_wall, v, w])
                self.command_meta.append({"seq": seq, "source_timestamp_ns": ts, "gid": gid.hex(), "stamp_ns": stamp})
        except Exception as exc:  # never let an exception escape into zenoh's callback thread
            print(f"ros2_standin: cmd_vel callback failed: {exc!r}", file=sys.stderr)

    # ---------------------------------------------------------------------------------------------------- results

    def results(self) -> dict[str, Any]:
        with self._lock:
            return {
                "commands": [list(c) for c in self.commands],
                "command_meta": [dict(m) for m in self.command_meta],
                "odometry": [list(o) for o in self.odometry],
                "rejected": dict(self.rejected),
                "zid": self.zid,
                "config": dataclasses.asdict(self.config),
                "keys": {"odom": self.odom_key, "cmd_vel": self.cmd_vel_key},
                "tokens": list(self.tokens),
                "gid": self.gid.hex(),
                "attachment_seqs_ok": self.seq_gaps == 0,
                "attachment_seq_gaps": self.seq_gaps,
                "attachment_first_seqs": {g.hex(): s for g, s in self._first_seq.items()},
                "publish_errors": self.publish_errors,
            }

    def write_results(self, path: str) -> None:
        write_json_atomic(path, self.results())


def write_json_atomic(path: str, data: Any) -> None:
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".ros2_standin.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


# --------------------------------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------------------------------


def parse_args(argv: Sequence[str] | None = None) -> StandInConfig:
    """The flags are StandInConfig's fields, their defaults its defaults."""
    d = StandInConfig()
    p = argparse.ArgumentParser(description="Stand-in ROS 2 robot speaking rmw_zenoh's wire protocol.")
    p.add_argument("--connect", action="append", help=f"router endpoint (repeatable; default {d.connect[0]})")
    p.add_argument("--listen", action="append", help=f"own listen endpoint (default {d.listen[0]}, as rmw_zenoh)")
    p.add_argument("--domain", type=int, default=d.domain)
    for name in ("namespace", "node_name", "odom_topic", "cmd_vel_topic"):
        p.add_argument(f"--{name.replace('_', '-')}", default=getattr(d, name))
    p.add_argument("--cmd-vel-type", choices=sorted(CMD_VEL_TYPES), default=d.cmd_vel_type)
    p.add_argument("--rate", type=float, default=d.rate, help="odometry rate, Hz")
    for name, value in zip(("x", "y", "theta", "v0", "omega0"), (*d.start, *d.start_velocity), strict=True):
        p.add_argument(f"--{name}", type=float, default=value)
    p.add_argument("--lag", type=float, default=d.lag, help="first-order lag time constant, s (0: none)")
    p.add_argument("--a-limit", type=float, default=d.a_limit, help="linear acceleration limit, m/s^2 (<=0: none)")
    p.add_argument("--beta-limit", type=float, default=d.beta_limit,
                   help="angular acceleration limit, rad/s^2 (<=0: none)")  # fmt: skip
    p.add_argument("--cmd-timeout", type=float, default=d.cmd_timeout,
                   help="s without a valid command -> target 0 (<=0: off)")  # fmt: skip
    p.add_argument("--duration", type=float, default=d.duration, help="exit after S seconds (default: until signal)")
    p.add_argument("--out", default=d.out, help="JSON results, written atomically at exit")
    p.add_argument("--key-format", choices=["rmw_zenoh", "ros2dds"], default=d.key_format,
                   help="rmw_zenoh's wire, or the robot behind zenoh-bridge-ros2dds")  # fmt: skip
    p.add_argument("--position-noise", type=float, default=d.position_noise, help="odometry x, y noise σ, m")
    p.add_argument("--heading-noise", type=float, default=d.heading_noise, help="odometry heading noise σ, rad")
    p.add_argument("--noise-seed", type=int, default=d.noise_seed)
    a = p.parse_args(argv)
    if a.rate <= 0:
        p.error("--rate must be > 0")
    given = {k: v for k, v in vars(a).items() if v is not None or k in ("duration", "out")}
    given["start"] = (given.pop("x"), given.pop("y"), given.pop("theta"))
    given["start_velocity"] = (given.pop("v0"), given.pop("omega0"))
    return dataclasses.replace(d, **given)


def main(argv: Sequence[str] | None = None) -> int:
    config = parse_args(argv)
    zenoh.init_log_from_env_or("error")
    robot = StandInRobot(config)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        robot.request_stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    # Never hang: if shutdown takes too long, write what we have and leave.
    def watchdog() -> None:
        if config.out:
            try:
                robot.write_results(config.out)
            except Exception:
                pass
        print("ros2_standin: shutdown timed out", file=sys.stderr, flush=True)
        os._exit(3)

    try:
        zid = robot.start()
        print(f"READY {zid}", flush=True)
        deadline = None if config.duration is None else time.monotonic() + config.duration
        while True:
            remaining = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
            if remaining <= 0 or robot.wait(remaining):
                break
    finally:
        timer = threading.Timer(10.0, watchdog)
        timer.daemon = True
        timer.start()
        robot.stop()
        if config.out:
            robot.write_results(config.out)
        timer.cancel()
    return 0


if __name__ == "__main__":
    sys.exit(main())
