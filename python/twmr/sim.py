"""Software-in-the-loop runs: the whole closed loop (plant, sensors, estimator, controller,
PWM mapping, safety) runs in Rust; the results come back as a :class:`Trace`."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _core, design
from ._files import atomic_output
from .scenario import Scenario, load

if TYPE_CHECKING:
    import pandas as pd

STATE_NAMES = ("x_m", "xdot_mps", "theta_rad", "thetadot_radps")


@dataclass(frozen=True)
class Trace:
    """The result of one SIL run.

    Attributes
    ----------
    scenario : Scenario
        What was run.
    time : ndarray, shape (n,)
        Tick times [s].
    states : ndarray, shape (n, 4)
        True state ``[x, xdot, theta, thetadot]`` [m, m/s, rad, rad/s] at each tick.
    estimates : ndarray, shape (n, 4)
        The controller's state estimate (equal to ``states`` with ideal sensors).
    x_ref : ndarray, shape (n, 4)
        Reference state.
    u, u0, u1 : ndarray, shape (n,)
        Torque command and its nominal and switching parts [N m].
    sigma : ndarray, shape (n,)
        Integral sliding variable.
    gamma_c : ndarray, shape (n,)
        Lean compensation [N m].
    duty : ndarray, shape (n, 2)
        Commanded PWM duty, left and right, in [-1, 1] (zero while faulted).
    wheel_torque : ndarray, shape (n,)
        Torque the drivetrain delivered [N m].
    faults : ndarray of uint16, shape (n,)
        Latched fault bits.
    fallen_at_s : float or None
        Time the body hit the ground [s], if it did (exact, also when ticks were dropped).
    heading : ndarray, shape (n, 2)
        True heading ``psi`` [rad] (counter-clockwise positive) and yaw rate [rad/s].
    world_xy : ndarray, shape (n, 2)
        True axle-centre position in the world ``[X, Y]`` [m] (``X`` along the initial
        heading).
    heading_estimate : ndarray, shape (n, 2)
        The yaw loop's heading [rad] and yaw-rate [rad/s] estimate (0 with it off).
    heading_ref : ndarray, shape (n, 2)
        Heading reference [rad] and yaw-rate reference [rad/s].
    v_ref : ndarray, shape (n,)
        Speed reference [m/s] (the plan's plus the live setpoint's; ``x_ref[:, 1]``).
    yaw_nm : ndarray, shape (n, 2)
        Yaw torque (right minus left) applied after the saturation priority, and demanded by
        the yaw law [N m].
    yaw_limited : ndarray of bool, shape (n,)
        The yaw torque yielded to the pitch torque on that tick.
    every : int
        One tick in this many was kept (1: every tick). The arrays hold ticks 0, ``every``,
        2 ``every``, ...
    summary : mapping or None
        :meth:`metrics` over every tick of the run, computed in Rust while it ran (``None``
        for a trace built by hand: then :meth:`metrics` uses the arrays).
    ticks : int or None
        Ticks the run had, kept or not (``None`` for a trace built by hand; see
        :attr:`n_ticks`).
    """

    scenario: Scenario
    time: np.ndarray
    states: np.ndarray
    estimates: np.ndarray
    x_ref: np.ndarray
    u: np.ndarray
    u0: np.ndarray
    u1: np.ndarray
    sigma: np.ndarray
    gamma_c: np.ndarray
    duty: np.ndarray
    wheel_torque: np.ndarray
    faults: np.ndarray
    fallen_at_s: float | None
    heading: np.ndarray
    world_xy: np.ndarray
    heading_estimate: np.ndarray
    heading_ref: np.ndarray
    v_ref: np.ndarray
    yaw_nm: np.ndarray
    yaw_limited: np.ndarray
    every: int = 1
    summary: Mapping[str, float] | None = field(default=None, compare=False)
    ticks: int | None = None

    @property
    def n_ticks(self) -> int:
        """Ticks the run had, kept or not."""
        return len(self.time) if self.ticks is None else self.ticks

    @property
    def inputs(self) -> np.ndarray:
        """Torque command ``u`` [N m] (python-control naming)."""
        return self.u

    @property
    def x(self) -> np.ndarray:
        """Wheel position [m]."""
        return self.states[:, 0]

    @property
    def theta(self) -> np.ndarray:
        """Body lean [rad]."""
        return self.states[:, 2]

    def window(self, t_from_s: float, t_to_s: float = math.inf) -> np.ndarray:
        """Boolean mask of the ticks with ``t_from_s <= t < t_to_s``."""
        return (self.time >= t_from_s) & (self.time < t_to_s)

    def metrics(self) -> dict[str, float]:
        """Summary numbers: maxima, final errors, chattering. They cover every tick of the run,
        also when the trace kept only every n-th tick (``every > 1``).

        Returns
        -------
        dict
            ``max_abs_u_nm``, ``max_abs_theta_rad``, ``final_x_m``, ``final_theta_rad``,
            ``final_position_error_m`` (against the reference), ``u_total_variation_nm``
            (sum of |u[k+1]-u[k]|), ``switching_frequency_hz`` (sign changes of ``u1`` per
            second), ``fallen`` (1 or 0).
        """
        if self.summary is not None:
            return dict(self.summary)
        return self.metrics_from_arrays()

    def metrics_from_arrays(self) -> dict[str, float]:
        """:meth:`metrics` computed in numpy from the ticks this trace holds."""
        du = np.abs(np.diff(self.u)).sum() if len(self.u) > 1 else 0.0
        s = np.sign(self.u1)
        s = s[s != 0]
        flips = int(np.count_nonzero(np.diff(s))) if len(s) > 1 else 0
        duration = float(self.time[-1] - self.time[0]) if len(self.time) > 1 else 0.0
        return {
            "max_abs_u_nm": float(np.max(np.abs(self.u))),
            "max_abs_theta_rad": float(np.max(np.abs(self.theta))),
            "final_x_m": float(self.x[-1]),
            "final_theta_rad": float(self.theta[-1]),
            "final_position_error_m": float(self.x[-1] - self.x_ref[-1, 0]),
            "u_total_variation_nm": float(du),
            "switching_frequency_hz": flips / duration if duration > 0 else 0.0,
            "fallen": 1.0 if self.fallen_at_s is not None else 0.0,
        }

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns (SI units in the names)."""
        cols: dict[str, np.ndarray] = {"time_s": self.time}
        for i, n in enumerate(STATE_NAMES):
            cols[n] = self.states[:, i]
        for i, n in enumerate(STATE_NAMES):
            cols[f"est_{n}"] = self.estimates[:, i]
        for i, n in enumerate(STATE_NAMES):
            cols[f"ref_{n}"] = self.x_ref[:, i]
        cols.update(
            {
                "u_nm": self.u,
                "u0_nm": self.u0,
                "u1_nm": self.u1,
                "sigma": self.sigma,
                "gamma_c_nm": self.gamma_c,
                "duty_left": self.duty[:, 0],
                "duty_right": self.duty[:, 1],
                "wheel_torque_nm": self.wheel_torque,
                "faults": self.faults.astype(np.int64),
            }
        )
        if turns(self.scenario.config):
            # the heading columns, for runs that turn (a planar run's CSV is as it was)
            cols.update(
                {
                    "heading_rad": self.heading[:, 0],
                    "yaw_rate_radps": self.heading[:, 1],
                    "world_x_m": self.world_xy[:, 0],
                    "world_y_m": self.world_xy[:, 1],
                    "est_heading_rad": self.heading_estimate[:, 0],
                    "est_yaw_rate_radps": self.heading_estimate[:, 1],
                    "ref_heading_rad": self.heading_ref[:, 0],
                    "ref_yaw_rate_radps": self.heading_ref[:, 1],
                    "ref_speed_mps": self.v_ref,
                    "yaw_nm": self.yaw_nm[:, 0],
                    "yaw_demand_nm": self.yaw_nm[:, 1],
                    "yaw_limited": self.yaw_limited.astype(np.int64),
                }
            )
        return cols

    def to_csv(
        self,
        path: str | Path,
        progress: Callable[[int, int], object] | None = None,
        block_rows: int = 8192,
    ) -> Path:
        """Write every column to a CSV file, exact floats (shortest round-trip ``repr``).

        Rows are formatted and written in blocks, so memory stays small whatever the length.
        The file is written to a temporary file, then renamed, so a failure or an interrupt
        never leaves a half-written file.

        Parameters
        ----------
        path : str or Path
            Output file.
        progress : callable, optional
            Called as ``progress(rows_written, rows_total)`` after each block.
        block_rows : int
            Rows per block.

        Returns
        -------
        Path
            The file written.
        """
        path = Path(path)
        cols = self.columns()
        n = len(self.time)
        with atomic_output(path) as tmp, tmp.open("w", newline="") as fh:
            csv.writer(fh).writerow(list(cols))
            for start in range(0, n, max(1, block_rows)):
                stop = min(n, start + max(1, block_rows))
                # tolist() gives Python floats and ints, whose repr is the exact round trip
                block = [a[start:stop].tolist() for a in cols.values()]
                fh.write(
                    "".join(",".join(map(repr, row)) + "\r\n" for row in zip(*block, strict=True))
                )
                if progress is not None:
                    progress(stop, n)
        return path

    def to_pandas(self) -> pd.DataFrame:
        """The columns as a pandas DataFrame indexed by ``time_s`` (needs pandas)."""
        import pandas as pd

        return pd.DataFrame(self.columns()).set_index("time_s")


def turns(config: Mapping[str, Any]) -> bool:
    """Whether a resolved scenario configuration can turn or has a heading reference (the yaw
    loop, a setpoint script, a heading profile, wheels or motors that differ, an initial heading
    or yaw rate): ``ismc_sim::Scenario::turns``. A run that does not keeps no yaw side (its
    heading arrays are zeros) and its CSV has no heading columns."""
    p = config.get("plant", {})
    return bool(
        config.get("yaw", {}).get("enabled")
        or config.get("setpoints")
        or config.get("reference", {}).get("heading", {"kind": "hold"}).get("kind") != "hold"
        or p.get("wheel_radius_scale", [1.0, 1.0]) != [1.0, 1.0]
        or p.get("motor_constant_scale", [1.0, 1.0]) != [1.0, 1.0]
        or p.get("initial_heading_rad", 0.0) != 0.0
        or p.get("initial_yaw_rate_radps", 0.0) != 0.0
    )


def _trace(scenario: Scenario, out: dict[str, Any]) -> Trace:
    return Trace(
        scenario=scenario,
        time=out["time"],
        states=out["states"],
        estimates=out["estimates"],
        x_ref=out["x_ref"],
        u=out["u"],
        u0=out["u0"],
        u1=out["u1"],
        sigma=out["sigma"],
        gamma_c=out["gamma_c"],
        duty=out["duty"],
        wheel_torque=out["wheel_torque"],
        faults=out["faults"],
        fallen_at_s=out["fallen_at_s"],
        heading=out["heading"],
        world_xy=out["world_xy"],
        heading_estimate=out["heading_estimate"],
        heading_ref=out["heading_ref"],
        v_ref=out["v_ref"],
        yaw_nm=out["yaw_nm"],
        yaw_limited=out["yaw_limited"],
        every=int(out.get("every", 1)),
        summary=out.get("metrics"),
        ticks=out.get("ticks"),
    )


def run(
    scenario: Scenario | str | Path,
    overrides: Sequence[str] = (),
    *,
    every: int = 1,
    progress: Callable[[int, int], object] | None = None,
) -> Trace:
    """Run one scenario in the Rust SIL.

    The run looks at Python every 4096 ticks: Ctrl-C (KeyboardInterrupt) stops it there, and
    so does an exception raised by ``progress``.

    Parameters
    ----------
    scenario : Scenario, str or Path
        A resolved scenario, a preset name (``"s1"``) or a TOML file.
    overrides : sequence of str
        ``key=value`` overrides (see :func:`twmr.scenario.load`).
    every : int
        Keep one tick in this many in the trace (ticks 0, ``every``, ...), to save memory on
        long runs; :meth:`Trace.metrics` still covers every tick.
    progress : callable, optional
        Called as ``progress(ticks_done, ticks_total)`` every 4096 ticks and at the end.

    Returns
    -------
    Trace
        The kept ticks of the run.
    """
    if not isinstance(scenario, Scenario):
        scenario = load(scenario, overrides)
    elif overrides:
        scenario = scenario.with_overrides(overrides)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every must be an integer >= 1, got {every!r}")
    return _trace(scenario, _core.simulate(scenario.to_json(), every, progress))


@dataclass(frozen=True)
class Figure:
    """One of a scenario's own figures (the numbers the README's preset table cites).

    Attributes
    ----------
    key : str
        The figure's name in the scenario's ``figures`` list (see :data:`FIGURES`).
    label : str
        What it is, e.g. ``"travel lean"``.
    value : float
        The value, in ``unit``.
    unit : str
        SI unit, or ``""``.
    how : str
        How it was computed (window, closed form), for the reader.
    """

    key: str
    label: str
    value: float
    unit: str
    how: str

    def text(self) -> str:
        """``label value unit (how)`` with four significant digits."""
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.label} {self.value:.4g}{unit} ({self.how})"


def _span(t0: float, t1: float) -> str:
    return f"{t0:g}-{t1:g} s"


def _travel_window(trace: Trace) -> tuple[float, float] | None:
    """The constant-speed part of a ``ramp_hold`` reference: from 3 s after the ramp starts
    (the transient) to the end of the ramp."""
    prof = trace.scenario.config["reference"].get("profile", {})
    if prof.get("kind") != "ramp_hold":
        return None
    t0, t1 = float(prof["start_s"]) + 3.0, float(prof["end_s"])
    return (t0, t1) if t1 > t0 else None


def _tail(trace: Trace, seconds: float) -> tuple[float, float]:
    end = float(trace.scenario.config["duration_s"])
    return max(0.0, end - seconds), end


def _figures_travel(trace: Trace, key: str) -> list[Figure]:
    win = _travel_window(trace)
    if win is None:
        return []
    mask = trace.window(*win)
    if not mask.any():
        return []
    lag = trace.x_ref[mask, 0] - trace.x[mask]
    if key == "travel_lag":
        return [Figure(key, "travel lag", float(np.mean(lag)), "m", f"mean x_d - x, {_span(*win)}")]
    if key == "travel_error":
        err = float(np.max(np.abs(lag)))
        return [Figure(key, "largest travel error", err, "m", f"max |x_d - x|, {_span(*win)}")]
    lean = float(np.mean(trace.theta[mask]))
    cfg = trace.scenario.config
    how = f"mean theta, {_span(*win)}"
    fr = cfg["plant"]["friction"]
    try:
        closed = design.theta_r_travel(
            design.RobotModel.from_mapping(cfg["plant"]["params"]),
            float(cfg["reference"]["profile"]["speed_mps"]),
            float(fr["ground_viscous_ns_per_m"]),
            float(fr["ground_coulomb_n"]),
        )
        how += f"; closed form asin(r f_r / (m_p g l)) = {closed:.4g}"
    except design.DesignError:
        pass
    return [Figure(key, "travel lean", lean, "rad", how)]


def _figures_equilibrium(trace: Trace, key: str) -> list[Figure]:
    win = _tail(trace, 5.0)
    mask = trace.window(*win)
    if not mask.any():  # with a large ``every``, no kept tick may fall in the window
        return []
    e1 = float(np.mean(trace.x[mask] - trace.x_ref[mask, 0]))
    theta_e = float(np.mean(trace.theta[mask]))
    span = _span(*win)
    out = [
        Figure(key, "theta_e", theta_e, "rad", f"mean theta, {span}"),
        Figure(key, "e1", e1, "m", f"mean x - x_d, {span}"),
    ]
    if theta_e != 0.0:
        cfg = trace.scenario.config
        how = "m/rad"
        try:
            closed = design.position_error_per_lean(
                design.RobotModel.from_mapping(cfg["model"]), cfg["controller"]["gains"]
            )
            how = f"closed form (A43/B4 - k3) / k1 = {closed:.4g}"
        except design.DesignError:
            pass
        out.append(Figure(key, "e1/theta_e", e1 / theta_e, "m/rad", how))
    return out


def _figures_residual(trace: Trace, key: str) -> list[Figure]:
    win = _tail(trace, 5.0)
    mask = trace.window(*win)
    if not mask.any():
        return []
    err = float(np.max(np.abs(trace.x[mask] - trace.x_ref[mask, 0])))
    return [Figure(key, "residual error", err, "m", f"max |x - x_d|, {_span(*win)}")]


def _figures_push(trace: Trace, key: str) -> list[Figure]:
    out = []
    for push in trace.scenario.config["plant"].get("pushes", []):
        t0 = float(push["time_s"])
        win = (t0, t0 + 4.0)
        mask = trace.window(*win)
        if not mask.any():
            continue
        d = float(np.max(np.abs(trace.x[mask] - trace.x_ref[mask, 0])))
        out.append(Figure(key, "pushed", d, "m", f"max |x - x_d|, {_span(*win)}"))
    win = _tail(trace, 2.0)
    mask = trace.window(*win)
    if out and mask.any():
        back = float(np.max(np.abs(trace.x[mask] - trace.x_ref[mask, 0])))
        out.append(Figure(key, "back within", back, "m", f"max |x - x_d|, {_span(*win)}"))
    return out


def _figures_stall(trace: Trace, key: str) -> list[Figure]:
    win = _tail(trace, 5.0)
    mask = trace.window(*win)
    if not mask.any():
        return []
    span = _span(*win)
    return [
        Figure(key, "stalled at x", float(trace.x[-1]), "m", "last tick"),
        Figure(key, "lean", float(trace.theta[-1]), "rad", "last tick"),
        Figure(
            key,
            "wheel speed",
            float(np.max(np.abs(trace.states[mask, 1]))),
            "m/s",
            f"max |xdot|, {span}: 0 when the friction sticks",
        ),
    ]


_FIGURE_FUNCS: dict[str, Callable[[Trace, str], list[Figure]]] = {
    "travel_lean": _figures_travel,
    "travel_lag": _figures_travel,
    "travel_error": _figures_travel,
    "equilibrium": _figures_equilibrium,
    "residual_error": _figures_residual,
    "push": _figures_push,
    "stall": _figures_stall,
}


def figures(trace: Trace) -> list[Figure]:
    """The scenario's own figures: those named by its ``figures`` key (see
    :data:`twmr.scenario.FIGURES`), the numbers the README's preset table cites.

    They are window means and maxima over the ticks the trace holds: with ``every > 1``
    they come from the kept ticks only (unlike :meth:`Trace.metrics`).

    Parameters
    ----------
    trace : Trace
        A SIL run.

    Returns
    -------
    list of Figure
        In the order the scenario names them; a figure whose window the run does not reach
        is left out.
    """
    out: list[Figure] = []
    for key in trace.scenario.figures:
        out.extend(_FIGURE_FUNCS[key](trace, key))
    return out


def _check_threads(threads: object) -> None:
    """Refuse a thread count the Rust pool cannot take (``ValueError`` naming the range)."""
    if isinstance(threads, bool) or not isinstance(threads, int) or not 0 <= threads <= 1024:
        raise ValueError(f"threads must be an integer in 0..1024 (0: one per CPU), got {threads!r}")


def run_batch(
    scenarios: Iterable[Scenario], *, threads: int = 1, vectorise: bool = True
) -> dict[str, np.ndarray]:
    """Run many resolved scenarios in one Rust call and return per-run summaries.

    Each row is bit for bit what :func:`run` of that scenario alone reports. Robots with ideal
    sensors and torque, no Coulomb friction, backlash or force pushes and an ``lqr``/``ismc``
    law run in vectorised lanes (``ismc_sim::batch``); the others run alone, in the same
    call.

    Parameters
    ----------
    scenarios : iterable of Scenario
        Resolved scenarios.
    threads : int
        Threads of the Rust pool (0: one per CPU).
    vectorise : bool
        Use the vectorised lanes where they apply (``False``: every robot alone).

    Returns
    -------
    dict
        ``final_state``, ``final_x_ref`` (n, 4), ``max_abs_theta`` [rad], ``max_abs_u``
        [N m], ``mse_position`` [m^2], ``ticks``, ``u_total_variation`` [N m],
        ``switching_frequency_hz`` [Hz], ``fallen_at_s`` [s] (NaN: never), ``faults``,
        ``fallen`` (bool), ``vectorised`` (bool).
    """
    _check_threads(threads)
    return _core.simulate_batch([s.to_json() for s in scenarios], threads, vectorise)


def run_batch_overrides(
    base: Scenario,
    overrides: Mapping[str, Any],
    *,
    threads: int = 1,
    vectorise: bool = True,
) -> dict[str, np.ndarray]:
    """Run copies of one resolved scenario with some numbers set robot by robot, in one Rust
    call: what :func:`run_batch` gives for the scenarios whose JSON holds those numbers, bit
    for bit, without a JSON text per robot (the base is sent and parsed once).

    The keys name numbers of the resolved scenario as its errors name them
    (``plant.initial_state[2]``, ``controller.gains[0]``, ``plant.params.body_mass_kg``,
    ``duration_s``...; a key not allowed is refused with the list of those allowed). They are
    set after resolution: nothing is designed again (setting ``model.*`` leaves
    ``controller.gains`` as they are); use :func:`vary` for a key of the TOML.

    Parameters
    ----------
    base : Scenario
        The resolved scenario every robot starts from.
    overrides : mapping of str to array_like
        Key -> one finite number per robot (in the key's SI unit); every array of the same
        length, the number of robots. At least one key.
    threads : int
        Threads of the Rust pool (0: one per CPU).
    vectorise : bool
        Use the vectorised lanes where they apply (``False``: every robot alone).

    Returns
    -------
    dict
        As :func:`run_batch`, one row per robot.

    Raises
    ------
    twmr._core.ConfigError
        No key, arrays of different lengths or not 1-D, a key not allowed or given twice, a
        number not finite, or a robot the scenario's checks refuse (``[i].key``).
    """
    _check_threads(threads)
    if not overrides:
        raise _core.ConfigError("overrides", "give at least one key (the robots are its values)")
    keys = list(overrides)
    cols = [np.asarray(overrides[k], dtype=np.float64) for k in keys]
    for k, c in zip(keys, cols, strict=True):
        if c.ndim != 1 or len(c) != len(cols[0]):
            raise _core.ConfigError(
                k,
                f"must be a 1-D array of one number per robot, of the same length as "
                f"{keys[0]!r} ({len(cols[0])}), got shape {c.shape}",
            )
    values = np.ascontiguousarray(np.stack(cols, axis=1))
    return _core.simulate_batch_overrides(base.to_json(), keys, values, threads, vectorise)


def vary(base: Scenario, key: str, values: Iterable[Any]) -> list[Scenario]:
    """Copies of ``base`` with one dotted key set to each value (for batch sweeps)."""
    return [base.with_overrides([f"{key}={json.dumps(v)}"]) for v in values]
