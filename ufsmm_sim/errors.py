"""Exceptions shared across the package."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration file or argument is invalid.

    The message names the file (and line, key where known), the bad value and what is
    allowed. The CLI maps it to exit status 2.
    """


class SafetyError(RuntimeError):
    """A hardware safety condition tripped (coils have been zeroed before raising)."""
