"""Errors that name where a bad value was written: the file (or override), the key and what is
allowed."""

from __future__ import annotations


class SourcedValueError(ValueError):
    """A value from a file could not be used.

    Parameters
    ----------
    source : str
        The file (or ``"--set KEY=VALUE"``, the override) the bad value came from.
    key : str
        Dotted key of the offending value, e.g. ``plant.friction.stick_band``.
    message : str
        What was wrong and what is allowed.
    """

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source = source
        self.key = key
        self.message = message
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {message}")
