"""The Zenoh connection options, declared once for every command that opens a session.

``@zenoh_connection()`` adds ``--zenoh-mode``, ``--connect``, ``--listen``,
``--zenoh-config`` and the one scouting flag that changes the command's default
(``--no-multicast-scouting``, or ``--multicast-scouting`` where it is off) to a
command's signature, so that Typer parses them after the command's name and
shows them in its ``--help`` ("Zenoh connection" panel), and hands the command
one ``ZenohOptions`` built from them, as its keyword parameter ``connection``.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from ..services.runtime.transport import ZenohOptions

ZENOH = "Zenoh connection"

PARAMETER = "connection"
"""The keyword parameter a decorated command receives its ``ZenohOptions`` by."""

MODE_HELP = "Zenoh session mode (default: the --zenoh-config file's mode, or peer)."

R = TypeVar("R")


class ZenohModeChoice(str, Enum):
    peer = "peer"
    client = "client"
    router = "router"


def zenoh_options(
    *,
    zenoh_mode: ZenohModeChoice | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    zenoh_config: Path | None = None,
    multicast_scouting: bool = True,
    no_multicast_scouting: bool = False,
) -> ZenohOptions:
    """The ``ZenohOptions`` of the parsed flags (keyword names: the command parameters' names)."""
    return ZenohOptions(
        mode=None if zenoh_mode is None else zenoh_mode.value,
        connect=tuple(connect or ()),
        listen=tuple(listen or ()),
        config_file=None if zenoh_config is None else str(zenoh_config),
        multicast_scouting=multicast_scouting and not no_multicast_scouting,
    )


def _option(name: str, annotation: object, default: object) -> inspect.Parameter:
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)


def zenoh_parameters(*, mode_help: str | None = MODE_HELP, scouting: bool = True) -> list[inspect.Parameter]:
    """The options as signature parameters, named as ``zenoh_options`` takes them.

    ``mode_help=None`` leaves out ``--zenoh-mode`` (a command whose session has a fixed mode);
    ``scouting`` is whether the session scouts by multicast unless told: the command then takes
    ``--no-multicast-scouting``, else ``--multicast-scouting`` (one flag, not a pair: the help shows only the one
    that changes something, and a pair's two long names do not fit 80 columns beside the others).
    """
    mode = _option(
        "zenoh_mode",
        Annotated[ZenohModeChoice | None, typer.Option("--zenoh-mode", help=mode_help, rich_help_panel=ZENOH)],
        None,
    )
    connect = _option(
        "connect",
        Annotated[
            list[str] | None,
            typer.Option(
                "--connect",
                metavar="ENDPOINT",
                help="Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).",
                rich_help_panel=ZENOH,
            ),
        ],
        None,
    )
    listen = _option(
        "listen",
        Annotated[
            list[str] | None,
            typer.Option(
                "--listen",
                metavar="ENDPOINT",
                help="Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).",
                rich_help_panel=ZENOH,
            ),
        ],
        None,
    )
    config = _option(
        "zenoh_config",
        Annotated[
            Path | None,
            typer.Option(
                "--zenoh-config",
                metavar="FILE",
                help="Zenoh configuration file (JSON5); the flags above override it.",
                rich_help_panel=ZENOH,
            ),
        ],
        None,
    )
    flag, says = ("--no-multicast-scouting", "Do not find") if scouting else ("--multicast-scouting", "Find")
    multicast = _option(
        flag.removeprefix("--").replace("-", "_"),
        Annotated[
            bool,
            typer.Option(flag, help=f"{says} peers by UDP multicast on the local network.", rich_help_panel=ZENOH),
        ],
        False,
    )
    return [*([] if mode_help is None else [mode]), connect, listen, config, multicast]


def zenoh_connection(
    *, mode_help: str | None = MODE_HELP, scouting: bool = True
) -> Callable[[Callable[..., R]], Callable[..., R]]:
    """Give a command the Zenoh connection options; it receives them as ``connection: ZenohOptions``.

    The decorated command's signature is its own without ``connection``, followed by
    the options (keyword-only): Typer reads the parameters from that signature.
    """
    added = zenoh_parameters(mode_help=mode_help, scouting=scouting)

    def decorate(command: Callable[..., R]) -> Callable[..., R]:
        signature = inspect.signature(command, eval_str=True)
        if PARAMETER not in signature.parameters:
            raise TypeError(f"{command.__name__} has no {PARAMETER!r} parameter to receive the Zenoh options")
        own = [p for p in signature.parameters.values() if p.name != PARAMETER]

        @functools.wraps(command)
        def with_zenoh(*args: Any, **kwargs: Any) -> R:
            given = {p.name: kwargs.pop(p.name, p.default) for p in added}
            kwargs[PARAMETER] = zenoh_options(**given)
            return command(*args, **kwargs)

        # Typer reads a command's parameters from inspect.signature (which honours
        # __signature__) and their types from the annotations: both state the new
        # parameter list, already evaluated, so the command module's own
        # (postponed, string) annotations need not be resolved again.
        with_zenoh.__signature__ = signature.replace(parameters=[*own, *added])  # type: ignore[attr-defined]
        with_zenoh.__annotations__ = {p.name: p.annotation for p in (*own, *added)}
        with_zenoh.__annotations__["return"] = signature.return_annotation
        return with_zenoh

    return decorate
