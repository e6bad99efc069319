"""Errors of the log kit: a log that cannot be written, or a log given as input that cannot be used."""

from __future__ import annotations

from observer.errors import HilError


class LogError(HilError, OSError):
    """An MCAP log could not be written or read."""


class BadLogError(LogError):
    """A log given as input is not a usable run log: not MCAP, empty, missing topics/metadata, other format."""
