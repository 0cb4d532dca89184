"""``zentrack mission``: give a running fleet's robots work, and see how it goes.

``send`` puts a mission to the planner that serves the robot (a get on
``zentrack/<fleet>/<robot>/mission``, docs/protocol.md) and prints its reply;
``status`` asks the planners for each robot's mission; ``cancel`` stops the
robot's mission (a ``stop``: it brakes on its path and holds).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Annotated

import msgspec
import typer
from rich.console import Console
from rich.table import Table

from ..schemas.config import RouteSegment
from ..schemas.errors import ConfigError
from ..schemas.missions import (
    MAX_TRAJECTORY_SAMPLES,
    Goto,
    Mission,
    MissionReply,
    MissionStatus,
    Route,
    Stop,
    Trajectory,
    Waypoints,
)
from ..schemas.trajectory import read_trajectory
from ..services.runtime.mission_client import ask_mission, mission_states
from ..services.runtime.service import settle_services
from ..services.runtime.transport import ZenohOptions, open_session
from .errors import clear_errors, fail
from .zenoh_options import zenoh_connection

app = typer.Typer(
    help="Give a running fleet's robots missions (goals, waypoints, routes, trajectories, stops) and follow them.",
    no_args_is_help=True,
)

ACCEPTED, REFUSED, NO_ANSWER = 0, 1, 2
"""``mission send`` and ``cancel`` exit with these: the planner took it; it said no (why on stderr); no
planner answered."""

RobotArgument = Annotated[str, typer.Argument(metavar="ROBOT", help="The robot's id.")]
FleetOption = Annotated[
    str, typer.Option("--fleet-name", metavar="NAME", help="The robot's fleet ('*': whichever has it).")
]
TimeoutOption = Annotated[float, typer.Option(metavar="SECONDS", help="How long to wait for the planner, s.", min=0.1)]


class _RouteFile(msgspec.Struct, forbid_unknown_fields=True):
    route: list[RouteSegment]


def parse_goto(text: str) -> Goto:
    """``X,Y,THETA_DEG`` → a goto (θ in degrees on the command line, radians on the wire)."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ConfigError(f"--goto wants X,Y,THETA_DEG (metres, metres, degrees), got {text!r}")
    x, y, theta = (_number("--goto", part) for part in parts)
    return Goto(x=x, y=y, theta=math.radians(theta))


def parse_waypoints(text: str) -> list[tuple[float, float]]:
    """``"X,Y X,Y ..."`` → points."""
    points = []
    for chunk in text.split():
        parts = chunk.split(",")
        if len(parts) != 2:
            raise ConfigError(f"--waypoints wants points X,Y separated by spaces, got {chunk!r} in {text!r}")
        points.append((_number("--waypoints", parts[0]), _number("--waypoints", parts[1])))
    if not points:
        raise ConfigError('--waypoints needs at least one point, "X,Y X,Y ..."')
    return points


def _number(flag: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{flag}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{flag}: {text!r} is not a finite number")
    return value


def read_route(path: Path) -> list[RouteSegment]:
    """A route file: ``route = [ { line = 5.0 }, { arc = 90.0, radius = 3.0 } ]``, the fleet file's pieces."""
    try:
        return msgspec.toml.decode(path.read_bytes(), type=_RouteFile).route
    except OSError as exc:
        raise ConfigError(f"--route {path}: {exc.strerror}") from None
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ConfigError(f"--route {path}: {exc}") from None


def read_trajectory_mission(path: Path, speed: float | None, append: bool) -> Trajectory:
    """A trajectory CSV (``t,x,y,theta,v,omega``, the fleet file's trajectory) as a mission: its rows
    checked as the fleet file's are (errors name ``file:line``), then as a mission's (first at rest)."""
    samples = read_trajectory(path)  # ConfigError with path:line
    if len(samples) > MAX_TRAJECTORY_SAMPLES:
        raise ConfigError(
            f"--trajectory {path}: {len(samples)} samples, a mission takes at most {MAX_TRAJECTORY_SAMPLES}"
        )
    try:
        return Trajectory(samples=samples, speed=speed, append=append)
    except ValueError as exc:
        raise ConfigError(f"--trajectory {path}: {exc}") from None


def _ask(
    connection: ZenohOptions, fleet_name: str, robot: str, mission: Mission, timeout: float
) -> MissionReply | None:
    deadline = time.monotonic() + timeout
    with open_session(connection) as session:
        settle_services(session, fleet_name, deadline=min(deadline, time.monotonic() + timeout / 2))
        return ask_mission(session, fleet_name, robot, mission, timeout=deadline - time.monotonic())


def _answer(reply: MissionReply | None, robot: str, json_out: bool) -> None:
    """Print the reply and exit with its code (``ACCEPTED``, ``REFUSED``, ``NO_ANSWER``)."""
    if reply is None:
        raise fail(f"no planner answered for robot {robot!r} (is its fleet running? --connect, --fleet-name)",
                   code=NO_ANSWER)  # fmt: skip
    if json_out:
        typer.echo(json.dumps(msgspec.to_builtins(reply)))
    elif reply.accepted:
        typer.echo(f"{reply.robot}: {reply.kind} accepted as {reply.mission}, from step {reply.step}")
    if not reply.accepted:
        typer.echo(f"Error: {reply.robot}: refused: {reply.reason}", err=True)
        raise typer.Exit(REFUSED)


@app.command()
@zenoh_connection()
def send(
    robot: RobotArgument,
    goto: Annotated[
        str | None,
        typer.Option(metavar="X,Y,THETA_DEG", help="Drive to this pose (m, m, degrees) and rest there."),
    ] = None,
    waypoints: Annotated[
        str | None,
        typer.Option(metavar='"X,Y X,Y ..."', help="Pass through these points in turn and rest at the last."),
    ] = None,
    route: Annotated[
        Path | None,
        typer.Option(metavar="FILE", help="Drive this route (TOML: route = [ { line = 5.0 }, ... ]) from here."),
    ] = None,
    trajectory: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            help="Follow these time-stamped samples (CSV t,x,y,theta,v,omega; the first at rest), "
            "after driving to the first.",
        ),
    ] = None,
    stop: Annotated[bool, typer.Option("--stop", help="Brake to rest on the current path and hold.")] = False,
    speed: Annotated[
        float | None,
        typer.Option(
            metavar="M/S",
            help="Cruise speed (default: the robot's v_ref; for --trajectory, of the drive to its first sample).",
        ),
    ] = None,
    append: Annotated[
        bool, typer.Option("--append", help="Queue it after the robot's current mission instead of replacing it.")
    ] = False,
    fleet_name: FleetOption = "*",
    timeout: TimeoutOption = 3.0,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the reply as one JSON object (robot, accepted, mission, ...).")
    ] = False,
    *,
    connection: ZenohOptions,
) -> None:
    """Send a robot one mission: --goto, --waypoints, --route, --trajectory or --stop.

    The planner that serves the robot plans it from where the robot's
    reference is, within half the acceleration box, and says at which step it
    takes effect. Exit 0: accepted; 1: refused (the reason on stderr); 2: no
    planner answered.
    """
    with clear_errors():
        options = (("--goto", goto), ("--waypoints", waypoints), ("--route", route), ("--trajectory", trajectory))
        given = [name for name, value in options if value]
        given += ["--stop"] if stop else []
        if len(given) != 1:
            raise fail(
                f"give one of --goto, --waypoints, --route, --trajectory, --stop (got {', '.join(given) or 'none'})"
            )
        mission: Mission
        if goto is not None:
            target = parse_goto(goto)
            mission = Goto(x=target.x, y=target.y, theta=target.theta, speed=speed, append=append)
        elif waypoints is not None:
            mission = Waypoints(points=parse_waypoints(waypoints), speed=speed, append=append)
        elif route is not None:
            mission = Route(pieces=read_route(route), speed=speed, append=append)
        elif trajectory is not None:
            mission = read_trajectory_mission(trajectory, speed, append)
        else:
            mission = Stop(speed=speed, append=append)
        # Checked as the planner will: a mission that cannot decode there is refused here, with its field.
        mission = msgspec.json.decode(msgspec.json.encode(mission), type=type(mission))
        reply = _ask(connection, fleet_name, robot, mission, timeout)
    _answer(reply, robot, json_out)


@app.command()
@zenoh_connection()
def cancel(
    robot: RobotArgument,
    fleet_name: FleetOption = "*",
    timeout: TimeoutOption = 3.0,
    json_out: Annotated[bool, typer.Option("--json", help="Print the reply as one JSON object.")] = False,
    *,
    connection: ZenohOptions,
) -> None:
    """Cancel the robot's missions: it brakes to rest on its path and holds (a stop mission).

    Exit 0: accepted; 1: refused; 2: no planner answered.
    """
    with clear_errors():
        reply = _ask(connection, fleet_name, robot, Stop(), timeout)
    _answer(reply, robot, json_out)


@app.command()
@zenoh_connection()
def status(
    robot: Annotated[str | None, typer.Argument(metavar="ROBOT", help="One robot (default: every robot).")] = None,
    fleet_name: FleetOption = "*",
    timeout: TimeoutOption = 2.0,
    json_out: Annotated[
        bool,
        typer.Option("--json", help="Print a JSON list: robot, mission, kind, state, progress, distance_to_go_m."),
    ] = False,
    *,
    connection: ZenohOptions,
) -> None:
    """Each robot's mission as its planner has it: queued, active, done or cancelled, and how far along.

    Exit 2 when no planner answered.
    """
    with clear_errors():
        statuses = _statuses(connection, fleet_name, robot, timeout)
    if not statuses:
        raise fail(f"no planner answered for {robot or 'any robot'} in fleet {fleet_name!r}", code=NO_ANSWER)
    if json_out:
        rows = [
            {
                "robot": s.robot_id,
                "mission": s.mission,
                "kind": s.kind,
                "state": s.state,
                "progress": s.progress,
                "distance_to_go_m": s.distance_to_go_m,
                "step": s.seq,
            }
            for s in statuses
        ]
        typer.echo(json.dumps(rows))
        return
    table = Table(title="Missions")
    for column in ("robot", "mission", "kind", "state", "progress", "to go m"):
        table.add_column(column, justify="right" if column in ("progress", "to go m") else "left")
    for s in statuses:
        table.add_row(s.robot_id, s.mission or "-", s.kind or "-", s.state, f"{100 * s.progress:.0f} %",
                      f"{s.distance_to_go_m:.2f}")  # fmt: skip
    Console().print(table)


def _statuses(connection: ZenohOptions, fleet_name: str, robot: str | None, timeout: float) -> list[MissionStatus]:
    deadline = time.monotonic() + timeout
    with open_session(connection) as session:
        settle_services(session, fleet_name, deadline=min(deadline, time.monotonic() + timeout / 2))
        return mission_states(session, fleet_name, robot, timeout=deadline - time.monotonic())
