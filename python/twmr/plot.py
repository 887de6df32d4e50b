"""Paper-style figures: position, lean, control torque and sliding variable against time.

The panel helpers (:func:`new_figure`, :func:`state_panels`, :func:`mark_time`,
:func:`write_figure`) are shared with the run-log figure of :func:`twmr.runlog.plot_log`.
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
    ax.plot(t, x, label="x")
    ax.plot(t, x_ref, "--", label="x_d")
    ax.set_ylabel("x [m]")
    ax.legend(loc="best", fontsize="small")
    ax = axes[1]
    ax.plot(t, theta, label="theta")
    if (np.nan_to_num(np.asarray(theta_ref, dtype=float)) != 0).any():
        ax.plot(t, theta_ref, "--", label="theta_r")
        ax.legend(loc="best", fontsize="small")
    ax.set_ylabel("theta [rad]")
    ax = axes[2]
    ax.plot(t, u, lw=0.6, label="u")
    ax.plot(t, u0, lw=1.0, label="u0 (nominal)")
    if u1 is not None:
        ax.plot(t, u1, lw=0.5, alpha=0.7, label="u1 (switching)")
    ax.set_ylabel("u [N m]")
    ax.legend(loc="best", fontsize="small")
    ax = axes[3]
    ax.plot(t, sigma, lw=0.8)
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
        ax.plot(trace.time, trace.heading[:, 0], label="psi")
        ax.plot(trace.time, trace.heading_ref[:, 0], "--", label="psi_d")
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
    fig.suptitle(title or f"{sc.name} ({mode}): {sc.description}", fontsize="medium")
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
