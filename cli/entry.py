"""The ``zentrack`` command's entry point: a Ctrl-C at any moment of start-up is a quiet stop.

Importing the CLI (numpy, Zenoh, typer, the services) takes a noticeable
fraction of a second, and a launcher may stop a service it has just started:
a SIGINT then arrives before anything but Python's default handler is in
place. This module imports nothing heavy itself, so it can turn that
KeyboardInterrupt, during the imports or the command-line parsing, into exit
code 130 (128 + SIGINT) instead of a traceback in the service's log.
"""

from __future__ import annotations

INTERRUPTED = 130
"""Exit code of a command stopped by SIGINT before it took over its own signals."""


def main() -> None:

    try:
        from .main import main as run

        run()
    except KeyboardInterrupt:
        raise SystemExit(INTERRUPTED) from None
