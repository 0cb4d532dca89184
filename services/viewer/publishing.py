"""Goals published by Foxglove clients, taken off the WebSocket thread and sent to the planners as missions.

The server (``server.py``) hands every message a client publishes to
``GoalDesk.put`` on the SDK's own thread; ``put`` only queues it (a full
queue refuses it, ``busy``), so that thread never waits on Zenoh. The desk's
worker decodes each one (``goals.py``), asks the robot's planner
(``ask``: ``runtime.mission_client.ask_mission`` in the node), counts what
was taken and refused by reason, and logs a line naming the client, the
robot, the goal and the planner's reply; ``note`` hands the same line to
the viewer's Log channel.

The SDK's Python API names a client by id only; its own log says which
address registered and unregistered (``foxglove.websocket.server``: "Registered
client ADDR"). ``ClientAddresses`` follows those lines, so the goal's line
names the address when one client is connected, and every connected address
otherwise.
"""

from __future__ import annotations

import logging
import queue
import re
import threading
from collections import Counter
from collections.abc import Callable
from typing import NamedTuple

from ...schemas.health import ViewerGoals
from ...schemas.missions import Goto, MissionReply
from .goals import GoalRefusedError, decode_goal, goal_robot

log = logging.getLogger("zentrack.viewer")

GOAL_QUEUE = 64
"""Goals waiting for the worker: a person clicks a few a second at most; beyond this they are refused (busy)."""
SDK_SERVER_LOG = "foxglove.websocket.server"
_REGISTERED = re.compile(r"^(Registered|Unregistered) client (\S+)$")


class Published(NamedTuple):
    """One message a client published: who, on which of its channels (topic, encoding, schema), what."""

    client_id: int
    topic: str
    encoding: str
    schema_name: str
    data: bytes


Ask = Callable[[str, Goto], MissionReply | None]
"""``ask(robot, goto)``: the planner's reply, None when none answered."""
Note = Callable[[str, str, bool], None]
"""``note(robot, line, taken)``: a goal's line for the viewer's Log channel."""


class ClientAddresses(logging.Handler):
    """The addresses of the clients connected to the server, from the SDK's own log lines."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self._connected: list[str] = []
        self._lock_addresses = threading.Lock()

    def emit(self, record: logging.LogRecord) -> None:
        match = _REGISTERED.match(record.getMessage())
        if match is None:
            return
        with self._lock_addresses:
            if match.group(1) == "Registered":
                self._connected.append(match.group(2))
            elif match.group(2) in self._connected:
                self._connected.remove(match.group(2))

    def describe(self) -> str:
        """The client's address if one is connected, else every connected one ("one of ...")."""
        with self._lock_addresses:
            connected = list(self._connected)
        if len(connected) == 1:
            return connected[0]
        return "one of " + ", ".join(connected) if connected else "address unknown"

    def attach(self) -> None:
        sdk = logging.getLogger(SDK_SERVER_LOG)
        sdk.addHandler(self)
        if sdk.getEffectiveLevel() > logging.INFO:
            sdk.setLevel(logging.INFO)  # its registration lines are what tells the addresses

    def detach(self) -> None:
        logging.getLogger(SDK_SERVER_LOG).removeHandler(self)


class GoalDesk:
    """Takes published goals in on any thread and sends them, one at a time, from its own worker thread."""

    def __init__(self, robots: frozenset[str], ask: Ask, note: Note, addresses: ClientAddresses | None = None) -> None:
        self.robots = robots
        self._ask, self._note = ask, note
        self.addresses = addresses or ClientAddresses()
        self._queue: queue.Queue[Published | None] = queue.Queue(GOAL_QUEUE)
        self._lock = threading.Lock()
        self.accepted = 0
        self.refused: Counter[str] = Counter()
        self._worker: threading.Thread | None = None

    def start(self) -> None:
        self.addresses.attach()
        self._worker = threading.Thread(target=self._work, name="viewer-goals", daemon=True)
        self._worker.start()

    def put(self, published: Published) -> None:
        """A client published ``published`` (the SDK's thread): queued for the worker, never waited on."""
        try:
            self._queue.put_nowait(published)
        except queue.Full:
            self._refuse(published, GoalRefusedError("busy", f"{GOAL_QUEUE} goals already wait"))

    def counts(self) -> ViewerGoals:
        with self._lock:
            return ViewerGoals(accepted=self.accepted, refused=dict(self.refused))

    def _work(self) -> None:
        while (published := self._queue.get()) is not None:
            try:
                self.take(published)
            except Exception:  # a goal must never end the worker: the next one is still taken
                log.exception("goal from Foxglove client %d failed", published.client_id)

    def take(self, published: Published) -> MissionReply | None:
        """Decode, send and count one published goal (the worker's; tests call it directly)."""
        try:
            robot = goal_robot(published.topic, self.robots)
            goto = decode_goal(published.data, schema_name=published.schema_name, encoding=published.encoding)
        except GoalRefusedError as refused:
            self._refuse(published, refused)
            return None
        reply = self._ask(robot, goto)
        goal = f"goto x={goto.x:.3f} y={goto.y:.3f} theta={goto.theta:.4f}"
        if reply is None or not reply.accepted:
            why = GoalRefusedError("no_planner", "no planner answered") if reply is None else GoalRefusedError(
                "refused", reply.reason
            )  # fmt: skip
            self._refuse(published, why, robot=robot, goal=goal)
            return reply
        with self._lock:
            self.accepted += 1
        line = (
            f"{robot}: {goal} from Foxglove client {published.client_id} ({self.addresses.describe()}) on "
            f"{published.topic}: accepted as mission {reply.mission} at step {reply.step}"
        )
        log.info("goal %s", line)
        self._note(robot, line, True)
        return reply

    def _refuse(self, published: Published, refused: GoalRefusedError, *, robot: str = "", goal: str = "") -> None:
        with self._lock:
            self.refused[refused.reason] += 1
        what = f"{robot}: {goal} " if robot else ""
        line = (
            f"{what}from Foxglove client {published.client_id} ({self.addresses.describe()}) on "
            f"{published.topic[:200]!r} refused, {refused.reason}: {refused.detail[:300]}"
        )
        log.warning("goal %s", line)
        self._note(robot, line, False)

    def close(self) -> None:
        if self._worker is not None:
            try:
                self._queue.put(None, timeout=1.0)
            except queue.Full:
                pass
            self._worker.join(timeout=5.0)
            self._worker = None
        self.addresses.detach()
