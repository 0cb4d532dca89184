"""Missions: work given to a robot while its fleet runs, one msgspec Struct per kind.

A mission is JSON tagged by ``kind``::

    {"kind": "goto", "x": 5.0, "y": 2.0, "theta": 1.57}
    {"kind": "waypoints", "points": [[2.0, 0.0], [4.0, 2.0]], "speed": 0.5}
    {"kind": "route", "pieces": [{"line": 5.0}, {"arc": 90.0, "radius": 3.0}]}
    {"kind": "trajectory", "samples": [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0, 0.01, 0.0]]}
    {"kind": "stop"}

Every kind takes ``speed`` (m/s, the cruise speed; default the robot's
``v_ref``) and ``append`` (true: queued after the robot's current mission;
false, the default: it replaces it). Postures are in the fleet's frame,
angles in radians. ``core.mission_plan`` turns a mission into the reference
the planner publishes (docs/controller.md, *Missions*).

Decoding is strict: an unknown field, a missing one, a number out of its
range (NaN and ±inf included) or a list too long or empty is refused, with a
message that names the field.
"""

from __future__ import annotations

from typing import Annotated

import msgspec
from msgspec import Meta

from .config import RouteSegment
from .errors import ConfigError
from .messages import MAX_ABS_ANGLE, MAX_ABS_POSITION_M, MAX_ABS_SPEED, RobotId, _Header
from .trajectory import step_problem

MAX_WAYPOINTS = 1_000
MAX_ROUTE_PIECES = 1_000
MAX_TRAJECTORY_SAMPLES = 10_000
MAX_SAMPLE_TIME_S = 1.0e7
MAX_PATH_POINTS = 100
"""A ``MissionStatus``'s drawing of the mission's path has at most this many points."""
"""s: the largest |t| of a trajectory mission's sample."""

_Position = Annotated[float, Meta(ge=-MAX_ABS_POSITION_M, le=MAX_ABS_POSITION_M)]
_Angle = Annotated[float, Meta(ge=-MAX_ABS_ANGLE, le=MAX_ABS_ANGLE)]
Point = tuple[_Position, _Position]
"""(x m, y m) in the fleet's frame."""


class _Mission(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True, tag_field="kind"):
    """The fields every mission has."""

    speed: Annotated[float, Meta(gt=0.0, le=MAX_ABS_SPEED, description="m/s, cruise speed; default v_ref")] | None = (
        None
    )
    append: Annotated[bool, Meta(description="queue after the current mission instead of replacing it")] = False


class Goto(_Mission, frozen=True, forbid_unknown_fields=True, kw_only=True, tag="goto"):
    """Drive to the pose (x, y, θ) and come to rest at it, heading θ."""

    x: _Position
    y: _Position
    theta: _Angle


class Waypoints(_Mission, frozen=True, forbid_unknown_fields=True, kw_only=True, tag="waypoints"):
    """Pass through each point in turn and come to rest at the last, heading ``theta`` (default: the last leg's)."""

    points: Annotated[list[Point], Meta(min_length=1, max_length=MAX_WAYPOINTS)]
    theta: (
        Annotated[
            float,
            Meta(
                ge=-MAX_ABS_ANGLE,
                le=MAX_ABS_ANGLE,
                description="rad, heading at the last point; default the last leg's",
            ),
        ]
        | None
    ) = None


class Route(_Mission, frozen=True, forbid_unknown_fields=True, kw_only=True, tag="route"):
    """The fleet file's route pieces (lines and arcs), driven from where the robot's reference is, then a
    stop at the route's end."""

    pieces: Annotated[list[RouteSegment], Meta(min_length=1, max_length=MAX_ROUTE_PIECES)]


_Time = Annotated[float, Meta(ge=-MAX_SAMPLE_TIME_S, le=MAX_SAMPLE_TIME_S)]
_Rate = Annotated[float, Meta(ge=-MAX_ABS_SPEED, le=MAX_ABS_SPEED)]
TrajectorySample = tuple[_Time, _Position, _Position, _Angle, _Rate, _Rate]
"""(t s, x m, y m, θ rad, v m/s, ω rad/s): one row of the fleet file's trajectory CSV."""


class Trajectory(_Mission, frozen=True, forbid_unknown_fields=True, kw_only=True, tag="trajectory"):
    """Time-stamped samples (t, x, y, θ, v, ω), the rows of the fleet file's trajectory CSV
    (``schemas.trajectory``): t strictly increasing (relative: the first sample's t is where the trajectory
    starts), each row reached by the arc of the row before, and the first at rest (v = ω = 0). The
    reference drives to the first sample as a ``goto`` (at ``speed``), follows the samples in time, and
    after the last brakes to rest (docs/controller.md, *Missions*)."""

    samples: Annotated[list[TrajectorySample], Meta(min_length=2, max_length=MAX_TRAJECTORY_SAMPLES)]

    def __post_init__(self) -> None:
        first = self.samples[0]
        if first[4] != 0.0 or first[5] != 0.0:
            raise ValueError(
                f"samples[0]: a trajectory mission starts at rest (v = omega = 0 at its first sample), "
                f"got v = {first[4]:g}, omega = {first[5]:g}"
            )
        for i in range(1, len(self.samples)):
            problem = step_problem(self.samples[i - 1], self.samples[i])
            if problem is not None:
                raise ValueError(f"samples[{i}] (t = {self.samples[i][0]:g}): {problem}")


class Stop(_Mission, frozen=True, forbid_unknown_fields=True, kw_only=True, tag="stop"):
    """Brake to rest on the current path (at half a_max, its curvature kept) and hold there."""


Mission = Goto | Waypoints | Route | Trajectory | Stop
"""Any mission, told apart by its ``kind``."""

MISSION_KINDS = ("goto", "waypoints", "route", "trajectory", "stop")

_decoder = msgspec.json.Decoder(Mission)


def decode_mission(payload: bytes | str) -> Mission:
    """A mission from its JSON; ``msgspec.ValidationError`` (or ``DecodeError``) names what is wrong."""
    return _decoder.decode(payload)


def mission_kind(mission: Mission) -> str:
    """The mission's ``kind`` tag (``goto``, ``waypoints``, ...)."""
    return str(mission.__struct_config__.tag)


def speed_problem(mission: Mission, max_speed: float) -> str | None:
    """Why ``mission`` is too fast for a robot of ``max_speed`` (its speed, or a trajectory sample's |v|,
    above it); None if it is not."""
    if mission.speed is not None and mission.speed > max_speed:
        return f"speed {mission.speed:g} m/s is above the robot's max_speed {max_speed:g}"
    if isinstance(mission, Trajectory):
        for i, sample in enumerate(mission.samples):
            if abs(sample[4]) > max_speed:
                return (
                    f"samples[{i}] (t = {sample[0]:g}): |v| = {abs(sample[4]):g} m/s is above the robot's "
                    f"max_speed {max_speed:g}"
                )
    return None


MAX_SCRIPT_AT_S = 1.0e7
"""s: the latest a ``[[missions]]`` table may give its mission (about 116 days)."""


class ScriptedMission(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A fleet file's ``[[missions]]`` table: at ``at`` s of the run, robot ``robot`` is given one mission,
    written as a table named for its kind::

        [[missions]]
        at = 5.0
        robot = "r1"
        goto = { x = 10.0, y = 5.0, theta = 1.5708 }

    In lockstep it takes effect at step ceil(at / dt), in real time at the first step from then on.
    """

    at: Annotated[float, Meta(ge=0.0, le=MAX_SCRIPT_AT_S)]
    robot: str
    goto: Goto | None = None
    waypoints: Waypoints | None = None
    route: Route | None = None
    trajectory: Trajectory | None = None
    stop: Stop | None = None

    def __post_init__(self) -> None:
        given = [kind for kind in MISSION_KINDS if getattr(self, kind) is not None]
        if len(given) != 1:
            told = ", ".join(given) if given else "none"
            raise ConfigError(
                f"missions (robot {self.robot!r}, at {self.at:g} s): give one of {', '.join(MISSION_KINDS)} "
                f"(a table: goto = {{ x = 1.0, y = 2.0, theta = 0.0 }}), got {told}"
            )

    @property
    def mission(self) -> Mission:
        """The mission this table gives."""
        found = self.goto or self.waypoints or self.route or self.trajectory or self.stop
        assert found is not None  # __post_init__'s check
        return found


MISSION_STATES = ("none", "queued", "active", "done", "cancelled", "failed")
"""none: never given a mission (holding at its path's rest, or on its path); queued: given, waiting behind
another (append); active: driving the reference; done: came to rest at its end (the robot then holds);
cancelled: replaced by a later mission; failed: accepted, then found impossible to carry out."""

_MISSION_STATE_PATTERN = "^(" + "|".join(MISSION_STATES) + r")$(?!\n)"
MAX_REASON = 500


class MissionReply(msgspec.Struct, frozen=True, kw_only=True):
    """A planner's answer to a mission sent on ``zentrack/<fleet>/<robot>/mission``."""

    robot: Annotated[RobotId, Meta(description="the robot the mission was for")]
    accepted: Annotated[bool, Meta(description="true: it takes effect at `step`; false: `reason` says why not")]
    mission: Annotated[str, Meta(max_length=64, description="the mission's id (m1, m2, ...); empty when refused")] = ""
    kind: Annotated[
        str, Meta(max_length=32, description="goto, waypoints, route, trajectory or stop; empty when unknown")
    ] = ""
    step: Annotated[int, Meta(ge=-1, description="the control step it takes effect at; -1 when refused")] = -1
    reason: Annotated[str, Meta(max_length=MAX_REASON, description="why it was refused, for people")] = ""


MAX_SECTION_POINTS = 20
"""A ``TrafficHold``'s drawing of the section its robot waits for has at most this many points."""
MAX_DEADLOCK_ROBOTS = 100
"""A ``TrafficHold`` names at most this many robots of its deadlock (a cycle of waits is rarely over 4)."""


class TrafficHold(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """Why shared space holds a robot back (docs/traffic.md), on its ``MissionStatus``: the robot it waits
    for, the robots of its deadlock if it is in one, and the section it waits for, to draw it."""

    waits_for: Annotated[RobotId, Meta(description="the robot it waits for (the one that goes first)")]
    reason: Annotated[str, Meta(max_length=100, description="for people: 'waiting for r7', 'deadlock: waiting for r7'")]
    deadlock: Annotated[
        list[RobotId],
        Meta(max_length=MAX_DEADLOCK_ROBOTS, description="its deadlock's robots, itself too; empty: it only waits"),
    ] = msgspec.field(default_factory=list)
    section: Annotated[
        list[Point],
        Meta(max_length=MAX_SECTION_POINTS,
             description="m: points (x, y) along its path from where it stops to the end of the section it waits for"),
    ] = msgspec.field(default_factory=list)  # fmt: skip


class MissionStatus(_Header, frozen=True, kw_only=True, gc=False):
    """A robot's mission as its planner has it, on ``zentrack/<fleet>/<robot>/mission_state``: published
    when it changes (given, done, cancelled), and when shared space starts or stops holding the robot back
    (``traffic``, ``traffic_wait_s``), and answered to a get on that key. ``seq`` is the planner's step,
    ``stamp`` its time."""

    mission: Annotated[str, Meta(max_length=64, description="the mission's id; empty for none")] = ""
    kind: Annotated[str, Meta(max_length=32, description="its kind; empty for none")] = ""
    state: Annotated[str, Meta(pattern=_MISSION_STATE_PATTERN, description=" | ".join(MISSION_STATES))] = "none"
    progress: Annotated[float, Meta(ge=0.0, le=1.0, description="share of its path covered")] = 0.0
    distance_to_go_m: Annotated[float, Meta(ge=0.0, le=1e9, description="m of path left")] = 0.0
    given_step: Annotated[int, Meta(ge=-1, description="the step it was given at; -1 for none")] = -1
    start_step: Annotated[int, Meta(ge=-1, description="the step it took (or takes) effect at; -1 for none")] = -1
    spec: Annotated[Mission | None, Meta(description="the mission as it was given (what a replay needs)")] = None
    path: Annotated[
        list[Point],
        Meta(max_length=MAX_PATH_POINTS, description="m: points (x, y) along its planned path, to draw it"),
    ] = msgspec.field(default_factory=list)
    """Its planned path, start to end, evenly spaced (at most ``MAX_PATH_POINTS``): on a put that says a
    mission is queued or active, and in an answer to a get with ``?path``; else empty."""
    traffic: Annotated[
        TrafficHold | None, Meta(description="shared space: why it is held back now; null when it is not")
    ] = None
    traffic_wait_s: Annotated[
        float, Meta(ge=0.0, le=1e12, description="s shared space has slowed it so far (its periods at a rate below 1)")
    ] = 0.0


class JournalHeader(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True, tag="header"):
    """The first line of a planner's mission journal (``planner --mission-journal FILE``): whose it is. A
    planner refuses a journal of another fleet, clock or epoch: its steps would mean other times."""

    fleet: str
    planner: str
    clock: str
    epoch: float


class JournalEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True, tag="mission"):
    """One accepted mission, as a line of the journal, written (and flushed to disk) before the reply.

    ``state`` is the reference state (x, y, θ, v, ω) its plan started from at ``start_step``: a restarted
    planner plans it again from there (the same inputs, so the same references to the last bit) without
    replaying the missions before it.
    """

    robot: RobotId
    id: Annotated[str, Meta(max_length=64)]
    given_step: Annotated[int, Meta(ge=0)]
    start_step: Annotated[int, Meta(ge=0)]
    state: tuple[float, float, float, float, float]
    mission: Mission
    path_time: float | None = None
    """Where its plan starts in its robot's path time (``start_step`` × dt unless shared space held the robot
    back: docs/traffic.md); None in a journal written before it was kept, read as ``start_step`` × dt."""


JournalLine = JournalHeader | JournalEntry
