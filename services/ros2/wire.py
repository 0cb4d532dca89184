"""How ROS 2 topics look on Zenoh: rmw_zenoh's keys, attachments and graph tokens, and zenoh-bridge-ros2dds's keys.

Everything here follows rmw_zenoh's design document (``docs/design.md``) and
sources (``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``,
``attachment_helpers.cpp``, ``qos.cpp``; Jazzy ≥ 0.2.4, Kilted, Rolling),
and zenoh-plugin-ros2dds's ``ros2_utils.rs`` for the bridge's keys. docs/ros2.md
cites them in full.

* Data key (rmw_zenoh): ``<domain>/<topic without its leading />/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>``;
  the inner ``/`` of the topic stay chunks of the key.
* Attachment: every sample of an rmw_zenoh publisher carries 33 bytes, zenoh-ext's
  serialisation of (int64 sequence number, int64 source timestamp in ns, the
  16-byte publisher GID as a sequence: its LEB128 length 0x10, then the bytes).
  rmw_zenoh's subscribers drop a sample without one.
* Graph: each node and each of its publishers (``MP``) and subscriptions
  (``MS``) is a liveliness token under ``@ros2_lv/<domain>/``, names with
  ``/`` mangled to ``%``; ``ros2 node list`` and ``ros2 topic info`` are read
  from them.
* zenoh-bridge-ros2dds: the key is the topic without its leading ``/``,
  the payload the same CDR, no attachment.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

from ...schemas.ros2 import KeyFormat
from .cdr import ODOMETRY, TWIST, TWIST_STAMPED, TYPE_HASHES

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
SLASH = "%"
HUMBLE_HASH = "TypeHashNotSupported"
"""What Humble's rmw_zenoh puts in the hash slot: its types have no RIHS01 hash."""

DEFAULT_QOS = "::,10:,:,:,,"
"""rmw_zenoh's QoS chunk for reliable, volatile, keep-last 10 (each field left empty where it is
rmw_zenoh's default: reliable, volatile, keep-last; the depth differs from its default 42)."""

ATTACHMENT_SIZE = 33
_ATTACHMENT = struct.Struct("<qqB16s")
_GID_LENGTH = 16


def dds_type(ros_type: str) -> str:
    """``geometry_msgs/msg/Twist`` → ``geometry_msgs::msg::dds_::Twist_`` (rmw_zenoh's type chunk)."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


ROS_TYPE_OF_DDS = {dds_type(t): t for t in (ODOMETRY, TWIST, TWIST_STAMPED)}


def mangle(name: str) -> str:
    """A ROS name as one chunk of a token: every ``/`` becomes ``%`` (the root ``/`` is ``%``)."""
    return name.replace("/", SLASH)


def data_key(key_format: KeyFormat, domain: int, topic: str, ros_type: str, type_hash: str | None = None) -> str:
    """The Zenoh key of ``topic`` (fully qualified, ``/tb3/odom``) carrying ``ros_type``.

    ``type_hash`` None: the type's own RIHS01 hash; ``*`` matches any (a subscription checks it).
    """
    name = topic.lstrip("/")
    if key_format == "ros2dds":
        return name
    return f"{domain}/{name}/{dds_type(ros_type)}/{type_hash or TYPE_HASHES[ros_type]}"


def type_hash_of(key: str) -> str:
    """The last chunk of an rmw_zenoh data key: its type hash."""
    return key.rsplit("/", 1)[-1]


# -- attachments -----------------------------------------------------------------


def make_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The 33 bytes rmw_zenoh (≥ 0.2.4) attaches to a sample (``attachment_helpers.cpp``)."""
    if len(gid) != _GID_LENGTH:
        raise ValueError(f"a GID has {_GID_LENGTH} bytes, got {len(gid)}")
    return _ATTACHMENT.pack(sequence_number, source_timestamp_ns, _GID_LENGTH, gid)


@dataclass(frozen=True, slots=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes


LEGACY_MARK = b"\x0fsequence_number"
"""How the attachments of rmw_zenoh ≤ 0.2.3 begin: string keys before each value (77 bytes)."""


class AttachmentError(ValueError):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def parse_attachment(data: bytes | None) -> Attachment:
    """The attachment of a sample, or ``AttachmentError`` (reason ``no_attachment``, ``legacy_attachment``,
    ``bad_attachment``) where an rmw_zenoh subscriber would drop it."""
    if data is None:
        raise AttachmentError("no_attachment", "sample without rmw_zenoh's attachment")
    if data.startswith(LEGACY_MARK):
        raise AttachmentError(
            "legacy_attachment", "attachment of rmw_zenoh <= 0.2.3 (string keys): the robot needs rmw_zenoh >= 0.2.4"
        )
    if len(data) != ATTACHMENT_SIZE:
        raise AttachmentError("bad_attachment", f"attachment of {len(data)} bytes, not {ATTACHMENT_SIZE}")
    sequence_number, timestamp, length, gid = _ATTACHMENT.unpack(data)
    if length != _GID_LENGTH:
        raise AttachmentError("bad_attachment", f"attachment GID of length {length}, not {_GID_LENGTH}")
    return Attachment(sequence_number, timestamp, gid)


def gid_of(token: str) -> bytes:
    """A publisher's 16-byte GID: a hash of its liveliness token, as rmw_zenoh derives it (its own hash,
    XXH3-128; any stable 16 bytes serve, subscribers only tell publishers apart by it)."""
    return hashlib.blake2b(token.encode(), digest_size=_GID_LENGTH).digest()


# -- graph tokens ------------------------------------------------------------------


@dataclass(frozen=True)
class NodeName:
    """A node of the ROS 2 graph as rmw_zenoh names it in its tokens."""

    domain: int
    zid: str
    node_id: int
    namespace: str
    name: str
    enclave: str = "/"

    def _prefix(self, entity_id: int, kind: str) -> str:
        return (
            f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.node_id}/{entity_id}/{kind}/"
            f"{mangle(self.enclave)}/{mangle(self.namespace)}/{self.name}"
        )

    def token(self) -> str:
        """``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>``."""
        return self._prefix(self.node_id, NODE)

    def entity_token(self, entity_id: int, kind: str, topic: str, ros_type: str, qos: str = DEFAULT_QOS) -> str:
        """``.../<nid>/<eid>/MP|MS/<enclave>/<namespace>/<node>/<topic>/<dds type>/<hash>/<qos>``."""
        return f"{self._prefix(entity_id, kind)}/{mangle(topic)}/{dds_type(ros_type)}/{TYPE_HASHES[ros_type]}/{qos}"


def graph_key(domain: int) -> str:
    """Every token of a domain's graph."""
    return f"{ADMIN_SPACE}/{domain}/**"


@dataclass(frozen=True)
class GraphEntity:
    """A publisher or subscription read from another node's token."""

    zid: str
    kind: str
    namespace: str
    node: str
    topic: str
    dds_type: str
    type_hash: str
    qos: str

    @property
    def ros_type(self) -> str | None:
        return ROS_TYPE_OF_DDS.get(self.dds_type)


def parse_entity_token(key: str) -> GraphEntity | None:
    """The publisher or subscription of an rmw_zenoh token (13 chunks); None for a node or anything else."""
    parts = key.split("/")
    if len(parts) != 13 or parts[0] != ADMIN_SPACE or parts[5] not in (PUBLISHER, SUBSCRIPTION):
        return None
    return GraphEntity(
        zid=parts[2], kind=parts[5], namespace=parts[7].replace(SLASH, "/"), node=parts[8],
        topic=parts[9].replace(SLASH, "/"), dds_type=parts[10], type_hash=parts[11], qos=parts[12],
    )  # fmt: skip


BRIDGE_GRAPH_KEY = "@/*/@ros2_lv/MS/**"
"""zenoh-bridge-ros2dds's tokens for the DDS subscriptions it routes: ``@/<zid>/@ros2_lv/MS/<key>/<type>/<qos>``
with ``/`` written ``§`` in the key and the ROS type."""


def parse_bridge_subscription(key: str) -> tuple[str, str] | None:
    """(key, ROS type) of a zenoh-bridge-ros2dds subscription token: (``tb3/cmd_vel``, ``geometry_msgs/msg/Twist``)."""
    parts = key.split("/")
    if len(parts) < 6 or parts[0] != "@" or parts[2] != ADMIN_SPACE or parts[3] != SUBSCRIPTION:
        return None
    return parts[4].replace("§", "/"), parts[5].replace("§", "/")
