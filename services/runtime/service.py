"""What every service has in common: liveliness, health, counters, signals, the loop.

A service is constructed from its configuration and an open Zenoh session,
declares its subscribers, then ``start()`` declares its liveliness token and
health queryable (after the subscribers, so that a peer that sees the token
knows the service is listening). ``run()`` loops until ``stop`` is set, by
SIGINT or SIGTERM in a service process; ``close()`` undeclares everything.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import msgspec
import zenoh

from ...schemas.fleet import FleetConfig
from ...schemas.health import Health, Peers
from ...schemas.settings import Clock
from ...schemas.topics import LEAVING, alive_all, alive_key, alive_tree, health_key, leaving_key
from .counters import Counters
from .perf_stats import cpu_seconds
from .scheduling import Scheduling, default_scheduling, yield_to_control_loop
from .slow_pass import SlowPass
from .stop_signals import StopSignals
from .transport import JSON, ZenohOptions, open_session

log = logging.getLogger("zentrack")


AnswerT = TypeVar("AnswerT", bound=Health)


class Service:
    """Base of the planner, controller, robot-sim and recorder."""

    role: ClassVar[str] = "service"
    observer: ClassVar[bool] = False
    """An observer (recorder, viewer) has no deadline: its loop yields the CPU to the control loop
    (``scheduling.py``)."""

    def __init__(self, session: zenoh.Session, fleet: FleetConfig, *, name: str, clock: Clock) -> None:
        self.session = session
        self.fleet = fleet
        self.name = name
        self.clock = clock
        self.counters = Counters()
        self.stop = threading.Event()
        self._started = time.monotonic()
        self._entities: list[Any] = []
        self.peers: PeerWatch | None = None
        self.scheduling: Scheduling | None = None  # an observer's, as asked (None: its clock's default)
        self.scheduled: Scheduling = "normal"  # what its loop got
        self._health_key = health_key(fleet.name, self.role, name)
        self.slow_pass = SlowPass(self.role, started=self._started)  # tests only: an overload on purpose

    def keep(self, entity: Any) -> Any:
        """Hold a declared subscriber/publisher/token so it lives until ``close``."""
        self._entities.append(entity)
        return entity

    def answer(self, kind: type[AnswerT], **part: Any) -> AnswerT:
        """A health answer of ``kind`` (its role's Struct of ``schemas.health``): the common part, filled alike
        for every service, and ``part``, the role's own (its robots too). A Struct checks its types on decode,
        not here: the tests decode every service's answer."""
        counts = self.counters.snapshot()
        return kind(
            name=self.name,
            fleet=self.fleet.name,
            clock=self.clock,
            scheduling=self.scheduled,
            uptime_s=round(time.monotonic() - self._started, 3),
            received=counts["received"],
            sent=counts["sent"],
            rejected=counts["rejected"],
            peers=None if self.peers is None else Peers(**self.peers.snapshot()),
            **part,
        )

    def health(self) -> Health:
        """The health answer: each service returns its role's Struct of ``schemas.health``, with its robots."""
        return self.answer(Health, robots={})

    def _answer_health(self, query: zenoh.Query) -> None:
        try:
            # On its own key, not the query's (a wildcard): the answer says where it came from.
            query.reply(self._health_key, msgspec.json.encode(self.health()), encoding=JSON)
        except Exception as exc:  # a health query must never take the service down
            log.warning("health query failed: %s", exc)

    def start(self) -> None:
        """Announce the service: health queryable, then liveliness token."""
        self.keep(self.session.declare_queryable(self._health_key, self._answer_health))
        self.keep(self.session.liveliness().declare_token(alive_key(self.fleet.name, self.role, self.name)))

    def leave(self) -> None:
        """Say that this service stops normally: its leaving token, declared before ``close`` removes the
        ``@alive`` one, so that the peers watching it count it as left, not lost."""
        try:
            self.keep(self.session.liveliness().declare_token(leaving_key(self.fleet.name, self.role, self.name)))
        except Exception as exc:  # a session already gone: its peers see a loss, as they would have anyway
            log.debug("leaving token failed: %s", exc)

    def run(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as exc:  # already gone with the session: nothing left to free
                log.debug("undeclare failed: %s", exc)
        self._entities.clear()


class PeerWatch:
    """Who else is alive in the fleet, from liveliness tokens; logs each loss and return.

    A service declares one for the roles it depends on (the controller watches
    the planner, the robot-sim the controllers), so a lost peer is said in its
    log the moment Zenoh notices, not when the data it sent runs stale. A peer
    that stopped normally (its leaving token, ``topics.leaving_key``, came
    before its ``@alive`` one went: ``Service.leave``) has *left*, not been
    lost: the planner the launcher stops at the end of a run is not a fault.
    """

    def __init__(self, service: Service, roles: tuple[str, ...]) -> None:
        self.roles = roles
        self._lock = threading.Lock()
        self.alive: set[str] = set()
        self.lost: list[str] = []
        self.left: list[str] = []
        self._leaving: set[str] = set()
        self._service = service
        # One subscriber for both tokens: its samples come in the order the peer declared them (two
        # subscribers' callbacks may run in either order), so a leaving token is always in before the loss.
        service.keep(service.session.liveliness().declare_subscriber(
            alive_tree(service.fleet.name), self._on_token, history=True
        ))  # fmt: skip

    def _on_token(self, sample: zenoh.Sample) -> None:
        chunks = str(sample.key_expr).split("/")[3:]  # zentrack/<fleet>/@alive/<role>/<name>[/leaving]
        leaving = chunks[2:] == [LEAVING]
        if len(chunks) != 2 + leaving or chunks[0] not in self.roles:
            return
        role, name = chunks[:2]
        who = f"{role}/{name}"
        with self._lock:
            if leaving:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._leaving.add(who)
            elif sample.kind == zenoh.SampleKind.PUT:
                self._back(who)
            else:
                self._gone(who)

    def _back(self, who: str) -> None:
        if who in self.lost:
            self.lost.remove(who)
            log.warning("%s is back", who)
        if who in self.left:
            self.left.remove(who)
        self._leaving.discard(who)
        self.alive.add(who)

    def _gone(self, who: str) -> None:
        self.alive.discard(who)
        if who in self._leaving:
            self._leaving.discard(who)
            self.left.append(who)
            log.info("%s left", who)
        elif not self._service.stop.is_set():
            self.lost.append(who)
            log.warning("lost %s", who)

    def snapshot(self) -> dict[str, list[str]]:
        with self._lock:
            return {"alive": sorted(self.alive), "lost": list(self.lost), "left": list(self.left)}


def alive_names(session: zenoh.Session, fleet: str, role: str, *, timeout: float = 1.0) -> set[str]:
    """Names of the live services of ``role`` (or robots, role ``robot``) in ``fleet``."""
    names = set()
    for reply in session.liveliness().get(alive_all(fleet, role), timeout=timeout):
        if reply.ok is not None:
            names.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
    return names


def settle_services(session: zenoh.Session, fleet: str, *, deadline: float, quiet: float = 0.3) -> set[str]:
    """Live tokens of ``fleet`` ('*' for all), once none has appeared for ``quiet`` s (or at the deadline)."""
    seen: set[str] = set()
    last_change = time.monotonic()
    while time.monotonic() < deadline:
        now_seen = set()
        for reply in session.liveliness().get(alive_all(fleet), timeout=0.2):
            if reply.ok is not None:
                now_seen.add(str(reply.ok.key_expr))
        if now_seen != seen:
            seen, last_change = now_seen, time.monotonic()
        elif seen and time.monotonic() - last_change >= quiet:
            break
        time.sleep(0.05)
    return seen


def wait_for_roles(
    session: zenoh.Session, fleet: str, roles: list[str], *, deadline: float, stop: threading.Event
) -> bool:
    """Wait until at least one service of every role is alive, or the deadline passes."""
    while not stop.is_set():
        missing = [role for role in roles if not alive_names(session, fleet, role, timeout=0.5)]
        if not missing:
            return True
        if time.monotonic() > deadline:
            log.warning("still waiting for %s", ", ".join(missing))
            return False
        stop.wait(0.05)
    return False


def sleep_until(wall_time: float, stop: threading.Event) -> bool:
    """Sleep until the Unix time ``wall_time``; False if stopped first."""
    while not stop.is_set():
        remaining = wall_time - time.time()
        if remaining <= 0:
            return True
        stop.wait(min(remaining, 0.05))
    return False


FINAL_HEALTH = "final health: "
"""The prefix of the one log line a service writes as it ends: its health (without the per-robot
part) and its CPU time, as JSON. The launcher reads it from each service's log (a robot-sim has
exited before anyone could ask it)."""


def log_final_health(service: Service) -> None:
    try:
        health = msgspec.structs.replace(service.health(), robots=None, cpu_s=round(cpu_seconds(), 3))
        log.info("%s%s", FINAL_HEALTH, msgspec.json.encode(health).decode())
    except Exception as exc:  # reporting must never mask the way the service ended
        log.warning("final health failed: %s", exc)

    return None


def _run_profiled(service: Service) -> None:
    """``service.run()``, under cProfile when ZENTRACK_PROFILE_DIR names a folder (for performance work)."""
    folder = os.environ.get("ZENTRACK_PROFILE_DIR")
    if not folder:
        service.run()
        return
    import cProfile

    profiler = cProfile.Profile()
    try:
        profiler.runcall(service.run)
    finally:
        profiler.dump_stats(os.path.join(folder, f"{service.role}-{service.name}.prof"))


def run_service(
    build: Callable[[zenoh.Session], Service], options: ZenohOptions, *, stop: threading.Event | None = None
) -> int:
    """Open a session, build the service, run it until SIGINT/SIGTERM, close everything.

    ``stop`` (set by SIGINT/SIGTERM) lets ``build`` itself wait on the session and still be interrupted.
    """
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    zenoh.init_log_from_env_or("error")
    stop_requested = stop or threading.Event()
    # Before the session opens: its threads must inherit the blocked signals (stop_signals.py says why).
    with StopSignals(stop_requested), open_session(options) as session:
        service = build(session)
        service.stop = stop_requested
        service.start()
        if service.observer:
            asked = service.scheduling or default_scheduling(service.clock)
            service.scheduled = yield_to_control_loop(asked, f"the {service.role}'s loop")
        stopped_normally = False
        try:
            _run_profiled(service)
            stopped_normally = True
        finally:
            log_final_health(service)  # first: whatever happens next, the launcher reads it
            if stopped_normally:
                service.leave()
            service.close()
    return 0
