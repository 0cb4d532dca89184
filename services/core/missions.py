"""Every robot's missions: which one drives its reference, which wait, which are over.

A mission given at step k takes effect at path time t = k dt: it is planned
(``core.mission_plan``) from the robot's reference state at t, which is where
the reference is whatever it was doing, and from t on the robot's path is the
plan (``RobotPaths.assign``). A mission with ``append`` starts when the last
mission of its robot comes to rest instead (at the first step from then), so
missions queue. One without replaces the robot's current and queued ones,
which end ``cancelled``.

The same missions at the same steps give the same references bit for bit, so
a lockstep fleet's planner and ``zentrack simulate --fleet`` (both apply a
fleet file's ``[[missions]]`` through this class) agree to the last digit.

In shared space (docs/traffic.md) a robot's reference at step k is its path
at its own path time s(k) ≤ k dt, its velocities scaled by its rate (traffic
holds it back): a mission given to it then (``reference_at``) starts from
that reference, the one published, at path time s(k), and so takes effect at
once even for a robot that waits (a robot in a deadlock given another way
out goes). A fleet file's ``[[missions]]``, given before any step, take
effect at path time k dt.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from ...schemas.config import ControllerParams
from ...schemas.missions import Mission, ScriptedMission, mission_kind
from .mission_plan import MissionPlan, State, plan_mission
from .paths import RobotPaths

MISSION_STATES = ("queued", "active", "done", "cancelled")
"""queued: given, not yet in effect (appended behind another); active: driving the reference; done: the
reference came to rest at its end; cancelled: replaced by a later mission before it was done."""


@dataclass
class MissionRecord:
    """One mission given to one robot, and what became of it."""

    id: str
    robot: str
    mission: Mission
    given_step: int
    start_step: int
    plan: MissionPlan
    start_state: State
    """The reference state (x, y, θ, v, ω) its plan starts from (what a journal keeps of it)."""
    cancelled_at: float = math.inf
    """Path time a later mission took over (inf: never)."""

    @property
    def kind(self) -> str:
        return mission_kind(self.mission)

    def state(self, t: float) -> str:
        """The mission's state at path time ``t`` (one of ``MISSION_STATES``)."""
        if t >= self.cancelled_at:
            return "cancelled"
        if t < float(self.plan.segments.t0[0]):
            return "queued"
        return "done" if t >= self.plan.done_at else "active"

    def progress(self, t: float) -> float:
        """Share of the mission's path covered at ``t``, 0 to 1 (1 once done; a mission of no path is done)."""
        length = self.plan.length
        if length <= 0.0:
            return 1.0 if self.state(t) == "done" else 0.0
        return min(1.0, max(0.0, 1.0 - self.plan.distance_to_go(t) / length))


@dataclass(frozen=True)
class Start:
    """Where a mission starts: the step it takes effect at, its robot's path time then, the reference
    state (x, y, θ, v, ω) there."""

    step: int
    path_time: float
    state: State


@dataclass
class MissionBook:
    """The missions of a fleet's robots, applied to their ``RobotPaths``."""

    paths: RobotPaths
    ids: Sequence[str]
    params: Sequence[ControllerParams]
    """Each robot's controller parameters (dt and the box that the mission's ramps keep within)."""
    speeds: Sequence[float]
    """Each robot's cruise speed when a mission gives none (its ``v_ref``)."""
    records: dict[int, list[MissionRecord]] = field(default_factory=dict)
    count: int = 0
    reference_at: Callable[[int, int], tuple[float, State]] | None = None
    """Robot ``row``'s path time and published reference at step ``k`` (shared space: its traffic
    clock's); None: k dt and its path there."""

    def time_at(self, row: int, step: int) -> float:
        """The path time of robot ``row``'s reference at ``step`` (see the module)."""
        return step * self.params[row].dt if self.reference_at is None else self.reference_at(row, step)[0]

    def give(self, row: int, mission: Mission, step: int) -> MissionRecord:
        """Robot ``row`` is given ``mission`` at step ``step`` (see the module); its record. A mission no
        reference can carry out raises ``ValueError`` and changes nothing."""
        start = self.start_of(row, mission, step)
        mission_id = self.next_id()
        plan = self.plan_for(row, mission, start)
        return self.install(row, mission, mission_id, step, start, plan)

    def next_id(self) -> str:
        """The id of the next mission given (``m1``, ``m2``, … in the order given)."""
        self.count += 1
        return f"m{self.count}"

    def start_of(self, row: int, mission: Mission, step: int) -> Start:
        """Where ``mission`` given at ``step`` starts: at ``step``, or with ``append`` when the robot's last
        mission comes to rest (the first step after, in path time); the reference state there."""
        dt = self.params[row].dt
        own = self.records.get(row, [])
        if self.reference_at is None:
            start_step = step
            if mission.append and own and own[-1].cancelled_at == math.inf:
                start_step = max(step, math.ceil(own[-1].plan.done_at / dt - 1e-9))
            return Start(start_step, start_step * dt, State(*self.paths.state(row, start_step * dt)))
        t, reference = self.reference_at(row, step)
        if mission.append and own and own[-1].cancelled_at == math.inf and own[-1].plan.done_at > t:
            # After the last mission's rest, the steps to it at full pace (traffic may make it later).
            later = math.ceil((own[-1].plan.done_at - t) / dt - 1e-9)
            return Start(step + later, t + later * dt, State(*self.paths.state(row, t + later * dt)))
        return Start(step, t, reference)

    def plan_for(self, row: int, mission: Mission, start: Start) -> MissionPlan:
        """The plan of ``mission`` from ``start`` (pure: the book is not changed, so a planner may make it away
        from its loop)."""
        return plan_mission(mission, start.state, start.path_time, self.params[row], self.speeds[row])

    def restore(self, row: int, mission: Mission, mission_id: str, given_step: int, start: Start) -> MissionRecord:
        """Give a mission again as it was given once (a planner's journal): planned from the reference
        state it was planned from then, so its references are those it had, bit for bit."""
        number = mission_id[1:]
        if mission_id.startswith("m") and number.isdigit():
            self.count = max(self.count, int(number))  # later missions get new ids
        plan = self.plan_for(row, mission, start)
        return self.install(row, mission, mission_id, given_step, start, plan)

    def install(self, row: int, mission: Mission, mission_id: str, given_step: int, start: Start,
                plan: MissionPlan) -> MissionRecord:  # fmt: skip
        """From ``start`` on robot ``row`` follows ``plan``; a mission without ``append`` cancels those of the
        robot not done by then."""
        own = self.records.setdefault(row, [])
        t = start.path_time
        if not mission.append:
            for record in own:
                if record.cancelled_at == math.inf and record.plan.done_at > t:
                    record.cancelled_at = t
        self.paths.assign(row, plan.segments)
        record = MissionRecord(mission_id, self.ids[row], mission, given_step, start.step, plan, start.state)
        own.append(record)
        return record

    def script(self, scripted: Sequence[ScriptedMission], row_of: dict[str, int]) -> list[MissionRecord]:
        """A fleet file's ``[[missions]]``, each at step ceil(at / dt), in the order of their steps (the file's
        among equals)."""
        timed = sorted(
            enumerate(scripted),
            key=lambda item: (self._step_of(item[1].at, row_of[item[1].robot]), item[0]),
        )
        return [self.give(row_of[s.robot], s.mission, self._step_of(s.at, row_of[s.robot])) for _, s in timed]

    def _step_of(self, at: float, row: int) -> int:
        return max(0, math.ceil(at / self.params[row].dt - 1e-9))

    def current(self, row: int, t: float) -> MissionRecord | None:
        """Robot ``row``'s mission that matters at ``t``: the active one, else the next queued one, else the
        last one given (done or cancelled); None for a robot never given one."""
        own = self.records.get(row, [])
        for wanted in ("active", "queued"):
            for record in own:
                if record.state(t) == wanted:
                    return record
        return own[-1] if own else None


def scripted_book(
    paths: RobotPaths, ids: Sequence[str], params: Sequence[ControllerParams], speeds: Sequence[float],
    scripted: Sequence[ScriptedMission],
) -> MissionBook:  # fmt: skip
    """A book with a fleet file's ``[[missions]]`` given (what the planner and the simulator start from)."""
    book = MissionBook(paths, ids, params, speeds)
    if scripted:
        book.script(scripted, {rid: i for i, rid in enumerate(ids)})
    return book
