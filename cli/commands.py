"""Which module holds each of the ``zentrack`` command's sub-commands, and the app made of some or all of them.

``cli/main.py`` builds the app of every command. ``build(only=NAME)`` makes the app of one command alone,
importing only its modules (about a third of the CLI's import time): not used by the entry point yet, because
services that start that much sooner expose a race at a planner's restart (its first references reach the
controller before the recorder hears the planner, and the recording then lacks them).
The commands are the same functions in either app.
"""

from __future__ import annotations

from importlib import import_module

import typer

from .help_format import readable_help

HELP = "Tracking control for wheeled mobile robot fleets (Xu-Yang controller over Zenoh)."

COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("simulate", "simulate"),
    "compare": ("compare", "compare_command"),
    "planner": ("services", "planner"),
    "controller": ("services", "controller"),
    "robot-sim": ("services", "robot_sim"),
    "ros2-adapter": ("services", "ros2_adapter"),
    "router": ("router", "router"),
    "recorder": ("recorder", "recorder"),
    "viewer": ("viewer", "viewer"),
}
"""Command name → (module of ``zentrack.cli``, function), in the order ``zentrack --help`` lists them."""

GROUPS: dict[str, str] = {"fleet": "fleet", "mission": "mission", "protocol": "protocol", "log": "log",
                          "deploy": "deploy"}  # fmt: skip
"""Group name → module of ``zentrack.cli`` whose ``app`` holds its commands."""


def _root() -> None:
    """Tracking control for wheeled mobile robot fleets (Xu-Yang controller over Zenoh)."""


def build(only: str | None = None) -> typer.Typer:
    """The ``zentrack`` app: every command, or only ``only`` (a name of ``COMMANDS`` or ``GROUPS``)."""
    app = typer.Typer(name="zentrack", help=HELP, no_args_is_help=True, pretty_exceptions_enable=False,
                      add_completion=False)  # fmt: skip
    for name, (module, function) in COMMANDS.items():
        if only is None or only == name:
            app.command(name)(getattr(import_module(f".{module}", __package__), function))
    for name, module in GROUPS.items():
        if only is None or only == name:
            app.add_typer(import_module(f".{module}", __package__).app, name=name)
    readable_help(app)
    app.callback()(_root)
    return app
