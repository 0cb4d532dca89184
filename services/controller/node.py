"""The controller service: acceleration commands for the robots it serves.

It keeps each robot's newest reference and answers each odometry message with
a command carrying the odometry's ``seq`` and ``stamp``. Everything that
arrived since the last pass is computed in one vectorised call of the core
control law, whatever the number of robots.

* Real time: the reference is brought to the odometry's stamp along its arc
  (``advance_reference``), so a reference published a few milliseconds
  earlier or later is exact; a reference older than ``reference_timeout``, or
  odometry older than ``odometry_timeout``, is not used.
* Lockstep: the command for step k waits for the reference of step k, so the
  run is deterministic and equals the offline simulator.

Safety (real time): a robot is never commanded from data older than a stated
bound. Odometry stamped more than ``odometry_timeout`` before the
controller's clock is rejected as ``stale`` (robots' clocks must agree with
the fleet's to within that bound: NTP does). When a robot's newest reference
is more than ``reference_timeout`` older than its odometry, or none has come
since the robot joined ``reference_timeout`` ago, the robot is commanded to
brake to a stop within its box (``core.braking``) instead of tracking.

Robots join when their first odometry arrives and leave when none has arrived
for ``odometry_timeout``; a robot that comes back starts with fresh shunting
activities. A duplicate odometry (same seq) is answered with the same command,
not recomputed, so the shunting state advances once per step.

What the controller knows of its robots is held in columns (``RobotTable``),
one entry per robot, and every pass works on them with numpy: a 1,000-robot
step costs a few array operations, not a thousand rounds of Python
bookkeeping (docs/performance.md, "Batched wire").
"""

from __future__ import annotations

import logging
import time
from typing import Any

import msgspec
import numpy as np
import zenoh

from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.settings import Clock
from zentrack.schemas.topics import COMMAND, COMMAND_BATCH, ODOMETRY, ODOMETRY_BATCH, REFERENCE, REFERENCE_BATCH
from zentrack.services.core.braking import braking_command
from zentrack.services.core.control import ControlInputs, TrackingController
from zentrack.services.core.reference_path import ReferenceArrays, advance_reference
from zentrack.services.runtime.columns import PostureColumns, generations
from zentrack.services.runtime.inbox import LINGER_S, BatchInbox, Inbox, drain
from zentrack.services.runtime.service import PeerWatch, Service
from zentrack.services.runtime.transport import declare_control_publisher

log = logging.getLogger("zentrack.controller")


class RobotTable:
    """What the controller knows of each robot it serves, one array entry per robot (row = fleet order)."""

    def __init__(self, n: int) -> None:
        def zeros() -> np.ndarray:
            return np.zeros(n, dtype=np.float64)

        self.active = np.zeros(n, dtype=bool)
        self.batched = np.zeros(n, dtype=bool)  # its odometry comes in batches: so do its commands
        self.braking = np.zeros(n, dtype=bool)
        self.joined_at, self.last_odometry_at = zeros(), zeros()  # monotonic
        self.commands = np.zeros(n, dtype=np.int64)
        # The odometry waiting for an answer.
        self.pending = np.zeros(n, dtype=bool)
        self.p_seq = np.full(n, -1, dtype=np.int64)
        self.p_stamp, self.p_x, self.p_y, self.p_theta, self.p_v, self.p_omega = (zeros() for _ in range(6))
        # The newest reference.
        self.has_reference = np.zeros(n, dtype=bool)
        self.r_seq = np.full(n, -1, dtype=np.int64)
        self.r_stamp, self.r_x, self.r_y, self.r_theta, self.r_v, self.r_omega = (zeros() for _ in range(6))
        # The last command sent, for answering a resent step alike.
        self.answered = np.zeros(n, dtype=bool)
        self.last_seq = np.full(n, -1, dtype=np.int64)
        self.last_stamp, self.last_a, self.last_beta = zeros(), zeros(), zeros()

    def forget(self, rows: np.ndarray) -> None:
        """A robot that left: it starts afresh if it comes back."""
        self.active[rows] = self.pending[rows] = self.answered[rows] = self.braking[rows] = False
        self.last_seq[rows] = -1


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
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        fleet_ids = [r.id for r in fleet.robots]
        self.ids = fleet_ids if robots is None else [r for r in fleet_ids if r in set(robots)]
        self.params = fleet.controller
        self.odometry_timeout = fleet.services.odometry_timeout
        self.reference_timeout = fleet.services.reference_timeout
        self.law = TrackingController(self.params)
        self.row = {rid: i for i, rid in enumerate(self.ids)}
        self.table = RobotTable(len(self.ids))
        self._law_rows = np.full(len(self.ids), -1, dtype=np.intp)  # each robot's position in the law's arrays
        self._touched = np.zeros(len(self.ids), dtype=bool)  # odometry or reference arrived since the last pass
        self.superseded = 0  # odometry replaced by a newer one before it was answered
        self._last_full_pass = 0.0
        self._encoder = msgspec.json.Encoder()
        self.publishers = {
            rid: self.keep(declare_control_publisher(session, COMMAND, COMMAND.key(fleet.name, rid)))
            for rid in self.ids
        }
        self.odometry: Inbox[Odometry] = Inbox(ODOMETRY, self.counters, accept=self.row)
        self.references: Inbox[ReferencePosture] = Inbox(
            REFERENCE, self.counters, accept=self.row, sink=self.odometry.queue
        )
        fleet_robots = set(fleet_ids)
        self.batched_odometry = BatchInbox(ODOMETRY_BATCH, self.odometry, fleet_robots=fleet_robots)
        self.batched_references = BatchInbox(REFERENCE_BATCH, self.references, fleet_robots=fleet_robots)
        self.batch_publisher = self.keep(
            declare_control_publisher(session, COMMAND_BATCH, COMMAND_BATCH.key(fleet.name, name))
        )
        # Every inbox feeds one queue, so one wait wakes the loop for any of them. Both wires are
        # heard: zentrack's robot-sims send batches, a robot of another make sends on its own keys.
        self.keep(session.declare_subscriber(REFERENCE.all_robots(fleet.name), self.references.callback))
        self.keep(session.declare_subscriber(ODOMETRY.all_robots(fleet.name), self.odometry.callback))
        self.keep(session.declare_subscriber(REFERENCE_BATCH.all_senders(fleet.name), self.batched_references.callback))
        # A shard's controller may hear only its own robot-sims' batches: then no other shard's crosses
        # to its host (docs/scaling.md).
        odometry_keys = (
            [ODOMETRY_BATCH.all_senders(fleet.name)]
            if odometry_from is None
            else [ODOMETRY_BATCH.key(fleet.name, sender) for sender in odometry_from]
        )
        for key in odometry_keys:
            self.keep(session.declare_subscriber(key, self.batched_odometry.callback))
        self.peers = PeerWatch(self, ("planner",))

    def health(self) -> dict[str, Any]:
        return {**super().health(), "superseded_odometry": self.superseded}

    def robot_states(self) -> dict[str, object]:
        t = self.table
        return {
            rid: {
                "active": bool(t.active[i]),
                "state": "braking" if t.braking[i] else ("tracking" if t.active[i] else "idle"),
                "last_seq": int(t.last_seq[i]),
                "commands": int(t.commands[i]),
            }
            for i, rid in enumerate(self.ids)
        }

    # -- what it knows of one robot (for tests and tools) ------------------------------

    def reference_of(self, robot_id: str) -> ReferencePosture | None:
        t, i = self.table, self.row[robot_id]
        if not t.has_reference[i]:
            return None
        return ReferencePosture(
            robot_id=robot_id, seq=int(t.r_seq[i]), stamp=float(t.r_stamp[i]), x=float(t.r_x[i]),
            y=float(t.r_y[i]), theta=float(t.r_theta[i]), v=float(t.r_v[i]), omega=float(t.r_omega[i]),
        )  # fmt: skip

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

    # -- one pass of the loop -------------------------------------------------

    def receive(self, items: list[tuple[object, msgspec.Struct]]) -> None:
        """Take what the inboxes queued: references first (odometry does not depend on them), then odometry."""
        references = [m for topic, m in items if topic is REFERENCE or topic is REFERENCE_BATCH]
        if references:
            self._receive_references(PostureColumns.of(references, self.row))
        odometry = [(topic is ODOMETRY_BATCH, m) for topic, m in items if topic is ODOMETRY or topic is ODOMETRY_BATCH]
        if odometry:
            batched = np.fromiter((b for b, _ in odometry), dtype=bool, count=len(odometry))
            self._receive_odometry(PostureColumns.of([m for _, m in odometry], self.row), batched)

    def _reject(self, reason: str, rows: np.ndarray, why: np.ndarray | None, detail: str) -> None:
        """Count (and log, rate-limited) one rejection per message; ``why`` holds each message's number."""
        for j, row in enumerate(rows.tolist()):
            shown = "" if why is None else f" {why[j]}"
            self.counters.reject(reason, f"{self.ids[row]}: {detail}{shown}")

    def _receive_references(self, refs: PostureColumns) -> None:
        t = self.table
        wall = time.time()
        for group in generations(refs.rows):
            g = refs.take(group)
            r = g.rows
            take = np.ones(len(r), dtype=bool)
            if self.clock != "lockstep":
                # Real time: the newest reference is the one with the latest stamp (a planner restarted
                # with another epoch counts seq from 0 again), never one from the future.
                ahead = g.stamp - wall
                future = ahead > self.reference_timeout
                older = ~future & t.has_reference[r] & (g.stamp < t.r_stamp[r])
                if future.any():
                    self._reject("out_of_range", r[future], ahead[future], "reference stamped ahead by (s)")
                if older.any():
                    self._reject("out_of_order", r[older], g.stamp[older], "reference older than the newest, stamp")
                take = ~future & ~older
            r = r[take]
            t.has_reference[r] = True
            t.r_seq[r] = g.seq[take]
            for name in ("stamp", "x", "y", "theta", "v", "omega"):
                getattr(t, f"r_{name}")[r] = getattr(g, name)[take]
            self._touched[r] = True

    def _receive_odometry(self, odoms: PostureColumns, batched: np.ndarray) -> None:
        t = self.table
        now, wall = time.monotonic(), time.time()
        joined = False
        for group in generations(odoms.rows):
            g = odoms.take(group)
            r = g.rows
            t.batched[r] = batched[group]
            self._touched[r] = True
            resent = t.answered[r] & (g.seq == t.last_seq[r])
            if resent.any():
                self._publish(r[resent])  # a resent step: the same answer
            fresh = ~resent
            behind = fresh & t.active[r] & (g.seq < t.last_seq[r])
            behind |= fresh & ~behind & t.pending[r] & (g.seq < t.p_seq[r])
            if behind.any():
                self._reject("out_of_order", r[behind], g.seq[behind], "odometry older than the newest, seq")
            take = fresh & ~behind
            if self.clock != "lockstep":
                age = wall - g.stamp
                stale = take & (age > self.odometry_timeout)
                if stale.any():
                    self._reject("stale", r[stale], np.round(age[stale], 3), "odometry stamped this long ago (s)")
                take &= ~stale
            r = r[take]
            newcomers = r[~t.active[r]]
            for row in newcomers.tolist():
                self.law.add(self.ids[row])
                log.info("robot %s joined", self.ids[row])
            if len(newcomers):
                t.active[newcomers] = True
                t.joined_at[newcomers] = now
                joined = True
            # The previous odometry was never answered: its robot keeps its last command one period longer.
            self.superseded += int(np.count_nonzero(t.pending[r]))
            t.pending[r] = True
            t.p_seq[r] = g.seq[take]
            for name in ("stamp", "x", "y", "theta", "v", "omega"):
                getattr(t, f"p_{name}")[r] = getattr(g, name)[take]
            t.last_odometry_at[r] = now
        if joined:
            self._refresh_law_rows()

    def _refresh_law_rows(self) -> None:
        active = np.flatnonzero(self.table.active)
        self._law_rows[:] = -1
        self._law_rows[active] = self.law.indices([self.ids[i] for i in active.tolist()])

    def compute(self) -> int:
        """Commands for every robot with new odometry; returns how many were sent."""
        t = self.table
        now = time.monotonic()
        # Only a robot with unanswered odometry can be ready or braking, and its state changes
        # only when its odometry or reference arrives, or (real time) as its reference ages:
        # each pass looks at the robots just heard from, and every robot pending only every 50 ms.
        if self.clock != "lockstep" and now - self._last_full_pass > 0.05:
            pool, self._last_full_pass = t.pending.copy(), now
        else:
            pool = t.pending & self._touched
        self._touched[:] = False
        rows = np.flatnonzero(pool)
        if len(rows) == 0:
            return 0
        has_reference = t.has_reference[rows]
        if self.clock == "lockstep":
            ready = has_reference & (t.r_seq[rows] == t.p_seq[rows])
            brake = np.zeros(len(rows), dtype=bool)
        else:
            fresh = t.p_stamp[rows] - t.r_stamp[rows] <= self.reference_timeout
            ready = has_reference & fresh
            brake = (has_reference & ~fresh) | (~has_reference & (now - t.joined_at[rows] > self.reference_timeout))
        braking, ready = rows[brake], rows[ready]
        if len(braking):
            self._brake(braking)
        if len(ready) == 0:
            return len(braking)
        for row in ready[t.braking[ready]].tolist():
            log.info("robot %s: reference fresh again, tracking", self.ids[row])
        t.braking[ready] = False
        reference = ReferenceArrays(t.r_x[ready], t.r_y[ready], t.r_theta[ready], t.r_v[ready], t.r_omega[ready])
        if self.clock != "lockstep":
            reference = advance_reference(reference, t.p_stamp[ready] - t.r_stamp[ready])
        inputs = ControlInputs(*reference, t.p_x[ready], t.p_y[ready], t.p_theta[ready], t.p_v[ready], t.p_omega[ready])
        output = self.law.step(inputs, rows=self._law_rows[ready])
        self._send(ready, output.linear_accel, output.angular_accel)
        return len(ready) + len(braking)

    def _brake(self, rows: np.ndarray) -> None:
        """Command a stop within the box to robots whose reference is stale."""
        t = self.table
        a, beta = braking_command(
            t.p_v[rows], t.p_omega[rows], a_max=self.params.a_max, beta_max=self.params.beta_max, dt=self.params.dt
        )
        for row in rows[~t.braking[rows]].tolist():
            log.warning("robot %s: reference stale or missing, braking", self.ids[row])
        t.braking[rows] = True
        self._send(rows, a, beta)

    def _send(self, rows: np.ndarray, linear_accel: np.ndarray, angular_accel: np.ndarray) -> None:
        """Answer each robot's pending odometry with its command (same seq and stamp), and remember it."""
        t = self.table
        t.last_seq[rows] = t.p_seq[rows]
        t.last_stamp[rows] = t.p_stamp[rows]
        t.last_a[rows] = linear_accel
        t.last_beta[rows] = angular_accel
        t.answered[rows] = True
        t.pending[rows] = False
        t.commands[rows] += 1
        self._publish(rows)

    def _publish(self, rows: np.ndarray) -> None:
        """The last command of each robot ``rows``, on the wire its odometry came by: one batch for the
        batched, one put for each other."""
        t = self.table
        ids = self.ids
        commands = [
            AccelerationCommand(robot_id=ids[row], seq=seq, stamp=stamp, linear_accel=a, angular_accel=beta)
            for row, seq, stamp, a, beta in zip(
                rows.tolist(), t.last_seq[rows].tolist(), t.last_stamp[rows].tolist(), t.last_a[rows].tolist(),
                t.last_beta[rows].tolist(), strict=True,
            )
        ]  # fmt: skip
        batched = t.batched[rows]
        encode = self._encoder.encode
        if batched.all():
            self.batch_publisher.put(encode({"sender": self.name, "items": commands}))
        else:
            if batched.any():
                items = [c for c, b in zip(commands, batched.tolist(), strict=True) if b]
                self.batch_publisher.put(encode({"sender": self.name, "items": items}))
            for command, b in zip(commands, batched.tolist(), strict=True):
                if not b:
                    self.publishers[command.robot_id].put(encode(command))
        self.counters.count_sent(len(commands))

    def expire(self) -> None:
        """Forget robots whose odometry stopped: they left, or their link is down."""
        if self.clock == "lockstep":
            return  # a lockstep fleet waits for its slowest member; nobody times out
        t = self.table
        gone = np.flatnonzero(t.active & (time.monotonic() - t.last_odometry_at > self.odometry_timeout))
        if len(gone) == 0:
            return
        t.forget(gone)
        for row in gone.tolist():
            self.law.remove(self.ids[row])
            log.warning("robot %s left: no odometry for %.2f s", self.ids[row], self.odometry_timeout)
        self._refresh_law_rows()

    def run(self) -> None:
        last_expiry = time.monotonic()
        while not self.stop.is_set():
            # Lockstep gathers a whole burst into one pass (throughput); real time answers what has
            # come at once (latency: p50 of a 10-robot fleet 3.6-3.9 ms against 4.6-4.9 ms lingering).
            items = drain(self.odometry.queue, timeout=0.05)
            if self.clock == "lockstep" and any(topic is ODOMETRY or topic is REFERENCE for topic, _ in items):
                # Per-robot messages come as a burst: gather the rest of it. A batch comes whole.
                items += drain(self.odometry.queue, timeout=LINGER_S, linger=LINGER_S)
            if items:
                self.receive(items)
                self.compute()
            if time.monotonic() - last_expiry > 0.05:
                self.expire()
                last_expiry = time.monotonic()
