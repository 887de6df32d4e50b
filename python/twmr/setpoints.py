"""Setpoint scripts: timed live velocity setpoints ``(v, omega)`` read from CSV or TOML and
checked before a run.

A script is a list of rows ``(t_s, v_mps, omega_radps)``: the speed [m/s] and yaw rate [rad/s]
(counter-clockwise, i.e. to the left, positive) the robot is asked for from time ``t_s`` [s]
on. A runner gives the loop the current row's setpoint every tick from its time until the next
row's (as a teleoperation link repeating its command would); the **last row ends the script**:
it is given once, at its time, and ``deadman_s`` later (the robot file's ``[drive_limits]``,
0.5 s by default) the deadman ramps the robot to rest. End a script with ``t, 0, 0`` to stop;
end it with a moving row to test the deadman.

Formats
-------
CSV
    A header naming exactly the columns ``t_s,v_mps,omega_radps`` (any order), then one row of
    numbers per line. Blank lines and lines starting with ``#`` are skipped.
TOML
    An array of tables ``[[setpoints]]``, each with the keys ``t_s``, ``v_mps`` and
    ``omega_radps`` (the same array a scenario file may hold).

Every check happens before any run starts, and an error names the file, the row and what is
allowed: unknown or missing columns, a value that is not a finite number, a negative time,
times that do not increase strictly, and (:meth:`Setpoints.check_limits`) a speed or yaw
rate beyond the robot's limits. ``twmr sim --setpoints FILE`` and ``twmr run --setpoints
FILE`` use :func:`load`; a scenario's own ``[[setpoints]]`` goes through :func:`from_rows`.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._tomllib import tomllib
from .errors import SourcedValueError

__all__ = ["COLUMNS", "SetpointError", "Setpoints", "from_rows", "load"]

#: The columns of a setpoint script, SI units in the names.
COLUMNS: tuple[str, str, str] = ("t_s", "v_mps", "omega_radps")


class SetpointError(SourcedValueError):
    """A setpoint script could not be used (see :class:`twmr.errors.SourcedValueError`): the
    file, the row (``setpoints[i].column``) and what is allowed."""


@dataclass(frozen=True, eq=False)
class Setpoints:
    """A checked setpoint script (read-only arrays, SI units).

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Row times [s], ``>= 0`` and strictly increasing.
    v_mps : ndarray, shape (n,)
        Speeds [m/s].
    omega_radps : ndarray, shape (n,)
        Yaw rates [rad/s], counter-clockwise positive.
    source : str
        Where the script came from (for error messages).
    """

    t_s: np.ndarray
    v_mps: np.ndarray
    omega_radps: np.ndarray
    source: str = "<setpoints>"
    row_names: tuple[str, ...] = ()
    """How an error names each row (``"line 7"`` for a CSV file); ``setpoints[i]`` without."""

    def _row(self, i: int) -> str:
        return self.row_names[i] if i < len(self.row_names) else f"setpoints[{i}]"

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def end_s(self) -> float:
        """Time of the last row, where the script ends [s] (0 for an empty script)."""
        return float(self.t_s[-1]) if len(self.t_s) else 0.0

    def rows(self) -> list[dict[str, float]]:
        """The rows as ``{"t_s", "v_mps", "omega_radps"}`` dicts (the scenario's
        ``setpoints`` schema, which the Rust runner takes)."""
        return [
            {"t_s": float(t), "v_mps": float(v), "omega_radps": float(w)}
            for t, v, w in zip(self.t_s, self.v_mps, self.omega_radps, strict=True)
        ]

    def value_at(self, t_s: float) -> tuple[float, float] | None:
        """The setpoint ``(v [m/s], omega [rad/s])`` of the row in force at time ``t_s`` [s]
        (the last row whose time is ``<= t_s``), or ``None`` before the first row and after
        the last row's time (the script has ended: a runner sends the last row once)."""
        i = int(np.searchsorted(self.t_s, t_s + 1e-12, side="right")) - 1
        if i < 0 or (i == len(self.t_s) - 1 and t_s > self.t_s[-1] + 1e-12):
            return None
        return float(self.v_mps[i]), float(self.omega_radps[i])

    def check_limits(
        self, max_speed_mps: float, max_yaw_rate_radps: float, yaw_enabled: bool = True
    ) -> Setpoints:
        """Refuse rows beyond the robot's limits (a live setpoint would be clamped; a script
        is refused instead, so that what runs is what the file says).

        Parameters
        ----------
        max_speed_mps : float
            Largest ``|v|`` allowed [m/s] (``[drive_limits] max_speed_mps``).
        max_yaw_rate_radps : float
            Largest ``|omega|`` allowed [rad/s] (``[drive_limits] max_yaw_rate_radps``).
        yaw_enabled : bool
            Whether the yaw loop runs; without it every ``omega`` must be 0.

        Returns
        -------
        Setpoints
            ``self``.

        Raises
        ------
        SetpointError
            Naming the first offending row.
        """
        for i, (v, w) in enumerate(zip(self.v_mps, self.omega_radps, strict=True)):
            if abs(v) > max_speed_mps:
                raise SetpointError(
                    self.source,
                    f"{self._row(i)}: v_mps",
                    f"must be within +-{max_speed_mps:g} m/s (drive_limits.max_speed_mps), "
                    f"got {float(v)!r}",
                )
            if abs(w) > max_yaw_rate_radps:
                raise SetpointError(
                    self.source,
                    f"{self._row(i)}: omega_radps",
                    f"must be within +-{max_yaw_rate_radps:g} rad/s "
                    f"(drive_limits.max_yaw_rate_radps), got {float(w)!r}",
                )
            if not yaw_enabled and w != 0.0:
                raise SetpointError(
                    self.source,
                    f"{self._row(i)}: omega_radps",
                    "must be 0 while the yaw loop is off (turn it on with "
                    f"controller.yaw.enabled = true), got {float(w)!r}",
                )
        return self

    def check_for(self, config: Mapping[str, Any]) -> Setpoints:
        """:meth:`check_limits` against a resolved scenario configuration
        (``Scenario.config``: its ``reference.limits`` and ``yaw.enabled``)."""
        limits = config["reference"]["limits"]
        return self.check_limits(
            float(limits["max_speed_mps"]),
            float(limits["max_yaw_rate_radps"]),
            bool(config["yaw"]["enabled"]),
        )


def _number(value: Any, source: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SetpointError(source, key, f"must be a finite number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise SetpointError(source, key, f"must be a finite number, got {value!r}")
    return number


def from_rows(
    rows: Iterable[Mapping[str, Any]],
    source: str = "<setpoints>",
    row_names: tuple[str, ...] = (),
) -> Setpoints:
    """Check rows ``{"t_s", "v_mps", "omega_radps"}`` (e.g. a TOML ``[[setpoints]]`` array);
    ``row_names`` says how an error names each row (default ``setpoints[i]``).

    Raises
    ------
    SetpointError
        For a row that is not a table, an unknown or missing key, a value that is not a finite
        number, a negative time or times that do not increase strictly.
    """
    if not isinstance(rows, list | tuple):
        raise SetpointError(source, "setpoints", "must be an array of tables [[setpoints]]")
    t: list[float] = []
    v: list[float] = []
    w: list[float] = []
    for i, row in enumerate(rows):
        named = i < len(row_names)
        key = row_names[i] if named else f"setpoints[{i}]"
        sep = ": " if named else "."
        if not isinstance(row, Mapping):
            raise SetpointError(source, key, f"must be a table of {', '.join(COLUMNS)}")
        unknown = sorted(str(k) for k in row if k not in COLUMNS)
        if unknown:
            raise SetpointError(
                source, f"{key}{sep}{unknown[0]}", f"unknown key; allowed: {', '.join(COLUMNS)}"
            )
        for name in COLUMNS:
            if name not in row:
                raise SetpointError(source, f"{key}{sep}{name}", "missing")
        ti = _number(row["t_s"], source, f"{key}{sep}t_s")
        if ti < 0.0:
            raise SetpointError(source, f"{key}{sep}t_s", f"must be >= 0 s, got {ti!r}")
        if t and ti <= t[-1]:
            raise SetpointError(
                source,
                f"{key}{sep}t_s",
                f"times must increase strictly, got {ti!r} after {t[-1]!r}",
            )
        t.append(ti)
        v.append(_number(row["v_mps"], source, f"{key}{sep}v_mps"))
        w.append(_number(row["omega_radps"], source, f"{key}{sep}omega_radps"))
    arrays = [np.asarray(a, dtype=float) for a in (t, v, w)]
    for a in arrays:
        a.setflags(write=False)
    return Setpoints(arrays[0], arrays[1], arrays[2], source, tuple(row_names[: len(t)]))


def _read_csv(path: Path) -> Setpoints:
    source = str(path)
    with path.open(newline="") as fh:
        lines = [
            (n, line)
            for n, line in enumerate(fh, start=1)
            if line.strip() and not line.lstrip().startswith("#")
        ]
    if not lines:
        raise SetpointError(source, "", f"empty: the header must be {','.join(COLUMNS)}")
    reader = csv.reader(line for _, line in lines)
    header = [h.strip() for h in next(reader)]
    unknown = [h for h in header if h not in COLUMNS]
    if unknown:
        raise SetpointError(
            source,
            f"column {unknown[0]!r}",
            f"unknown column; the header must be {','.join(COLUMNS)} (any order)",
        )
    missing = [c for c in COLUMNS if c not in header]
    if missing or len(header) != len(set(header)):
        raise SetpointError(
            source,
            "header",
            f"must name each of {','.join(COLUMNS)} once, got {','.join(header)}",
        )
    rows: list[dict[str, Any]] = []
    names: list[str] = []
    for (line_no, _), cells in zip(lines[1:], reader, strict=True):
        names.append(f"line {line_no}")
        if len(cells) != len(header):
            raise SetpointError(
                source,
                f"line {line_no}",
                f"has {len(cells)} values, the header {len(header)}",
            )
        row: dict[str, Any] = {}
        for name, cell in zip(header, cells, strict=True):
            try:
                row[name] = float(cell)
            except ValueError:
                raise SetpointError(
                    source, f"line {line_no}: {name}", f"must be a finite number, got {cell!r}"
                ) from None
        rows.append(row)
    return from_rows(rows, source, tuple(names))


def _read_toml(path: Path) -> Setpoints:
    source = str(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise SetpointError(source, "", f"not valid TOML: {exc}") from None
    extra = sorted(k for k in data if k != "setpoints")
    if extra:
        raise SetpointError(source, extra[0], "unknown key; a setpoint file holds [[setpoints]]")
    if "setpoints" not in data:
        raise SetpointError(source, "setpoints", "missing: give an array of tables [[setpoints]]")
    return from_rows(data["setpoints"], source)


def load(path: str | Path) -> Setpoints:
    """Read and check a setpoint script, CSV (``.csv``) or TOML (``.toml``).

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    Setpoints
        The rows, checked for form (not yet against a robot's limits: see
        :meth:`Setpoints.check_limits` and :meth:`Setpoints.check_for`).

    Raises
    ------
    SetpointError
        Naming the file, the row or column and what is allowed.
    """
    path = Path(path)
    if path.is_dir():
        raise SetpointError(str(path), "", "is a directory; give a .csv or .toml file")
    if path.suffix.lower() not in (".csv", ".toml"):
        raise SetpointError(
            str(path), "", f"unknown format {path.suffix or '(none)'!r}; give a .csv or .toml file"
        )
    try:
        if path.suffix.lower() == ".csv":
            return _read_csv(path)
        return _read_toml(path)
    except OSError as exc:
        raise SetpointError(str(path), "", f"cannot read: {exc.strerror}") from None
