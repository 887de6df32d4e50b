#!/usr/bin/env python3
"""Dask overhead per Monte Carlo draw on a local cluster.

    python benches/dask_overhead.py [--quick] [--out-dir DIR]

One sweep (S1 for 2 s, LQR and ISMC, +-30 % body mass and CoM height) run three ways in this
run, samples interleaved: in this process (``InlineExecutor``), on a local process pool of 2
(``ProcessPoolExecutor``), and on a ``distributed.LocalCluster`` of 2 worker processes
(``Client.get_executor()``), each with the same cut into tasks. The overhead per draw is
``(wall time on Dask - wall time inline) / draws``, and the same for the pool; with 2 workers
on 2 cores the parallel speed-up partly hides it, so the figure is also given for the tasks
themselves (``1 worker``-equivalent: the Dask time x workers - inline time). Results must be
bit-identical on all three (checked). Writes ``dask_results.json`` and ``DASK_RESULTS.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _stats import stats  # noqa: E402
from run import _fmt, _loadavg, machine_info  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out-dir", type=Path, default=HERE)
    args = ap.parse_args(argv)
    import distributed
    from twmr import montecarlo
    from twmr.executors import InlineExecutor, local_pool

    draws, samples, per_task = (64, 3, 8) if args.quick else (256, 7, 16)
    kw = dict(
        draws=draws,
        seed=1,
        vary=["body_mass=30%", "com_height=30%"],
        controllers=["lqr", "ismc"],
        overrides=["duration_s=2.0"],
        draws_per_task=per_task,
        progress=False,
    )
    res: dict = {"quick": args.quick, "machine": machine_info(), "draws": draws}
    times: dict[str, list[int]] = {"inline": [], "process_pool_2": [], "dask_local_2": []}
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
        local_pool(2) as pool,
    ):
        executors = {
            "inline": InlineExecutor(),
            "process_pool_2": pool,
            "dask_local_2": client.get_executor(),
        }
        ref = None
        for name, ex in executors.items():  # warm-up (imports in the workers), and the check
            out = montecarlo.run("s1", executor=ex, **kw)  # type: ignore[arg-type]
            key = [out.columns[c]["max_abs_theta"].tobytes() for c in out.controllers]
            ref = key if ref is None else ref
            res[f"{name}_bit_identical"] = key == ref
        for _ in range(samples):
            for name, ex in executors.items():
                t0 = time.perf_counter_ns()
                montecarlo.run("s1", executor=ex, **kw)  # type: ignore[arg-type]
                times[name].append(time.perf_counter_ns() - t0)
    res["machine"]["loadavg_at_end"] = _loadavg()
    res["wall_ms"] = {k: stats([t / 1e6 for t in v]) for k, v in times.items()}
    med = {k: v["median"] for k, v in res["wall_ms"].items()}
    res["overhead_us_per_draw"] = {
        "process_pool_2": 1e3 * (med["process_pool_2"] - med["inline"]) / draws,
        "dask_local_2": 1e3 * (med["dask_local_2"] - med["inline"]) / draws,
        "dask_local_2_busy": 1e3 * (2 * med["dask_local_2"] - med["inline"]) / draws,
        "dask_over_pool": 1e3 * (med["dask_local_2"] - med["process_pool_2"]) / draws,
    }
    o = res["overhead_us_per_draw"]
    lines = [
        "| figure | median | p99 | note |",
        "|---|---:|---:|---|",
    ]
    for k, label in (
        ("inline", "sweep in this process"),
        ("process_pool_2", "sweep on a process pool of 2"),
        ("dask_local_2", "sweep on a Dask LocalCluster of 2 processes"),
    ):
        w = res["wall_ms"][k]
        lines.append(
            f"| {label} ({draws} draws x 2 controllers, {per_task} draws/task) | "
            f"{_fmt(w['median'], ' ms')} | {_fmt(w['p99'], ' ms')} | "
            f"bit-identical: {res[k + '_bit_identical']} |"
        )
    lines += [
        f"| Dask wall overhead per draw (vs in-process) | {_fmt(o['dask_local_2'], ' us')} | | "
        "may be negative: the 2 workers run tasks in parallel |",
        f"| Dask busy overhead per draw (2 x wall - in-process) | "
        f"{_fmt(o['dask_local_2_busy'], ' us')} | | worker time spent on anything but the draws |",
        f"| Dask over the local process pool, per draw | {_fmt(o['dask_over_pool'], ' us')} | | |",
    ]
    m = res["machine"]
    header = (
        f"# twmr Dask overhead{' (quick)' if args.quick else ''}\n\n"
        f"{m['timestamp_utc']} - {m['cpu_model']}, {m['logical_cpus']} logical CPUs - "
        f"loadavg start `{m['loadavg_at_start']}`, end `{m['loadavg_at_end']}`\n\n"
        f"{samples} samples of each, interleaved; medians and p99. Regenerate with "
        f"`python benches/dask_overhead.py{' --quick' if args.quick else ''}`.\n\n"
    )
    table = "\n".join(lines)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "dask_results.json").write_text(json.dumps(res, indent=2) + "\n")
    (args.out_dir / "DASK_RESULTS.md").write_text(header + table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
