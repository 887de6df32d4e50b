"""A fixed-rate loop timer with absolute deadlines.

Deadline ``k`` is ``start + (k + 1) * period`` in integer nanoseconds of a monotonic clock,
so timing errors never accumulate (a relative ``sleep(period - elapsed)`` drifts: the field
notes saw a 1 kHz loop run at 885 Hz). :meth:`Ticker.wait` sleeps until ``spin_margin``
before the deadline, then spins on the clock, because OS sleeps overshoot by 50-100 us
(sleep-then-spin gave p50 0.1 us, p99 < 50 us lateness at 15-20 % of a core).

A loop that falls more than a period behind does not burst to catch up: :meth:`Ticker.wait`
skips to the latest deadline already passed and reports the skipped ones as ``missed``.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["TickInfo", "TickStats", "Ticker"]


@dataclass(frozen=True)
class TickInfo:
    """What one :meth:`Ticker.wait` returned.

    Attributes
    ----------
    tick : int
        Index ``k`` of the deadline served (0 for the first), counting skipped ones.
    lateness_s : float
        Time [s] between that deadline and the return, >= 0.
    missed : int
        Deadlines skipped just before this one (0 when on time).
    deadline_ns : int
        The deadline served [ns, on the ticker's clock].
    """

    tick: int
    lateness_s: float
    missed: int
    deadline_ns: int


@dataclass(frozen=True)
class TickStats:
    """Loop-timing counters of a :class:`Ticker`.

    Attributes
    ----------
    count : int
        Ticks served.
    missed : int
        Deadlines skipped in total.
    lateness_p50_s, lateness_p99_s, lateness_max_s : float
        Lateness percentiles and maximum [s] over the last ``window`` ticks (0 if none).
    """

    count: int
    missed: int
    lateness_p50_s: float
    lateness_p99_s: float
    lateness_max_s: float


class Ticker:
    """Wait for absolute, evenly spaced deadlines.

    Parameters
    ----------
    period_s : float
        Tick period [s] (rounded to whole nanoseconds).
    spin_margin_s : float
        Sleep until this long [s] before a deadline, then spin (0 = sleep only).
    now_ns : callable, optional
        Monotonic clock in integer nanoseconds (default ``time.monotonic_ns``).
    sleep : callable, optional
        ``sleep(seconds)`` (default ``time.sleep``). Inject both to drive time in tests.
    start_ns : int, optional
        Time [ns] of tick "-1": the first deadline is ``start_ns + period``. Default: now.
    window : int
        Ticks kept for the lateness percentiles.
    """

    def __init__(
        self,
        period_s: float,
        *,
        spin_margin_s: float = 200e-6,
        now_ns: Callable[[], int] | None = None,
        sleep: Callable[[float], object] | None = None,
        start_ns: int | None = None,
        window: int = 100_000,
    ) -> None:
        period_ns = round(period_s * 1e9)
        if period_ns <= 0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        if spin_margin_s < 0:
            raise ValueError(f"spin_margin_s must be >= 0, got {spin_margin_s}")
        self.period_ns = period_ns
        self.spin_margin_ns = round(spin_margin_s * 1e9)
        self._now = now_ns or time.monotonic_ns
        self._sleep = sleep or time.sleep
        self._start = self._now() if start_ns is None else start_ns
        self._next = 0
        self._count = 0
        self._missed = 0
        self._lateness: deque[float] = deque(maxlen=window)

    @property
    def period_s(self) -> float:
        """Tick period [s]."""
        return self.period_ns / 1e9

    def deadline_ns(self, tick: int) -> int:
        """Absolute deadline [ns] of tick ``tick``."""
        return self._start + (tick + 1) * self.period_ns

    def reset(self, start_ns: int | None = None) -> None:
        """Restart the schedule from ``start_ns`` (default now); counters are kept."""
        self._start = self._now() if start_ns is None else start_ns
        self._next = 0

    def wait(self) -> TickInfo:
        """Block until the next deadline, then return its :class:`TickInfo`.

        If the deadline has already passed by a period or more, the deadlines passed are
        skipped (counted in ``missed``) and the latest one is served at once: e.g. a step
        taking 3.5 periods leaves the next deadline 2.5 periods behind, so 2 are missed and the
        third is served 0.5 period late.
        """
        deadline = self.deadline_ns(self._next)
        now = self._now()
        remaining = deadline - now
        if remaining > self.spin_margin_ns:
            self._sleep((remaining - self.spin_margin_ns) / 1e9)
            now = self._now()
        while now < deadline:
            now = self._now()
        missed = (now - deadline) // self.period_ns
        tick = self._next + missed
        deadline += missed * self.period_ns
        lateness_s = (now - deadline) / 1e9
        self._next = tick + 1
        self._count += 1
        self._missed += missed
        self._lateness.append(lateness_s)
        return TickInfo(tick, lateness_s, missed, deadline)

    def stats(self) -> TickStats:
        """Counters and lateness percentiles so far."""
        if self._lateness:
            arr = np.fromiter(self._lateness, dtype=np.float64, count=len(self._lateness))
            p50, p99 = (float(v) for v in np.percentile(arr, [50.0, 99.0]))
            worst = float(arr.max())
        else:
            p50 = p99 = worst = 0.0
        return TickStats(self._count, self._missed, p50, p99, worst)
