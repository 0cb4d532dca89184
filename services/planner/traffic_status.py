"""What the planner tells of shared space on its robots' ``mission_state`` key (docs/traffic.md).

A robot that waits has a ``TrafficHold`` on its ``MissionStatus``: the robot it waits for, the robots
of its deadlock if it is in one, and points along its own path through the section it waits for, so
that a viewer and a recording can draw them. The planner puts a robot's status when its hold changes
(it starts waiting, waits for another robot, enters or leaves a deadlock, goes on), and once more as it
stops, with the time each robot was slowed (``traffic_wait_s``): the recording then holds every wait
and every deadlock, from when to when (``log report``). Every other status it puts or answers carries
the robot's hold too, so the newest status of a robot always says whether it waits.
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec
import numpy as np

from ...schemas.missions import MAX_DEADLOCK_ROBOTS, MAX_SECTION_POINTS, MissionStatus, TrafficHold
from ..core.paths import RobotPaths
from ..core.traffic import SAMPLE_S, TrafficClock


class TrafficStatuses:
    """The holds told so far for the served robots ``rows`` of a fleet of robots ``ids``, and how to tell
    the next ones. The loop calls ``changed``; any thread may call ``attach``."""

    def __init__(self, clock: TrafficClock, paths: RobotPaths, ids: Sequence[str], rows: np.ndarray, dt: float) -> None:
        self.clock, self.paths, self.ids, self.rows, self.dt = clock, paths, list(ids), rows, dt
        n = len(self.ids)
        self._leader = np.full(n, -1, dtype=np.intp)
        self._deadlocked = np.zeros(n, dtype=bool)
        self._seen: object = None
        self.holds: dict[str, TrafficHold] = {}
        """Each served robot's hold as last told (none: it does not wait)."""

    def changed(self) -> list[int]:
        """The served rows whose hold changed since the last call (their new holds are in ``holds``)."""
        yields = self.clock.yields
        if yields is self._seen:
            return []  # the holds change only at a search for shared sections
        self._seen = yields
        leader, deadlocked = yields.waits_for, yields.deadlocked
        moved = (leader[self.rows] != self._leader[self.rows]) | (deadlocked[self.rows] != self._deadlocked[self.rows])
        rows: list[int] = self.rows[moved].tolist()
        self._leader, self._deadlocked = leader.copy(), deadlocked.copy()
        group_of = {row: group for group in yields.deadlocks for row in group}
        for row in rows:
            hold = self.hold_of(row, group_of.get(row, []))
            if hold is None:
                self.holds.pop(self.ids[row], None)
            else:
                self.holds[self.ids[row]] = hold
        return rows

    def hold_of(self, row: int, deadlock: Sequence[int]) -> TrafficHold | None:
        """Robot ``row``'s hold now, on the clock's latest step (None: it waits for no one)."""
        yields = self.clock.yields
        leader = int(yields.waits_for[row])
        if leader < 0:
            return None
        reason = f"waiting for {self.ids[leader]}"
        if yields.deadlocked[row]:
            reason = f"deadlock: {reason}"
        return TrafficHold(
            waits_for=self.ids[leader], reason=reason,
            deadlock=[self.ids[r] for r in deadlock[:MAX_DEADLOCK_ROBOTS]], section=self.section_of(row),
        )  # fmt: skip

    def section_of(self, row: int) -> list[tuple[float, float]]:
        """Points along robot ``row``'s path from where it stops (or is, when it stops before that) to where
        the section it waits for ends: at most ``MAX_SECTION_POINTS``, evenly spaced in path time."""
        yields = self.clock.yields
        end = float(yields.section_to[row])
        if not np.isfinite(end):
            return []
        now = float(self.clock.path_time(max(self.clock.k, 0))[row])
        start = max(now, float(yields.section_from[row]) - SAMPLE_S)  # its stop point: one sample short
        count = int(min(MAX_SECTION_POINTS, max(2, round((end - start) / SAMPLE_S) + 1)))
        at = self.paths.at(np.linspace(start, max(end, start), count)[:, None], np.array([row]))
        return [(float(x), float(y)) for x, y in zip(at.x[:, 0].tolist(), at.y[:, 0].tolist(), strict=True)]

    def wait_s(self, row: int) -> float:
        """s robot ``row`` has run slowed (periods at a rate below 1)."""
        return float(self.clock.waited_steps[row]) * self.dt

    def attach(self, status: MissionStatus, row: int) -> MissionStatus:
        """``status`` with its robot's hold as last told and the time it has been slowed so far."""
        return msgspec.structs.replace(status, traffic=self.holds.get(status.robot_id),
                                       traffic_wait_s=self.wait_s(row))  # fmt: skip

    def slowed(self) -> list[int]:
        """The served rows shared space has slowed at all (what a planner's last statuses tell)."""
        rows: list[int] = self.rows[self.clock.waited_steps[self.rows] > 0].tolist()
        return rows
