"""The launcher's process table parses back through the real CLI, and the Zenoh options are declared once.

* Each ``ServiceArgs`` Struct's ``to_args()`` is argv that the service's own
  ``zentrack`` command (the Typer app, parsed by Click without running it)
  reads back to the same values, field by field, the Zenoh connection too.
* Every command that opens a Zenoh session shows the same connection options
  in its ``--help`` panel, and reads them after its name.
"""

from __future__ import annotations

from dataclasses import replace
from enum import Enum
from pathlib import Path
from typing import Any

import pytest
import typer.core
import typer.main
from typer.testing import CliRunner

from zentrack.cli.main import app
from zentrack.cli.zenoh_options import ZENOH, zenoh_options, zenoh_parameters
from zentrack.schemas.errors import ConfigError
from zentrack.schemas.fleet import decode_fleet, generated_fleet
from zentrack.services.fleet.launcher import FleetRun, RunOptions
from zentrack.services.fleet.service_args import (
    ControllerArgs,
    PlannerArgs,
    RecorderArgs,
    RobotSimArgs,
    Ros2AdapterArgs,
    ServiceArgs,
    ViewerArgs,
)
from zentrack.services.runtime.transport import ZenohOptions

CLI = typer.main.get_command(app)  # the Click command tree that `zentrack` parses with

ZENOH_FLAGS = ("--zenoh-mode", "--connect", "--listen", "--zenoh-config", "--no-multicast-scouting")
SESSION_COMMANDS = (
    ("planner",),
    ("controller",),
    ("robot-sim",),
    ("ros2-adapter",),
    ("recorder",),
    ("viewer",),
    ("router",),
    ("fleet", "launch"),
    ("fleet", "status"),
    ("log", "replay"),
)


def command(path: tuple[str, ...]) -> Any:
    found: Any = CLI
    for name in path:
        assert isinstance(found, typer.core.TyperGroup), path
        found = found.commands[name]
    return found


def parsed(argv: list[str]) -> dict[str, Any]:
    """The parameters the command ``argv[0]`` parses ``argv[1:]`` into (nothing is run)."""
    name, *rest = argv
    with command((name,)).make_context(name, rest) as context:
        return dict(context.params)


def read_back(args: ServiceArgs, params: dict[str, Any]) -> ServiceArgs:
    """A Struct of ``args``' type from the parsed parameters: the values as the service receives them."""
    values: dict[str, Any] = {}
    for field in args.__struct_fields__:
        if field == "connection":
            values[field] = zenoh_options(**{p.name: params[p.name] for p in zenoh_parameters()})
            continue
        value = params[field]
        if isinstance(value, Enum):
            value = value.value
        elif isinstance(value, Path):
            value = str(value)
        elif isinstance(value, str) and field in ("robots", "odometry_from", "references_from", "commands_from"):
            value = tuple(value.split(","))  # the commands split these lists on commas
        elif isinstance(value, (list, tuple)):
            value = tuple(value) or None  # a repeated option (--ros2-connect): none given is the default
        values[field] = value
    return type(args)(**values)


OUTSIDE = ZenohOptions(
    mode="client",
    connect=("tcp/10.0.0.1:7447", "tls/router.example:7447"),
    listen=("tcp/127.0.0.1:0",),
    config_file="deploy/client.json5",
    multicast_scouting=False,
)

EVERY_FIELD: list[ServiceArgs] = [
    PlannerArgs(fleet="f.toml", clock="lockstep", name="planner-2", epoch=1.7e9 + 0.123456789, wire="robot"),
    PlannerArgs(fleet="f.toml", name="planner-1", robots=("r1", "r3"), epoch=3.0),
    ControllerArgs(
        fleet="f.toml", name="controller-1", robots=("r1", "r3"), odometry_from=("robot-sim-1",), connection=OUTSIDE
    ),
    ControllerArgs(fleet="f.toml", name="controller-1", references_from=("planner-1", "planner-x")),
    RobotSimArgs(fleet="f.toml", robots=("a",), epoch=0.1 + 0.2, duration=12.5, wire="robot", connection=OUTSIDE),
    RobotSimArgs(fleet="f.toml", name="robot-sim-1", epoch=3.0, resume="logs/robot-sim-1-resume-1.json"),
    RobotSimArgs(fleet="f.toml", name="robot-sim-1", robots=("r1",), commands_from=("controller-1",)),
    RecorderArgs(fleet="dir with space/f.toml", name="rec", out="runs/a.mcap", epoch=3.0, derived_rate=2.5),
    RecorderArgs(out="every-step.mcap", derived_rate=0.0),
    Ros2AdapterArgs(
        fleet="f.toml", robots=("tb3",), ros2_connect=("tcp/192.168.1.20:7447", "tcp/[::1]:7447"), connection=OUTSIDE
    ),
    Ros2AdapterArgs(fleet="f.toml"),
    ViewerArgs(
        fleet="f.toml", clock="lockstep", name="viewer-2", view_rate=2.5, foxglove="0.0.0.0:9000", connection=OUTSIDE
    ),
    ViewerArgs(),
    PlannerArgs(),  # every field left to the command's default
]


@pytest.mark.parametrize("args", EVERY_FIELD, ids=lambda a: type(a).__name__)
def test_to_args_parses_back_to_the_same_values(args: ServiceArgs) -> None:
    argv = args.to_args()
    assert argv[0] == args.command
    assert read_back(args, parsed(argv)) == args, argv


@pytest.mark.parametrize(
    "options",
    [
        RunOptions(duration=5.0, clock="real-time"),
        RunOptions(duration=2.0, clock="lockstep", controllers=2, robot_sims=2, wire="robot"),
        RunOptions(duration=2.0, clock="real-time", controllers=3, robot_sims=2, record=Path("run.mcap")),
        RunOptions(duration=2.0, clock="lockstep", record=Path("run.mcap"), derived_rate=0.0),
        RunOptions(duration=2.0, clock="real-time", foxglove="127.0.0.1:9100"),
    ],
    ids=["one of each", "paired shards", "shards and recorder", "recorder every step", "viewer"],
)
def test_process_table_parses_back(tmp_path: Path, options: RunOptions) -> None:
    fleet = generated_fleet(robots=5, path="mixed")
    run = FleetRun(fleet, replace(options, log_dir=tmp_path))
    run.epoch = 1.7e9 + 1.0 / 3.0  # as run() sets it: a float whose every digit must reach the services
    table = run.process_table()
    kinds = [type(spec.service) for spec in table]
    assert kinds.count(ControllerArgs) == options.controllers
    assert kinds.count(RobotSimArgs) == options.robot_sims
    assert (RecorderArgs in kinds) == (options.record is not None)
    assert (ViewerArgs in kinds) == (options.foxglove is not None)
    assert all(not spec.critical for spec in table if isinstance(spec.service, (RecorderArgs, ViewerArgs)))
    served: list[str] = []
    for spec in table:
        assert spec.args == tuple(spec.service.to_args())
        assert read_back(spec.service, parsed(list(spec.args))) == spec.service, spec.args
        assert spec.service.name in (None, spec.name)
        assert spec.service.connection == run.child_connection()
        if isinstance(spec.service, RecorderArgs):
            assert spec.service.derived_rate == options.derived_rate
        if isinstance(spec.service, ControllerArgs):
            served += spec.service.robots or [r.id for r in fleet.robots]
    assert sorted(served) == sorted(r.id for r in fleet.robots)  # the controllers' shards cover the fleet once


def test_a_fleet_with_ros2_robots_starts_the_adapter(tmp_path: Path) -> None:
    fleet = decode_fleet(
        'name = "mixed"\n[[robots]]\nid = "r0"\n[[robots]]\nid = "tb3"\n[robots.ros2]\nnamespace = "/tb3"\n'
    )
    run = FleetRun(fleet, RunOptions(duration=5.0, clock="real-time", log_dir=tmp_path, ros2_connect=("tcp/h:7447",)))
    table = {spec.name: spec for spec in run.process_table()}
    adapter = table["ros2-adapter"].service
    assert isinstance(adapter, Ros2AdapterArgs) and adapter.ros2_connect == ("tcp/h:7447",)
    assert read_back(adapter, parsed(list(table["ros2-adapter"].args))) == adapter
    sim = table["robot-sim"].service
    assert isinstance(sim, RobotSimArgs) and sim.robots == ("r0",)  # the ROS 2 robot is not simulated
    with pytest.raises(ConfigError, match="real time"):
        FleetRun(fleet, RunOptions(duration=5.0, clock="lockstep", log_dir=tmp_path))


@pytest.mark.parametrize("path", SESSION_COMMANDS, ids=" ".join)
def test_every_session_command_shows_the_zenoh_panel(path: tuple[str, ...]) -> None:
    flags = {opt for p in command(path).params for opt in (*p.opts, *p.secondary_opts)}
    expected = set(ZENOH_FLAGS) - ({"--zenoh-mode"} if path in (("router",), ("fleet", "launch")) else set())
    if path == ("fleet", "launch"):  # the hub does not scout unless told: the flag is the one that turns it on
        expected = expected - {"--no-multicast-scouting"} | {"--multicast-scouting"}
    panels = {getattr(p, "rich_help_panel", None) for p in command(path).params if set(p.opts) & expected}
    assert expected <= flags
    assert panels == {ZENOH}
    result = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": "200", "NO_COLOR": "1"})
    assert result.exit_code == 0, result.output
    assert ZENOH in result.output
    for flag in expected:
        assert flag in result.output


def test_connection_options_reach_the_command_as_one_struct() -> None:
    params = parsed(["controller", *OUTSIDE.to_args()])
    assert zenoh_options(**{p.name: params[p.name] for p in zenoh_parameters()}) == OUTSIDE


def test_bad_zenoh_mode_is_a_usage_error() -> None:
    result = CliRunner().invoke(app, ["controller", "--zenoh-mode", "bogus"], env={"COLUMNS": "200", "NO_COLOR": "1"})
    assert result.exit_code == 2
    assert "--zenoh-mode" in result.output and "bogus" in result.output
