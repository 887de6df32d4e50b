"""The root of every twmr error, and errors that name where a bad value was written: the file
(or override), the key and what is allowed.

Every exception class twmr defines derives from :class:`TwmrError`, so ``except
twmr.TwmrError`` catches whatever twmr raises on purpose (``tests/test_errors.py`` holds every
module to it). A class that is also a kind of built-in error keeps that base too
(:class:`SourcedValueError` is a ``ValueError``, :class:`twmr.link.LinkError` a
``RuntimeError``), so ``except ValueError`` goes on working.

The compiled extension's :class:`twmr._core.ConfigError` is one of them too (a ``TwmrError``
and a ``ValueError``): the extension builds it from this module's root when it is imported,
so this module must not import the extension.
"""

from __future__ import annotations

__all__ = ["SourcedValueError", "TwmrError"]


class TwmrError(Exception):
    """The base of every exception twmr defines: scenario, robot file, design, link,
    handshake, calibration and run-log errors, and the rest."""


class SourcedValueError(TwmrError, ValueError):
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
