"""Writing output files so that a failure never leaves a half-written one."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``, on error
    it is removed and ``path`` is left as it was.

    The temporary name keeps the suffix of ``path`` (``out.png`` -> ``out.png.part.png``) so
    that writers which pick a format from the suffix still work.
    """
    path = Path(path)
    tmp = path.with_name(f"{path.name}.part{path.suffix}")
    try:
        yield tmp
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
