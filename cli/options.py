"""Options shared by the fleet services' commands and ``fleet launch``.

The Zenoh connection options are declared once, in ``cli/zenoh_options.py``,
and added to each command that opens a session by ``@zenoh_connection()``.
"""

from __future__ import annotations

import copy
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, get_args

import msgspec
import typer

from ..schemas.fleet import FleetConfig, default_fleet, load_fleet
from ..schemas.settings import SETTING_FLAGS, ServiceSettings


def in_panel(option: Any, panel: str) -> Any:
    """The ``typer.Option`` of the ``Annotated`` alias ``option`` (e.g. ``WireOption``), shown in ``panel``.

    A shared option keeps one declaration; a command that groups its options into panels
    (``fleet launch``) puts it in one of them: ``Annotated[WireChoice, in_panel(WireOption, FLEET)]``.
    """
    info = copy.copy(get_args(option)[1])
    info.rich_help_panel = panel
    return info


class ClockChoice(str, Enum):
    real_time = "real-time"
    lockstep = "lockstep"


class WireChoice(str, Enum):
    columns = "columns"
    robot = "robot"


class TableChoice(str, Enum):
    auto = "auto"
    all = "all"
    summary = "summary"


TableOption = Annotated[
    TableChoice,
    typer.Option(
        "--table",
        help="auto: every robot's row up to 50 robots, beyond them a summary (median, 95th percentile and worst of "
        "each column, and the 10 worst robots); all: every row; summary: the summary. The JSON is the same.",
    ),
]


class SchedulingChoice(str, Enum):
    idle = "idle"
    normal = "normal"


SchedulingOption = Annotated[
    SchedulingChoice | None,
    typer.Option(
        help="idle: this observer's loop takes only CPU time the control loop leaves (Linux SCHED_IDLE), so it "
        "never delays a command; normal: as every other thread. Default: idle in real time, normal in lockstep."
    ),
]


FleetOption = Annotated[
    Path | None, typer.Option("--fleet", metavar="FILE", help="Fleet file (TOML) (default: the built-in demo fleet).")
]
ClockOption = Annotated[
    ClockChoice,
    typer.Option(
        help="real-time: advance with the wall clock at 1/dt; lockstep: step k waits for every command of step k."
    ),
]
WireOption = Annotated[
    WireChoice,
    typer.Option(
        help="columns: one binary (CDR) message of arrays per step on this service's @batch key (zentrack's own "
        "services); robot: one JSON message per robot on the robot's keys (docs/protocol.md). The controller "
        "answers each robot on the wire its odometry came by."
    ),
]
RobotsOption = Annotated[
    str | None,
    typer.Option("--robots", metavar="IDS", help="Serve only these robots: comma-separated ids (default: all)."),
]
NameOption = Annotated[
    str | None, typer.Option("--name", metavar="NAME", help="Instance name, unique per role in a fleet.")
]
EpochOption = Annotated[
    float | None,
    typer.Option(
        "--epoch",
        metavar="UNIX_TIME",
        help="Real time: Unix time at which the paths start (default: the planner's, asked on "
        "zentrack/<fleet>/@epoch; docs/protocol.md).",
    ),
]
StartDelayOption = Annotated[
    float,
    typer.Option(
        min=0.0,
        max=3600.0,
        metavar="SECONDS",
        help="Real time, no --epoch and no other planner answering its epoch: the paths start this long after "
        "the planner, s.",
    ),
]

Ros2ConnectOption = Annotated[
    list[str] | None,
    typer.Option(
        "--ros2-connect",
        metavar="ENDPOINT",
        help="Zenoh endpoint of the robots' rmw_zenohd router, e.g. tcp/192.168.1.20:7447 (repeatable; "
        "default: the fleet file's \\[ros2] connect).",
    ),
]


def fleet_from(path: Path | None, **settings: float | None) -> FleetConfig:
    """The fleet of ``--fleet`` (or the demo fleet), with the setting flags given (not None) over its
    ``[services]`` table."""
    return with_settings(default_fleet() if path is None else load_fleet(path), **settings)


def with_settings(fleet: FleetConfig, **settings: float | None) -> FleetConfig:
    """``fleet`` with the setting flags given (not None) over its ``[services]`` table.

    A bad value is a usage error naming the flag (e.g. ``--command-timeout``).
    """
    given = {name: value for name, value in settings.items() if value is not None}
    if not given:
        return fleet
    merged = {**msgspec.structs.asdict(fleet.services), **given}
    try:
        services = msgspec.convert(merged, ServiceSettings)
    except msgspec.ValidationError as exc:
        field = str(exc).rpartition("$.")[2].rstrip("`")
        raise typer.BadParameter(str(exc).partition(" - at")[0], param_hint=SETTING_FLAGS.get(field)) from None
    return msgspec.structs.replace(fleet, services=services)


def setting_option(name: str, what: str) -> Any:
    """The flag that overrides the fleet file's ``[services]`` setting ``name``."""
    default = getattr(ServiceSettings(), name)
    # The backslash keeps Rich from reading "[services]" as a markup tag (it would drop it from --help).
    return typer.Option(
        SETTING_FLAGS[name],
        metavar="SECONDS",
        help=f"{what}, s (default: the fleet file's \\[services] {name}, {default:g}).",
    )


OdometryTimeoutOption = Annotated[
    float | None,
    setting_option("odometry_timeout", "Reject odometry older than this, and forget a robot silent this long"),
]
ReferenceTimeoutOption = Annotated[
    float | None, setting_option("reference_timeout", "Brake a robot whose reference is older than this")
]
CommandTimeoutOption = Annotated[
    float | None, setting_option("command_timeout", "Watchdog: brake a robot after this long without a valid command")
]
FlushIntervalOption = Annotated[
    float | None,
    setting_option("flush_interval", "Close a chunk and hand it to the OS at least this often (what a kill -9 loses)"),
]


def robot_list(robots: str | None, fleet: FleetConfig) -> list[str] | None:
    """The ``--robots`` ids, each checked against the fleet."""
    if robots is None:
        return None
    ids = [r.strip() for r in robots.split(",") if r.strip()]
    known = {r.id for r in fleet.robots}
    unknown = [r for r in ids if r not in known]
    if unknown:
        raise typer.BadParameter(f"not in fleet {fleet.name!r}: {', '.join(unknown)}", param_hint="--robots")
    return ids
