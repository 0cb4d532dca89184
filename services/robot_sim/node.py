"""The robot simulator service: robots driven by the commands they receive.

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
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np
import zenoh

from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.messages import AccelerationCommand, Odometry, RobotStatus
from zentrack.schemas.settings import Clock, Wire
from zentrack.schemas.topics import COMMAND, COMMAND_BATCH, ODOMETRY, ODOMETRY_BATCH, STATUS, alive_key
from zentrack.services.core.braking import braking_command
from zentrack.services.core.robot_model import RobotState, robot_step
from zentrack.services.core.simulation import initial_state, step_count
from zentrack.services.runtime.columns import CommandColumns, generations
from zentrack.services.runtime.inbox import LINGER_S, BatchInbox, Inbox, drain
from zentrack.services.runtime.perf_stats import LatencyStats, PeriodStats
from zentrack.services.runtime.service import PeerWatch, Service, sleep_until, wait_for_roles
from zentrack.services.runtime.transport import declare_control_publisher

log = logging.getLogger("zentrack.robot_sim")


STATES = ("tracking", "braking", "stopped", "waiting")
TRACKING, BRAKING, STOPPED, WAITING = range(4)
SENT_RING = 256
"""Publish times of this many recent steps are kept, to time a command that answers an older one."""


@dataclass
class LatestCommand:
    """A robot's newest valid command (as the health answer and the tests see it)."""

    seq: int
    linear_accel: float
    angular_accel: float
    received_at: float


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
        wire: Wire = "batch",
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        self.wire = wire
        wanted = None if robots is None else set(robots)
        self.specs = [s for s in fleet.simulated if wanted is None or s.id in wanted]
        if not self.specs:
            raise ValueError("robot-sim has no robots to simulate (all external, or none selected)")
        self.ids = [s.id for s in self.specs]
        self.row = {rid: i for i, rid in enumerate(self.ids)}
        self.dt = fleet.controller.dt
        self.limits = fleet.robot_limits
        self.epoch = time.time() if epoch is None else epoch
        self.steps = None if duration is None else step_count(duration, self.dt)
        settings = fleet.services
        self.resend_after = settings.resend_after
        self.command_timeout = command_timeout = settings.command_timeout
        self.max_command_age = max(1, int(np.ceil(command_timeout / self.dt)))  # in steps
        n = len(self.ids)
        self.state_codes = np.full(n, TRACKING if clock == "lockstep" else WAITING, dtype=np.int8)
        # Each robot's status once a second, spread over the second: not a thousand puts in one period.
        self._status_due = (np.arange(n) % max(1, round(1.0 / self.dt))) * self.dt
        self.startup_timeout = settings.startup_timeout
        self.state: RobotState = initial_state(self.specs)
        self.k = 0
        # Each robot's newest valid command.
        self.command_seq = np.full(n, -1, dtype=np.int64)
        self.command_a = np.zeros(n, dtype=np.float64)
        self.command_beta = np.zeros(n, dtype=np.float64)
        self.command_received_at = np.zeros(n, dtype=np.float64)  # monotonic
        # Monotonic time each robot's odometry of step k was last published, for the last SENT_RING steps.
        self.sent_at = np.full((SENT_RING, n), np.nan, dtype=np.float64)
        self.latency = LatencyStats()  # odometry published -> its command received
        self.periods = PeriodStats()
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
        self.keep(session.declare_subscriber(COMMAND_BATCH.all_senders(fleet.name), self._on_command_batch))
        self.peers = PeerWatch(self, ("controller", "planner"))

    def _on_command(self, sample: zenoh.Sample) -> None:
        """The inbox's callback, with the receive time queued in place of the topic (for the latency)."""
        received_at = time.monotonic()
        self.counters.count_received()
        command = self.inbox.decode(str(sample.key_expr), sample.payload.to_bytes())
        if command is not None:
            self.inbox.queue.put((received_at, command))  # type: ignore[arg-type]

    @property
    def states(self) -> list[str]:
        return [STATES[c] for c in self.state_codes.tolist()]

    def command_of(self, robot_id: str) -> LatestCommand:
        i = self.row[robot_id]
        return LatestCommand(
            int(self.command_seq[i]), float(self.command_a[i]), float(self.command_beta[i]),
            float(self.command_received_at[i]),
        )  # fmt: skip

    def _on_command_batch(self, sample: zenoh.Sample) -> None:
        received_at = time.monotonic()
        commands = self.batches.take(sample)
        if commands is not None:
            self.inbox.queue.put((received_at, commands))  # type: ignore[arg-type]

    def health(self) -> dict[str, object]:
        return {**super().health(), "wire": self.wire, "performance": self.performance()}

    def performance(self) -> dict[str, object]:
        return {"latency_ms": self.latency.summary_ms(), **self.periods.snapshot()}

    def start(self) -> None:
        super().start()
        for rid in self.ids:
            self.keep(self.session.liveliness().declare_token(alive_key(self.fleet.name, "robot", rid)))

    def robot_states(self) -> dict[str, object]:
        return {
            rid: {
                "state": STATES[self.state_codes[i]],
                "step": self.k,
                "last_command_seq": int(self.command_seq[i]),
                "v": float(self.state.v[i]),
                "omega": float(self.state.omega[i]),
            }
            for i, rid in enumerate(self.ids)
        }

    def stamp(self, k: int) -> float:
        return k * self.dt if self.clock == "lockstep" else self.epoch + k * self.dt

    def publish(self, rows: list[int] | None = None) -> None:
        stamp = self.stamp(self.k)
        sent = self.sent_at[self.k % SENT_RING]
        if rows is None:
            sent[:] = time.monotonic()
        else:
            sent[rows] = time.monotonic()
        # Built unchecked (bounds are checked on decode): the values come from the model, and every receiver validates.
        messages = [
            Odometry(robot_id=self.ids[i], seq=self.k, stamp=stamp, x=x, y=y, theta=theta, v=v, omega=omega)
            for i, x, y, theta, v, omega in self._columns(rows)
        ]
        if self.wire == "batch":
            self.batch_publisher.put(self._encoder.encode({"sender": self.name, "items": messages}))
        else:
            for message in messages:
                self.publishers[self.row[message.robot_id]].put(self._encoder.encode(message))
        self.counters.count_sent(len(messages))

    def _columns(self, rows: list[int] | None) -> zip[tuple[int, float, float, float, float, float]]:
        """(row, x, y, θ, v, ω) of robots ``rows`` (all when None), as Python numbers."""
        s = self.state
        picked: Any = slice(None) if rows is None else np.asarray(rows, dtype=np.intp)
        return zip(
            range(len(self.ids)) if rows is None else rows,
            s.x[picked].tolist(), s.y[picked].tolist(), s.theta[picked].tolist(), s.v[picked].tolist(),
            s.omega[picked].tolist(), strict=True,
        )  # fmt: skip

    def take_commands(self, timeout: float, linger: float = 0.0, expected: int | None = None) -> int:
        """Take the commands queued (waiting up to ``timeout`` for the first); returns how many were new."""
        items = drain(self.inbox.queue, timeout=timeout, linger=linger, expected=expected)
        if not items:
            return 0
        now = time.monotonic()
        received_at = np.fromiter(
            (q if isinstance(q, float) else now for q, _ in items), dtype=np.float64, count=len(items)
        )  # (topic, message) from elsewhere than the callbacks: received now
        commands = CommandColumns.of([c for _, c in items], self.row)
        taken = 0
        for group in generations(commands.rows):
            c = commands.take(group)
            r = c.rows
            behind = c.seq < self.command_seq[r]
            # A command answering no odometry published yet would make every real command "older".
            ahead = c.seq > self.k
            for j in np.flatnonzero(behind | ahead).tolist():
                newest = f"< {self.command_seq[r[j]]}" if behind[j] else f"> step {self.k}"
                self.counters.reject("out_of_order", f"{self.ids[r[j]]}: command seq {c.seq[j]} {newest}")
            ok = ~behind & ~ahead
            new = ok & (c.seq > self.command_seq[r])
            # The first answer to each odometry: its latency, even when it comes after the next period.
            timed = new & (self.k - c.seq < SENT_RING)
            if timed.any():
                sent = self.sent_at[c.seq[timed] % SENT_RING, r[timed]]
                self.latency.add_many(received_at[group][timed] - sent)
            taken += int(np.count_nonzero(new))
            r = r[ok]
            self.command_seq[r] = c.seq[ok]
            self.command_a[r] = c.linear_accel[ok]
            self.command_beta[r] = c.angular_accel[ok]
            self.command_received_at[r] = received_at[group][ok]
        return taken

    def fresh_commands(self) -> np.ndarray:
        """True for robots whose newest command is valid now (the watchdog's test).

        Valid: received within ``command_timeout`` and answering odometry at most
        that old. Before its first command a robot keeps its velocity (zero
        acceleration) for ``command_timeout`` from the start of the run, then brakes.
        """
        if self.clock == "lockstep":
            return np.ones(len(self.ids), dtype=bool)
        recent = time.monotonic() - self.command_received_at <= self.command_timeout
        return recent & ((self.command_seq < 0) | (self.k - self.command_seq <= self.max_command_age))

    def advance(self) -> None:
        """One period of every robot under its newest command, or braking where it is stale."""
        a, beta = self.command_a, self.command_beta
        fresh = self.fresh_commands()
        if not fresh.all():
            brake_a, brake_beta = braking_command(
                self.state.v, self.state.omega, a_max=self.limits.a_max, beta_max=self.limits.beta_max, dt=self.dt
            )
            a = np.where(fresh, a, brake_a)
            beta = np.where(fresh, beta, brake_beta)
        self.state = robot_step(self.state, a, beta, self.limits, self.dt)
        self.k += 1
        # This slot of the ring now belongs to step k: times of its old step must not time a new command.
        self.sent_at[self.k % SENT_RING] = np.nan
        self.update_states(fresh)

    def update_states(self, fresh: np.ndarray) -> None:
        """Track each robot's safety state; publish changes at once and every state once a second."""
        now = time.monotonic()
        at_rest = (self.state.v == 0.0) & (self.state.omega == 0.0)
        codes = np.where(
            fresh,
            np.where(self.command_seq < 0, WAITING, TRACKING),
            np.where(at_rest, STOPPED, BRAKING),
        ).astype(np.int8)
        changed = np.flatnonzero(codes != self.state_codes)
        reasons: dict[int, str] = {}
        for i in changed.tolist():
            old, state = STATES[self.state_codes[i]], STATES[codes[i]]
            reason = (
                "commands resumed" if state == "tracking"
                else f"no valid command for {self.command_timeout:g} s" if state == "braking"
                else "braked to rest" if state == "stopped" else ""
            )  # fmt: skip
            level = logging.INFO if state == "tracking" else logging.WARNING
            log.log(level, "robot %s: %s -> %s (%s)", self.ids[i], old, state, reason)
            reasons[i] = reason
        self.state_codes = codes
        elapsed = now - self._started
        due = np.flatnonzero(elapsed >= self._status_due)
        for i in sorted({*changed.tolist(), *due.tolist()}):
            self.publish_status(i, reasons.get(i, ""))
        self._status_due[due] = elapsed + 1.0
        self._status_due[changed] = elapsed + 1.0

    def publish_status(self, i: int, reason: str) -> None:
        message = RobotStatus(
            robot_id=self.ids[i], seq=self.k, stamp=self.stamp(self.k), state=STATES[self.state_codes[i]],
            reason=reason,
        )  # fmt: skip
        self.status_publishers[i].put(self._encoder.encode(message))

    def finished(self) -> bool:
        return self.steps is not None and self.k >= self.steps

    def run(self) -> None:
        if self.clock == "lockstep":
            self._run_lockstep()
        else:
            self._run_real_time()

    def _run_real_time(self) -> None:
        if not sleep_until(self.epoch, self.stop):
            return
        # Started after the epoch (a restart): begin at the current period rather
        # than replaying every period since the epoch in a burst nobody can use.
        self.k = max(0, int((time.time() - self.epoch) / self.dt))
        started = time.monotonic()
        self.command_received_at[:] = started  # the watchdog's grace period starts with the run
        self.publish()
        while not self.stop.is_set() and not self.finished():
            if not sleep_until(self.stamp(self.k + 1), self.stop):
                return
            self.take_commands(timeout=0)
            self.periods.tick(self.command_seq, self.k)
            self.advance()
            self.publish()
            if time.time() > self.stamp(self.k + 1):
                self.periods.overrun()  # this tick's work ran into the next period

    def _run_lockstep(self) -> None:
        deadline = time.monotonic() + self.startup_timeout
        if not wait_for_roles(
            self.session, self.fleet.name, ["planner", "controller"], deadline=deadline, stop=self.stop
        ):
            if not self.stop.is_set():
                log.error("no planner or controller came up within %.0f s", self.startup_timeout)
            return
        while not self.stop.is_set() and not self.finished():
            self.publish()
            sent_at = time.monotonic()
            while not self.stop.is_set():
                waiting_for = int(np.count_nonzero(self.command_seq < self.k))
                if self.take_commands(timeout=0.05, linger=LINGER_S, expected=waiting_for):
                    # Progress: the answers are coming. Resend only what is still missing
                    # ``resend_after`` after the last answer, not after the burst: a large
                    # fleet's step can take longer than that, and resending a whole step
                    # that is merely slow doubles the load and slows it further.
                    sent_at = time.monotonic()
                missing = np.flatnonzero(self.command_seq < self.k)
                if len(missing) == 0:
                    break
                if time.monotonic() - sent_at > self.resend_after:
                    self.publish(missing.tolist())
                    sent_at = time.monotonic()
            else:
                return
            self.advance()
        log.info("lockstep run complete: %d steps", self.k)
        self.periods.ticks = self.k
