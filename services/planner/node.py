"""The planner's node: publishes the references ``PlannerLogic`` computes (each robot's p_t, v_t, ω_t).

Real time: every control period it publishes every robot's reference for the
coming step, stamped with Unix time (``LEAD_PERIODS`` ahead of it); the path's
time origin is the fleet's ``epoch``. Lockstep: it answers each odometry message with the reference at
that step (t = seq × dt), so the controller never waits on a clock. A shard's planner (``robots``)
plans, publishes and answers only its robots: its batch holds no other shard's references; with
``odometry_from`` (lockstep) it hears only its own robot-sims' odometry batches. The node
owns the session, the subscriptions, the sleeping, the encoding and the puts;
the decisions are in ``logic.py``.

Missions (``missions.py``): a get on ``zentrack/<fleet>/<robot>/mission`` is checked in Zenoh's callback
and, if it passes, planned: in real time at once, in a thread of its own, from a step a few periods
ahead of the loop (``planning.py``); in lockstep at the step of the next odometry burst. It is answered
once journaled (the reply says the step it takes effect at); each change of a robot's mission is put on
its ``mission_state`` key, which a get also answers.
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from pathlib import Path

import msgspec
import zenoh

from ...schemas.columnar import REFERENCE_COLUMNS
from ...schemas.fleet import FleetConfig
from ...schemas.health import PlannerHealth
from ...schemas.messages import Odometry
from ...schemas.missions import JournalHeader, MissionReply, MissionStatus
from ...schemas.settings import Clock, Wire
from ...schemas.topics import MISSION_STATE, ODOMETRY, ODOMETRY_BATCH, REFERENCE, REFERENCE_BATCH, mission_all
from ..runtime import columnar
from ..runtime.epoch import declare_epoch_queryable
from ..runtime.fleet_step import FleetStep, IdsOf
from ..runtime.inbox import LINGER_S, BatchInbox, Inbox, drain
from ..runtime.pacing import Pace
from ..runtime.robot_events import RobotEvents
from ..runtime.service import Service, sleep_until
from ..runtime.transport import CDR, JSON, declare_control_publisher
from .journal import Journal
from .logic import PlannerLogic, References
from .measured import MeasuredFeed
from .missions import Pending
from .planning import SWITCH_INTERVAL_S, MissionPlanner
from .replies import TOLD_EVERY_S, Answers, Replier

log = logging.getLogger("zentrack.planner")

SEARCH_WAIT_S = 2.0
"""Lockstep: how long a search waits for the odometry of the period before it (T4) before it goes on
with each missing robot's newest (told once; the run is then no longer bit for bit ``simulate --fleet``)."""


def _finish(query: zenoh.Query) -> None:
    """End a query: its final response goes when it is dropped (a query kept past its callback, to be
    answered at the next step, is dropped by hand; zenoh-python's stub leaves drop untyped)."""
    query.drop()  # type: ignore[no-untyped-call]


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
        journal: Path | None = None,
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        self.wire = wire
        self.logic = PlannerLogic(fleet, epoch=time.time() if epoch is None else epoch, robots=robots)
        self.ids = self.logic.ids
        self.row = self.logic.row
        self._ids_of = IdsOf(self.ids)
        self.dt = self.logic.dt
        self.epoch = self.logic.epoch
        self.pace = Pace(1.0 / self.dt)  # real time: the steps published, those skipped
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

        # Measured discs (docs/traffic.md, T4): the odometry the answering path does not bring.
        self.measured: MeasuredFeed | None = None
        if self.logic.traffic is not None and (clock == "real-time" or robots is not None):
            per_robot = [s.id for s in fleet.robots if wire == "robot" or not s.simulated]
            self.measured = MeasuredFeed(session, self.logic, fleet.name, lockstep=clock == "lockstep",
                                         per_robot=per_robot, senders=odometry_from)  # fmt: skip
            for subscriber in self.measured.subscribers:
                self.keep(subscriber)
        self._told_late = False

        self._pending: queue.SimpleQueue[Pending] = queue.SimpleQueue()
        self.journal: Journal | None = None
        self._start_step = 0
        if journal is not None:
            self._open_journal(journal)
        self.replier = Replier(self.journal, self._answer, self._put_statuses, self._journal_failed)
        # Refusals of bad payloads are told like the replier's answers: a few a kind, then counted.
        self._refusals, self._refusals_lock = RobotEvents(log, interval=TOLD_EVERY_S), threading.Lock()
        # Real time: the loop computes each step under this lock; missions are planned away from it and
        # installed under it (planning.py). Lockstep takes its missions in the loop itself.
        self._lock = threading.Lock()
        self.planning: MissionPlanner | None = None
        if clock == "real-time":
            sys.setswitchinterval(SWITCH_INTERVAL_S)  # the loop is not held up by a plan (planning.py)
            traffic = self.logic.traffic  # planned no further ahead than half the steps its clock keeps
            self.planning = MissionPlanner(self.logic.missions, self._lock, self._computed, self.dt, self.replier,
                                           journaled=self.journal is not None,
                                           max_ahead=traffic.history // 2 if traffic is not None else None)  # fmt: skip

    def _open_journal(self, path: Path) -> None:
        """Open the mission journal and give again what it holds (a restart: journal.py)."""
        # Lockstep steps are seq × dt whatever the wall clock: its journal is of epoch 0.
        epoch = self.epoch if self.clock == "real-time" else 0.0
        header = JournalHeader(fleet=self.fleet.name, planner=self.name, clock=self.clock, epoch=epoch)
        self.journal = Journal.open(path, header)
        from_step = self.logic.first_step(time.time()) if self.clock == "real-time" else None
        missions = self.logic.missions
        restored = missions.restore(self.journal.entries, from_step)
        self._start_step = from_step or 0
        if restored:
            log.info("mission journal %s: %d missions given again (of %d it holds)", path, len(restored),
                     len(self.journal.entries))  # fmt: skip

    def _computed(self) -> int:
        """Real time: a step the loop may have computed already (at or after the latest it has: before its
        first step, the step before the one the clock is at)."""
        return max(self.logic.last_step, self.logic.first_step(time.time()) - 1)

    def start(self) -> None:
        # Missions are taken once the service is announced, so a sender that sees it alive can send.
        super().start()
        if self.clock == "real-time":  # the others ask it instead of being told (runtime/epoch.py)
            self.keep(declare_epoch_queryable(self.session, self.fleet.name, self.epoch, self.name))
        self.keep(self.session.declare_queryable(mission_all(self.fleet.name), self._mission_query))
        self.keep(self.session.declare_queryable(MISSION_STATE.all_robots(self.fleet.name), self._status_query))
        # The fleet file's missions, and those a restart took back from its journal, said once at the start.
        self._put_statuses(self.logic.missions.watched(self._start_step))

    def close(self) -> None:
        with self._refusals_lock:
            self._refusals.flush()
        if self.planning is not None:
            self.planning.close()  # what was sent is planned, then answered (and journaled) by the replier,
        # Shared space: each robot's time slowed, said once more as it stops (the recording's last word).
        self.replier.put(Answers(self.logic.last_step, statuses=self.logic.traffic_statuses(final=True)))
        self.replier.close()  # before the session goes
        super().close()
        if self.journal is not None:
            self.journal.close()

    def health(self) -> PlannerHealth:
        counts = self.logic.missions.health()
        if self.planning is not None:
            counts.replanned = self.planning.replanned
        deadlocks, waits = self.logic.deadlocks() or None, self.logic.traffic_waits() or None
        pacing = self.pace.pacing(time.monotonic()) if self.clock == "real-time" else None
        return self.answer(PlannerHealth, robots=self.logic.robot_states(), missions=counts, deadlocks=deadlocks,
                           traffic_waits=waits, pacing=pacing)  # fmt: skip

    # Missions.

    def _mission_query(self, query: zenoh.Query) -> None:
        """A mission sent to a robot: refused here (the reply at once) or held for the next step."""
        try:
            robot_id = str(query.key_expr).split("/")[2]
            payload = query.payload.to_bytes() if query.payload is not None else b""
            pending, refusal = self.logic.missions.check(robot_id, payload)
            if pending is not None:
                pending.handle = query
                if self.planning is not None:
                    self.planning.put(pending)
                else:
                    self._pending.put(pending)
                return  # answered once planned and journaled
            if refusal is not None:
                with self._refusals_lock:  # Zenoh's callbacks run on several threads
                    self._refusals.tell(logging.WARNING, f": mission refused ({refusal.reason.split(':')[0]})",
                                        [robot_id])  # fmt: skip
                    self._refusals.flush(due_only=True)
                self._reply(query, refusal)
            _finish(query)  # another shard's robot: its planner answers
        except Exception as exc:  # a mission query must never take the planner down
            log.warning("mission query failed: %s", exc)

    def _reply(self, query: zenoh.Query, reply: MissionReply) -> None:
        query.reply(query.key_expr, msgspec.json.encode(reply), encoding=JSON)

    def _take_missions(self, step: int) -> None:
        """Lockstep: give the missions waiting at ``step`` and hand the rest to the replier (``replies.py``):
        their journal lines, their senders' replies, the changes to publish, and the missions that came to
        rest by then. The loop never waits on the disk."""
        missions = self.logic.missions
        answers = Answers(step)
        while True:
            try:
                pending = self._pending.get_nowait()
            except queue.Empty:
                break
            reply, changed = missions.take(pending, step)
            answers.statuses += changed
            if reply.accepted and self.journal is not None:
                answers.entries.append(missions.entry_of(reply))
            assert isinstance(pending.handle, zenoh.Query)
            answers.replies.append((pending.handle, reply))
        answers.statuses += missions.finished(step)
        self.replier.put(answers)

    def _answer(self, query: zenoh.Query, reply: MissionReply) -> None:
        self._reply(query, reply)
        _finish(query)

    def _journal_failed(self) -> None:
        self.logic.missions.journal_failures += 1

    def _put_statuses(self, statuses: list[MissionStatus]) -> None:
        for status in statuses:
            if status.traffic is None and not status.traffic_wait_s:  # a mission's change: says its hold too
                status = self.logic.with_traffic(status)
            self.session.put(MISSION_STATE.key(self.fleet.name, status.robot_id), msgspec.json.encode(status),
                             encoding=JSON)  # fmt: skip

    def _status_query(self, query: zenoh.Query) -> None:
        """A get on one robot's mission_state key (or on every robot's): each served robot's status (with the
        drawing of its path for a get with the ``path`` parameter)."""
        try:
            robot_id = str(query.key_expr).split("/")[2]
            missions, step = self.logic.missions, self.logic.last_step
            rows = missions.served if robot_id == "*" else [missions.row[robot_id]] if missions.serves(robot_id) else []
            path = "path" in query.parameters  # ``…/mission_state?path``: with each mission's drawing
            with self._lock:  # not while the planning thread installs a mission
                statuses = [self.logic.with_traffic(missions.status(row, step, path=path)) for row in sorted(rows)]
            for status in statuses:
                key = MISSION_STATE.key(self.fleet.name, status.robot_id)
                query.reply(key, msgspec.json.encode(status), encoding=JSON)
        except Exception as exc:  # a status query must never take the planner down
            log.warning("mission status query failed: %s", exc)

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
            with self._lock:  # the planning thread installs missions between two steps, never within one
                if self.measured is not None and logic.search_due(k):
                    self.measured.take()  # the newest odometry, for this step's search (T4)
                references = logic.step(k, wire=self.wire)
                finished = logic.missions.finished(k) + logic.traffic_statuses()
            self.replier.put(Answers(k, statuses=finished))
            self.publish(references)
            outside = logic.on_own_keys(references)
            if outside is not None:
                self.publish(outside)
            after = logic.next_step(k, time.time())  # a late step skips the periods already over
            self.pace.ran(time.monotonic(), dropped=after - k - 1)
            k = after

    def _with_search_odometry(self, items: list[FleetStep]) -> list[FleetStep]:
        """Lockstep: ``items``, and what comes until a search they run has the odometry of the period before
        it (T4; the same numbers as ``simulate --fleet``), for at most ``SEARCH_WAIT_S``."""
        assert self.odometry is not None
        deadline = time.monotonic() + SEARCH_WAIT_S
        observed = False
        while True:
            if self.measured is not None:
                self.measured.take()
            if not self.logic.search_missing(items) or self.stop.is_set():
                return items
            if not observed:  # the burst itself may bring it (answer() observes it again: the same values)
                self.logic.observe_lockstep(items)
                observed = True
                continue
            if time.monotonic() > deadline:
                if not self._told_late:
                    log.warning(
                        "a search went on without the odometry of every robot of the period before it "
                        "(after %.0f s): the run is no longer simulate --fleet's",
                        SEARCH_WAIT_S,
                    )
                    self._told_late = True
                return items
            more = drain(self.odometry.queue, timeout=0.01, linger=LINGER_S)
            self.logic.observe_lockstep(more)
            items = items + more

    def _run_lockstep(self) -> None:
        assert self.odometry is not None
        while not self.stop.is_set():
            # A step's burst is one odometry per simulated robot: stop gathering once it is in.
            items = drain(self.odometry.queue, timeout=0.1, linger=LINGER_S, expected=self.simulated)
            if items and self.logic.traffic is not None:
                items = self._with_search_odometry(items)
            if items:
                # The burst's step: a mission held till now takes effect there (its plan starts from the
                # reference of that step, the one answered, so the reference stays continuous).
                self._take_missions(int(min(int(item.seq.min()) for item in items if len(item.seq))))
            for references in self.logic.answer(items):
                self.publish(references)
            if items:  # shared space: the robots whose hold changed in this burst's steps
                self.replier.put(Answers(self.logic.last_step, statuses=self.logic.traffic_statuses()))
