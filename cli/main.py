"""The ``zentrack`` command: one Typer app composed of the tools' sub-commands."""

from __future__ import annotations

import typer

from . import deploy, fleet, log, mission, protocol
from .compare import compare_command
from .help_format import readable_help
from .recorder import recorder
from .router import router
from .services import controller, planner, robot_sim, ros2_adapter
from .simulate import simulate
from .viewer import viewer

app = typer.Typer(
    name="zentrack",
    help="Tracking control for wheeled mobile robot fleets (Xu-Yang controller over Zenoh).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.command()(simulate)
app.command("compare")(compare_command)
app.command()(planner)
app.command()(controller)
app.command("robot-sim")(robot_sim)
app.command("ros2-adapter")(ros2_adapter)
app.command()(router)
app.command()(recorder)
app.command()(viewer)
app.add_typer(fleet.app, name="fleet")
app.add_typer(mission.app, name="mission")
app.add_typer(protocol.app, name="protocol")
app.add_typer(log.app, name="log")
app.add_typer(deploy.app, name="deploy")
readable_help(app)


@app.callback()
def _root() -> None:
    """Tracking control for wheeled mobile robot fleets (Xu-Yang controller over Zenoh)."""


def main() -> None:
    app()  # a KeyboardInterrupt before a command takes over its signals: cli/entry.py


if __name__ == "__main__":
    main()
