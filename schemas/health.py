"""A service's health answer (``zentrack/<fleet>/@health/<role>/<name>``, docs/protocol.md), as Structs.

Every answer has the common part of :class:`Health`; each role adds its own, and the answers are a
tagged union on ``service`` (the role): :data:`HealthAnswer`, decoded by :func:`decode_health`. The
JSON is the protocol's: a field of the common part that a service does not have is left out (``peers``
of a service that watches none; ``robots`` and ``cpu_s``, the one of the live answer, the other of the
final health a service logs as it ends: ``runtime.service.log_final_health``).
"""

from __future__ import annotations

from typing import Any

import msgspec

from zentrack.schemas.settings import Clock, Scheduling, Wire


class Peers(msgspec.Struct):
    """The services a service depends on, by ``<role>/<name>``: alive, lost (gone without leaving), left."""

    alive: list[str]
    lost: list[str]
    left: list[str]


class Health(msgspec.Struct, kw_only=True, omit_defaults=True, tag_field="service", tag="service"):
    """What every service answers: who it is, since when, the messages it received, sent and refused."""

    name: str
    fleet: str
    clock: Clock
    scheduling: Scheduling
    uptime_s: float
    received: int
    """Per-robot messages received (a batch counts its items)."""
    sent: int
    rejected: dict[str, int]
    """Refused messages by reason (docs/protocol.md)."""
    robots: dict[str, Any] | None = None
    """Each robot's state as the service sees it (None: the final health, which leaves it out)."""
    peers: Peers | None = None
    cpu_s: float | None = None
    """The final health only: the process's CPU seconds."""


# -- each role's part -------------------------------------------------------------------------------------------


class PlannerRobot(msgspec.Struct):
    """A robot as its planner sees it: the references it published."""

    state: str
    references_published: int


class PlannerHealth(Health, kw_only=True, tag="planner"):
    """A planner's health."""

    robots: dict[str, PlannerRobot] | None = None


class ControllerRobot(msgspec.Struct):
    """A robot as its controller sees it: tracking, braking or idle, and the commands it answered."""

    active: bool
    state: str
    """``tracking``, ``braking`` or ``idle``."""
    last_seq: int
    commands: int


class ControllerHealth(Health, kw_only=True, tag="controller"):
    """A controller's health: and the odometry it replaced with a newer one before answering it."""

    robots: dict[str, ControllerRobot] | None = None
    superseded_odometry: int


class RobotSimRobot(msgspec.Struct):
    """A simulated robot: its safety state, the step, the last command it applied, its velocity."""

    state: str
    step: int
    last_command_seq: int
    v: float
    omega: float


class Latency(msgspec.Struct, omit_defaults=True):
    """ms from an odometry's put to its command's arrival: the count, and once there is one its p50, p99, max."""

    count: int
    p50: float | None = None
    p99: float | None = None
    max: float | None = None


class RobotSimPerformance(msgspec.Struct):
    """A robot-sim's control periods: those its robots had, those whose command came late."""

    latency_ms: Latency
    ticks: int
    periods: int
    missed_periods: int
    missed_fraction: float
    waiting_periods: int
    tick_overruns: int


class RobotSimHealth(Health, kw_only=True, tag="robot-sim"):
    """A robot-sim's health: and its wire, and its control periods (missed ones, command latency)."""

    robots: dict[str, RobotSimRobot] | None = None
    wire: Wire
    performance: RobotSimPerformance


class RecordingBacklog(msgspec.Struct):
    """The recorder's backlog: its largest size, and how often memory was handed back."""

    peak_bytes: int
    memory_releases: int


class Recording(msgspec.Struct):
    """The recorder's file: its queue, its backlog's peak, what it recorded (robot messages by kind)."""

    file: str
    queued: int
    backlog: RecordingBacklog
    recorded: dict[str, int]
    derived: int
    rejected: int
    messages: int


class RecorderHealth(Health, kw_only=True, tag="recorder"):
    """A recorder's health: and its recording."""

    robots: dict[str, dict[str, Any]] | None = None
    recording: Recording


class ViewerRobot(msgspec.Struct):
    """A robot as the viewer sees it: its newest safety state, '' before its first status."""

    state: str


class ViewerStats(msgspec.Struct):
    """The viewer's Foxglove side: its address, its rate, the frames it sent and dropped."""

    address: str
    view_rate: float
    frames: int
    dropped_frames: int
    replaced_payloads: int
    ring_overflows: int


class ViewerHealth(Health, kw_only=True, tag="viewer"):
    """A viewer's health: and the frames it sent to Foxglove, and those it dropped."""

    robots: dict[str, ViewerRobot] | None = None
    viewer: ViewerStats


class Ros2Robot(msgspec.Struct):
    """A ROS 2 robot as its ros2-adapter sees it: its state and why, the cmd_vel type, the messages."""

    state: str
    reason: str
    cmd_vel_type: str
    odometry: int
    commands: int
    held: int
    v_cmd: float
    omega_cmd: float


class Ros2Link(msgspec.Struct):
    """The ros2-adapter's ROS 2 side: the router it connects to, the domain, its Zenoh id."""

    connect: list[str]
    domain_id: int
    zid: str


class Ros2AdapterHealth(Health, kw_only=True, tag="ros2-adapter"):
    """A ros2-adapter's health: and its ROS 2 side (the router it connects to, the domain, its Zenoh id)."""

    robots: dict[str, Ros2Robot] | None = None
    ros2: Ros2Link


HealthAnswer = PlannerHealth | ControllerHealth | RobotSimHealth | RecorderHealth | ViewerHealth | Ros2AdapterHealth
"""Any service's health answer, told apart by its ``service``."""


def role_of(answer: Health) -> str:
    """The answer's ``service``: the role of the service that gave it (the union's tag, held by its class)."""
    return str(answer.__struct_config__.tag)


_DECODER: msgspec.json.Decoder[HealthAnswer] = msgspec.json.Decoder(HealthAnswer)


def decode_health(payload: bytes | str) -> HealthAnswer:
    """A health answer, checked against its role's Struct; raises ``msgspec.DecodeError`` (a ``ValidationError``
    for a valid JSON of the wrong shape) on anything else."""
    return _DECODER.decode(payload)
