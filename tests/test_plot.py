"""``twmr.plot``'s helpers. ``envelope``: a long time series is drawn as the min/max of
consecutive runs of samples (oracle: the same runs cut by hand, their extremes found by a Python
loop). ``suptitle``: a long title is wrapped, not cut at the figure's edges."""

from __future__ import annotations

import math

import numpy as np
import pytest
from twmr import plot, scenario, sim


def _runs(n: int, max_points: int) -> list[range]:
    """The runs of consecutive samples, cut as the docstring says: ``max_points // 3`` runs of
    ``ceil(n / (max_points // 3))`` samples, the last one shorter."""
    size = math.ceil(n / (max_points // 3))
    return [range(i, min(i + size, n)) for i in range(0, n, size)]


def test_a_short_series_is_drawn_whole() -> None:
    t = np.arange(100) * 1e-3
    y = np.sin(t)
    et, ey = plot.envelope(t, y, max_points=100)
    assert np.array_equal(et, t) and np.array_equal(ey, y)


@pytest.mark.parametrize("n", [1_001, 30_000, 100_003])
def test_each_run_gives_its_extremes_at_their_own_times_in_order(n: int) -> None:
    rng = np.random.default_rng(n)
    t = np.arange(n) * 1e-3
    y = np.cumsum(rng.normal(size=n)) + np.where(rng.random(n) < 0.01, 50.0, 0.0)
    max_points = 999
    et, ey = plot.envelope(t, y, max_points=max_points)
    assert len(et) == len(ey) <= max_points
    assert np.all(np.diff(et) >= 0)  # time order
    runs = _runs(n, max_points)
    assert len(et) == 3 * len(runs)
    for k, run in enumerate(runs):
        vals = [y[i] for i in run]
        lo_i = run[vals.index(min(vals))]
        hi_i = run[vals.index(max(vals))]
        first, last = sorted((lo_i, hi_i))
        assert list(et[3 * k : 3 * k + 3]) == [t[first], t[last], t[last]]
        assert list(ey[3 * k : 3 * k + 3]) == [y[first], y[last], y[last]]
    # the picture's range is the data's
    assert ey.min() == y.min() and ey.max() == y.max()


def test_a_gap_stays_a_gap() -> None:
    n = 10_000
    t = np.arange(n) * 1e-3
    y = np.cos(t * 7.0)
    y[2_000:2_500] = np.nan  # a stop: the loop did not run
    y[7_001] = np.nan  # one lost tick
    et, ey = plot.envelope(t, y, max_points=300)
    runs = _runs(n, 300)
    for k, run in enumerate(runs):
        block = ey[3 * k : 3 * k + 3]
        if any(math.isnan(y[i]) for i in run):
            assert math.isnan(block[1]), f"run {k} holds a NaN but its line is not broken"
        else:
            assert not np.isnan(block).any()
        if all(math.isnan(y[i]) for i in run):
            assert np.isnan(block).all()
    # the runs inside the stop draw nothing
    inside = [k for k, run in enumerate(runs) if run.start >= 2_000 and run.stop <= 2_500]
    assert inside
    for k in inside:
        assert np.isnan(ey[3 * k : 3 * k + 3]).all()


def test_bad_max_points_is_refused() -> None:
    with pytest.raises(ValueError, match="max_points must be >= 3, got 2"):
        plot.envelope([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], max_points=2)


def test_a_long_run_is_drawn_as_its_envelope_and_a_10_s_run_whole() -> None:
    """S5 runs 100 s at 1 kHz: its figure draws at most ``DRAW_POINTS`` points a line, with
    the run's extremes; S1's 10 s are drawn tick by tick."""
    import matplotlib.pyplot as plt

    long = sim.run(scenario.load("s5"))
    assert len(long.time) >= 5 * plot.DRAW_POINTS
    fig = plot.figure(long)
    try:
        x_line = fig.axes[0].get_lines()[0]
        assert len(x_line.get_xdata()) <= plot.DRAW_POINTS
        y = np.asarray(x_line.get_ydata())
        assert y.min() == long.x.min() and y.max() == long.x.max()
    finally:
        plt.close(fig)
    short = sim.run(scenario.load("s1"))
    fig = plot.figure(short)
    try:
        assert np.array_equal(fig.axes[2].get_lines()[0].get_ydata(), short.u)
    finally:
        plt.close(fig)


def test_a_long_title_is_wrapped_whole() -> None:
    import matplotlib.pyplot as plt

    sc = scenario.load("s5")
    text = f"{sc.name} (ISMC): {sc.description}"
    assert len(text) > plot.TITLE_CHARS
    fig, _ = plot.new_figure(1, 2)
    try:
        plot.suptitle(fig, text)
        shown = fig.get_suptitle()
        assert "\n" in shown
        assert all(len(row) <= plot.TITLE_CHARS for row in shown.split("\n"))
        assert shown.split() == text.split()  # every word, in order
    finally:
        plt.close(fig)
