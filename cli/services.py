"""The service commands: ``zentrack planner``, ``controller``, ``robot-sim``.

Each runs one service in this process until SIGINT or SIGTERM.
"""

from __future__ import annotations

from typing import Annotated

import typer

from zentrack.cli.errors import clear_errors, fail
from zentrack.cli.options import (
    ClockChoice,
    ClockOption,
    CommandTimeoutOption,
    EpochOption,
    FleetOption,
    NameOption,
    OdometryTimeoutOption,
    ReferenceTimeoutOption,
    RobotsOption,
    WireChoice,
    WireOption,
    fleet_from,
    robot_list,
)
from zentrack.cli.zenoh_options import zenoh_connection
from zentrack.schemas.messages import is_valid_name
from zentrack.services.controller.node import Controller
from zentrack.services.planner.node import Planner
from zentrack.services.robot_sim.node import RobotSim
from zentrack.services.runtime.service import run_service
from zentrack.services.runtime.transport import ZenohOptions


@zenoh_connection()
def planner(
    fleet: FleetOption = None,
    clock: ClockOption = ClockChoice.real_time,
    epoch: EpochOption = None,
    name: NameOption = None,
    wire: WireOption = WireChoice.batch,
    *,
    connection: ZenohOptions,
) -> None:
    """Publish every robot's reference posture along its path (zentrack/<fleet>/<robot>/reference)."""
    with clear_errors():
        config = fleet_from(fleet)
        raise typer.Exit(
            run_service(
                lambda s: Planner(s, config, clock=clock.value, epoch=epoch, name=name or "planner", wire=wire.value),
                connection,
            )
        )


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
            help="Hear batched odometry only from these robot-sims (comma-separated --name values), e.g. a "
            "shard's own: its batches then never cross to this controller's host from other shards. "
            "Default: every sender. Per-robot odometry is heard from anyone."
        ),
    ] = None,
    *,
    connection: ZenohOptions,
) -> None:
    """Answer each robot's odometry with an acceleration command, on the wire the odometry came by."""
    with clear_errors():
        config = fleet_from(fleet, odometry_timeout=odometry_timeout, reference_timeout=reference_timeout)
        ids = robot_list(robots, config)
        senders = None if odometry_from is None else [s.strip() for s in odometry_from.split(",")]
        for sender in senders or ():
            if not is_valid_name(sender):
                raise fail(f"--odometry-from: {sender!r} is not a service name (1-64 letters, digits, '-' or '_')")
        raise typer.Exit(
            run_service(
                lambda s: Controller(
                    s,
                    config,
                    clock=clock.value,
                    robots=ids,
                    name=name or "controller",
                    odometry_from=senders,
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
        float | None, typer.Option(help="Stop after this much simulated time, s (default: run until stopped).")
    ] = None,
    name: NameOption = None,
    wire: WireOption = WireChoice.batch,
    *,
    connection: ZenohOptions,
) -> None:
    """Simulate the fleet's robots (not the external ones) and publish their odometry."""
    with clear_errors():
        config = fleet_from(fleet, command_timeout=command_timeout)
        ids = robot_list(robots, config)
        raise typer.Exit(
            run_service(
                lambda s: RobotSim(
                    s,
                    config,
                    clock=clock.value,
                    robots=ids,
                    epoch=epoch,
                    duration=duration,
                    name=name or "robot-sim",
                    wire=wire.value,
                ),
                connection,
            )
        )
