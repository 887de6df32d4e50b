"""The figures of docs/TUNING.md: a tuning run from a poor Q and what it changes.

Run from the repository root (about 10 s)::

    python3 scripts/tuning_figures.py

It optimises short S1 and S7 runs (3 s and 4 s, S7's push at 1.5 s, as tests/test_optimize.py
does) from ``diag(Q) = [1e-3, 0.1, 1e-3, 1]`` and writes

- ``docs/figures/tuning_response.png``: S7's lean and position with the start and tuned gains;
- ``docs/figures/tuning_cost.png``: the cost of each evaluation and the best so far.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from twmr import optimize, scenario, sim  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "figures"
POOR_Q = (1e-3, 0.1, 1e-3, 1.0)


def _short(tmp: Path) -> list[scenario.Scenario]:
    t1 = (
        (scenario.PRESET_DIR / "s1.toml")
        .read_text()
        .replace("duration_s = 10.0", "duration_s = 3.0")
    )
    t7 = (
        (scenario.PRESET_DIR / "s7.toml")
        .read_text()
        .replace("duration_s = 30.0", "duration_s = 4.0")
        .replace("time_s = 18.0", "time_s = 1.5")
    )
    (tmp / "s1short.toml").write_text(t1)
    (tmp / "s7short.toml").write_text(t7)
    return [scenario.load(tmp / "s1short.toml"), scenario.load(tmp / "s7short.toml")]


def main() -> None:
    """Run the tuning and write both figures."""
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as d:
        scs = _short(Path(d))
        start = optimize.start_gains(scs).with_values(
            dict(zip(("q_x", "q_xdot", "q_theta", "q_thetadot"), POOR_Q, strict=True))
        )
        costs: list[float] = []
        best: list[float] = []
        res = optimize.optimize(
            scs,
            start,
            mc_draws=20,
            seed=1,
            max_evaluations=60,
            progress=lambda _n, c, b: (costs.append(c.total), best.append(b.total)),
        )
        optimize.write_gains(res, Path(d) / "gains.toml")
        before = sim.run(scs[1].with_overrides([f"controller.gains={list(res.start_cost.gains)}"]))
        after = sim.run(optimize.apply_gains(scs[1], Path(d) / "gains.toml"))

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6.0, 4.0), sharex=True)
    for tr, label in ((before, "start (poor Q)"), (after, "tuned")):
        ax1.plot(tr.time, tr.theta, label=label, lw=1)
        ax2.plot(tr.time, tr.x - tr.x_ref[:, 0], label=label, lw=1)
    ax1.set_ylabel("lean theta [rad]")
    ax2.set_ylabel("x - x_ref [m]")
    ax2.set_xlabel("time [s]  (S7, 4 s, push at 1.5 s)")
    ax1.legend(loc="upper right", fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "tuning_response.png", dpi=80)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.0, 2.8))
    n = range(1, len(costs) + 1)
    shown = [c if math.isfinite(c) else float("nan") for c in costs]
    ax.semilogy(n, shown, ".", ms=4, label="evaluation")
    ax.semilogy(n, best, "-", lw=1.5, label="best so far")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("cost")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(OUT / "tuning_cost.png", dpi=80)
    plt.close(fig)
    print(
        f"cost {res.start_cost.total:.4g} -> {res.best_cost.total:.4g}, Monte Carlo "
        f"{res.best_cost.mc_balanced}/{res.best_cost.mc_draws}; wrote {OUT}/tuning_*.png"
    )


if __name__ == "__main__":
    main()
