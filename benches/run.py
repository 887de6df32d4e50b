#!/usr/bin/env python3
"""twmr benchmark suite: the one command.

    python benches/run.py [--quick] [--jobs N] [--no-rust] [--out-dir DIR]

Builds and runs the Rust bench (``crates/ismc-bench``), then measures in this one
Python process: the pure-Python oracle step (``tests/oracle/sil_oracle.py``), the Python ->
Rust ``Controller.step`` call, the SIL real-time factor of ``_core.simulate``, of the oracle's
closed loop and of scipy ``solve_ivp`` stepped per tick, and the batch throughput of
``_core.simulate_batch`` against a numpy-vectorised batch of the same model.

Every figure is a set of samples (each sample many repetitions) timed with
``time.perf_counter_ns``; we report the median and the p99 (for rates: the slow tail,
i.e. the p99 of the time per unit of work). Ratios are of medians measured in this run.
Each figure is compared with its target from the issue and marked PASS / FAIL, for
information only: timing never fails the run (exit status 0 unless something crashes).

Writes ``benches/results.json`` and ``benches/RESULTS.md`` (or ``--out-dir``).
See ``benches/README.md``.
"""

from __future__ import annotations

import os

# One BLAS thread: numpy's and scipy's OpenBLAS pools otherwise spin after each BLAS call (the
# scenarios' LQR design) and take a core from the figures measured after it; nothing timed
# here calls BLAS. Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import datetime as _dt  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
# the SIL oracle is test code, not part of the twmr package: tests/oracle/sil_oracle.py
sys.path.insert(0, str(ROOT / "tests"))
from _stats import stats  # noqa: E402

BENCH_CRATE = ROOT / "crates" / "ismc-bench"

# ------------------------------------------------------------------------------------
# statistics


def timed(fn, samples: int, warmup: int = 1) -> list[int]:
    """Wall ns of ``fn()`` over ``samples`` calls (after ``warmup`` untimed calls), GC off."""
    for _ in range(warmup):
        fn()
    out = []
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(samples):
            t0 = time.perf_counter_ns()
            fn()
            out.append(time.perf_counter_ns() - t0)
    finally:
        if gc_was:
            gc.enable()
    return out


def rate_stats(work: float, ns: list[int]) -> dict:
    """Rates ``work / seconds``; ``p99`` here is the slow tail (p99 of the time)."""
    r = stats([work / (t * 1e-9) for t in ns])
    r["slow_tail_p99"] = r["p01"]
    return r


# ------------------------------------------------------------------------------------
# machine


def _loadavg() -> str | None:
    """/proc/loadavg: other jobs on the 2 shared cores skew every figure."""
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return None


def machine_info() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {
        "cpu_model": cpu,
        "logical_cpus": os.cpu_count(),
        "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
        "numpy": np.__version__,
        "timestamp_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "loadavg_at_start": _loadavg(),
    }
    try:
        import scipy

        info["scipy"] = scipy.__version__
    except ImportError:
        info["scipy"] = None
    for cmd, key in (
        (["rustc", "--version"], "rustc"),
        (["git", "-C", str(ROOT), "rev-parse", "HEAD"], "git_head"),
    ):
        try:
            info[key] = subprocess.run(
                cmd, capture_output=True, text=True, check=True
            ).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            info[key] = None
    return info


# ------------------------------------------------------------------------------------
# Rust bench


def run_rust(scenario_json: str, quick: bool, jobs: int | None) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="twmr-bench-"))
    sc_path = tmp / "scenario.json"
    out_path = tmp / "rust.json"
    sc_path.write_text(scenario_json)
    cmd = ["cargo", "run", "--release", "--quiet"]
    if jobs:
        cmd += ["-j", str(jobs)]
    cmd += ["-p", "ismc-bench"]
    how = "workspace member (-p ismc-bench)"
    cmd += ["--", "--scenario", str(sc_path), "--out", str(out_path)]
    if quick:
        cmd.append("--quick")
    print(f"$ {' '.join(cmd)}    # {how}", flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True)
    res = json.loads(out_path.read_text())
    res["build_and_run_s"] = time.perf_counter() - t0
    res["built_as"] = how
    shutil.rmtree(tmp, ignore_errors=True)
    return res


# ------------------------------------------------------------------------------------
# Python-side figures


def ismc_default() -> dict:
    """``ismc_core::ControllerConfig::default()``, read from the core: the configuration the
    Rust step bench uses."""
    from twmr import defaults

    return defaults.section("controller")


def _states(n: int) -> list[tuple[float, float, float, float]]:
    """``n`` distinct states (as in the Rust bench: they change every call)."""
    return [(0.01 + i * 1e-9, -0.02 - i * 1e-9, 0.05 - i * 1e-9, 0.1 + i * 1e-9) for i in range(n)]


def bench_steps(quick: bool) -> dict:
    from oracle import sil_oracle
    from twmr import _core, design

    model = design.RobotModel()
    c = ismc_default()
    ref = sil_oracle.OracleController.from_model(
        model,
        0.001,
        c["gains"],
        c["s"],
        mode="ismc",
        rho0=c["rho"]["rho0"],
        rho_x2=c["rho"]["rho_x2"],
        rho_x4=c["rho"]["rho_x4"],
        switching="sign",
        eps=c["eps"],
    )
    model_json = json.dumps({f: getattr(model, f) for f in model.field_names()})
    rust = _core.Controller(json.dumps(c), model_json, 0.001)

    # agreement check (the oracle agrees with Rust to 1e-12)
    chk = _states(1000)
    zero = (0.0, 0.0, 0.0, 0.0)
    max_diff = 0.0
    for x in chk:
        a = ref.step(x, zero, 0.0)
        b = rust.step(x, zero, 0.0)
        max_diff = max(max_diff, max(abs(p - q) for p, q in zip(a, b, strict=True)))

    n_ref, s_ref = (5_000, 15) if quick else (20_000, 50)
    n_py, s_py = (20_000, 15) if quick else (100_000, 50)
    xs_ref = _states(n_ref)
    xs_py = _states(n_py)

    def ref_loop():
        step = ref.step
        for x in xs_ref:
            step(x, zero, 0.0)

    def rust_loop():
        step = rust.step
        for x in xs_py:
            step(x, zero, 0.0)

    def empty_ref():
        for _x in xs_ref:
            pass

    def empty_py():
        for _x in xs_py:
            pass

    ref_ns = [t / n_ref for t in timed(ref_loop, s_ref)]
    ref_loop_ns = [t / n_ref for t in timed(empty_ref, s_ref)]
    py_ns = [t / n_py for t in timed(rust_loop, s_py)]
    py_loop_ns = [t / n_py for t in timed(empty_py, s_py)]
    loop_ref = stats(ref_loop_ns)["median"]
    loop_py = stats(py_loop_ns)["median"]
    return {
        "config": c,
        "max_abs_diff_ref_vs_rust": max_diff,
        "python_ref_step_ns_raw": stats(ref_ns),
        "python_ref_step_ns": stats([t - loop_ref for t in ref_ns]),
        "binding_step_ns_raw": stats(py_ns),
        "binding_step_ns": stats([t - loop_py for t in py_ns]),
        "for_loop_overhead_ns": stats(py_loop_ns),
        "calls_per_sample": {"python_ref": n_ref, "binding": n_py},
    }


def _ref_objects(cfg: dict):
    from oracle import sil_oracle

    return sil_oracle.OracleController.from_config(cfg), sil_oracle.PlantParams.from_config(cfg)


def bench_sil(sc, quick: bool) -> dict:
    from oracle import sil_oracle
    from scipy.integrate import solve_ivp
    from twmr import _core, sim

    cfg = sc.config
    js = sc.to_json()
    period = cfg["period_s"]
    substeps = cfg["substeps"]
    x0 = list(cfg["plant"]["initial_state"])
    duration = cfg["duration_s"]
    n_ticks = round(duration / period)
    sim_s = n_ticks * period

    # (i) whole scenario in Rust, called from Python (JSON parse + run + numpy arrays)
    n_core = 10 if quick else 40
    core_ns = timed(lambda: _core.simulate(js), n_core)
    trace = _core.simulate(js)
    states = np.asarray(trace["states"])
    # end to end: sim.run("s1") = load the TOML, design (LQR), resolve, run, wrap
    n_e2e = 3 if quick else 10
    e2e_ns = timed(lambda: sim.run(sc.name.lower()), n_e2e)

    # (ii) pure-Python oracle closed loop (ideal sensors, ideal torque)
    ref_horizon = 0.5 if quick else 2.0
    n_ref_ticks = round(ref_horizon / period)
    n_ref = 3 if quick else 7
    ctrl, plant = _ref_objects(cfg)
    ref_out = {}

    def ref_run():
        ctrl.reset()
        ref_out["r"] = sil_oracle.simulate_closed_loop(
            ctrl, plant, x0, period, substeps, n_ref_ticks
        )

    ref_ns = timed(ref_run, n_ref, warmup=0)
    ref_final = np.asarray(ref_out["r"]["final_state"])
    ref_diff = float(np.max(np.abs(ref_final - states[n_ref_ticks])))

    # (iii) scipy solve_ivp stepped per tick, u held over the tick
    ivp_horizon = 0.1 if quick else 0.5
    n_ivp_ticks = round(ivp_horizon / period)
    n_ivp = 2 if quick else 5
    rhs = sil_oracle.rhs
    ivp_out = {}

    def ivp_run():
        ctrl.reset()
        y = list(x0)
        zero = (0.0, 0.0, 0.0, 0.0)
        for k in range(n_ivp_ticks):
            u = ctrl.step(y, zero, 0.0)[0]
            t = k * period
            sol = solve_ivp(
                lambda _t, yy, u=u: rhs(yy, u, 0.0, plant),
                (t, t + period),
                y,
                method="RK45",
                rtol=1e-8,
            )
            y = sol.y[:, -1]
        ivp_out["y"] = np.asarray(y)

    ivp_ns = timed(ivp_run, n_ivp, warmup=0)
    ivp_diff = float(np.max(np.abs(ivp_out["y"] - states[n_ivp_ticks])))

    return {
        "scenario": cfg["name"],
        "simulated_s": sim_s,
        "core_simulate_rtf": rate_stats(sim_s, core_ns),
        "sim_run_end_to_end_rtf": rate_stats(sim_s, e2e_ns),
        "python_ref_horizon_s": n_ref_ticks * period,
        "python_ref_rtf": rate_stats(n_ref_ticks * period, ref_ns),
        "python_ref_max_abs_diff_vs_rust": ref_diff,
        "solve_ivp_horizon_s": n_ivp_ticks * period,
        "solve_ivp_rtf": rate_stats(n_ivp_ticks * period, ivp_ns),
        "solve_ivp_max_abs_diff_vs_rust": ivp_diff,
    }


class NumpyBatch:
    """N robots of the same model as (4, N) arrays (rows x, xd, th, thd): the LQR+ISMC step
    and classical RK4 of the oracle's rhs without the Coulomb (and push) terms, written to be
    as fast as numpy allows (zero coefficients dropped, one op per term, no BLAS calls so
    it stays on one core)."""

    def __init__(self, cfg: dict, x0: np.ndarray):
        from twmr import design

        cc = cfg["controller"]
        pl = cfg["plant"]
        pp = pl["params"]
        fr = pl["friction"]
        self.k = [float(v) for v in cc["gains"]]
        self.s = [float(v) for v in cc["s"]]
        self.ismc = cc["mode"] == "ismc"
        self.rho = cc["rho"]
        model = design.RobotModel(**cfg["model"])
        a0, g0 = design.linearize(model)
        phi, gamma = design.discretize(a0, g0, cfg["period_s"])
        self.p = [
            float(sum(self.s[i] * (phi[i, j] - (i == j)) for i in range(4))) for j in range(4)
        ]
        self.q = float(sum(self.s[i] * gamma[i] for i in range(4)))
        self.sg = float(np.sign(sum(self.s[i] * g0[i] for i in range(4))))
        r = pp["wheel_radius_m"]
        self.r = r
        self.a = pp["wheel_mass_kg"] + pp["body_mass_kg"] + pp["wheel_inertia_kgm2"] / (r * r)
        self.b = pp["body_mass_kg"] * pp["com_height_m"]
        self.c = pp["body_inertia_kgm2"] + pp["body_mass_kg"] * pp["com_height_m"] ** 2
        self.g = pp["gravity_mps2"]
        self.phi = pl["slope_rad"]
        self.msgs = (pp["wheel_mass_kg"] + pp["body_mass_kg"]) * self.g * math.sin(self.phi)
        self.cjv = fr["joint_viscous_nms_per_rad"]
        self.cgv = fr["ground_viscous_ns_per_m"]
        self.period = cfg["period_s"]
        self.substeps = cfg["substeps"]
        self.X = np.array(x0, dtype=float).T.copy()  # (4, N)
        self.X_init = self.X.copy()
        self.integral = np.zeros(self.X.shape[1])

    def control(self, X: np.ndarray) -> np.ndarray:
        k, s, p = self.k, self.s, self.p
        x, xd, th, thd = X
        # S1 holds x_ref = 0 and gamma_c = 0
        u0 = -(k[0] * x + k[1] * xd + k[2] * th + k[3] * thd)
        if self.ismc:
            Xi = self.X_init
            sigma = sum(s[i] * (X[i] - Xi[i]) for i in range(4) if s[i] != 0.0) - self.integral
            rho = (
                self.rho["rho0"]
                + self.rho["rho_x2"] * np.abs(xd)
                + self.rho["rho_x4"] * np.abs(thd)
            )
            u = u0 - rho * np.sign(self.sg * sigma)
        else:
            u = u0
        self.integral += p[0] * x + p[1] * xd + p[2] * th + p[3] * thd + self.q * u0
        return u

    def rhs(self, X: np.ndarray, u: np.ndarray) -> tuple:
        _, xd, th, thd = X
        b, a, c = self.b, self.a, self.c
        if self.phi == 0.0:
            sn = np.sin(th)
            co = np.cos(th)
            sn0 = sn
        else:
            sn = np.sin(th + self.phi)
            co = np.cos(th + self.phi)
            sn0 = np.sin(th)
        bco = b * co
        tau_v = u + self.cjv * thd if self.cjv else u
        h1 = (b * sn) * (thd * thd) + tau_v / self.r
        if self.msgs:
            h1 -= self.msgs
        if self.cgv:
            h1 -= self.cgv * xd
        h2 = (b * self.g) * sn0 - tau_v
        inv_det = 1.0 / (a * c - bco * bco)
        xdd = (c * h1 - bco * h2) * inv_det
        thdd = (a * h2 - bco * h1) * inv_det
        return xd, xdd, thd, thdd

    def tick(self) -> None:
        u = self.control(self.X)
        h = self.period / self.substeps
        for _ in range(self.substeps):
            Y = self.X
            k1 = self.rhs(Y, u)
            k2 = self.rhs(np.array([Y[i] + (0.5 * h) * k1[i] for i in range(4)]), u)
            k3 = self.rhs(np.array([Y[i] + (0.5 * h) * k2[i] for i in range(4)]), u)
            k4 = self.rhs(np.array([Y[i] + h * k3[i] for i in range(4)]), u)
            self.X = np.array(
                [Y[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(4)]
            )


def _tilts(n: int) -> np.ndarray:
    return np.linspace(-0.2, 0.2, n) if n > 1 else np.array([0.0])


def bench_batch(sc, quick: bool) -> dict:
    from twmr import _core

    cfg = sc.config
    period = cfg["period_s"]
    n_robots = 200 if quick else 1000
    duration = cfg["duration_s"]
    n_ticks = round(duration / period)
    robot_s = n_robots * n_ticks * period
    tilts = _tilts(n_robots)
    jsons = []
    x0s = []
    for th in tilts:
        c = copy.deepcopy(cfg)
        c["plant"]["initial_state"][2] = float(th)
        x0s.append(c["plant"]["initial_state"])
        jsons.append(json.dumps(c))
    n_core = 1 if quick else 3
    core_ns = timed(lambda: _core.simulate_batch(jsons), n_core, warmup=0)
    out = _core.simulate_batch(jsons)
    rust_final = np.asarray(out["final_state"])
    fallen = int(np.count_nonzero(np.asarray(out["fallen"]) | (np.asarray(out["faults"]) != 0)))

    # numpy, same batch (N robots x full duration)
    def numpy_run(x0, ticks, keep=None):
        nb = NumpyBatch(cfg, np.asarray(x0))
        for _ in range(ticks):
            nb.tick()
        if keep is not None:
            keep["X"] = nb.X

    keep = {}
    n_np = 1 if quick else 2
    np_ticks = round((1.0 if quick else duration) / period)
    np_ns = timed(lambda: numpy_run(x0s, np_ticks, keep), n_np, warmup=0)
    np_robot_s = n_robots * np_ticks * period
    np_diff = float(np.max(np.abs(keep["X"].T - rust_final))) if np_ticks == n_ticks else None

    # numpy at 10 000 robots (its sweet spot; the field-notes anchor), shorter horizon
    n_big = 10_000
    big_ticks = round((0.1 if quick else 1.0) / period)
    x0_big = [[0.0, 0.0, float(th), 0.0] for th in _tilts(n_big)]
    big_ns = timed(lambda: numpy_run(x0_big, big_ticks), 1 if quick else 2, warmup=0)
    big_robot_s = n_big * big_ticks * period

    return {
        "robots": n_robots,
        "robot_seconds": robot_s,
        "threads": 1,
        "core_simulate_batch_robot_s_per_s": rate_stats(robot_s, core_ns),
        "fallen_or_faulted": fallen,
        "numpy_same_batch": {
            "robots": n_robots,
            "simulated_s": np_ticks * period,
            "robot_s_per_s": rate_stats(np_robot_s, np_ns),
            "max_abs_diff_final_state_vs_rust": np_diff,
        },
        "numpy_10000": {
            "robots": n_big,
            "simulated_s": big_ticks * period,
            "robot_s_per_s": rate_stats(big_robot_s, big_ns),
        },
    }


# ------------------------------------------------------------------------------------
# report


def _fmt(v: float | None, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    a = abs(v)
    if a >= 1000:
        s = f"{v:,.0f}"
    elif a >= 100:
        s = f"{v:.0f}"
    elif a >= 10:
        s = f"{v:.1f}"
    else:
        s = f"{v:.2f}"
    return s + unit


def build_rows(res: dict) -> list[dict]:
    rows = []

    def row(name, median, tail, unit, target=None, cmp=None, note=""):
        verdict = ""
        if target is not None and median is not None and math.isfinite(median):
            ok = median <= target if cmp == "<=" else median >= target
            verdict = "PASS" if ok else "FAIL"
        rows.append(
            {
                "figure": name,
                "median": median,
                "p99": tail,
                "unit": unit,
                "target": None if target is None else f"{cmp} {_fmt(target, unit)}",
                "verdict": verdict,
                "note": note,
            }
        )

    rust = res.get("rust")
    st = res["steps"]
    sil = res["sil"]
    bt = res["batch"]
    r_step = None
    if rust:
        rs = rust["step"]
        r_step = rs["ismc_ns"]["median"]
        row(
            "Rust ISMC step (throughput)",
            rs["ismc_ns"]["median"],
            rs["ismc_ns"]["p99"],
            " ns",
            25,
            "<=",
            "ismc-bench, 100 samples x 1e5 steps" if not rust["quick"] else "ismc-bench (quick)",
        )
        row(
            "Rust ISMC step (latency-bound)",
            rs["ismc_latency_ns"]["median"],
            rs["ismc_latency_ns"]["p99"],
            " ns",
            25,
            "<=",
            "next state depends on this torque",
        )
        if "ismc_yaw_ns" in rs:
            row(
                "Rust ISMC + yaw law step (throughput)",
                rs["ismc_yaw_ns"]["median"],
                rs["ismc_yaw_ns"]["p99"],
                " ns",
                25,
                "<=",
                "the heading law beside the pitch law (issue 10)",
            )
            row(
                "ratio: ISMC + yaw step / ISMC step",
                rs["yaw_over_pitch_step"]["median"],
                rs["yaw_over_pitch_step"]["p99"],
                "x",
                note="paired samples, interleaved in the same run; "
                f"ISMC alone {_fmt(rs['ismc_paired_ns']['median'], ' ns')}",
            )
            row(
                "Rust BalanceLoop tick, yaw loop on",
                rs["loop_yaw_ns"]["median"],
                rs["loop_yaw_ns"]["p99"],
                " ns",
                note="reference, ISMC, torque-to-duty with the yaw priority, safety; "
                f"yaw off {_fmt(rs['loop_pitch_ns']['median'], ' ns')}",
            )
            row(
                "ratio: BalanceLoop tick yaw on / off",
                rs["loop_yaw_over_pitch"]["median"],
                rs["loop_yaw_over_pitch"]["p99"],
                "x",
            )
        row("Rust LQR step (throughput)", rs["lqr_ns"]["median"], rs["lqr_ns"]["p99"], " ns")
        row(
            "Rust LQR step (latency-bound)",
            rs["lqr_latency_ns"]["median"],
            rs["lqr_latency_ns"]["p99"],
            " ns",
        )
    row(
        "pure-Python oracle step",
        st["python_ref_step_ns"]["median"],
        st["python_ref_step_ns"]["p99"],
        " ns",
        note=f"net of for-loop; raw {_fmt(st['python_ref_step_ns_raw']['median'], ' ns')}",
    )
    if r_step:
        row(
            "ratio: Python oracle step / Rust step",
            st["python_ref_step_ns"]["median"] / r_step,
            None,
            "x",
            40,
            ">=",
        )
    row(
        "Python -> Rust Controller.step call",
        st["binding_step_ns"]["median"],
        st["binding_step_ns"]["p99"],
        " ns",
        150,
        "<=",
        f"net of for-loop; raw {_fmt(st['binding_step_ns_raw']['median'], ' ns')} "
        "(tuple in, tuple out)",
    )
    if r_step:
        row("ratio: binding call / Rust step", st["binding_step_ns"]["median"] / r_step, None, "x")
    r_rtf = None
    if rust:
        rr = rust["sil"]
        r_rtf = rr["rtf_full_trace"]["median"]
        row(
            "SIL RTF, S1 in Rust, full trace",
            r_rtf,
            rr["rtf_full_trace"]["p01"],
            "x",
            10_000,
            ">=",
            "ismc-bench: ismc_sim::simulate, 10 s, a new Trace each run "
            "(the allocation and first touch of its columns included); "
            f"{rr.get('code', 'baseline')} code",
        )
        reused = rr.get("rtf_full_trace_reused")
        if reused:
            row(
                "SIL RTF, S1 in Rust, full trace into reused columns",
                reused["median"],
                reused["p01"],
                "x",
                10_000,
                ">=",
                "ismc_sim::simulate_into: the previous run's Trace, every tick recorded",
            )
        if "rtf_bare_loop" in rr:
            bare = rr["rtf_bare_loop"]["median"]
            row(
                "SIL RTF, S1 bare loop (plant + controller only)",
                bare,
                rr["rtf_bare_loop"]["p01"],
                "x",
                note="Controller::step + Plant::advance, no recorder, no config; compiled "
                "as the run is (the same AVX2 or baseline code)",
            )
            row(
                "overhead: full-trace run over the bare loop",
                100.0 * (bare / r_rtf - 1.0),
                None,
                " %",
                25,
                "<=",
                "bare RTF / full-trace RTF - 1",
            )
            if reused:
                row(
                    "overhead: full trace into reused columns over the bare loop",
                    100.0 * (bare / reused["median"] - 1.0),
                    None,
                    " %",
                    25,
                    "<=",
                    "bare RTF / reused-trace RTF - 1",
                )
        closed = rr.get("rtf_bare_closed_loop")
        if closed:
            row(
                "SIL RTF, S1 bare closed loop (plant + BalanceLoop only)",
                closed["median"],
                closed["p01"],
                "x",
                note="BalanceLoop::step_state (reference, control law, duty mapping, safety) + "
                "Plant::advance, ideal sensors and actuator, no recorder, no config; ends where "
                "the scenario's run ends, bit for bit (checked)",
            )
            row(
                "overhead: full-trace run over the bare closed loop",
                100.0 * (closed["median"] / r_rtf - 1.0),
                None,
                " %",
                note="closed-loop RTF / full-trace RTF - 1: the issue's 'bare loop of the same "
                "plant and controller' read as the controller the SIL and the robot run; what "
                "the run adds is its recorder and the scenario's handling. The goal is judged "
                "on the strict reading above",
            )
        row(
            "SIL RTF, S1 in Rust, summary only",
            rr["rtf_summary_only"]["median"],
            rr["rtf_summary_only"]["p01"],
            "x",
            10_000,
            ">=",
            "ismc_sim::run + Summary",
        )
        row(
            "overhead: full-trace run over the summary-only run (what recording costs)",
            100.0 * (rr["rtf_summary_only"]["median"] / r_rtf - 1.0),
            None,
            " %",
            note="summary RTF / full-trace RTF - 1: the closed loop is the same, only the "
            "recorder differs",
        )
    c_rtf = sil["core_simulate_rtf"]["median"]
    row(
        "SIL RTF, _core.simulate from Python",
        c_rtf,
        sil["core_simulate_rtf"]["slow_tail_p99"],
        "x",
        10_000,
        ">=",
        "JSON parse + run + numpy arrays",
    )
    row(
        "SIL RTF, sim.run('s1') end to end",
        sil["sim_run_end_to_end_rtf"]["median"],
        sil["sim_run_end_to_end_rtf"]["slow_tail_p99"],
        "x",
        note="TOML + LQR design + run",
    )
    row(
        "SIL RTF, pure-Python oracle",
        sil["python_ref_rtf"]["median"],
        sil["python_ref_rtf"]["slow_tail_p99"],
        "x",
        note=(
            f"{sil['python_ref_horizon_s']:g} s horizon; "
            f"|dx| vs Rust {sil['python_ref_max_abs_diff_vs_rust']:.1e}"
        ),
    )
    row(
        "SIL RTF, scipy solve_ivp per tick",
        sil["solve_ivp_rtf"]["median"],
        sil["solve_ivp_rtf"]["slow_tail_p99"],
        "x",
        note=(
            f"RK45 rtol 1e-8, {sil['solve_ivp_horizon_s']:g} s; "
            f"|dx| vs Rust {sil['solve_ivp_max_abs_diff_vs_rust']:.1e}"
        ),
    )
    best_rtf = r_rtf if r_rtf else c_rtf
    src = "Rust full trace" if r_rtf else "_core.simulate"
    row(
        "ratio: Rust RTF / Python-oracle RTF",
        best_rtf / sil["python_ref_rtf"]["median"],
        None,
        "x",
        note=f"{src}; via _core.simulate {_fmt(c_rtf / sil['python_ref_rtf']['median'], 'x')}",
    )
    row(
        "ratio: Rust RTF / solve_ivp RTF",
        best_rtf / sil["solve_ivp_rtf"]["median"],
        None,
        "x",
        note=f"{src}; via _core.simulate {_fmt(c_rtf / sil['solve_ivp_rtf']['median'], 'x')}",
    )
    cb = bt["core_simulate_batch_robot_s_per_s"]
    if rust:
        rb = rust["batch"]
        row(
            f"batch, Rust simulate_batch ({rb['robots']} robots)",
            rb["robot_s_per_s"]["median"],
            rb["robot_s_per_s"]["p01"],
            " robot-s/s",
            note="1 thread, in Rust: every robot alone through ismc_sim::run",
        )
        if "lanes_robot_s_per_s" in rb:
            row(
                f"batch, Rust simulate_many ({rb['robots']} robots)",
                rb["lanes_robot_s_per_s"]["median"],
                rb["lanes_robot_s_per_s"]["p01"],
                " robot-s/s",
                10_000,
                ">=",
                "1 thread, in Rust: the SIMD lanes, the same summaries",
            )
    row(
        f"batch, _core.simulate_batch ({bt['robots']} robots)",
        cb["median"],
        cb["slow_tail_p99"],
        " robot-s/s",
        10_000,
        ">=",
        "1 thread, from Python",
    )
    nps = bt["numpy_same_batch"]
    npb = bt["numpy_10000"]
    row(
        f"batch, numpy ({nps['robots']} robots)",
        nps["robot_s_per_s"]["median"],
        nps["robot_s_per_s"]["slow_tail_p99"],
        " robot-s/s",
        note=f"{nps['simulated_s']:g} s"
        + (
            f"; |dx| vs Rust {nps['max_abs_diff_final_state_vs_rust']:.1e}"
            if nps["max_abs_diff_final_state_vs_rust"] is not None
            else ""
        ),
    )
    row(
        f"batch, numpy ({npb['robots']} robots)",
        npb["robot_s_per_s"]["median"],
        npb["robot_s_per_s"]["slow_tail_p99"],
        " robot-s/s",
        note=f"{npb['simulated_s']:g} s",
    )
    best_np = max(nps["robot_s_per_s"]["median"], npb["robot_s_per_s"]["median"])
    row(
        "ratio: Rust batch / best numpy batch",
        cb["median"] / best_np,
        None,
        "x",
        note=(
            "_core.simulate_batch; vs same-size numpy "
            f"{_fmt(cb['median'] / nps['robot_s_per_s']['median'], 'x')}"
        ),
    )
    pil = res.get("pil") or {}
    if pil.get("skipped"):
        row("PIL: firmware cost per tick on the emulated M0", None, None, "", note=pil["skipped"])
    for mode, label in (("relay", "relay"), ("failsafe", "balance failsafe")):
        m = (pil.get("modes") or {}).get(mode) or {}
        if not m.get("ticks"):
            continue
        i, c = m["instructions"], m["cycles"]
        row(
            f"PIL {label}: instructions per tick on the emulated M0",
            i["median"],
            i["p99"],
            "",
            note=f"{m['ticks']} ticks, max {i['max']:,} (benches/pil.py)",
        )
        row(
            f"PIL {label}: Cortex-M0+ cycles of the worst tick (model)",
            float(c["max"]),
            None,
            " cycles",
            target=pil["budget_cycles"],
            cmp="<=",
            note=(
                f"{c['max'] / pil['budget_cycles']:.2f} of the {pil['budget_cycles']:,.0f}-cycle "
                f"budget (25 % of a 125 MHz RP2040 at 1 kHz); median {c['median']:,.0f}"
            ),
        )
    return rows


def run_pil(quick: bool, out_dir: Path) -> dict:
    """``benches/pil.py`` (the firmware's cost per tick under QEMU) in its own process; its
    results (or why it was skipped)."""
    cmd = [sys.executable, str(Path(__file__).resolve().parent / "pil.py"), "--out-dir"]
    cmd.append(str(out_dir))
    if quick:
        cmd.append("--quick")
    done = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if done.returncode != 0:
        return {"skipped": f"benches/pil.py failed: {done.stderr.strip()[-500:]}"}
    return json.loads((out_dir / "pil_results.json").read_text())


def render_table(rows: list[dict]) -> str:
    lines = [
        "| figure | median | p99 (slow tail) | target | vs target | note |",
        "|---|---:|---:|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['figure']} | {_fmt(r['median'], r['unit'])} | {_fmt(r['p99'], r['unit'])} | "
            f"{r['target'] or ''} | {r['verdict']} | {r['note']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--quick", action="store_true", help="short run (< 1 min after the first build)"
    )
    ap.add_argument("--jobs", "-j", type=int, default=None, help="cargo build jobs")
    ap.add_argument(
        "--no-rust", action="store_true", help="skip the Rust bench (Python figures only)"
    )
    ap.add_argument("--out-dir", type=Path, default=Path(__file__).resolve().parent)
    args = ap.parse_args(argv)

    from twmr import scenario

    t_start = time.perf_counter()
    sc = scenario.load("s1")
    res: dict = {"quick": args.quick, "machine": machine_info(), "scenario": sc.name}
    res["rust"] = None if args.no_rust else run_rust(sc.to_json(), args.quick, args.jobs)
    print("python: controller steps ...", flush=True)
    res["steps"] = bench_steps(args.quick)
    print("python: SIL real-time factors ...", flush=True)
    res["sil"] = bench_sil(sc, args.quick)
    print("python: batch throughput ...", flush=True)
    res["batch"] = bench_batch(sc, args.quick)
    print("processor in the loop: the firmware's cost per tick (benches/pil.py) ...", flush=True)
    res["pil"] = run_pil(args.quick, args.out_dir)
    res["total_wall_s"] = time.perf_counter() - t_start
    res["machine"]["loadavg_at_end"] = _loadavg()
    rows = build_rows(res)
    res["table"] = rows

    table = render_table(rows)
    m = res["machine"]
    header = (
        f"# twmr benchmark results{' (quick)' if args.quick else ''}\n\n"
        f"{m['timestamp_utc']} - {m['cpu_model']}, {m['logical_cpus']} logical CPUs - "
        f"Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']} - {m['rustc']} - "
        f"git {str(m['git_head'])[:12]} - loadavg start `{m['loadavg_at_start']}`, "
        f"end `{m['loadavg_at_end']}`\n\n"
        "Medians over repeated samples; p99 is the slow tail (for rates, the p99 of the time "
        "per unit of work). The VM stalls for 10-230 ms several times a minute, so tails "
        "describe the host; PASS/FAIL is informational. Regenerate with "
        f"`python benches/run.py{' --quick' if args.quick else ''}`.\n\n"
    )
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "results.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    (args.out_dir / "RESULTS.md").write_text(header + table + "\n")
    print()
    print(table)
    print(
        f"\nwrote {args.out_dir / 'results.json'} and {args.out_dir / 'RESULTS.md'} "
        f"({res['total_wall_s']:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
