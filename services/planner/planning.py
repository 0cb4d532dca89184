"""The planner's missions in real time, planned in a thread of their own a few steps ahead of the loop.

Given in the loop, a mission waited for the loop's next step (up to a period)
and then for every plan made before its own at that step: a goto from a
moving reference is a few milliseconds of planning, and 100 of them a second
queued the replies behind each other and held up the references.

Here a mission that passed its checks is planned at once, from the reference
state of a step the loop has not computed yet: ``ahead`` steps after the
latest one it has (``PlannerLogic.last_step``). A robot's reference up to
that step is the one it had (its path is a function of time), so the plan
starts where the reference will be, and the reference stays continuous. The
plan is made with no lock held; it is installed under the loop's lock, and
only if the loop has still not reached its first step. A plan that took
longer (a busy machine) is made again from a later step, so that the loop
never computes a step whose mission is half in effect; and the steps ahead
follow the time plans take (``ahead_for``: twice the slowest of the last
few), so that a busy machine makes each plan once, a little later, rather
than each plan many times; never more steps ahead than half the traffic
clock keeps (``max_ahead``), whose loop would otherwise replay it from step 0.
Installed missions go to the replier (``replies.py``), which makes them
durable before it answers.

Lockstep does not use this: there a mission takes effect at the step of the
odometry burst it came with, so that a run is the same on every machine.
"""

from __future__ import annotations

import logging
import math
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence

import zenoh

from ...schemas.missions import MissionReply
from .missions import Pending, PlannerMissions
from .replies import Answers, Replier

log = logging.getLogger("zentrack.planner")

AHEAD_S = 0.06
"""s: a mission takes effect this far after the latest step computed (at least ``MIN_AHEAD`` steps): time
for its planning, a few milliseconds, with room for a busy machine."""
MIN_AHEAD = 2
ATTEMPTS = 6
"""Plans of one mission made from ever later steps before it is refused (each doubles the steps ahead)."""
SWITCH_INTERVAL_S = 0.001
"""s: how long a thread holding the interpreter keeps it while another waits (Python's default is 5 ms): a
planner planning in its thread hands it to its reference loop and to Zenoh's callbacks within 1 ms."""
RECENT = 8
"""Plans whose time sets the steps ahead of the next."""


def steps_ahead(dt: float) -> int:
    """How many steps after the latest computed one a mission takes effect at, at control period ``dt``."""
    return max(MIN_AHEAD, math.ceil(AHEAD_S / dt - 1e-9))


def ahead_for(recent_s: Sequence[float], dt: float) -> int:
    """Steps ahead for the next plan: ``steps_ahead``, or more when recent plans took longer than half of
    that (twice the slowest of them, in steps, plus one: the loop may be computing a step as it starts)."""
    slowest = max(recent_s, default=0.0)
    return max(steps_ahead(dt), math.ceil(2.0 * slowest / dt) + 1)


class MissionPlanner:
    """The thread that plans each mission ahead of the reference loop and installs it under ``lock``."""

    def __init__(
        self,
        missions: PlannerMissions,
        lock: threading.Lock,
        last_step: Callable[[], int],
        dt: float,
        replier: Replier,
        journaled: bool,
        max_ahead: int | None = None,
    ) -> None:
        self.missions, self.lock, self.last_step, self.dt = missions, lock, last_step, dt
        self.max_ahead = max_ahead if max_ahead is not None else sys.maxsize
        """The most steps ahead of the loop a mission is planned from: a traffic clock keeps the last
        ``history`` steps, and one run further ahead of the loop than that would make the loop's next step
        replay the clock from step 0 (seconds, on a busy machine, of every robot's references late)."""
        self.recent_s: deque[float] = deque(maxlen=RECENT)
        """How long (wall time) the last plans took, start of planning to install."""
        self.replier, self.journaled = replier, journaled
        self.replanned = 0
        """Plans made again from a later step because the loop reached the first one meanwhile."""
        self._queue: queue.SimpleQueue[Pending | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="mission-planning", daemon=True)
        self._thread.start()

    def put(self, pending: Pending) -> None:
        self._queue.put(pending)

    def close(self, timeout: float = 5.0) -> None:
        """Plan what is queued, then stop."""
        self._queue.put(None)
        self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            pending = self._queue.get()
            if pending is None:
                return
            try:
                self.replier.put(self._plan(pending))
            except Exception as exc:  # a mission must never take the planner down: its sender hears nothing
                log.warning("mission for row %d not planned: %s", pending.row, exc)

    def _plan(self, pending: Pending) -> Answers:
        """Plan and install ``pending`` (or refuse it): what the replier journals, answers and publishes."""
        missions = self.missions
        assert isinstance(pending.handle, zenoh.Query)
        ahead = min(ahead_for(self.recent_s, self.dt), self.max_ahead)
        for _ in range(ATTEMPTS):
            began = time.monotonic()
            with self.lock:  # the paths' lookup tables (and the traffic clock) are the loop's: under its lock
                given = self.last_step() + ahead
                start = missions.start(pending, given)
            plan = missions.plan(pending, start)
            answers = Answers(given)
            if isinstance(plan, MissionReply):  # refused (counted): nothing to install
                answers.replies.append((pending.handle, plan))
                return answers
            with self.lock:
                self.recent_s.append(time.monotonic() - began)
                if self.last_step() < start.step:
                    reply, changed = missions.install(pending, given, start, plan)
                    answers.statuses += changed
                    if self.journaled:
                        answers.entries.append(missions.entry_of(reply))
                    answers.replies.append((pending.handle, reply))
                    return answers
            self.replanned += 1
            ahead = min(max(2 * ahead, ahead_for(self.recent_s, self.dt)), self.max_ahead)
        robot_id = missions.book.ids[pending.row]
        answers = Answers(self.last_step())
        refusal = missions.refuse(robot_id, "unplannable", f"planning fell behind the loop {ATTEMPTS} times")
        answers.replies.append((pending.handle, refusal))
        return answers
