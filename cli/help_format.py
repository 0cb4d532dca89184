"""Every command's ``--help`` in words a person reads: no ``<bool>``, ``<path>`` or ``<list[str]>`` types.

Typer shows an option's metavar in the type column, or, without one, its
Python type in angle brackets. The options declare their metavars where they
are declared (ENDPOINT, FILE, DIR, N, HZ, SECONDS, ...); what Typer makes up
itself is settled here, once, as each help page is drawn:

* a flag (``--fsync``, ``--help``) shows no metavar: it takes no value;
* a choice shows its values, ``line|circle|mixed``;
* an argument shows its metavar in the name column and no type beside it;
* ``--help`` joins the first option's panel when the command groups its
  options into panels (``fleet launch``), instead of a panel of its own.

``readable_help(app)`` gives every command and group of a Typer app these
classes; ``tests/test_cli_help.py`` renders every page at 80 columns and
fails on a type-ish metavar left.
"""

from __future__ import annotations

from enum import Enum
from typing import Any

import typer
from typer import _click
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption


class _Argument(TyperArgument):
    def display_type_rich(self, ctx: _click.Context) -> str | None:
        # The name column already shows the metavar (FILE); Typer would add its type (<path>) beside it.
        return None


def _readable(param: Any) -> None:
    if isinstance(param, TyperArgument):
        param.__class__ = _Argument  # the same object, one method changed: Typer builds it, not us
        return
    if not isinstance(param, TyperOption) or param.metavar is not None:
        return
    if param.is_flag:
        param.metavar = ""
    elif param.type_descriptor.is_choice:
        choices = param.type_descriptor.choices or ()
        param.metavar = "|".join(str(c.value if isinstance(c, Enum) else c) for c in choices)


class _ReadableHelp:
    """Mixed into Typer's command and group classes: settles the metavars as the help is drawn."""

    def format_help(self, ctx: _click.Context, formatter: _click.HelpFormatter) -> None:
        command: Any = self
        params = command.get_params(ctx)
        for param in params:
            _readable(param)
        panels = [p.rich_help_panel for p in params if isinstance(p, TyperOption)]
        help_option = command.get_help_option(ctx)
        if help_option is not None and panels and help_option.rich_help_panel is None:
            help_option.rich_help_panel = panels[0]
        super().format_help(ctx, formatter)  # type: ignore[misc]


class ReadableCommand(_ReadableHelp, TyperCommand):
    pass


class ReadableGroup(_ReadableHelp, TyperGroup):
    pass


def readable_help(app: typer.Typer) -> typer.Typer:
    """``app`` with every command and group of it (and of its sub-apps) drawn by the classes above."""
    app.info.cls = ReadableGroup
    for command in app.registered_commands:
        command.cls = ReadableCommand
    for group in app.registered_groups:
        if group.typer_instance is not None:
            readable_help(group.typer_instance)
    return app
