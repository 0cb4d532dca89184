"""The controller service on Zenoh: its session, inboxes, subscribers, publishers, health and loop.

What it decides, which command answers each robot's odometry, is
``ControllerLogic`` (``logic.py``, no Zenoh); this node feeds it what its
inboxes queued, with the machine's clocks, and publishes what it returns on
the wire each robot's odometry came by: one columnar batch for the batched,
one put on its own key for each other robot.
"""

from __future__ import annotations

import time

import msgspec
import zenoh

from ...schemas.columnar import COMMAND_COLUMNS, ODOMETRY_COLUMNS
from ...schemas.fleet import FleetConfig
from ...schemas.health import ControllerHealth
from ...schemas.messages import Odometry, ReferencePosture
from ...schemas.settings import Clock
from ...schemas.topics import COMMAND, COMMAND_BATCH, ODOMETRY, ODOMETRY_BATCH, REFERENCE, REFERENCE_BATCH
from ..runtime import columnar
from ..runtime.fleet_step import COLUMNS, ROBOT, FleetStep, IdsOf
from ..runtime.inbox import LINGER_S, BatchInbox, Inbox, drain, gather, steps_of
from ..runtime.pacing import newest_batches
from ..runtime.service import PeerWatch, Service
from ..runtime.transport import CDR, declare_control_publisher
from .logic import Answers, ControllerLogic

EXPIRY_INTERVAL_S = 0.05
"""How often the loop looks for robots that left."""


class Controller(Service):
    role = "controller"

    def __init__(
        self,
        session: zenoh.Session,
        fleet: FleetConfig,
        *,
        clock: Clock,
        robots: list[str] | None = None,
        name: str = "controller",
        odometry_from: list[str] | None = None,
        references_from: list[str] | None = None,
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        self.logic = ControllerLogic(fleet, clock=clock, robots=robots, name=name, counters=self.counters)
        self.ids = self.logic.ids
        self._ids_of = IdsOf(self.ids)
        self._encoder = msgspec.json.Encoder()
        # A robot's own command key is declared when it is first answered there: most robots come in
        # batches, and 10,000 declared publishers took 3.9 s to declare and 0.7 s to undeclare at the stop.
        self.publishers: dict[str, zenoh.Publisher] = {}
        accept = self.logic.row
        self.odometry: Inbox[Odometry] = Inbox(ODOMETRY, self.counters, accept=accept)
        self.references: Inbox[ReferencePosture] = Inbox(
            REFERENCE, self.counters, accept=accept, sink=self.odometry.queue
        )
        fleet_robots = {r.id for r in fleet.robots}
        self.batched_odometry = BatchInbox(ODOMETRY_BATCH, self.odometry, fleet_robots=fleet_robots)
        self.batched_references = BatchInbox(REFERENCE_BATCH, self.references, fleet_robots=fleet_robots)
        self.batch_publisher = self.keep(
            declare_control_publisher(session, COMMAND_BATCH, COMMAND_BATCH.key(fleet.name, name))
        )
        # Every inbox feeds one queue, so one wait wakes the loop for any of them. Both wires are
        # heard: zentrack's robot-sims send batches, a robot of another make sends on its own keys.
        self.keep(session.declare_subscriber(REFERENCE.all_robots(fleet.name), self.references.callback))
        self.keep(session.declare_subscriber(ODOMETRY.all_robots(fleet.name), self.odometry.callback))
        # A shard's controller may hear only its own robot-sims' and planner's batches: then no other
        # shard's crosses to its host, nor is decoded here (docs/scaling.md).
        for topic, inbox, senders in (
            (REFERENCE_BATCH, self.batched_references, references_from),
            (ODOMETRY_BATCH, self.batched_odometry, odometry_from),
        ):
            for key in topic.keys_from(fleet.name, senders):
                self.keep(session.declare_subscriber(key, inbox.callback))
        self.peers = PeerWatch(self, ("planner",))

    def health(self) -> ControllerHealth:
        return self.answer(
            ControllerHealth,
            robots=self.logic.robot_states(),
            superseded_odometry=self.logic.superseded,
            pacing=self.logic.pace.pacing(time.monotonic()) if self.clock == "real-time" else None,
        )

    # -- one pass of the loop -------------------------------------------------

    def receive(self, steps: list[FleetStep], dropped: list[FleetStep] | None = None) -> None:
        """Take what the inboxes queued (``dropped``: the superseded batches left out); a resent step is
        answered at once."""
        self.publish(self.logic.receive(steps, wall=time.time(), now=time.monotonic(), dropped=dropped or ()))

    def compute(self) -> int:
        """Commands for every robot with new odometry; returns how many were sent."""
        answers = self.logic.compute(now=time.monotonic())
        self.publish(answers)
        return len(answers)

    def publish(self, answers: Answers) -> None:
        """Each command on the wire its robot's odometry came by: a columnar batch for those that came in
        one, one put for each other."""
        if not len(answers):
            return
        columns = answers.via == COLUMNS
        if columns.all():
            self._put_columns(answers)
        else:
            if columns.any():
                self._put_columns(answers.take(columns))
            encode = self._encoder.encode
            for command in answers.take(answers.via == ROBOT).commands:
                self._publisher(command.robot_id).put(encode(command))
        self.counters.count_sent(len(answers))

    def _publisher(self, robot_id: str) -> zenoh.Publisher:
        publisher = self.publishers.get(robot_id)
        if publisher is None:
            key = COMMAND.key(self.fleet.name, robot_id)
            publisher = self.publishers[robot_id] = self.keep(declare_control_publisher(self.session, COMMAND, key))
        return publisher

    def _put_columns(self, answers: Answers) -> None:
        _, ids_key = self._ids_of(answers.rows)
        values = (answers.stamp, answers.linear_accel, answers.angular_accel)
        self.batch_publisher.put(
            columnar.encode(COMMAND_COLUMNS, self.name, ids_key, answers.seq, values), encoding=CDR
        )

    def expire(self) -> None:
        """Forget robots whose odometry stopped: they left, or their link is down."""
        self.logic.expire(now=time.monotonic())

    def run(self) -> None:
        try:
            self._run()
        finally:
            self.logic.events.flush()  # what waited for its kind's next line is in the log before it ends

    def _run(self) -> None:
        last_expiry = time.monotonic()
        while not self.stop.is_set():
            # Lockstep gathers a whole burst into one pass (throughput); real time answers what has
            # come at once (latency: p50 of a 10-robot fleet 3.6-3.9 ms against 4.6-4.9 ms lingering).
            if self.clock == "lockstep":
                steps = drain(self.odometry.queue, timeout=0.05)
                if any(not step.sender for step in steps):
                    # Per-robot messages come as a burst: gather the rest of it. A batch comes whole.
                    steps += drain(self.odometry.queue, timeout=LINGER_S, linger=LINGER_S)
                dropped: list[FleetStep] = []
            else:
                # What queued while the last pass ran: each sender's newest odometry batch is answered, the
                # older ones are stale (docs/reliability.md, *Overload*), so a pass never grows with a backlog;
                # every reference batch is taken (what pairs the odometry; ``log check`` replays them all).
                entries, dropped = newest_batches(gather(self.odometry.queue, timeout=0.05),
                                                  kinds=(ODOMETRY_COLUMNS.kind,))  # fmt: skip
                steps = steps_of(entries)
            if steps or dropped:
                began = time.monotonic()
                self.receive(steps, dropped)
                self.compute()
                self.slow_pass.pad(began)
            if time.monotonic() - last_expiry > EXPIRY_INTERVAL_S:
                self.expire()
                last_expiry = time.monotonic()
