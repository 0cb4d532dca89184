"""A real-time loop under overload: answer the newest step, drop what is stale, and say so.

When a pass takes longer than a period (a large fleet on few cores, a busy
machine), a loop that answered everything queued, or ran every period in
turn, would fall further behind with each pass: its answers would answer ever
older steps until the timeouts refused them all (docs/reliability.md,
*Overload*). Instead every real-time loop keeps the present:

* ``newest_batches``: of the batches queued since the last pass, each
  sender's newest of a kind is kept and the older ones are dropped (a batch
  holds every robot of its sender, so a newer one supersedes it whole);
* ``periods_behind``: a periodic loop that wakes late skips the periods that
  are over instead of running them back to back (the robot-sim advances its
  robots through them, the planner publishes the present step);
* ``Pace``: what the health answer says about it, the rate the loop kept over
  a window against its period's, and the periods dropped;
* ``BoundedQueue``: an observer that must keep every message it can (the
  recorder) queues at most a bound of bytes, the oldest dropped beyond it.

No Zenoh and no clock here: the times are passed in.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Collection, Sequence
from typing import Any

import numpy as np

from ...schemas.health import Pacing
from .fleet_step import FleetStep

PACE_WINDOW_S = 2.0
"""The window of the effective rate and of the recent drops (``Pace``): long enough to average a few
slow passes, short enough that a fleet that recovers says so within seconds."""

_PACE_CAPACITY = 4096
"""Passes remembered (a ring): a loop that passes faster than 2,048 a second has its rate taken over them."""

Entry = tuple[Any, Any]
"""A queued entry, as ``runtime.inbox.gather`` returns it: (its topic or receive time, its message)."""


def newest_batches(
    entries: Sequence[Entry], *, kinds: Collection[str] | None = None
) -> tuple[list[Entry], list[FleetStep]]:
    """The queued ``entries`` to answer, in their order, and the batches dropped as superseded.

    Of the columnar batches (a ``FleetStep`` with a sender) of one kind from
    one sender with one robot set, only the last queued is
    kept: Zenoh delivers a publisher's puts in order, so it is the newest, and
    it holds a newer message of every robot of the older ones. Anything else
    (a robot's own messages, each robot's newest kept by the logic) is kept.
    ``kinds``: only batches of these kinds are superseded (None: any). The
    controller supersedes odometry only: a reference batch is what pairs a
    later odometry (one-sided, by stamp), so dropping one changes the command
    of a step it does answer, and taking one costs a look-up, not a law.
    """
    last: dict[tuple[str, str, bytes], int] = {}
    batches = 0
    for i, (_, step) in enumerate(entries):
        if type(step) is FleetStep and step.sender and (kinds is None or step.kind.kind in kinds):
            last[(step.kind.kind, step.sender, step.ids_key)] = i
            batches += 1
    if batches == len(last):
        return list(entries), []
    kept: list[Entry] = []
    dropped: list[FleetStep] = []
    for i, entry in enumerate(entries):
        step = entry[1]
        key = (step.kind.kind, step.sender, step.ids_key) if type(step) is FleetStep and step.sender else None
        if key is not None and key in last and last[key] != i:
            dropped.append(step)
        else:
            kept.append(entry)
    return kept, dropped


def periods_behind(next_due: float, now: float, period: float) -> int:
    """Periods entirely over at ``now`` after the one due at ``next_due`` (0 when on time): those a late
    periodic loop skips. A wake-up a little late (within its period) skips nothing."""
    if now <= next_due:
        return 0
    return math.floor((now - next_due) / period)


class Pace:
    """The passes of a real-time loop of ``rate_hz``: the rate it kept over the last ``window_s``, and the
    periods it dropped (``ran(now, dropped=n)``: a pass at monotonic ``now`` that dropped ``n`` before it)."""

    def __init__(self, rate_hz: float, *, window_s: float = PACE_WINDOW_S, capacity: int = _PACE_CAPACITY) -> None:
        self.rate_hz = rate_hz
        self.window_s = window_s
        self.dropped = 0
        # The last ``capacity`` passes, in rings allocated once: a pace's memory is the same from its first
        # pass to its millionth (a deque of tuples grew by a tuple a pass until full, and looked like a leak).
        self._at = np.zeros(capacity)
        self._dropped_at = np.zeros(capacity, dtype=np.int64)
        self._count = 0
        self._first: float | None = None

    def ran(self, now: float, *, dropped: int = 0) -> None:
        if self._first is None:
            self._first = now
        self.dropped += dropped
        i = self._count % len(self._at)
        self._at[i], self._dropped_at[i] = now, dropped
        self._count += 1

    def pacing(self, now: float) -> Pacing:
        """The pace at monotonic ``now`` (a loop that stopped passing has its rate fall to 0 over a window)."""
        held = min(self._count, len(self._at))
        at, dropped = self._at[:held], self._dropped_at[:held]
        recent = at > now - self.window_s
        count = int(np.count_nonzero(recent))
        dropped_recent = int(dropped[recent].sum())
        oldest = float(at[recent].min()) if count else now
        span = self.window_s
        if self._first is not None:
            span = min(span, now - self._first + 1.0 / self.rate_hz)  # a young loop: its first pass, a period
        if count == len(self._at):
            span = min(span, now - oldest)  # the ring holds less than the window
        effective = count / span if span > 0 else 0.0
        return Pacing(
            rate_hz=self.rate_hz,
            effective_hz=round(effective, 2),
            window_s=self.window_s,
            dropped=self.dropped,
            dropped_recent=dropped_recent,
            overloaded=dropped_recent > 0,
        )


class BoundedQueue:
    """A queue of payloads that holds at most ``bound`` bytes: putting one that would pass the bound drops the
    oldest first (counted in ``dropped``), so a consumer starved of CPU falls behind by at most ``bound`` bytes
    and, when it runs again, goes on from the recent past rather than from ever further back.

    Safe to put from any thread (Zenoh's callbacks) and to take from another (the loop). ``size_of`` tells an
    item's bytes.
    """

    def __init__(self, bound: int, size_of: Callable[[Any], int]) -> None:
        if bound <= 0:
            raise ValueError(f"a queue bound must be > 0 bytes, got {bound}")
        self.bound = bound
        self._size_of = size_of
        self._items: deque[Any] = deque()
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)
        self.queued_bytes = 0
        self.dropped = 0

    def put(self, item: Any) -> None:
        size = self._size_of(item)
        with self._lock:
            while self._items and self.queued_bytes + size > self.bound:
                self.queued_bytes -= self._size_of(self._items.popleft())
                self.dropped += 1
            self._items.append(item)
            self.queued_bytes += size
            self._ready.notify()

    def take(self, *, timeout: float, most: int, most_bytes: int | None = None) -> list[Any]:
        """Up to ``most`` items, oldest first, and none more once ``most_bytes`` are taken (so the last may
        pass it), waiting up to ``timeout`` s for the first (0: not at all)."""
        with self._lock:
            if not self._items and timeout > 0:
                self._ready.wait(timeout)
            taken: list[Any] = []
            size = 0
            while self._items and len(taken) < most and (most_bytes is None or not taken or size < most_bytes):
                item = self._items.popleft()
                taken.append(item)
                size += self._size_of(item)
            self.queued_bytes -= size
            return taken

    def qsize(self) -> int:
        return len(self._items)

    def empty(self) -> bool:
        return not self._items
