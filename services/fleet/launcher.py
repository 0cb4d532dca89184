"""A fleet run: the process table of a fleet, started, watched and stopped.

``FleetRun`` opens the launcher's own Zenoh session first (the hub every
service connects to, on a free loopback port, and whatever endpoints
``RunOptions.connection`` adds for outside sessions), subscribes its monitor, then
starts the services. The run ends when the robot simulators have run their
duration and exited (or, with no simulated robots, when the duration has
passed), when a service fails, or on a stop request.

A service that dies before the end is restarted (``RunOptions.restart``,
``supervision.RestartPolicy``: back-off and cap; ``respawn``: what it is
restarted with); with ``restart="never"``, or once the policy gives up, its
death fails the run (the recorder's only at the end: the fleet runs on
without it).
"""

from __future__ import annotations

import logging
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from ...schemas.errors import ConfigError
from ...schemas.fleet import FleetConfig, encode_fleet
from ...schemas.health import HealthAnswer, RobotSimHealth, decode_health
from ...schemas.missions import MissionStatus
from ...schemas.settings import Clock, Wire
from ..core.metrics import TrackingMetrics
from ..logs.errors import LogError
from ..runtime.perf_stats import cpu_seconds
from ..runtime.scheduling import Scheduling
from ..runtime.service import FINAL_HEALTH
from ..runtime.transport import ZenohMode, ZenohOptions, open_session
from .manager import ManagedProcess, ProcessManager, ProcessSpec
from .monitor import FleetMonitor
from .respawn import recording_part, repair_part, respawn_spec
from .service_args import (
    ControllerArgs,
    PlannerArgs,
    RecorderArgs,
    RobotSimArgs,
    Ros2AdapterArgs,
    ViewerArgs,
)
from .supervision import Restart, RestartMode, RestartPolicy
from .verdict import VerdictFigures, run_figures

log = logging.getLogger("zentrack.launcher")


def free_tcp_port() -> int:
    """A port that is free on 127.0.0.1 now (the hub binds it right after)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def shards(ids: list[str], count: int) -> list[list[str]]:
    """``ids`` dealt round-robin into ``count`` non-empty shards."""
    count = max(1, min(count, len(ids)))
    return [ids[i::count] for i in range(count)]


def check_shards(options: RunOptions, robots: int) -> None:
    """Refuse a ``--shards`` that cannot be run as asked (a ConfigError that says why)."""
    k = options.shards
    if k is None:
        return
    if k < 1:
        raise ConfigError(f"--shards {k}: a fleet needs at least one shard")
    if k > robots:
        raise ConfigError(f"--shards {k}: the fleet has {robots} robot(s), and every shard needs at least one")
    if (options.controllers, options.robot_sims) != (k, k):
        raise ConfigError(
            f"--shards {k} runs {k} controllers and {k} robot-sims (one of each per shard): "
            f"not --controllers {options.controllers} --robot-sims {options.robot_sims}"
        )


HUB_CONNECTION = ZenohOptions(multicast_scouting=False)
"""The hub's own options by default: loopback only (see ``RunOptions.connection``)."""


MISSION_CHECK_S = 1.0
"""``--until-done``: how often the launcher asks the planners for every robot's mission."""


OVERLOADED_SHARE = 0.9
"""The live line says ``overloaded`` when the robots are commanded at less than this share of the rate."""


def pace_words(rate_hz: float, nominal_hz: float) -> str:
    """How the live line tells the rate commands come at (``FleetRun.pace_line``)."""
    words = f"commands {rate_hz:.1f} Hz of {nominal_hz:g}"
    return f"{words}, overloaded" if rate_hz < OVERLOADED_SHARE * nominal_hz else words


def missions_done(statuses: list[MissionStatus]) -> bool:
    """Whether a fleet's missions are all done: some robot was given one, and none is queued or active."""
    return any(s.mission for s in statuses) and all(s.state not in ("queued", "active") for s in statuses)


@dataclass
class RunOptions:
    duration: float
    clock: Clock
    record: Path | None = None
    # The user's options for the launcher's own session, the hub: endpoints to listen on (or connect to)
    # for outside sessions, besides the loopback one the services join, and a Zenoh config file.
    # Without multicast scouting by default: the hub must not gather other fleets' sessions on the LAN.
    connection: ZenohOptions = HUB_CONNECTION
    controllers: int = 1
    robot_sims: int = 1
    # fleet launch --shards K: K planners too, shard i's planner, controller and robot-sim serving the same
    # robots (dealt round-robin), each hearing only its own shard's batches.
    # controllers and robot_sims must then be K as well (check_shards).
    shards: int | None = None
    wire: Wire = "columns"
    start_delay: float = 3.0
    # The hub is the launcher's own session, embedded in its process. As a
    # router it forwards between every session connected to it, so an outside
    # robot or `fleet status` that connects to a --listen endpoint reaches
    # every service, not only the peers it happens to gossip its way to.
    hub_mode: ZenohMode = "router"
    log_dir: Path | None = None
    # The ROS 2 robots' router(s), over the fleet file's [ros2] connect (fleet launch --ros2-connect).
    ros2_connect: tuple[str, ...] | None = None
    restart: RestartMode = "on-failure"  # fleet launch --restart
    # HOST:PORT of a live Foxglove view of the run (fleet launch --foxglove): the viewer service serves it.
    foxglove: str | None = None
    # fleet launch --foxglove-publish (and --foxglove-publish-any): the viewer takes goals from its clients.
    foxglove_publish: bool = False
    foxglove_publish_any: bool = False
    # Hz of the recording's derived channels (fleet launch --derived-rate; 0: every step).
    derived_rate: float | None = None
    # Rows of each robot's run the monitor keeps for robot_columns (fleet launch --trace-dir; 0: none, only
    # the metrics), decimated beyond that: the monitor's memory stays bounded however long the run.
    trace_rows: int = 0
    # fleet launch --scheduling: of the observers (recorder, viewer); None: idle in
    # real time, normal in lockstep (runtime/scheduling.py).
    scheduling: Scheduling | None = None
    # fleet launch --until-done: end the run once every robot's missions are done (at the latest at duration).
    until_done: bool = False


@dataclass
class RunResult:
    metrics: dict[str, TrackingMetrics | None]
    exit_codes: dict[str, int]
    failures: list[str]
    interrupted: bool
    events: list[str]
    warnings: list[str]
    message_counts: dict[str, int]
    rejected: dict[str, int]
    log_dir: Path
    simulated_time: float
    stepping_wall_s: float
    services: dict[str, HealthAnswer] = field(default_factory=dict)  # each service's final health
    cpu_s: dict[str, float] = field(default_factory=dict)  # CPU seconds per process; "launcher": hub + monitor
    restarts: dict[str, int] = field(default_factory=dict)  # per service of the run, 0 for none
    recording: list[Path] = field(default_factory=list)  # the recording's parts, in order
    figures: VerdictFigures | None = None  # what the verdict is made of (verdict.verdict)
    separations: dict[str, float] = field(default_factory=dict)  # each robot's closest approach to another, m


def final_health(log_path: Path) -> HealthAnswer | None:
    """The health a service logged as it ended (``runtime.log_final_health``), decoded: None when its log
    has none (a killed service) or one that is no health answer (logged as a warning, never raised)."""
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        _, found, text = line.partition(FINAL_HEALTH)
        if found:
            try:
                return decode_health(text)
            except msgspec.DecodeError as exc:
                log.warning("%s: its final health is not a health answer: %s", log_path, exc)
                return None
    return None


class FleetRun:
    def __init__(self, fleet: FleetConfig, options: RunOptions) -> None:
        if fleet.ros2_robots and options.clock == "lockstep":
            raise ConfigError(
                f"ROS 2 robots ({', '.join(r.id for r in fleet.ros2_robots)}) run in real time: "
                "a lockstep clock cannot hold a real robot at step k"
            )
        check_shards(options, len(fleet.robots))
        self.fleet = fleet
        self.options = options
        # Once, as a set: looked up per event, a list made each event O(N) and 10,000 robots' events O(N²).
        self.simulated_ids = {r.id for r in fleet.simulated}
        self.stop = threading.Event()
        self.port = free_tcp_port()
        self.hub = f"tcp/127.0.0.1:{self.port}"
        self.log_dir = options.log_dir or Path(tempfile.mkdtemp(prefix=f"zentrack-{fleet.name}-"))
        self.fleet_file = self.log_dir / "fleet.toml"
        self.epoch = 0.0
        self.monitor: FleetMonitor | None = None
        self.noncritical_failures: dict[str, str] = {}
        self.policy = RestartPolicy(options.restart, clock=options.clock)
        self.recording: list[Path] = [] if options.record is None else [options.record]
        self.table: dict[str, ProcessSpec] = {}  # the run's process table by name, as first started
        # Exited services waiting out their back-off: name -> (monotonic due time, the process, attempt).
        self._pending: dict[str, tuple[float, ManagedProcess, int]] = {}

    def child_connection(self) -> ZenohOptions:
        """Every service joins the hub, and only it: a peer on loopback that does not scout."""
        return ZenohOptions(mode="peer", connect=(self.hub,), listen=("tcp/127.0.0.1:0",), multicast_scouting=False)

    def process_table(self) -> list[ProcessSpec]:
        """Every service of the run, in start order (the recorder first, so it misses nothing)."""
        o = self.options
        # The fields of ServiceArgs, the same for every service (its name is its own).
        shared: dict[str, Any] = {
            "fleet": str(self.fleet_file),
            "clock": o.clock,
            "connection": self.child_connection(),
        }
        epoch = None if o.clock == "lockstep" else self.epoch
        table = []
        if o.record is not None:
            # A dead recorder must not stop robots that are tracking: it is told, and the run goes on.
            recorder = RecorderArgs(
                **shared, out=str(o.record), epoch=epoch, derived_rate=o.derived_rate, scheduling=o.scheduling
            )
            table.append(ProcessSpec("recorder", recorder, critical=False, writes_output=True, stops_last=True))
        all_ids = [r.id for r in self.fleet.robots]
        simulated = {r.id for r in self.fleet.simulated}
        if o.shards is not None:
            table += self._sharded(shared, epoch, shards(all_ids, o.shards), simulated)
        else:
            table += self._unsharded(shared, epoch, all_ids, simulated)
        if self.fleet.ros2_robots:
            adapter = Ros2AdapterArgs(**shared, name="ros2-adapter", ros2_connect=o.ros2_connect)
            table.append(ProcessSpec("ros2-adapter", adapter))
        if o.foxglove is not None:
            # Only watched: a viewer that dies (its port taken, say) must not stop the fleet.
            viewer = ViewerArgs(
                **shared, name="viewer", foxglove=o.foxglove, scheduling=o.scheduling,
                foxglove_publish=o.foxglove_publish, foxglove_publish_any=o.foxglove_publish_any,
            )  # fmt: skip
            table.append(ProcessSpec("viewer", viewer, critical=False, stops_last=True))
        return table

    def _journal(self, planner: str) -> str:
        """Where planner ``planner`` keeps its accepted missions, so that a restart of it keeps them."""
        return str(self.log_dir / f"{planner}.missions.jsonl")

    def _unsharded(
        self, shared: dict[str, Any], epoch: float | None, all_ids: list[str], simulated: set[str]
    ) -> list[ProcessSpec]:
        """One planner of every robot; ``--controllers``/``--robot-sims`` processes, each dealt its robots."""
        o = self.options
        planner = PlannerArgs(
            **shared, name="planner", wire=o.wire, epoch=epoch, mission_journal=self._journal("planner")
        )
        table = [ProcessSpec("planner", planner)]
        sims = [rid for rid in all_ids if rid in simulated]
        # Controller i and robot-sim i serve the same robots when the counts match and every robot is
        # simulated: then controller i hears only robot-sim i's batches.
        paired = o.controllers == o.robot_sims > 1 and len(sims) == len(all_ids)
        for i, shard in enumerate(shards(all_ids, o.controllers)):
            name = "controller" if o.controllers == 1 else f"controller-{i}"
            controller = ControllerArgs(
                **shared,
                name=name,
                robots=None if o.controllers == 1 else tuple(shard),
                odometry_from=(f"robot-sim-{i}",) if paired else None,
            )
            table.append(ProcessSpec(name, controller))
        if sims:
            every = o.robot_sims == 1 and len(sims) == len(all_ids)
            for i, shard in enumerate(shards(sims, o.robot_sims)):
                name = "robot-sim" if o.robot_sims == 1 else f"robot-sim-{i}"
                table.append(self._robot_sim(shared, epoch, name, None if every else shard))
        return table

    def _sharded(
        self, shared: dict[str, Any], epoch: float | None, dealt: list[list[str]], simulated: set[str]
    ) -> list[ProcessSpec]:
        """``--shards K``: per shard a planner, a controller and a robot-sim of the same robots, each hearing
        only its own shard's batches (controller i: planner i's and robot-sim i's; robot-sim i: controller
        i's; in lockstep, planner i: robot-sim i's). An outside
        robot is served by the planner and controller of the shard it is dealt to; a shard with no simulated
        robot has no robot-sim). Every planner gets the launcher's epoch, so they all answer the same one."""
        planners, controllers, sims = [], [], []
        for i, shard in enumerate(dealt):
            robots = tuple(shard)
            planner = PlannerArgs(
                **shared, name=f"planner-{i}", robots=robots, wire=self.options.wire, epoch=epoch,
                odometry_from=(f"robot-sim-{i}",), mission_journal=self._journal(f"planner-{i}"),
            )  # fmt: skip
            planners.append(ProcessSpec(f"planner-{i}", planner))
            controller = ControllerArgs(
                **shared,
                name=f"controller-{i}",
                robots=robots,
                odometry_from=(f"robot-sim-{i}",),
                references_from=(f"planner-{i}",),
            )
            controllers.append(ProcessSpec(f"controller-{i}", controller))
            mine = [rid for rid in shard if rid in simulated]
            if mine:
                sims.append(self._robot_sim(shared, epoch, f"robot-sim-{i}", mine, commands_from=f"controller-{i}"))
        return [*planners, *controllers, *sims]

    def _robot_sim(
        self,
        shared: dict[str, Any],
        epoch: float | None,
        name: str,
        robots: list[str] | None,
        *,
        commands_from: str | None = None,
    ) -> ProcessSpec:
        o = self.options
        sim = RobotSimArgs(
            **shared,
            name=name,
            robots=None if robots is None else tuple(robots),
            epoch=epoch,
            duration=o.duration,
            wire=o.wire,
            commands_from=None if commands_from is None else (commands_from,),
        )
        return ProcessSpec(name, sim, exits_when_done=True)

    def simulated_time(self) -> float:
        monitor = self.monitor
        if monitor is None or monitor.latest_seq < 0:
            return 0.0
        if self.options.clock == "lockstep":
            return monitor.latest_seq * self.fleet.controller.dt
        return max(0.0, monitor.latest_stamp - self.epoch)

    def pace_line(self) -> str:
        """The live line's word on the pace (``fleet launch``): real time, once commands come, the rate the
        slowest controller's robots are commanded at, and ``overloaded`` below 90 % of the control rate."""
        monitor = self.monitor
        rate = None if monitor is None or self.options.clock == "lockstep" else monitor.command_rate()
        return "" if rate is None else pace_words(rate, 1.0 / self.fleet.controller.dt)

    def run(
        self, progress: Callable[[float], None] | None = None, on_event: Callable[[str], None] | None = None
    ) -> RunResult:
        o = self.options
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.fleet_file.write_text(encode_fleet(self.fleet))
        for journal in self.log_dir.glob("*.missions.jsonl"):  # an earlier run's in this folder: not ours
            journal.unlink()
        hub_options = msgspec.structs.replace(o.connection, mode=o.hub_mode, listen=(self.hub, *o.connection.listen))
        manager = ProcessManager(self.log_dir)
        failures: list[str] = []
        with open_session(hub_options) as session:
            self.monitor = monitor = FleetMonitor(
                session,
                self.fleet.name,
                reference_timeout=self.fleet.services.reference_timeout,
                trace_rows=o.trace_rows,
                clock=o.clock,  # the services' own: an outside robot stamping from 0 is still real time
                rate_hz=1.0 / self.fleet.controller.dt,
            )
            # The tally stays in the normal class: a thread of the launcher in the idle class, preempted while
            # it holds the GIL, stalls every other thread of the process (start-up, supervision, the hub's
            # callbacks) for as long as the machine is busy; measured in CI as services started 8 s late.
            monitor.start_tally()
            try:
                self.epoch = time.time() + o.start_delay
                self.table = {spec.name: spec for spec in self.process_table()}
                for spec in self.table.values():
                    manager.start(spec)
                    if spec.name == "recorder":
                        self._wait_for(lambda: "recorder" in monitor.alive_of("recorder"), timeout=20.0)
                failures = self._watch(manager, progress, on_event)
                # The last commands and odometry may still be in flight: wait until the
                # monitor has heard nothing for a moment (at most a few seconds).
                monitor.wait_quiet(quiet=0.3, deadline=time.monotonic() + (3.0 if o.clock == "lockstep" else 1.0))
            finally:
                monitor.expecting_exits = True
                codes = manager.stop_all()
                monitor.close()
                self._repair_dead_recorder(manager)
        launcher_cpu = cpu_seconds()
        services = {p.spec.name: h for p in manager.processes if (h := final_health(p.log_path)) is not None}
        cpu = {name: h.cpu_s for name, h in services.items() if h.cpu_s is not None}
        cpu["launcher"] = round(launcher_cpu, 3)
        origin = 0.0 if o.clock == "lockstep" else self.epoch
        heard = monitor.fleet_metrics(time_origin=origin)  # one pass over the fleet, not one per robot
        metrics = {r.id: heard.get(r.id) for r in self.fleet.robots}
        shutdown_warnings: list[str] = []
        run_completed = not failures and not self.stop.is_set()
        for name, code in codes.items():
            # 130, -SIGINT: our SIGINT reached the service while it was still starting (cli/entry.py) or
            # already leaving: stopped as asked.
            stopped = code in (0, None, 130, -signal.SIGINT)
            if stopped or any(f.startswith(name) for f in failures) or self.stop.is_set():
                continue
            writes_output = any(p.spec.name == name and p.spec.writes_output for p in manager.processes)
            if (
                run_completed
                and code in (-signal.SIGTERM, -signal.SIGKILL)
                and name not in self.noncritical_failures
                and not writes_output  # a recorder killed at stop leaves its file unfinished: a failure
            ):
                # The run finished and its messages are all in; only stopping this process took the
                # escalation to SIGTERM/SIGKILL. Say so (its log holds every thread's stack from the
                # SIGTERM), but the fleet's results stand.
                shutdown_warnings.append(f"{name} did not stop on SIGINT within the grace period and was killed")
                continue
            failures.append(self.noncritical_failures.get(name, f"{name} exited with code {code}"))
        done = {p.spec.name for p in manager.processes if p.spec.exits_when_done and p.returncode == 0}
        events = [e for e in monitor.events if not self._lost_at_the_end(e, done, self.simulated_ids)]
        restarts = {name: self.policy.counts.get(name, 0) for name in self.table}
        return RunResult(
            metrics=metrics,
            exit_codes=codes,
            failures=failures,
            interrupted=self.stop.is_set(),
            events=events,
            warnings=shutdown_warnings,
            message_counts=monitor.message_counts(),
            rejected=dict(monitor.counters.rejected),
            log_dir=self.log_dir,
            simulated_time=self.simulated_time(),
            stepping_wall_s=monitor.stepping_wall_time(),
            services=services,
            cpu_s=cpu,
            restarts=restarts,
            recording=self.recording,
            figures=self._figures(manager, services, metrics, restarts),
            separations=monitor.separations(),
        )

    def _figures(
        self,
        manager: ProcessManager,
        services: dict[str, HealthAnswer],
        metrics: dict[str, TrackingMetrics | None],
        restarts: dict[str, int],
    ) -> VerdictFigures:
        """The verdict's figures of the run that just ended (``verdict.run_figures``)."""
        assert self.monitor is not None
        sims = [p.spec.name for p in manager.processes if isinstance(p.spec.service, RobotSimArgs)]
        answers = {name: h if isinstance(h := services.get(name), RobotSimHealth) else None for name in sims}
        reporting, commanded = self.monitor.commanded()
        return run_figures(
            robots=[r.id for r in self.fleet.robots],
            simulated=[r.id for r in self.fleet.simulated],
            reporting=reporting,
            commanded=commanded,
            steps={rid: m["steps"] for rid, m in metrics.items() if m is not None},
            sims=answers,
            lockstep=self.options.clock == "lockstep",
            simulated_steps=round(self.simulated_time() / self.fleet.controller.dt),
            killed_at_shutdown=dict(manager.killed_at_stop),
            restarts=restarts,
        )

    def _wait_for(self, condition: Callable[[], bool], *, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline or self.stop.wait(0.02):
                return False
        return True

    @staticmethod
    def _lost_at_the_end(event: str, finished: set[str], simulated: set[str]) -> bool:
        """True for the loss of a robot-sim in ``finished`` (robot-sims that ran their duration and
        exited), or of a ``simulated`` robot once any has: their tokens go with them, not a loss."""
        role, _, name = event.removeprefix("lost ").partition("/")
        if not finished or not event.startswith("lost "):
            return False
        return (role == "robot-sim" and name in finished) or (role == "robot" and name in simulated)

    def _watch(
        self,
        manager: ProcessManager,
        progress: Callable[[float], None] | None,
        on_event: Callable[[str], None] | None,
    ) -> list[str]:
        """Wait for the end of the run; the failures seen on the way. Losses are told as they happen."""
        o = self.options
        assert self.monitor is not None
        told = 0
        has_sims = any(p.spec.exits_when_done for p in manager.processes)
        wall_deadline = self.epoch + o.duration
        next_mission_check = time.monotonic() + MISSION_CHECK_S
        while not self.stop.wait(0.05):
            if o.until_done and time.monotonic() >= next_mission_check:
                next_mission_check = time.monotonic() + MISSION_CHECK_S
                if missions_done(self.monitor.mission_states()):
                    log.info("every robot's missions are done: the run ends (--until-done)")
                    return []
            if progress is not None:
                progress(min(self.simulated_time(), o.duration))
            events = self.monitor.events
            if on_event is not None and len(events) > told:
                ending = has_sims and self.simulated_time() >= o.duration - 3 * self.fleet.controller.dt
                finishing = {p.spec.name for p in manager.processes if p.spec.exits_when_done} if ending else set()
                for event in events[told:]:
                    if not self._lost_at_the_end(event, finishing, self.simulated_ids):
                        on_event(event)
                told = len(events)
            failures = self._supervise(manager, on_event)
            if failures:
                return failures
            if has_sims and manager.finished():
                return []
            if not has_sims and time.time() >= wall_deadline:
                return []
        return []

    def _supervise(self, manager: ProcessManager, on_event: Callable[[str], None] | None) -> list[str]:
        """Restart what died and is due; the failures that end the run (none while everything is served)."""
        now = time.monotonic()
        for name, (due, process, attempt) in list(self._pending.items()):
            if now >= due:
                del self._pending[name]
                self._respawn(manager, process, attempt)
        failures = []
        for process in list(manager.processes):
            name, code = process.spec.name, process.returncode
            if code is None or name in self._pending or name in self.noncritical_failures:
                continue
            if code == 0 and process.spec.exits_when_done:
                continue  # a robot-sim that ran its duration
            decision = self.policy.decide(name, process.spec.service.command, code, now)
            if isinstance(decision, Restart):
                self._pending[name] = (now + decision.delay, process, decision.attempt)
                continue
            # --restart never: the words of a run without supervision; otherwise why it was not restarted.
            why = "" if self.policy.mode == "never" else f"; {decision.reason}"
            if not process.spec.critical:
                message = f"{name} exited with code {code}{why}; the run goes on without it"
                self.noncritical_failures[name] = message
                if on_event is not None:
                    on_event(message)
                continue
            failures.append(f"{name} exited with code {code}{why}:\n{process.log_tail()}")
        return failures

    def _tell(self, message: str) -> None:
        """Log ``message`` and add it to the run's events (``_watch`` passes them on as they come)."""
        log.warning("%s", message)
        assert self.monitor is not None
        self.monitor.events.append(message)

    def _respawn(self, manager: ProcessManager, process: ManagedProcess, attempt: int) -> None:
        """Start the service of the exited ``process`` again (``respawn``: a robot-sim resumes, a recorder
        writes the next part and its last part is repaired)."""
        assert self.monitor is not None
        name, code = process.spec.name, process.returncode
        original = self.table[name]
        latest = self.monitor.latest_odometry() if isinstance(original.service, RobotSimArgs) else {}
        count = self.policy.counts[name]
        manager.restart(process, respawn_spec(original, attempt=count, log_dir=self.log_dir, latest=latest))
        self._tell(f"restarted {name} (exit {code}), attempt {attempt}")
        if isinstance(original.service, RecorderArgs):
            first = Path(original.service.out)
            self.recording.append(recording_part(first, count))
            self._repair(recording_part(first, count - 1))  # after the start: the new part misses less

    def _repair(self, part: Path) -> None:
        """Repair a recording part its killed recorder left without a summary; one that cannot be repaired
        is told, and left as it was (for ``zentrack log recover``)."""
        try:
            result = repair_part(part)
        except LogError as exc:
            message = f"recording part {part} could not be repaired: {exc}"
        else:
            message = f"repaired recording part {part}: {result.messages} messages"
        self._tell(message)

    def _repair_dead_recorder(self, manager: ProcessManager) -> None:
        """A recorder that died and was not started again (the run ended during its back-off, or the policy
        gave up) left its part cut short: repaired here, so that every part of the recording reads."""
        for process in manager.processes:
            code = process.returncode
            if isinstance(process.spec.service, RecorderArgs) and code not in (0, None, 130, -signal.SIGINT):
                self._repair(Path(process.spec.service.out))
