"""Errors a user can fix. The CLI prints their message on one line and exits 2.

Each subclasses a builtin as well, so library callers can catch ValueError,
ConnectionError, etc. as usual.
"""

from __future__ import annotations

__all__ = ["NestedtagError", "SourceError", "ConfigError"]


class NestedtagError(Exception):
    """Base of every error whose message tells the user what to fix."""


class ConfigError(NestedtagError, ValueError):
    """A configuration value or file that can't be used."""


class SourceError(NestedtagError, OSError):
    """An image, video or camera source that can't be opened or read."""
