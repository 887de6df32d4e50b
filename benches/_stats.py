"""Statistics shared by the benchmark drivers (run.py, link.py)."""

from __future__ import annotations

import math


def stats(samples: list[float]) -> dict[str, float]:
    """Median / p99 / p01 / min / max (nearest rank) of ``samples``."""
    s = sorted(samples)
    n = len(s)

    def rank(q: float) -> float:
        return s[min(max(math.ceil(q * n), 1), n) - 1]

    med = s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])
    return {
        "median": med,
        "p99": rank(0.99),
        "p01": rank(0.01),
        "min": s[0],
        "max": s[-1],
        "n_samples": float(n),
    }
