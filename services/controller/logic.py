"""The controller's decisions, apart from Zenoh: which command answers each robot's odometry.

It keeps each robot's newest reference and answers each odometry message with
a command carrying the odometry's ``seq`` and ``stamp``. Everything that
arrived since the last pass is computed in one vectorised call of the
tracking law (``core.laws``; by default Xu–Yang's, eqs. 2-19), whatever the
number of robots.

* Real time: the reference is brought to the odometry's stamp along its arc
  (``advance_reference``, eqs. 10-11), so a reference published a few
  milliseconds earlier or later is exact; a reference older than
  ``reference_timeout``, or odometry older than ``odometry_timeout``, is not
  used.
* Lockstep: the command for step k waits for the reference of step k, so the
  run is deterministic and equals the offline simulator.

Which reference goes with an odometry is ``core.pairing``'s rule (newest by
stamp, one-sided freshness, lockstep same ``seq``), kept by the one streaming
pairer (``core.pairer.Pairer``, the table's ``references``) that the recorder,
the run tally and the viewer pair with too; ``zentrack log check`` compares
with ``core.run_record``, the rule's slow reference.

Safety (real time): a robot is never commanded from data older than a stated
bound. Odometry stamped more than ``odometry_timeout`` before the wall clock
is rejected as ``stale`` (robots' clocks must agree with the fleet's to within
that bound: NTP does). When a robot's newest reference is more than
``reference_timeout`` older than its odometry, or none has come since the
robot joined ``reference_timeout`` ago, the robot is commanded to brake to a
stop within its box (``core.braking``, eq. 6) instead of tracking.

Per-robot parameters: a robot's ``[robots.controller]`` overrides fields of the
fleet's ``[controller]`` (``FleetConfig.controller_for``). Robots are grouped
by their effective parameters, one ``FleetLaw`` per group (the tracking law
``[controller] law`` names, ``core.laws``, and its state for the group's
robots), and each pass steps every group on its own rows; a fleet without
overrides is one group, stepped in one call as before. Braking uses each robot's own a_max and β_max.

Robots join when their first odometry arrives and leave when none has arrived
for ``odometry_timeout``; a robot that comes back starts with fresh shunting
activities. A duplicate odometry (same seq) is answered with the same command,
not recomputed, so the shunting state advances once per step.

No clock is read here: every call is given ``wall`` (Unix time, for the
stale and future checks against stamps) and ``now`` (a monotonic time, for
joins, expiry and the periodic full pass). The node passes the machine's
clocks; process replay passes the recorded receive times, so it runs this
very logic on a recording. Nothing here imports Zenoh.

What the controller knows of its robots is held in columns (``RobotTable``),
one entry per robot, and every pass works on them with numpy: a 1,000-robot
step costs a few array operations, not a thousand rounds of Python
bookkeeping (docs/performance.md, "Batched wire").
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...schemas.config import ControllerParams
from ...schemas.fleet import FleetConfig
from ...schemas.health import ControllerRobot
from ...schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from ...schemas.settings import Clock
from ..core.braking import braking_command
from ..core.laws.fleet_law import FleetLaw
from ..core.laws.named import box_of, tracking_law
from ..core.reference_path import ReferenceArrays, advance_reference
from ..core.robot_model import RobotState
from ..runtime.columnar import ODOMETRY_COLUMNS, REFERENCE_COLUMNS
from ..runtime.counters import Counters
from ..runtime.fleet_step import FleetStep, RowsOf, as_steps, generations
from ..runtime.pacing import Pace
from ..runtime.robot_events import RobotEvents
from .table import RobotTable

LOG = logging.getLogger("zentrack.controller")


FULL_PASS_S = 0.05
"""Real time: every pending robot is looked at least this often (its reference ages while nothing arrives)."""


@dataclass(frozen=True)
class Answers:
    """Commands to publish, one per robot, as columns: robot ``rows`` (in ``ids``), the seq and stamp of
    the odometry each answers, (a_c, β_c); ``via[i]`` the wire that odometry came by (``FleetStep.via``: its
    command goes back on it), ``braking[i]`` where it is the braking command."""

    ids: Sequence[str]
    rows: np.ndarray
    seq: np.ndarray
    stamp: np.ndarray
    linear_accel: np.ndarray
    angular_accel: np.ndarray
    via: np.ndarray
    braking: np.ndarray

    def __len__(self) -> int:
        return len(self.rows)

    def __add__(self, other: Answers) -> Answers:
        if not len(other):
            return self
        if not len(self):
            return other
        return Answers(
            self.ids, *(np.concatenate([a, b]) for a, b in zip(self.columns(), other.columns(), strict=True))
        )

    def columns(self) -> tuple[np.ndarray, ...]:
        return (self.rows, self.seq, self.stamp, self.linear_accel, self.angular_accel, self.via, self.braking)

    def take(self, picked: np.ndarray) -> Answers:
        return Answers(self.ids, *(column[picked] for column in self.columns()))

    @property
    def commands(self) -> list[AccelerationCommand]:
        """The answers as messages, for the robots answered on their own keys (and for tools)."""
        ids = self.ids
        return [
            AccelerationCommand(robot_id=ids[row], seq=seq, stamp=stamp, linear_accel=a, angular_accel=beta)
            for row, seq, stamp, a, beta in zip(
                self.rows.tolist(), self.seq.tolist(), self.stamp.tolist(), self.linear_accel.tolist(),
                self.angular_accel.tolist(), strict=True,
            )
        ]  # fmt: skip


def _no_answers(ids: Sequence[str]) -> Answers:
    empty = np.zeros(0)
    return Answers(ids, np.zeros(0, np.intp), np.zeros(0, np.int64), empty, empty, empty, np.zeros(0, np.int8),
                   np.zeros(0, dtype=bool))  # fmt: skip


NO_ANSWERS = _no_answers(())


class ControllerLogic:
    """The controller of the robots ``robots`` (all of ``fleet``'s when None), without a session.

    ``params`` is the fleet's ``[controller]``, as given in ``fleet``: what a
    caller checks a change against (process replay and ``zentrack log check
    --params/--A/--ce`` build the logic from the fleet with its ``[controller]``
    replaced). Each robot's ``[robots.controller]`` overrides are applied on top
    of it, so a checked change to the fleet's parameters reaches every field a
    robot does not set itself; ``params_of`` gives a robot's effective ones.
    """

    def __init__(
        self,
        fleet: FleetConfig,
        *,
        clock: Clock,
        robots: Sequence[str] | None = None,
        name: str = "controller",
        counters: Counters | None = None,
        log: logging.Logger = LOG,
    ) -> None:
        fleet_ids = [r.id for r in fleet.robots]
        chosen = None if robots is None else set(robots)
        self.ids = fleet_ids if chosen is None else [r for r in fleet_ids if r in chosen]
        self.name = name
        self.clock = clock
        self.counters = Counters() if counters is None else counters
        self.log = log
        self.events = RobotEvents(log)  # a pass's robots told in one line (10,000 joining at once, say)
        self.params = fleet.controller
        self.odometry_timeout = fleet.services.odometry_timeout
        self.reference_timeout = fleet.services.reference_timeout
        # One law per distinct set of effective parameters, in the order robots first use it.
        by_robot = fleet.robot_controllers(chosen)  # process replay builds one logic per robot: not every robot's
        group_of: dict[ControllerParams, int] = {}
        self._group = np.fromiter(
            (group_of.setdefault(by_robot[rid], len(group_of)) for rid in self.ids), dtype=np.intp, count=len(self.ids)
        )
        self.group_params: list[ControllerParams] = list(group_of) or [self.params]
        self.laws = [FleetLaw(tracking_law(p), box_of(p), p.dt) for p in self.group_params]
        # Each robot's own box for braking (eq. 6); scalars when all robots share one, the common case.
        self._a_max: float | np.ndarray = self.group_params[0].a_max
        self._beta_max: float | np.ndarray = self.group_params[0].beta_max
        if len(self.laws) > 1:
            self._a_max = np.array([self.group_params[g].a_max for g in self._group.tolist()])
            self._beta_max = np.array([self.group_params[g].beta_max for g in self._group.tolist()])
        self.row = {rid: i for i, rid in enumerate(self.ids)}
        self.rows_of = RowsOf(self.row)
        self.table = RobotTable(len(self.ids))
        self._law_rows = np.full(len(self.ids), -1, dtype=np.intp)  # each robot's position in its law's arrays
        self._touched = np.zeros(len(self.ids), dtype=bool)  # odometry or reference arrived since the last pass
        self.superseded = 0  # odometry replaced by a newer one before it was answered
        self.pace = Pace(1.0 / self.params.dt)  # real time: the passes that took odometry, the steps dropped
        self._last_full_pass = -np.inf

    def fork(self) -> ControllerLogic:
        """An independent copy of every robot's state (sharing the counters and the log), to try an
        alternative input on: process replay tries each order a recording leaves open."""
        other = copy.copy(self)
        other.table = self.table.copy()
        other.laws = [law.fork() for law in self.laws]
        other._law_rows = self._law_rows.copy()
        other._touched = self._touched.copy()
        other.pace = Pace(self.pace.rate_hz)  # a trial's passes are not the service's
        return other

    # -- what it knows ---------------------------------------------------------

    def params_of(self, robot_id: str) -> ControllerParams:
        """The parameters robot ``robot_id`` is controlled with: ``params`` with its overrides."""
        return self.group_params[int(self._group[self.row[robot_id]])]

    def robot_states(self) -> dict[str, ControllerRobot]:
        t = self.table
        return {
            rid: ControllerRobot(
                active=bool(t.active[i]),
                state="braking" if t.braking[i] else ("tracking" if t.active[i] else "idle"),
                last_seq=int(t.last_seq[i]),
                commands=int(t.commands[i]),
            )
            for i, rid in enumerate(self.ids)
        }

    def reference_of(self, robot_id: str) -> ReferencePosture | None:
        """The robot's newest reference, as it holds it."""
        pairer, i = self.table.references, self.row[robot_id]
        if not pairer.has[i]:
            return None
        stamp, x, y, theta, v, omega = pairer.held_values[i].tolist()
        return ReferencePosture(
            robot_id=robot_id, seq=int(pairer.held_seq[i]), stamp=stamp, x=x, y=y, theta=theta, v=v, omega=omega
        )

    def pending_of(self, robot_id: str) -> int | None:
        """seq of the robot's odometry waiting for an answer."""
        i = self.row[robot_id]
        return int(self.table.p_seq[i]) if self.table.pending[i] else None

    def last_command_of(self, robot_id: str) -> AccelerationCommand | None:
        t, i = self.table, self.row[robot_id]
        if not t.answered[i]:
            return None
        return AccelerationCommand(
            robot_id=robot_id, seq=int(t.last_seq[i]), stamp=float(t.last_stamp[i]),
            linear_accel=float(t.last_a[i]), angular_accel=float(t.last_beta[i]),
        )  # fmt: skip

    # -- input ---------------------------------------------------------------

    def receive(
        self, steps: Sequence[FleetStep], *, wall: float, now: float, dropped: Sequence[FleetStep] = ()
    ) -> Answers:
        """Take a pass's steps as the inboxes hand them (``runtime.inbox.drain``): references first
        (odometry does not depend on them), then odometry. Returns the answers to resent steps.

        ``dropped``: the batches a real-time pass left out as superseded by a newer one of their sender
        (``runtime.pacing.newest_batches``): their odometry was never answered (``superseded``), and the
        pass counts them as its dropped steps (``pace``)."""
        references = [s for s in steps if s.kind is REFERENCE_COLUMNS]
        if references:
            self.receive_references(references, wall=wall)
        odometry = [s for s in steps if s.kind is ODOMETRY_COLUMNS]
        stale = [s for s in dropped if s.kind is ODOMETRY_COLUMNS]
        self.superseded += sum(len(s) for s in stale)
        if odometry or stale:
            self.pace.ran(now, dropped=len(stale))
        if not odometry:
            return NO_ANSWERS
        return self.receive_odometry(odometry, wall=wall, now=now)

    def _reject(self, reason: str, rows: np.ndarray, why: np.ndarray | None, detail: str) -> None:
        """Count (and log, rate-limited) one rejection per message; ``why`` holds each message's number. The
        messages of one call are counted at once and told by the first: a whole batch refused (stale, say)
        costs one call, not one per robot."""
        if len(rows) == 0:
            return
        shown = "" if why is None else f" {why[0]}"
        others = f" (and {len(rows) - 1} more robots of the pass)" if len(rows) > 1 else ""
        self.counters.reject(reason, f"{self.ids[int(rows[0])]}: {detail}{shown}{others}", count=len(rows))

    def receive_references(self, steps: Sequence[FleetStep | ReferencePosture], *, wall: float) -> None:
        """Hand each robot's references to the pairer, which holds the newest (real time: by stamp,
        ``pairing.replaces``, an older one refused; lockstep: the last received). One stamped more than
        ``reference_timeout`` ahead of ``wall`` is refused before."""
        rows, refs = self.rows_of.of(as_steps(REFERENCE_COLUMNS, steps))
        pairer = self.table.references
        lockstep = self.clock == "lockstep"
        values = np.column_stack(refs.values)  # stamp, x, y, θ, v, ω: the kind's fields, the pairer's row
        for group in generations(rows):  # a robot's second reference of a pass is held against its first
            r, seq, v = rows[group], refs.seq[group], values[group]
            if not lockstep:
                ahead = v[:, 0] - wall
                future = ahead > self.reference_timeout
                if future.any():
                    self._reject("out_of_range", r[future], ahead[future], "reference stamped ahead by (s)")
                    r, seq, v = r[~future], seq[~future], v[~future]
            # A planner restarted with another epoch counts seq from 0 again: stamps order references.
            newer = pairer.references(r, seq, v, distinct=True, by_stamp=not lockstep)
            if not newer.all():
                older = ~newer
                self._reject("out_of_order", r[older], v[older, 0], "reference older than the newest, stamp")
                r = r[newer]
            self._touched[r] = True

    def receive_odometry(self, steps: Sequence[FleetStep | Odometry], *, wall: float, now: float) -> Answers:
        """Take each robot's odometry to answer (its command goes back by the wire it came by, ``via``). A
        resent step is answered at once with the command it had: those answers are returned."""
        rows, odoms = self.rows_of.of(as_steps(ODOMETRY_COLUMNS, steps))
        t = self.table
        joined = False
        answers = NO_ANSWERS
        for group in generations(rows):
            r = rows[group]
            seq, stamp = odoms.seq[group], odoms.stamp[group]
            t.via[r] = odoms.via[group]
            self._touched[r] = True
            resent = t.answered[r] & (seq == t.last_seq[r])
            if resent.any():
                answers = answers + self._answers(r[resent])  # a resent step: the same answer
            fresh = ~resent
            behind = fresh & t.active[r] & (seq < t.last_seq[r])
            behind |= fresh & ~behind & t.pending[r] & (seq < t.p_seq[r])
            if behind.any():
                self._reject("out_of_order", r[behind], seq[behind], "odometry older than the newest, seq")
            take = fresh & ~behind
            if self.clock != "lockstep":
                age = wall - stamp
                stale = take & (age > self.odometry_timeout)
                if stale.any():
                    self._reject("stale", r[stale], np.round(age[stale], 3), "odometry stamped this long ago (s)")
                take &= ~stale
            r = r[take]
            newcomers = r[~t.active[r]]
            for law, ids in self._by_law(newcomers):
                law.add_many(ids)
            self.events.tell(logging.INFO, "joined", [self.ids[row] for row in newcomers.tolist()])
            if len(newcomers):
                t.active[newcomers] = True
                t.joined_at[newcomers] = now
                joined = True
            # The previous odometry was never answered: its robot keeps its last command one period longer.
            self.superseded += int(np.count_nonzero(t.pending[r]))
            t.pending[r] = True
            t.p_seq[r] = seq[take]
            for name, column in zip(odoms.kind.fields, odoms.values, strict=True):
                getattr(t, f"p_{name}")[r] = column[group][take]
            t.last_odometry_at[r] = now
        if joined:
            self._refresh_law_rows()
        return answers

    def _by_law(self, rows: np.ndarray) -> list[tuple[FleetLaw, list[str]]]:
        """The robots ``rows`` by the law of their group, in order: a fleet's joins and leaves in one call
        of each law, not one per robot."""
        if len(self.laws) == 1:
            return [(self.laws[0], [self.ids[row] for row in rows.tolist()])] if len(rows) else []
        groups = self._group[rows]
        return [
            (self.laws[group], [self.ids[row] for row in rows[groups == group].tolist()])
            for group in np.unique(groups).tolist()
        ]

    def _refresh_law_rows(self) -> None:
        active = np.flatnonzero(self.table.active)
        self._law_rows[:] = -1
        if len(self.laws) == 1:
            self._law_rows[active] = self.laws[0].indices([self.ids[i] for i in active.tolist()])
            return
        for group, law in enumerate(self.laws):
            rows = active[self._group[active] == group]
            self._law_rows[rows] = law.indices([self.ids[i] for i in rows.tolist()])

    # -- output --------------------------------------------------------------

    def compute(self, *, now: float) -> Answers:
        """Commands for every robot whose odometry can be answered now: tracking (eq. 2 and its law, in
        the box of eq. 6: ``laws.law.step_law``) where its reference is usable, braking (eq. 6) where it
        is stale or missing too long."""
        t = self.table
        # Only a robot with unanswered odometry can be ready or braking, and its state changes
        # only when its odometry or reference arrives, or (real time) as its reference ages:
        # each pass looks at the robots just heard from, and every robot pending only every 50 ms.
        if self.clock != "lockstep" and now - self._last_full_pass > FULL_PASS_S:
            pool, self._last_full_pass = t.pending.copy(), now
        else:
            pool = t.pending & self._touched
        self._touched[:] = False
        rows = np.flatnonzero(pool)
        if len(rows) == 0:
            return NO_ANSWERS
        lockstep = self.clock == "lockstep"
        at = (t.p_seq if lockstep else t.p_stamp)[rows]  # lockstep pairs by step, real time by stamp
        has_reference, found, held = t.references.pair_held_columns(
            rows, at, lockstep=lockstep, reference_timeout=self.reference_timeout
        )
        if lockstep:
            brake = np.zeros(len(rows), dtype=bool)
        else:
            brake = (has_reference & ~found) | (~has_reference & (now - t.joined_at[rows] > self.reference_timeout))
        braking, ready = rows[brake], rows[found]
        answers = self._brake(braking) if len(braking) else NO_ANSWERS
        if len(ready) == 0:
            return answers
        again = ready[t.braking[ready]]
        if len(again):
            self.events.tell(logging.INFO, ": reference fresh again, tracking", [self.ids[r] for r in again.tolist()])
        t.braking[ready] = False
        held_stamp, *posture = held  # stamp, then x, y, θ, v, ω
        reference = ReferenceArrays(*posture)
        if not lockstep:
            reference = advance_reference(reference, t.p_stamp[ready] - held_stamp)
        state = RobotState(t.p_x[ready], t.p_y[ready], t.p_theta[ready], t.p_v[ready], t.p_omega[ready])
        if len(self.laws) == 1:
            output = self.laws[0].command(reference, state, rows=self._law_rows[ready])
            return answers + self._answer(ready, output.linear_accel, output.angular_accel)
        return answers + self._answer(ready, *self._step_groups(ready, reference, state))

    def _step_groups(
        self, ready: np.ndarray, reference: ReferenceArrays, state: RobotState
    ) -> tuple[np.ndarray, np.ndarray]:
        """(a_c, β_c) of the robots ``ready`` (eq. 2 and the law), each group stepped with its own parameters."""
        linear, angular = np.empty(len(ready)), np.empty(len(ready))
        groups = self._group[ready]
        for group in np.unique(groups).tolist():
            mine = np.flatnonzero(groups == group)
            output = self.laws[group].command(
                ReferenceArrays(*(column[mine] for column in reference)),
                RobotState(*(column[mine] for column in state)),
                rows=self._law_rows[ready[mine]],
            )
            linear[mine] = output.linear_accel
            angular[mine] = output.angular_accel
        return linear, angular

    def _brake(self, rows: np.ndarray) -> Answers:
        """Command a stop within each robot's own box (eq. 6) to robots whose reference is stale."""
        t = self.table
        a_max = self._a_max[rows] if isinstance(self._a_max, np.ndarray) else self._a_max
        beta_max = self._beta_max[rows] if isinstance(self._beta_max, np.ndarray) else self._beta_max
        a, beta = braking_command(t.p_v[rows], t.p_omega[rows], a_max=a_max, beta_max=beta_max, dt=self.params.dt)
        newly = rows[~t.braking[rows]]
        if len(newly):
            ids = [self.ids[r] for r in newly.tolist()]
            self.events.tell(logging.WARNING, ": reference stale or missing, braking", ids)
        t.braking[rows] = True
        return self._answer(rows, a, beta)

    def _answer(self, rows: np.ndarray, linear_accel: np.ndarray, angular_accel: np.ndarray) -> Answers:
        """Answer each robot's pending odometry with its command (same seq and stamp), and remember it."""
        t = self.table
        t.last_seq[rows] = t.p_seq[rows]
        t.last_stamp[rows] = t.p_stamp[rows]
        t.last_a[rows] = linear_accel
        t.last_beta[rows] = angular_accel
        t.answered[rows] = True
        t.pending[rows] = False
        t.commands[rows] += 1
        return self._answers(rows)

    def _answers(self, rows: np.ndarray) -> Answers:
        """The last command of each robot ``rows``."""
        t = self.table
        return Answers(
            self.ids, rows, t.last_seq[rows], t.last_stamp[rows], t.last_a[rows], t.last_beta[rows], t.via[rows],
            t.braking[rows],
        )  # fmt: skip

    def expire(self, *, now: float) -> list[str]:
        """Forget robots whose odometry stopped (they left, or their link is down); returns who left."""
        self.events.flush(due_only=True)  # what waited for its kind's next line
        if self.clock == "lockstep":
            return []  # a lockstep fleet waits for its slowest member; nobody times out
        t = self.table
        gone = np.flatnonzero(t.active & (now - t.last_odometry_at > self.odometry_timeout))
        if len(gone) == 0:
            return []
        t.forget(gone)
        left = [self.ids[row] for row in gone.tolist()]
        for law, ids in self._by_law(gone):
            law.remove_many(ids)
        self.events.tell(logging.WARNING, f"left: no odometry for {self.odometry_timeout:.2f} s", left)
        self._refresh_law_rows()
        return left
