"""The robot simulator's node: robots driven by the commands they receive (``RobotSimLogic``).

Each period it advances every robot it simulates with the robot model (eqs.
9-11, the acceleration box enforced) under the newest command for that robot,
and publishes their odometry.

* Real time: the tick is the wall clock at 1/dt from the fleet's ``epoch``;
  odometry of step k is stamped epoch + k dt.
* Command watchdog (real time): a robot whose newest valid command arrived
  more than ``command_timeout`` ago, or answers odometry older than that,
  brakes to a stop within its acceleration box (``core.braking``) and reports
  ``braking`` then ``stopped`` on its status key; it resumes (``tracking``)
  as soon as fresh commands return.
* Lockstep: step k is taken only when every robot's command for step k has
  arrived; odometry still unanswered after ``resend_after`` is published again
  (the controller answers a repeat with the same command), so a message lost
  at start-up delays the run but never changes it. Stamps are k dt.

The node owns the session, the subscriptions, the liveliness tokens, the
sleeping, the waiting for the other roles, the encoding and the puts; the
decisions are in ``logic.py``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence

import msgspec
import numpy as np
import zenoh

from ...schemas.fleet import FleetConfig
from ...schemas.health import RobotSimHealth
from ...schemas.messages import AccelerationCommand, Odometry, RobotStatus
from ...schemas.settings import Clock, Wire
from ...schemas.topics import COMMAND, COMMAND_BATCH, ODOMETRY, ODOMETRY_BATCH, STATUS
from ..runtime import columnar
from ..runtime.inbox import LINGER_S, BatchInbox, Inbox, entry_sizes, gather, steps_of
from ..runtime.pacing import newest_batches
from ..runtime.service import PeerWatch, Service, sleep_until, wait_for_roles
from ..runtime.transport import CDR, declare_control_publisher
from .logic import RobotSimLogic
from .statuses import StatusOutbox, statuses_per_tick

log = logging.getLogger("zentrack.robot_sim")


class RobotSim(Service):
    role = "robot-sim"

    def __init__(
        self,
        session: zenoh.Session,
        fleet: FleetConfig,
        *,
        clock: Clock,
        robots: list[str] | None = None,
        epoch: float | None = None,
        duration: float | None = None,
        name: str = "robot-sim",
        wire: Wire = "columns",
        resume: Sequence[Odometry] = (),
        commands_from: list[str] | None = None,
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        self.wire = wire
        self.logic = RobotSimLogic(
            fleet, clock=clock, counters=self.counters, epoch=time.time() if epoch is None else epoch, robots=robots,
            duration=duration, started=self._started, resume=resume,
        )  # fmt: skip
        self.ids = self.logic.ids
        self.row = self.logic.row
        self.startup_timeout = fleet.services.startup_timeout
        self._encoder = msgspec.json.Encoder()
        self.publishers = [
            self.keep(declare_control_publisher(session, ODOMETRY, ODOMETRY.key(fleet.name, rid))) for rid in self.ids
        ]
        self.status_publishers = [
            declare_control_publisher(session, STATUS, STATUS.key(fleet.name, rid)) for rid in self.ids
        ]
        self.batch_publisher = self.keep(
            declare_control_publisher(session, ODOMETRY_BATCH, ODOMETRY_BATCH.key(fleet.name, name))
        )
        self.inbox: Inbox[AccelerationCommand] = Inbox(COMMAND, self.counters, accept=self.row)
        self.batches = BatchInbox(COMMAND_BATCH, self.inbox, fleet_robots={r.id for r in fleet.robots})
        # Commands on both wires, whatever this robot-sim sends: a controller answers on the wire
        # the odometry came by, and a robot-sim restarted with the other wire must still be served.
        self.keep(session.declare_subscriber(COMMAND.all_robots(fleet.name), self._on_command))
        # A shard's robot-sim may hear only its own controller's batches: then no other shard's command
        # batch crosses to its host, nor is decoded here (docs/scaling.md).
        for key in COMMAND_BATCH.keys_from(fleet.name, commands_from):
            self.keep(session.declare_subscriber(key, self._on_command_batch))
        self.peers = PeerWatch(self, ("controller", "planner"))
        # Real time: a change of the whole fleet's state goes out over a few ticks (statuses.py).
        self.outbox = StatusOutbox(statuses_per_tick(len(self.ids), self.logic.dt))

    def _on_command(self, sample: zenoh.Sample) -> None:
        """The inbox's callback, with the receive time queued in place of the topic (for the latency)."""
        received_at = time.monotonic()
        self.counters.count_received()
        command = self.inbox.decode(str(sample.key_expr), sample.payload.to_bytes())
        if command is not None:
            self.inbox.queue.put((received_at, command))  # type: ignore[arg-type]

    def _on_command_batch(self, sample: zenoh.Sample) -> None:
        received_at = time.monotonic()
        commands = self.batches.take(sample)
        if commands is not None:
            self.inbox.queue.put((received_at, commands))  # type: ignore[arg-type]

    def health(self) -> RobotSimHealth:
        return self.answer(
            RobotSimHealth,
            robots=self.logic.robot_states(),
            wire=self.wire,
            performance=self.logic.performance(),
            pacing=self.logic.pace.pacing(time.monotonic()) if self.clock == "real-time" else None,
        )

    # No token per simulated robot: this robot-sim's own (``@alive/robot-sim/<name>``) stands for every robot
    # it simulates, alive while it is. Zenoh's cost of a token grows with the tokens already declared: 10,000
    # robots' tokens took 93 s to declare, most of a large fleet's start-up (docs/protocol.md).

    def publish(self, rows: list[int] | None = None) -> None:
        """Put the odometry of step k of robots ``rows`` (all when None) on this robot-sim's wire."""
        if self.wire == "columns":
            batch = self.logic.odometry_columns(time.monotonic(), self.name, rows)
            self.batch_publisher.put(columnar.encode_step(batch), encoding=CDR)
            self.counters.count_sent(len(batch))
            return
        messages = self.logic.odometry(time.monotonic(), rows)
        row = self.row
        for message in messages:
            self.publishers[row[message.robot_id]].put(self._encoder.encode(message))
        self.counters.count_sent(len(messages))

    def publish_statuses(self, statuses: list[tuple[int, RobotStatus]]) -> None:
        for i, status in statuses:
            self.status_publishers[i].put(self._encoder.encode(status))

    def take_commands(self, timeout: float, linger: float = 0.0, expected: int | None = None) -> int:
        """Take the commands queued (waiting up to ``timeout`` for the first); returns how many were new."""
        entries = gather(self.inbox.queue, timeout=timeout, linger=linger, expected=expected)
        if self.clock == "real-time":
            # Of a controller's batches queued since the last tick only its newest counts: it holds a newer
            # command of every robot of the older ones (runtime/pacing.py).
            entries, _ = newest_batches(entries)
        if not entries:
            return 0
        now = time.monotonic()
        received_at = np.fromiter(
            (q if isinstance(q, float) else now for q, _ in entries), dtype=np.float64, count=len(entries)
        )  # (topic, message) from elsewhere than the callbacks: received now
        received = np.repeat(received_at, entry_sizes(entries))  # one time per command, as the steps hold them
        return self.logic.take_commands(steps_of(entries), received)

    def advance(self) -> list[tuple[int, RobotStatus]]:
        """One period of every robot; returns the statuses it makes due, to put after the odometry (the
        odometry closes the loop; a status can wait a millisecond)."""
        return self.logic.advance(time.monotonic())

    def run(self) -> None:
        try:
            if self.clock == "lockstep":
                self._run_lockstep()
            else:
                self._run_real_time()
        finally:
            self.logic.events.flush()  # what waited for its kind's next line is in the log before it ends

    def _run_real_time(self) -> None:
        logic = self.logic
        if not sleep_until(logic.epoch, self.stop):
            return
        logic.start_real_time(time.time(), time.monotonic())
        self.publish()
        while not self.stop.is_set() and not logic.finished():
            if not sleep_until(logic.stamp(logic.k + 1), self.stop):
                return
            began = time.monotonic()
            self.take_commands(timeout=0)
            logic.count_period()
            self.outbox.add(logic.catch_up(time.time(), time.monotonic()))  # a late tick skips the periods over
            self.outbox.add(self.advance())
            self.publish()
            self.publish_statuses(self.outbox.due())
            self.slow_pass.pad(began)
            if time.time() > logic.stamp(logic.k + 1):
                logic.periods.overrun()  # this tick's work ran into the next period

    def _run_lockstep(self) -> None:
        logic = self.logic
        deadline = time.monotonic() + self.startup_timeout
        if not wait_for_roles(
            self.session, self.fleet.name, ["planner", "controller"], deadline=deadline, stop=self.stop
        ):
            if not self.stop.is_set():
                log.error("no planner or controller came up within %.0f s", self.startup_timeout)
            return
        statuses: list[tuple[int, RobotStatus]] = []
        while not self.stop.is_set() and not logic.finished():
            self.publish()
            self.publish_statuses(statuses)
            while not self.stop.is_set():
                if self.take_commands(timeout=0.05, linger=LINGER_S, expected=logic.waiting_for()):
                    logic.answered(time.monotonic())  # progress: the answers are coming
                missing = logic.missing()
                if len(missing) == 0:
                    break
                if logic.resend_due(time.monotonic()):
                    self.publish(missing.tolist())
            else:
                return
            statuses = self.advance()
        self.publish_statuses(statuses)
        log.info("lockstep run complete: %d steps", logic.k)
        logic.periods.ticks = logic.k
