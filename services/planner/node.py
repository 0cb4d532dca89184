"""The planner's node: publishes the references ``PlannerLogic`` computes (each robot's p_t, v_t, ω_t).

Real time: every control period it publishes every robot's reference for the
coming step, stamped with Unix time (``LEAD_PERIODS`` ahead of it); the path's
time origin is the fleet's ``epoch``. Lockstep: it answers each odometry message with the reference at
that step (t = seq × dt), so the controller never waits on a clock. A shard's planner (``robots``)
plans, publishes and answers only its robots: its batch holds no other shard's references; with
``odometry_from`` (lockstep) it hears only its own robot-sims' odometry batches. The node
owns the session, the subscriptions, the sleeping, the encoding and the puts;
the decisions are in ``logic.py``.
"""

from __future__ import annotations

import logging
import time

import msgspec
import zenoh

from ...schemas.columnar import REFERENCE_COLUMNS
from ...schemas.fleet import FleetConfig
from ...schemas.health import PlannerHealth
from ...schemas.messages import Odometry
from ...schemas.settings import Clock, Wire
from ...schemas.topics import ODOMETRY, ODOMETRY_BATCH, REFERENCE, REFERENCE_BATCH
from ..runtime import columnar
from ..runtime.epoch import declare_epoch_queryable
from ..runtime.fleet_step import IdsOf
from ..runtime.inbox import LINGER_S, BatchInbox, Inbox, drain
from ..runtime.service import Service, sleep_until
from ..runtime.transport import CDR, declare_control_publisher
from .logic import PlannerLogic, References

log = logging.getLogger("zentrack.planner")


class Planner(Service):
    role = "planner"

    def __init__(
        self,
        session: zenoh.Session,
        fleet: FleetConfig,
        *,
        clock: Clock,
        epoch: float | None = None,
        name: str = "planner",
        wire: Wire = "columns",
        robots: list[str] | None = None,
        odometry_from: list[str] | None = None,
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        self.wire = wire
        self.logic = PlannerLogic(fleet, epoch=time.time() if epoch is None else epoch, robots=robots)
        self.ids = self.logic.ids
        self.row = self.logic.row
        self._ids_of = IdsOf(self.ids)
        self.dt = self.logic.dt
        self.epoch = self.logic.epoch
        self._encoder = msgspec.json.Encoder()
        self.publishers = {
            self.row[rid]: self.keep(declare_control_publisher(session, REFERENCE, REFERENCE.key(fleet.name, rid)))
            for rid in self.logic.served
        }
        self.batch_publisher = self.keep(
            declare_control_publisher(session, REFERENCE_BATCH, REFERENCE_BATCH.key(fleet.name, name))
        )
        served = set(self.logic.served)
        self.simulated = sum(1 for r in fleet.simulated if r.id in served)
        self.odometry: Inbox[Odometry] | None = None
        if clock == "lockstep":
            # Lockstep answers each odometry on the wire it came by (a batch with a batch). Per robot, any
            # robot of the fleet is taken (another shard's is left out by the logic) and only a robot
            # outside it is counted unknown_robot; in a batch, another shard's items are skipped at once
            # (the served inbox, on the same queue), so a burst's count is this shard's.
            self.odometry = Inbox(ODOMETRY, self.counters, accept=self.row)
            shard = Inbox[Odometry](ODOMETRY, self.counters, accept=served, sink=self.odometry.queue)
            batches = BatchInbox(ODOMETRY_BATCH, shard, fleet_robots=self.row)
            self.keep(session.declare_subscriber(ODOMETRY.all_robots(fleet.name), self.odometry.callback))
            # A shard's planner may hear only its own robot-sims' batches (``odometry_from``): then no other
            # shard's odometry crosses to its host, nor is decoded here (docs/scaling.md).
            for key in ODOMETRY_BATCH.keys_from(fleet.name, odometry_from):
                self.keep(session.declare_subscriber(key, batches.callback))

    def start(self) -> None:
        super().start()
        if self.clock == "real-time":  # the others ask it instead of being told (runtime/epoch.py)
            self.keep(declare_epoch_queryable(self.session, self.fleet.name, self.epoch, self.name))

    def health(self) -> PlannerHealth:
        return self.answer(PlannerHealth, robots=self.logic.robot_states())

    def publish(self, references: References) -> None:
        """Put ``references`` on their wire: in one columnar batch, or one put per robot."""
        if references.wire == "columns":
            _, ids_key = self._ids_of(references.rows)
            values = (references.stamp, *references.values)
            payload = columnar.encode(REFERENCE_COLUMNS, self.name, ids_key, references.seq, values)
            self.batch_publisher.put(payload, encoding=CDR)
            self.counters.count_sent(len(references.rows))
            return
        messages = references.messages
        for row, message in zip(references.rows.tolist(), messages, strict=True):
            self.publishers[row].put(self._encoder.encode(message))
        self.counters.count_sent(len(messages))

    def run(self) -> None:
        if self.clock == "lockstep":
            self._run_lockstep()
        else:
            self._run_real_time()

    def _run_real_time(self) -> None:
        logic = self.logic
        k = logic.first_step(time.time())
        while sleep_until(logic.send_time(k), self.stop):
            references = logic.step(k, wire=self.wire)
            self.publish(references)
            outside = logic.on_own_keys(references)
            if outside is not None:
                self.publish(outside)
            k = logic.next_step(k, time.time())

    def _run_lockstep(self) -> None:
        assert self.odometry is not None
        while not self.stop.is_set():
            # A step's burst is one odometry per simulated robot: stop gathering once it is in.
            items = drain(self.odometry.queue, timeout=0.1, linger=LINGER_S, expected=self.simulated)
            for references in self.logic.answer(items):
                self.publish(references)
