//! `ismc-bench`: timing of the twmr Rust core and SIL, driven by `benches/run.py`.
//!
//! ```text
//! ismc-bench --scenario S1.json --out rust.json [--quick]
//! ```
//!
//! * `--scenario`: the resolved scenario JSON (`twmr.scenario.load("s1").to_json()`),
//!   written by the Python driver.
//! * `--out`: where to write the figures as JSON.
//! * `--quick`: fewer samples and repetitions (for a smoke run).
//!
//! Every figure is a set of samples timed with `std::time::Instant`; each sample
//! covers many repetitions, and we report the median and p99 over samples. The
//! VM this runs on stalls for tens of milliseconds several times a minute, so
//! the p99 describes the host as much as the code: report it, never gate on it.

use std::hint::black_box;
use std::time::Instant;

use ismc_bench::{arg, stats};
use ismc_core::{
    BalanceLoop, Controller, ControllerConfig, DriveConfig, EstimatorConfig, LoopConfig, Mode,
    PhysicalParams, RefSample, ReferenceConfig, SafetyConfig, YawConfig, YawController,
};
use ismc_sim::plant::PSI_DOT;
use ismc_sim::{
    ideal_input, ideal_wheel_speeds, run, run_uses_avx2, simulate, simulate_batch, simulate_into,
    simulate_many, BatchOptions, Plant, PlantInput, Scenario, Summary, Trace,
};
use serde_json::{json, Value};

/// As in the extension module: a full trace into a new `Trace` reuses the blocks the previous
/// run freed (`ismc_sim::warm`), the memory a user's repeated runs get.
#[global_allocator]
static ALLOC: ismc_sim::warm::KeepWarm = ismc_sim::warm::KeepWarm::new();

fn median(v: &Value) -> f64 {
    v["median"].as_f64().unwrap_or(f64::NAN)
}

fn p99(v: &Value) -> f64 {
    v["p99"].as_f64().unwrap_or(f64::NAN)
}

/// The default controller (the paper's gains, ISMC or LQR) at 1 kHz.
fn controller(mode: Mode) -> Controller {
    let cfg = ControllerConfig {
        mode,
        ..Default::default()
    };
    Controller::new(cfg, &PhysicalParams::default().linearize(), 0.001)
        .expect("default controller config")
}

/// ns per controller step, throughput-bound: the state changes every
/// iteration (so nothing can be hoisted) but does not depend on the previous
/// output, so consecutive steps may overlap in the pipeline (the only
/// loop-carried dependency is the controller's own sliding integral).
fn step_throughput(mode: Mode, samples: usize, reps: usize) -> Vec<f64> {
    let mut ctrl = controller(mode);
    let x_ref = [0.0; 4];
    let mut out = Vec::with_capacity(samples);
    for _ in 0..samples {
        ctrl.reset();
        let mut acc = 0.0;
        let t0 = Instant::now();
        for i in 0..reps {
            // depends on i, so it cannot be hoisted; the outputs are consumed
            // by one add each (no store to memory per step)
            let f = i as f64 * 1e-9;
            let x = [0.01 + f, -0.02 - f, 0.05 - f, 0.1 + f];
            let o = ctrl.step(&x, &x_ref, 0.0);
            acc += o.u + o.sigma;
        }
        out.push(t0.elapsed().as_nanos() as f64 / reps as f64);
        black_box(acc);
    }
    out
}

/// ns per controller step, latency-bound: the next state depends on this
/// step's torque, as in a real loop, so steps cannot overlap.
fn step_latency(mode: Mode, samples: usize, reps: usize) -> Vec<f64> {
    let mut ctrl = controller(mode);
    let x_ref = [0.0; 4];
    let mut out = Vec::with_capacity(samples);
    for _ in 0..samples {
        ctrl.reset();
        let mut x = [0.01, -0.02, 0.05, 0.1];
        let t0 = Instant::now();
        for _ in 0..reps {
            let o = ctrl.step(&x, &x_ref, 0.0);
            // a tiny, bounded feedback of the output into the next state
            x[3] = 0.1 + 1e-9 * o.u;
            x[2] = 0.05 - 1e-9 * o.u0;
        }
        black_box(x);
        out.push(t0.elapsed().as_nanos() as f64 / reps as f64);
    }
    out
}

/// ns per pitch-and-yaw control step, throughput-bound: [`step_throughput`]'s ISMC step plus
/// the yaw law ([`YawController::demand`]) on a heading and yaw rate that change every
/// iteration, against a reference with a live yaw rate (so the feedforward terms are live).
fn step_yaw_throughput(samples: usize, reps: usize) -> Vec<f64> {
    let mut ctrl = controller(Mode::Ismc);
    let yaw = YawController::new(&YawConfig::default(), 0.08);
    let x_ref = [0.0; 4];
    let r = RefSample {
        heading_rad: 0.3,
        yaw_rate_radps: 0.2,
        yaw_accel_radps2: 0.1,
        ..RefSample::default()
    };
    let mut out = Vec::with_capacity(samples);
    for _ in 0..samples {
        ctrl.reset();
        let mut acc = 0.0;
        let t0 = Instant::now();
        for i in 0..reps {
            let f = i as f64 * 1e-9;
            let x = [0.01 + f, -0.02 - f, 0.05 - f, 0.1 + f];
            let o = ctrl.step(&x, &x_ref, 0.0);
            let y = yaw.demand(0.25 + f, 0.15 - f, &r);
            acc += o.u + o.sigma + y;
        }
        out.push(t0.elapsed().as_nanos() as f64 / reps as f64);
        black_box(acc);
    }
    out
}

/// ns per whole `BalanceLoop` tick from a known state (reference, ISMC law, torque-to-duty,
/// safety), with the yaw loop on (heading law and the saturation priority) or off.
fn loop_throughput(yaw_on: bool, samples: usize, reps: usize) -> Vec<f64> {
    let cfg = LoopConfig {
        period_s: 0.001,
        model: PhysicalParams::default(),
        controller: ControllerConfig::default(),
        reference: ReferenceConfig::default(),
        drive: DriveConfig::default(),
        estimator: EstimatorConfig::default(),
        safety: SafetyConfig::default(),
        yaw: YawConfig {
            enabled: yaw_on,
            ..YawConfig::default()
        },
    };
    let mut out = Vec::with_capacity(samples);
    for _ in 0..samples {
        let mut lp = BalanceLoop::new(&cfg).expect("default loop config");
        let mut acc = 0.0;
        let t0 = Instant::now();
        for i in 0..reps {
            let f = i as f64 * 1e-9;
            let x = [0.01 + f, -0.02 - f, 0.02 - f, 0.1 + f];
            let o = lp.step_state_heading(1e-3 * i as f64, &x, 0.02 + f, 0.1, [1.0, 1.1], 11.1);
            acc += o.duty[0] + o.duty[1];
        }
        out.push(t0.elapsed().as_nanos() as f64 / reps as f64);
        black_box(acc);
    }
    out
}

/// ns per iteration of the same loop without the step (harness cost).
fn loop_overhead(samples: usize, reps: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(samples);
    for _ in 0..samples {
        let t0 = Instant::now();
        let mut acc = 0.0;
        for i in 0..reps {
            let f = i as f64 * 1e-9;
            let x = [0.01 + f, -0.02 - f, 0.05 - f, 0.1 + f];
            acc += black_box(x[0] + x[1] + x[2] + x[3]);
        }
        black_box(acc);
        out.push(t0.elapsed().as_nanos() as f64 / reps as f64);
    }
    out
}

/// The plant's pitch states `[x, xdot, theta, thetadot]`, the controller's input.
fn pitch_state(plant: &Plant) -> [f64; 4] {
    [
        plant.state[0],
        plant.state[1],
        plant.state[2],
        plant.state[3],
    ]
}

/// The bare loop of the scenario's plant and controller: `Controller::step` then
/// `Plant::advance` with the torque, every tick, nothing else (no reference generator, duty
/// mapping, safety monitor, delay queue or recorder; the scenario is read once, before).
/// Returns the final state, so that the work cannot be dropped.
fn bare_loop(sc: &Scenario) -> [f64; 4] {
    #[cfg(target_arch = "x86_64")]
    if run_uses_avx2() {
        // SAFETY: `bare_loop_avx2` only requires AVX2, which `run_uses_avx2` found.
        #[allow(unsafe_code)]
        return unsafe { bare_loop_avx2(sc) };
    }
    bare_loop_body(sc)
}

/// [`bare_loop`] compiled for AVX2, as `ismc_sim::run` is on such a CPU: the comparison is
/// between the same instructions, with and without the run's recorder and handling.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn bare_loop_avx2(sc: &Scenario) -> [f64; 4] {
    bare_loop_body(sc)
}

#[inline(always)]
fn bare_loop_body(sc: &Scenario) -> [f64; 4] {
    let mut ctrl = Controller::new(sc.controller, &sc.model.linearize(), sc.period_s)
        .expect("scenario controller");
    let mut plant = Plant::new(&sc.plant);
    let x_ref = [0.0; 4];
    for k in 0..sc.n_ticks() {
        let t = k as f64 * sc.period_s;
        let x = pitch_state(&plant);
        let u = ctrl.step(&x, &x_ref, 0.0).u;
        let input = PlantInput {
            torque_nm: u,
            emf_damping_nms_per_rad: 0.0,
            ..Default::default()
        };
        plant.advance(t, sc.period_s, sc.substeps, &input);
    }
    pitch_state(&plant)
}

/// The bare closed loop of the SIL: the scenario's plant and its `BalanceLoop` (reference,
/// control law, torque-to-duty mapping, safety checks: the controller as the robot runs it)
/// with ideal sensors and the ideal torque actuator, every tick, and nothing else (no recorder,
/// pushes, setpoint script, delay queue or fall check; the scenario is read once, before). The
/// issue's "bare loop of the same plant and controller" read as the SIL's own closed loop:
/// what a full-trace run adds to it is the recorder and the scenario's handling. Only for a
/// scenario without motors, modelled sensors, pushes, setpoints, delay or the yaw loop (S1);
/// returns the state of the last tick, before its plant step (a `Summary`'s `final_state`).
fn bare_closed_loop(sc: &Scenario) -> [f64; 4] {
    #[cfg(target_arch = "x86_64")]
    if run_uses_avx2() {
        // SAFETY: `bare_closed_loop_avx2` only requires AVX2, which `run_uses_avx2` found.
        #[allow(unsafe_code)]
        return unsafe { bare_closed_loop_avx2(sc) };
    }
    bare_closed_loop_body(sc)
}

/// [`bare_closed_loop`] compiled for AVX2, as `ismc_sim::run` is on such a CPU.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn bare_closed_loop_avx2(sc: &Scenario) -> [f64; 4] {
    bare_closed_loop_body(sc)
}

#[inline(always)]
fn bare_closed_loop_body(sc: &Scenario) -> [f64; 4] {
    let mut control = BalanceLoop::new(&sc.loop_config()).expect("scenario loop");
    let mut plant = Plant::new(&sc.plant);
    let battery_v = sc.drive.nominal_battery_v;
    let mut last = [0.0; 4];
    for k in 0..sc.n_ticks() {
        let t = k as f64 * sc.period_s;
        let x = pitch_state(&plant);
        last = x;
        // the runner's own functions for ideal sensors and the ideal actuator
        let ws = ideal_wheel_speeds(sc, &x, plant.yaw[PSI_DOT]);
        let out = control.step_state(t, &x, ws, battery_v);
        let input = if out.faults != 0 {
            PlantInput::default()
        } else {
            ideal_input(out.control.u, out.yaw_nm, sc.plant.motor_constant_scale)
        };
        plant.advance(t, sc.period_s, sc.substeps, &input);
    }
    last
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("usage: ismc-bench --scenario S1.json --out rust.json [--quick]");
        return;
    }
    let quick = args.iter().any(|a| a == "--quick");
    let scenario_path = arg(&args, "--scenario").unwrap_or_else(|| {
        eprintln!("ismc-bench: --scenario PATH (resolved scenario JSON) is required");
        std::process::exit(2)
    });
    let out_path = arg(&args, "--out");
    let text = std::fs::read_to_string(&scenario_path).unwrap_or_else(|e| {
        eprintln!("ismc-bench: cannot read {scenario_path}: {e}");
        std::process::exit(2)
    });

    let (step_samples, step_reps) = if quick { (30, 100_000) } else { (100, 100_000) };
    let (sil_runs, batch_robots, batch_samples) = if quick { (15, 200, 1) } else { (100, 1000, 3) };

    // warm up caches, branch predictors and CPU frequency
    let _ = step_throughput(Mode::Ismc, 5, step_reps);

    // (a), (b): controller step
    let ismc = stats(&step_throughput(Mode::Ismc, step_samples, step_reps));
    let ismc_lat = stats(&step_latency(Mode::Ismc, step_samples, step_reps));
    let lqr = stats(&step_throughput(Mode::Lqr, step_samples, step_reps));
    let lqr_lat = stats(&step_latency(Mode::Lqr, step_samples, step_reps));
    let overhead = stats(&loop_overhead(step_samples, step_reps));
    // the same runs interleaved, so that a slow spell of the VM hits both sides of a ratio
    let (mut yaw_s, mut pitch_s, mut loop_yaw_s, mut loop_pitch_s) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..step_samples {
        yaw_s.extend(step_yaw_throughput(1, step_reps));
        pitch_s.extend(step_throughput(Mode::Ismc, 1, step_reps));
        loop_yaw_s.extend(loop_throughput(true, 1, step_reps / 4));
        loop_pitch_s.extend(loop_throughput(false, 1, step_reps / 4));
    }
    let ratio_of = |a: &[f64], b: &[f64]| {
        let r: Vec<f64> = a.iter().zip(b).map(|(x, y)| x / y).collect();
        stats(&r)
    };
    let yaw_ratio = ratio_of(&yaw_s, &pitch_s);
    let loop_ratio = ratio_of(&loop_yaw_s, &loop_pitch_s);
    let (yaw_step, pitch_step) = (stats(&yaw_s), stats(&pitch_s));
    let (loop_yaw, loop_pitch) = (stats(&loop_yaw_s), stats(&loop_pitch_s));

    // (c): whole scenario
    let t0 = Instant::now();
    let sc = Scenario::from_json(&text).unwrap_or_else(|e| {
        eprintln!(
            "ismc-bench: bad scenario {scenario_path}: {}: {}",
            e.key, e.message
        );
        std::process::exit(2)
    });
    let parse_us = t0.elapsed().as_nanos() as f64 / 1e3;
    let sim_s = sc.n_ticks() as f64 * sc.period_s;
    let mut full = Vec::with_capacity(sil_runs);
    let mut reused = Vec::with_capacity(sil_runs);
    let mut reused_trace = Trace::default();
    let mut summ = Vec::with_capacity(sil_runs);
    let mut parse_and_full = Vec::with_capacity(sil_runs);
    let mut bare = Vec::with_capacity(sil_runs);
    let mut bare_closed = Vec::with_capacity(sil_runs);
    let mut last_summary = Summary::default();
    let _ = simulate(&sc); // warm-up
    simulate_into(&sc, &mut reused_trace).expect("scenario runs");
    for _ in 0..sil_runs {
        let t0 = Instant::now();
        let trace = simulate(black_box(&sc)).expect("scenario runs");
        let dt = t0.elapsed().as_secs_f64();
        black_box(&trace);
        drop(trace);
        full.push(sim_s / dt);

        // the same full trace, written into the columns of the previous run
        let t0 = Instant::now();
        simulate_into(black_box(&sc), &mut reused_trace).expect("scenario runs");
        let dt = t0.elapsed().as_secs_f64();
        black_box(&reused_trace);
        reused.push(sim_s / dt);

        let t0 = Instant::now();
        let mut s = Summary::default();
        run(black_box(&sc), &mut s).expect("scenario runs");
        let dt = t0.elapsed().as_secs_f64();
        last_summary = black_box(s);
        summ.push(sim_s / dt);

        let t0 = Instant::now();
        black_box(bare_loop(black_box(&sc)));
        bare.push(sim_s / t0.elapsed().as_secs_f64());

        let t0 = Instant::now();
        let closed_final = black_box(bare_closed_loop(black_box(&sc)));
        bare_closed.push(sim_s / t0.elapsed().as_secs_f64());
        // the same closed loop as the scenario's run, or the comparison means nothing
        assert_eq!(
            closed_final.map(f64::to_bits),
            last_summary.final_state.map(f64::to_bits),
            "the bare closed loop must end where the scenario's run ends, bit for bit"
        );

        let t0 = Instant::now();
        let sc2 = Scenario::from_json(black_box(&text)).expect("scenario parses");
        let trace = simulate(&sc2).expect("scenario runs");
        let dt = t0.elapsed().as_secs_f64();
        black_box(&trace);
        parse_and_full.push(sim_s / dt);
    }
    let rtf_full = stats(&full);
    let rtf_reused = stats(&reused);
    let rtf_summary = stats(&summ);
    let rtf_parse_full = stats(&parse_and_full);
    let rtf_bare = stats(&bare);
    let rtf_bare_closed = stats(&bare_closed);

    // (d): batch of robots with varied initial tilt, one thread
    let batch: Vec<Scenario> = (0..batch_robots)
        .map(|i| {
            let mut s = sc.clone();
            let frac = if batch_robots > 1 {
                i as f64 / (batch_robots - 1) as f64
            } else {
                0.5
            };
            s.plant.initial_state[2] = -0.2 + 0.4 * frac;
            s
        })
        .collect();
    let robot_s = batch
        .iter()
        .map(|s| s.n_ticks() as f64 * s.period_s)
        .sum::<f64>();
    let mut batch_rate = Vec::with_capacity(batch_samples);
    let mut lanes_rate = Vec::with_capacity(batch_samples);
    let mut n_fallen = 0;
    let one_thread = BatchOptions {
        threads: 1,
        ..Default::default()
    };
    for _ in 0..batch_samples {
        // every robot alone, one after the other (`ismc_sim::simulate_batch`)
        let t0 = Instant::now();
        let out = simulate_batch(black_box(&batch)).expect("batch runs");
        let dt = t0.elapsed().as_secs_f64();
        n_fallen = out.iter().filter(|s| s.fallen || s.faults != 0).count();
        black_box(&out);
        batch_rate.push(robot_s / dt);
        // the SIMD lanes on one thread (`ismc_sim::simulate_many`), the same summaries
        let t0 = Instant::now();
        let lanes = simulate_many(black_box(&batch), &one_thread).expect("batch runs");
        let dt = t0.elapsed().as_secs_f64();
        assert!(
            lanes.summaries == out,
            "the lanes must give the single runner's summaries"
        );
        lanes_rate.push(robot_s / dt);
    }
    let batch_stats = stats(&batch_rate);
    let lanes_stats = stats(&lanes_rate);

    let result = json!({
        "quick": quick,
        "scenario": sc.name,
        "step": {
            "reps_per_sample": step_reps,
            "ismc_ns": ismc,
            "ismc_latency_ns": ismc_lat,
            "lqr_ns": lqr,
            "lqr_latency_ns": lqr_lat,
            "loop_overhead_ns": overhead,
            "ismc_yaw_ns": yaw_step,
            "ismc_paired_ns": pitch_step,
            "yaw_over_pitch_step": yaw_ratio,
            "loop_yaw_ns": loop_yaw,
            "loop_pitch_ns": loop_pitch,
            "loop_yaw_over_pitch": loop_ratio,
        },
        "sil": {
            "simulated_s": sim_s,
            "ticks": sc.n_ticks(),
            "scenario_parse_us": parse_us,
            "code": if run_uses_avx2() { "avx2" } else { "baseline" },
            "rtf_full_trace": rtf_full,
            "rtf_full_trace_reused": rtf_reused,
            "rtf_summary_only": rtf_summary,
            "rtf_parse_plus_full_trace": rtf_parse_full,
            "rtf_bare_loop": rtf_bare,
            "rtf_bare_closed_loop": rtf_bare_closed,
            "full_trace_overhead_over_bare_closed_loop":
                median(&rtf_bare_closed) / median(&rtf_full) - 1.0,
            "full_trace_overhead_over_bare": median(&rtf_bare) / median(&rtf_full) - 1.0,
            "reused_trace_overhead_over_bare": median(&rtf_bare) / median(&rtf_reused) - 1.0,
            "final_state": last_summary.final_state,
            "max_abs_u": last_summary.max_abs_u,
        },
        "batch": {
            "robots": batch_robots,
            "robot_seconds": robot_s,
            "threads": 1,
            "robot_s_per_s": batch_stats,
            "lanes_robot_s_per_s": lanes_stats,
            "fallen_or_faulted": n_fallen,
        },
    });

    println!(
        "ismc-bench ({}; scenario {})",
        if quick { "quick" } else { "full" },
        sc.name
    );
    println!("{:<44} {:>14} {:>14}", "figure", "median", "p99");
    let row = |name: &str, v: &Value, unit: &str| {
        println!(
            "{:<44} {:>11.2} {unit:<2} {:>11.2} {unit:<2}",
            name,
            median(v),
            p99(v)
        );
    };
    row("ISMC step, throughput [ns]", &ismc, "ns");
    row("ISMC step, latency-bound [ns]", &ismc_lat, "ns");
    row("LQR step, throughput [ns]", &lqr, "ns");
    row("LQR step, latency-bound [ns]", &lqr_lat, "ns");
    row("harness loop alone [ns]", &overhead, "ns");
    row("ISMC + yaw law step, throughput [ns]", &yaw_step, "ns");
    row("ISMC step, paired with it [ns]", &pitch_step, "ns");
    row("  ratio yaw+pitch / pitch [x]", &yaw_ratio, "x");
    row("BalanceLoop tick, yaw on [ns]", &loop_yaw, "ns");
    row("BalanceLoop tick, yaw off [ns]", &loop_pitch, "ns");
    row("  ratio yaw on / off [x]", &loop_ratio, "x");
    // for rates the slow tail is the low one: print p01 (the p99 of the time per run)
    let row_rate = |name: &str, v: &Value| {
        println!(
            "{:<44} {:>14.0} {:>14.0}  (p01: slow tail)",
            name,
            median(v),
            v["p01"].as_f64().unwrap_or(f64::NAN)
        );
    };
    row_rate("SIL RTF, full trace [x]", &rtf_full);
    row_rate("SIL RTF, full trace, reused columns [x]", &rtf_reused);
    row_rate("SIL RTF, summary only [x]", &rtf_summary);
    row_rate("SIL RTF, JSON parse + full trace [x]", &rtf_parse_full);
    row_rate("SIL RTF, bare plant + controller loop [x]", &rtf_bare);
    row_rate(
        "SIL RTF, bare plant + BalanceLoop loop [x]",
        &rtf_bare_closed,
    );
    row_rate(
        &format!("batch {batch_robots} robots alone, 1 thread [robot-s/s]"),
        &batch_stats,
    );
    row_rate(
        &format!("batch {batch_robots} robots in lanes, 1 thread [robot-s/s]"),
        &lanes_stats,
    );

    if let Some(path) = out_path {
        let text = serde_json::to_string_pretty(&result).expect("json");
        if let Err(e) = std::fs::write(&path, text) {
            eprintln!("ismc-bench: cannot write {path}: {e}");
            std::process::exit(1);
        }
    }
}
