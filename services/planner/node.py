"""The planner service: each robot's reference posture p_t, v_t, ω_t along its path.

Real time: every control period it publishes every robot's reference for the
coming step, stamped with Unix time (``LEAD_PERIODS`` ahead of it); the path's
time origin is the fleet's ``epoch``. Lockstep: it answers each odometry message with the reference at
that step (t = seq × dt), so the controller never waits on a clock.
"""

from __future__ import annotations

import logging
import time

import msgspec
import numpy as np
import zenoh

from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.messages import Odometry, ReferencePosture
from zentrack.schemas.settings import Clock, Wire
from zentrack.schemas.topics import ODOMETRY, ODOMETRY_BATCH, REFERENCE, REFERENCE_BATCH
from zentrack.services.core.reference_path import ReferencePaths, posture_at
from zentrack.services.runtime.inbox import LINGER_S, BatchInbox, Inbox, drain
from zentrack.services.runtime.service import Service, sleep_until
from zentrack.services.runtime.transport import declare_control_publisher

log = logging.getLogger("zentrack.planner")

LEAD_PERIODS = 0.5
"""Real time: the reference of step k (stamped epoch + k dt) goes out half a period early. It is then
at the controller when the robots' odometry of step k arrives (the controller uses it at its own stamp,
no extrapolation), and the planner's work does not compete with the odometry → command path at the tick."""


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
        wire: Wire = "batch",
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        self.wire = wire
        self.specs = list(fleet.robots)  # outside robots are planned for too
        self.ids = [s.id for s in self.specs]
        self.row = {rid: i for i, rid in enumerate(self.ids)}
        self.paths = ReferencePaths.from_specs(self.specs)
        self.dt = fleet.controller.dt
        self.epoch = time.time() if epoch is None else epoch
        self.published = np.zeros(len(self.ids), dtype=np.int64)
        self._encoder = msgspec.json.Encoder()
        self.publishers = [
            self.keep(declare_control_publisher(session, REFERENCE, REFERENCE.key(fleet.name, rid))) for rid in self.ids
        ]
        self.batch_publisher = self.keep(
            declare_control_publisher(session, REFERENCE_BATCH, REFERENCE_BATCH.key(fleet.name, name))
        )
        self.simulated = len(fleet.simulated)
        self.odometry: Inbox[Odometry] | None = None
        if clock == "lockstep":
            # Lockstep answers each odometry on the wire it came by (a batch with a batch).
            self.odometry = Inbox(ODOMETRY, self.counters, accept=self.row)
            batches = BatchInbox(ODOMETRY_BATCH, self.odometry, fleet_robots=self.row)
            self.keep(session.declare_subscriber(ODOMETRY.all_robots(fleet.name), self.odometry.callback))
            self.keep(session.declare_subscriber(ODOMETRY_BATCH.all_senders(fleet.name), batches.callback))

    def robot_states(self) -> dict[str, object]:
        return {
            rid: {"state": "planned", "references_published": int(self.published[i])} for i, rid in enumerate(self.ids)
        }

    def publish(self, rows: np.ndarray, t: np.ndarray, seq: np.ndarray, stamps: np.ndarray, *, wire: Wire) -> None:
        """Publish the references of robots ``rows`` at path times ``t``, in one batch or one put per robot."""
        subset = ReferencePaths(*(column[rows] for column in self.paths))
        ref = posture_at(subset, t)
        ids = self.ids
        # Built unchecked (bounds are checked on decode): the values come from the paths, and every receiver validates.
        messages = [
            ReferencePosture(robot_id=ids[row], seq=k, stamp=stamp, x=x, y=y, theta=theta, v=v, omega=omega)
            for row, k, stamp, x, y, theta, v, omega in zip(
                rows.tolist(), seq.tolist(), stamps.tolist(), ref.x.tolist(), ref.y.tolist(), ref.theta.tolist(),
                ref.v.tolist(), ref.omega.tolist(), strict=True,
            )
        ]  # fmt: skip
        if wire == "batch":
            self.batch_publisher.put(self._encoder.encode({"sender": self.name, "items": messages}))
        else:
            for row, message in zip(rows.tolist(), messages, strict=True):
                self.publishers[row].put(self._encoder.encode(message))
        self.published[rows] += 1
        self.counters.count_sent(len(rows))

    def run(self) -> None:
        if self.clock == "lockstep":
            self._run_lockstep()
        else:
            self._run_real_time()

    def _run_real_time(self) -> None:
        all_rows = np.arange(len(self.ids))
        lead = LEAD_PERIODS * self.dt
        k = max(0, int(np.ceil((time.time() + lead - self.epoch) / self.dt)))
        while sleep_until(self.epoch + k * self.dt - lead, self.stop):
            stamp = self.epoch + k * self.dt
            n = len(all_rows)
            self.publish(all_rows, np.full(n, k * self.dt), np.full(n, k), np.full(n, stamp), wire=self.wire)
            # Skip periods that are already over rather than bursting to catch up.
            k = max(k + 1, int((time.time() + lead - self.epoch) / self.dt) + 1)

    def _run_lockstep(self) -> None:
        assert self.odometry is not None
        while not self.stop.is_set():
            # A step's burst is one odometry per simulated robot: stop gathering once it is in.
            items = drain(self.odometry.queue, timeout=0.1, linger=LINGER_S, expected=self.simulated)
            if not items:
                continue
            # One reference per (robot, step) and wire, whatever number of copies arrived.
            for wire, topic in (("batch", ODOMETRY_BATCH), ("robot", ODOMETRY)):
                wanted = {(m.robot_id, m.seq): None for kind, m in items if kind is topic}
                if not wanted:
                    continue
                rows = np.array([self.row[rid] for rid, _ in wanted], dtype=np.intp)
                seq = np.array([s for _, s in wanted], dtype=np.int64)
                t = seq * self.dt
                self.publish(rows, t, seq, t, wire=wire)  # type: ignore[arg-type]
