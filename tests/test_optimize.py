"""``twmr tune optimize`` as a user runs it (``twmr.cli.main``), and its parts.

The acceptance: optimising S1 and S7 (short runs, S7 with its push) from a deliberately poor
``Q`` (position and tilt weights 1e-3) lowers the cost, and every Monte Carlo draw balances
with the final gains. Both are recomputed here, independently of the optimiser: the written
``gains.toml`` goes through the scenario resolver, each scenario is run with ``twmr.sim.run``
and its cost is summed by hand in numpy (not through ``twmr.metrics``); the start cost comes
from gains designed here by ``scipy.linalg.solve_continuous_are``; each draw is re-run alone
through ``twmr._core.simulate`` (not the batch the optimiser uses) and checked by hand. The
sampled-loop stability check is held to python-control.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.linalg
from twmr import _core, cli, design, montecarlo, optimize, scenario, sim
from twmr._tomllib import tomllib

PRESETS = Path(scenario.PRESET_DIR)
POOR_Q = [1e-3, 0.1, 1e-3, 1.0]
SEED = 1
DRAWS = 20


def _short_scenarios(tmp_path: Path) -> tuple[Path, Path]:
    """S1 over 3 s; S7 over 4 s with its push at 1.5 s and a 0.2 rad start lean."""
    t1 = (PRESETS / "s1.toml").read_text()
    t7 = (PRESETS / "s7.toml").read_text()
    for old, new in (("duration_s = 10.0", "duration_s = 3.0"),):
        assert old in t1
        t1 = t1.replace(old, new)
    for old, new in (
        ("duration_s = 30.0", "duration_s = 4.0"),
        ("time_s = 18.0", "time_s = 1.5"),
        ("initial_state = [0.0, 0.0, 0.03, 0.0]", "initial_state = [0.0, 0.0, 0.2, 0.0]"),
    ):
        assert old in t7
        t7 = t7.replace(old, new)
    p1, p7 = tmp_path / "s1short.toml", tmp_path / "s7short.toml"
    p1.write_text(t1)
    p7.write_text(t7)
    return p1, p7


def _cost_by_hand(tr: sim.Trace, w: dict[str, float]) -> float:
    """The cost of one run, summed here: left-rectangle integrals, turns of du counted."""
    t, u = tr.time, tr.u
    dt = np.diff(t)
    tt = (t - t[0])[:-1]
    e_x = np.abs(tr.x - tr.x_ref[:, 0])[:-1]
    e_th = np.abs(tr.theta - tr.x_ref[:, 2])[:-1]
    duration = t[-1] - t[0]
    du = np.diff(u)
    nz = du[du != 0.0]
    turns = int(np.sum((nz[1:] > 0) != (nz[:-1] > 0)))
    return (
        w["itae_position"] * float(np.sum(tt * e_x * dt))
        + w["itae_tilt"] * float(np.sum(tt * e_th * dt))
        + w["u2"] * float(np.sum(u[:-1] ** 2 * dt))
        + w["total_variation"] * float(np.sum(np.abs(du))) / duration
        + w["switching"] * turns / duration
    )


def _lqr_by_hand(sc: scenario.Scenario, q: list[float], r: float) -> list[float]:
    a0, g0 = design.linearize(design.RobotModel.from_mapping(sc.config["model"]))
    p = scipy.linalg.solve_continuous_are(a0, g0[:, None], np.diag(q), np.array([[r]]))
    return [float(v) for v in (g0 @ p) / r]


def _with_controller(sc: scenario.Scenario, table: dict) -> scenario.Scenario:
    """The scenario with its gain keys replaced by ``table``, through the resolver."""
    raw = json.loads(json.dumps(sc.raw))
    ctl = {k: v for k, v in raw["controller"].items() if k not in ("gains", "q", "r", "rho_bound")}
    ctl.update(table)
    raw["controller"] = ctl
    return scenario.resolve(raw, sc.source)


def _every_draw_balances(sc: scenario.Scenario, vary: list[str]) -> tuple[int, int]:
    """Draws of ``sc`` re-run one by one through the single-robot runner, checked by hand."""
    variations = [montecarlo.parse_vary(v) for v in vary]
    nominal = [float(montecarlo._get(sc.config, v.path)) for v in variations]
    limit = float(sc.config["safety"]["tilt_limit_rad"])
    ok = 0
    for i in range(DRAWS):
        values, noise = montecarlo.draw_values(variations, nominal, SEED, i)
        out = _core.simulate(
            json.dumps(montecarlo.apply_draw(sc.config, variations, values, noise))
        )
        if (
            out["fallen_at_s"] is None
            and float(np.max(np.abs(out["states"][:, 2]))) < limit
            and not np.any(out["faults"])
        ):
            ok += 1
    return ok, DRAWS


def test_optimising_from_a_poor_q_lowers_the_cost_and_keeps_every_draw_balanced(
    capsys, tmp_path: Path
) -> None:
    p1, p7 = _short_scenarios(tmp_path)
    out_dir = tmp_path / "tune"
    code = cli.main(
        [
            "tune",
            "optimize",
            f"{p1},{p7}",
            "--from-q",
            ",".join(map(str, POOR_Q)),
            "--draws",
            str(DRAWS),
            "--seed",
            str(SEED),
            "--max-evaluations",
            "60",
            "--threads",
            "2",
            "--out",
            str(out_dir),
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "eval    1: cost" in printed and "wrote" in printed
    report = json.loads((out_dir / "report.json").read_text())
    assert (out_dir / "report.md").read_text().startswith("# Gain tuning over S1, S7")
    w = report["weights"]
    vary = report["monte_carlo"]["vary"]
    assert vary == list(optimize.DEFAULT_VARY)

    base = [scenario.load(p1), scenario.load(p7)]
    # the start: gains designed here from the poor Q, rho as S7's friction bounds give it
    k0 = _lqr_by_hand(base[0], POOR_Q, 1.0)
    rho0 = base[1].config["controller"]["rho"]
    start_table = {"gains": k0, "rho": rho0}
    start_cost = sum(_cost_by_hand(sim.run(_with_controller(s, start_table)), w) for s in base)
    assert report["start_cost"]["total"] == pytest.approx(start_cost, rel=1e-9)

    # the end: the gains file, through the resolver, reproduces the reported cost
    tuned = [optimize.apply_gains(s, out_dir / "gains.toml") for s in base]
    table = tomllib.loads((out_dir / "gains.toml").read_text())["controller"]
    for s in tuned:
        assert s.config["controller"]["gains"] == table["gains"]
        assert s.config["controller"]["rho"] == table["rho"]
    end_cost = sum(_cost_by_hand(sim.run(s), w) for s in tuned)
    assert end_cost < start_cost
    assert end_cost < 0.5 * start_cost  # a poor Q leaves much to gain
    balanced = [_every_draw_balances(s, vary) for s in tuned]
    assert balanced == [(DRAWS, DRAWS)] * 2
    # every draw balanced, so the reported cost carries no penalty
    assert report["best_cost"]["total"] == pytest.approx(end_cost, rel=1e-9)
    assert report["best_cost"]["constraint_holds"] is True
    assert report["best_cost"]["mc_balanced"] == 2 * DRAWS
    assert report["evaluations"] <= 60 and report["iterations"] >= 1


def test_a_failed_draw_costs_its_penalty() -> None:
    """Start leans drawn past the tilt limit (0.8 rad) fail: the total is the runs' cost plus
    the penalty per failed draw, the failures counted here by re-running the draws alone."""
    sc = scenario.load("s1", ["duration_s=2"])
    gains = optimize.start_gains([sc]).with_values(
        dict(zip(("q_x", "q_xdot", "q_theta", "q_thetadot"), POOR_Q, strict=True))
    )
    vary = ["initial_tilt=0.6..1.0"]
    w = {"failed_draw": 123.0}
    c = optimize.evaluate([sc], gains, weights=w, mc_draws=DRAWS, seed=SEED, vary=vary)
    ok, n = _every_draw_balances(_with_controller(sc, {"gains": c.gains}), vary)
    assert 0 < ok < n
    assert (c.mc_balanced, c.mc_draws) == (ok, n)
    assert not c.constraint_holds
    weights = {**optimize.Weights().__dict__, **w}
    runs = _cost_by_hand(sim.run(_with_controller(sc, {"gains": c.gains})), weights)
    assert c.total == pytest.approx(runs + 123.0 * (n - ok), rel=1e-9)


@pytest.mark.parametrize("delay_ticks", [0, 3])
def test_the_sampled_loop_check_agrees_with_python_control(delay_ticks: int) -> None:
    model = design.RobotModel()
    a0, g0 = design.linearize(model)
    for q, r in (([50.0, 0.1, 500.0, 1.0], 1.0), ([1e4, 1e4, 1e5, 1e4], 1e-3)):
        k = design.lqr(model, q, r).gains
        plant = control.c2d(control.ss(a0, g0[:, None], k[None, :], [[0.0]]), 1e-3, "zoh")
        loop = plant * control.tf([1.0], [1.0] + [0.0] * delay_ticks, 1e-3)
        expected = float(np.max(np.abs(control.feedback(loop, 1).poles())))
        got = design.sampled_loop_radius(model, k, 1e-3, delay_ticks)
        assert got == pytest.approx(expected, rel=1e-9)


def test_a_design_whose_sampled_loop_is_unstable_is_refused_without_a_run(monkeypatch) -> None:
    sc = scenario.load("s1", ["duration_s=1"])
    hot = optimize.Gains(
        (1e4, 1e4, 1e5, 1e4), 1e-3, {"rho0": 0.0, "rho_x2": 0.0, "rho_x4": 0.0}, 0.01
    )

    def no_run(*_a, **_k):
        raise AssertionError("a refused design must not be run")

    monkeypatch.setattr(sim, "run", no_run)
    c = optimize.evaluate([sc], hot, mc_draws=2)
    assert math.isinf(c.total) and "unstable" in c.refused and not c.constraint_holds


def test_evaluations_are_deterministic() -> None:
    sc = scenario.load("s1", ["duration_s=1"])
    g = optimize.start_gains([sc])
    a = optimize.evaluate([sc], g, mc_draws=4, seed=3)
    b = optimize.evaluate([sc], g, mc_draws=4, seed=3, threads=2)
    assert a == b and a.mc_draws == 4


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"bounds": {"q_x": (1.0, 0.1)}}, "0 < low < high"),
        ({"bounds": {"q_x": (-1.0, 10.0)}}, "0 < low < high"),
        ({"bounds": {"q_y": (1.0, 10.0)}}, "unknown parameter 'q_y'"),
        ({"bounds": {"q_x": (1.0, 10.0)}}, "outside its bounds"),  # start q_x = 50
        ({"weights": {"itae": 1.0}}, "unknown term 'itae'"),
        ({"weights": {"u2": -1.0}}, "u2 must be >= 0"),
        ({"weights": {"u2": math.nan}}, "finite"),
        ({"free": ["rho"]}, "unknown parameter 'rho'"),
        ({"free": ["rho0"]}, "a switching gain of 0"),  # S1 has no rho
        ({"mc_draws": -1}, "mc_draws"),
        ({"method": "BFGS"}, "method"),
        ({"max_evaluations": 0}, "max_evaluations"),
        ({"vary": ["body_mass=abc"]}, "body_mass"),
        ({"vary": ["slope=-0.1..0.1", "slope=0..0.2"]}, "slope is given twice"),
    ],
)
def test_bad_input_is_refused_before_any_run(monkeypatch, kwargs: dict, needle: str) -> None:
    def no_run(*_a, **_k):
        raise AssertionError("bad input must be refused before any run")

    monkeypatch.setattr(sim, "run", no_run)
    with pytest.raises(optimize.OptimizeError, match=None) as exc:
        optimize.optimize(["s1"], **kwargs)
    assert needle in str(exc.value)


def test_cli_bad_input_exits_2_with_the_reason(capsys, tmp_path: Path) -> None:
    cases = [
        (["no_such_scenario"], "not a file and not a preset"),
        (["s1", "--bound", "q_x=5"], "NAME=LOW..HIGH"),
        (["s1", "--weight", "u2=x"], "must be a number"),
        (["s1", "--from-q", "1,2,3"], "4 comma-separated numbers"),
        (["s1", "--set", "controller.mode=smc"], "tunes the LQR gains"),
        (["s1", "--free", "q_x,k1"], "unknown parameter 'k1'"),
    ]
    for argv, needle in cases:
        code = cli.main(["tune", "optimize", *argv, "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert code == 2, (argv, err)
        assert needle in err, (argv, err)
    assert not (tmp_path / "x").exists()


def test_powell_keeps_to_its_budget_and_never_reports_worse_than_the_start() -> None:
    sc = scenario.load("s1", ["duration_s=1"])
    start = optimize.start_gains([sc]).with_values({"q_x": 1e-3, "q_theta": 1e-3})
    res = optimize.optimize(
        [sc], start, mc_draws=2, seed=0, method="Powell", max_evaluations=15, free=["q_x"]
    )
    assert res.evaluations <= 15
    assert res.best_cost.total < res.start_cost.total  # q_x = 1e-3 leaves x nearly uncontrolled
    assert res.best.q[1:] == start.q[1:] and res.free == ["q_x"]


def test_cli_exits_1_when_the_constraint_cannot_hold(capsys, tmp_path: Path) -> None:
    """Start leans drawn past the tilt limit fail whatever the gains: the files are still
    written, the summary says the constraint does not hold, and the exit status is 1."""
    argv = ["tune", "optimize", "s1", "--set", "duration_s=1", "--vary", "initial_tilt=0.6..1.0"]
    argv += ["--draws", "8", "--max-evaluations", "3", "--out", str(tmp_path / "t")]
    code = cli.main(argv)
    out = capsys.readouterr().out
    assert code == 1, out
    assert "does NOT hold" in out
    report = json.loads((tmp_path / "t" / "report.json").read_text())
    assert report["best_cost"]["constraint_holds"] is False
    assert 0 < report["best_cost"]["mc_balanced"] < 8
