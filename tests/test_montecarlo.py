"""``twmr montecarlo`` as a user runs it, and the sweep's guarantees: draws seeded by their
index (any executor, any cut into tasks, the same results bit for bit), the acceptance run
(ISMC's balance rate at least LQR's over +-30 % body mass and CoM height), and a report whose
rows an independent re-run of single draws through ``twmr.sim.run`` reproduces."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from twmr import cli, montecarlo, scenario, sim
from twmr.executors import InlineExecutor, local_pool

#: The acceptance sweep: S7 (DC motors through an H-bridge, modelled sensors, joint and ground
#: Coulomb friction, backlash, a push at 18 s) started from a 0.3 rad lean. That is where the
#: comparison means something: its unmodelled friction and backlash are what ISMC's switching
#: term rejects, and with a heavier or taller body than designed LQR's response turns into a
#: growing limit cycle that saturates the motors and falls, while on S1 (no friction) both laws
#: are the same and both always balance.
ACCEPT = [
    "s7",
    "--draws",
    "200",
    "--seed",
    "7",
    "--vary",
    "body_mass=30%",
    "--vary",
    "com_height=30%",
    "--set",
    "plant.initial_state=[0.0, 0.0, 0.3, 0.0]",
    "--controllers",
    "lqr,ismc",
    "--no-progress",
]


def _cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = cli.main(["montecarlo", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_a_bad_key_is_refused_with_the_allowed_keys(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = _cli(["s1", "--vary", "mass=30%", "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    assert "unknown key 'mass'" in err
    for key in montecarlo.VARY_KEYS:
        assert key in err
    assert not (tmp_path / "o").exists()  # refused before any work


def test_a_key_may_be_given_by_its_scenario_name_or_path() -> None:
    """``body_mass_kg`` (the robot file's name) and ``plant.params.body_mass_kg`` (the resolved
    scenario's path) are ``body_mass``: the same draws; the draws set that path."""
    kw = dict(draws=3, seed=5, controllers=["lqr"], progress=False, overrides=["duration_s=0.2"])
    want = montecarlo.run("s1", vary=["body_mass=30%", "slope=-0.05..0.05"], **kw)  # type: ignore[arg-type]
    nominal = scenario.load("s1").config["plant"]["params"]["body_mass_kg"]
    assert not np.all(want.values[:, 0] == nominal)
    for names in (
        ["body_mass_kg=30%", "slope_rad=-0.05..0.05"],
        ["plant.params.body_mass_kg=30%", "plant.slope_rad=-0.05..0.05"],
    ):
        got = montecarlo.run("s1", vary=names, **kw)  # type: ignore[arg-type]
        assert got.values.tobytes() == want.values.tobytes(), names
    # an alias of a key already given is the same key given twice
    with pytest.raises(montecarlo.MonteCarloError, match="body_mass is given twice"):
        montecarlo.run("s1", vary=["body_mass=30%", "body_mass_kg=10%"], **kw)  # type: ignore[arg-type]
    # a name that is neither lists both forms
    with pytest.raises(montecarlo.MonteCarloError, match="their scenario names"):
        montecarlo.parse_vary("plant.params.body_mass=30%")


@pytest.mark.parametrize(
    ("item", "words"),
    [
        ("body_mass=130%", "[0%, 100%)"),
        ("body_mass=lots", "a percentage (30%) or a range a..b"),
        ("slope=0.1..-0.1", "a <= b"),
        ("slope=30%", "give an absolute range"),
        ("imu_bias=30%", 'sensors = "modelled"'),
        ("battery_voltage=10..12", 'actuator = "dc_motor"'),
        (
            ["body_mass=30%", "body_mass=10%"],
            "body_mass is given twice (body_mass=30% and body_mass=10%)",
        ),
    ],
)
def test_bad_spreads_are_refused(item: str | list[str], words: str, tmp_path: Path) -> None:
    items = [item] if isinstance(item, str) else item
    with pytest.raises(montecarlo.MonteCarloError, match="--vary") as exc:
        montecarlo.run("s1", draws=2, seed=0, vary=items, progress=False)
    assert words in str(exc.value)


def test_an_unknown_controller_names_the_known_ones() -> None:
    with pytest.raises(montecarlo.MonteCarloError, match="known names: lqr, ismc"):
        montecarlo.run("s1", draws=2, seed=0, vary=[], controllers=["pid"], progress=False)


def test_draws_depend_only_on_seed_and_index() -> None:
    vary = ["body_mass=30%", "com_height=20%", "slope=-0.05..0.05", "initial_tilt=-0.2..0.2"]
    kw = dict(draws=24, seed=3, vary=vary, controllers=["lqr", "sta"], progress=False)
    kw["overrides"] = ["duration_s=1.0"]
    a = montecarlo.run("s1", executor=InlineExecutor(), draws_per_task=24, **kw)  # type: ignore[arg-type]
    with local_pool(2) as pool:
        b = montecarlo.run("s1", executor=pool, draws_per_task=5, threads=2, **kw)  # type: ignore[arg-type]
    assert a.values.tobytes() == b.values.tobytes()
    for c in ("lqr", "sta"):
        for key, col in a.columns[c].items():
            assert col.tobytes() == b.columns[c][key].tobytes(), (c, key)
    # the values themselves, recomputed from numpy's generator for (seed, index)
    nominal = scenario.load("s1").config["plant"]["params"]
    for i in (0, 13, 23):
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(3, spawn_key=(i,))))
        u = rng.uniform(size=4)
        assert a.values[i, 0] == nominal["body_mass_kg"] * (1 + 0.3 * (2 * u[0] - 1))
        assert a.values[i, 2] == -0.05 + 0.1 * u[2]
    # a different seed gives different robots
    other = montecarlo.run("s1", executor=InlineExecutor(), **{**kw, "seed": 4})  # type: ignore[arg-type]
    assert not np.array_equal(other.values, a.values)


def test_progress_bar_only_on_a_terminal_and_not_under_ci(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("sys.stdout.isatty", lambda: True)
    monkeypatch.delenv("CI", raising=False)
    assert montecarlo.progress_default()
    monkeypatch.setenv("CI", "true")
    assert not montecarlo.progress_default()
    monkeypatch.delenv("CI")
    monkeypatch.setattr("sys.stdout.isatty", lambda: False)
    assert not montecarlo.progress_default()


def _rerun_alone(draw: dict, controller: str) -> dict[str, float]:
    """One draw through the scenario resolver and ``sim.run``, from the report's values."""
    v = draw["values"]
    sc = scenario.load(
        "s7",
        [
            "plant.initial_state=[0.0, 0.0, 0.3, 0.0]",
            f"controller.mode={controller}",
            f"plant.params.body_mass_kg={v['body_mass']!r}",
            f"plant.params.com_height_m={v['com_height']!r}",
            f"seed={draw['noise_seed']}",
        ],
    )
    tr = sim.run(sc)
    m = tr.metrics()
    limit = sc.config["safety"]["tilt_limit_rad"]
    faults = int(tr.faults[-1])  # latched: the last tick has them all
    return {
        "max_abs_theta_rad": m["max_abs_theta_rad"],
        "max_abs_u_nm": m["max_abs_u_nm"],
        "u_total_variation_nm": m["u_total_variation_nm"],
        "balanced": m["max_abs_theta_rad"] < limit and m["fallen"] == 0.0 and faults == 0,
    }


def test_acceptance_ismc_balances_at_least_as_often_as_lqr(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_dir = tmp_path / "mc"
    code, out, err = _cli([*ACCEPT, "--out", str(out_dir)], capsys)
    assert code == 0, err
    rep = json.loads((out_dir / "report.json").read_text())
    assert rep["draws"] == 200 and rep["seed"] == 7
    rates = {c: rep["controllers"][c]["success_rate_pct"] for c in ("lqr", "ismc")}
    # printed as percentages
    for c, r in rates.items():
        assert f"{c:<12} {r:6.1f} %" in out
    # the acceptance: ISMC at least LQR, and the comparison is not 100 % against 100 %
    assert rates["ismc"] >= rates["lqr"]
    assert rates["lqr"] < 100.0
    # the rates are the share of balanced rows
    for c in ("lqr", "ismc"):
        n = sum(d["results"][c]["balanced"] for d in rep["per_draw"])
        assert rates[c] == pytest.approx(100.0 * n / 200)
        assert rep["controllers"][c]["balanced"] == n
    # every draw within +-30 % of the design
    params = scenario.load("s7").config["plant"]["params"]
    bm = np.array([d["values"]["body_mass"] for d in rep["per_draw"]])
    ch = np.array([d["values"]["com_height"] for d in rep["per_draw"]])
    assert np.all(np.abs(bm / params["body_mass_kg"] - 1) <= 0.3)
    assert np.all(np.abs(ch / params["com_height_m"] - 1) <= 0.3)
    assert bm.std() > 0.1 * params["body_mass_kg"]  # a spread, not one robot
    # the percentiles in the report from the rows
    th = [d["results"]["ismc"]["max_abs_theta_rad"] for d in rep["per_draw"]]
    assert rep["controllers"]["ismc"]["metrics"]["max_abs_theta_rad"]["p50"] == pytest.approx(
        float(np.median(th))
    )
    # files: the markdown report and one PNG per metric, no temporary file left behind
    md = (out_dir / "report.md").read_text()
    assert f"| lqr | {rates['lqr']:.1f} % |" in md
    for m in montecarlo.METRICS:
        assert (out_dir / f"hist_{m}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in os.listdir(out_dir) if ".part" in p]
    # a few rows, among them one LQR lost, re-run alone through the resolver and sim.run
    lost = [d for d in rep["per_draw"] if not d["results"]["lqr"]["balanced"]]
    for draw in [rep["per_draw"][0], rep["per_draw"][57], lost[0]]:
        for c in ("lqr", "ismc"):
            alone = _rerun_alone(draw, c)
            got = draw["results"][c]
            assert got["balanced"] == alone["balanced"], (draw["index"], c)
            for k in ("max_abs_theta_rad", "max_abs_u_nm", "u_total_variation_nm"):
                assert got[k] == alone[k], (draw["index"], c, k)


def test_an_ismc_without_a_switching_gain_is_said_to_be_the_lqr_law(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """S1 sets no switching gain, so its ISMC (and ISMC with sign switching) is the LQR law:
    the rates and metrics equal LQR's draw for draw, and the output and the report say why and
    how to change it; super-twisting, and a scenario with a gain, get no note."""
    # 4 draws x 4 controllers: small enough to run in this process (no pool to start)
    base = ["s1", "--draws", "4", "--seed", "2", "--vary", "body_mass=30%", "--no-progress"]
    out_dir = tmp_path / "a"
    code, out, err = _cli(
        [*base, "--controllers", "lqr,ismc,ismc-sign,sta", "--out", str(out_dir)],
        capsys,
    )
    assert code == 0, err
    rep = json.loads((out_dir / "report.json").read_text())
    per = rep["per_draw"]
    # the fact the note states, in the rows themselves
    assert all(d["results"]["ismc"] == d["results"]["lqr"] for d in per)
    notes = [ln for ln in out.splitlines() if ln.startswith("note: ")]
    assert [n.split(":")[1].strip() for n in notes] == ["ismc", "ismc-sign"], out
    assert all("no switching gain" in n and "controller.rho.rho0" in n for n in notes)
    assert rep["notes"] == [n.removeprefix("note: ") for n in notes]
    # with a gain there is nothing to say (and the histograms of a report are not needed)
    res = _s1_with_a_switching_gain(4, ["lqr", "ismc"])
    assert res.notes == []
    assert "note:" not in montecarlo.summary_text(res)


def _s1_with_a_switching_gain(draws: int, controllers: list[str]) -> montecarlo.MonteCarloResult:
    """A small sweep of S1 over +-30 % body mass, with the switching gain S1 does not set."""
    return montecarlo.run(
        "s1",
        draws=draws,
        seed=2,
        vary=["body_mass=30%"],
        controllers=controllers,
        overrides=["controller.rho.rho0=0.5"],
        progress=False,
    )


def test_the_percentile_table_lines_up_whatever_the_names() -> None:
    """Every row of the printed percentile table ends where the header ends, and its
    controller sits under the header's ``controller``, with the longest metric label
    (``switching_frequency_hz [Hz]``) among the rows."""
    res = _s1_with_a_switching_gain(2, ["lqr", "ismc-sign"])
    text = montecarlo.summary_text(res)
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.lstrip().startswith("metric"))
    head, rows = lines[i], lines[i + 1 :]
    assert len(rows) == len(montecarlo.METRICS) * 2
    assert any(r.lstrip().startswith("switching_frequency_hz [Hz]") for r in rows)
    # the header's columns end where each row's cells end: one width for every line
    assert {len(r) for r in rows} == {len(head)}, text
    # and the controller column starts in the same place on every row
    col = head.index("controller")
    assert all(r[col:].split()[0] in ("lqr", "ismc-sign") for r in rows), text
