"""The ``zentrack`` command: one Typer app composed of the tools' sub-commands."""

from __future__ import annotations

import typer

from zentrack.cli.simulate import simulate

app = typer.Typer(
    name="zentrack",
    help="Tracking control for wheeled mobile robot fleets (Xu-Yang controller over Zenoh).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.command()(simulate)


@app.callback()
def _root() -> None:
    """Tracking control for wheeled mobile robot fleets (Xu-Yang controller over Zenoh)."""


def main() -> None:
    app()


if __name__ == "__main__":
    main()
