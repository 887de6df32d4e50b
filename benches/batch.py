#!/usr/bin/env python3
"""Batch throughput: the Rust batch (``_core.simulate_batch``, SIMD lanes + rayon) against the
numpy batch of the same model (``run.py``'s ``NumpyBatch``), and its scaling over threads.

    python benches/batch.py [--quick] [--out-dir DIR]

Figures, all in this one process, samples of the Rust and numpy runs interleaved so that they
share the machine's load:

* robot-seconds per wall second of S1 (LQR, ideal sensors and torque, no Coulomb friction:
  the model ``NumpyBatch`` implements exactly) at 1 000 robots x 10 s and 10 000 robots x
  1 s (quick: 1 000 x 2 s and 10 000 x 0.2 s), initial tilt spread over [-0.2, 0.2] rad;
  Rust on one thread, numpy on one core (no BLAS calls);
* the same batch through the scalar path (every robot run alone, ``vectorise=False``);
* Rust at 10 000 robots on 1 and on 2 threads: the scaling ratio.

Medians and p99 (slow tail) over samples, ratios of medians. Writes ``batch_results.json``
and ``BATCH_RESULTS.md`` (in ``benches/`` or ``--out-dir``). Timing never fails the run.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))
from _stats import stats  # noqa: E402
from run import NumpyBatch, _fmt, _loadavg, _tilts, machine_info  # noqa: E402


def _scenarios(cfg: dict, n: int, duration_s: float) -> list[str]:
    out = []
    for th in _tilts(n):
        c = copy.deepcopy(cfg)
        c["duration_s"] = duration_s
        c["plant"]["initial_state"][2] = float(th)
        out.append(json.dumps(c))
    return out


def _numpy_run(cfg: dict, x0: np.ndarray, ticks: int) -> np.ndarray:
    nb = NumpyBatch(cfg, x0)
    for _ in range(ticks):
        nb.tick()
    return nb.X


def interleaved(fns: dict, samples: int) -> dict[str, list[int]]:
    """Wall ns of each of ``fns`` per sample, the functions taking turns sample by sample."""
    out: dict[str, list[int]] = {k: [] for k in fns}
    for _ in range(samples):
        for k, fn in fns.items():
            t0 = time.perf_counter_ns()
            fn()
            out[k].append(time.perf_counter_ns() - t0)
    return out


def rates(work: float, ns: list[int]) -> dict:
    r = stats([work / (t * 1e-9) for t in ns])
    r["slow_tail_p99"] = r["p01"]
    return r


def bench_size(cfg: dict, n: int, duration_s: float, samples: int) -> dict:
    from twmr import _core

    period = cfg["period_s"]
    ticks = round(duration_s / period)
    jsons = _scenarios(cfg, n, duration_s)
    x0 = np.array([[0.0, 0.0, float(th), 0.0] for th in _tilts(n)])
    work = n * ticks * period
    # correctness first: the same final states (numpy differs by rounding only)
    rust = _core.simulate_batch(jsons, 1)
    assert bool(np.all(rust["vectorised"])), "S1 robots must take the vectorised lanes"
    # a summary's final state is the state at the last tick, before that tick's plant step
    xn = _numpy_run(cfg, x0, ticks - 1)
    diff = float(np.max(np.abs(xn.T - rust["final_state"])))
    scalar = _core.simulate_batch(jsons, 1, False)
    same = bool(np.array_equal(scalar["final_state"], rust["final_state"]))
    ns = interleaved(
        {
            "rust_1_thread": lambda: _core.simulate_batch(jsons, 1),
            "rust_2_threads": lambda: _core.simulate_batch(jsons, 2),
            "rust_scalar_1_thread": lambda: _core.simulate_batch(jsons, 1, False),
            "numpy": lambda: _numpy_run(cfg, x0, ticks),
        },
        samples,
    )
    r = {k: rates(work, v) for k, v in ns.items()}
    med = {k: v["median"] for k, v in r.items()}
    return {
        "robots": n,
        "simulated_s": ticks * period,
        "robot_seconds": work,
        "samples": samples,
        "robot_s_per_s": r,
        "ratio_rust_over_numpy": med["rust_1_thread"] / med["numpy"],
        "ratio_2_threads_over_1": med["rust_2_threads"] / med["rust_1_thread"],
        "ratio_vectorised_over_scalar": med["rust_1_thread"] / med["rust_scalar_1_thread"],
        "max_abs_diff_final_state_numpy_vs_rust": diff,
        "scalar_path_bit_identical": same,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="short horizons, fewer samples")
    ap.add_argument("--out-dir", type=Path, default=HERE)
    args = ap.parse_args(argv)
    from twmr import scenario

    cfg = scenario.load("s1").config
    res: dict = {"quick": args.quick, "machine": machine_info(), "scenario": "S1"}
    sizes = (
        [(1000, 2.0, 3), (10_000, 0.2, 3)] if args.quick else [(1000, 10.0, 5), (10_000, 1.0, 5)]
    )
    res["sizes"] = []
    for n, dur, samples in sizes:
        print(f"batch: {n} robots x {dur:g} s ...", flush=True)
        res["sizes"].append(bench_size(cfg, n, dur, samples))
    res["machine"]["loadavg_at_end"] = _loadavg()
    lines = [
        "| figure | median | p99 (slow tail) | target | vs target | note |",
        "|---|---:|---:|---|---|---|",
    ]

    def row(name, med, tail, unit, target=None, note=""):
        verdict = "" if target is None else ("PASS" if med >= target else "FAIL")
        tgt = "" if target is None else f">= {_fmt(target, unit)}"
        lines.append(
            f"| {name} | {_fmt(med, unit)} | {_fmt(tail, unit)} | {tgt} | {verdict} | {note} |"
        )

    for s in res["sizes"]:
        r = s["robot_s_per_s"]
        tag = f"{s['robots']} robots x {s['simulated_s']:g} s"
        for k, label in (
            ("rust_1_thread", "Rust batch, 1 thread"),
            ("rust_2_threads", "Rust batch, 2 threads"),
            ("rust_scalar_1_thread", "Rust, every robot alone, 1 thread"),
            ("numpy", "numpy batch, 1 core"),
        ):
            row(f"{label} ({tag})", r[k]["median"], r[k]["slow_tail_p99"], " robot-s/s")
        row(
            f"ratio: Rust batch / numpy ({tag})",
            s["ratio_rust_over_numpy"],
            None,
            "x",
            3.0,
            f"final states agree to {s['max_abs_diff_final_state_numpy_vs_rust']:.1e}",
        )
        row(f"ratio: 2 threads / 1 thread ({tag})", s["ratio_2_threads_over_1"], None, "x", 1.8)
        row(
            f"ratio: lanes / every robot alone ({tag})",
            s["ratio_vectorised_over_scalar"],
            None,
            "x",
            note="bit-identical: " + str(s["scalar_path_bit_identical"]),
        )
    m = res["machine"]
    header = (
        f"# twmr batch benchmark{' (quick)' if args.quick else ''}\n\n"
        f"{m['timestamp_utc']} - {m['cpu_model']}, {m['logical_cpus']} logical CPUs - "
        f"numpy {m['numpy']} - git {str(m['git_head'])[:12]} - loadavg start "
        f"`{m['loadavg_at_start']}`, end `{m['loadavg_at_end']}`\n\n"
        "Samples of the four runs interleaved; medians, p99 = slow tail; ratios of medians in "
        "this run. PASS/FAIL is informational. Regenerate with "
        f"`python benches/batch.py{' --quick' if args.quick else ''}`.\n\n"
    )
    table = "\n".join(lines)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "batch_results.json").write_text(json.dumps(res, indent=2) + "\n")
    (args.out_dir / "BATCH_RESULTS.md").write_text(header + table + "\n")
    print()
    print(table)
    print(f"\nwrote {args.out_dir / 'batch_results.json'} and {args.out_dir / 'BATCH_RESULTS.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
