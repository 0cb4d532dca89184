"""The planner's missions, with no Zenoh: which missions it takes, when they take effect, what it says.

A mission arrives as a get on ``zentrack/<fleet>/<robot>/mission`` (the node's queryable) and is checked
at once (``check``: the robot is the fleet's and this planner's, the mission decodes, its speed is within
the robot's ``max_speed``); one that passes waits for the next step the planner computes, and is given
there (``take``): from that step on the robot's reference is the mission's plan. The reply says the
step. Each change of a robot's mission (given, done, cancelled by a later one) is a ``MissionStatus`` to
publish; refusals are counted by reason, as the health answer shows them.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import msgspec

from ...schemas.fleet import FleetConfig
from ...schemas.health import PlannerMissionCounts
from ...schemas.missions import (
    MAX_PATH_POINTS,
    JournalEntry,
    Mission,
    MissionReply,
    MissionStatus,
    decode_mission,
    mission_kind,
    speed_problem,
)
from ..core.mission_plan import MissionPlan, State
from ..core.missions import MissionBook, MissionRecord, Start

REFUSALS = ("unknown_robot", "malformed", "too_fast", "unplannable")
"""Why a mission is refused: a robot not in the fleet; a payload that is no mission (bad JSON, a field
missing or out of range, an empty or over-long list); a speed (or a trajectory sample's |v|) above the
robot's max_speed; a mission no reference can carry out (the planner's own check)."""


@dataclass
class Pending:
    """A mission that passed the checks, waiting for the step it takes effect at."""

    row: int
    mission: Mission
    handle: object = None
    """What the node answers through (its Zenoh query); the logic never looks at it."""


@dataclass
class PlannerMissions:
    """A planner's side of the mission protocol, for the robots it serves."""

    book: MissionBook
    row: dict[str, int]
    served: frozenset[int]
    max_speed: Sequence[float]
    accepted: int = 0
    refused: Counter[str] = field(default_factory=Counter)
    restored: int = 0
    journal_failures: int = 0
    _watch: dict[int, MissionRecord] = field(default_factory=dict)
    """Per robot, its latest mission until it is done (then published as done)."""
    _due: list[tuple[float, int, str]] = field(default_factory=list)
    """A heap of the watched missions by the step they come to rest at (done_at / dt), each with its row and
    id: ``finished`` looks only at those due, not at every watched robot each step. An entry whose robot
    has since been given another mission is stale and is dropped when it comes up."""

    @classmethod
    def of(cls, book: MissionBook, fleet: FleetConfig, served: Sequence[int]) -> PlannerMissions:
        missions = cls(book, {s.id: i for i, s in enumerate(fleet.robots)}, frozenset(served),
                       [s.max_speed for s in fleet.robots])  # fmt: skip
        for row, records in book.records.items():  # the fleet file's [[missions]] are watched like live ones
            missions._watch_record(row, records[-1])
        return missions

    def _watch_record(self, row: int, record: MissionRecord) -> None:
        self._watch[row] = record
        heapq.heappush(self._due, (record.plan.done_at / self.book.params[row].dt, row, record.id))

    def serves(self, robot_id: str) -> bool:
        row = self.row.get(robot_id)
        return row is not None and row in self.served

    def check(self, robot_id: str, payload: bytes) -> tuple[Pending | None, MissionReply | None]:
        """A mission for ``robot_id`` (its JSON ``payload``): a ``Pending`` to give at the next step, or the
        refusal to reply (counted). A robot of the fleet served by another shard is neither: (None, None)."""
        row = self.row.get(robot_id)
        if row is None:
            return None, self.refuse(robot_id, "unknown_robot", f"robot {robot_id!r} is not in the fleet")
        if row not in self.served:
            return None, None
        try:
            mission = decode_mission(payload)
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            return None, self.refuse(robot_id, "malformed", f"not a mission: {exc}")
        too_fast = speed_problem(mission, self.max_speed[row])
        if too_fast is not None:
            return None, self.refuse(robot_id, "too_fast", too_fast)
        return Pending(row, mission), None

    def refuse(self, robot_id: str, reason: str, detail: str, kind: str = "") -> MissionReply:
        self.refused[reason] += 1
        return MissionReply(robot=robot_id, accepted=False, kind=kind, reason=f"{reason}: {detail}"[:500])

    def take(self, pending: Pending, step: int) -> tuple[MissionReply, list[MissionStatus]]:
        """Give ``pending`` its robot at ``step``: the reply, and the statuses to publish (the new mission's,
        and those of the missions it cancelled; none if it is refused). ``start``, ``plan`` and ``install``
        in one: what a planner does at a step of its loop (lockstep)."""
        start = self.start(pending, step)
        plan = self.plan(pending, start)
        if isinstance(plan, MissionReply):
            return plan, []
        return self.install(pending, step, start, plan)

    def start(self, pending: Pending, step: int) -> Start:
        """Where ``pending`` given at ``step`` takes effect: its step, path time and reference state."""
        return self.book.start_of(pending.row, pending.mission, step)

    def plan(self, pending: Pending, start: Start) -> MissionPlan | MissionReply:
        """``pending``'s plan from ``start``, or the refusal (counted) of a mission no reference can carry
        out. Reads nothing the loop changes: a planner may make it in a thread."""
        try:
            return self.book.plan_for(pending.row, pending.mission, start)
        except ValueError as exc:  # a route piece shorter than its turn, say: the plan says what
            robot_id = self.book.ids[pending.row]
            return self.refuse(robot_id, "unplannable", str(exc), mission_kind(pending.mission))

    def install(self, pending: Pending, step: int, start: Start,
                plan: MissionPlan) -> tuple[MissionReply, list[MissionStatus]]:  # fmt: skip
        """``pending``, given at ``step``, drives its robot's reference by ``plan`` from ``start``: the reply
        and the statuses to publish (the new mission's, and those of the missions it cancelled)."""
        row = pending.row
        before = [r for r in self.book.records.get(row, []) if r.cancelled_at == math.inf]
        record = self.book.install(row, pending.mission, self.book.next_id(), step, start, plan)
        self.accepted += 1
        self._watch_record(row, record)
        reply = MissionReply(robot=record.robot, accepted=True, mission=record.id, kind=record.kind,
                             step=record.start_step)  # fmt: skip
        cancelled = [self.status_of(r, step) for r in before if r.cancelled_at != math.inf]
        return reply, [*cancelled, self.status_of(record, step)]

    def entry_of(self, reply: MissionReply) -> JournalEntry:
        """The journal line of the mission ``reply`` accepted (``take``'s, for the record it just made)."""
        record = self._watch[self.row[reply.robot]]
        assert record.id == reply.mission
        state = record.start_state
        return JournalEntry(robot=record.robot, id=record.id, given_step=record.given_step,
                            start_step=record.start_step, mission=record.mission,
                            state=(state.x, state.y, state.theta, state.v, state.omega),
                            path_time=float(record.plan.segments.t0[0]))  # fmt: skip

    def restore(self, entries: Sequence[JournalEntry], from_step: int | None) -> list[MissionRecord]:
        """Give again the journal's missions of the robots served here, as they were given.

        ``from_step`` (real time: the first step the restarted planner publishes): of each robot's
        missions only the last one in effect by then and those after it are planned again, each from its
        journaled state, so the references from ``from_step`` on are the ones the lost planner had
        planned, however long the journal. None (lockstep): every mission, in order.
        """
        by_row: dict[int, list[JournalEntry]] = {}
        for entry in entries:
            row = self.row.get(entry.robot)
            if row is not None and row in self.served:
                by_row.setdefault(row, []).append(entry)
        restored: list[MissionRecord] = []
        for row, own in sorted(by_row.items()):
            first = 0
            if from_step is not None:
                started = [i for i, e in enumerate(own) if e.start_step <= from_step]
                first = started[-1] if started else 0
            for e in own[first:]:
                t = e.path_time if e.path_time is not None else e.start_step * self.book.params[row].dt
                start = Start(e.start_step, t, State(*e.state))
                record = self.book.restore(row, e.mission, e.id, e.given_step, start)
                self._watch_record(row, record)
                restored.append(record)
        self.restored += len(restored)
        return restored

    def watched(self, step: int) -> list[MissionStatus]:
        """The status of each robot's latest mission not yet done (the fleet file's, a journal's), at ``step``:
        what a planner says as it starts, so that a recorder or viewer hears of them before they change."""
        return [self.status_of(record, step) for _, record in sorted(self._watch.items())]

    def finished(self, step: int) -> list[MissionStatus]:
        """The statuses of the robots whose mission came to rest by ``step`` (each once)."""
        due, out = self._due, []
        later: list[tuple[float, int, str]] = []
        # A step's due entries are those at most a step on (the division by dt rounds): each is checked on
        # the mission's own rule, and one not yet done waits for the next step.
        while due and due[0][0] <= step + 1:
            entry = heapq.heappop(due)
            _, row, mission_id = entry
            record = self._watch.get(row)
            if record is None or record.id != mission_id:
                continue  # its robot has another mission now (or it was said done already)
            state = record.state(self.book.time_at(row, step))
            if state == "done":
                out.append(self.status_of(self._watch.pop(row), step))
            elif state != "cancelled":
                later.append(entry)
        for entry in later:
            heapq.heappush(due, entry)
        return out

    def status(self, row: int, step: int, *, path: bool = False) -> MissionStatus:
        """Robot ``row``'s mission at ``step``: the active one, else the next queued, else the last given
        (``path``: with its drawing)."""
        record = self.book.current(row, self.book.time_at(row, step))
        if record is None:
            return MissionStatus(robot_id=self.book.ids[row], seq=max(step, 0), stamp=step * self.book.params[row].dt)
        return self.status_of(record, step, path=path)

    def status_of(self, record: MissionRecord, step: int, *, path: bool = True) -> MissionStatus:
        """``record`` at ``step``; ``path``: with the drawing of its path while it is queued or active (what
        a put of a change says; an answer to a get says it only when asked)."""
        row = self.row[record.robot]
        t = self.book.time_at(row, step)  # its robot's path time (shared space holds a robot back)
        state = record.state(t)
        drawing = record.plan.drawing(MAX_PATH_POINTS) if path and state in ("queued", "active") else []
        return MissionStatus(
            robot_id=record.robot, seq=max(step, 0), stamp=t, mission=record.id, kind=record.kind,
            state=state, progress=record.progress(t), distance_to_go_m=record.plan.distance_to_go(t),
            given_step=record.given_step, start_step=record.start_step, spec=record.mission, path=drawing,
        )  # fmt: skip

    def health(self) -> PlannerMissionCounts:
        """What the planner's health answer says of missions: accepted, and refused by reason."""
        return PlannerMissionCounts(accepted=self.accepted, refused=dict(self.refused), restored=self.restored,
                                    journal_failures=self.journal_failures)  # fmt: skip
