"""The service commands: ``zentrack planner``, ``controller``, ``robot-sim``, ``ros2-adapter``.

Each runs one service in this process until SIGINT or SIGTERM.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import msgspec
import typer
import zenoh

from ..schemas.fleet import FleetConfig
from ..schemas.messages import is_valid_name
from ..services.fleet.respawn import read_resume
from ..services.runtime.epoch import DEFAULT_START_DELAY_S, StoppedWaiting, follower_epoch, planner_epoch
from ..services.runtime.service import Service, run_service
from ..services.runtime.transport import ZenohOptions
from .errors import clear_errors, fail
from .options import (
    ClockChoice,
    ClockOption,
    CommandTimeoutOption,
    EpochOption,
    FleetOption,
    NameOption,
    OdometryTimeoutOption,
    ReferenceTimeoutOption,
    RobotsOption,
    Ros2ConnectOption,
    StartDelayOption,
    WireChoice,
    WireOption,
    fleet_from,
    robot_list,
)
from .zenoh_options import zenoh_connection

if TYPE_CHECKING:
    from ..services.planner.node import Planner
    from ..services.robot_sim.node import RobotSim


def the_epoch(
    session: zenoh.Session, config: FleetConfig, clock: ClockChoice, epoch: float | None, stop: threading.Event
) -> float | None:
    """A follower's epoch (robot-sim): ``--epoch``, else the planner's, asked for at most the fleet's
    ``startup_timeout``; lockstep needs none."""
    if clock is ClockChoice.lockstep:
        return epoch
    return follower_epoch(session, config.name, given=epoch, timeout=config.services.startup_timeout, stop=stop)


def run_until_stopped(
    build: Callable[[zenoh.Session], Service], connection: ZenohOptions, stop: threading.Event
) -> int:
    """``run_service`` with ``stop`` shared with ``build``: a signal while it waits for the epoch ends it cleanly."""
    try:
        return run_service(build, connection, stop=stop)
    except StoppedWaiting:
        return 0


def sender_list(flag: str, value: str | None) -> list[str] | None:
    """The service names of a ``--...-from`` list, each checked (None: every sender)."""
    if value is None:
        return None
    names = [name.strip() for name in value.split(",")]
    for name in names:
        if not is_valid_name(name):
            raise fail(f"{flag}: {name!r} is not a service name (1-64 letters, digits, '-' or '_')")
    return names


@zenoh_connection()
def planner(
    fleet: FleetOption = None,
    clock: ClockOption = ClockChoice.real_time,
    epoch: EpochOption = None,
    name: NameOption = None,
    wire: WireOption = WireChoice.columns,
    start_delay: StartDelayOption = DEFAULT_START_DELAY_S,
    robots: RobotsOption = None,
    odometry_from: Annotated[
        str | None,
        typer.Option(
            metavar="NAMES",
            help="Lockstep: hear batched odometry only from these robot-sims (comma-separated --name values), "
            "e.g. a shard's own: no other shard's odometry batch then crosses to this host or is decoded here. "
            "Default: every sender. Per-robot odometry is heard from anyone. Real time: not used.",
        ),
    ] = None,
    mission_journal: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            help="Keep every accepted mission in this file (JSON lines, on disk before the reply) and, when "
            "started again with it, give them again: a restarted planner keeps its missions. It must be this "
            "planner's, of this run (fleet, --name, --clock, epoch). fleet launch gives one in its --log-dir.",
        ),
    ] = None,
    *,
    connection: ZenohOptions,
) -> None:
    """Publish every robot's reference posture along its path, one batch per step.

    The batch goes on zentrack/<fleet>/@batch/reference/<name> (--wire columns,
    the default, or batch); an outside robot's reference also goes on its own
    key, zentrack/<fleet>/<robot>/reference, where it reads it (docs/protocol.md).
    --wire robot puts every robot's reference on its own key instead.

    With --robots, a shard's planner: it plans and publishes only those robots
    (its batch holds no other), and in lockstep answers only their odometry.
    Several planners of one fleet need distinct --name values.

    Real time: answers the fleet's epoch on zentrack/<fleet>/@epoch; without
    --epoch it takes the epoch another planner answers, or now + --start-delay.
    Planners of one fleet started at the same moment give them all the same
    --epoch (fleet launch does).
    """
    with clear_errors():
        config = fleet_from(fleet)
        from ..services.core.fit import refuse_unfit  # the planner's modules: only the planner imports them

        refuse_unfit(config, source=fleet)  # the planner would refuse it too, without the tables' lines
        ids = robot_list(robots, config)
        senders = sender_list("--odometry-from", odometry_from)
        from ..services.planner.node import Planner  # each service imports only its own node: a fast start

        def build(session: zenoh.Session) -> Planner:
            chosen = epoch
            if clock is ClockChoice.real_time:
                chosen = planner_epoch(session, config.name, given=epoch, start_delay=start_delay)
            return Planner(
                session, config, clock=clock.value, epoch=chosen, name=name or "planner", wire=wire.value,
                robots=ids, odometry_from=senders, journal=mission_journal,
            )  # fmt: skip

        raise typer.Exit(run_service(build, connection))


@zenoh_connection()
def controller(
    fleet: FleetOption = None,
    clock: ClockOption = ClockChoice.real_time,
    robots: RobotsOption = None,
    name: NameOption = None,
    odometry_timeout: OdometryTimeoutOption = None,
    reference_timeout: ReferenceTimeoutOption = None,
    odometry_from: Annotated[
        str | None,
        typer.Option(
            metavar="NAMES",
            help="Hear batched odometry only from these robot-sims (comma-separated --name values), e.g. a "
            "shard's own: its batches then never cross to this controller's host from other shards. "
            "Default: every sender. Per-robot odometry is heard from anyone.",
        ),
    ] = None,
    references_from: Annotated[
        str | None,
        typer.Option(
            metavar="NAMES",
            help="Hear batched references only from these planners (comma-separated --name values), e.g. a "
            "shard's own planner (planner --robots): no other shard's reference batch is then decoded here or "
            "crosses to this host. Default: every planner. Per-robot references are heard from anyone.",
        ),
    ] = None,
    *,
    connection: ZenohOptions,
) -> None:
    """Answer each robot's odometry with an acceleration command, on the wire the odometry came by."""
    with clear_errors():
        config = fleet_from(fleet, odometry_timeout=odometry_timeout, reference_timeout=reference_timeout)
        ids = robot_list(robots, config)
        senders = sender_list("--odometry-from", odometry_from)
        planners = sender_list("--references-from", references_from)
        from ..services.controller.node import Controller

        raise typer.Exit(
            run_service(
                lambda s: Controller(
                    s,
                    config,
                    clock=clock.value,
                    robots=ids,
                    name=name or "controller",
                    odometry_from=senders,
                    references_from=planners,
                ),
                connection,
            )
        )


@zenoh_connection()
def robot_sim(
    fleet: FleetOption = None,
    clock: ClockOption = ClockChoice.real_time,
    robots: RobotsOption = None,
    epoch: EpochOption = None,
    command_timeout: CommandTimeoutOption = None,
    duration: Annotated[
        float | None,
        typer.Option(metavar="SECONDS", help="Stop after this much simulated time, s (default: run until stopped)."),
    ] = None,
    name: NameOption = None,
    wire: WireOption = WireChoice.columns,
    commands_from: Annotated[
        str | None,
        typer.Option(
            metavar="NAMES",
            help="Hear batched commands only from these controllers (comma-separated --name values), e.g. a "
            "shard's own: no other shard's command batch then crosses to this host or is decoded here. "
            "Default: every controller. Per-robot commands are heard from anyone.",
        ),
    ] = None,
    resume: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            help="Start each robot listed in this JSON file (a list of Odometry messages: the last each "
            "published) from that posture and velocity, at the step after its seq; the others start as usual. "
            "The launcher writes it when it restarts a robot-sim.",
        ),
    ] = None,
    *,
    connection: ZenohOptions,
) -> None:
    """Simulate the fleet's robots (not the external ones) and publish their odometry."""
    with clear_errors():
        config = fleet_from(fleet, command_timeout=command_timeout)
        ids = robot_list(robots, config)
        controllers = sender_list("--commands-from", commands_from)
        try:
            last = read_resume(resume) if resume is not None else []
        except (OSError, msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise fail(f"--resume {resume}: {exc}") from None
        stop = threading.Event()
        from ..services.robot_sim.node import RobotSim

        def build(session: zenoh.Session) -> RobotSim:
            return RobotSim(
                session,
                config,
                clock=clock.value,
                robots=ids,
                epoch=the_epoch(session, config, clock, epoch, stop),
                duration=duration,
                name=name or "robot-sim",
                wire=wire.value,
                resume=last,
                commands_from=controllers,
            )

        raise typer.Exit(run_until_stopped(build, connection, stop))


@zenoh_connection()
def ros2_adapter(
    fleet: FleetOption = None,
    clock: ClockOption = ClockChoice.real_time,
    robots: RobotsOption = None,
    ros2_connect: Ros2ConnectOption = None,
    odometry_timeout: OdometryTimeoutOption = None,
    command_timeout: CommandTimeoutOption = None,
    name: NameOption = None,
    *,
    connection: ZenohOptions,
) -> None:
    """Drive the fleet's ROS 2 robots over rmw_zenoh: their Odometry in, velocity commands out (docs/ros2.md).

    Joins the robots' ROS 2 graph with a session of its own (a client of their
    router, --ros2-connect) and the fleet with the Zenoh options below. Each
    robot's nav_msgs/msg/Odometry goes to the controller on the robot's keys,
    and each acceleration command comes back as a Twist or TwistStamped on its
    cmd_vel, every step within the robot's acceleration box. Nothing is
    installed on the robot. On SIGINT or SIGTERM every robot is ramped to zero
    and left commanded to zero.
    """
    with clear_errors():
        config = fleet_from(fleet, odometry_timeout=odometry_timeout, command_timeout=command_timeout)
        if clock is ClockChoice.lockstep:
            raise fail("--clock lockstep: ROS 2 robots run in real time (a real robot cannot wait at step k)")
        if not config.ros2_robots:
            raise fail("the fleet has no ROS 2 robot: give a robot a [robots.ros2] table (docs/ros2.md)")
        ids = robot_list(robots, config)
        for rid in ids or ():
            if config.robot(rid).ros2 is None:
                raise fail(f"--robots: {rid!r} is not a ROS 2 robot (it has no [robots.ros2] table)")
        endpoints = tuple(ros2_connect) if ros2_connect else None
        from ..services.ros2.node import Ros2Adapter  # rosbags' type stores: only the adapter needs them

        raise typer.Exit(
            run_service(
                lambda s: Ros2Adapter(s, config, robots=ids, ros2_connect=endpoints, name=name or "ros2-adapter"),
                connection,
            )
        )
