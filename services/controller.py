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
from zentrack.schemas.messages import AccelerationCommand, Odometry, ReferencePosture
from zentrack.schemas.topics import COMMAND, ODOMETRY, REFERENCE
from zentrack.services.core.braking import braking_command
from zentrack.services.core.control import ControlInputs, TrackingController
from zentrack.services.core.reference_path import ReferencePosture as ReferenceArrays
from zentrack.services.core.reference_path import advance_reference
from zentrack.services.inbox import LINGER_S, Inbox, drain
from zentrack.services.runtime import PeerWatch, Service
from zentrack.services.transport import Clock, declare_control_publisher

log = logging.getLogger("zentrack.controller")


@dataclass
class RobotTrack:
    """What the controller knows of one robot."""

    reference: ReferencePosture | None = None
    pending: Odometry | None = None
    last_seq: int = -1
    last_command: bytes | None = None
    last_odometry_at: float = 0.0
    joined_at: float = 0.0
    active: bool = False
    commands: int = 0
    braking: bool = False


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
        odometry_timeout: float = 0.5,
        reference_timeout: float = 0.5,
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        fleet_ids = [r.id for r in fleet.robots]
        self.ids = fleet_ids if robots is None else [r for r in fleet_ids if r in set(robots)]
        self.params = fleet.controller
        self.odometry_timeout = odometry_timeout
        self.reference_timeout = reference_timeout
        self.law = TrackingController(self.params)
        self.tracks = {rid: RobotTrack() for rid in self.ids}
        self._index = {rid: i for i, rid in enumerate(self.ids)}
        self._pending: set[str] = set()  # robots with odometry not yet answered: the only candidates
        self._touched: set[str] = set()  # robots whose odometry or reference arrived since the last pass
        self.superseded = 0  # odometry replaced by a newer one before it was answered
        self._last_full_pass = 0.0
        self._encoder = msgspec.json.Encoder()
        self.publishers = {
            rid: self.keep(declare_control_publisher(session, COMMAND, COMMAND.key(fleet.name, rid), clock=clock))
            for rid in self.ids
        }
        self.odometry: Inbox[Odometry] = Inbox(ODOMETRY, self.counters, accept=self.tracks)
        self.references: Inbox[ReferencePosture] = Inbox(
            REFERENCE, self.counters, accept=self.tracks, sink=self.odometry.queue
        )
        # Both inboxes feed one queue, so one wait wakes the loop for either.
        self.keep(session.declare_subscriber(REFERENCE.all_robots(fleet.name), self.references.callback))
        self.keep(session.declare_subscriber(ODOMETRY.all_robots(fleet.name), self.odometry.callback))
        self.peers = PeerWatch(self, ("planner",))

    def health(self) -> dict[str, Any]:
        return {**super().health(), "superseded_odometry": self.superseded}

    def robot_states(self) -> dict[str, object]:
        return {
            rid: {
                "active": t.active,
                "state": "braking" if t.braking else ("tracking" if t.active else "idle"),
                "last_seq": t.last_seq,
                "commands": t.commands,
            }
            for rid, t in self.tracks.items()
        }

    # -- one pass of the loop -------------------------------------------------

    def receive(self, items: list[tuple[object, msgspec.Struct]]) -> None:
        now = time.monotonic()
        touched = self._touched
        for topic, message in items:
            touched.add(message.robot_id)  # type: ignore[attr-defined]
            if topic is REFERENCE:
                assert isinstance(message, ReferencePosture)
                track = self.tracks[message.robot_id]
                if self.clock == "lockstep" or track.reference is None:
                    track.reference = message
                    continue
                # Real time: the newest reference is the one with the latest stamp (a planner
                # restarted with another epoch counts seq from 0 again), never one from the future.
                ahead = message.stamp - time.time()
                if ahead > self.reference_timeout:
                    self.counters.reject("out_of_range", f"{message.robot_id}: reference stamped {ahead:.3f} s ahead")
                elif message.stamp < track.reference.stamp:
                    self.counters.reject(
                        "out_of_order", f"{message.robot_id}: reference stamp {message.stamp} < {track.reference.stamp}"
                    )
                else:
                    track.reference = message
            else:
                assert isinstance(message, Odometry)
                self._receive_odometry(self.tracks[message.robot_id], message, now)

    def _receive_odometry(self, track: RobotTrack, odometry: Odometry, now: float) -> None:
        if odometry.seq == track.last_seq and track.last_command is not None:
            self.publishers[odometry.robot_id].put(track.last_command)  # a resent step: same answer
            self.counters.count_sent()
            return
        if odometry.seq < track.last_seq and track.active:
            self.counters.reject("out_of_order", f"{odometry.robot_id}: seq {odometry.seq} after {track.last_seq}")
            return
        if track.pending is not None and odometry.seq < track.pending.seq:
            self.counters.reject("out_of_order", f"{odometry.robot_id}: seq {odometry.seq} after {track.pending.seq}")
            return
        if self.clock != "lockstep" and time.time() - odometry.stamp > self.odometry_timeout:
            self.counters.reject(
                "stale", f"{odometry.robot_id}: odometry stamped {time.time() - odometry.stamp:.3f} s ago"
            )
            return
        if not track.active:
            self.law.add(odometry.robot_id)
            track.active = True
            track.joined_at = now
            log.info("robot %s joined", odometry.robot_id)
        if track.pending is not None:
            # The previous odometry was never answered: its robot keeps its last command one period longer.
            self.superseded += 1
        track.pending = odometry
        track.last_odometry_at = now
        self._pending.add(odometry.robot_id)

    def _reference_state(self, track: RobotTrack, now: float) -> str:
        """'ready' (track it), 'brake' (reference stale or missing too long) or 'wait'."""
        odometry, reference = track.pending, track.reference
        if odometry is None:
            return "wait"
        if self.clock == "lockstep":
            return "ready" if reference is not None and reference.seq == odometry.seq else "wait"
        if reference is None:
            return "brake" if now - track.joined_at > self.reference_timeout else "wait"
        return "ready" if odometry.stamp - reference.stamp <= self.reference_timeout else "brake"

    def compute(self) -> int:
        """Commands for every robot with new odometry; returns how many were sent."""
        now = time.monotonic()
        # Only a robot with unanswered odometry can be ready or braking, and its state changes
        # only when its odometry or reference arrives, or (real time) as its reference ages:
        # each pass looks at the robots just heard from, and every robot pending only every
        # 50 ms. A lockstep step of N robots arrives in many small bursts; looking at all N on
        # every burst made a step cost O(N²).
        if self.clock != "lockstep" and now - self._last_full_pass > 0.05:
            pool, self._last_full_pass = self._pending, now
        else:
            pool = self._pending & self._touched
        self._touched = set()
        candidates = sorted(pool, key=self._index.__getitem__)
        states = {rid: self._reference_state(self.tracks[rid], now) for rid in candidates}
        braking = [rid for rid, state in states.items() if state == "brake"]
        if braking:
            self._brake(braking)
        ready = [rid for rid, state in states.items() if state == "ready"]
        for rid in ready:
            if self.tracks[rid].braking:
                self.tracks[rid].braking = False
                log.info("robot %s: reference fresh again, tracking", rid)
        if not ready:
            return len(braking)
        odoms = [self.tracks[rid].pending for rid in ready]
        refs = [self.tracks[rid].reference for rid in ready]
        column = np.array
        reference = ReferenceArrays(
            column([r.x for r in refs]),  # type: ignore[union-attr]
            column([r.y for r in refs]),  # type: ignore[union-attr]
            column([r.theta for r in refs]),  # type: ignore[union-attr]
            column([r.v for r in refs]),  # type: ignore[union-attr]
            column([r.omega for r in refs]),  # type: ignore[union-attr]
        )
        if self.clock != "lockstep":
            elapsed = column([o.stamp - r.stamp for o, r in zip(odoms, refs, strict=True)])  # type: ignore[union-attr]
            reference = advance_reference(reference, elapsed)
        inputs = ControlInputs(
            *reference,
            column([o.x for o in odoms]),  # type: ignore[union-attr]
            column([o.y for o in odoms]),  # type: ignore[union-attr]
            column([o.theta for o in odoms]),  # type: ignore[union-attr]
            column([o.v for o in odoms]),  # type: ignore[union-attr]
            column([o.omega for o in odoms]),  # type: ignore[union-attr]
        )
        output = self.law.step(inputs, rows=self.law.indices(ready))
        self._send(ready, output.linear_accel, output.angular_accel)
        return len(ready) + len(braking)

    def _brake(self, robots: list[str]) -> None:
        """Command a stop within the box to robots whose reference is stale."""
        odoms = [self.tracks[rid].pending for rid in robots]
        a, beta = braking_command(
            np.array([o.v for o in odoms]),  # type: ignore[union-attr]
            np.array([o.omega for o in odoms]),  # type: ignore[union-attr]
            a_max=self.params.a_max,
            beta_max=self.params.beta_max,
            dt=self.params.dt,
        )
        for rid in robots:
            track = self.tracks[rid]
            if not track.braking:
                track.braking = True
                log.warning("robot %s: reference stale or missing, braking", rid)
        self._send(robots, a, beta)

    def _send(self, robots: list[str], linear_accel: np.ndarray, angular_accel: np.ndarray) -> None:
        """Answer each robot's pending odometry with its command (same seq and stamp), and remember it."""
        for j, rid in enumerate(robots):
            track = self.tracks[rid]
            odometry = track.pending
            assert odometry is not None
            payload = self._encoder.encode(
                AccelerationCommand(
                    robot_id=rid,
                    seq=odometry.seq,
                    stamp=odometry.stamp,
                    linear_accel=float(linear_accel[j]),
                    angular_accel=float(angular_accel[j]),
                )
            )
            self.publishers[rid].put(payload)
            track.last_seq, track.last_command, track.pending = odometry.seq, payload, None
            track.commands += 1
        self._pending.difference_update(robots)
        self.counters.count_sent(len(robots))

    def expire(self) -> None:
        """Forget robots whose odometry stopped: they left, or their link is down."""
        if self.clock == "lockstep":
            return  # a lockstep fleet waits for its slowest member; nobody times out
        now = time.monotonic()
        for rid, track in self.tracks.items():
            if track.active and now - track.last_odometry_at > self.odometry_timeout:
                track.active, track.pending, track.last_seq, track.last_command = False, None, -1, None
                self._pending.discard(rid)
                self.law.remove(rid)
                log.warning("robot %s left: no odometry for %.2f s", rid, self.odometry_timeout)

    def run(self) -> None:
        last_expiry = time.monotonic()
        while not self.stop.is_set():
            # Lockstep gathers a whole burst into one pass (throughput); real time answers what has
            # come at once (latency: p50 of a 10-robot fleet 3.6-3.9 ms against 4.6-4.9 ms lingering).
            linger = LINGER_S if self.clock == "lockstep" else 0.0
            items = drain(self.odometry.queue, timeout=0.05, linger=linger)
            if items:
                self.receive(items)  # type: ignore[arg-type]
                self.compute()
            if time.monotonic() - last_expiry > 0.05:
                self.expire()
                last_expiry = time.monotonic()
