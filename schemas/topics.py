"""The one registry of Zenoh keys: every service, the recorder and the docs read it.

Per-robot keys are ``zentrack/<fleet>/<robot>/<kind>``. Keys that are not a
robot's start with an ``@`` chunk (``zentrack/<fleet>/@alive/...``): Zenoh
never matches such a *verbatim* chunk with a wildcard, so
``zentrack/<fleet>/*/odom`` or ``zentrack/<fleet>/**`` can never pick them up
by accident, and no robot id can collide with them (ids cannot start with @).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import msgspec

from .messages import (
    AccelerationCommand,
    CommandBatch,
    Odometry,
    OdometryBatch,
    ReferenceBatch,
    ReferencePosture,
    RobotStatus,
)
from .missions import MissionStatus

ROOT = "zentrack"


@dataclass(frozen=True)
class Topic:
    """A per-robot key and what flows on it."""

    kind: str
    schema: type[msgspec.Struct]
    publisher: str
    subscribers: str
    rate: str
    priority: str = "data"
    """Zenoh priority of its puts (a name of ``zenoh.Priority``, lower case): under load the message
    that closes the loop goes first, so commands over odometry over references."""
    recorded: bool = True

    def key(self, fleet: str, robot_id: str) -> str:
        return f"{ROOT}/{fleet}/{robot_id}/{self.kind}"

    def all_robots(self, fleet: str) -> str:
        """The key expression matching this topic for every robot of ``fleet``."""
        return f"{ROOT}/{fleet}/*/{self.kind}"

    @property
    def schema_name(self) -> str:
        return f"zentrack.{self.schema.__name__}"


ODOMETRY = Topic(
    kind="odom",
    schema=Odometry,
    publisher="the robot (robot-sim, or an outside robot)",
    subscribers="controller, planner (lockstep), recorder, launcher",
    rate="1/dt (every control period)",
    priority="interactive_high",
)
REFERENCE = Topic(
    kind="reference",
    schema=ReferencePosture,
    publisher="planner",
    subscribers="controller, recorder, launcher",
    rate="1/dt (real-time); one per odometry (lockstep)",
    priority="interactive_low",
)
COMMAND = Topic(
    kind="cmd",
    schema=AccelerationCommand,
    publisher="controller",
    subscribers="the robot, recorder, launcher",
    rate="one per odometry",
    priority="real_time",
)

STATUS = Topic(
    kind="status",
    schema=RobotStatus,
    publisher="the robot (robot-sim, or an outside robot)",
    subscribers="recorder, launcher, dashboards",
    rate="on every change of state, and 1 Hz",
)

MISSION_STATE = Topic(
    kind="mission_state",
    schema=MissionStatus,
    publisher="planner (the robot's shard)",
    subscribers="recorder, launcher, `zentrack mission status`",
    rate=(
        "on every change of a robot's mission (given, done, cancelled) or of its hold by shared space; "
        "a get on the key answers it"
    ),
)

TOPICS: tuple[Topic, ...] = (ODOMETRY, REFERENCE, COMMAND, STATUS, MISSION_STATE)
TOPIC_BY_KIND = {topic.kind: topic for topic in TOPICS}


def parse_key(key: str) -> tuple[str, str, Topic] | None:
    """(fleet, robot_id, topic) of a per-robot key, or None for any other key."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[2].startswith("@"):
        return None
    topic = TOPIC_BY_KIND.get(parts[3])
    if topic is None:
        return None
    return parts[1], parts[2], topic


def fleet_keys(fleet: str) -> str:
    """Every per-robot key of a fleet (not the @ keys)."""
    return f"{ROOT}/{fleet}/*/*"


BATCH = "@batch"


@dataclass(frozen=True)
class BatchTopic:
    """A key on which one sender puts the messages of many robots at once: ``zentrack/<fleet>/@batch/<kind>/<sender>``.

    Zentrack's own services talk batched (one put per step and kind instead
    of one per robot); a robot of another make keeps to the per-robot keys,
    and the controller answers each robot on the wire it came by.
    """

    item: Topic
    schema: type[msgspec.Struct]
    publisher: str
    subscribers: str
    rate: str

    @property
    def kind(self) -> str:
        return self.item.kind

    @property
    def priority(self) -> str:
        """A batch travels at its items' priority."""
        return self.item.priority

    def key(self, fleet: str, sender: str) -> str:
        return f"{ROOT}/{fleet}/{BATCH}/{self.item.kind}/{sender}"

    def all_senders(self, fleet: str) -> str:
        return f"{ROOT}/{fleet}/{BATCH}/{self.item.kind}/*"

    def keys_from(self, fleet: str, senders: Sequence[str] | None) -> list[str]:
        """The keys to subscribe to for the batches of ``senders`` (a shard's own: ``--...-from``); None: every
        sender's, one wildcard."""
        return [self.all_senders(fleet)] if senders is None else [self.key(fleet, s) for s in senders]

    @property
    def schema_name(self) -> str:
        return f"zentrack.{self.schema.__name__}"


ODOMETRY_BATCH = BatchTopic(
    item=ODOMETRY,
    schema=OdometryBatch,
    publisher="robot-sim (every robot it simulates)",
    subscribers="controller, planner (lockstep), recorder, launcher",
    rate="1/dt",
)
REFERENCE_BATCH = BatchTopic(
    item=REFERENCE,
    schema=ReferenceBatch,
    publisher="planner (every robot of the fleet)",
    subscribers="controller, recorder, launcher",
    rate="1/dt (real-time); one per odometry batch (lockstep)",
)
COMMAND_BATCH = BatchTopic(
    item=COMMAND,
    schema=CommandBatch,
    publisher="controller (the robots whose odometry came batched)",
    subscribers="robot-sim (its own robots), recorder, launcher",
    rate="one per odometry batch",
)
BATCH_TOPICS: tuple[BatchTopic, ...] = (ODOMETRY_BATCH, REFERENCE_BATCH, COMMAND_BATCH)
BATCH_TOPIC_BY_KIND = {topic.kind: topic for topic in BATCH_TOPICS}


def parse_batch_key(key: str) -> tuple[str, str, BatchTopic] | None:
    """(fleet, sender, batch topic) of a batch key, or None for any other key."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] != BATCH:
        return None
    topic = BATCH_TOPIC_BY_KIND.get(parts[3])
    if topic is None:
        return None
    return parts[1], parts[4], topic


def batch_keys(fleet: str) -> str:
    """Every batch key of a fleet."""
    return f"{ROOT}/{fleet}/{BATCH}/*/*"


def alive_key(fleet: str, role: str, name: str) -> str:
    """Liveliness token of a service (role planner, controller, robot-sim, ...) or a robot (role robot)."""
    return f"{ROOT}/{fleet}/@alive/{role}/{name}"


def alive_all(fleet: str, role: str = "*") -> str:
    return f"{ROOT}/{fleet}/@alive/{role}/*"


LEAVING = "leaving"
"""The chunk that makes a service's ``@alive`` key its *leaving* token's (``leaving_key``)."""


def leaving_key(fleet: str, role: str, name: str) -> str:
    """Liveliness token a service declares as it stops normally, before its ``@alive`` one goes: its peers then
    tell a clean leave from a loss (a killed process, a cut link), which no token deletion says by itself.
    Under the ``@alive`` key, one chunk deeper: ``alive_all`` does not match it, and a peer's one subscriber on
    ``alive_tree`` hears both in the order they were declared."""
    return f"{alive_key(fleet, role, name)}/{LEAVING}"


def alive_tree(fleet: str) -> str:
    """Every liveliness token of a fleet, the leaving ones too."""
    return f"{ROOT}/{fleet}/@alive/**"


def health_key(fleet: str, role: str, name: str) -> str:
    """Queryable answering a service's health as JSON."""
    return f"{ROOT}/{fleet}/@health/{role}/{name}"


def health_all(fleet: str) -> str:
    return f"{ROOT}/{fleet}/@health/**"


EPOCH = "@epoch"
"""The planner's queryable: the fleet's epoch, the Unix time at which the paths start (docs/protocol.md)."""


def epoch_key(fleet: str) -> str:
    """The key a planner answers its epoch on (an ``EpochAnswer``), and the others ask at start."""
    return f"{ROOT}/{fleet}/{EPOCH}"


MISSION = "mission"
"""The chunk of a robot's mission key: a get with a mission as its payload gives the robot that mission."""


def mission_key(fleet: str, robot_id: str) -> str:
    """Queryable of the planner that serves ``robot_id``: a get with a Mission (JSON) is answered with a
    MissionReply (docs/protocol.md, *Missions*)."""
    return f"{ROOT}/{fleet}/{robot_id}/{MISSION}"


def mission_all(fleet: str) -> str:
    """The key expression of every robot's mission key: what a planner declares its queryable on."""
    return f"{ROOT}/{fleet}/*/{MISSION}"
