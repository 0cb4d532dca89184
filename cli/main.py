"""The ``zentrack`` command: one Typer app composed of the tools' sub-commands (``cli/commands.py``)."""

from __future__ import annotations

from .commands import build

app = build()


def main() -> None:
    app()  # a KeyboardInterrupt before a command takes over its signals: cli/entry.py


if __name__ == "__main__":
    main()
