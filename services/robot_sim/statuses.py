"""The robot-sim's statuses, put at a bounded rate: a change that comes to every robot at once must not hold
up the next tick.

A status is due on each change of a robot's state and once a second in each robot's own phase
(``RobotSimLogic.update_states``). When the whole fleet changes at once (its first commands, every robot
braking when the controller stalls), a tick put 10,000 statuses after its odometry: a few hundred ms on
two cores, so the next ticks came late, the controller heard no odometry for its timeout, every robot
left and braked, and that change of all of them was the next burst (measured at 10,000 robots at 50 Hz).
Here the statuses wait in an outbox and at most ``per_tick`` go out a tick, oldest first; a robot's newer
status replaces the one of it still waiting (in its place in the line): what goes out is each robot's
newest state, and nothing grows beyond one status a robot.
"""

from __future__ import annotations

from collections.abc import Iterable

from ...schemas.messages import RobotStatus

ALL_AT_ONCE = 100
"""Up to this many statuses a tick always go out in the tick that made them (a small fleet: at once)."""


def statuses_per_tick(robots: int, dt: float) -> int:
    """A tick's budget: twice the periodic statuses' rate (each robot once a second), and at least
    ``ALL_AT_ONCE``; a change of 10,000 robots at 50 Hz goes out over 25 ticks (0.5 s)."""
    return max(ALL_AT_ONCE, 2 * round(robots * dt))


class StatusOutbox:
    """Statuses waiting to be put, by robot row, at most ``per_tick`` a tick."""

    def __init__(self, per_tick: int) -> None:
        self.per_tick = per_tick
        self._waiting: dict[int, RobotStatus] = {}

    def add(self, statuses: Iterable[tuple[int, RobotStatus]]) -> None:
        for row, status in statuses:
            self._waiting[row] = status  # a robot already waiting keeps its place, with its newest status

    def due(self) -> list[tuple[int, RobotStatus]]:
        """This tick's statuses, oldest first; the rest wait for the next ticks."""
        if len(self._waiting) <= self.per_tick:
            due, self._waiting = list(self._waiting.items()), {}
            return due
        rows = list(self._waiting)[: self.per_tick]
        return [(row, self._waiting.pop(row)) for row in rows]

    def __len__(self) -> int:
        return len(self._waiting)
