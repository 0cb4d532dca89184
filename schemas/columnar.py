"""The columnar batch wire, version 1: one step of many robots as arrays, in little-endian CDR.

A columnar batch is the wire between zentrack's services: on the ``@batch``
keys, the messages of many robots as one array per field instead of one
object per robot (recordings made before it was the only one may also hold
JSON batches, ``OdometryBatch``, ..., which the log readers still read). It is the CDR
serialisation (XCDR1, little endian, as ROS 2 and DDS write it) of the
message definitions below (``definition``), so a receiver reads each column
with one ``numpy.frombuffer`` and no per-robot Python object
(services/runtime/columnar.py encodes and decodes it), and tools that
know CDR and ``ros2msg`` (Foxglove, the ``mcap`` CLI, ``rosbags``) read a
recording of it unchanged.

Layout (docs/protocol.md, "Columnar batches"): the 4-byte encapsulation
``00 01 00 00``; then, at offsets from the byte after it, each u32 at a
multiple of 4 and each 8-byte value at a multiple of 8:

* ``uint32 version`` (1);
* ``string sender``: u32 length (with the NUL), the bytes, a NUL;
* ``string robot_ids``: the robots' ids joined by ``,`` (an id never holds
  one), in column order;
* ``int64[] seq`` and one ``float64[]`` per field: u32 count, then the values
  (not padded when the count is 0).

A receiver tells it from a JSON batch of an old recording by its first four
bytes (the encapsulation; JSON starts with ``{``). Its decoder validates all of it and raises ``ColumnarError`` (with a
rejection reason) for anything else: a wrong version or length, a count
that is not the number of ids, a malformed id or sender, a negative seq, a
value that is not finite or beyond the bounds of schemas/messages.py.
"""

from __future__ import annotations

from dataclasses import dataclass

from .messages import MAX_ABS_ANGLE, MAX_ABS_POSITION_M, MAX_ABS_SPEED, MAX_ABS_STAMP
from .topics import COMMAND, ODOMETRY, REFERENCE

VERSION = 1
"""The columnar wire's version: the first field of every batch; a receiver refuses any other."""

ENCAPSULATION = b"\x00\x01\x00\x00"
"""CDR_LE (XCDR1, little endian), no options: what ROS 2 and Foxglove read as ``cdr``."""

MESSAGE_ENCODING = "cdr"
"""The MCAP message encoding of a recorded columnar batch."""

SCHEMA_ENCODING = "ros2msg"
"""The MCAP schema encoding: the schema's data is the message definition text (``definition``)."""


class ColumnarError(ValueError):
    """A payload that is not a valid columnar batch; ``reason`` is its rejection reason."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


@dataclass(frozen=True)
class ColumnarKind:
    """One kind of columnar batch: its topic's ``kind`` (schemas/topics.py: the one spelling of the kind),
    its message name and float fields, each with its bound."""

    kind: str
    name: str
    fields: tuple[str, ...]
    bounds: tuple[float, ...]
    units: tuple[str, ...]

    def definition(self) -> str:
        """The ``ros2msg`` definition: the schema of its MCAP channel and of docs/protocol.md."""
        lines = [
            f"# {self.name}: zentrack's columnar batch, version {VERSION} (docs/protocol.md)",
            "# Entry i of every array is robot i of robot_ids.",
            f"uint32 version  # {VERSION}",
            "string sender  # the sending service, the last chunk of the key",
            "string robot_ids  # the robots' ids joined by ','",
            "int64[] seq  # control period counter of each robot's message",
        ]
        lines += [f"float64[] {f}  # {u}" for f, u in zip(self.fields, self.units, strict=True)]
        return "\n".join(lines) + "\n"


_POSTURE_UNITS = (
    "s, Unix time (real time) or seq * dt (lockstep)",
    "m, world frame",
    "m, world frame",
    "rad, heading counter-clockwise from the x axis",
    "m/s, linear velocity",
    "rad/s, angular velocity",
)
_POSTURE_FIELDS = ("stamp", "x", "y", "theta", "v", "omega")
_POSTURE_BOUNDS = (MAX_ABS_STAMP, MAX_ABS_POSITION_M, MAX_ABS_POSITION_M, MAX_ABS_ANGLE, MAX_ABS_SPEED, MAX_ABS_SPEED)

ODOMETRY_COLUMNS = ColumnarKind(
    ODOMETRY.kind, "zentrack_msgs/msg/OdometryColumns", _POSTURE_FIELDS, _POSTURE_BOUNDS, _POSTURE_UNITS
)
REFERENCE_COLUMNS = ColumnarKind(
    REFERENCE.kind, "zentrack_msgs/msg/ReferenceColumns", _POSTURE_FIELDS, _POSTURE_BOUNDS, _POSTURE_UNITS
)
COMMAND_COLUMNS = ColumnarKind(
    COMMAND.kind,
    "zentrack_msgs/msg/CommandColumns",
    ("stamp", "linear_accel", "angular_accel"),
    (MAX_ABS_STAMP, MAX_ABS_SPEED, MAX_ABS_SPEED),
    ("s, the stamp of the odometry answered", "m/s^2, a_c for the next period (eq. 9)",
     "rad/s^2, beta_c for the next period (eq. 9)"),
)  # fmt: skip
COLUMNAR_KINDS = {k.kind: k for k in (ODOMETRY_COLUMNS, REFERENCE_COLUMNS, COMMAND_COLUMNS)}
"""The columnar kind of each batch topic's ``kind``."""


def join_ids(ids: tuple[str, ...] | list[str]) -> bytes:
    """Robot ids as a batch carries them."""
    return ",".join(ids).encode("ascii")


def is_columnar(payload: bytes) -> bool:
    """Whether ``payload`` starts as a columnar batch does (its encapsulation); a recording's other batches
    are JSON."""
    return payload[:4] == ENCAPSULATION
