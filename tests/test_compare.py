"""``twmr compare``, used as a user would (``twmr.cli.main``): one row per controller, the
overlay plot and JSON written, and every metric recomputed here by hand from the same run's
trace (not through twmr.metrics); the largest push checked by running pushes around it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from conftest import distinct_colours
from twmr import cli, controllers, scenario, sim


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def _by_hand(tr: sim.Trace) -> dict[str, float]:
    t, u = tr.time, tr.u
    e = tr.x - tr.x_ref[:, 0]
    dt = np.diff(t)
    duration = t[-1] - t[0]
    du = np.diff(u)
    nz = [v for v in du if v != 0.0]
    turns = sum(1 for a, b in zip(nz[:-1], nz[1:], strict=True) if (a > 0) != (b > 0))
    outside = [k for k in range(len(e)) if abs(e[k]) > 0.01]
    if abs(e[-1]) > 0.01:
        settle = math.inf
    else:
        settle = 0.0 if not outside else float(t[outside[-1] + 1] - t[0])
    tail = t >= t[-1] - 2.0
    return {
        "settling_time_s": settle,
        "overshoot_m": float(max(abs(v) for v in e)),  # starts at the reference
        "steady_state_error_m": float(np.mean(np.abs(e[tail]))),
        "itae_m_s2": float(sum((t[k] - t[0]) * abs(e[k]) * dt[k] for k in range(len(dt)))),
        "u2_n2m2s": float(sum(u[k] ** 2 * dt[k] for k in range(len(dt)))),
        "u_tv_per_s": float(sum(abs(v) for v in du) / duration),
        "du_switch_hz": turns / duration,
        "max_tilt_rad": float(max(abs(v) for v in tr.theta)),
    }


def _pushed(name: str, impulse_ns: float) -> bool:
    """S7 under ``name`` with its push scaled to ``impulse_ns`` (0.2 s long), run to 5 s after
    it: recovered = no fall, no fault, upright and near the reference at the end."""
    push = f'[{{kind = "force", time_s = 18.0, force_n = {impulse_ns / 0.2!r}, duration_s = 0.2}}]'
    sc = scenario.load("s7", [f"plant.pushes={push}", "duration_s=23.2"])
    tr = sim.run(controllers.select(name, sc))
    return (
        tr.fallen_at_s is None
        and int(tr.faults[-1]) == 0
        and abs(tr.theta[-1]) < 0.05
        and abs(tr.x[-1] - tr.x_ref[-1, 0]) < 0.5
    )


def test_compare_prints_rows_writes_files_and_its_metrics_hold(capsys, tmp_path: Path) -> None:
    png, js = tmp_path / "out" / "s7.png", tmp_path / "s7.json"
    code, out, err = _run(
        capsys,
        "compare",
        "s7",
        "--controllers",
        "lqr,sta,smc",
        "--plot",
        str(png),
        "--json",
        str(js),
        "--push-bisections",
        "4",
    )
    assert code == 0, err
    lines = out.splitlines()
    header = next(i for i, ln in enumerate(lines) if ln.startswith("controller"))
    assert "max_push[Ns]" in lines[header] and "TV(u)[Nm/s]" in lines[header]
    assert [ln.split()[0] for ln in lines[header + 1 : header + 4]] == ["lqr", "sta", "smc"]
    img = matplotlib.image.imread(png)
    assert img.ndim == 3 and distinct_colours(img) > 20
    rows = json.loads(js.read_text())
    assert [r["controller"] for r in rows] == ["lqr", "sta", "smc"]
    for row in rows:
        tr = sim.run(controllers.select(row["controller"], scenario.load("s7")))
        want = _by_hand(tr)
        for key, value in want.items():
            got = float(row[key])
            if math.isinf(value):
                assert math.isinf(got), key
            else:
                assert got == pytest.approx(value, rel=1e-9, abs=1e-12), key
        # the printed row carries the same numbers
        printed = next(ln for ln in lines if ln.startswith(row["controller"] + " "))
        assert f"{row['max_tilt_rad']:.4f}" in printed
        # the largest push: recovered at the value found, not at 1.25 times it (the bisection
        # leaves the bracket within 1/16 of it)
        push = float(row["max_push_ns"])
        assert push > 0.6  # S7's own push is recovered by each
        assert _pushed(row["controller"], push)
        assert not _pushed(row["controller"], 1.25 * push)


def test_bad_controller_names_are_refused_before_any_work(capsys, tmp_path: Path) -> None:
    png = tmp_path / "never.png"
    code, out, err = _run(capsys, "compare", "s7", "--controllers", "lqr,pid", "--plot", str(png))
    assert code == 2
    assert "unknown controller 'pid'" in err and "allowed: lqr, ismc, sta, smc, fuzzy" in err
    assert out == "" and not png.exists()
    code, _, err = _run(capsys, "compare", "nope-scenario", "--controllers", "lqr,foo")
    assert code == 2 and "'foo'" in err  # the names are checked even before the scenario
    code, _, err = _run(capsys, "compare", "s1", "--plot", str(tmp_path / "x.txt"))
    assert code == 2 and ".png" in err


def test_compare_on_s1_without_push_search(capsys, tmp_path: Path) -> None:
    """All five controllers on S1: a row each, the SVG written, each settles within the run and
    its largest tilt is S1's initial lean of 0.1 rad."""
    js = tmp_path / "s1.json"
    code, out, err = _run(
        capsys, "compare", "s1", "--no-push", "--json", str(js), "--plot", str(tmp_path / "a.svg")
    )
    assert code == 0, err
    rows = json.loads(js.read_text())
    assert [r["controller"] for r in rows] == list(controllers.CONTROLLERS)
    assert all("max_push_ns" not in r for r in rows)
    assert (tmp_path / "a.svg").read_text().lstrip().startswith("<?xml")
    for r in rows:
        assert r["fallen"] == 0.0 and float(r["settling_time_s"]) < 10.0
        assert 0.0999 < r["max_tilt_rad"] < 0.1001  # the initial lean of S1


def test_two_controllers_with_the_same_torques_are_said_to_be_so_and_why(
    capsys, tmp_path: Path
) -> None:
    """S1 sets no switching gain: its ISMC is the LQR law, tick for tick. The two rows are then
    identical, and the output says so with the reason and the fix, rather than leave the reader
    to wonder whether --controllers took effect. With a gain the note goes."""
    lqr = sim.run(controllers.select("lqr", scenario.load("s1")))
    ismc = sim.run(controllers.select("ismc", scenario.load("s1")))
    assert np.array_equal(lqr.u, ismc.u)  # the fact the note states, seen independently
    plot = str(tmp_path / "a.png")
    code, out, err = _run(
        capsys, "compare", "s1", "--controllers", "lqr,ismc,sta", "--no-push", "--plot", plot
    )
    assert code == 0, err
    notes = [ln for ln in out.splitlines() if ln.startswith("note")]
    assert len(notes) == 1, out
    assert "ismc ran the torques of lqr at every tick" in notes[0]
    assert "no switching gain" in notes[0] and "controller.rho.rho0" in notes[0]
    code, out, err = _run(
        capsys,
        "compare",
        "s1",
        "--controllers",
        "lqr,ismc",
        "--no-push",
        "--plot",
        plot,
        "--set",
        "controller.rho.rho0=0.5",
    )
    assert code == 0, err
    assert not [ln for ln in out.splitlines() if ln.startswith("note")], out


def test_the_moving_mean_of_the_overlay_is_each_full_windows_mean() -> None:
    from twmr import compare

    rng = np.random.default_rng(5)
    period = 0.001
    t = np.arange(200) * period
    u = rng.normal(size=200)
    tc, mean = compare.moving_mean(t, u, 0.02)
    n = 20
    assert len(mean) == len(u) - n + 1
    for i in (0, 7, len(mean) - 1):
        assert mean[i] == pytest.approx(sum(u[i : i + n]) / n, rel=1e-12)
        assert tc[i] == pytest.approx(t[i] + (n - 1) * period / 2, abs=1e-12)


def test_the_overlay_draws_each_torque_faint_and_its_mean_in_the_same_colour() -> None:
    import matplotlib.pyplot as plt
    from twmr import compare

    base = scenario.load("s1")
    traces = {c: sim.run(controllers.select(c, base)) for c in ("lqr", "smc")}
    fig = compare.overlay_figure(traces, "S1")
    try:
        lines = fig.axes[2].get_lines()
        assert len(lines) == 2 * len(traces)
        for k, (name, tr) in enumerate(traces.items()):
            raw, mean = lines[2 * k], lines[2 * k + 1]
            assert raw.get_color() == mean.get_color() == fig.axes[0].get_lines()[k + 1].get_color()
            assert raw.get_alpha() is not None and raw.get_alpha() < 0.5
            np.testing.assert_array_equal(raw.get_ydata(), tr.u)
            _, want = compare.moving_mean(tr.time, tr.u, compare.U_MEAN_WINDOW_S)
            np.testing.assert_array_equal(mean.get_ydata(), want)
            assert mean.get_label() == name
    finally:
        plt.close(fig)
