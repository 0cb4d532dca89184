"""The services' own ``zentrack`` app: the commands a launcher starts, without the rest of the CLI.

``fleet launch`` starts every service as ``python -m zentrack.cli <service> ...``.
The whole CLI (figures, logs, the viewer's layouts, deploy rendering) takes
about a second to import, and a fleet starts four or more services at once on
a few cores; this app holds only the services' commands, each importing its
own node when it runs, so a service is up in a third of that. The commands
are the same functions as in ``cli.main``: their options, help and exit codes
are the same; ``cli/entry.py`` chooses this app by the command's name.
"""

from __future__ import annotations

import typer

from .entry import SERVICE_COMMANDS
from .help_format import readable_help
from .recorder import recorder
from .router import router
from .services import controller, planner, robot_sim, ros2_adapter

app = typer.Typer(
    name="zentrack",
    help="Tracking control for wheeled mobile robot fleets (Xu-Yang controller over Zenoh).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.command()(planner)
app.command()(controller)
app.command("robot-sim")(robot_sim)
app.command("ros2-adapter")(ros2_adapter)
app.command()(router)
app.command()(recorder)
readable_help(app)

SERVICES = SERVICE_COMMANDS
"""The commands this app serves (one list, in the entry point, which chooses the app by it)."""


@app.callback()
def _root() -> None:
    """Tracking control for wheeled mobile robot fleets (Xu-Yang controller over Zenoh)."""
