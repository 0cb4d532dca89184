"""The robot simulator's decisions, with no Zenoh: the robots' states, their commands, their safety.

The node (``node.py``) owns the session, the sleeping, the waiting for the
other roles, the encoding and the puts; this module is given the decoded
commands and the time (a monotonic ``now``, never read here) and returns what
to publish: the odometry of a period and the statuses that are due.

* Each period every robot is advanced with the robot model (eqs. 9-11, the
  acceleration box enforced: ``core.robot_model``) under its newest command.
  Each robot enforces its own box (``FleetConfig.limits_for``): ``[limits]``,
  or its controller's a_max and β_max, its ``[robots.controller]`` ones if set.
  A robot with a model (``[model]``, ``[robots.model]``: ``core.robot_effects``)
  executes its commands late, lagged, slipping or saturated at the wheels, and
  its odometry is what its model reports (drifting, noisy, late); the
  watchdog's braking is the robot's own, applied at once.
* Command watchdog (real time): a robot whose newest valid command arrived
  more than ``command_timeout`` ago, or answers odometry older than that,
  brakes to a stop within its acceleration box (``core.braking``) and reports
  ``braking`` then ``stopped``; it resumes (``tracking``) as soon as fresh
  commands return.
* Resume (a restart, ``robot-sim --resume``): each robot given its last
  published odometry starts from that posture and velocity, at the step after
  its seq (real time: at the present period if that is later); the others
  start from their initial state as usual.
* Lockstep: step k is taken only when every robot's command for step k has
  arrived; odometry still unanswered ``resend_after`` after the last answer is
  sent again (``resend_due``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from ...schemas.columnar import COMMAND_COLUMNS, ODOMETRY_COLUMNS, join_ids
from ...schemas.fleet import FleetConfig
from ...schemas.health import RobotSimPerformance, RobotSimRobot
from ...schemas.messages import Odometry, RobotStatus
from ...schemas.settings import Clock
from ..core.braking import braking_command
from ..core.robot_effects import EffectsMemory, RobotEffects
from ..core.robot_model import LimitArrays, RobotState, robot_step
from ..core.simulation import initial_state, step_count
from ..runtime.counters import Counters
from ..runtime.fleet_step import COLUMNS, FleetStep, IdsOf, RowsOf, as_steps, generations, vias
from ..runtime.pacing import Pace, periods_behind
from ..runtime.perf_stats import LatencyStats, PeriodStats
from ..runtime.robot_events import RobotEvents

log = logging.getLogger("zentrack.robot_sim")

STATES = ("tracking", "braking", "stopped", "waiting")
TRACKING, BRAKING, STOPPED, WAITING = range(4)
SENT_RING = 256
"""Publish times of this many recent steps are kept, to time a command that answers an older one."""
CATCH_UP_S = 5.0
"""Real time: a tick this late or less advances the robots through every period it skipped, as the robots
would have moved (watchdog included: a robot whose command goes stale brakes within its box); beyond it
(a process stopped or starved for seconds) the rest of the gap is skipped without motion, as a restart
at the present period would, so that one catch-up costs at most this many seconds' model steps."""


@dataclass
class LatestCommand:
    """A robot's newest valid command (as the health answer and the tests see it)."""

    seq: int
    linear_accel: float
    angular_accel: float
    received_at: float


class RobotSimLogic:
    """The simulated robots of a fleet (all of its simulated robots, or those named in ``robots``).

    ``started`` is the monotonic time the service started: each robot's
    periodic status is spread over the second from it.
    """

    def __init__(
        self,
        fleet: FleetConfig,
        *,
        clock: Clock,
        counters: Counters,
        epoch: float,
        robots: list[str] | None = None,
        duration: float | None = None,
        started: float = 0.0,
        resume: Sequence[Odometry] = (),
    ) -> None:
        self.clock = clock
        self.counters = counters
        self.events = RobotEvents(log)  # a change that comes to every robot at once is one line
        wanted = None if robots is None else set(robots)
        self.specs = [s for s in fleet.simulated if wanted is None or s.id in wanted]
        if not self.specs:
            raise ValueError("robot-sim has no robots to simulate (all external, or none selected)")
        self.ids = [s.id for s in self.specs]
        self.row = {rid: i for i, rid in enumerate(self.ids)}
        self._rows_of = RowsOf(self.row)
        self._ids_of = IdsOf(self.ids)
        self._all_ids = (tuple(self.ids), join_ids(self.ids))
        self.dt = fleet.controller.dt
        by_robot = fleet.robot_limits_by_id()
        # One RobotLimits when the robots share a box (every fleet without overrides): the same scalar step.
        self.limits = LimitArrays.of([by_robot[rid] for rid in self.ids])
        self.epoch = epoch
        self.steps = None if duration is None else step_count(duration, self.dt)
        settings = fleet.services
        self.resend_after = settings.resend_after
        self.command_timeout = command_timeout = settings.command_timeout
        self.max_command_age = max(1, int(np.ceil(command_timeout / self.dt)))  # in steps
        n = len(self.ids)
        self.state_codes = np.full(n, TRACKING if clock == "lockstep" else WAITING, dtype=np.int8)
        self.started = started
        # Each robot's status once a second, spread over the second: not a thousand puts in one period.
        self._status_due = (np.arange(n) % max(1, round(1.0 / self.dt))) * self.dt
        self.state: RobotState = initial_state(self.specs)
        self.k = 0
        models = fleet.robot_models()
        self.effects = RobotEffects.of([models[rid] for rid in self.ids], self.ids, self.dt)
        self.effect_memory: EffectsMemory | None = None
        self._start_effects()
        self.resume(resume)
        # Each robot's newest valid command.
        self.command_seq = np.full(n, -1, dtype=np.int64)
        self.command_a = np.zeros(n, dtype=np.float64)
        self.command_beta = np.zeros(n, dtype=np.float64)
        self.command_received_at = np.zeros(n, dtype=np.float64)  # monotonic
        # Monotonic time each robot's odometry of step k was last published, for the last SENT_RING steps.
        self.sent_at = np.full((SENT_RING, n), np.nan, dtype=np.float64)
        self.latency = LatencyStats()  # odometry published -> its command received
        self.periods = PeriodStats()
        self.pace = Pace(1.0 / self.dt)  # real time: the ticks run, the periods skipped
        self.max_catch_up = max(1, round(CATCH_UP_S / self.dt))  # in periods
        self._progress_at = 0.0  # lockstep: the last odometry sent or answer taken (monotonic)

    def resume(self, odometry: Sequence[Odometry]) -> None:
        """Start each robot of ``odometry`` (its last published message) from its posture and velocity, at
        the step after the newest seq among them. Robots not simulated here are ignored."""
        mine = [m for m in odometry if m.robot_id in self.row]
        if not mine:
            return
        rows = [self.row[m.robot_id] for m in mine]
        x, y, theta, v, omega = (np.array(column, dtype=np.float64) for column in self.state)
        for i, m in zip(rows, mine, strict=True):
            x[i], y[i], theta[i], v[i], omega[i] = m.x, m.y, m.theta, m.v, m.omega
        self.state = RobotState(x, y, theta, v, omega)
        self.k = max(m.seq for m in mine) + 1
        self._start_effects()  # from the odometry resumed: nothing in transit, the set-points at rest
        log.info("resumed %d robots from their last odometry, at step %d", len(mine), self.k)

    def _start_effects(self) -> None:
        """The robots' models from the present state and step (none when no robot has a model)."""
        if self.effects is not None:
            self.effect_memory = self.effects.start(self.state, self.k)

    @property
    def reported(self) -> RobotState:
        """The odometry of step k: the state, or with robot models what they report."""
        return self.state if self.effect_memory is None else self.effect_memory.reported

    @property
    def states(self) -> list[str]:
        return [STATES[c] for c in self.state_codes.tolist()]

    def command_of(self, robot_id: str) -> LatestCommand:
        i = self.row[robot_id]
        return LatestCommand(
            int(self.command_seq[i]), float(self.command_a[i]), float(self.command_beta[i]),
            float(self.command_received_at[i]),
        )  # fmt: skip

    def robot_states(self) -> dict[str, RobotSimRobot]:
        return {
            rid: RobotSimRobot(
                state=STATES[self.state_codes[i]],
                step=self.k,
                last_command_seq=int(self.command_seq[i]),
                v=float(self.state.v[i]),
                omega=float(self.state.omega[i]),
            )
            for i, rid in enumerate(self.ids)
        }

    def performance(self) -> RobotSimPerformance:
        stats = {"latency_ms": self.latency.summary_ms(), **self.periods.snapshot()}
        return msgspec.convert(stats, RobotSimPerformance)

    def stamp(self, k: int) -> float:
        return k * self.dt if self.clock == "lockstep" else self.epoch + k * self.dt

    def finished(self) -> bool:
        return self.steps is not None and self.k >= self.steps

    def start_real_time(self, wall_now: float, now: float) -> None:
        """Begin the run at wall time ``wall_now`` (monotonic ``now``).

        Started after the epoch (a restart), it begins at the current period
        rather than replaying every period since the epoch in a burst nobody can use.
        """
        k = max(self.k, int((wall_now - self.epoch) / self.dt))  # self.k: a resumed run's next step
        if k != self.k:
            self.k = k
            self._start_effects()  # the odometry's drift counts from the step the run starts at
        self.command_received_at[:] = now  # the watchdog's grace period starts with the run

    def _sending(self, now: float, rows: list[int] | None) -> Any:
        """Note that step k of robots ``rows`` (all when None) goes out at monotonic ``now``; returns the
        index of those robots' entries."""
        sent = self.sent_at[self.k % SENT_RING]
        if rows is None:
            sent[:] = now
        else:
            sent[rows] = now
        self._progress_at = now
        return slice(None) if rows is None else np.asarray(rows, dtype=np.intp)

    def odometry_columns(self, now: float, sender: str, rows: list[int] | None = None) -> FleetStep:
        """The odometry of step k of robots ``rows`` (all when None) as a columnar batch from ``sender``,
        published at monotonic ``now``: arrays of the model's state, no per-robot object."""
        picked = self._sending(now, rows)
        s = self.reported
        if rows is None:
            ids, ids_key = self._all_ids
        else:
            ids, ids_key = self._ids_of(picked)
        seq = np.full(len(ids), self.k, dtype=np.int64)
        stamp = np.full(len(ids), self.stamp(self.k))
        values = (stamp, s.x[picked], s.y[picked], s.theta[picked], s.v[picked], s.omega[picked])
        return FleetStep(ODOMETRY_COLUMNS, sender, ids, ids_key, seq, values, vias(COLUMNS, len(ids)))

    def odometry(self, now: float, rows: list[int] | None = None) -> list[Any]:
        """The odometry (``Odometry``) of step k of robots ``rows`` (all when None), published at
        monotonic ``now``."""
        stamp = self.stamp(self.k)
        picked = self._sending(now, rows)
        s = self.reported
        ids = self.ids
        # Bounds are checked on decode, not here: the values come from the model, and every receiver validates.
        return [
            Odometry(robot_id=ids[i], seq=self.k, stamp=stamp, x=x, y=y, theta=theta, v=v, omega=omega)
            for i, x, y, theta, v, omega in zip(
                range(len(ids)) if rows is None else rows,
                s.x[picked].tolist(), s.y[picked].tolist(), s.theta[picked].tolist(), s.v[picked].tolist(),
                s.omega[picked].tolist(), strict=True,
            )
        ]  # fmt: skip

    def take_commands(self, steps: Sequence[FleetStep | Any], received_at: np.ndarray | float) -> int:
        """Take the commands of ``steps`` (validated, of robots simulated here; per-robot
        ``AccelerationCommand`` messages are taken too, as one step), each received at monotonic
        ``received_at`` (one time, or one per command); returns how many were new.

        A command older than the robot's newest, or answering a step not taken
        yet, is refused (``out_of_order``); the first answer to each odometry is timed.
        """
        if not steps:
            return 0
        all_rows, commands = self._rows_of.of(as_steps(COMMAND_COLUMNS, steps))
        received = np.broadcast_to(np.asarray(received_at, dtype=np.float64), (len(all_rows),))
        taken = 0
        linear, angular = commands.values[1], commands.values[2]
        for group in generations(all_rows):
            r, seq = all_rows[group], commands.seq[group]
            behind = seq < self.command_seq[r]
            # A command answering no odometry published yet would make every real command "older".
            ahead = seq > self.k
            for j in np.flatnonzero(behind | ahead).tolist():
                newest = f"< {self.command_seq[r[j]]}" if behind[j] else f"> step {self.k}"
                self.counters.reject("out_of_order", f"{self.ids[r[j]]}: command seq {seq[j]} {newest}")
            ok = ~behind & ~ahead
            new = ok & (seq > self.command_seq[r])
            # The first answer to each odometry: its latency, even when it comes after the next period.
            timed = new & (self.k - seq < SENT_RING)
            if timed.any():
                sent = self.sent_at[seq[timed] % SENT_RING, r[timed]]
                self.latency.add_many(received[group][timed] - sent)
            taken += int(np.count_nonzero(new))
            r = r[ok]
            self.command_seq[r] = seq[ok]
            self.command_a[r] = linear[group][ok]
            self.command_beta[r] = angular[group][ok]
            self.command_received_at[r] = received[group][ok]
        return taken

    def fresh_commands(self, now: float) -> np.ndarray:
        """True for robots whose newest command is valid at monotonic ``now`` (the watchdog's test).

        Valid: received within ``command_timeout`` and answering odometry at most
        that old. Before its first command a robot keeps its velocity (zero
        acceleration) for ``command_timeout`` from the start of the run, then brakes.
        """
        if self.clock == "lockstep":
            return np.ones(len(self.ids), dtype=bool)
        recent = now - self.command_received_at <= self.command_timeout
        return recent & ((self.command_seq < 0) | (self.k - self.command_seq <= self.max_command_age))

    def count_period(self) -> int:
        """Real time: count this tick's period for each robot, missed where the answer to step k is not in."""
        return self.periods.tick(self.command_seq, self.k)

    def advance(self, now: float) -> list[tuple[int, RobotStatus]]:
        """One period of every robot (eqs. 9-11) under its newest command, or braking where it is stale;
        returns the statuses due (row, status) at monotonic ``now``."""
        a, beta = self.command_a, self.command_beta
        effects, memory = self.effects, self.effect_memory
        if effects is not None and memory is not None:
            a, beta = effects.command(memory, self.k, a, beta, self.command_seq)
        fresh = self.fresh_commands(now)
        if not fresh.all():
            self.periods.braked(len(fresh) - int(np.count_nonzero(fresh)))
            brake_a, brake_beta = braking_command(  # each robot within its own box
                self.state.v, self.state.omega, a_max=self.limits.a_max, beta_max=self.limits.beta_max, dt=self.dt
            )
            a = np.where(fresh, a, brake_a)
            beta = np.where(fresh, beta, brake_beta)
        if effects is None or memory is None:
            self.state = robot_step(self.state, a, beta, self.limits, self.dt)
            self.k += 1
        else:
            self.state = effects.move(memory, self.k, self.state, a, beta, self.limits)
            self.k += 1
            effects.observe(memory, self.k, self.state)
        # This slot of the ring now belongs to step k: times of its old step must not time a new command.
        self.sent_at[self.k % SENT_RING] = np.nan
        return self.update_states(fresh, now)

    def catch_up(self, wall_now: float, now: float) -> list[tuple[int, RobotStatus]]:
        """Real time, a tick that woke at Unix time ``wall_now`` (monotonic ``now``), before its ``advance``:
        skip the periods already over (``pacing.periods_behind``), so that the odometry it publishes is of
        the present period, not of one further behind with every late tick (which the controller, judging
        stamps by its clock, would refuse as stale once 0.5 s behind: every robot would leave and brake).

        The robots are advanced through the skipped periods under their commands (a robot moves whatever
        its simulator's loop does; the watchdog brakes within the box as in any period), up to
        ``CATCH_UP_S`` of them; no odometry goes out for them, and each counts as a missed period of every
        commanded robot (``PeriodStats.skipped``). Returns the changes of state the skipped periods made (a
        robot that began braking in one), to put with the tick's statuses."""
        behind = periods_behind(self.stamp(self.k + 1), wall_now, self.dt)
        statuses: list[tuple[int, RobotStatus]] = []
        if behind:
            self.periods.skipped(behind, self.command_seq)
            moved = min(behind, self.max_catch_up)
            for j in range(moved):
                due = self.advance(now - (behind - j) * self.dt)  # each skipped period at its own time
                # Its changes are told; its once-a-second statuses are as stale as its odometry: dropped.
                statuses += [(i, status) for i, status in due if status.reason]
            if behind > moved:  # the rest of a long gap: time goes on, the robots stay where they are
                self.k += behind - moved
                self.sent_at[:] = np.nan
        self.pace.ran(now, dropped=behind)
        return statuses

    def update_states(self, fresh: np.ndarray, now: float) -> list[tuple[int, RobotStatus]]:
        """Track each robot's safety state; a status is due at once on a change, and once a second in
        each robot's own phase of the second."""
        at_rest = (self.state.v == 0.0) & (self.state.omega == 0.0)
        codes = np.where(
            fresh,
            np.where(self.command_seq < 0, WAITING, TRACKING),
            np.where(at_rest, STOPPED, BRAKING),
        ).astype(np.int8)
        changed = np.flatnonzero(codes != self.state_codes)
        reasons: dict[int, str] = {}
        told: dict[tuple[str, str, str], list[str]] = {}  # one line per change of state, however many robots
        for i in changed.tolist():
            old, state = STATES[self.state_codes[i]], STATES[codes[i]]
            reason = (
                "commands resumed" if state == "tracking"
                else f"no valid command for {self.command_timeout:g} s" if state == "braking"
                else "braked to rest" if state == "stopped" else ""
            )  # fmt: skip
            told.setdefault((old, state, reason), []).append(self.ids[i])
            reasons[i] = reason
        for (old, state, reason), ids in told.items():
            level = logging.INFO if state == "tracking" else logging.WARNING
            self.events.tell(level, f": {old} -> {state} ({reason})", ids)
        self.events.flush(due_only=True)  # what waited for its kind's next line, once its interval is over
        self.state_codes = codes
        elapsed = now - self.started
        due = np.flatnonzero(elapsed >= self._status_due)
        statuses = [(i, self.status(i, reasons.get(i, ""))) for i in sorted({*changed.tolist(), *due.tolist()})]
        # Each robot keeps its own phase in the second (staggered at the start): a change, which often
        # comes to every robot at once (the fleet's first commands), must not bunch the periodic
        # statuses of the whole fleet into one tick, whose puts would delay that tick's odometry.
        self._status_due[due] = np.maximum(self._status_due[due] + 1.0, elapsed)
        return statuses

    def status(self, i: int, reason: str) -> RobotStatus:
        return RobotStatus(
            robot_id=self.ids[i], seq=self.k, stamp=self.stamp(self.k), state=STATES[self.state_codes[i]],
            reason=reason,
        )  # fmt: skip

    # Lockstep: who is missing, and when to send their odometry again.

    def missing(self) -> np.ndarray:
        """Rows of the robots whose command for step k has not arrived."""
        return np.flatnonzero(self.command_seq < self.k)

    def waiting_for(self) -> int:
        """How many commands step k still waits for."""
        return int(np.count_nonzero(self.command_seq < self.k))

    def answered(self, now: float) -> None:
        """Answers came at monotonic ``now``: the resend timer restarts."""
        self._progress_at = now

    def resend_due(self, now: float) -> bool:
        """True when the missing odometry should be sent again: ``resend_after`` has passed since the last
        answer or send. Counted from the last answer, not from the burst: a large fleet's step can take
        longer than that, and resending a whole step that is merely slow doubles the load and slows it further."""
        return now - self._progress_at > self.resend_after
