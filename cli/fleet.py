"""``zentrack fleet launch``: a fleet's services as processes, a progress bar, a metrics table."""

from __future__ import annotations

import json
import signal
import time
from collections import Counter
from collections.abc import Iterable
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import msgspec
import typer
import zenoh
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from ..schemas.errors import ConfigError
from ..schemas.fleet import (
    FleetConfig,
    default_fleet,
    generated_fleet,
    load_fleet,
    load_fleet_refusing_invalid_robots,
)
from ..schemas.health import HealthAnswer, Pacing, PlannerHealth, Ros2AdapterHealth, decode_health, role_of
from ..schemas.robot_model import parse_model
from ..schemas.topics import health_all
from ..services.core.metrics import TrackingMetrics
from ..services.fleet.launcher import FleetRun, RunOptions, RunResult, free_tcp_port
from ..services.fleet.verdict import Thresholds, Verdict, verdict
from ..services.runtime.service import settle_services
from ..services.runtime.transport import ZenohOptions, open_session
from ..services.viewer.address import check_publishing, parse_address, urls
from .errors import clear_errors, fail
from .options import (
    ClockChoice,
    CommandTimeoutOption,
    FlushIntervalOption,
    OdometryTimeoutOption,
    ReferenceTimeoutOption,
    Ros2ConnectOption,
    SchedulingChoice,
    TableChoice,
    TableOption,
    WireChoice,
    WireOption,
    in_panel,
    with_settings,
)
from .simulate import write_columns_csv
from .tables import fleet_title, plural, print_fleet_metrics, shared_space_table
from .verdict import UNHEALTHY, AllowKilled, MaxBraking, MaxDropped, MaxMissed, MaxNeverCommanded, report, thresholds
from .viewer import PUBLISH_HELP, PUBLISH_REMOTE_HELP
from .zenoh_options import zenoh_connection

TRACE_ROWS = 30_000
"""Rows per robot the launcher keeps for --trace-dir (10 min at 50 Hz); a longer run's trace is decimated."""

FLEET, CLOCK, RECORDING, LIVE_VIEW, ROS2, SUPERVISION = (
    "Fleet", "Clock", "Recording", "Live view", "ROS 2", "Supervision"
)  # fmt: skip
"""The panels of ``fleet launch --help``, in the order shown (the Zenoh connection panel last): the options most
runs use first."""


def _option(panel: str, *names: str, **settings: Any) -> Any:
    """A ``typer.Option`` shown in ``panel`` of ``fleet launch --help``."""
    return typer.Option(*names, rich_help_panel=panel, **settings)


app = typer.Typer(help="Run fleets of robots as separate service processes over Zenoh.", no_args_is_help=True)


class RestartChoice(str, Enum):
    on_failure = "on-failure"
    never = "never"


class FleetPath(str, Enum):
    line = "line"
    circle = "circle"
    mixed = "mixed"


def _fleet(fleet_file: Path | None, robots: int | None, path: FleetPath | None, skip_invalid: bool) -> FleetConfig:
    from ..services.core.fit import refuse_unfit
    from ..services.core.traffic import refuse_overlapping_starts

    fleet = _fleet_of(fleet_file, robots, path, skip_invalid)
    refuse_overlapping_starts(fleet)  # before any process starts: a planner would refuse it alone
    refuse_unfit(fleet, source=fleet_file)  # with the lines of the robots' tables
    return fleet


def _fleet_of(fleet_file: Path | None, robots: int | None, path: FleetPath | None, skip_invalid: bool) -> FleetConfig:
    if fleet_file is not None:
        if robots is not None or path is not None:
            raise fail("give a fleet file or --robot-count/--path, not both")
        if not skip_invalid:
            return load_fleet(fleet_file)
        fleet, refused = load_fleet_refusing_invalid_robots(fleet_file)
        for message in refused:
            typer.echo(f"Error: {message}", err=True)
        return fleet
    if robots is None and path is None:
        return default_fleet()
    return generated_fleet(robots=4 if robots is None else robots, path=(path or FleetPath.mixed).value, name="fleet")


def with_model(fleet: FleetConfig, text: str) -> FleetConfig:
    """``fleet`` with ``--model``'s fields over its ``[model]`` (a robot's own ``[robots.model]`` still wins);
    a bad field or value, or a delay its timeouts do not allow, is a usage error naming the flag."""
    try:
        return msgspec.structs.replace(fleet, model=parse_model(text).over(fleet.model))
    except (ConfigError, msgspec.ValidationError) as exc:
        raise fail(f"--model {text!r}: {exc}") from None


def _viewer_address(foxglove: str | None) -> str | None:
    """``--foxglove``'s HOST:PORT, a free port chosen for 0 (so that the address printed is the one served)."""
    if foxglove is None:
        return None
    try:
        host, port = parse_address(foxglove)
    except ValueError as exc:
        raise fail(str(exc)) from None
    return f"{host}:{port or free_tcp_port()}"


def _throughput(result: RunResult) -> dict[str, float]:
    """Robot-steps per second of wall time between the first and the last odometry.

    A robot-step is one robot's step answered (the steps of its metrics), so a step's odometry sent again
    (lockstep's resend, a duplicate) is not counted twice; without metrics, the odometry received."""
    steps = [m["steps"] for m in result.metrics.values() if m is not None]
    robot_steps = float(sum(steps)) if steps else float(result.message_counts.get("odom", 0))
    wall = result.stepping_wall_s
    return {
        "robot_steps": robot_steps,
        "stepping_wall_s": wall,
        "robot_steps_per_s": robot_steps / wall if wall > 0 else 0.0,
    }


def _summary(fleet: FleetConfig, result: RunResult, clock: str, judged: Verdict) -> dict[str, object]:
    waits = _traffic_waits(result)  # shared space (docs/traffic.md): the robots it slowed
    return {
        "fleet": fleet.name,
        "clock": clock,
        "simulated_time_s": result.simulated_time,
        "interrupted": result.interrupted,
        "failures": result.failures,
        "events": result.events,
        "warnings": result.warnings,
        "messages": result.message_counts,
        "rejected": result.rejected,
        "throughput": _throughput(result),
        "exit_codes": result.exit_codes,
        "services": msgspec.to_builtins(result.services),
        "cpu_s": result.cpu_s,
        "restarts": result.restarts,
        "recording": [str(part) for part in result.recording],
        "robots": {
            rid: {
                **(m if m is not None else {"steps": 0, "status": "no complete control step received"}),
                **({"traffic_wait_s": waits[rid]} if rid in waits else {}),
                **({"min_separation_m": result.separations[rid]} if rid in result.separations else {}),
            }
            for rid, m in result.metrics.items()
        },
        "deadlocks": deadlocks_of(result.services.values()),
        "verdict": judged.to_json(),
    }


def print_run_metrics(
    fleet: FleetConfig, result: RunResult, clock: str, *, table: str = "auto"
) -> list[tuple[str, TrackingMetrics]]:
    """The table of the robots that have metrics (returned), titled with how many of the fleet's those are
    (a summary of a large fleet: ``tables.print_fleet_metrics``); the others named on stderr."""
    rows = [(rid, m) for rid, m in result.metrics.items() if m is not None]
    restarted = ", ".join(f"{name} {n}" for name, n in result.restarts.items() if n)
    print_fleet_metrics(
        rows,
        title=f"{fleet_title(fleet.name, shown=len(rows), robots=len(fleet.robots))}, {clock}",
        caption=f"restarts: {restarted}" if restarted else None,
        table=table,
    )
    missing = [rid for rid, m in result.metrics.items() if m is None]
    if missing:
        shown = ", ".join(missing[:10]) + (f" and {len(missing) - 10:,} more" if len(missing) > 10 else "")
        typer.echo(f"No complete control step from: {shown}", err=True)
    return rows


def _traffic_waits(result: RunResult) -> dict[str, float]:
    """Each robot shared space slowed, and for how long (s), as its planner last said (docs/traffic.md)."""
    return {
        rid: wait
        for h in result.services.values() if isinstance(h, PlannerHealth)
        for rid, wait in (h.traffic_waits or {}).items()
    }  # fmt: skip


def print_shared_space(result: RunResult) -> None:
    """``shared_space_table`` of a launched run."""
    shared_space_table(result.separations, _traffic_waits(result))


@app.command()
@zenoh_connection(mode_help=None, scouting=False)  # the hub is a router, apart from the LAN
def launch(
    fleet_file: Annotated[
        Path | None, typer.Argument(metavar="FILE", help="Fleet file (TOML). Default: a small mixed demo fleet.")
    ] = None,
    robot_count: Annotated[
        int | None,
        _option(
            FLEET,
            min=1,
            metavar="N",
            help="Generate a fleet of N robots (4 if only --path is given) instead of reading a file.",
        ),
    ] = None,
    path: Annotated[FleetPath | None, _option(FLEET, help="Paths of a generated fleet (default: mixed).")] = None,
    duration: Annotated[float, _option(FLEET, metavar="SECONDS", help="Simulated time of the run, s.")] = 20.0,
    json_out: Annotated[
        Path | None,
        _option(
            FLEET,
            "--json-out",
            metavar="FILE",
            help="Write the run's summary and each robot's metrics to this JSON file.",
        ),
    ] = None,
    until_done: Annotated[
        bool,
        _option(FLEET, "--until-done", help="End the run once every robot's missions are done (or at --duration)."),
    ] = False,
    table: Annotated[TableChoice, in_panel(TableOption, FLEET)] = TableChoice.auto,
    trace_dir: Annotated[
        Path | None,
        _option(
            FLEET,
            metavar="DIR",
            help="Write each robot's run as CSV (simulate --trace columns); beyond 30000 steps, every 2nd, 4th... row.",
        ),
    ] = None,
    log_dir: Annotated[
        Path | None,
        _option(FLEET, metavar="DIR", help="Where the services' logs go (default: a new temporary folder)."),
    ] = None,
    model: Annotated[
        str | None,
        _option(
            FLEET,
            metavar="FIELD=VALUE,...",
            help="The simulated robots' model, over the fleet file's \\[model]: e.g. lag=0.2,latency=0.04 "
            "(slip=LOW:HIGH a range; fields and equations: docs/controller.md, Robot models).",
        ),
    ] = None,
    skip_invalid_robots: Annotated[
        bool,
        _option(
            FLEET,
            "--skip-invalid-robots",
            help="Refuse only the robots whose tables are invalid (each with an error) and run the rest.",
        ),
    ] = False,
    shards: Annotated[
        int | None,
        _option(
            FLEET,
            metavar="K",
            help="Split the fleet into K shards (robots dealt round-robin), each its own planner-i, controller-i "
            "and robot-sim-i on keys of its own (docs/scaling.md); 1 <= K <= robots.",
        ),
    ] = None,
    controllers: Annotated[
        int | None,
        _option(
            FLEET,
            min=1,
            metavar="N",
            help="Controller processes sharing the fleet, robots dealt round-robin (default: 1; K with --shards).",
        ),
    ] = None,
    robot_sims: Annotated[
        int | None,
        _option(
            FLEET, min=1, metavar="N", help="Robot-simulator processes sharing the fleet (default: 1; K with --shards)."
        ),
    ] = None,
    wire: Annotated[WireChoice, in_panel(WireOption, FLEET)] = WireChoice.columns,
    clock: Annotated[
        ClockChoice, _option(CLOCK, help="real-time (wall clock at 1/dt) or lockstep (deterministic).")
    ] = ClockChoice.real_time,
    start_delay: Annotated[
        float,
        _option(CLOCK, metavar="SECONDS", help="Real time: seconds between launch and the paths' start."),
    ] = 3.0,
    record: Annotated[
        Path | None, _option(RECORDING, metavar="FILE", help="Record every message to this MCAP file.")
    ] = None,
    derived_rate: Annotated[
        float | None,
        _option(
            RECORDING,
            min=0.0,
            metavar="HZ",
            help="The rate of the recording's derived Foxglove channels, by the messages' stamps (0: every step; "
            "the raw channels keep every message). Default: 10 Hz, less above 2,000 robots (20,000 robot rows "
            "a second: 2 Hz at 10,000).",
        ),
    ] = None,
    flush_interval: Annotated[float | None, in_panel(FlushIntervalOption, RECORDING)] = None,
    foxglove: Annotated[
        str | None,
        _option(
            LIVE_VIEW,
            metavar="[HOST:]PORT",
            help="Serve the run live to Foxglove (the viewer service) on this address: --foxglove 8765 (on "
            "127.0.0.1) or --foxglove 0.0.0.0:8765. Default: off.",
        ),
    ] = None,
    foxglove_publish: Annotated[bool, _option(LIVE_VIEW, "--foxglove-publish", help=PUBLISH_HELP)] = False,
    foxglove_publish_any: Annotated[
        bool, _option(LIVE_VIEW, "--foxglove-publish-any", help=PUBLISH_REMOTE_HELP)
    ] = False,
    scheduling: Annotated[
        SchedulingChoice | None,
        _option(
            LIVE_VIEW,
            help="Of the recorder and the viewer: idle runs their loops in Linux's SCHED_IDLE class, so they never "
            "delay a command; normal: as every other thread. Default: idle in real time, normal in lockstep.",
        ),
    ] = None,
    ros2_connect: Annotated[list[str] | None, in_panel(Ros2ConnectOption, ROS2)] = None,
    restart: Annotated[
        RestartChoice,
        _option(
            SUPERVISION,
            help="on-failure: restart a service that dies (a signal or a non-zero exit) before the end, backing "
            "off 0.5 s doubling to 5 s, at most 5 times in 60 s; never: its death ends the run.",
        ),
    ] = RestartChoice.on_failure,
    odometry_timeout: Annotated[float | None, in_panel(OdometryTimeoutOption, SUPERVISION)] = None,
    reference_timeout: Annotated[float | None, in_panel(ReferenceTimeoutOption, SUPERVISION)] = None,
    command_timeout: Annotated[float | None, in_panel(CommandTimeoutOption, SUPERVISION)] = None,
    max_braking: MaxBraking = Thresholds.max_braking_pct,
    max_missed: MaxMissed = Thresholds.max_missed_pct,
    max_dropped: MaxDropped = Thresholds.max_dropped_pct,
    max_never_commanded: MaxNeverCommanded = Thresholds.max_never_commanded,
    allow_kill_at_shutdown: AllowKilled = Thresholds.allow_killed_at_shutdown,
    *,
    connection: ZenohOptions,
) -> None:
    """Start the planner(s), controller(s), robot simulator(s) (and recorder) as processes and run the fleet.

    A fleet with ROS 2 robots (\\[robots.ros2]) also starts the ros2-adapter,
    which drives them over rmw_zenoh through their router (--ros2-connect, or
    the fleet file's \\[ros2] connect); they run in real time only (docs/ros2.md).

    A service that dies is restarted (--restart on-failure, told as it
    happens and counted in the table's footer): a robot-sim resumes its robots
    from their last odometry, a recorder goes on in the next file part
    (run-1.mcap, ...) and the cut part is repaired (docs/reliability.md).

    Shows the simulated time as it runs, stops every process at the end or on
    Ctrl-C (SIGINT, a grace period, then SIGTERM and SIGKILL), and prints each
    robot's tracking metrics computed from the messages of the run.

    Exit 0: the run was healthy. Exit 1: a service failed. Exit 3: the run
    ended but did not do its job, each reason on stderr and in --json-out's
    verdict: robots braking or periods missed beyond a share, control steps
    lost, robots that never received a command, a service killed at shutdown
    (the Verdict panel's thresholds; docs/reliability.md, "The verdict").

    The setting flags (--reference-timeout, ...) override the fleet file's
    \\[services] table for every service. The Zenoh options are those of the
    launcher's own session, a router the services join on loopback: --listen
    (or --connect) lets outside sessions, e.g. `fleet status`, reach the fleet.
    """
    with clear_errors():
        if duration <= 0:
            raise fail(f"--duration must be > 0 s, got {duration}")
        fleet = with_settings(
            _fleet(fleet_file, robot_count, path, skip_invalid_robots),
            odometry_timeout=odometry_timeout,
            reference_timeout=reference_timeout,
            command_timeout=command_timeout,
            flush_interval=flush_interval,
        )
        if model is not None:
            fleet = with_model(fleet, model)
        if shards is not None:
            for flag, count in (("--controllers", controllers), ("--robot-sims", robot_sims)):
                if count not in (None, shards):
                    raise fail(f"--shards {shards} runs one controller and one robot-sim per shard: not {flag} {count}")
        viewer_address = _viewer_address(foxglove)
        if foxglove_publish and viewer_address is None:
            raise fail("--foxglove-publish needs --foxglove [HOST:]PORT: the viewer it asks for")
        if viewer_address is not None:
            try:
                check_publishing(parse_address(viewer_address)[0], publish=foxglove_publish,
                                 remote=foxglove_publish_any)  # fmt: skip
            except ValueError as exc:
                raise fail(str(exc)) from None
        per_shard = shards if shards is not None else 1
        run = FleetRun(
            fleet,
            RunOptions(
                duration=duration,
                until_done=until_done,
                clock=clock.value,
                record=record,
                derived_rate=derived_rate,
                connection=connection,
                controllers=per_shard if controllers is None else controllers,
                robot_sims=per_shard if robot_sims is None else robot_sims,
                shards=shards,
                wire=wire.value,
                start_delay=start_delay,
                log_dir=log_dir,
                ros2_connect=tuple(ros2_connect) if ros2_connect else None,
                restart=restart.value,
                foxglove=viewer_address,
                foxglove_publish=foxglove_publish,
                foxglove_publish_any=foxglove_publish_any,
                trace_rows=TRACE_ROWS if trace_dir is not None else 0,
                scheduling=None if scheduling is None else scheduling.value,
            ),
        )
        if viewer_address is not None:
            address, *links = urls(*parse_address(viewer_address))
            typer.echo(f"Foxglove: open connection {address} (or {' or '.join(links)})", err=True)

        def request_stop(_signum: int, _frame: object) -> None:
            run.stop.set()

        typer.echo(f"Service logs: {run.log_dir}")  # where to look while it runs, not only when it fails
        previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            with Progress(
                TextColumn(f"[bold]{fleet.name}[/] {clock.value}"),
                BarColumn(),
                TextColumn("{task.completed:.1f}/{task.total:.0f} s simulated"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[pace]}"),  # real time: the rate commands come at, and an overload
                transient=True,
            ) as bar:
                task = bar.add_task("run", total=duration, pace="")
                result = run.run(
                    progress=lambda t: bar.update(task, completed=t, pace=run.pace_line()),
                    on_event=lambda event: bar.console.print(f"[yellow]{event}[/]"),
                )
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

        rows = [(rid, m) for rid, m in result.metrics.items() if m is not None]
        if rows or not result.failures:
            # A run that a failure ended before any control step (e.g. a ros2-adapter that could not reach the
            # robots' router) has no metrics: an empty table would only hide the error printed below.
            print_run_metrics(fleet, result, clock.value, table=table.value)
            print_shared_space(result)
        if trace_dir is not None:
            origin = 0.0 if clock is ClockChoice.lockstep else run.epoch
            assert run.monitor is not None
            for rid, _ in rows:
                write_columns_csv(run.monitor.robot_columns(rid, time_origin=origin), trace_dir / f"{rid}.csv")
        limits = thresholds(braking=max_braking, missed=max_missed, dropped=max_dropped,
                            never_commanded=max_never_commanded, allow_killed=allow_kill_at_shutdown)  # fmt: skip
        judged = verdict(result.figures, limits) if result.figures is not None else Verdict([], {}, limits)
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(json.dumps(_summary(fleet, result, clock.value, judged), indent=2))
        for warning in result.warnings:
            typer.echo(f"Warning: {warning} (its log: {result.log_dir})", err=True)
        if result.interrupted:
            typer.echo("Interrupted: every service stopped.", err=True)
        if result.failures:
            for failure in result.failures:
                typer.echo(f"Error: {failure}", err=True)
            typer.echo(f"Service logs: {result.log_dir}", err=True)
            raise typer.Exit(1)
        report(judged, interrupted=result.interrupted)
        if not judged.healthy and not result.interrupted:  # Ctrl-C: stopped as asked, the reasons told all the same
            typer.echo(f"Service logs: {result.log_dir}", err=True)
            raise typer.Exit(UNHEALTHY)


def _health_rows(answers: list[HealthAnswer]) -> Table:
    table = Table(title="Fleet health")
    columns = ("fleet", "service", "name", "uptime s", "received", "sent", "rejected", "robots", "peers lost")
    for column in (*columns, "pace Hz", "dropped"):
        table.add_column(column, no_wrap=True)
    for h in sorted(answers, key=lambda h: (h.fleet, role_of(h), h.name)):
        states = Counter(str(getattr(robot, "state", "?")) for robot in (h.robots or {}).values())
        lost = ", ".join(h.peers.lost) if h.peers is not None else ""
        table.add_row(
            h.fleet,
            role_of(h),
            h.name,
            f"{h.uptime_s:.1f}",
            str(h.received),
            str(h.sent),
            ", ".join(f"{k}: {v}" for k, v in h.rejected.items()) or "0",
            ", ".join(f"{n} {s}" for s, n in sorted(states.items())) or "-",
            lost or "-",
            *pace_cells(h.pacing),
        )
    return table


def pace_cells(pacing: Pacing | None) -> tuple[str, str]:
    """A real-time loop's pace as ``fleet status`` shows it: its rate of its period's, and the periods it
    dropped (those of the last window, and ``overloaded`` while it drops)."""
    if pacing is None:
        return "-", "-"
    rate = f"{pacing.effective_hz:.1f} of {pacing.rate_hz:g}"
    if not pacing.dropped:
        return rate, "0"
    recent = f"{pacing.dropped_recent:,} in the last {pacing.window_s:g} s, overloaded" if pacing.overloaded else ""
    return rate, f"{pacing.dropped:,}" + (f" ({recent})" if recent else "")


def _ros2_rows(answers: list[HealthAnswer]) -> Table | None:
    """One row per ROS 2 robot of the ros2-adapters that answered: its state and the cmd_vel type matched."""
    table = Table(title="ROS 2 robots")
    for column in ("robot", "adapter", "state", "why", "cmd_vel type", "odometry in", "commands out", "held"):
        table.add_column(column, no_wrap=True)
    rows = 0
    for h in sorted((h for h in answers if isinstance(h, Ros2AdapterHealth)), key=lambda h: h.name):
        for rid, robot in sorted((h.robots or {}).items()):
            state = "waiting for odometry" if robot.state == "waiting" and not robot.odometry else robot.state
            table.add_row(
                rid, h.name, state, robot.reason, robot.cmd_vel_type, str(robot.odometry), str(robot.commands),
                str(robot.held),
            )  # fmt: skip
            rows += 1
    return table if rows else None


def _mission_rows(answers: list[HealthAnswer]) -> Table | None:
    """One row per robot a planner that answered has given a mission: the mission, its state, how far."""
    table = Table(title="Missions")
    for column in ("robot", "planner", "mission", "kind", "state", "progress", "to go m"):
        table.add_column(column, no_wrap=True, justify="right" if column in ("progress", "to go m") else "left")
    rows = 0
    for h in sorted((h for h in answers if isinstance(h, PlannerHealth)), key=lambda h: h.name):
        for rid, robot in sorted((h.robots or {}).items()):
            if not robot.mission:
                continue
            table.add_row(rid, h.name, robot.mission, robot.mission_kind, robot.mission_state,
                          f"{100 * robot.progress:.0f} %", f"{robot.distance_to_go_m:.2f}")  # fmt: skip
            rows += 1
    return table if rows else None


def deadlocks_of(answers: Iterable[HealthAnswer]) -> list[list[str]]:
    """The deadlocks the planners report (each planner sees the whole fleet's: one list, each once)."""
    seen = {tuple(group) for h in answers if isinstance(h, PlannerHealth) for group in h.deadlocks or []}
    return [list(group) for group in sorted(seen)]


def _traffic_rows(answers: list[HealthAnswer]) -> Table | None:
    """One row per robot shared space holds back (docs/traffic.md): why, and the fleet's deadlocks."""
    table = Table(title="Traffic")
    for column in ("robot", "planner", "held back"):
        table.add_column(column, no_wrap=True)
    rows = 0
    for h in sorted((h for h in answers if isinstance(h, PlannerHealth)), key=lambda h: h.name):
        for rid, robot in sorted((h.robots or {}).items()):
            if robot.traffic:
                table.add_row(rid, h.name, robot.traffic)
                rows += 1
    deadlocks = deadlocks_of(answers)
    if deadlocks:
        table.caption = "deadlocks: " + "; ".join(", ".join(group) for group in deadlocks)
    return table if rows else None


def _ask_health(session: zenoh.Session, fleet_name: str, timeout: float) -> tuple[list[HealthAnswer], list[str]]:
    """Every service's health answer, decoded into its role's Struct; and, for each reply that is no health
    answer (not JSON, another shape, a role this zentrack does not know, an error reply), where it came from
    and why it was refused."""
    answers: list[HealthAnswer] = []
    refused: list[str] = []
    for reply in session.get(
        health_all(fleet_name),
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        timeout=timeout,
    ):
        if reply.ok is None:
            error = reply.err.payload.to_string() if reply.err is not None else "no sample"
            refused.append(f"an error reply: {error[:200]}")
            continue
        try:
            answers.append(decode_health(reply.ok.payload.to_bytes()))
        except msgspec.DecodeError as exc:
            refused.append(f"{reply.ok.key_expr}: {str(exc)[:200]}")
    return answers, refused


@app.command()
@zenoh_connection()
def status(
    fleet_name: Annotated[
        str, typer.Option("--fleet-name", metavar="NAME", help="Fleet to ask; '*' for every fleet.")
    ] = "*",
    timeout: Annotated[float, typer.Option(metavar="SECONDS", help="How long to wait for answers, s.")] = 2.0,
    json_out: Annotated[
        bool,
        typer.Option("--json", help="Print the answers as JSON instead: a list of HealthAnswer (schemas/jsonschema)."),
    ] = False,
    *,
    connection: ZenohOptions,
) -> None:
    """Ask every service of a fleet for its health (uptime, messages, rejections, robots) and show a table.

    A fleet with ROS 2 robots gets a second table: each robot's state as its
    ros2-adapter sees it (waiting for odometry, tracking, braking, stopped,
    and why) and the cmd_vel type it was matched with. Robots given missions
    get a table of their missions (zentrack mission status has more).

    To reach a fleet started with `fleet launch --listen ENDPOINT`, pass
    `--connect ENDPOINT`.
    """
    with clear_errors():
        with open_session(connection) as session:
            # A new session learns its routes as declarations arrive; wait until
            # the set of live services stops growing before asking them.
            settle_services(session, fleet_name, deadline=time.monotonic() + timeout)
            answers, refused = _ask_health(session, fleet_name, timeout)
        for why in refused:  # a reply that is no health answer is told, and the others are shown all the same
            typer.echo(f"Warning: refused a reply that is no health answer: {why}", err=True)
        if json_out:
            typer.echo(json.dumps(msgspec.to_builtins(answers), indent=2))
            return
        if not answers:
            refused_too = f" ({plural(len(refused), 'reply', 'replies')} refused)" if refused else ""
            raise fail(f"no service of fleet {fleet_name!r} answered within {timeout:g} s{refused_too}", code=1)
        console = Console(width=max(Console().width, 140))
        console.print(_health_rows(answers))
        ros2 = _ros2_rows(answers)
        if ros2 is not None:
            console.print(ros2)
        missions = _mission_rows(answers)
        if missions is not None:
            console.print(missions)
        traffic = _traffic_rows(answers)
        if traffic is not None:
            console.print(traffic)
