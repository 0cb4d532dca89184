"""The viewer's node: the fleet's Zenoh traffic in, a Foxglove WebSocket server out.

Its subscribers hand what arrives to ring channels of zenoh's own
(``RingChannel``): Zenoh's threads push a sample into the ring without
running any Python, so they never wait for the GIL. That matters because
the viewer's loop runs in the idle class (``runtime/scheduling.py``): a
loop preempted while it holds the GIL would otherwise hold up the
callbacks, Zenoh's receiving threads with them, and through them the links
that the fleet's services send on. At each frame the loop takes everything
the rings hold into the intake (``intake.py``: the newest payload of each
key, every status), decodes it into ``ViewerLogic``, which keeps each
robot's latest state, and encodes the frame only for the channels a client
subscribes to. A ring holds ``RING_SAMPLES`` between two frames and drops
its oldest when full (counted in ``ring_overflows``): the viewer only ever
wants the newest. The server (``foxglove-sdk``) queues each client's
messages apart and drops the oldest when a client does not read, so a slow
or stuck client costs frames, never the fleet's control traffic: the
viewer is its own process, and the control loop never waits on it.

With ``publish`` (``--foxglove-publish``) a client may publish goal poses
(``goals.py``): the server hands them to a ``GoalDesk`` (``publishing.py``),
whose worker sends each as a ``goto`` to the robot's planner over this
session, so neither the SDK's thread nor the frame loop waits on a query.
Refused only on loopback unless ``publish_remote`` (``address.check_publishing``).
"""

from __future__ import annotations

import logging
import time

import zenoh

from ...schemas.errors import ZentrackError
from ...schemas.fleet import FleetConfig
from ...schemas.health import ViewerHealth, ViewerRobot, ViewerStats
from ...schemas.missions import Goto, MissionReply
from ...schemas.settings import Clock
from ...schemas.topics import batch_keys, fleet_keys
from ..runtime.mission_client import ask_mission, mission_states
from ..runtime.scheduling import Scheduling
from ..runtime.service import Service
from .address import DEFAULT_HOST, DEFAULT_PORT, check_publishing, urls
from .intake import Intake
from .logic import DEFAULT_VIEW_RATE, Decimator, ViewerLogic
from .publishing import GoalDesk
from .server import FoxgloveSink

log = logging.getLogger("zentrack.viewer")

MISSION_TIMEOUT_S = 5.0
"""s a goal's mission waits for its planner's reply (it holds the query to its next step)."""
RING_SAMPLES = 65_536
"""Samples a subscriber's ring holds between two frames: 0.1 s of a 1,000-robot fleet is 15 batches and
about 100 statuses (at most 15,000 messages on the per-robot keys); the oldest go first when it is full."""


MISSION_STATE_WAIT_S = 0.5
"""s the viewer waits, as it starts, for the planners' answers on the missions already given."""


class Viewer(Service):
    """Subscribes to ``zentrack/<fleet>/*/*`` and ``.../@batch/*/*`` and serves what they show to Foxglove."""

    role = "viewer"
    observer = True

    def __init__(
        self,
        session: zenoh.Session,
        fleet: FleetConfig,
        *,
        clock: Clock,
        name: str = "viewer",
        view_rate: float = DEFAULT_VIEW_RATE,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        scheduling: Scheduling | None = None,
        publish: bool = False,
        publish_remote: bool = False,
    ) -> None:
        try:
            check_publishing(host, publish=publish, remote=publish_remote)
        except ValueError as exc:
            raise ZentrackError(str(exc)) from None
        super().__init__(session, fleet, name=name, clock=clock)
        self.scheduling = scheduling
        self.logic = ViewerLogic(fleet, view_rate=view_rate)
        self.decimator = Decimator(view_rate, time.monotonic())
        self.goals: GoalDesk | None = None
        if publish:
            self.goals = GoalDesk(frozenset(r.id for r in fleet.robots), self._ask, self.logic.note_goal)
            self.goals.start()
        try:
            self.sink = FoxgloveSink(fleet.name, host=host, port=port,
                                     on_publish=None if self.goals is None else self.goals.put)  # fmt: skip
        except BaseException:
            if self.goals is not None:
                self.goals.close()
            raise
        self.host, self.port = host, self.sink.port
        self.intake = Intake(self.logic, self.counters, [r.id for r in fleet.robots])
        self.ring_overflows = 0
        """Frames before which a ring was found full: its oldest samples may have been dropped."""
        try:
            self._rings: list[zenoh.Subscriber[zenoh.Handler[zenoh.Sample]]] = [
                self.keep(session.declare_subscriber(keys, zenoh.handlers.RingChannel(RING_SAMPLES)))
                # A wildcard never matches the verbatim @batch chunk: the batches need a subscriber of their own.
                for keys in (fleet_keys(fleet.name), batch_keys(fleet.name))
            ]
        except BaseException:
            self.sink.close()
            if self.goals is not None:
                self.goals.close()
            raise

    def start(self) -> None:
        super().start()
        # Missions are put only when they change: ask for those already given, so a viewer started late
        # draws them too.
        try:
            statuses = mission_states(self.session, self.fleet.name, timeout=MISSION_STATE_WAIT_S, path=True)
        except Exception as exc:  # no planner yet, a session closing: nothing to draw until the next change
            log.debug("mission states not asked: %s", exc)
            return
        self.logic.take("mission_state", statuses, batched=False, receive_ns=time.time_ns())

    def _ask(self, robot: str, goto: Goto) -> MissionReply | None:
        """A goal's mission to its robot's planner (the goal desk's worker thread)."""
        return ask_mission(self.session, self.fleet.name, robot, goto, timeout=MISSION_TIMEOUT_S)

    # -- what arrived since the last frame: from the rings into the intake ----------------

    def receive(self) -> int:
        """Take what the rings hold into the intake (at most a ring's worth each); the samples taken."""
        now_ns = time.time_ns()  # when the loop took it: within a frame's period of its arrival
        put = self.intake.put
        taken = 0
        for ring in self._rings:
            took = 0
            while took < RING_SAMPLES and (sample := ring.try_recv()) is not None:
                put(str(sample.key_expr), sample.payload.to_bytes(), now_ns)
                took += 1
            if took >= RING_SAMPLES:
                self.ring_overflows += 1
            taken += took
        return taken

    # -- the loop ----------------------------------------------------------------------

    def health(self) -> ViewerHealth:
        viewer = ViewerStats(
            address=urls(self.host, self.port)[0],
            view_rate=self.logic.view_rate,
            frames=self.logic.frames,
            dropped_frames=self.decimator.dropped,
            replaced_payloads=self.intake.replaced,
            ring_overflows=self.ring_overflows,
        )
        robots = {rid: ViewerRobot(state=state) for rid, state in self.logic.states().items()}
        goals = None if self.goals is None else self.goals.counts()
        return self.answer(ViewerHealth, robots=robots, viewer=viewer, goals=goals)

    def send_frame(self) -> int:
        """Encode and send one frame now; the messages sent."""
        self.receive()
        self.intake.drain()
        now_ns = time.time_ns()
        sink = self.sink
        publications = self.logic.frame(now_ns, full_scene=sink.scene_wanted(), wanted=sink.wanted)
        sink.send(publications, now_ns)
        return len(publications)

    def run(self) -> None:
        log.info("serving fleet %s to Foxglove at %s", self.fleet.name, " or ".join(urls(self.host, self.port)))
        decimator = self.decimator
        while not self.stop.wait(decimator.wait(time.monotonic())):
            self.send_frame()
            decimator.done(time.monotonic())

    def close(self) -> None:
        super().close()  # the subscribers go first: nothing more arrives
        self.sink.close()  # no more goals come in
        if self.goals is not None:
            self.goals.close()
