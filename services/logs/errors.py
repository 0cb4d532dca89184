"""The error of the log package."""

from __future__ import annotations

from ...schemas.errors import ZentrackError


class LogError(ZentrackError):
    """A file that is not a readable, indexed MCAP recording."""
