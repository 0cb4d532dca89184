"""Per-robot events told in a log a person can read at 10,000 robots.

An event that comes to many robots at once (a fleet's robots joining, a
robot-sim's robots left when it dies, every robot braking when the planner
stalls) was one log line per robot: 10,000 lines that bury everything else.
Here the robots of one event are told in one line, with the count and the
first few ids::

    9,998 robots left: no odometry for 0.50 s (r0, r1, r2, r3, r4 and 9,993 more)

A handful of robots keeps a line each (``robot r7 left: ...``), told at
once, as before. Each kind of event has a budget of lines per ``interval``:
the first robots to meet it in an interval are told at once (one line each
up to ``SHOWN``, or one line for a pass's many); those after wait for the
interval's end and are told then in one line that counts them all, so a
fleet whose robots brake one pass after another cannot flood the log
either: at most ``SHOWN`` + 1 lines a kind and interval. ``flush(due_only=
True)``, called each pass, tells what waits once its interval is over;
``flush()`` tells everything (a service that stops). The per-robot detail
stays where it always was: in health and in the recording.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

SHOWN = 5
"""Ids named in a line; up to this many robots, a line each."""


@dataclass
class _Kind:
    level: int
    opened: float  # the start of this kind's interval
    told: int = 0  # robots told at once in it
    held: list[str] = field(default_factory=list)  # the first SHOWN robots held for its end
    count: int = 0  # robots held


class RobotEvents:
    """Tells ``what`` happened to robots within a budget of lines a kind and ``interval`` (see the module)."""

    def __init__(self, log: logging.Logger, *, interval: float = 1.0, clock: Callable[[], float] = time.monotonic):
        self.log = log
        self.interval = interval
        self.clock = clock
        self._kinds: dict[str, _Kind] = {}

    def tell(self, level: int, what: str, robot_ids: Sequence[str]) -> None:
        """``robot_ids`` met the event ``what``: ``"left: no odometry for 0.50 s"`` is told as ``robot r1 left:
        no odometry for 0.50 s``, ``": braking"`` as ``robot r1: braking``."""
        if not robot_ids:
            return
        now = self.clock()
        kind = self._kinds.get(what)
        if kind is None or now - kind.opened >= self.interval:
            if kind is not None:
                self._tell_held(what, kind)
            kind = self._kinds[what] = _Kind(level, opened=now)
        kind.level = max(kind.level, level)
        if not kind.count and (kind.told + len(robot_ids) <= SHOWN or kind.told == 0):
            self._emit(what, level, list(robot_ids[:SHOWN]), len(robot_ids))
            kind.told += len(robot_ids)
            return
        kind.held.extend(robot_ids[: SHOWN - len(kind.held)])
        kind.count += len(robot_ids)

    def flush(self, *, due_only: bool = False) -> None:
        """Tell the robots held: of every kind whose interval is over (of every kind, ``due_only`` False)."""
        now = self.clock()
        for what, kind in self._kinds.items():
            if kind.count and (not due_only or now - kind.opened >= self.interval):
                self._tell_held(what, kind)
                kind.opened, kind.told = now, SHOWN  # the held line used this interval's budget

    def _tell_held(self, what: str, kind: _Kind) -> None:
        if kind.count:
            self._emit(what, kind.level, kind.held, kind.count)
        kind.held, kind.count = [], 0

    def _emit(self, what: str, level: int, shown: list[str], count: int) -> None:
        told = what if what.startswith(":") else f" {what}"  # "robot r1 left: ...", "robot r1: braking"
        if count <= SHOWN:
            for robot_id in shown:
                self.log.log(level, "robot %s%s", robot_id, told)
            return
        self.log.log(level, "%s robots%s (%s and %s more)", f"{count:,}", told, ", ".join(shown),
                     f"{count - len(shown):,}")  # fmt: skip
