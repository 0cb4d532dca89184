"""ROS 2 goals sent on to the fleet's planner as missions, from a thread of their own.

A mission is a ``get`` the planner holds to its next step (``ask_mission``),
up to a period and more: neither Zenoh's callback thread, which decoded the
goal, nor the adapter's control loop may wait for it. Goals go into a short
queue, and one worker sends them in the order they came (a later goal for a
robot replaces an earlier one, so the order matters) and logs and counts each
reply. A full queue refuses the goal (``busy``) rather than blocking.
"""

from __future__ import annotations

import logging
import queue
import re
import threading

import zenoh

from ...schemas.missions import Mission, mission_kind
from ..runtime.mission_client import ask_mission
from .goals import GoalCounts

log = logging.getLogger("zentrack.ros2_adapter")

MISSION_TIMEOUT_S = 3.0
"""How long a goal waits for the planner's reply before it is counted as ``no_planner``."""
_REASON = re.compile(r"([a-z_]{1,40}):")
"""A planner's refusal begins with its reason's name (docs/protocol.md, *Missions*): ``too_fast: ...``."""
QUEUE_SIZE = 32
"""Goals waiting to be sent; more than this in flight is a flood, refused as ``busy``."""


class MissionRelay:
    """Sends goals as missions on ``session`` for fleet ``fleet``; counts accepted and refused by reason."""

    def __init__(self, session: zenoh.Session, fleet: str, counts: GoalCounts, *,
                 timeout: float = MISSION_TIMEOUT_S) -> None:  # fmt: skip
        self.session = session
        self.fleet = fleet
        self.timeout = timeout
        self._queue: queue.Queue[tuple[str, str, Mission] | None] = queue.Queue(QUEUE_SIZE)
        self.counts = counts
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="ros2-goals", daemon=True)
        self._thread.start()

    def submit(self, robot: str, source: str, mission: Mission) -> None:
        """Queue ``mission`` for ``robot`` (from the ROS 2 key ``source``); never blocks."""
        try:
            self._queue.put_nowait((robot, source, mission))
        except queue.Full:
            self.counts.refuse(robot, source, "busy", f"{QUEUE_SIZE} goals already waiting for the planner")

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            robot, source, mission = item
            try:
                self._send(robot, source, mission)
            except Exception as exc:  # a closed session on the way out, or any other: never the thread's end
                self.counts.refuse(robot, source, "send_failed", f"{type(exc).__name__}: {exc}")

    def _send(self, robot: str, source: str, mission: Mission) -> None:
        kind = mission_kind(mission)
        reply = ask_mission(self.session, self.fleet, robot, mission, timeout=self.timeout)
        if reply is None:
            self.counts.refuse(robot, source, "no_planner", f"{kind}: no planner answered in {self.timeout:g} s")
            return
        if not reply.accepted:
            named = _REASON.match(reply.reason)
            self.counts.tally(named.group(1) if named else "refused")
            log.warning("robot %s: %s from %s refused by the planner: %s", robot, kind, source, reply.reason)
            return
        self.counts.accept()
        log.info("robot %s: %s from %s accepted as mission %s (step %d)", robot, kind, source, reply.mission,
                 reply.step)  # fmt: skip

    def close(self) -> None:
        """Let the goal being sent finish (at most its timeout), drop the rest."""
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        try:
            self._queue.put_nowait(None)
        except queue.Full:  # pragma: no cover - just emptied
            pass
        if self._thread is not None:
            self._thread.join(timeout=self.timeout + 1.0)
