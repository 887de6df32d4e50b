"""Monte Carlo robustness sweeps: the same scenario over randomly drawn robots, for several
controllers, in the Rust batch (:func:`twmr.sim.run_batch`).

Each draw changes the *true* robot (the plant: masses, lengths, frictions, slope, IMU bias,
sensor delay, battery voltage); the controllers keep the gains designed for the scenario's
model, as a robot built a little differently from its drawing would. Every controller sees the
same draws (a paired comparison).

Draw ``i`` is made by ``numpy.random.Generator(PCG64(SeedSequence(seed, spawn_key=(i,))))``
alone, so the results depend only on ``(seed, i)``: not on how the draws are cut into tasks,
nor on the executor that runs them (:mod:`twmr.executors`), nor on the number of threads (the
Rust batch is bit for bit the single-robot run).

A robot **balances** when, over the whole run, its body never reaches the scenario's tilt
limit (``|theta| < safety.tilt_limit_rad``), it never falls, and the safety monitor never
stops the motors (no fault latched: tilt, saturation or a non-finite value).
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import controllers as controllers_mod
from . import scenario as scenario_mod
from ._files import atomic_output
from .errors import TwmrError
from .executors import InlineExecutor, local_pool, map_tasks

__all__ = [
    "CONTROLLERS",
    "METRICS",
    "VARY_ALIASES",
    "VARY_KEYS",
    "MonteCarloError",
    "MonteCarloResult",
    "Variation",
    "controller_scenario",
    "draw_values",
    "parse_vary",
    "run",
    "write_report",
]


class MonteCarloError(TwmrError, ValueError):
    """A Monte Carlo request that cannot be run: names what was wrong and what is allowed."""


#: The keys ``--vary`` takes: ``(resolved-scenario path, what it is [unit])``. The path's last
#: part may be an index into a list (``plant.initial_state.2``).
VARY_KEYS: dict[str, tuple[str, str]] = {
    "body_mass": ("plant.params.body_mass_kg", "body mass [kg]"),
    "wheel_mass": ("plant.params.wheel_mass_kg", "mass of both wheels [kg]"),
    "com_height": ("plant.params.com_height_m", "centre-of-mass height above the axle [m]"),
    "wheel_radius": ("plant.params.wheel_radius_m", "wheel radius [m]"),
    "body_inertia": ("plant.params.body_inertia_kgm2", "body inertia [kg m^2]"),
    "wheel_inertia": ("plant.params.wheel_inertia_kgm2", "wheel inertia [kg m^2]"),
    "joint_viscous": ("plant.friction.joint_viscous_nms_per_rad", "joint viscous [N m s/rad]"),
    "joint_coulomb": ("plant.friction.joint_coulomb_nm", "joint Coulomb friction [N m]"),
    "ground_viscous": ("plant.friction.ground_viscous_ns_per_m", "ground viscous [N s/m]"),
    "ground_coulomb": ("plant.friction.ground_coulomb_n", "ground Coulomb friction [N]"),
    "slope": ("plant.slope_rad", "ground slope [rad]"),
    "initial_tilt": ("plant.initial_state.2", "initial lean [rad]"),
    "imu_bias": ("sensors.gyro_bias_rad_s", "gyro bias [rad/s] (modelled sensors)"),
    "sensor_delay": ("delay_ticks", "sensor-to-actuator delay [whole ticks]"),
    "battery_voltage": ("actuator.battery_v", "battery voltage [V] (dc_motor actuator)"),
}

#: Controller names ``--controllers`` knows: the family of :mod:`twmr.controllers` and its
#: ISMC switching variants, resolved there. Any other name is handed to the scenario resolver
#: as ``controller.mode=NAME``, so a mode the resolver accepts plugs in by its name.
CONTROLLERS: tuple[str, ...] = (
    *controllers_mod.CONTROLLERS,
    *controllers_mod.SWITCHING_VARIANTS,
)

#: Per-draw metrics: name -> (what it is, unit).
METRICS: dict[str, tuple[str, str]] = {
    "max_abs_theta_rad": ("largest |theta|", "rad"),
    "max_abs_u_nm": ("largest |u|", "N m"),
    "rms_position_error_m": ("RMS of x - x_ref", "m"),
    "final_position_error_m": ("x - x_ref at the end", "m"),
    "u_total_variation_nm": ("total variation of u", "N m"),
    "switching_frequency_hz": ("sign changes of u1 per second", "Hz"),
}

PERCENTILES = (5, 25, 50, 75, 95)


@dataclass(frozen=True)
class Variation:
    """One ``--vary`` item.

    Attributes
    ----------
    key : str
        A name from :data:`VARY_KEYS` (an alias of :data:`VARY_ALIASES` is read as its key).
    path : str
        The resolved-scenario path it sets.
    relative : float or None
        ``KEY=30%``: the value is ``nominal * (1 + U(-0.3, 0.3))``.
    low, high : float
        ``KEY=a..b``: the value is ``U(a, b)`` (absolute, in the key's unit).
    """

    key: str
    path: str
    relative: float | None
    low: float = 0.0
    high: float = 0.0

    def text(self) -> str:
        """The item as written: ``body_mass=30%`` or ``slope=-0.05..0.05``."""
        if self.relative is not None:
            return f"{self.key}={100 * self.relative:g}%"
        return f"{self.key}={self.low:g}..{self.high:g}"


def _aliases() -> dict[str, str]:
    """Other names of the :data:`VARY_KEYS`: each key's resolved-scenario path
    (``plant.params.body_mass_kg``) and, where it is a name, the path's last part, the name the
    robot file and the scenario use (``body_mass_kg``)."""
    out: dict[str, str] = {}
    for key, (path, _) in VARY_KEYS.items():
        out[path] = key
        last = path.rsplit(".", 1)[-1]
        if not last.isdigit() and last not in VARY_KEYS:
            out[last] = key
    return out


#: ``--vary`` also takes each key by its scenario name or path: alias -> key.
VARY_ALIASES: dict[str, str] = _aliases()


def _allowed() -> str:
    return ", ".join(VARY_KEYS) + " (or their scenario names: body_mass_kg, plant.slope_rad, ...)"


def parse_vary(item: str) -> Variation:
    """Read ``KEY=30%`` (relative, uniform) or ``KEY=a..b`` (absolute, uniform).

    Raises
    ------
    MonteCarloError
        Naming the item, and the allowed keys or forms.
    """
    key, sep, spec = item.partition("=")
    key = key.strip()
    spec = spec.strip()
    if not sep or not key or not spec:
        raise MonteCarloError(
            f"--vary {item!r}: write KEY=30% (relative) or KEY=a..b (absolute); keys: {_allowed()}"
        )
    key = VARY_ALIASES.get(key, key)
    if key not in VARY_KEYS:
        raise MonteCarloError(f"--vary {item!r}: unknown key {key!r}; allowed keys: {_allowed()}")
    path = VARY_KEYS[key][0]
    bad = MonteCarloError(
        f"--vary {item!r}: the spread must be a percentage (30%) or a range a..b, got {spec!r}"
    )
    if spec.endswith("%"):
        try:
            frac = float(spec[:-1]) / 100.0
        except ValueError:
            raise bad from None
        if not (math.isfinite(frac) and 0.0 <= frac < 1.0):
            raise MonteCarloError(
                f"--vary {item!r}: a relative spread must be in [0%, 100%), got {spec}"
            )
        return Variation(key, path, frac)
    lo_s, dots, hi_s = spec.partition("..")
    try:
        lo, hi = float(lo_s), float(hi_s)
    except ValueError:
        raise bad from None
    if not dots:
        raise bad
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise MonteCarloError(f"--vary {item!r}: need finite a <= b in a..b, got {spec!r}")
    return Variation(key, path, None, lo, hi)


def _get(cfg: dict[str, Any], path: str) -> Any:
    node: Any = cfg
    for part in path.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def _set(cfg: dict[str, Any], path: str, value: Any) -> None:
    parts = path.split(".")
    node: Any = cfg
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


def check_distinct(variations: Sequence[Variation]) -> None:
    """Refuse two variations of one key, naming it and the spreads given.

    Parameters
    ----------
    variations : sequence of Variation
        The parsed ``--vary`` items.

    Raises
    ------
    MonteCarloError
        A key is varied twice.
    """
    seen: dict[str, Variation] = {}
    for v in variations:
        if v.key in seen:
            raise MonteCarloError(
                f"--vary: {v.key} is given twice ({seen[v.key].text()} and {v.text()}); "
                "vary each key once"
            )
        seen[v.key] = v


def _check_applies(v: Variation, cfg: dict[str, Any]) -> None:
    if v.key == "imu_bias" and cfg["sensors"]["kind"] != "modelled":
        raise MonteCarloError(
            f"--vary {v.text()}: the scenario's sensors are {cfg['sensors']['kind']!r}; the IMU "
            'bias exists only with sensors = "modelled"'
        )
    if v.key == "battery_voltage" and cfg["actuator"]["kind"] != "dc_motor":
        raise MonteCarloError(
            f"--vary {v.text()}: the scenario's actuator is {cfg['actuator']['kind']!r}; the "
            'battery voltage acts only with actuator = "dc_motor"'
        )
    if v.relative is not None and float(_get(cfg, v.path)) == 0.0 and v.relative > 0:
        raise MonteCarloError(
            f"--vary {v.text()}: the scenario's {v.key} is 0, which a relative spread leaves at 0; "
            "give an absolute range KEY=a..b"
        )


def draw_values(variations: Sequence[Variation], nominal: Sequence[float], seed: int, index: int):
    """The values of draw ``index`` (one per variation, in order) and its noise seed.

    Parameters
    ----------
    variations : sequence of Variation
        What varies.
    nominal : sequence of float
        The scenario's value of each variation's key.
    seed, index : int
        The sweep's seed and the draw's index: the only inputs of the draw.

    Returns
    -------
    (list of float, int)
        The values, and the seed of the run's sensor noise.
    """
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(index,))))
    out = []
    for v, nom in zip(variations, nominal, strict=True):
        u = float(rng.uniform())
        if v.relative is not None:
            val = float(nom) * (1.0 + v.relative * (2.0 * u - 1.0))
        else:
            val = v.low + (v.high - v.low) * u
        if v.key == "sensor_delay":
            val = float(round(val))
        out.append(val)
    noise_seed = int(rng.integers(0, 2**63 - 1))
    return out, noise_seed


def apply_draw(
    cfg: dict[str, Any], variations: Sequence[Variation], values: Sequence[float], noise_seed: int
) -> dict[str, Any]:
    """A copy of the resolved configuration ``cfg`` with one draw applied."""
    c = json.loads(json.dumps(cfg))
    for v, val in zip(variations, values, strict=True):
        _set(c, v.path, int(val) if v.key == "sensor_delay" else float(val))
    c["seed"] = noise_seed
    return c


def controller_scenario(
    name_or_path: str | Path, controller: str, overrides: Sequence[str] = ()
) -> scenario_mod.Scenario:
    """The scenario resolved for one controller name (see :data:`CONTROLLERS`).

    Raises
    ------
    MonteCarloError
        When the resolver refuses the controller, naming the known names.
    """
    base = scenario_mod.load(name_or_path, list(overrides))
    if controller in CONTROLLERS:
        return controllers_mod.select(controller, base)
    try:
        return base.with_overrides([f"controller.mode={controller}"])
    except scenario_mod.ScenarioError as exc:
        known = ", ".join(CONTROLLERS)
        raise MonteCarloError(
            f"--controllers: {controller!r} is not a controller the scenario resolver knows "
            f"({exc.message}); known names: {known}"
        ) from None


def _run_task(
    configs: list[dict[str, Any]],
    variations: list[Variation],
    draws: list[tuple[int, list[float], int]],
    threads: int,
) -> dict[str, np.ndarray]:
    """One task: every controller on each of ``draws`` ``(index, values, noise_seed)``, in one
    Rust batch. Returns the batch's columns, rows controller-major."""
    from . import _core

    jsons = [
        json.dumps(apply_draw(cfg, variations, values, ns))
        for cfg in configs
        for (_i, values, ns) in draws
    ]
    return _core.simulate_batch(jsons, threads)


@dataclass
class MonteCarloResult:
    """A finished sweep.

    Attributes
    ----------
    scenario : str
        The scenario's name.
    controllers : list of str
        In the order asked for.
    variations : list of Variation
        What varied.
    seed : int
        The sweep's seed.
    values : ndarray, shape (draws, len(variations))
        Each draw's values.
    noise_seeds : list of int
        Each draw's sensor-noise seed.
    tilt_limit_rad : dict
        Each controller's scenario tilt limit [rad].
    columns : dict
        Per controller, the batch's columns over the draws (see :func:`twmr.sim.run_batch`).
    notes : list of str
        Sentences for the reader, e.g. that ``ismc`` runs the LQR law on a scenario without a
        switching gain (:func:`twmr.controllers.lqr_law_reason`).
    """

    scenario: str
    controllers: list[str]
    variations: list[Variation]
    seed: int
    values: np.ndarray
    noise_seeds: list[int]
    tilt_limit_rad: dict[str, float]
    columns: dict[str, dict[str, np.ndarray]]
    notes: list[str] = field(default_factory=list)

    @property
    def draws(self) -> int:
        """Number of draws."""
        return int(self.values.shape[0])

    def balanced(self, controller: str) -> np.ndarray:
        """Per draw: whether the robot balanced (see the module docs)."""
        c = self.columns[controller]
        return (
            (c["max_abs_theta"] < self.tilt_limit_rad[controller])
            & ~c["fallen"].astype(bool)
            & (c["faults"] == 0)
        )

    def success_rate_pct(self, controller: str) -> float:
        """Share of the draws that balanced [%]."""
        b = self.balanced(controller)
        return 100.0 * float(np.count_nonzero(b)) / max(1, len(b))

    def metrics(self, controller: str) -> dict[str, np.ndarray]:
        """Per-draw metrics (:data:`METRICS`) of one controller."""
        c = self.columns[controller]
        return {
            "max_abs_theta_rad": c["max_abs_theta"],
            "max_abs_u_nm": c["max_abs_u"],
            "rms_position_error_m": np.sqrt(c["mse_position"]),
            "final_position_error_m": c["final_state"][:, 0] - c["final_x_ref"][:, 0],
            "u_total_variation_nm": c["u_total_variation"],
            "switching_frequency_hz": c["switching_frequency_hz"],
        }

    def distribution(self, controller: str) -> dict[str, dict[str, float]]:
        """Percentiles (5, 25, 50, 75, 95), min, max and mean of each metric."""
        out: dict[str, dict[str, float]] = {}
        for name, v in self.metrics(controller).items():
            v = np.asarray(v, dtype=float)
            v = v[np.isfinite(v)]
            if len(v) == 0:
                out[name] = {}
                continue
            d = {f"p{p}": float(np.percentile(v, p)) for p in PERCENTILES}
            d.update(min=float(v.min()), max=float(v.max()), mean=float(v.mean()))
            out[name] = d
        return out

    def report(self) -> dict[str, Any]:
        """Everything as plain JSON-able data (per-draw rows included)."""

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(float(x)) else None

        per_draw = []
        for i in range(self.draws):
            row: dict[str, Any] = {
                "index": i,
                "values": {v.key: float(self.values[i, j]) for j, v in enumerate(self.variations)},
                "noise_seed": self.noise_seeds[i],
                "results": {},
            }
            for c in self.controllers:
                m = self.metrics(c)
                row["results"][c] = {
                    "balanced": bool(self.balanced(c)[i]),
                    "faults": int(self.columns[c]["faults"][i]),
                    "fallen_at_s": num(self.columns[c]["fallen_at_s"][i]),
                    **{k: num(m[k][i]) for k in METRICS},
                }
            per_draw.append(row)
        return {
            "scenario": self.scenario,
            "draws": self.draws,
            "seed": self.seed,
            "vary": [v.text() for v in self.variations],
            "balances": "|theta| < safety.tilt_limit_rad throughout, never fell, no fault latched",
            "notes": list(self.notes),
            "controllers": {
                c: {
                    "success_rate_pct": self.success_rate_pct(c),
                    "balanced": int(np.count_nonzero(self.balanced(c))),
                    "tilt_limit_rad": self.tilt_limit_rad[c],
                    "metrics": self.distribution(c),
                }
                for c in self.controllers
            },
            "per_draw": per_draw,
        }


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    # delay: nothing is shown for a sweep shorter than two seconds
    return tqdm(total=total, unit="draw", desc="montecarlo", delay=2.0, file=sys.stderr)


def progress_default() -> bool:
    """Show a progress bar by default only on a terminal, and never under CI (``CI=true``)."""
    return sys.stdout.isatty() and os.environ.get("CI", "").lower() != "true"


def run(
    name_or_path: str | Path,
    *,
    draws: int,
    seed: int,
    vary: Sequence[str | Variation],
    controllers: Sequence[str] = ("lqr", "ismc"),
    overrides: Sequence[str] = (),
    executor: Executor | None = None,
    draws_per_task: int | None = None,
    threads: int = 1,
    progress: bool | None = None,
) -> MonteCarloResult:
    """Run a seeded Monte Carlo sweep.

    Parameters
    ----------
    name_or_path : str or Path
        A preset name or a scenario TOML file.
    draws : int
        Number of draws (robots), >= 1.
    seed : int
        The sweep's seed (>= 0).
    vary : sequence of str or Variation
        ``KEY=30%`` or ``KEY=a..b`` items (:func:`parse_vary`).
    controllers : sequence of str
        Controller names (:data:`CONTROLLERS`, or a mode the resolver knows).
    overrides : sequence of str
        ``key=value`` scenario overrides applied first.
    executor : Executor, optional
        Where the tasks run (default: a local process pool, or this process for one task).
    draws_per_task : int, optional
        Draws per task (default: about four tasks per worker, at most 256 draws each).
    threads : int
        Rust threads per task.
    progress : bool, optional
        Show a progress bar (default: :func:`progress_default`).

    Returns
    -------
    MonteCarloResult
    """
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise MonteCarloError(f"--draws must be an integer >= 1, got {draws!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise MonteCarloError(f"--seed must be an integer >= 0, got {seed!r}")
    names = [c.strip() for c in controllers if c.strip()]
    if not names:
        raise MonteCarloError(f"--controllers: give at least one of {', '.join(CONTROLLERS)}")
    if len(set(names)) != len(names):
        raise MonteCarloError(f"--controllers: a name is given twice in {','.join(names)}")
    variations = [v if isinstance(v, Variation) else parse_vary(v) for v in vary]
    check_distinct(variations)
    scs = {c: controller_scenario(name_or_path, c, overrides) for c in names}
    configs = [scs[c].config for c in names]
    for v in variations:
        _check_applies(v, configs[0])
    nominal = [float(_get(configs[0], v.path)) for v in variations]
    rows = [draw_values(variations, nominal, seed, i) for i in range(draws)]
    values = np.array([r[0] for r in rows], dtype=float).reshape(draws, len(variations))
    noise = [r[1] for r in rows]
    for j, v in enumerate(variations):
        if v.key == "sensor_delay" and (values[:, j].min() < 0 or values[:, j].max() > 1000):
            raise MonteCarloError(f"--vary {v.text()}: the delay must stay in 0..1000 ticks")

    own_pool = None
    if executor is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
        if draws * len(names) <= 16 or workers <= 1:
            executor = InlineExecutor()
        else:
            executor = own_pool = local_pool(workers)
    n_workers = getattr(executor, "_max_workers", None) or 2
    if draws_per_task is None:
        draws_per_task = max(1, min(256, math.ceil(draws / (4 * n_workers))))
    if draws_per_task < 1:
        raise MonteCarloError(f"draws_per_task must be >= 1, got {draws_per_task}")
    tasks = []
    for start in range(0, draws, draws_per_task):
        idx = range(start, min(draws, start + draws_per_task))
        tasks.append((configs, variations, [(i, rows[i][0], rows[i][1]) for i in idx], threads))
    bar = _progress_bar(draws, progress_default() if progress is None else progress)

    def tick(i: int) -> None:
        if bar is not None:
            bar.update(len(tasks[i][2]))

    try:
        parts = map_tasks(executor, _run_task, tasks, tick)
    finally:
        if bar is not None:
            bar.close()
        if own_pool is not None:
            own_pool.shutdown(cancel_futures=True)
    columns: dict[str, dict[str, np.ndarray]] = {}
    for ci, c in enumerate(names):
        cols: dict[str, list[np.ndarray]] = {}
        for t, part in zip(tasks, parts, strict=True):
            k = len(t[2])
            for key, arr in part.items():
                cols.setdefault(key, []).append(np.asarray(arr)[ci * k : (ci + 1) * k])
        columns[c] = {key: np.concatenate(v) for key, v in cols.items()}
    return MonteCarloResult(
        scenario=str(scs[names[0]].name),
        controllers=names,
        variations=variations,
        seed=seed,
        values=values,
        noise_seeds=noise,
        tilt_limit_rad={c: float(scs[c].config["safety"]["tilt_limit_rad"]) for c in names},
        columns=columns,
        notes=[f"{c}: {why}" for c in names if (why := controllers_mod.lqr_law_reason(c, scs[c]))],
    )


def summary_text(res: MonteCarloResult) -> str:
    """What ``twmr montecarlo`` prints: success rates, then the metric percentiles."""
    lines = [
        f"{res.scenario}: {res.draws} draws, seed {res.seed}, vary "
        + (", ".join(v.text() for v in res.variations) or "nothing"),
        "",
        "balances (|theta| < tilt limit throughout, never fell, no safety stop):",
    ]
    for c in res.controllers:
        n = int(np.count_nonzero(res.balanced(c)))
        lines.append(f"  {c:<12} {res.success_rate_pct(c):6.1f} %  ({n}/{res.draws})")
    lines.extend(f"note: {n}" for n in res.notes)
    lines.append("")
    labels = {name: f"{name} [{unit}]" for name, (_label, unit) in METRICS.items()}
    # the columns as wide as their longest entry, so that every row lines up
    w_metric = max(len("metric"), *(len(v) for v in labels.values()))
    w_ctrl = max(len("controller"), *(len(c) for c in res.controllers))
    head = f"  {'metric':<{w_metric}} {'controller':<{w_ctrl}} " + "".join(
        f"{'p' + str(p):>12}" for p in PERCENTILES
    )
    lines.append(head)
    for name in METRICS:
        for c in res.controllers:
            d = res.distribution(c)[name]
            cells = "".join(f"{d.get('p' + str(p), math.nan):>12.4g}" for p in PERCENTILES)
            lines.append(f"  {labels[name]:<{w_metric}} {c:<{w_ctrl}} {cells}")
    return "\n".join(lines)


def _markdown(res: MonteCarloResult) -> str:
    lines = [
        f"# Monte Carlo: {res.scenario}",
        "",
        f"{res.draws} draws, seed {res.seed}; vary "
        + (", ".join(f"`{v.text()}`" for v in res.variations) or "nothing")
        + ". A robot balances when |theta| stays under the tilt limit, it never falls and no "
        "safety fault is latched.",
        "",
        "| controller | balances | draws |",
        "|---|---:|---:|",
    ]
    for c in res.controllers:
        n = int(np.count_nonzero(res.balanced(c)))
        lines.append(f"| {c} | {res.success_rate_pct(c):.1f} % | {n}/{res.draws} |")
    lines += ["", "| metric | controller | " + " | ".join(f"p{p}" for p in PERCENTILES) + " |"]
    lines.append("|---|---|" + "---:|" * len(PERCENTILES))
    for name, (_label, unit) in METRICS.items():
        for c in res.controllers:
            d = res.distribution(c)[name]
            cells = " | ".join(f"{d.get('p' + str(p), math.nan):.4g}" for p in PERCENTILES)
            lines.append(f"| {name} [{unit}] | {c} | {cells} |")
    lines += ["", "Histograms: " + ", ".join(f"`hist_{m}.png`" for m in METRICS), ""]
    return "\n".join(lines)


def write_report(res: MonteCarloResult, out_dir: str | Path) -> list[Path]:
    """Write ``report.json``, ``report.md`` and one histogram PNG per metric into
    ``out_dir`` (created if need be), each atomically (a temporary file, then renamed).

    Returns
    -------
    list of Path
        The files written.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    path = out / "report.json"
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(res.report(), indent=1, allow_nan=False) + "\n")
    written.append(path)
    path = out / "report.md"
    with atomic_output(path) as tmp:
        tmp.write_text(_markdown(res))
    written.append(path)
    for name, (label, unit) in METRICS.items():
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
        data = [np.asarray(res.metrics(c)[name], dtype=float) for c in res.controllers]
        finite = [d[np.isfinite(d)] for d in data]
        both = np.concatenate(finite) if finite else np.array([])
        bins: Any = np.histogram_bin_edges(both, bins=30) if len(both) else 10
        for c, d in zip(res.controllers, finite, strict=True):
            ax.hist(
                d, bins=bins, alpha=0.55, label=f"{c} ({res.success_rate_pct(c):.0f} % balance)"
            )
        ax.set_xlabel(f"{label} [{unit}]")
        ax.set_ylabel("draws")
        ax.set_title(f"{res.scenario}: {label}, {res.draws} draws")
        ax.legend(fontsize="small")
        fig.tight_layout()
        path = out / f"hist_{name}.png"
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def add_parser(sub: Any) -> None:
    """Register ``twmr montecarlo`` on the CLI's subparsers."""
    m = sub.add_parser(
        "montecarlo",
        help="seeded Monte Carlo over robot parameters: balance success rate per controller",
    )
    m.add_argument("scenario", help="preset name or TOML file")
    m.add_argument("--draws", type=int, default=200, help="number of draws (default 200)")
    m.add_argument("--seed", type=int, default=0, help="sweep seed (default 0)")
    m.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=SPREAD",
        help=f"KEY=30%% (relative) or KEY=a..b (absolute); keys: {_allowed()}",
    )
    m.add_argument(
        "--controllers",
        default="lqr,ismc",
        help=f"comma-separated: {', '.join(CONTROLLERS)}, or any mode the scenario resolver knows",
    )
    m.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override"
    )
    m.add_argument("--out", type=Path, default=Path("montecarlo"), help="output directory")
    m.add_argument("--workers", type=int, default=None, help="local processes (default: CPUs)")
    m.add_argument("--dask", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS")
    m.add_argument(
        "--dask-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the Dask scheduler (default 10)",
    )
    m.add_argument("--threads", type=int, default=1, help="Rust threads per task (default 1)")
    pg = m.add_mutually_exclusive_group()
    pg.add_argument("--progress", dest="progress", action="store_true", default=None)
    pg.add_argument("--no-progress", dest="progress", action="store_false")
    m.set_defaults(func=cmd_montecarlo)


def cmd_montecarlo(args: Any, out: Callable[[str], object] = print) -> int:
    """``twmr montecarlo``: run, print, write the report."""
    from ._files import check_writable_dir
    from .executors import ExecutorError, dask_executor

    check_writable_dir(args.out, "--out")

    kwargs = dict(
        draws=args.draws,
        seed=args.seed,
        vary=args.vary,
        controllers=args.controllers.split(","),
        overrides=args.set,
        threads=args.threads,
        progress=args.progress,
    )
    try:
        if args.dask:
            with dask_executor(args.dask, args.dask_timeout) as ex:
                res = run(args.scenario, executor=ex, **kwargs)  # type: ignore[arg-type]
        elif args.workers is not None:
            if args.workers < 1:
                raise MonteCarloError(f"--workers must be >= 1, got {args.workers}")
            with local_pool(args.workers) as ex:
                res = run(args.scenario, executor=ex, **kwargs)  # type: ignore[arg-type]
        else:
            res = run(args.scenario, **kwargs)  # type: ignore[arg-type]
    except ExecutorError as exc:
        print(f"twmr: error: {exc}", file=sys.stderr)
        return 2
    out(summary_text(res))
    files = write_report(res, args.out)
    out("\nwrote " + ", ".join(str(f) for f in files))
    return 0
