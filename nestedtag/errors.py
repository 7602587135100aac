"""Errors a user can fix, and the checks configs run. The CLI prints an error's message on one
line and exits 2.

Each error subclasses a builtin as well, so library callers can catch ValueError,
ConnectionError, etc. as usual.
"""

from __future__ import annotations

import math

__all__ = ["NestedtagError", "SourceError", "ConfigError", "ImageError", "check_positive", "check_non_negative",
           "check_range", "check_choice"]


class NestedtagError(Exception):
    """Base of every error whose message tells the user what to fix."""


class ConfigError(NestedtagError, ValueError):
    """A configuration value or file that can't be used."""


class SourceError(NestedtagError, OSError):
    """An image, video or camera source that can't be opened or read."""


class ImageError(NestedtagError, ValueError):
    """An image array the detector can't take (dtype, shape, size)."""


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_positive(owner: str, **values) -> None:
    """Every value a finite number > 0, else ConfigError naming ``owner.name``."""
    for name, v in values.items():
        if not (_number(v) and v > 0):
            raise ConfigError(f"{owner}.{name} must be a finite number > 0, got {v!r}")


def check_non_negative(owner: str, **values) -> None:
    for name, v in values.items():
        if not (_number(v) and v >= 0):
            raise ConfigError(f"{owner}.{name} must be a finite number >= 0, got {v!r}")


def check_range(owner: str, name: str, v, lo: float, hi: float) -> None:
    """lo <= v <= hi, finite."""
    if not (_number(v) and lo <= v <= hi):
        raise ConfigError(f"{owner}.{name} must be in [{lo:g}, {hi:g}], got {v!r}")


def check_choice(owner: str, name: str, v, choices) -> None:
    if v not in choices:
        raise ConfigError(f"{owner}.{name} must be one of {', '.join(map(str, choices))}, got {v!r}")
