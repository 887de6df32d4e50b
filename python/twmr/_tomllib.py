"""``tomllib``, the standard library's TOML reader from Python 3.11, or on Python 3.10 its
backport ``tomli`` (the same API; a dependency there, see ``pyproject.toml``).

Every module that reads TOML imports it from here: ``from ._tomllib import tomllib``.
"""

from __future__ import annotations

import sys

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = ["tomllib"]
