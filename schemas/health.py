"""A service's health answer (``zentrack/<fleet>/@health/<role>/<name>``, docs/protocol.md), as Structs.

Every answer has the common part of :class:`Health`; each role adds its own, and the answers are a
tagged union on ``service`` (the role): :data:`HealthAnswer`, decoded by :func:`decode_health`. The
JSON is the protocol's: a field of the common part that a service does not have is left out (``peers``
of a service that watches none; ``robots`` and ``cpu_s``, the one of the live answer, the other of the
final health a service logs as it ends: ``runtime.service.log_final_health``).
"""

from __future__ import annotations

from typing import Annotated, Any

import msgspec
from msgspec import Meta

from .settings import Clock, Scheduling, Wire


class Peers(msgspec.Struct):
    """The services a service depends on, by ``<role>/<name>``: alive, lost (gone without leaving), left."""

    alive: list[str]
    lost: list[str]
    left: list[str]


class Pacing(msgspec.Struct):
    """A real-time loop's pace (docs/reliability.md, *Overload*): the rate it kept over the last
    ``window_s`` against its period's, and the periods (steps) it dropped as stale to keep up."""

    rate_hz: Annotated[float, Meta(gt=0.0, description="the rate it is meant to run at, 1/dt, Hz")]
    effective_hz: Annotated[float, Meta(ge=0.0, description="passes a second it ran over the last window, Hz")]
    window_s: Annotated[float, Meta(gt=0.0, description="the window of effective_hz and dropped_recent, s")]
    dropped: Annotated[int, Meta(ge=0, description="periods (steps) dropped as stale since the start")]
    dropped_recent: Annotated[int, Meta(ge=0, description="periods (steps) dropped within the last window")]
    overloaded: Annotated[bool, Meta(description="it dropped a period within the last window")]


class Health(msgspec.Struct, kw_only=True, omit_defaults=True, tag_field="service", tag="service"):
    """What every service answers: who it is, since when, the messages it received, sent and refused."""

    name: Annotated[str, Meta(description="the service's --name")]
    fleet: str
    clock: Clock
    scheduling: Annotated[Scheduling, Meta(description="the class its loop runs in (idle: an observer's)")]
    uptime_s: Annotated[float, Meta(ge=0.0, description="s since the service started")]
    received: Annotated[int, Meta(ge=0, description="per-robot messages received (a batch counts its items)")]
    sent: Annotated[int, Meta(ge=0, description="per-robot messages sent (a batch counts its items)")]
    rejected: Annotated[dict[str, int], Meta(description="refused messages by reason (docs/protocol.md)")]
    robots: Annotated[
        dict[str, Any] | None, Meta(description="each robot's state as the service sees it (not in a final health)")
    ] = None
    peers: Peers | None = None
    cpu_s: Annotated[float | None, Meta(description="a final health only: the process's CPU seconds")] = None
    pacing: Annotated[
        Pacing | None, Meta(description="real time, a planner, controller or robot-sim: its loop's pace")
    ] = None


# -- each role's part -------------------------------------------------------------------------------------------


class PlannerRobot(msgspec.Struct, kw_only=True, omit_defaults=True):
    """A robot as its planner sees it: the references it published, and its mission (a robot never given
    one has none of the mission fields)."""

    state: Annotated[str, Meta(description="planned")]
    references_published: Annotated[int, Meta(ge=0, description="references published for the robot")]
    mission: Annotated[str, Meta(description="its mission's id (m1, ...): the active, next or last one")] = ""
    mission_kind: Annotated[str, Meta(description="goto, waypoints, route or stop")] = ""
    mission_state: Annotated[str, Meta(description="queued, active, done or cancelled")] = ""
    progress: Annotated[float, Meta(ge=0.0, le=1.0, description="share of the mission's path covered")] = 0.0
    distance_to_go_m: Annotated[float, Meta(ge=0.0, description="m of the mission's path left")] = 0.0
    traffic: Annotated[str, Meta(description="why shared space holds it back: 'waiting for r7', 'deadlock: …'")] = ""
    traffic_wait_s: Annotated[float, Meta(ge=0.0, description="s it was slowed by shared space so far")] = 0.0


class PlannerMissionCounts(msgspec.Struct):
    """The missions a planner was sent: accepted, and refused by reason (``planner/missions.py``)."""

    accepted: Annotated[int, Meta(ge=0)]
    refused: dict[str, int]
    restored: Annotated[int, Meta(ge=0)] = 0
    """Missions read back from the planner's journal when it started (a restart's)."""
    journal_failures: Annotated[int, Meta(ge=0)] = 0
    """Steps whose accepted missions could not be written to the journal (they were replied to and hold,
    but a restart would not know them)."""
    replanned: Annotated[int, Meta(ge=0)] = 0
    """Real time: plans made again from a later step because the loop reached the step a mission was
    planned from before its planning ended (``planner/planning.py``)."""


class PlannerHealth(Health, kw_only=True, tag="planner"):
    """A planner's health."""

    robots: dict[str, PlannerRobot] | None = None
    missions: PlannerMissionCounts | None = None
    deadlocks: list[list[str]] | None = None
    """Shared space: the robots of each deadlock (a cycle of waits, docs/traffic.md)."""
    traffic_waits: dict[str, float] | None = None
    """Shared space: each robot it has slowed so far, and for how long (s; kept in the final health, which
    leaves ``robots`` out)."""


class ControllerRobot(msgspec.Struct):
    """A robot as its controller sees it: tracking, braking or idle, and the commands it answered."""

    active: Annotated[bool, Meta(description="its odometry is fresh")]
    state: Annotated[str, Meta(description="tracking, braking or idle")]
    last_seq: Annotated[int, Meta(ge=-1, description="seq of the newest odometry answered, -1 before any")]
    commands: Annotated[int, Meta(ge=0, description="commands sent to the robot")]


class ControllerHealth(Health, kw_only=True, tag="controller"):
    """A controller's health: and the odometry it replaced with a newer one before answering it."""

    robots: dict[str, ControllerRobot] | None = None
    superseded_odometry: Annotated[
        int, Meta(ge=0, description="odometry replaced by a newer one of its robot before it was answered")
    ]


class RobotSimRobot(msgspec.Struct):
    """A simulated robot: its safety state, the step, the last command it applied, its velocity."""

    state: Annotated[str, Meta(description="tracking, braking, stopped or waiting")]
    step: Annotated[int, Meta(ge=0, description="the step k it is at")]
    last_command_seq: Annotated[int, Meta(ge=-1, description="seq of the last command applied, -1 before any")]
    v: Annotated[float, Meta(description="m/s")]
    omega: Annotated[float, Meta(description="rad/s")]


class Latency(msgspec.Struct, omit_defaults=True):
    """ms from an odometry's put to its command's arrival: the count, and once there is one its p50, p99, max."""

    count: Annotated[int, Meta(ge=0, description="commands timed")]
    p50: float | None = None
    p99: float | None = None
    max: float | None = None


class RobotSimPerformance(msgspec.Struct):
    """A robot-sim's control periods: those its robots had, those whose command came late."""

    latency_ms: Latency
    ticks: Annotated[int, Meta(ge=0, description="ticks of the loop")]
    periods: Annotated[int, Meta(ge=0, description="robot periods that had a command to wait for")]
    missed_periods: Annotated[int, Meta(ge=0, description="periods whose command came late")]
    missed_fraction: Annotated[float, Meta(ge=0.0, le=1.0)]
    waiting_periods: Annotated[int, Meta(ge=0, description="periods of robots that never had a command yet")]
    tick_overruns: Annotated[int, Meta(ge=0, description="ticks that began late")]
    braking_periods: Annotated[
        int, Meta(ge=0, description="robot periods run under the braking command (no valid command)")
    ] = 0
    dropped_periods: Annotated[
        int, Meta(ge=0, description="ticks skipped because the loop ran late (no odometry went out for them)")
    ] = 0


class RobotSimHealth(Health, kw_only=True, tag="robot-sim"):
    """A robot-sim's health: and its wire, and its control periods (missed ones, command latency)."""

    robots: dict[str, RobotSimRobot] | None = None
    wire: Wire
    performance: RobotSimPerformance


class RecordingBacklog(msgspec.Struct):
    """The recorder's backlog: its largest size, and how often memory was handed back."""

    peak_bytes: Annotated[int, Meta(ge=0, description="the largest backlog, bytes")]
    memory_releases: Annotated[int, Meta(ge=0, description="times memory was handed back to the system")]


class Recording(msgspec.Struct):
    """The recorder's file: its queue, its backlog's peak, what it recorded (robot messages by kind)."""

    file: Annotated[str, Meta(description="the recording's path")]
    queued: Annotated[int, Meta(ge=0, description="payloads waiting in the queue")]
    backlog: RecordingBacklog
    recorded: Annotated[dict[str, int], Meta(description="robot messages recorded, by kind")]
    derived: Annotated[int, Meta(ge=0, description="derived messages written")]
    rejected: Annotated[int, Meta(ge=0, description="payloads kept apart as rejected")]
    messages: Annotated[int, Meta(ge=0, description="messages in the file")]
    dropped: Annotated[
        int, Meta(ge=0, description="payloads dropped, the oldest first, when the queue held its bound")
    ] = 0


class RecorderHealth(Health, kw_only=True, tag="recorder"):
    """A recorder's health: and its recording."""

    recording: Recording


class ViewerRobot(msgspec.Struct):
    """A robot as the viewer sees it: its newest safety state, '' before its first status."""

    state: str


class ViewerStats(msgspec.Struct):
    """The viewer's Foxglove side: its address, its rate, the frames it sent and dropped."""

    address: Annotated[str, Meta(description="where Foxglove connects")]
    view_rate: Annotated[float, Meta(gt=0.0, description="frames per second, Hz")]
    frames: Annotated[int, Meta(ge=0, description="frames sent")]
    dropped_frames: Annotated[int, Meta(ge=0, description="frames skipped to keep the rate")]
    replaced_payloads: Annotated[
        int, Meta(ge=0, description="payloads replaced by a newer one of their key before a frame read them")
    ]
    ring_overflows: Annotated[int, Meta(ge=0, description="samples a full subscriber ring let go")]


class ViewerGoals(msgspec.Struct):
    """The goals Foxglove clients published (``viewer --foxglove-publish``): sent to a planner and accepted,
    and refused by reason (``services/viewer/goals.py``: REFUSALS)."""

    accepted: Annotated[int, Meta(ge=0)]
    refused: dict[str, int]


class ViewerHealth(Health, kw_only=True, tag="viewer"):
    """A viewer's health: and the frames it sent to Foxglove, and those it dropped; with publishing, the goals."""

    robots: dict[str, ViewerRobot] | None = None
    viewer: ViewerStats
    goals: Annotated[ViewerGoals | None, Meta(description="only with --foxglove-publish")] = None


class Ros2Robot(msgspec.Struct):
    """A ROS 2 robot as its ros2-adapter sees it: its state and why, the cmd_vel type, the messages."""

    state: Annotated[str, Meta(description="waiting, tracking, braking or stopped")]
    reason: Annotated[str, Meta(description="why, in words")]
    cmd_vel_type: Annotated[str, Meta(description="Twist, TwistStamped, or unmatched")]
    odometry: Annotated[int, Meta(ge=0, description="odometry samples taken")]
    commands: Annotated[int, Meta(ge=0, description="velocity commands sent")]
    held: Annotated[int, Meta(ge=0, description="periods that repeated the held velocity (no answer in time)")]
    v_cmd: Annotated[float, Meta(description="the last linear velocity sent, m/s")]
    omega_cmd: Annotated[float, Meta(description="the last angular velocity sent, rad/s")]


class Ros2Link(msgspec.Struct):
    """The ros2-adapter's ROS 2 side: the router it connects to, the domain, its Zenoh id."""

    connect: list[str]
    domain_id: Annotated[int, Meta(ge=0)]
    zid: str


class Ros2GoalCounts(msgspec.Struct):
    """The ROS 2 goals (``goal_pose``, ``plan``) a ros2-adapter relayed as missions: those the planner
    accepted, and those that became no mission, by reason (the adapter's own, or the planner's reply's)."""

    accepted: Annotated[int, Meta(ge=0)]
    refused: dict[str, int]


class Ros2AdapterHealth(Health, kw_only=True, tag="ros2-adapter"):
    """A ros2-adapter's health: and its ROS 2 side (the router it connects to, the domain, its Zenoh id),
    and the goals it was given in ROS 2."""

    robots: dict[str, Ros2Robot] | None = None
    ros2: Ros2Link
    goals: Ros2GoalCounts | None = None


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
