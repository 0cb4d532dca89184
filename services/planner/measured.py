"""The odometry the planner's measured discs take (docs/traffic.md, *Measured discs*, T4), at a bounded cost.

* Lockstep: the planner answers the odometry it hears, and ``PlannerLogic.answer`` hands every entry of the
  period before a search to the clock. A shard's planner hears only its own robot-sims' batches there, so
  it also hears every other sender's here: only the entries of those periods are kept (one decode a batch,
  a mask, and 1 in ``check_every`` batches queued).
* Real time: every sender's newest odometry batch, and the newest odometry on each robot's own key of the
  robots that speak it (outside and ROS 2 robots; every robot on the per-robot wire), is kept as it came,
  undecoded: a Zenoh callback only swaps a reference. The loop decodes what is kept once a search
  (``take``): per search at most one batch per sender and one message per such robot, whatever the rate.
"""

from __future__ import annotations

import queue

import msgspec
import numpy as np
import zenoh

from ...schemas.columnar import ODOMETRY_COLUMNS
from ...schemas.messages import Odometry
from ...schemas.topics import ODOMETRY, ODOMETRY_BATCH, parse_batch_key
from ..runtime import columnar
from ..runtime.columnar import ColumnarError
from ..runtime.fleet_step import FleetStep, of_messages
from .logic import PlannerLogic


class MeasuredFeed:
    """Subscriptions of a planner for the measured discs, and what they hold until the loop takes it."""

    def __init__(self, session: zenoh.Session, logic: PlannerLogic, fleet: str, *, lockstep: bool,
                 per_robot: list[str], senders: list[str] | None = None) -> None:  # fmt: skip
        self.logic = logic
        self.lockstep = lockstep
        self._decoder = msgspec.json.Decoder(Odometry)
        self._queued: queue.SimpleQueue[FleetStep] = queue.SimpleQueue()
        self._batches: dict[str, bytes] = {}
        self._messages: dict[str, bytes] = {}
        self.refused = 0
        # Lockstep takes every robot-sim's batches (the search must see what ``simulate --fleet`` sees); real
        # time only ``senders``' when given: a shard's planner then measures its own shard's robots, and no
        # other shard's odometry crosses to its host (docs/scaling.md).
        keys = [ODOMETRY_BATCH.all_senders(fleet)] if lockstep else ODOMETRY_BATCH.keys_from(fleet, senders)
        self.subscribers = [session.declare_subscriber(key, self._batch) for key in keys]
        self._per_robot = frozenset(ODOMETRY.key(fleet, rid) for rid in per_robot)
        if not lockstep and per_robot:
            # One subscriber for all: a declaration per robot is a resource every received sample pays for
            # (runtime/transport.py, KeyPublisher).
            self.subscribers.append(session.declare_subscriber(ODOMETRY.all_robots(fleet), self._message))

    def _batch(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if not self.lockstep:
            self._batches[key] = sample.payload.to_bytes()  # the newest of each sender, undecoded
            return
        step = self._decode(key, sample.payload.to_bytes())
        clock = self.logic.traffic
        if step is None or clock is None:
            return
        ce = clock.config.check_every
        due = step.seq % ce == ce - 1
        if due.any():
            self._queued.put(step if due.all() else step.take(due))

    def _message(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key in self._per_robot:
            self._messages[key] = sample.payload.to_bytes()

    def _decode(self, key: str, payload: bytes) -> FleetStep | None:
        parsed = parse_batch_key(key)
        try:
            return None if parsed is None else columnar.decode_from(ODOMETRY_COLUMNS, parsed[1], payload)
        except ColumnarError:
            self.refused += 1  # the answering path counts refusals; here they are only left out
            return None

    def take(self) -> None:
        """Hand what came since the last call to the clock (the loop's thread: the clock is its own)."""
        steps: list[FleetStep] = []
        while True:
            try:
                steps.append(self._queued.get_nowait())
            except queue.Empty:
                break
        if not self.lockstep:
            batches, self._batches = self._batches, {}
            messages, self._messages = self._messages, {}
            steps += [s for s in (self._decode(k, p) for k, p in batches.items()) if s is not None]
            odometry = []
            for payload in messages.values():
                try:
                    odometry.append(self._decoder.decode(payload))
                except (msgspec.ValidationError, msgspec.DecodeError):
                    self.refused += 1
            if odometry:
                steps.append(of_messages(ODOMETRY_COLUMNS, odometry))
        row = self.logic.row
        for step in steps:
            rows = np.fromiter((row.get(rid, -1) for rid in step.robot_ids), dtype=np.intp, count=len(step))
            known = rows >= 0  # a robot outside the fleet: the answering path counts it
            if not known.all():
                step, rows = step.take(known), rows[known]
            self.logic.observe(rows, step, lockstep=self.lockstep)
