"""Paper-style figures: position, lean, control torque and sliding variable against time.

The panel helpers (:func:`new_figure`, :func:`state_panels`, :func:`mark_time`,
:func:`write_figure`, :func:`line`) are shared with the run-log figure of
:func:`twmr.runlog.plot_log`, the replay what-if and the compare overlay.

A time series longer than :data:`DRAW_POINTS` is drawn as its min/max envelope
(:func:`envelope`): the same picture at the figures' resolution, without drawing every tick of
a long run (a 10-minute field log at 1 kHz has 600 000 per line).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy.typing as npt
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .sim import Trace

#: Figure formats :func:`write_figure` writes, by file extension.
FORMATS = ("png", "svg", "pdf")

#: The most points :func:`line` draws of one series: beyond it, :func:`envelope`. The figures are
#: about 1 000 pixels wide, so 20 000 points are 10 buckets a pixel column; a 10 s run at 1 kHz
#: is drawn whole.
DRAW_POINTS = 20_000


def envelope(
    t: npt.ArrayLike, y: npt.ArrayLike, max_points: int = DRAW_POINTS
) -> tuple[npt.NDArray[Any], npt.NDArray[Any]]:
    """The min/max envelope of a time series, for drawing: at most ``max_points`` points.

    Parameters
    ----------
    t : array_like
        Sample times [s], increasing.
    y : array_like
        Values, one per ``t``; NaN marks a gap.
    max_points : int
        The most points to return, >= 3.

    Returns
    -------
    (t, y) : pair of ndarray
        ``t`` and ``y`` themselves when they have at most ``max_points`` points. Otherwise the
        series is cut into ``max_points // 3`` runs of consecutive samples and each run gives
        three points, in time order: its smallest and its largest value at their own times, and
        between them a NaN if the run holds one (so a gap stays a gap) or else the later of the
        two again. Every point drawn is a sample, and every run's extremes are drawn.
    """
    import numpy as np

    tt = np.asarray(t, dtype=float)
    yy = np.asarray(y, dtype=float)
    n = len(yy)
    if max_points < 3:
        raise ValueError(f"max_points must be >= 3, got {max_points}")
    if n <= max_points:
        return tt, yy
    runs = max_points // 3
    size = -(-n // runs)  # ceil: the last run may be shorter
    runs = -(-n // size)
    pad = runs * size - n
    gaps = np.isnan(yy)
    lo_v = np.concatenate([np.where(gaps, np.inf, yy), np.full(pad, np.inf)]).reshape(runs, size)
    hi_v = np.concatenate([np.where(gaps, -np.inf, yy), np.full(pad, -np.inf)]).reshape(runs, size)
    base = np.arange(runs) * size
    lo = base + np.argmin(lo_v, axis=1)
    hi = base + np.argmax(hi_v, axis=1)
    has_gap = np.concatenate([gaps, np.zeros(pad, dtype=bool)]).reshape(runs, size).any(axis=1)
    first = np.minimum(lo, hi)
    last = np.maximum(lo, hi)
    idx = np.stack([first, last, last], axis=1).ravel()
    out_t = tt[idx]
    out_y = yy[idx].copy()
    out_y[1::3][has_gap] = np.nan
    # a run of NaN only: its argmin/argmax fall on NaN samples, which stay NaN
    return out_t, out_y


def line(ax: Axes, t: npt.ArrayLike, y: npt.ArrayLike, *fmt: str, **style: Any) -> Any:
    """``ax.plot(t, y, *fmt, **style)`` of the series' :func:`envelope`.

    Parameters
    ----------
    ax : Axes
        Where to draw.
    t, y : array_like
        Time [s] and values, one per ``t``.
    *fmt : str
        Matplotlib's format string, if any.
    **style
        Line properties (``lw``, ``label``, ...).

    Returns
    -------
    Line2D
        The line drawn.
    """
    et, ey = envelope(t, y)
    (drawn,) = ax.plot(et, ey, *fmt, **style)
    return drawn


def output_format(path: str | Path) -> str:
    """The figure format for ``path`` from its extension.

    Parameters
    ----------
    path : str or Path
        Output file.

    Returns
    -------
    str
        One of :data:`FORMATS`.

    Raises
    ------
    ValueError
        The extension is not ``.png``, ``.svg`` or ``.pdf``.
    """
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        got = f"'.{suffix}'" if suffix else "no extension"
        allowed = ", ".join(f".{f}" for f in FORMATS)
        raise ValueError(f"{path}: cannot write a figure with {got}; allowed are {allowed}")
    return suffix


#: The most characters a line of a figure's title holds (8 in wide at the medium font size).
TITLE_CHARS = 95


def suptitle(fig: Figure, text: str) -> None:
    """Title ``fig`` with ``text``, wrapped at :data:`TITLE_CHARS` so that a scenario's long
    description is not cut at the figure's edges.

    Parameters
    ----------
    fig : Figure
        The figure.
    text : str
        The title.
    """
    import textwrap

    fig.suptitle(textwrap.fill(text, TITLE_CHARS), fontsize="medium")


def new_figure(panels: int, height_in: float) -> tuple[Figure, list[Axes]]:
    """A figure of ``panels`` stacked axes sharing the time axis (Agg backend).

    Parameters
    ----------
    panels : int
        Number of axes.
    height_in : float
        Figure height [in]; the width is 8 in.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        panels, 1, figsize=(8, height_in), sharex=True, constrained_layout=True, squeeze=False
    )
    return fig, list(axes[:, 0])


def state_panels(
    axes: Sequence[Axes],
    t: npt.ArrayLike,
    x: npt.ArrayLike,
    x_ref: npt.ArrayLike,
    theta: npt.ArrayLike,
    theta_ref: npt.ArrayLike,
    u: npt.ArrayLike,
    u0: npt.ArrayLike,
    sigma: npt.ArrayLike,
    u1: npt.ArrayLike | None = None,
) -> None:
    """Draw the four paper panels on ``axes[0:4]``: ``x`` with ``x_d`` [m], ``theta`` (with
    ``theta_r`` when it is not all zero) [rad], ``u`` with ``u0`` (and ``u1``) [N m], ``sigma``.

    Parameters
    ----------
    axes : sequence of Axes
        At least four axes.
    t : array_like
        Time [s].
    x, x_ref, theta, theta_ref, u, u0, sigma : array_like
        Position and its reference [m], lean and its reference [rad], total and nominal torque
        [N m], sliding variable, one value per ``t``.
    u1 : array_like, optional
        Switching torque [N m].
    """
    import numpy as np

    ax = axes[0]
    line(ax, t, x, label="x")
    line(ax, t, x_ref, "--", label="x_d")
    ax.set_ylabel("x [m]")
    ax.legend(loc="best", fontsize="small")
    ax = axes[1]
    line(ax, t, theta, label="theta")
    if (np.nan_to_num(np.asarray(theta_ref, dtype=float)) != 0).any():
        line(ax, t, theta_ref, "--", label="theta_r")
        ax.legend(loc="best", fontsize="small")
    ax.set_ylabel("theta [rad]")
    ax = axes[2]
    line(ax, t, u, lw=0.6, label="u")
    line(ax, t, u0, lw=1.0, label="u0 (nominal)")
    if u1 is not None:
        line(ax, t, u1, lw=0.5, alpha=0.7, label="u1 (switching)")
    ax.set_ylabel("u [N m]")
    ax.legend(loc="best", fontsize="small")
    ax = axes[3]
    line(ax, t, sigma, lw=0.8)
    ax.set_ylabel("sigma")


def mark_time(axes: Sequence[Axes], t_s: float, **style: Any) -> None:
    """A vertical line at ``t_s`` [s] on every axis (``style``: matplotlib line keywords)."""
    for a in axes:
        a.axvline(t_s, **style)


def write_figure(fig: Figure, path: str | Path, fmt: str) -> Path:
    """Write ``fig`` to ``path`` in ``fmt`` via a temporary file and a rename, then close it.

    Parameters
    ----------
    fig : Figure
        The figure (closed afterwards, also on error).
    path : str or Path
        Output file.
    fmt : {"png", "svg", "pdf"}
        Format.

    Returns
    -------
    Path
        The file written.
    """
    import matplotlib.pyplot as plt

    from ._files import atomic_output

    path = Path(path)
    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=110, format=fmt)
    finally:
        plt.close(fig)
    return path


def figure(trace: Trace, title: str | None = None) -> Figure:
    """Four stacked panels: ``x`` (with its reference), ``theta``, ``u`` (with ``u0``) and
    ``sigma``, against time [s]; a fifth, the heading with its reference [rad], for a run with
    the heading loop or a setpoint script.

    Parameters
    ----------
    trace : Trace
        A SIL run.
    title : str, optional
        Figure title; defaults to the scenario name and description.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .sim import turns as _turns

    turns = _turns(trace.scenario.config)
    fig, axes = new_figure(5 if turns else 4, 11 if turns else 9)
    state_panels(
        axes,
        trace.time,
        x=trace.states[:, 0],
        x_ref=trace.x_ref[:, 0],
        theta=trace.states[:, 2],
        theta_ref=trace.x_ref[:, 2],
        u=trace.u,
        u0=trace.u0,
        sigma=trace.sigma,
    )
    if turns:
        # the heading loop's panel: the true heading against its reference
        ax = axes[4]
        line(ax, trace.time, trace.heading[:, 0], label="psi")
        line(ax, trace.time, trace.heading_ref[:, 0], "--", label="psi_d")
        ax.set_ylabel("heading [rad]")
        ax.legend(loc="best", fontsize="small")
        xy = trace.world_xy[-1]
        ax.set_title(
            f"ends at world X, Y = {xy[0]:+.3f}, {xy[1]:+.3f} m", fontsize="small", loc="right"
        )
    axes[-1].set_xlabel("time [s]")
    for a in axes:
        a.grid(True, alpha=0.3)
    sc = trace.scenario
    mode = sc.config["controller"]["mode"].upper()
    suptitle(fig, title or f"{sc.name} ({mode}): {sc.description}")
    if trace.fallen_at_s is not None:
        mark_time(axes, trace.fallen_at_s, color="red", lw=0.8)
        axes[0].set_title(f"fell at t = {trace.fallen_at_s:.2f} s", color="red", fontsize="small")
    return fig


def save(trace: Trace, path: str | Path, title: str | None = None) -> Path:
    """Write :func:`figure` to a file whose extension picks the format (``.png``, ``.svg``
    or ``.pdf``), via a temporary file, then renamed.

    Parameters
    ----------
    trace : Trace
        A SIL run.
    path : str or Path
        Output file.
    title : str, optional
        Figure title.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ValueError
        The extension is not one of :data:`FORMATS` (checked before the figure is drawn).
    """
    fmt = output_format(path)
    return write_figure(figure(trace, title), path, fmt)
