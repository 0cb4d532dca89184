"""Receiving messages: decode and validate in the Zenoh callback, queue for the loop, hand it ``FleetStep``s.

The two edges of the wire are here, and only here: ``Inbox`` decodes a
robot's own JSON message (what a robot of another make speaks,
docs/protocol.md), ``BatchInbox`` a columnar batch (schemas/columnar.py).
``drain`` hands the loop what came as ``FleetStep``s (runtime/fleet_step.py),
one per batch and one per run of per-robot messages of a kind, so that no
service's logic knows the wire. A service's loop never sees a payload that
failed to decode: the callback rejects it, counts it by reason and logs it
without flooding the log.
"""

from __future__ import annotations

import logging
import queue
from collections.abc import Callable, Collection
from dataclasses import dataclass
from itertools import groupby
from typing import Any, Generic, TypeVar

import msgspec
import numpy as np
import zenoh

from ...schemas.columnar import COLUMNAR_KINDS, ColumnarError, join_ids
from ...schemas.topics import COMMAND, ODOMETRY, REFERENCE, BatchTopic, Topic, parse_batch_key, parse_key
from . import columnar
from .counters import Counters, classify_rejection
from .fleet_step import FleetStep, of_messages

T = TypeVar("T", bound=msgspec.Struct)

log = logging.getLogger("zentrack")


class Inbox(Generic[T]):
    """Typed messages of one topic from every robot of a fleet, queued for a service loop."""

    def __init__(
        self,
        topic: Topic,
        counters: Counters,
        *,
        accept: Collection[str] | Callable[[str], bool] | None = None,
        sink: queue.SimpleQueue[tuple[Topic | BatchTopic, Any]] | None = None,
    ) -> None:
        self.topic = topic
        self.counters = counters
        self._decoder: msgspec.json.Decoder[T] = msgspec.json.Decoder(topic.schema)
        self._accept = accept
        self.queue: queue.SimpleQueue[tuple[Topic | BatchTopic, Any]] = queue.SimpleQueue() if sink is None else sink

    def accepts(self, robot_id: str) -> bool:
        if self._accept is None:
            return True
        if callable(self._accept):
            return self._accept(robot_id)
        return robot_id in self._accept

    def decode(self, key: str, payload: bytes) -> T | None:
        """The message of ``payload`` on ``key``, or None after counting why not."""
        parsed = parse_key(key)
        if parsed is None or parsed[2] is not self.topic:
            self.counters.reject("bad_key", f"{key}")
            return None
        robot_id = parsed[1]
        try:
            message = self._decoder.decode(payload)
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            self.counters.reject(classify_rejection(payload, exc), f"{key}: {exc}")
            return None
        if getattr(message, "robot_id", robot_id) != robot_id:
            self.counters.reject("key_mismatch", f"{key}: robot_id {getattr(message, 'robot_id', '?')!r}")
            return None
        if not self.accepts(robot_id):
            self.counters.reject("unknown_robot", f"{key}: robot {robot_id!r} is not served here")
            return None
        return message

    def callback(self, sample: zenoh.Sample) -> None:
        self.counters.count_received()
        message = self.decode(str(sample.key_expr), sample.payload.to_bytes())
        if message is not None:
            self.queue.put((self.topic, message))


class BatchInbox:
    """The columnar batches of one kind from every sender of a fleet, queued into an ``Inbox``'s queue as
    ``FleetStep``s.

    A batch is refused whole (counted by reason, as a per-robot payload) when
    it does not decode or its key's sender is not its ``sender``; once it
    decodes, every entry is valid. Entries for robots that the fleet has but
    this service does not serve (another shard's) are skipped silently;
    entries for robots outside the fleet are counted as ``unknown_robot``.
    """

    def __init__(self, topic: BatchTopic, items: Inbox[Any], *, fleet_robots: Collection[str]) -> None:
        self.topic = topic
        self.items = items
        self.counters = items.counters
        self._columnar = COLUMNAR_KINDS[topic.kind]
        self._fleet_robots = fleet_robots
        self._served: dict[bytes, _Served] = {}

    def decode(self, key: str, payload: bytes) -> FleetStep | None:
        """The batch of ``payload`` on ``key``, or None after counting why not."""
        parsed = parse_batch_key(key)
        if parsed is None or parsed[2] is not self.topic:
            self.counters.reject("bad_key", f"{key}")
            return None
        try:
            return columnar.decode_from(self._columnar, parsed[1], payload)
        except ColumnarError as exc:
            self.counters.reject(exc.reason, f"{key}: {exc}")
            return None

    def accepted(self, batch: FleetStep) -> FleetStep | None:
        """The entries of a batch for robots served here (None: none of them)."""
        served = self._served.get(batch.ids_key)
        if served is None:
            served = self._sort(batch.robot_ids)
            if len(self._served) >= _SERVED_CACHE:
                self._served.clear()  # a fleet has few senders: only garbage fills it
            self._served[batch.ids_key] = served
        for rid in served.unknown:
            self.counters.reject("unknown_robot", f"{self.topic.key('*', batch.sender)}: robot {rid!r}")
        if served.picked is None:
            return batch
        if len(served.ids) == 0:
            return None
        return batch.take(served.picked, served.ids, served.ids_key)

    def _sort(self, ids: tuple[str, ...]) -> _Served:
        accepts = self.items.accepts
        mine = np.fromiter((accepts(rid) for rid in ids), dtype=bool, count=len(ids))
        unknown = tuple(rid for rid in ids if rid not in self._fleet_robots and not accepts(rid))
        if mine.all():
            return _Served(None, ids, b"", unknown)
        kept = tuple(rid for rid, m in zip(ids, mine.tolist(), strict=True) if m)
        return _Served(np.flatnonzero(mine), kept, join_ids(kept), unknown)

    def take(self, sample: zenoh.Sample) -> FleetStep | None:
        """The entries served here of the batch in ``sample``, counted; None if it is refused (counted once)
        or has none served here."""
        batch = self.decode(str(sample.key_expr), sample.payload.to_bytes())
        if batch is None:
            self.counters.count_received()  # one refused message
            return None
        self.counters.count_received(len(batch))  # per robot, whatever the wire
        return self.accepted(batch)

    def callback(self, sample: zenoh.Sample) -> None:
        step = self.take(sample)
        if step is not None:
            # Queued whole: a loop waking on a batch takes all of it, never the part queued so far.
            self.items.queue.put((self.topic, step))


@dataclass(frozen=True)
class _Served:
    """Which entries of a columnar batch's robots a service takes: ``picked`` (None: all), their ids and
    ``ids_key``, and the ids outside the fleet (each counted ``unknown_robot`` every time)."""

    picked: np.ndarray | None
    ids: tuple[str, ...]
    ids_key: bytes
    unknown: tuple[str, ...]


_SERVED_CACHE = 64


LINGER_S = 0.001
"""How long a loop keeps collecting after a message, while more keep coming: a fleet's burst of
one message per robot then becomes one vectorised pass instead of hundreds of small ones, each
with the fixed cost of its numpy calls (measured: docs/performance.md, "Fleet over Zenoh")."""


def _size(entry: tuple[Any, Any]) -> int:
    """Messages in a queued entry: a batch's accepted entries are queued as one ``FleetStep``."""
    return len(entry[1]) if type(entry[1]) is FleetStep else 1


def steps_of(entries: list[tuple[Any, Any]]) -> list[FleetStep]:
    """The queued entries as steps, in order: a batch's ``FleetStep`` as it is, each run of per-robot messages
    of one kind as one (``fleet_step.of_messages``). A queued entry's first element is its topic, or anything
    else a node queues beside its message (the robot-sim's receive time); the steps' entries are in the order
    of the queued messages, so ``entry_sizes`` spreads those over them."""
    if all(type(message) is FleetStep for _, message in entries):  # batches only: the wire between services
        return [message for _, message in entries]
    steps: list[FleetStep] = []
    for kind, run in groupby((message for _, message in entries), key=_kind_of):
        if kind:
            steps.append(of_messages(COLUMNAR_KINDS[kind], list(run)))
        else:
            steps.extend(run)
    return steps


_KINDS: dict[type, str] = {topic.schema: topic.kind for topic in (ODOMETRY, REFERENCE, COMMAND)}


def _kind_of(message: Any) -> str:
    """A per-robot message's kind; "" for a step (a batch's), which stays one."""
    return "" if type(message) is FleetStep else _KINDS[type(message)]


def drain(
    inbox: queue.SimpleQueue[tuple[Any, Any]],
    *,
    timeout: float,
    linger: float = 0.0,
    expected: int | None = None,
) -> list[FleetStep]:
    """Everything queued, as steps (``steps_of``): waits up to ``timeout`` for the first entry, then takes the
    rest (``gather``)."""
    return steps_of(gather(inbox, timeout=timeout, linger=linger, expected=expected))


def gather(
    inbox: queue.SimpleQueue[tuple[Any, Any]],
    *,
    timeout: float,
    linger: float = 0.0,
    expected: int | None = None,
) -> list[tuple[Any, Any]]:
    """Every entry queued, as queued: waits up to ``timeout`` for the first, then takes the rest.

    With ``linger`` > 0 it goes on taking entries as long as each comes within
    ``linger`` seconds of the previous one (the end of a burst), unless
    ``expected`` messages are already in: a caller that knows the size of the
    burst does not wait for its end.
    """
    try:
        entries = [inbox.get(timeout=timeout)] if timeout > 0 else [inbox.get_nowait()]
    except queue.Empty:
        return []
    count = _size(entries[0])
    while True:
        try:
            entries.append(inbox.get_nowait())
            count += _size(entries[-1])
        except queue.Empty:
            if linger <= 0 or (expected is not None and count >= expected):
                return entries
            try:
                entries.append(inbox.get(timeout=linger))
                count += _size(entries[-1])
            except queue.Empty:
                return entries


def entry_sizes(entries: list[tuple[Any, Any]]) -> list[int]:
    """The messages in each entry: what spreads a value queued with each entry over its step's entries."""
    return [_size(entry) for entry in entries]
