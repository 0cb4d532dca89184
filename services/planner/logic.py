"""The planner's decisions, with no Zenoh: which references to publish, for which robots and steps.

Each robot's reference posture p_t = (x_t, y_t, θ_t) and velocities v_t, ω_t
come from its path (``core.paths``: the start posture moved along an arc of
constant v_t, ω_t by the robot model's exact formula, eqs. 10-11, or along
the arcs of a route or a trajectory, ``core.route``).
The node (``node.py``) owns the session, the sleeping and the puts; this
module is given the time (never reads a clock) and the decoded odometry, and
returns the messages to publish.

* Real time: step k is stamped epoch + k dt and goes out ``LEAD_PERIODS``
  before that stamp; the path time of step k is k dt from the fleet's epoch.
  On the columnar wire, each outside robot's reference also goes on its own key
  (``on_own_keys``), so that the protocol's per-robot keys hold on both wires.
* Lockstep: a burst of odometry is answered with one reference per
  (robot, step) and wire, at path time t = seq × dt, stamped t.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ...schemas.fleet import FleetConfig
from ...schemas.health import PlannerRobot
from ...schemas.messages import ReferencePosture
from ...schemas.missions import MissionStatus
from ...schemas.settings import Wire
from ..core.fit import refuse_unfit
from ..core.mission_plan import State
from ..core.missions import scripted_book
from ..core.paths import RobotPaths
from ..core.traffic import fleet_clock, refuse_overlapping_starts
from ..runtime.columnar import ODOMETRY_COLUMNS
from ..runtime.fleet_step import VIA_NAMES, FleetStep, RowsOf
from .missions import PlannerMissions
from .traffic_status import TrafficStatuses

LEAD_PERIODS = 0.5
"""Real time: the reference of step k (stamped epoch + k dt) goes out half a period early. It is then
at the controller when the robots' odometry of step k arrives (the controller uses it at its own stamp,
no extrapolation), and the planner's work does not compete with the odometry → command path at the tick."""


FORGET_EVERY = 500
"""Real time: every this many steps the missions no later step reaches are dropped from memory."""


@dataclass(frozen=True)
class References:
    """References to publish on one wire, as columns: robot ``rows`` (in ``ids``), each one's seq, stamp
    and reference posture and velocities (eqs. 10-11) in ``values`` (x, y, θ, v, ω)."""

    wire: Wire
    ids: Sequence[str]
    rows: np.ndarray
    seq: np.ndarray
    stamp: np.ndarray
    values: tuple[np.ndarray, ...]

    def take(self, picked: np.ndarray, wire: Wire) -> References:
        return References(wire, self.ids, self.rows[picked], self.seq[picked], self.stamp[picked],
                          tuple(v[picked] for v in self.values))  # fmt: skip

    @property
    def messages(self) -> list[ReferencePosture]:
        """The references as messages (``messages[i]`` is robot ``rows[i]``'s): the per-robot wire's."""
        ids = self.ids
        # Bounds are checked on decode, not here: the values come from the paths, and every receiver validates.
        return [
            ReferencePosture(robot_id=ids[row], seq=k, stamp=stamp, x=x, y=y, theta=theta, v=v, omega=omega)
            for row, k, stamp, x, y, theta, v, omega in zip(
                self.rows.tolist(), self.seq.tolist(), self.stamp.tolist(), *(v.tolist() for v in self.values),
                strict=True,
            )
        ]  # fmt: skip


class PlannerLogic:
    """The references of a fleet's robots (outside robots are planned for too), or of one shard's.

    ``robots`` (a shard, ``planner --robots``) selects the rows planned and answered; rows stay the
    fleet's, so a shard's references are the very ones a planner of the whole fleet would send.
    """

    def __init__(self, fleet: FleetConfig, *, epoch: float, robots: Collection[str] | None = None) -> None:
        self.ids = [s.id for s in fleet.robots]
        self.row = {rid: i for i, rid in enumerate(self.ids)}
        self._rows_of = RowsOf(self.row)
        controllers = fleet.robot_controllers()  # a route's ramps follow its robot's dt, beta_max, a_max
        params = [controllers[rid] for rid in self.ids]
        self.paths = RobotPaths(list(fleet.robots), params)
        refuse_overlapping_starts(fleet)
        self.traffic = fleet_clock(fleet, self.paths, params)
        """Shared space (docs/traffic.md): each robot's progress along its path; None with [traffic] off."""
        # The fleet file's [[missions]], given up front: each takes effect at its step, as in the simulator.
        book = scripted_book(self.paths, self.ids, params, [s.v_ref for s in fleet.robots], fleet.missions)
        refuse_unfit(fleet, paths=self.paths)  # robots that could never all be where the fleet puts them
        if self.traffic is not None:  # a mission given now starts where the robot's reference is (missions.py)
            book.reference_at = self._reference_at
        self.dt = fleet.controller.dt
        self.epoch = epoch
        self.published = np.zeros(len(self.ids), dtype=np.int64)  # references per robot
        served = set(self.ids if robots is None else robots)
        self.served = [rid for rid in self.ids if rid in served]  # in the fleet's order
        self._served = set(self.served)
        self._served_rows = np.array([self.row[rid] for rid in self.served], dtype=np.intp)
        self._serves = np.zeros(len(self.ids), dtype=bool)
        self._serves[self._served_rows] = True
        self.missions = PlannerMissions.of(book, fleet, self._served_rows.tolist())
        self.last_step = 0
        """The latest step planned: real time's step k, lockstep's newest odometry seq answered."""
        # Outside robots (``external = true``) read their reference on their own key whatever the wire.
        self.outside_rows = np.array([i for i, s in enumerate(fleet.robots) if s.external], dtype=np.intp)
        self.simulated_rows = np.array([i for i, s in enumerate(fleet.robots) if s.simulated], dtype=np.intp)
        self.told = None
        """Shared space: the holds told on the served robots' mission_state (traffic_status.py)."""
        if self.traffic is not None:
            self.told = TrafficStatuses(self.traffic, self.paths, self.ids, self._served_rows, self.dt)

    def references(
        self, rows: np.ndarray, t: np.ndarray, seq: np.ndarray, stamps: np.ndarray, *, wire: Wire
    ) -> References:
        """The references of robots ``rows`` at path times ``t``, numbered ``seq`` and stamped ``stamps``."""
        seq = np.asarray(seq, dtype=np.int64)
        ref = self.paths.at(t, rows) if self.traffic is None else self.traffic.references(seq, rows)
        self.published[rows] += 1
        return References(wire, self.ids, rows, seq, stamps, (ref.x, ref.y, ref.theta, ref.v, ref.omega))

    # Real time.

    def first_step(self, now: float) -> int:
        """The first step whose send time (``send_time``) is not over at wall time ``now``."""
        return max(0, int(np.ceil((now + LEAD_PERIODS * self.dt - self.epoch) / self.dt)))

    def send_time(self, k: int) -> float:
        """The wall time step k's references go out: ``LEAD_PERIODS`` before their stamp."""
        return self.epoch + k * self.dt - LEAD_PERIODS * self.dt

    def next_step(self, k: int, now: float) -> int:
        """The step after k at wall time ``now``: periods already over are skipped, not sent in a burst."""
        return max(k + 1, int((now + LEAD_PERIODS * self.dt - self.epoch) / self.dt) + 1)

    def step(self, k: int, *, wire: Wire) -> References:
        """Every served robot's reference of step k: path time k dt, stamped epoch + k dt."""
        self.last_step = k
        if k % FORGET_EVERY == 0:
            # Real time only asks forward: older missions can go (a robot held back still asks its own time).
            behind = self.traffic.earliest_path_time() if self.traffic is not None else math.inf
            self.paths.forget_before(min(k * self.dt, behind))
        n = len(self._served_rows)
        t = np.full(n, k * self.dt)
        return self.references(self._served_rows, t, np.full(n, k), np.full(n, self.epoch + k * self.dt), wire=wire)

    def on_own_keys(self, references: References) -> References | None:
        """The outside robots' share of a batch, to publish on their own keys as well (None: nothing to add).

        A robot of another make subscribes to ``zentrack/<fleet>/<robot>/reference`` (docs/protocol.md)
        and should not have to decode every robot's reference in the batch to find its own; zentrack's
        services read the batch. The copies carry the same seq and stamp, so a receiver that hears both
        holds one reference (``pairing.replaces``: equal stamps replace).
        """
        if references.wire != "columns" or len(self.outside_rows) == 0:
            return None
        where = np.flatnonzero(np.isin(references.rows, self.outside_rows))
        if len(where) == 0:
            return None
        return references.take(where, "robot")

    # Lockstep.

    def answer(self, burst: Iterable[FleetStep]) -> list[References]:
        """The references answering a burst of odometry steps: one per (robot, step) and wire, whatever
        number of copies arrived, on the wire each came by (a batch with a batch), at t = seq × dt.

        Odometry of robots this planner does not serve (another shard's) is not answered: the node's
        inboxes already leave it out, this keeps the logic right on its own."""
        steps = [step for step in burst if step.kind is ODOMETRY_COLUMNS]
        if not steps:
            return []
        all_rows, odometry = self._rows_of.of(steps)
        all_seq = odometry.seq
        self.observe(all_rows, odometry, lockstep=True)  # before the references: a search may take them
        if len(all_seq):
            self.last_step = max(self.last_step, int(all_seq.max()))
        answers = []
        for via, wire in VIA_NAMES.items():
            mine = odometry.via == via
            if not mine.any():
                continue
            rows, seq = all_rows[mine], all_seq[mine]
            if len(self._served_rows) < len(self.ids):
                served = self._serves[rows]
                rows, seq = rows[served], seq[served]
                if len(rows) == 0:
                    continue
            # One answer per (robot, step), in the order they first came.
            pairs = np.stack([rows.astype(np.int64), seq])
            _, first = np.unique(pairs, axis=1, return_index=True)
            first.sort()
            rows, seq = rows[first], seq[first]
            t = seq * self.dt
            answers.append(self.references(rows, t, seq, t, wire=wire))
        return answers

    def observe(self, rows: np.ndarray, odometry: FleetStep, *, lockstep: bool) -> None:
        """Hand odometry (rows ``rows``) to the traffic clock's measured discs (docs/traffic.md, T4): every
        robot's, served or not. Lockstep: measured at seq × dt, and only the periods before a search are
        kept (the search takes those); real time: at its stamp, from the fleet's epoch."""
        clock = self.traffic
        if clock is None or len(rows) == 0:
            return
        seq, columns = odometry.seq, [odometry.column(name) for name in ("x", "y", "theta", "v")]
        if lockstep:
            ce = clock.config.check_every
            due = seq % ce == ce - 1
            if not due.any():
                return
            rows, seq, columns = rows[due], seq[due], [c[due] for c in columns]
            t = seq * self.dt
        else:
            t = odometry.stamp - self.epoch
        x, y, theta, v = columns
        clock.observe(rows, seq, x, y, theta, v, t)

    def search_due(self, k: int) -> bool:
        """Whether step k runs a search for shared sections (and the measured discs' check, T4)."""
        return self.traffic is not None and k % self.traffic.config.check_every == 0

    def observe_lockstep(self, burst: Iterable[FleetStep]) -> None:
        """``observe`` a lockstep burst's odometry (what a wait for a search's odometry gathers)."""
        steps = [step for step in burst if step.kind is ODOMETRY_COLUMNS]
        if steps and self.traffic is not None:
            rows, odometry = self._rows_of.of(steps)
            self.observe(rows, odometry, lockstep=True)

    def search_missing(self, burst: Iterable[FleetStep]) -> bool:
        """Lockstep: whether answering ``burst`` runs a search that still lacks a simulated robot's odometry of
        the period before it (the robot-sims of other shards, or of this planner, need not be in step)."""
        clock = self.traffic
        seqs = [int(step.seq.max()) for step in burst if step.kind is ODOMETRY_COLUMNS and len(step.seq)]
        if clock is None or not seqs:
            return False
        ce = clock.config.check_every
        search = max(seqs) // ce * ce  # the last search the burst runs
        return search > clock.k and not clock.measured_complete(search, self.simulated_rows)

    def robot_states(self) -> dict[str, PlannerRobot]:
        """Each served robot as the health answer shows it: references published, its mission now (at the
        latest step planned)."""
        step = self.last_step
        out = {}
        missions = self.missions
        for rid in self.served:
            row = self.row[rid]
            published = int(self.published[row])
            traffic, wait = self.traffic_reason(row), self.traffic_wait(row)
            if row not in missions.book.records:
                out[rid] = PlannerRobot(state="planned", references_published=published, traffic=traffic,
                                        traffic_wait_s=wait)  # fmt: skip
                continue
            status = missions.status(row, step)
            out[rid] = PlannerRobot(
                state="planned", references_published=published, mission=status.mission,
                mission_kind=status.kind, mission_state=status.state, progress=status.progress,
                distance_to_go_m=status.distance_to_go_m, traffic=traffic, traffic_wait_s=wait,
            )  # fmt: skip
        return out

    def _reference_at(self, row: int, step: int) -> tuple[float, State]:
        """Robot ``row``'s path time and reference at ``step`` on the traffic clock (advanced to that step
        if need be): where a mission given then starts."""
        assert self.traffic is not None
        t, reference = self.traffic.reference_of(row, step)
        return t, State(*reference)

    def traffic_reason(self, row: int) -> str:
        """Why robot ``row`` is held back, as its status says it (``waiting for r7``; "" when it is not)."""
        if self.traffic is None:
            return ""
        leader = int(self.traffic.yields.waits_for[row])
        if leader < 0:
            waiter = int(self.traffic.guard_leads[row])  # T5: it goes first, another robot gives way to it
            return f"going first: {self.ids[waiter]} waits" if waiter >= 0 else ""
        reason = f"waiting for {self.ids[leader]}"
        return f"deadlock: {reason}" if self.traffic.yields.deadlocked[row] else reason

    def traffic_wait(self, row: int) -> float:
        """The time robot ``row`` has run slowed by shared space (periods at a rate below 1), s."""
        return 0.0 if self.traffic is None else float(self.traffic.waited_steps[row]) * self.dt

    def traffic_waits(self) -> dict[str, float]:
        """``traffic_wait`` of each served robot shared space has slowed (none: {})."""
        if self.traffic is None:
            return {}
        return {
            rid: self.traffic_wait(self.row[rid]) for rid in self.served if self.traffic.waited_steps[self.row[rid]]
        }

    def traffic_statuses(self, *, final: bool = False) -> list[MissionStatus]:
        """The statuses to put for the served robots whose hold by shared space changed since the last call
        (``final``: of every robot it slowed, with the time it was slowed: what a planner says as it stops)."""
        if self.told is None or self.traffic is None:
            return []
        rows = self.told.slowed() if final else self.told.changed()
        step = max(self.traffic.k, 0)
        return [self.told.attach(self.missions.status(row, step, path=True), row) for row in rows]

    def with_traffic(self, status: MissionStatus) -> MissionStatus:
        """``status`` with its robot's hold by shared space and the time it was slowed (as is: traffic off)."""
        return status if self.told is None else self.told.attach(status, self.row[status.robot_id])

    def deadlocks(self) -> list[list[str]]:
        """The robots of each deadlock (a cycle of waits; head-on on one line is one of two), by id."""
        if self.traffic is None:
            return []
        return [[self.ids[row] for row in group] for group in self.traffic.yields.deadlocks]
