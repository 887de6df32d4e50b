"""Gain optimisation: scipy searches log-scaled ``diag(Q)``, ``R``, ``rho0`` and ``eps`` for the
lowest closed-loop cost over a set of scenarios, under the constraint that every Monte Carlo
draw balances (``twmr tune optimize``).

Each evaluation

1. designs the gains ``k = lqr(model, diag(q), r)`` (:func:`twmr.design.lqr`);
2. refuses a design whose *sampled* nominal loop, at the scenario's period and with its
   sensor-to-actuator delay, is not stable (:func:`twmr.design.sampled_loop_radius` >= 1):
   cost ``inf``;
3. runs every scenario with these gains in the Rust SIL (:func:`twmr.sim.run`) and adds up,
   per scenario, the weighted ITAE of the position and tilt errors, ``integral u^2 dt`` and
   the chattering index (total variation of ``u`` per second and its switching frequency,
   :func:`twmr.metrics.chattering_index`); a scenario that falls or latches a fault costs
   ``inf``;
4. runs ``mc_draws`` seeded draws of every scenario (:mod:`twmr.montecarlo`'s draws, in the
   Rust batch :func:`twmr._core.simulate_batch`) and adds ``weights.failed_draw`` for each
   draw that does not balance (the constraint, as a penalty: the result reports whether it
   holds).

Everything is seeded, so the same call gives the same result bit for bit. SI units.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from . import design, metrics, montecarlo, sim, weights
from . import scenario as scenario_mod
from ._files import atomic_output
from ._tomllib import tomllib
from .errors import TwmrError

__all__ = [
    "DEFAULT_BOUNDS",
    "DEFAULT_VARY",
    "PARAMETERS",
    "Cost",
    "Gains",
    "OptimizeError",
    "TuneResult",
    "Weights",
    "apply_gains",
    "evaluate",
    "load_gains",
    "optimize",
    "write_gains",
    "write_report",
]


class OptimizeError(TwmrError, ValueError):
    """A tuning request that cannot be run: names what was wrong and what is allowed."""


#: The parameters the optimiser can move (each searched on a log10 scale):
#: name -> what it is [unit].
PARAMETERS: dict[str, str] = {
    "q_x": "Q weight of the wheel position x [(N m)^2/m^2]",
    "q_xdot": "Q weight of the wheel speed [(N m)^2 s^2/m^2]",
    "q_theta": "Q weight of the lean theta [(N m)^2/rad^2]",
    "q_thetadot": "Q weight of the lean rate [(N m)^2 s^2/rad^2]",
    "r": "R, the input weight [dimensionless]",
    "rho0": "ISMC switching gain, constant part [N m]",
    "eps": "boundary-layer width of sat/tanh switching [sliding-variable units]",
}

#: Default search bounds (low, high) of each parameter, in its unit.
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "q_x": (1e-4, 1e4),
    "q_xdot": (1e-4, 1e4),
    "q_theta": (1e-4, 1e5),
    "q_thetadot": (1e-4, 1e4),
    "r": (1e-3, 1e3),
    "rho0": (1e-3, 10.0),
    "eps": (1e-4, 1.0),
}

#: The Monte Carlo variations of the constraint unless told otherwise.
DEFAULT_VARY: tuple[str, ...] = ("body_mass=30%", "com_height=30%")

#: The cost scipy sees for a refused design (``inf`` itself upsets the simplex arithmetic).
REFUSED_COST = 1e15


@dataclass(frozen=True)
class Weights:
    """Weights of the cost terms; the cost of one scenario is the sum of weight x term.

    Attributes
    ----------
    itae_position : float
        Per ``integral t |x - x_ref| dt`` [1/(m s^2)].
    itae_tilt : float
        Per ``integral t |theta - theta_ref| dt`` [1/(rad s^2)].
    u2 : float
        Per ``integral u^2 dt`` [1/(N^2 m^2 s)].
    total_variation : float
        Per total variation of ``u`` per second [s/(N m)].
    switching : float
        Per switching frequency of ``u`` (sign changes of ``du`` per second) [s].
    failed_draw : float
        Added for each Monte Carlo draw that does not balance (the constraint's penalty).
    """

    itae_position: float = 10.0
    itae_tilt: float = 10.0
    u2: float = 0.01
    total_variation: float = 1e-3
    switching: float = 1e-4
    failed_draw: float = 1e3

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> Weights:
        """Weights from ``{name: value}`` (names left out keep their defaults).

        Raises
        ------
        OptimizeError
            For an unknown name, a value that is not a finite number >= 0, or all cost
            weights 0.
        """
        names = [f.name for f in fields(cls)]
        out: dict[str, float] = {}
        for k, v in values.items():
            if k not in names:
                raise OptimizeError(f"weights: unknown term {k!r}; allowed: {', '.join(names)}")
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise OptimizeError(f"weights: {k} must be a finite number >= 0, got {v!r}")
            if v < 0:
                raise OptimizeError(f"weights: {k} must be >= 0, got {v!r}")
            out[k] = float(v)
        w = cls(**out)
        if all(getattr(w, n) == 0.0 for n in names if n != "failed_draw"):
            raise OptimizeError("weights: at least one cost term must have a weight > 0")
        return w


@dataclass(frozen=True)
class Gains:
    """One point of the search: the LQR weights and the switching parameters.

    Attributes
    ----------
    q : tuple of 4 float
        ``diag(Q)`` for ``[x, xdot, theta, thetadot]``.
    r : float
        ``R`` (> 0).
    rho : dict
        ``rho0`` [N m], ``rho_x2`` [N m s/m], ``rho_x4`` [N m s/rad].
    eps : float
        Boundary-layer width (> 0).
    """

    q: tuple[float, float, float, float]
    r: float
    rho: dict[str, float]
    eps: float

    def value(self, name: str) -> float:
        """The parameter ``name`` (:data:`PARAMETERS`)."""
        if name.startswith("q_"):
            return self.q[_Q_NAMES.index(name)]
        if name == "rho0":
            return self.rho["rho0"]
        return float(getattr(self, name))

    def with_values(self, values: Mapping[str, float]) -> Gains:
        """A copy with some parameters set."""
        q = list(self.q)
        rho = dict(self.rho)
        kw: dict[str, Any] = {}
        for k, v in values.items():
            if k.startswith("q_"):
                q[_Q_NAMES.index(k)] = float(v)
            elif k == "rho0":
                rho["rho0"] = float(v)
            else:
                kw[k] = float(v)
        return replace(self, q=(q[0], q[1], q[2], q[3]), rho=rho, **kw)


_Q_NAMES = ("q_x", "q_xdot", "q_theta", "q_thetadot")


@dataclass(frozen=True)
class Cost:
    """The cost of one :class:`Gains` over the scenarios.

    Attributes
    ----------
    total : float
        The sum of ``scenarios[i]["cost"]`` and the Monte Carlo penalty; ``inf`` when refused.
    refused : str
        Why the design was refused ("" when it was not).
    gains : list of float
        ``k`` designed by LQR [N m/m, N m s/m, N m/rad, N m s/rad] (empty if the design failed).
    scenarios : list of dict
        Per scenario: ``name``, the raw terms (``itae_position_m_s2``, ``itae_tilt_rad_s2``,
        ``u2_n2m2s``, ``total_variation_nm_per_s``, ``switching_hz``), ``cost`` and ``fallen``.
    mc_balanced, mc_draws : int
        Draws that balanced, of those run (``mc_draws`` is 0 when the Monte Carlo was not run).
    """

    total: float
    refused: str = ""
    gains: list[float] = field(default_factory=list)
    scenarios: list[dict[str, Any]] = field(default_factory=list)
    mc_balanced: int = 0
    mc_draws: int = 0

    @property
    def mc_success_rate_pct(self) -> float:
        """Share of the Monte Carlo draws that balanced [%] (NaN if none were run)."""
        return 100.0 * self.mc_balanced / self.mc_draws if self.mc_draws else math.nan

    @property
    def constraint_holds(self) -> bool:
        """Whether the design was accepted and every Monte Carlo draw balanced."""
        return not self.refused and self.mc_draws > 0 and self.mc_balanced == self.mc_draws


def _model(sc: scenario_mod.Scenario) -> design.RobotModel:
    return design.RobotModel.from_mapping(sc.config["model"])


def start_gains(scenarios: Sequence[scenario_mod.Scenario]) -> Gains:
    """The search's default start: ``q`` and ``r`` of the first scenario that designs its gains
    by LQR (the resolver's defaults when it names neither), ``rho`` and ``eps`` as the first
    ISMC scenario (else the first scenario) resolves them.

    Raises
    ------
    OptimizeError
        When every scenario gives fixed ``gains`` (then pass ``start``, ``--from-q``).
    """
    scs = list(scenarios)
    designed = [s for s in scs if "gains" not in s.raw.get("controller", {})]
    if not designed:
        raise OptimizeError(
            f"{scs[0].source}: controller.gains are fixed, so there is no Q to start from; give "
            "the start weights (--from-q, and --from-r if R is not 1)"
        )
    c = designed[0].raw.get("controller", {})
    q = [float(v) for v in c.get("q", weights.PITCH_Q)]
    ismc = [s for s in scs if s.config["controller"]["mode"] == "ismc"]
    cfg = (ismc or scs)[0].config["controller"]
    return Gains(
        q=(q[0], q[1], q[2], q[3]),
        r=float(c.get("r", weights.PITCH_R)),
        rho={k: float(cfg["rho"][k]) for k in ("rho0", "rho_x2", "rho_x4")},
        eps=float(cfg["eps"]),
    )


def _controller_table(gains: Gains, k: Sequence[float]) -> dict[str, Any]:
    return {
        "gains": [float(v) for v in k],
        "rho": {n: float(gains.rho[n]) for n in ("rho0", "rho_x2", "rho_x4")},
        "eps": float(gains.eps),
    }


def _apply_table(sc: scenario_mod.Scenario, table: Mapping[str, Any]) -> scenario_mod.Scenario:
    raw = copy.deepcopy(sc.raw)
    ctl = dict(raw.get("controller", {}))
    for key in ("gains", "q", "r", "rho", "rho_bound", "eps"):
        ctl.pop(key, None)
    ctl.update(copy.deepcopy(dict(table)))
    raw["controller"] = ctl
    tuned = sc.design.get("tuned_keys", [])
    if tuned:
        # the robot file's [controller] table (gains tuned live) replaces the scenario's
        # values: the candidate overrides it through the scenario's [robot.controller]
        rho = table.get("rho", {})
        values = {"gains": table.get("gains"), "eps": table.get("eps")}
        values.update(rho if isinstance(rho, dict) else {})
        robot = raw.setdefault("robot", {})
        over = robot.setdefault("controller", {})
        for k in tuned:
            if values.get(k) is not None:
                over[k] = copy.deepcopy(values[k])
    return scenario_mod.resolve(raw, sc.source)


def apply_gains(sc: scenario_mod.Scenario, gains_file: str | Path) -> scenario_mod.Scenario:
    """``sc`` with the ``[controller]`` table of a gains file (:func:`write_gains`) in place of
    its own ``gains``/``q``/``r``/``rho``/``rho_bound``/``eps``, resolved again.

    Raises
    ------
    OptimizeError
        When the file cannot be read or has no ``[controller]`` table; the resolver's
        :class:`twmr.scenario.ScenarioError` for a bad value in it.
    """
    return _apply_table(sc, load_gains(gains_file))


def load_gains(path: str | Path) -> dict[str, Any]:
    """The ``[controller]`` table of a gains file."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise OptimizeError(f"{p}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise OptimizeError(f"{p}: not valid TOML: {exc}") from None
    table = data.get("controller")
    if not isinstance(table, dict) or "gains" not in table:
        raise OptimizeError(f"{p}: no [controller] table with gains")
    return table


def _mc_configs(
    sc: scenario_mod.Scenario, variations: Sequence[montecarlo.Variation], draws: int, seed: int
) -> list[tuple[list[float], int]]:
    nominal = [float(montecarlo._get(sc.config, v.path)) for v in variations]
    return [montecarlo.draw_values(variations, nominal, seed, i) for i in range(draws)]


@dataclass
class _Problem:
    scenarios: list[scenario_mod.Scenario]
    model: design.RobotModel
    weights: Weights
    variations: list[montecarlo.Variation]
    mc_draws: int
    mc_seed: int
    mc_rows: list[list[tuple[list[float], int]]]
    threads: int = 1


def _scenario_terms(trace: sim.Trace) -> dict[str, float]:
    t = trace.time
    ci = metrics.chattering_index(t, trace.u)
    return {
        "itae_position_m_s2": metrics.itae(t, trace.x - trace.x_ref[:, 0]),
        "itae_tilt_rad_s2": metrics.itae(t, trace.theta - trace.x_ref[:, 2]),
        "u2_n2m2s": metrics.torque_energy(t, trace.u),
        "total_variation_nm_per_s": ci.total_variation_per_s,
        "switching_hz": ci.switching_frequency_hz,
    }


def scenario_cost(terms: Mapping[str, float], weights: Weights) -> float:
    """The weighted sum of one scenario's terms (see :class:`Weights`)."""
    return (
        weights.itae_position * terms["itae_position_m_s2"]
        + weights.itae_tilt * terms["itae_tilt_rad_s2"]
        + weights.u2 * terms["u2_n2m2s"]
        + weights.total_variation * terms["total_variation_nm_per_s"]
        + weights.switching * terms["switching_hz"]
    )


def _balanced(cols: Mapping[str, np.ndarray], tilt_limit_rad: float) -> np.ndarray:
    return (
        (np.asarray(cols["max_abs_theta"]) < tilt_limit_rad)
        & ~np.asarray(cols["fallen"]).astype(bool)
        & (np.asarray(cols["faults"]) == 0)
    )


def _evaluate(p: _Problem, gains: Gains, with_mc: bool = True) -> Cost:
    from . import _core

    try:
        k = [float(v) for v in design.lqr(p.model, list(gains.q), gains.r).gains]
    except design.DesignError as exc:
        return Cost(math.inf, refused=f"LQR design failed: {exc}")
    table = _controller_table(gains, k)
    scs = []
    for sc in p.scenarios:
        radius = design.sampled_loop_radius(p.model, k, sc.period_s, int(sc.config["delay_ticks"]))
        if not radius < 1.0:
            return Cost(
                math.inf,
                refused=f"{sc.name}: the sampled nominal loop is unstable (spectral radius "
                f"{radius:.6g} >= 1 at T = {sc.period_s:g} s, delay "
                f"{sc.config['delay_ticks']} ticks)",
                gains=k,
            )
        try:
            scs.append(_apply_table(sc, table))
        except scenario_mod.ScenarioError as exc:
            return Cost(math.inf, refused=f"{sc.name}: {exc}", gains=k)
    rows: list[dict[str, Any]] = []
    total = 0.0
    refused = ""
    for sc in scs:
        trace = sim.run(sc)
        terms = _scenario_terms(trace)
        fallen = trace.fallen_at_s is not None or bool(np.any(trace.faults != 0))
        c = scenario_cost(terms, p.weights)
        rows.append({"name": sc.name, **terms, "cost": c, "fallen": fallen})
        total += c
        if fallen and not refused:
            refused = f"{sc.name}: the nominal run fell or latched a fault"
    if refused:
        return Cost(math.inf, refused=refused, gains=k, scenarios=rows)
    balanced = draws = 0
    if with_mc and p.mc_draws > 0:
        for sc, mc_rows in zip(scs, p.mc_rows, strict=True):
            jsons = [
                json.dumps(montecarlo.apply_draw(sc.config, p.variations, vals, ns))
                for vals, ns in mc_rows
            ]
            cols = _core.simulate_batch(jsons, p.threads)
            ok = _balanced(cols, float(sc.config["safety"]["tilt_limit_rad"]))
            balanced += int(np.count_nonzero(ok))
            draws += len(ok)
        total += p.weights.failed_draw * (draws - balanced)
    return Cost(total, gains=k, scenarios=rows, mc_balanced=balanced, mc_draws=draws)


def _load_scenarios(
    names: Sequence[str | Path | scenario_mod.Scenario], overrides: Sequence[str]
) -> list[scenario_mod.Scenario]:
    if isinstance(names, str | Path) or not names:
        raise OptimizeError("scenarios: give a list of at least one preset name or TOML file")
    out = []
    for n in names:
        if isinstance(n, scenario_mod.Scenario):
            out.append(n.with_overrides(overrides) if overrides else n)
        else:
            out.append(scenario_mod.load(n, overrides))
    models = {json.dumps(s.config["model"], sort_keys=True) for s in out}
    if len(models) > 1:
        raise OptimizeError(
            "scenarios: their [model]s differ, so one set of gains cannot be designed for all; "
            "tune scenarios of one robot model together"
        )
    for s in out:
        if s.config["controller"]["mode"] not in ("lqr", "ismc"):
            raise OptimizeError(
                f"{s.name}: controller.mode is {s.config['controller']['mode']!r}; the optimiser "
                'tunes the LQR gains of "lqr" and "ismc" scenarios only'
            )
    return out


def _check_bounds(
    bounds: Mapping[str, tuple[float, float]] | None, free: Sequence[str]
) -> dict[str, tuple[float, float]]:
    out = {k: DEFAULT_BOUNDS[k] for k in free}
    for k, b in (bounds or {}).items():
        if k not in PARAMETERS:
            raise OptimizeError(
                f"bounds: unknown parameter {k!r}; allowed: {', '.join(PARAMETERS)}"
            )
        try:
            lo, hi = (float(b[0]), float(b[1]))
            if len(b) != 2:
                raise ValueError
        except (TypeError, ValueError, IndexError):
            raise OptimizeError(f"bounds: {k} must be a pair (low, high), got {b!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise OptimizeError(
                f"bounds: {k} must satisfy 0 < low < high, both finite (the search is on a "
                f"log scale), got ({lo!r}, {hi!r})"
            )
        if k in out:
            out[k] = (lo, hi)
    return out


def default_free(scenarios: Sequence[scenario_mod.Scenario]) -> list[str]:
    """The parameters searched unless told: the four Q weights, and ``rho0`` and ``eps`` when a
    scenario runs ISMC with ``sat``/``tanh`` switching (``rho0`` alone with ``sign``). ``R`` is
    left fixed: scaling Q and R together gives the same gains."""
    free = list(_Q_NAMES)
    ismc = [s for s in scenarios if s.config["controller"]["mode"] == "ismc"]
    if ismc:
        free.append("rho0")
        if any(s.config["controller"]["switching"] in ("sat", "tanh") for s in ismc):
            free.append("eps")
    return free


@dataclass
class TuneResult:
    """What :func:`optimize` found.

    Attributes
    ----------
    scenarios : list of str
        Scenario names.
    free : list of str
        The parameters searched.
    bounds : dict
        Their bounds.
    weights : Weights
        The cost weights.
    start, best : Gains
        Where the search started and the best point found.
    start_cost, best_cost : Cost
        Their costs (with the Monte Carlo constraint).
    evaluations : int
        Cost evaluations made.
    iterations : int
        Optimiser iterations.
    message : str
        The optimiser's closing message.
    mc_draws, seed : int
        Monte Carlo draws per scenario and the seed of the draws.
    vary : list of str
        The Monte Carlo variations.
    method : str
        The scipy method.
    elapsed_s : float
        Wall time of the search [s].
    """

    scenarios: list[str]
    free: list[str]
    bounds: dict[str, tuple[float, float]]
    weights: Weights
    start: Gains
    best: Gains
    start_cost: Cost
    best_cost: Cost
    evaluations: int
    iterations: int
    message: str
    mc_draws: int
    seed: int
    vary: list[str]
    method: str
    elapsed_s: float

    def report(self) -> dict[str, Any]:
        """Everything as plain JSON-able data."""

        def cost(c: Cost) -> dict[str, Any]:
            return {
                "total": c.total if math.isfinite(c.total) else None,
                "refused": c.refused,
                "gains": c.gains,
                "scenarios": c.scenarios,
                "mc_balanced": c.mc_balanced,
                "mc_draws": c.mc_draws,
                "mc_success_rate_pct": None if not c.mc_draws else c.mc_success_rate_pct,
                "constraint_holds": c.constraint_holds,
            }

        return {
            "scenarios": self.scenarios,
            "method": self.method,
            "free": self.free,
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "weights": asdict(self.weights),
            "monte_carlo": {"draws": self.mc_draws, "seed": self.seed, "vary": self.vary},
            "start": asdict(self.start),
            "best": asdict(self.best),
            "start_cost": cost(self.start_cost),
            "best_cost": cost(self.best_cost),
            "evaluations": self.evaluations,
            "iterations": self.iterations,
            "message": self.message,
            "elapsed_s": self.elapsed_s,
        }


def _problem(
    scenarios: Sequence[str | Path | scenario_mod.Scenario],
    overrides: Sequence[str],
    weights: Weights | Mapping[str, float] | None,
    mc_draws: int,
    seed: int,
    vary: Sequence[str],
    threads: int = 1,
) -> _Problem:
    if isinstance(threads, bool) or not isinstance(threads, int) or not 0 <= threads <= 1024:
        raise OptimizeError(
            f"threads must be an integer in 0..1024 (0: one per CPU), got {threads!r}"
        )
    if isinstance(mc_draws, bool) or not isinstance(mc_draws, int) or mc_draws < 0:
        raise OptimizeError(f"mc_draws must be an integer >= 0, got {mc_draws!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise OptimizeError(f"seed must be an integer >= 0, got {seed!r}")
    if weights is None:
        w = Weights()
    elif isinstance(weights, Weights):
        w = Weights.from_mapping(asdict(weights))
    else:
        w = Weights.from_mapping(weights)
    scs = _load_scenarios(scenarios, overrides)
    try:
        variations = [montecarlo.parse_vary(v) for v in vary]
        montecarlo.check_distinct(variations)
        for sc in scs:
            for v in variations:
                montecarlo._check_applies(v, sc.config)
    except montecarlo.MonteCarloError as exc:
        raise OptimizeError(str(exc)) from None
    rows = [_mc_configs(sc, variations, mc_draws, seed) for sc in scs]
    return _Problem(scs, _model(scs[0]), w, variations, mc_draws, seed, rows, threads)


def evaluate(
    scenarios: Sequence[str | Path | scenario_mod.Scenario],
    gains: Gains,
    *,
    weights: Weights | Mapping[str, float] | None = None,
    mc_draws: int = 20,
    seed: int = 0,
    vary: Sequence[str] = DEFAULT_VARY,
    overrides: Sequence[str] = (),
    threads: int = 1,
) -> Cost:
    """The cost of ``gains`` over ``scenarios`` (see the module docs), as :func:`optimize`
    computes it at each evaluation (``threads``: of the Rust batch, 0 for one per CPU; the
    result does not depend on it)."""
    prob = _problem(scenarios, overrides, weights, mc_draws, seed, vary, threads)
    return _evaluate(prob, gains)


def optimize(
    scenarios: Sequence[str | Path | scenario_mod.Scenario],
    start: Gains | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    weights: Weights | Mapping[str, float] | None = None,
    mc_draws: int = 20,
    seed: int = 0,
    *,
    free: Sequence[str] | None = None,
    vary: Sequence[str] = DEFAULT_VARY,
    overrides: Sequence[str] = (),
    method: str = "Nelder-Mead",
    max_evaluations: int = 120,
    step_decades: float = 0.5,
    threads: int = 1,
    progress: Callable[[int, Cost, Cost], object] | None = None,
) -> TuneResult:
    """Search the LQR weights and switching parameters for the lowest cost.

    Parameters
    ----------
    scenarios : sequence of str, Path or Scenario
        Preset names, TOML files or resolved scenarios, all of one designer's model, each
        ``lqr`` or ``ismc``.
    start : Gains, optional
        Where to start (default: :func:`start_gains` of the scenarios).
    bounds : mapping, optional
        ``{parameter: (low, high)}`` overriding :data:`DEFAULT_BOUNDS`; 0 < low < high.
    weights : Weights or mapping, optional
        Cost weights (default :class:`Weights`).
    mc_draws : int
        Monte Carlo draws per scenario for the constraint (0: none).
    seed : int
        Seed of the draws (draw ``i`` depends only on ``(seed, i)``).
    free : sequence of str, optional
        Parameters to search (names of :data:`PARAMETERS`; default :func:`default_free`).
    vary : sequence of str
        Monte Carlo variations (``KEY=30%`` or ``KEY=a..b``, :func:`twmr.montecarlo.parse_vary`).
    overrides : sequence of str
        ``key=value`` scenario overrides applied to every scenario (e.g. ``duration_s=5``).
    method : str
        ``"Nelder-Mead"`` or ``"Powell"`` (both bounded, derivative-free).
    max_evaluations : int
        The evaluation budget (>= 1).
    step_decades : float
        Initial simplex step (Nelder-Mead) [decades of each parameter], > 0.
    threads : int
        Threads of the Rust batch for the Monte Carlo draws (0: one per CPU); the result does
        not depend on it.
    progress : callable, optional
        Called as ``progress(evaluation, cost, best_so_far)`` after each evaluation.

    Returns
    -------
    TuneResult

    Raises
    ------
    OptimizeError
        For bad input, before any run: an unknown parameter, bad bounds or weights, a start
        outside the bounds, a bad method or budget.
    twmr.scenario.ScenarioError
        For an unknown scenario or a bad override.
    """
    import scipy.optimize

    if method not in ("Nelder-Mead", "Powell"):
        raise OptimizeError(f'method must be "Nelder-Mead" or "Powell", got {method!r}')
    if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int):
        raise OptimizeError(f"max_evaluations must be an integer >= 1, got {max_evaluations!r}")
    if max_evaluations < 1:
        raise OptimizeError(f"max_evaluations must be an integer >= 1, got {max_evaluations!r}")
    if not (isinstance(step_decades, int | float) and math.isfinite(step_decades)):
        raise OptimizeError(f"step_decades must be a finite number > 0, got {step_decades!r}")
    if step_decades <= 0:
        raise OptimizeError(f"step_decades must be a finite number > 0, got {step_decades!r}")
    prob = _problem(scenarios, overrides, weights, mc_draws, seed, vary, threads)
    names = list(default_free(prob.scenarios) if free is None else free)
    if not names:
        raise OptimizeError(f"free: give at least one of {', '.join(PARAMETERS)}")
    bad = [n for n in names if n not in PARAMETERS]
    if bad:
        raise OptimizeError(
            f"free: unknown parameter {', '.join(map(repr, bad))}; allowed: {', '.join(PARAMETERS)}"
        )
    if len(set(names)) != len(names):
        raise OptimizeError("free: a parameter is named twice")
    bnds = _check_bounds(bounds, names)
    x0_gains = start_gains(prob.scenarios) if start is None else start
    x0 = []
    for n in names:
        v = x0_gains.value(n)
        lo, hi = bnds[n]
        if not (math.isfinite(v) and lo <= v <= hi):
            raise OptimizeError(
                f"start: {n} = {v!r} is outside its bounds [{lo:g}, {hi:g}]"
                + (" (a switching gain of 0 cannot be searched on a log scale)" if v == 0 else "")
            )
        x0.append(math.log10(v))
    lo_log = np.array([math.log10(bnds[n][0]) for n in names])
    hi_log = np.array([math.log10(bnds[n][1]) for n in names])

    cache: dict[tuple[float, ...], Cost] = {}
    state: dict[str, Any] = {"best": None, "n": 0}

    def point(z: np.ndarray) -> Gains:
        z = np.clip(np.asarray(z, dtype=float), lo_log, hi_log)
        return x0_gains.with_values({n: 10.0 ** float(v) for n, v in zip(names, z, strict=True)})

    def objective(z: np.ndarray) -> float:
        key = tuple(float(v) for v in np.clip(z, lo_log, hi_log))
        if key not in cache:
            c = _evaluate(prob, point(z))
            cache[key] = c
            state["n"] += 1
            if state["best"] is None or c.total < state["best"][1].total:
                state["best"] = (key, c)
            if progress is not None:
                progress(state["n"], c, state["best"][1])
        c = cache[key]
        return c.total if math.isfinite(c.total) else REFUSED_COST

    t0 = time.perf_counter()
    z0 = np.array(x0)
    start_cost = _evaluate(prob, x0_gains)
    cache[tuple(float(v) for v in z0)] = start_cost
    state["best"] = (tuple(float(v) for v in z0), start_cost)
    state["n"] = 1
    if progress is not None:
        progress(1, start_cost, start_cost)
    budget = max(0, max_evaluations - 1)
    sp_bounds = list(zip(lo_log, hi_log, strict=True))
    if budget == 0:
        iterations, message = 0, "evaluation budget spent on the start"
    else:
        if method == "Nelder-Mead":
            simplex = [z0]
            for i in range(len(names)):
                z = z0.copy()
                z[i] += step_decades if z[i] + step_decades <= hi_log[i] else -step_decades
                simplex.append(z)
            res = scipy.optimize.minimize(
                objective,
                z0,
                method="Nelder-Mead",
                bounds=sp_bounds,
                options={
                    "initial_simplex": np.array(simplex),
                    "maxfev": budget,
                    "xatol": 1e-3,
                    "fatol": 1e-9,
                },
            )
        else:
            res = scipy.optimize.minimize(
                objective,
                z0,
                method="Powell",
                bounds=sp_bounds,
                options={"maxfev": budget, "xtol": 1e-3, "ftol": 1e-9},
            )
        iterations, message = int(res.nit), str(res.message)
    best_key, best_cost = state["best"]
    best = point(np.array(best_key))
    return TuneResult(
        scenarios=[s.name for s in prob.scenarios],
        free=names,
        bounds=bnds,
        weights=prob.weights,
        start=x0_gains,
        best=best,
        start_cost=start_cost,
        best_cost=best_cost,
        evaluations=int(state["n"]),
        iterations=iterations,
        message=message,
        mc_draws=mc_draws,
        seed=seed,
        vary=[v.text() for v in prob.variations],
        method=method,
        elapsed_s=time.perf_counter() - t0,
    )


def _toml_float(v: float) -> str:
    return repr(float(v))


def gains_text(result: TuneResult) -> str:
    """The gains file :func:`write_gains` writes: a ``[controller]`` fragment for a scenario or
    robot file."""
    b, c = result.best, result.best_cost
    k = ", ".join(_toml_float(v) for v in c.gains)
    q = ", ".join(_toml_float(v) for v in b.q)
    lines = [
        f"# Gains tuned by `twmr tune optimize` over {', '.join(result.scenarios)}",
        f"# cost {c.total:.6g} (start {result.start_cost.total:.6g}); Monte Carlo: "
        f"{c.mc_balanced}/{c.mc_draws} draws balanced (seed {result.seed}, "
        f"vary {', '.join(result.vary) or 'nothing'})",
        "# Put these keys in the [controller] table of a scenario in place of its own gains,",
        "# q, r, rho, rho_bound and eps (`twmr.optimize.apply_gains` does that).",
        f"# The gains are lqr(q = [{q}], r = {_toml_float(b.r)})",
        "# for the scenarios' model; to re-design them for another model, replace `gains`",
        "# by those two keys.",
        "[controller]",
        f"gains = [{k}]",
        f"eps = {_toml_float(b.eps)}",
        "",
        "[controller.rho]",
        *(f"{n} = {_toml_float(b.rho[n])}" for n in ("rho0", "rho_x2", "rho_x4")),
        "",
    ]
    return "\n".join(lines)


def write_gains(result: TuneResult, path: str | Path) -> Path:
    """Write :func:`gains_text` to ``path`` atomically (a failure leaves no half file)."""
    path = Path(path)
    with atomic_output(path) as tmp:
        tmp.write_text(gains_text(result))
    return path


def _fmt(v: float) -> str:
    return f"{v:.6g}" if math.isfinite(v) else "inf"


def _markdown(result: TuneResult) -> str:
    s, e = result.start_cost, result.best_cost
    out = [
        f"# Gain tuning over {', '.join(result.scenarios)}",
        "",
        f"{result.method}, {result.evaluations} evaluations, {result.iterations} iterations "
        f"({result.message}), {result.elapsed_s:.1f} s.",
        f"Free parameters: {', '.join(result.free)} (log10 scale).",
        f"Monte Carlo constraint: {result.mc_draws} draws a scenario, seed {result.seed}, "
        f"vary {', '.join(result.vary) or 'nothing'}.",
        "",
        "| | start | best |",
        "|---|---|---|",
        f"| cost | {_fmt(s.total)} | {_fmt(e.total)} |",
        f"| Monte Carlo balanced | {s.mc_balanced}/{s.mc_draws} | {e.mc_balanced}/{e.mc_draws} |",
    ]
    for n in PARAMETERS:
        out.append(f"| {n} | {result.start.value(n):.6g} | {result.best.value(n):.6g} |")
    out.append(
        "| gains k | "
        + " | ".join(", ".join(f"{v:.5g}" for v in c.gains) or c.refused for c in (s, e))
        + " |"
    )
    out += ["", "## Cost breakdown", "", "| scenario | term | start | best |", "|---|---|---|---|"]
    starts = {r["name"]: r for r in s.scenarios}
    for row in e.scenarios:
        r0 = starts.get(row["name"], {})
        for term in (
            "itae_position_m_s2",
            "itae_tilt_rad_s2",
            "u2_n2m2s",
            "total_variation_nm_per_s",
            "switching_hz",
            "cost",
        ):
            out.append(
                f"| {row['name']} | {term} | {_fmt(float(r0.get(term, math.nan)))} | "
                f"{_fmt(float(row[term]))} |"
            )
    if s.refused:
        out += ["", f"The start was refused: {s.refused}."]
    return "\n".join(out) + "\n"


def write_report(result: TuneResult, out_dir: str | Path) -> list[Path]:
    """Write ``gains.toml``, ``report.md`` and ``report.json`` into ``out_dir`` (created),
    each atomically."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    written = [write_gains(result, d / "gains.toml")]
    with atomic_output(d / "report.md") as tmp:
        tmp.write_text(_markdown(result))
    written.append(d / "report.md")
    with atomic_output(d / "report.json") as tmp:
        tmp.write_text(json.dumps(result.report(), indent=2, allow_nan=False) + "\n")
    written.append(d / "report.json")
    return written


# ----------------------------------------------------------------------------------------
# the command line


def _floats(text: str, n: int, option: str) -> list[float]:
    try:
        vals = [float(t) for t in text.split(",")]
    except ValueError:
        raise OptimizeError(f"{option}: give {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise OptimizeError(f"{option}: give {n} comma-separated numbers, got {text!r}")
    return vals


def _pairs(items: Sequence[str], option: str) -> dict[str, str]:
    out = {}
    for it in items:
        if "=" not in it:
            raise OptimizeError(f"{option}: expected NAME=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def add_parser(sub: Any) -> None:
    """Register ``twmr tune optimize`` on the CLI's subparsers."""
    t = sub.add_parser("tune", help="gain tuning")
    tsub = t.add_subparsers(dest="what", required=True)
    o = tsub.add_parser(
        "optimize",
        help="search Q, R, rho0, eps for the lowest cost under a Monte Carlo constraint",
    )
    o.add_argument("scenarios", help="comma-separated preset names or TOML files")
    o.add_argument("--from-q", help="start diag(Q): 4 comma-separated numbers > 0")
    o.add_argument("--from-r", type=float, help="start R (> 0)")
    o.add_argument("--from-rho0", type=float, help="start rho0 [N m]")
    o.add_argument("--from-eps", type=float, help="start eps")
    o.add_argument("--free", help=f"comma-separated parameters to search: {', '.join(PARAMETERS)}")
    o.add_argument(
        "--bound", action="append", default=[], metavar="NAME=LOW..HIGH", help="search bound"
    )
    o.add_argument("--weight", action="append", default=[], metavar="TERM=W", help="cost weight")
    o.add_argument("--draws", type=int, default=20, help="Monte Carlo draws a scenario (20)")
    o.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    o.add_argument(
        "--vary",
        action="append",
        default=None,
        metavar="KEY=SPREAD",
        # argparse formats help with %: the spreads' % signs are written %%
        help=f"Monte Carlo variation (default {' '.join(DEFAULT_VARY).replace('%', '%%')})",
    )
    o.add_argument("--method", default="Nelder-Mead", choices=("Nelder-Mead", "Powell"))
    o.add_argument("--max-evaluations", type=int, default=120, help="evaluation budget (120)")
    o.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override"
    )
    o.add_argument("--threads", type=int, default=1, help="Rust batch threads (0: one per CPU)")
    o.add_argument("--out", type=Path, default=Path("tune"), help="output directory")
    o.set_defaults(func=cmd_tune_optimize)
    from . import tune

    tune.add_live_parsers(tsub)


def cmd_tune_optimize(args: Any, out: Callable[[str], object] = print) -> int:
    """``twmr tune optimize``: search, print progress, write gains.toml and the report."""
    from ._files import check_writable_dir

    check_writable_dir(args.out, "--out")
    names = [n.strip() for n in args.scenarios.split(",")]
    if not all(names):
        raise OptimizeError("SCENARIO: give comma-separated preset names or TOML files")
    bounds: dict[str, tuple[float, float]] = {}
    for k, v in _pairs(args.bound, "--bound").items():
        lo, sep, hi = v.partition("..")
        try:
            bounds[k] = (float(lo), float(hi))
            if not sep:
                raise ValueError
        except ValueError:
            raise OptimizeError(f"--bound {k}={v}: expected NAME=LOW..HIGH") from None
    weights: dict[str, float] = {}
    for k, v in _pairs(args.weight, "--weight").items():
        try:
            weights[k] = float(v)
        except ValueError:
            raise OptimizeError(f"--weight {k}={v}: the weight must be a number") from None
    free = [f.strip() for f in args.free.split(",")] if args.free else None
    start = None
    if args.from_q or args.from_r is not None or args.from_rho0 is not None or args.from_eps:
        bases = [scenario_mod.load(n, args.set) for n in names]
        try:
            start = start_gains(bases)
        except OptimizeError:
            if not args.from_q:
                raise
            ismc = [b for b in bases if b.config["controller"]["mode"] == "ismc"]
            c = (ismc or bases)[0].config["controller"]
            start = Gains((1.0, 1.0, 1.0, 1.0), 1.0, dict(c["rho"]), float(c["eps"]))
        vals: dict[str, float] = {}
        if args.from_q:
            vals.update(zip(_Q_NAMES, _floats(args.from_q, 4, "--from-q"), strict=True))
        if args.from_r is not None:
            vals["r"] = args.from_r
        if args.from_rho0 is not None:
            vals["rho0"] = args.from_rho0
        if args.from_eps is not None:
            vals["eps"] = args.from_eps
        start = start.with_values(vals)

    def show(n: int, c: Cost, best: Cost) -> None:
        mark = "*" if c is best else " "
        text = _fmt(c.total) if not c.refused else f"refused ({c.refused})"
        mc = f", MC {c.mc_balanced}/{c.mc_draws}" if c.mc_draws else ""
        out(f"{mark} eval {n:4d}: cost {text}{mc}; best {_fmt(best.total)}")

    res = optimize(
        names,
        start,
        bounds,
        weights,
        args.draws,
        args.seed,
        free=free,
        vary=DEFAULT_VARY if args.vary is None else args.vary,
        overrides=args.set,
        method=args.method,
        max_evaluations=args.max_evaluations,
        threads=args.threads,
        progress=show,
    )
    s, e = res.start_cost, res.best_cost
    out(
        f"\ncost {_fmt(s.total)} -> {_fmt(e.total)} in {res.evaluations} evaluations; Monte "
        f"Carlo {e.mc_balanced}/{e.mc_draws} balanced"
        + ("" if e.constraint_holds else " (the constraint does NOT hold)")
    )
    out("gains k = [" + ", ".join(f"{v:.6g}" for v in e.gains) + "]")
    files = write_report(res, args.out)
    out("wrote " + ", ".join(str(f) for f in files))
    return 0 if e.constraint_holds else 1
