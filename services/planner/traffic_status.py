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
        sections = self.sections_of([row for row in rows if leader[row] >= 0])
        for row in rows:
            rid = self.ids[row]
            hold = self.hold_of(row, group_of.get(row, []), sections.get(row, []))
            if hold is None:
                self.holds.pop(rid, None)
            else:
                self.holds[rid] = hold
        return rows

    def hold_of(self, row: int, deadlock: Sequence[int], section: list[tuple[float, float]]) -> TrafficHold | None:
        """Robot ``row``'s hold now, on the clock's latest step (None: it waits for no one)."""
        yields = self.clock.yields
        leader = int(yields.waits_for[row])
        if leader < 0:
            return None
        reason = f"waiting for {self.ids[leader]}"
        if yields.deadlocked[row]:
            reason = f"deadlock: {reason}"
        return TrafficHold(waits_for=self.ids[leader], reason=reason,
                           deadlock=[self.ids[r] for r in deadlock[:MAX_DEADLOCK_ROBOTS]], section=section)  # fmt: skip

    def sections_of(self, rows: list[int]) -> dict[int, list[tuple[float, float]]]:
        """Points along each waiting robot's path (of ``rows``) from where it stops (or is, when it stops
        before that) to where the section it waits for ends: at most ``MAX_SECTION_POINTS``, evenly spaced
        in path time; one lookup of the paths for them all (a search can change many holds at once)."""
        yields = self.clock.yields
        picked = np.array([row for row in rows if np.isfinite(yields.section_to[row])], dtype=np.intp)
        if len(picked) == 0:
            return {}
        end = yields.section_to[picked]
        now = self.clock.path_time(max(self.clock.k, 0))[picked]
        start = np.minimum(np.maximum(now, yields.section_from[picked] - SAMPLE_S), end)  # one sample short
        count = np.clip(np.rint((end - start) / SAMPLE_S).astype(np.int64) + 1, 2, MAX_SECTION_POINTS)
        share = np.minimum(np.arange(MAX_SECTION_POINTS)[:, None] / (count - 1), 1.0)  # past its count: its end
        at = self.paths.at(start + share * (end - start), picked)
        x, y = at.x.T.tolist(), at.y.T.tolist()
        return {
            int(row): list(zip(x[j][:n], y[j][:n], strict=True))
            for j, (row, n) in enumerate(zip(picked.tolist(), count.tolist(), strict=True))
        }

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
