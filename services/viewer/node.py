"""The viewer's node: the fleet's Zenoh traffic in, a Foxglove WebSocket server out.

The Zenoh callbacks only keep the newest payload of each key (``intake.py``):
nothing waits there on decoding, encoding or a client. The loop of ``run``
sends a frame at the viewing rate (``Decimator``): it decodes the newest
payloads into ``ViewerLogic``, which keeps each robot's latest state, and
encodes the frame only for the channels a client subscribes to. The server (``foxglove-sdk``) queues each
client's messages apart and drops the oldest when a client does not read, so
a slow or stuck client costs frames, never the fleet's control traffic: the
viewer is its own process, and the control loop never waits on it.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import zenoh

from zentrack.schemas.fleet import FleetConfig
from zentrack.schemas.settings import Clock
from zentrack.schemas.topics import batch_keys, fleet_keys
from zentrack.services.runtime.scheduling import Scheduling
from zentrack.services.runtime.service import Service
from zentrack.services.viewer.address import DEFAULT_HOST, DEFAULT_PORT, urls
from zentrack.services.viewer.intake import Intake
from zentrack.services.viewer.logic import DEFAULT_VIEW_RATE, Decimator, ViewerLogic
from zentrack.services.viewer.server import FoxgloveSink

log = logging.getLogger("zentrack.viewer")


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
    ) -> None:
        super().__init__(session, fleet, name=name, clock=clock)
        self.scheduling = scheduling
        self.logic = ViewerLogic(fleet, view_rate=view_rate)
        self.decimator = Decimator(view_rate, time.monotonic())
        self.sink = FoxgloveSink(fleet.name, host=host, port=port)
        self.host, self.port = host, self.sink.port
        self.intake = Intake(self.logic, self.counters, [r.id for r in fleet.robots])
        try:
            self.keep(session.declare_subscriber(fleet_keys(fleet.name), self._on_sample))
            # A wildcard never matches the verbatim @batch chunk: the batches need a subscriber of their own.
            self.keep(session.declare_subscriber(batch_keys(fleet.name), self._on_sample))
        except BaseException:
            self.sink.close()
            raise

    # -- Zenoh callbacks: keep the newest payload, return (intake.py) ---------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self.intake.put(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())

    # -- the loop ----------------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        answer = super().health()
        answer["viewer"] = {
            "address": urls(self.host, self.port)[0],
            "view_rate": self.logic.view_rate,
            "frames": self.logic.frames,
            "dropped_frames": self.decimator.dropped,
            "replaced_payloads": self.intake.replaced,
        }
        return answer

    def robot_states(self) -> dict[str, Any]:
        return {rid: {"state": state} for rid, state in self.logic.states().items()}

    def send_frame(self) -> int:
        """Encode and send one frame now; the messages sent."""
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
        self.sink.close()
