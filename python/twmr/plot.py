"""Paper-style figures: position, lean, control torque and sliding variable against time."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .sim import Trace


def figure(trace: Trace, title: str | None = None) -> Figure:
    """Four stacked panels: ``x`` (with its reference), ``theta``, ``u`` (with ``u0``) and
    ``sigma``, against time [s].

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
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True, constrained_layout=True)
    t = trace.time
    ax = axes[0]
    ax.plot(t, trace.states[:, 0], label="x")
    ax.plot(t, trace.x_ref[:, 0], "--", label="x_d")
    ax.set_ylabel("x [m]")
    ax.legend(loc="best", fontsize="small")
    ax = axes[1]
    ax.plot(t, trace.states[:, 2], label="theta")
    if (trace.x_ref[:, 2] != 0).any():
        ax.plot(t, trace.x_ref[:, 2], "--", label="theta_r")
        ax.legend(loc="best", fontsize="small")
    ax.set_ylabel("theta [rad]")
    ax = axes[2]
    ax.plot(t, trace.u, lw=0.6, label="u")
    ax.plot(t, trace.u0, lw=1.0, label="u0 (nominal)")
    ax.set_ylabel("u [N m]")
    ax.legend(loc="best", fontsize="small")
    ax = axes[3]
    ax.plot(t, trace.sigma, lw=0.8)
    ax.set_ylabel("sigma")
    ax.set_xlabel("time [s]")
    for a in axes:
        a.grid(True, alpha=0.3)
    sc = trace.scenario
    mode = sc.config["controller"]["mode"].upper()
    fig.suptitle(title or f"{sc.name} ({mode}): {sc.description}", fontsize="medium")
    if trace.fallen_at_s is not None:
        for a in axes:
            a.axvline(trace.fallen_at_s, color="red", lw=0.8)
        axes[0].set_title(f"fell at t = {trace.fallen_at_s:.2f} s", color="red", fontsize="small")
    return fig


def save(trace: Trace, path: str | Path, title: str | None = None) -> Path:
    """Write :func:`figure` to a PNG file (via a temporary file, then renamed).

    Parameters
    ----------
    trace : Trace
        A SIL run.
    path : str or Path
        Output file (``.png``).
    title : str, optional
        Figure title.

    Returns
    -------
    Path
        The file written.
    """
    import matplotlib.pyplot as plt

    from ._files import atomic_output

    path = Path(path)
    fig = figure(trace, title)
    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)
    return path
