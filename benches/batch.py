#!/usr/bin/env python3
"""Batch throughput: the Rust batch (SIMD lanes + rayon) against the numpy batch of the same
model (``run.py``'s ``NumpyBatch``), and its scaling over threads.

    python benches/batch.py [--quick] [--out-dir DIR]

Figures, all in this one process, samples of the Rust and numpy runs interleaved so that they
share the machine's load:

* robot-seconds per wall second of S1 (LQR, ideal sensors and torque, no Coulomb friction:
  the model ``NumpyBatch`` implements exactly) at 1 000 robots x 10 s and 10 000 robots x
  1 s (quick: 1 000 x 2 s and 10 000 x 0.2 s), initial tilt spread over [-0.2, 0.2] rad;
  Rust on one thread, numpy on one core (no BLAS calls). Both sides get the same input: one
  scenario and the robots' initial tilts as an array (numpy: ``NumpyBatch(cfg, x0)``; Rust:
  ``_core.simulate_batch_overrides`` of the scenario's JSON and the tilts as
  ``plant.initial_state[2]``), and both build their model from it inside the timing;
* the same batch given as one JSON text per robot (``_core.simulate_batch``: a 3 kB text to
  copy, parse and check per robot), and through the scalar path (every robot run alone,
  ``vectorise=False``);
* Rust at both sizes on 1 and on 2 threads (each call starts its own rayon pool): the
  scaling ratio. Beside it, for every run, the process's CPU time per sample and what the rest
  of the machine used meanwhile (``/proc/stat``'s busy time less this process's): on this
  shared 2-core VM the 2-thread figure means something only when the second core was free,
  and the table says when it was not. Then, per size, pairs of a 1- and a 2-thread run timed
  in quiet moments (``--quiet-pairs``, ``--quiet-wait-s``): the scaling when the second core
  was there to be had.

Medians and p99 (slow tail) over samples, ratios of medians. Writes ``batch_results.json``
and ``BATCH_RESULTS.md`` (in ``benches/`` or ``--out-dir``). Timing never fails the run.
"""

from __future__ import annotations

import os

# numpy's and scipy's OpenBLAS start a thread pool per library that spins after each BLAS
# call (the LQR design of the scenario makes some): those threads took 5-6 % of this process's
# samples and competed with the Rust pool for the second core. The numpy batch makes no BLAS
# call, so one BLAS thread changes none of its figures. Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))
from _stats import stats  # noqa: E402
from run import NumpyBatch, _fmt, _loadavg, _tilts, machine_info  # noqa: E402

#: What the Rust batch sets robot by robot: the initial tilt (``NumpyBatch``'s ``x0``).
KEYS = ["plant.initial_state[2]"]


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


def _cpu_ns() -> int:
    """CPU time of this process, every thread (the Rust pool's too) [ns]."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return round((r.ru_utime + r.ru_stime) * 1e9)


def _machine_ticks() -> tuple[int, int]:
    """``/proc/stat``'s busy (user, nice, system, irq, softirq) and steal time of all CPUs,
    in clock ticks (``(0, 0)`` where there is no ``/proc/stat``)."""
    try:
        f = Path("/proc/stat").read_text().splitlines()[0].split()
    except OSError:
        return (0, 0)
    v = [int(x) for x in f[1:9]]
    return (v[0] + v[1] + v[2] + v[5] + v[6], v[7])


def interleaved(fns: dict, samples: int) -> dict[str, dict[str, list[int]]]:
    """Per sample of each of ``fns`` (taking turns sample by sample): wall ns, this process's
    CPU ns, and the machine's busy and steal clock ticks over the sample."""
    out: dict[str, dict[str, list[int]]] = {
        k: {"wall_ns": [], "cpu_ns": [], "busy_ticks": [], "steal_ticks": []} for k in fns
    }
    for _ in range(samples):
        for k, fn in fns.items():
            b0, s0 = _machine_ticks()
            c0 = _cpu_ns()
            t0 = time.perf_counter_ns()
            fn()
            t1 = time.perf_counter_ns()
            c1 = _cpu_ns()
            b1, s1 = _machine_ticks()
            o = out[k]
            o["wall_ns"].append(t1 - t0)
            o["cpu_ns"].append(c1 - c0)
            o["busy_ticks"].append(b1 - b0)
            o["steal_ticks"].append(s1 - s0)
    return out


def machine_share(m: dict[str, list[int]]) -> dict[str, float]:
    """Over all samples of one run: this process's CPU per wall second (the cores it got),
    and the rest of the machine's (busy time less this process's CPU) and the hypervisor's
    steal per wall second [cores]. ``/proc/stat`` counts in clock ticks (10 ms): the sums
    over the samples are what is meaningful, not one sample's."""
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    wall = sum(m["wall_ns"]) * 1e-9
    own = sum(m["cpu_ns"]) * 1e-9
    busy = sum(m["busy_ticks"]) / hz
    steal = sum(m["steal_ticks"]) / hz
    return {
        "own_cores": own / wall,
        "others_cores": max(0.0, busy - own) / wall,
        "steal_cores": steal / wall,
        "cpu_s_per_sample": own / len(m["cpu_ns"]),
    }


def rates(work: float, ns: list[int]) -> dict:
    r = stats([work / (t * 1e-9) for t in ns])
    r["slow_tail_p99"] = r["p01"]
    return r


#: At most this much of a core used by the rest of the machine (and the hypervisor's steal)
#: over a sample pair counts as the second core being free. ``/proc/stat`` counts 10 ms
#: ticks: over a pair of about 0.5 s one tick is 0.02 of a core.
FREE_CORE = 0.05


def free_pairs(one: dict[str, list[int]], two: dict[str, list[int]]) -> dict:
    """The 1-thread / 2-thread ratio of each sample pair (the two runs took turns, so sample
    ``k`` of one and of the other are neighbours in time) during which the rest of the machine
    took at most ``FREE_CORE`` (busy less ours, plus steal, over the pair): the scaling when
    the second core was there to be had. ``/proc/stat`` counts 10 ms ticks, so a pair's share
    is good to about 0.05 of a core."""
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    ratios = []
    for k in range(len(one["wall_ns"])):
        wall = (one["wall_ns"][k] + two["wall_ns"][k]) * 1e-9
        own = (one["cpu_ns"][k] + two["cpu_ns"][k]) * 1e-9
        busy = (one["busy_ticks"][k] + two["busy_ticks"][k]) / hz
        steal = (one["steal_ticks"][k] + two["steal_ticks"][k]) / hz
        if (max(0.0, busy - own) + steal) / wall <= FREE_CORE:
            ratios.append(one["wall_ns"][k] / two["wall_ns"][k])
    return {
        "n_free": len(ratios),
        "n_pairs": len(one["wall_ns"]),
        "median_ratio": stats(ratios)["median"] if ratios else None,
        "ratios": ratios,
    }


def _others_cores(fn_or_sleep) -> tuple[float, float, int]:
    """Run ``fn_or_sleep()`` and return (wall s, the rest of the machine's cores meanwhile:
    busy less this process's CPU, plus steal, this process's CPU ns)."""
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    b0, s0 = _machine_ticks()
    c0 = _cpu_ns()
    t0 = time.perf_counter_ns()
    fn_or_sleep()
    t1 = time.perf_counter_ns()
    c1 = _cpu_ns()
    b1, s1 = _machine_ticks()
    wall = (t1 - t0) * 1e-9
    own = (c1 - c0) * 1e-9
    return wall, (max(0.0, (b1 - b0) / hz - own) + (s1 - s0) / hz) / wall, c1 - c0


def quiet_pairs(run_on: Callable[[int], object], want: int, max_wait_s: float) -> dict:
    """The 2-thread scaling when the second core is there: wait for a second in which the
    rest of the machine used at most half of ``FREE_CORE``, run once on 2 threads untimed (to
    wake both cores), then time one run on 1 thread and one on 2 (the order alternating), and
    keep the pair if the rest of the machine stayed at <= ``FREE_CORE`` over it; until
    ``want`` pairs are kept or ``max_wait_s`` has passed. The process sleeps while it waits,
    so it takes nothing from the others. ``run_on(threads)`` runs the batch."""
    end = time.monotonic() + max_wait_s
    kept: list[float] = []
    tried = 0
    t_start = time.monotonic()
    while len(kept) < want and time.monotonic() < end:
        _, others, _ = _others_cores(lambda: time.sleep(1.0))
        if others > FREE_CORE / 2:
            continue
        # a run on both cores first, untimed: after a second asleep the VM's second vCPU is
        # halted and its first run pays for the wake-up (1000 robots x 10 s timed straight
        # after the sleep gave 1.43x where the interleaved samples gave 1.93x)
        run_on(2)
        walls: dict[int, float] = {}
        busy = 0.0
        order = (1, 2) if tried % 2 == 0 else (2, 1)
        for threads in order:
            w, o, _ = _others_cores(lambda t=threads: run_on(t))
            walls[threads] = w
            busy += o * w
        tried += 1
        if busy / (walls[1] + walls[2]) <= FREE_CORE:
            kept.append(walls[1] / walls[2])
    return {
        "wanted": want,
        "kept": len(kept),
        "tried": tried,
        "waited_s": time.monotonic() - t_start,
        "median_ratio": stats(kept)["median"] if kept else None,
        "ratios": kept,
    }


def bench_size(
    cfg: dict, n: int, duration_s: float, samples: int, want_quiet: int, max_wait_s: float
) -> dict:
    from twmr import _core

    load_before = _loadavg()
    period = cfg["period_s"]
    ticks = round(duration_s / period)
    jsons = _scenarios(cfg, n, duration_s)
    base = json.dumps({**cfg, "duration_s": duration_s})
    tilts = np.ascontiguousarray(_tilts(n).reshape(n, 1))
    x0 = np.array([[0.0, 0.0, float(th), 0.0] for th in _tilts(n)])
    work = n * ticks * period

    def rust_run(threads: int, vectorise: bool = True) -> dict:
        return _core.simulate_batch_overrides(base, KEYS, tilts, threads, vectorise)

    # correctness first: the same final states (numpy differs by rounding only)
    rust = rust_run(1)
    assert bool(np.all(rust["vectorised"])), "S1 robots must take the vectorised lanes"
    # the per-robot JSON texts give the same rows, byte for byte
    from_json = _core.simulate_batch(jsons, 1)
    json_same = all(rust[k].tobytes() == from_json[k].tobytes() for k in from_json)
    assert json_same, "the override batch must equal the JSON batch"
    # a summary's final state is the state at the last tick, before that tick's plant step
    xn = _numpy_run(cfg, x0, ticks - 1)
    diff = float(np.max(np.abs(xn.T - rust["final_state"])))
    scalar = rust_run(1, False)
    same = bool(np.array_equal(scalar["final_state"], rust["final_state"]))
    ns = interleaved(
        {
            "rust_1_thread": lambda: rust_run(1),
            "rust_2_threads": lambda: rust_run(2),
            "rust_json_1_thread": lambda: _core.simulate_batch(jsons, 1),
            "rust_scalar_1_thread": lambda: rust_run(1, False),
            "numpy": lambda: _numpy_run(cfg, x0, ticks),
        },
        samples,
    )
    quiet = quiet_pairs(rust_run, want_quiet, max_wait_s)
    r = {k: rates(work, v["wall_ns"]) for k, v in ns.items()}
    med = {k: v["median"] for k, v in r.items()}
    share = {k: machine_share(v) for k, v in ns.items()}
    one, two = share["rust_1_thread"], share["rust_2_threads"]
    # the second core was free when the rest of the machine (and the hypervisor) took at
    # most a fifth of a core during both runs' samples
    free = max(one["others_cores"], two["others_cores"]) + max(
        one["steal_cores"], two["steal_cores"]
    )
    pairs = free_pairs(ns["rust_1_thread"], ns["rust_2_threads"])
    return {
        "robots": n,
        "simulated_s": ticks * period,
        "robot_seconds": work,
        "samples": samples,
        "loadavg_before": (load_before or "?").split()[0],
        "loadavg_after": (_loadavg() or "?").split()[0],
        "robot_s_per_s": r,
        "samples_raw": ns,
        "machine_share": share,
        "ratio_rust_over_numpy": med["rust_1_thread"] / med["numpy"],
        "ratio_rust_json_over_numpy": med["rust_json_1_thread"] / med["numpy"],
        "json_path_bit_identical": json_same,
        "ratio_2_threads_over_1": med["rust_2_threads"] / med["rust_1_thread"],
        "cpu_ratio_2_threads_over_1": two["cpu_s_per_sample"] / one["cpu_s_per_sample"],
        "others_cores_during_thread_runs": free,
        "scaling_meaningful": free <= FREE_CORE,
        "scaling_free_pairs": pairs,
        "scaling_quiet_pairs": quiet,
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
    ap.add_argument(
        "--quiet-pairs",
        type=int,
        default=7,
        help="1-/2-thread pairs to time in quiet moments of the machine, per size (default 7)",
    )
    ap.add_argument(
        "--quiet-wait-s",
        type=float,
        default=90.0,
        help="the longest wait for them, per size [s] (default 90)",
    )
    args = ap.parse_args(argv)
    from twmr import scenario

    cfg = scenario.load("s1").config
    res: dict = {"quick": args.quick, "machine": machine_info(), "scenario": "S1"}
    sizes = (
        [(1000, 2.0, 3), (10_000, 0.2, 3)] if args.quick else [(1000, 10.0, 7), (10_000, 1.0, 7)]
    )
    want, wait = (2, 20.0) if args.quick else (args.quiet_pairs, args.quiet_wait_s)
    res["sizes"] = []
    for n, dur, samples in sizes:
        print(f"batch: {n} robots x {dur:g} s ...", flush=True)
        res["sizes"].append(bench_size(cfg, n, dur, samples, want, wait))
    res["machine"]["loadavg_at_end"] = _loadavg()
    lines = [
        "| figure | median | p99 (slow tail) | target | vs target | note |",
        "|---|---:|---:|---|---|---|",
    ]

    def row(name, med, tail, unit, target=None, note="", verdict=None):
        if verdict is None:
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
            ("rust_json_1_thread", "Rust batch, a JSON text per robot, 1 thread"),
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
            f"final states agree to {s['max_abs_diff_final_state_numpy_vs_rust']:.1e}; "
            "Rust given the scenario once and the tilts as an array, as numpy is",
        )
        row(
            f"ratio: Rust batch, a JSON text per robot / numpy ({tag})",
            s["ratio_rust_json_over_numpy"],
            None,
            "x",
            3.0,
            "`simulate_batch`: each robot's 3 kB scenario copied, parsed and checked; rows "
            f"byte-identical to the batch above: {s['json_path_bit_identical']}",
        )
        sh = s["machine_share"]
        fp = s["scaling_free_pairs"]
        if s["scaling_meaningful"]:
            note = "the second core was free"
        else:
            note = (
                f"**not meaningful**: the rest of the machine used "
                f"{s['others_cores_during_thread_runs']:.2f} cores meanwhile"
            )
        note += (
            f"; this process got {sh['rust_2_threads']['own_cores']:.2f} cores on 2 threads; "
            f"CPU time 2 threads / 1 thread {s['cpu_ratio_2_threads_over_1']:.2f}; "
            f"loadavg `{s['loadavg_before']}` -> `{s['loadavg_after']}`"
        )
        row(
            f"ratio: 2 threads / 1 thread ({tag})",
            s["ratio_2_threads_over_1"],
            None,
            "x",
            1.8,
            note,
            None if s["scaling_meaningful"] else "n/a (busy)",
        )
        qp = s["scaling_quiet_pairs"]
        q_enough = qp["kept"] >= 3
        row(
            f"ratio: 2 threads / 1 thread, pairs timed in quiet moments ({tag})",
            qp["median_ratio"],
            None,
            "x",
            1.8 if q_enough else None,
            f"{qp['kept']} pairs kept of {qp['tried']} timed in {qp['waited_s']:.0f} s: each "
            f"after 1 s with the rest of the machine at <= {FREE_CORE / 2} of a core, kept if "
            f"it stayed at <= {FREE_CORE} over the pair"
            + ("" if q_enough else "; fewer than 3: no verdict"),
        )
        enough = fp["n_free"] >= 3
        row(
            f"ratio: 2 threads / 1 thread, sample pairs with the second core free ({tag})",
            fp["median_ratio"],
            None,
            "x",
            1.8 if enough else None,
            f"{fp['n_free']} of {fp['n_pairs']} pairs had the rest of the machine at <= "
            f"{FREE_CORE} of a core" + ("" if enough else "; fewer than 3: no verdict"),
        )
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
        "Samples of the five runs interleaved; medians, p99 = slow tail; ratios of medians in "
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
