"""The package's exception base class."""

from __future__ import annotations


class ZentrackError(Exception):
    """Base class of every error zentrack raises on purpose."""


class ConfigError(ZentrackError, ValueError):
    """A configuration value or file is invalid; the message names the field."""
