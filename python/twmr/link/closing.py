"""Context-manager support shared by everything in twmr that holds a port or a bus."""

from __future__ import annotations

from types import TracebackType
from typing import TypeVar

_C = TypeVar("_C", bound="Closing")


class Closing:
    """Mixin: ``with obj:`` calls ``obj.close()`` on the way out, also after an error."""

    def close(self) -> None:
        """Release the resource (idempotent)."""

    def __enter__(self: _C) -> _C:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
