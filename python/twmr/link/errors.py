"""Exceptions raised by the transport layer."""

from __future__ import annotations

from ..errors import TwmrError

__all__ = ["LinkBudgetError", "LinkError"]


class LinkError(TwmrError, RuntimeError):
    """A transport failed: a port could not be opened, read or written, or a CAN bus
    reported an error. The message names the port or channel and the underlying cause."""


class LinkBudgetError(TwmrError, ValueError):
    """A requested control rate needs more bandwidth than the link can carry (with headroom)."""
