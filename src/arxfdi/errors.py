"""Exception classes.  Each derives from a built-in so callers can catch either."""

from __future__ import annotations

__all__ = ["ArxfdiError", "ConfigError", "DataError", "ShapeError"]


class ArxfdiError(Exception):
    """Base class of arxfdi's own errors: a user mistake with a one-line message."""


class ConfigError(ArxfdiError, ValueError):
    """A configuration key or value is wrong; the message names it and what is allowed."""


class ShapeError(ArxfdiError, ValueError):
    """An array has the wrong shape or length; the message names both."""


class DataError(ArxfdiError, ValueError):
    """Input data are unusable; the message names the file, row and column."""
