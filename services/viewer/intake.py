"""What the viewer keeps of what arrived: the newest payload of each key, decoded only when a frame needs it.

``put`` stores (receive time, payload) under its key; a key's newer payload
replaces the one not yet looked at. The node puts what its subscribers'
rings hold at each frame (``node.py``), and tests put payloads directly;
``put`` may be called from any thread. At each frame ``drain``
decodes and validates the newest payload of each key (``runtime.inbox``,
the services' decoders, rejections counted as theirs are) and hands it to
the logic: a columnar batch as its step (``ViewerLogic.take_columns``:
numpy picks the fleet's robots, no message per robot is made), a robot's
own message as a message (``ViewerLogic.take``). So the viewer decodes at the viewing rate,
not the fleet's: a 1,000-robot fleet at 50 Hz sends 150 batches a second, of
which a 10 Hz view decodes 30. Statuses are the exception: every change of a
robot's safety state is a line of the Log panel, so every status is kept, in
the order received (a robot sends one on each change and once a second),
and decoded at the frame too.
"""

from __future__ import annotations

import threading
from collections.abc import Collection
from typing import Any

import numpy as np

from ...schemas.columnar import join_ids
from ...schemas.topics import BATCH_TOPICS, STATUS, TOPICS, parse_batch_key, parse_key
from ..runtime.counters import Counters
from ..runtime.fleet_step import FleetStep
from ..runtime.inbox import BatchInbox, Inbox
from .logic import ViewerLogic


class Intake:
    """The newest payload of every key of a fleet, decoded into ``logic`` on ``drain``."""

    def __init__(self, logic: ViewerLogic, counters: Counters, robots: Collection[str]) -> None:
        self.logic = logic
        self.counters = counters
        fleet = frozenset(robots)  # a set: each item of a 1,000-robot batch is looked up in it
        self._fleet = fleet
        # A robot's row in the logic's columns.
        self._index = {rid: view.index for rid, view in logic.robots.items() if rid in fleet}
        self._places: dict[bytes, tuple[np.ndarray, np.ndarray, bool]] = {}
        self._inboxes = {t: Inbox[Any](t, counters, accept=fleet) for t in TOPICS}
        self._batch_inboxes = {t: BatchInbox(t, self._inboxes[t.item], fleet_robots=fleet) for t in BATCH_TOPICS}
        self._lock = threading.Lock()  # Zenoh calls put from several threads; drain swaps the dict under it
        self._latest: dict[str, tuple[int, bytes]] = {}
        self._statuses: list[tuple[str, int, bytes]] = []  # every status payload since the last drain
        self.replaced = 0
        """Payloads that a newer one on the same key replaced before any frame looked at them."""

    def put(self, key: str, payload: bytes, receive_ns: int) -> None:
        """A per-robot or batch payload received (from a Zenoh callback's thread)."""
        parsed = parse_key(key)
        if parsed is not None and parsed[2] is STATUS:
            with self._lock:
                self._statuses.append((key, receive_ns, payload))
            return
        with self._lock:
            if key in self._latest:
                self.replaced += 1
            self._latest[key] = (receive_ns, payload)

    def _take_batch(self, kind: str, step: FleetStep) -> int:
        """Hand a decoded batch to the logic, counted; the robot messages taken. Its robots are picked with
        numpy (no message per robot)."""
        self.counters.count_received(len(step))
        known, at, repeats = self._known_places(step)
        if len(known) < len(step):
            strangers = sorted(set(step.robot_ids) - self._fleet)
            self.counters.reject("unknown_robot", f"batch from {step.sender}: robots {strangers[:5]!r}")
            ids = tuple(step.robot_ids[i] for i in known.tolist())
            step = step.take(known, ids, join_ids(ids))
        self.logic.take_columns(kind, at, step, repeats=repeats)
        return len(at)

    def _known_places(self, columns: FleetStep) -> tuple[np.ndarray, np.ndarray, bool]:
        """The positions in ``columns`` of the fleet's robots, those robots' indices in the fleet, and whether
        a robot is there more than once; remembered by id list (a sender repeats it)."""
        places = self._places.get(columns.ids_key)
        if places is None:
            index = self._index
            known = [i for i, rid in enumerate(columns.robot_ids) if rid in index]
            rows = [index[columns.robot_ids[i]] for i in known]
            places = (np.array(known, dtype=np.intp), np.array(rows, dtype=np.intp), len(set(rows)) < len(rows))
            if len(self._places) >= 64:
                self._places.clear()
            self._places[columns.ids_key] = places
        return places

    def drain(self) -> int:
        """Decode the newest payload of each key into the logic; the robot messages taken."""
        with self._lock:
            latest, self._latest = self._latest, {}
            statuses, self._statuses = self._statuses, []
        taken = 0
        for key, receive_ns, payload in statuses:
            self.counters.count_received()
            message = self._inboxes[STATUS].decode(key, payload)
            if message is not None:
                self.logic.take(STATUS.kind, (message,), batched=False, receive_ns=receive_ns)
        for key, (receive_ns, payload) in latest.items():
            parsed = parse_key(key)
            if parsed is not None:
                self.counters.count_received()
                message = self._inboxes[parsed[2]].decode(key, payload)
                if message is not None:
                    self.logic.take(parsed[2].kind, (message,), batched=False, receive_ns=receive_ns)
                    taken += 1
                continue
            parsed_batch = parse_batch_key(key)
            if parsed_batch is None:
                continue  # not a key of the fleet's kinds: the recorder keeps those, there is nothing to show
            batch = self._batch_inboxes[parsed_batch[2]].decode(key, payload)
            if batch is None:
                self.counters.count_received()
                continue
            taken += self._take_batch(parsed_batch[2].kind, batch)
        return taken
