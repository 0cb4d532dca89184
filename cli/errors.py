"""Turning invalid input into a clear message and exit code 2, never a traceback."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

import msgspec
import typer

from ..schemas.errors import ZentrackError

USAGE_ERROR = 2


def fail(message: str, code: int = USAGE_ERROR) -> typer.Exit:
    """Print ``Error: message`` on stderr; return the Exit to raise."""
    typer.echo(f"Error: {message}", err=True)
    return typer.Exit(code)


@contextmanager
def clear_errors() -> Iterator[None]:
    """Report configuration and validation errors as ``Error: ...`` with exit code 2."""
    try:
        yield
    except (ZentrackError, msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise fail(str(exc)) from None
    except (ValueError, OSError) as exc:
        # Bad values that reach the maths (e.g. a duration of 0) and unreadable
        # files are the user's input too, not a crash of zentrack.
        raise fail(str(exc)) from None
    except KeyboardInterrupt:
        typer.echo("Interrupted.", err=True)
        sys.exit(130)
