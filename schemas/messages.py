"""The messages of the zentrack protocol, sent as JSON (Zenoh encoding application/json).

Units are SI: metres, seconds, radians. Postures are in the fleet's world
frame (x east, y north, θ counter-clockwise from x). A ``stamp`` is the time
the message's values hold: Unix time in a real-time fleet, simulated time
``seq × dt`` in a lockstep fleet. ``seq`` counts control periods of the
publisher; a command carries the ``seq`` and ``stamp`` of the odometry it
answers.

Decoding validates every field (types, finite numbers, a known robot id
shape), so a message that decodes is safe to hand to the maths. Unknown extra
fields are ignored, so that a newer publisher can add fields without breaking
older subscribers.
"""

from __future__ import annotations

import math
import re
from typing import ClassVar

import msgspec

from zentrack.schemas.errors import ZentrackError

SCHEMA_VERSION = 1
"""Bumped on any change that an existing subscriber could not decode."""

MAX_ABS_POSITION_M = 1.0e6
MAX_ABS_SPEED = 100.0
MAX_ABS_ANGLE = 4 * math.pi
MAX_ABS_STAMP = 1.0e12
"""Values beyond these are not a wheeled mobile robot's: rejected as out of range."""


class MessageError(ZentrackError, ValueError):
    """A payload that decodes as JSON but is not a valid message."""


_ROBOT_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")


def is_valid_name(name: str) -> bool:
    """A robot id or a service name: 1-64 letters, digits, '-' or '_' (a key chunk, never starting with @)."""
    return _ROBOT_ID.fullmatch(name) is not None


def _check_robot_id(robot_id: str) -> None:
    if _ROBOT_ID.fullmatch(robot_id) is None:
        raise MessageError(f"robot_id {robot_id!r} must be 1-64 letters, digits, '-' or '_'")


def _check_finite(message: str, **values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise MessageError(f"{message}.{name} must be finite, got {value!r}")


def _check_header(message: str, robot_id: str, seq: int, stamp: float) -> None:
    _check_robot_id(robot_id)
    if seq < 0:
        raise MessageError(f"{message}.seq must be >= 0, got {seq}")
    _check_finite(message, stamp=stamp)
    if abs(stamp) > MAX_ABS_STAMP:
        raise MessageError(f"{message}.stamp {stamp} is out of range (|stamp| <= {MAX_ABS_STAMP:g} s)")


def _check_posture(message: str, x: float, y: float, theta: float, v: float, omega: float) -> None:
    _check_finite(message, x=x, y=y, theta=theta, v=v, omega=omega)
    if abs(x) > MAX_ABS_POSITION_M or abs(y) > MAX_ABS_POSITION_M:
        raise MessageError(f"{message}: position ({x}, {y}) is out of range (|x|, |y| <= {MAX_ABS_POSITION_M:g} m)")
    if abs(v) > MAX_ABS_SPEED or abs(omega) > MAX_ABS_SPEED:
        raise MessageError(f"{message}: velocity ({v}, {omega}) is out of range (<= {MAX_ABS_SPEED:g})")
    if abs(theta) > MAX_ABS_ANGLE:
        raise MessageError(f"{message}.theta {theta} is out of range (|theta| <= 4π)")


def _posture_ok(message: _PostureMessage) -> bool:
    """One expression for the common case; a comparison with NaN is False, so
    ``abs(x) <= bound`` also rejects NaN and ±inf (the detailed checks then say which)."""
    return (
        message.seq >= 0
        and abs(message.stamp) <= MAX_ABS_STAMP
        and abs(message.x) <= MAX_ABS_POSITION_M
        and abs(message.y) <= MAX_ABS_POSITION_M
        and abs(message.theta) <= MAX_ABS_ANGLE
        and abs(message.v) <= MAX_ABS_SPEED
        and abs(message.omega) <= MAX_ABS_SPEED
        and _ROBOT_ID.fullmatch(message.robot_id) is not None
    )


class _PostureMessage(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """A robot's posture (x, y, θ) and velocities (v, ω) at ``stamp``: the fields of
    ``Odometry`` and ``ReferencePosture``, which differ only in who sends them."""

    robot_id: str
    seq: int
    stamp: float
    x: float
    y: float
    theta: float
    v: float
    omega: float

    _kind: ClassVar[str] = "posture"

    def __post_init__(self) -> None:
        if _posture_ok(self):
            return
        _check_header(self._kind, self.robot_id, self.seq, self.stamp)
        _check_posture(self._kind, self.x, self.y, self.theta, self.v, self.omega)


class Odometry(_PostureMessage, frozen=True, kw_only=True, gc=False):
    """A robot's posture and velocities, published by the robot every control period."""

    _kind: ClassVar[str] = "odometry"


class ReferencePosture(_PostureMessage, frozen=True, kw_only=True, gc=False):
    """The posture p_t and velocities (v_t, ω_t) a robot should have at ``stamp``."""

    _kind: ClassVar[str] = "reference"


class AccelerationCommand(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """Linear and angular accelerations (a_c, β_c) to apply for the next control period."""

    robot_id: str
    seq: int
    stamp: float
    linear_accel: float
    angular_accel: float

    def __post_init__(self) -> None:
        if (
            self.seq >= 0
            and abs(self.stamp) <= MAX_ABS_STAMP
            and abs(self.linear_accel) <= MAX_ABS_SPEED
            and abs(self.angular_accel) <= MAX_ABS_SPEED
            and _ROBOT_ID.fullmatch(self.robot_id) is not None
        ):
            return
        _check_header("command", self.robot_id, self.seq, self.stamp)
        _check_finite("command", linear_accel=self.linear_accel, angular_accel=self.angular_accel)
        if abs(self.linear_accel) > MAX_ABS_SPEED or abs(self.angular_accel) > MAX_ABS_SPEED:
            raise MessageError("command: acceleration out of range")


ROBOT_STATES = ("tracking", "braking", "stopped", "waiting")
"""tracking: under fresh commands; braking: no valid command for command_timeout, decelerating at
the bounds; stopped: braked to rest, waiting for commands; waiting: no command yet since start."""


class RobotStatus(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """A robot's safety state, published on every change and once a second."""

    robot_id: str
    seq: int
    stamp: float
    state: str
    reason: str = ""

    def __post_init__(self) -> None:
        _check_header("status", self.robot_id, self.seq, self.stamp)
        if self.state not in ROBOT_STATES:
            raise MessageError(f"status.state must be one of {', '.join(ROBOT_STATES)}, got {self.state!r}")


MAX_BATCH_ITEMS = 100_000
"""The most robots one batch may carry."""


def _check_batch(kind: str, sender: str, items: int) -> None:
    if _ROBOT_ID.fullmatch(sender) is None:  # the sender's name is a key chunk: the robot id rule
        raise MessageError(f"{kind}.sender {sender!r} must be 1-64 letters, digits, '-' or '_'")
    if items > MAX_BATCH_ITEMS:
        raise MessageError(f"{kind} of {items} items is out of range (at most {MAX_BATCH_ITEMS})")


class OdometryBatch(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """The odometry of every robot a robot-sim simulates, at one step, in one payload.

    Each item is a complete ``Odometry``, validated as if it came alone. A
    batch carries a whole step of a robot-sim in one Zenoh put instead of one
    per robot (docs/performance.md, "Batched wire", says what that saves).
    """

    sender: str
    items: list[Odometry]

    def __post_init__(self) -> None:
        _check_batch("odometry batch", self.sender, len(self.items))


class ReferenceBatch(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """The references of many robots at one step, in one payload (items as ``ReferencePosture``)."""

    sender: str
    items: list[ReferencePosture]

    def __post_init__(self) -> None:
        _check_batch("reference batch", self.sender, len(self.items))


class CommandBatch(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """A controller's commands for the robots whose odometry came batched, in one payload."""

    sender: str
    items: list[AccelerationCommand]

    def __post_init__(self) -> None:
        _check_batch("command batch", self.sender, len(self.items))


BATCH_TYPES: tuple[type[msgspec.Struct], ...] = (OdometryBatch, ReferenceBatch, CommandBatch)

MESSAGE_TYPES: tuple[type[msgspec.Struct], ...] = (
    Odometry,
    ReferencePosture,
    AccelerationCommand,
    RobotStatus,
    *BATCH_TYPES,
)


def unchecked(message_type: type[msgspec.Struct]) -> type[msgspec.Struct]:
    """A twin of ``message_type`` that skips validation: the same fields, encoded to the same bytes.

    For a sender whose values come from validated inputs through the model (the
    controller's commands, the robot-sim's odometry, the planner's references):
    building a checked message costs about a microsecond, a thousand robots a
    millisecond of every control period, and every receiver validates anyway.
    """
    fields = [(f.name, f.type) for f in msgspec.structs.fields(message_type)]
    return msgspec.defstruct(f"Unchecked{message_type.__name__}", fields, kw_only=True, frozen=True, gc=False)


UncheckedOdometry = unchecked(Odometry)
UncheckedReference = unchecked(ReferencePosture)
UncheckedCommand = unchecked(AccelerationCommand)
