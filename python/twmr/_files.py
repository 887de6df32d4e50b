"""Writing output files so that a failure never leaves a half-written one."""

from __future__ import annotations

import os
import tempfile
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


def _probe_directory(path: Path, flag: str, probe: Path) -> None:
    """``probe`` (the nearest existing directory) takes a new file: a temporary file is made
    there and removed, which also holds for root, whom permission bits do not stop."""
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{flag} {path}: {probe} is not writable as a directory: it is a file")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as exc:
        raise ValueError(
            f"{flag} {path}: the directory {probe} is not writable ({exc.strerror or exc})"
        ) from None


def check_writable_file(path: str | Path, flag: str) -> None:
    """Refuse an output file that cannot be written, before any work.

    Directories that do not exist yet are allowed (the writer makes them).

    Parameters
    ----------
    path : str or Path
        The file to be written.
    flag : str
        The option it was given with, for the message (``--plot``).

    Raises
    ------
    ValueError
        Naming the flag, the path and why.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path}: is a directory; give a file name")
    _probe_directory(path, flag, path.parent if str(path.parent) else Path("."))
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{flag} {path}: the file exists and is not writable")


def check_writable_dir(path: str | Path, flag: str) -> None:
    """Refuse an output directory that cannot be made or written into, before any work.

    Parameters
    ----------
    path : str or Path
        The directory to be written into (made if need be).
    flag : str
        The option it was given with, for the message (``--out``).

    Raises
    ------
    ValueError
        Naming the flag, the path and why.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path}: is a file; give a directory")
    _probe_directory(path, flag, path)
