"""Performance metrics of a closed-loop run, computed from its trace (numpy only).

Used by ``twmr compare`` (:mod:`twmr.compare`) and the controller-family tests. Every metric
is a plain function of sampled signals, so a test can recompute it independently. SI units:
seconds, metres, radians, newton-metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ChatteringIndex",
    "chattering_index",
    "itae",
    "overshoot",
    "settling_time",
    "steady_state_error",
    "torque_energy",
]


@dataclass(frozen=True)
class ChatteringIndex:
    """How much a control signal chatters.

    Attributes
    ----------
    total_variation_per_s : float
        ``sum_k |u[k+1] - u[k]|`` divided by the duration [N m/s].
    switching_frequency_hz : float
        Sign changes of ``du[k] = u[k+1] - u[k]`` (zero steps skipped) divided by the
        duration [1/s]: how often the command turns around.
    """

    total_variation_per_s: float
    switching_frequency_hz: float


def _duration(time_s: np.ndarray) -> float:
    return float(time_s[-1] - time_s[0]) if len(time_s) > 1 else 0.0


def chattering_index(time_s: np.ndarray, u: np.ndarray) -> ChatteringIndex:
    """The chattering index of a sampled command (the one definition the project uses).

    Parameters
    ----------
    time_s : ndarray, shape (n,)
        Sample times [s], increasing.
    u : ndarray, shape (n,)
        Command [N m].

    Returns
    -------
    ChatteringIndex
        Total variation of ``u`` per second and the switching frequency (sign changes of
        ``du`` per second); both 0 for fewer than two samples or zero duration.
    """
    t = np.asarray(time_s, dtype=float)
    u = np.asarray(u, dtype=float)
    duration = _duration(t)
    if len(u) < 2 or duration <= 0.0:
        return ChatteringIndex(0.0, 0.0)
    du = np.diff(u)
    signs = np.sign(du)
    signs = signs[signs != 0]
    flips = int(np.count_nonzero(np.diff(signs))) if len(signs) > 1 else 0
    return ChatteringIndex(float(np.abs(du).sum()) / duration, flips / duration)


def settling_time(
    time_s: np.ndarray, error: np.ndarray, band: float, t_from_s: float | None = None
) -> float:
    """First time after which ``|error|`` stays within ``band`` to the end [s].

    Parameters
    ----------
    time_s, error : ndarray, shape (n,)
        Samples [s] and the error signal [its unit].
    band : float
        Tolerance [the error's unit], > 0.
    t_from_s : float, optional
        Only samples at or after this time count (e.g. after a push); the result is then
        measured from it. Default: the first sample.

    Returns
    -------
    float
        Time from ``t_from_s`` to the start of the final in-band stretch [s]; ``0`` if always in
        band, ``inf`` if the last sample is out of band.
    """
    t = np.asarray(time_s, dtype=float)
    e = np.abs(np.asarray(error, dtype=float))
    start = float(t[0]) if t_from_s is None else float(t_from_s)
    keep = t >= start
    t, e = t[keep], e[keep]
    if len(e) == 0 or e[-1] > band:
        return math.inf
    outside = np.nonzero(e > band)[0]
    if len(outside) == 0:
        return 0.0
    return float(t[outside[-1] + 1] - start)


def overshoot(signal: np.ndarray, initial: float, final: float) -> float:
    """Largest excursion past ``final`` on the far side from ``initial`` [signal unit].

    For a regulation from ``initial`` to ``final`` it is ``max((signal - final) * d)``, with
    ``d = sgn(final - initial)``, floored at 0; with ``initial == final`` (a push from rest) it
    is ``max |signal - final|``.
    """
    x = np.asarray(signal, dtype=float)
    d = float(np.sign(final - initial))
    if d == 0.0:
        return float(np.max(np.abs(x - final)))
    return max(0.0, float(np.max((x - final) * d)))


def steady_state_error(time_s: np.ndarray, error: np.ndarray, tail_s: float) -> float:
    """Mean of ``|error|`` over the last ``tail_s`` seconds [error unit]."""
    t = np.asarray(time_s, dtype=float)
    e = np.abs(np.asarray(error, dtype=float))
    mask = t >= t[-1] - tail_s
    return float(np.mean(e[mask]))


def _integral(t: np.ndarray, y: np.ndarray) -> float:
    """Left-rectangle integral, the zero-order hold of the sampled signal."""
    if len(t) < 2:
        return 0.0
    return float(np.sum(y[:-1] * np.diff(t)))


def itae(time_s: np.ndarray, error: np.ndarray) -> float:
    """``integral (t - t0) |e(t)| dt`` with the samples held over each tick [unit s^2]."""
    t = np.asarray(time_s, dtype=float)
    return _integral(t, (t - t[0]) * np.abs(np.asarray(error, dtype=float)))


def torque_energy(time_s: np.ndarray, u: np.ndarray) -> float:
    """``integral u(t)^2 dt`` with ``u`` held over each tick [N^2 m^2 s]."""
    t = np.asarray(time_s, dtype=float)
    return _integral(t, np.asarray(u, dtype=float) ** 2)
