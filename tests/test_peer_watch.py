"""A service's view of its peers (``PeerWatch``) on real Zenoh sessions: one that stops normally has left, one whose
session just goes (a killed process, a cut link) is lost, and one that comes back is alive again."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest
import zenoh
from fleet_helpers import free_port
from support import loopback_session, wait_for

from zentrack.schemas.fleet import generated_fleet
from zentrack.services.runtime.service import PeerWatch, Service

FLEET = generated_fleet(robots=1, path="line", name="peers")

pytestmark = pytest.mark.timeout(30)


class _Planner(Service):
    role = "planner"


@contextmanager
def _planner(hub: str, name: str) -> Iterator[_Planner]:
    """A planner on a session of its own, connected to the ``hub`` endpoint: alive until the block ends."""
    with loopback_session(connect=[hub]) as session:
        planner = _Planner(session, FLEET, name=name, clock="real-time")
        planner.start()
        yield planner


def test_a_peer_that_stops_normally_has_left_and_one_whose_session_goes_is_lost() -> None:
    hub = f"tcp/127.0.0.1:{free_port()}"
    with loopback_session(listen=[hub]) as session:
        _watch_planners(session, hub)


def _watch_planners(session: zenoh.Session, hub: str) -> None:
    controller = Service(session, FLEET, name="controller", clock="real-time")
    peers = PeerWatch(controller, ("planner",))
    try:
        with _planner(hub, "planner") as planner:
            wait_for(lambda: "planner/planner" in peers.snapshot()["alive"], timeout=10, what="the planner alive")
            planner.leave()  # as run_service does once the service's loop has returned
            planner.close()
        wait_for(lambda: "planner/planner" in peers.snapshot()["left"], timeout=10, what="the planner left")
        with _planner(hub, "planner-2"):  # its session closes with its token: no leave, as in a kill
            wait_for(lambda: "planner/planner-2" in peers.snapshot()["alive"], timeout=10, what="planner-2 alive")
        wait_for(lambda: "planner/planner-2" in peers.snapshot()["lost"], timeout=10, what="planner-2 lost")
        assert peers.snapshot() == {"alive": [], "lost": ["planner/planner-2"], "left": ["planner/planner"]}
        with _planner(hub, "planner"):
            wait_for(lambda: "planner/planner" in peers.snapshot()["alive"], timeout=10, what="the planner back")
            assert peers.snapshot()["left"] == []
    finally:
        controller.close()
