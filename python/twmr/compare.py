"""``twmr compare``: one scenario under several controllers, one metrics row each, and overlay
plots.

The metrics (:func:`controller_metrics`), all from the run's trace, SI units:

- ``settling_time_s``: time of the last exit of the position error ``x - x_d`` from the band
  ``band_m`` (``inf`` when the run ends outside it), over the whole run;
- ``overshoot_m``: :func:`twmr.metrics.overshoot` of the position error from its initial value
  to 0 (for a start at the reference, the largest ``|x - x_d|``);
- ``steady_state_error_m``: mean ``|x - x_d|`` over the last ``tail_s`` seconds;
- ``itae_m_s2``: ``integral t |x - x_d| dt``; ``u2_n2m2s``: ``integral u^2 dt``;
- ``u_tv_per_s`` and ``du_switch_hz``: the chattering index
  (:func:`twmr.metrics.chattering_index`);
- ``max_tilt_rad``: largest ``|theta|``;
- ``max_push_ns``: the largest push recovered (:func:`largest_push_recovered`).
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import controllers, metrics, sim
from .scenario import Scenario

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "PushSearch",
    "S7_PUSH",
    "compare",
    "controller_metrics",
    "largest_push_recovered",
    "overlay_figure",
    "push_recovered",
]

#: S7's push (python/twmr/scenarios/s7.toml): a 3 N force on the body for 0.2 s (0.6 N s),
#: used when the scenario has no force push of its own.
S7_PUSH: dict[str, Any] = {"kind": "force", "time_s": 18.0, "force_n": 3.0, "duration_s": 0.2}
#: Seconds after the end of the push that a push run lasts.
PUSH_SETTLE_S = 5.0
#: Recovered: at the end of the push run the body is within this tilt [rad] ...
RECOVERED_TILT_RAD = 0.05
#: ... and this distance of the reference [m] (and it never fell or faulted).
RECOVERED_POSITION_M = 0.5


@dataclass(frozen=True)
class PushSearch:
    """How :func:`largest_push_recovered` searches.

    Attributes
    ----------
    doublings : int
        At most this many doublings of the push from its template's impulse to find one that
        is not recovered.
    bisections : int
        Bisection steps between the largest recovered and the smallest failed impulse.
    """

    doublings: int = 6
    bisections: int = 8


def _push_template(scenario: Scenario) -> dict[str, Any]:
    """The scenario's first force push, else :data:`S7_PUSH` placed at half the run (if the run
    is shorter than S7's push time)."""
    for p in scenario.config["plant"].get("pushes", []):
        if p.get("kind") == "force":
            return dict(p)
    push = dict(S7_PUSH)
    push["time_s"] = min(push["time_s"], 0.5 * float(scenario.config["duration_s"]))
    return push


def push_recovered(scenario: Scenario, impulse_ns: float) -> bool:
    """Whether the robot recovers from the scenario's push (:func:`_push_template`) scaled to
    ``impulse_ns`` [N s] (same duration, force ``impulse / duration``).

    The run ends :data:`PUSH_SETTLE_S` after the push; other pushes are removed. Recovered: it
    never fell, no fault latched, and at the end ``|theta| < RECOVERED_TILT_RAD`` and
    ``|x - x_d| < RECOVERED_POSITION_M``.
    """
    push = _push_template(scenario)
    push["force_n"] = float(impulse_ns) / float(push["duration_s"])
    raw = copy.deepcopy(scenario.raw)
    raw.setdefault("plant", {})["pushes"] = [push]
    raw["duration_s"] = float(push["time_s"]) + float(push["duration_s"]) + PUSH_SETTLE_S
    from .scenario import resolve

    tr = sim.run(resolve(raw, scenario.source), every=1000)
    m = tr.metrics()
    return bool(
        m["fallen"] == 0.0
        and int(tr.faults[-1]) == 0
        and abs(m["final_theta_rad"]) < RECOVERED_TILT_RAD
        and abs(m["final_position_error_m"]) < RECOVERED_POSITION_M
    )


def largest_push_recovered(scenario: Scenario, search: PushSearch = PushSearch()) -> float:
    """The largest push impulse [N s] the robot recovers from, by bisection.

    Starting from the template push's impulse ``J0`` (S7's 0.6 N s): if ``J0`` is recovered the
    impulse is doubled until a push fails (at most ``search.doublings`` times: if all are
    recovered, the last is returned, a lower bound); if ``J0`` fails it is halved the same way.
    Then ``search.bisections`` bisection steps between the recovered and the failed impulse;
    the result is the largest impulse found recovered (0 if none was), so it is within
    ``(failed - recovered) / 2^bisections`` below the true threshold when recovery is monotone
    in the impulse.
    """
    push = _push_template(scenario)
    j0 = abs(float(push["force_n"]) * float(push["duration_s"])) or 0.6
    sign = -1.0 if float(push["force_n"]) < 0 else 1.0
    ok, bad = 0.0, math.nan
    if push_recovered(scenario, sign * j0):
        ok = j = j0
        for _ in range(search.doublings):
            j *= 2.0
            if not push_recovered(scenario, sign * j):
                bad = j
                break
            ok = j
        if math.isnan(bad):
            return ok
    else:
        bad = j = j0
        for _ in range(search.doublings):
            j *= 0.5
            if push_recovered(scenario, sign * j):
                ok = j
                break
            bad = j
        if ok == 0.0:
            return 0.0
    for _ in range(search.bisections):
        mid = 0.5 * (ok + bad)
        if push_recovered(scenario, sign * mid):
            ok = mid
        else:
            bad = mid
    return ok


def controller_metrics(
    trace: sim.Trace, band_m: float = 0.01, tail_s: float = 2.0
) -> dict[str, float]:
    """The metrics of the module docstring (all but ``max_push_ns``) from a full trace."""
    t = trace.time
    err = trace.x - trace.x_ref[:, 0]
    ci = metrics.chattering_index(t, trace.u)
    return {
        "settling_time_s": metrics.settling_time(t, err, band_m),
        "overshoot_m": metrics.overshoot(err, float(err[0]), 0.0),
        "steady_state_error_m": metrics.steady_state_error(t, err, tail_s),
        "itae_m_s2": metrics.itae(t, err),
        "u2_n2m2s": metrics.torque_energy(t, trace.u),
        "u_tv_per_s": ci.total_variation_per_s,
        "du_switch_hz": ci.switching_frequency_hz,
        "max_tilt_rad": float(np.max(np.abs(trace.theta))),
        "fallen": 0.0 if trace.fallen_at_s is None else 1.0,
    }


@dataclass(frozen=True)
class Row:
    """One controller's result."""

    controller: str
    metrics: dict[str, float]


def compare(
    scenario: Scenario,
    names: Sequence[str],
    *,
    band_m: float = 0.01,
    tail_s: float = 2.0,
    push_search: PushSearch | None = PushSearch(),
    progress: Callable[[str], object] | None = None,
) -> tuple[list[Row], dict[str, sim.Trace]]:
    """Run ``scenario`` under each controller of ``names`` (see :mod:`twmr.controllers`).

    Returns the rows (``max_push_ns`` is left out when ``push_search`` is ``None``) and the
    traces by name.
    """
    names = controllers.parse_names(list(names))
    selected = {n: controllers.select(n, scenario) for n in names}  # every error before work
    rows: list[Row] = []
    traces: dict[str, sim.Trace] = {}
    for n, sc in selected.items():
        if progress is not None:
            progress(n)
        tr = sim.run(sc)
        m = controller_metrics(tr, band_m, tail_s)
        if push_search is not None:
            m["max_push_ns"] = largest_push_recovered(sc, push_search)
        rows.append(Row(n, m))
        traces[n] = tr
    return rows, traces


def same_torques(traces: Mapping[str, sim.Trace], scenario: Scenario) -> list[str]:
    """One sentence for each controller whose torque equals, tick for tick and bit for bit, an
    earlier one's in ``traces`` (order kept), with the reason where it is a known one: a reader
    of two identical rows should not have to guess whether the option took effect.

    Returns
    -------
    list of str
        E.g. ``"ismc ran the torques of lqr at every tick: ..."``; empty when all differ.
    """
    out: list[str] = []
    names = list(traces)
    for i, n in enumerate(names):
        twin = next((m for m in names[:i] if np.array_equal(traces[m].u, traces[n].u)), None)
        if twin is None:
            continue
        why = controllers.lqr_law_reason(n, controllers.select(n, scenario))
        out.append(f"{n} ran the torques of {twin} at every tick" + (f": {why}" if why else ""))
    return out


COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("settling_time_s", "settle[s]", "{:9.3f}"),
    ("overshoot_m", "overshoot[m]", "{:12.4f}"),
    ("steady_state_error_m", "ss_err[m]", "{:9.4f}"),
    ("itae_m_s2", "ITAE[m s2]", "{:10.4g}"),
    ("u2_n2m2s", "int_u2[N2m2s]", "{:13.4g}"),
    ("u_tv_per_s", "TV(u)[Nm/s]", "{:11.4g}"),
    ("du_switch_hz", "du_sw[Hz]", "{:9.1f}"),
    ("max_tilt_rad", "max_tilt[rad]", "{:13.4f}"),
    ("max_push_ns", "max_push[Ns]", "{:12.3f}"),
)


def table(rows: Sequence[Row]) -> list[str]:
    """The rows as fixed-width text lines, a header first."""
    cols = [c for c in COLUMNS if all(c[0] in r.metrics for r in rows)]
    head = f"{'controller':<10} " + " ".join(
        f"{label:>{len(fmt.format(0.0))}}" for _, label, fmt in cols
    )
    lines = [head]
    for r in rows:
        cells = " ".join(fmt.format(r.metrics[k]) for k, _, fmt in cols)
        lines.append(f"{r.controller:<10} {cells}")
    return lines


def rows_json(rows: Sequence[Row]) -> str:
    """The rows as JSON (``inf`` written as ``"inf"``)."""

    def fix(v: float) -> float | str:
        return v if math.isfinite(v) else str(v)

    return json.dumps(
        [{"controller": r.controller, **{k: fix(v) for k, v in r.metrics.items()}} for r in rows],
        indent=1,
    )


#: Width of the moving mean drawn over each torque in the overlay [s].
U_MEAN_WINDOW_S = 0.1


def moving_mean(time_s: np.ndarray, values: np.ndarray, window_s: float) -> tuple[Any, Any]:
    """The mean of ``values`` over each full window of ``window_s``, placed at the window's
    centre (no window is padded, so the result is shorter than the input by the window less
    one sample).

    Parameters
    ----------
    time_s : numpy.ndarray
        Evenly spaced times [s].
    values : numpy.ndarray
        One value per time (any unit).
    window_s : float
        Window width [s]; rounded to whole samples, at least one.

    Returns
    -------
    tuple of numpy.ndarray
        The window centres [s] and the means (the unit of ``values``).
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(values, dtype=float)
    if len(t) < 2:
        return t, v
    n = max(1, min(len(v), round(window_s / float(t[1] - t[0]))))
    mean = np.convolve(v, np.ones(n) / n, mode="valid")
    start = (n - 1) / 2.0
    centre = np.interp(np.arange(len(mean)) + start, np.arange(len(t)), t)
    return centre, mean


def overlay_figure(traces: Mapping[str, sim.Trace], title: str) -> Figure:
    """Position, lean and torque of every run, overlaid, against time [s]. The torque panel
    draws every tick faintly and its :data:`U_MEAN_WINDOW_S` moving mean in the run's colour:
    a switching law that chatters at the loop rate would otherwise hide every other run."""
    from .plot import line, new_figure, suptitle

    fig, axes = new_figure(3, 8)
    first = next(iter(traces.values()))
    line(axes[0], first.time, first.x_ref[:, 0], "k--", lw=0.8, label="x_d")
    for name, tr in traces.items():
        colour = line(axes[0], tr.time, tr.x, lw=1.0, label=name).get_color()
        line(axes[1], tr.time, tr.theta, lw=1.0, color=colour, label=name)
        line(axes[2], tr.time, tr.u, lw=0.4, alpha=0.2, color=colour)
        line(
            axes[2], *moving_mean(tr.time, tr.u, U_MEAN_WINDOW_S), lw=1.0, color=colour, label=name
        )
    axes[0].set_ylabel("x [m]")
    axes[1].set_ylabel("theta [rad]")
    axes[2].set_ylabel(f"u [N m] ({U_MEAN_WINDOW_S * 1e3:g} ms mean; faint: every tick)")
    axes[2].set_xlabel("time [s]")
    axes[0].legend(fontsize="small", ncol=len(traces) + 1)
    for a in axes:
        a.grid(True, alpha=0.3)
    suptitle(fig, title)
    return fig


def save_overlay(traces: Mapping[str, sim.Trace], path: str | Path, title: str) -> Path:
    """Write :func:`overlay_figure` (format from the extension, via a temporary file)."""
    from .plot import output_format, write_figure

    fmt = output_format(path)
    return write_figure(overlay_figure(traces, title), path, fmt)


def as_dict(search: PushSearch) -> dict[str, int]:
    """The search settings as a plain dict (for reports)."""
    return asdict(search)
