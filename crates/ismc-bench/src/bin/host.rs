//! `host`: the host session's CPU per tick in Rust, driven by `benches/link.py`.
//!
//! ```text
//! cargo run --release -p ismc-bench --bin host -- --scenario ROBOT.json --out host.json [--quick]
//! ```
//!
//! `ROBOT.json` is the scenario as a robot runs it
//! (`twmr.scenario.robot_scenario(twmr.scenario.load("s1")).to_json()`).
//!
//! An `ismc_host::HostSession` is driven through the handshake, the calibration window and
//! arming by an `ismc_vrobot::VirtualRobot` in lock step, on a synthetic 1 kHz clock (one robot
//! tick per millisecond, the command written 20 us after the sensor), then 300 armed ticks.
//! A twin pair (the same robot and session, deterministic) runs on from the same point and
//! records the robot's bytes of every tick: real sensor frames of a balancing robot, ticks
//! advancing, with the MCU heartbeat every 100 ticks. The session under test then gets those
//! bytes one tick per call, the clock still advancing 1 ms per tick (so the log closes a chunk
//! every 250 ticks, as at 1 kHz in the field). Figures, ns per tick, median and p99 over
//! samples (each sample times many ticks with `std::time::Instant`):
//!
//! * `feed_serial_log`: `HostSession::feed_serial` (decode, estimator and controller step,
//!   encode the command, the `/sensor`, `/control` and `/timing` rows and the chunk flushes
//!   of the MCAP log) with the log on a temporary file;
//! * `feed_serial_nolog`: the same session with no log;
//! * `log_rows_json`: diagnostic, `serde_json` of the three rows of one tick into a buffer
//!   (what the log costs before MCAP), rows built from the recorded sensors and computed
//!   (full-precision) floats;
//! * `log_rows_mcap`: diagnostic, `RunLog::sensor` + `control` + `timing` (JSON and the MCAP
//!   chunk writer, chunk close every 250 ticks) on a temporary file.

use std::collections::BTreeMap;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Instant;

use ismc_bench::{arg, stats};
use ismc_host::{
    notes, ControlRow, HostOptions, HostSession, LinkStats, Phase, RunLog, SensorRow, TimingRow,
};
use ismc_proto::{FrameDecoder, Message, Sensor};
use ismc_sim::Scenario;
use ismc_vrobot::{VirtualRobot, VirtualRobotOptions};
use serde_json::json;

const PERIOD_NS: u64 = 1_000_000;
const TX_AFTER_NS: u64 = 20_000;
const T0_NS: u64 = 1_000_000_000_000;
const WARM_ARMED: u64 = 300;

/// A robot and a session, armed and balancing, with the clock and the bytes to send next.
struct Armed {
    robot: VirtualRobot,
    session: HostSession,
    tx: Vec<u8>,
    now: u64,
}

fn arm(sc: &Scenario, log: Option<&Path>) -> Armed {
    let mut robot = VirtualRobot::new(sc, VirtualRobotOptions::default()).expect("robot");
    let opts = HostOptions::default();
    let mut session =
        HostSession::new(sc, opts, log, &BTreeMap::new(), T0_NS).expect("host session");
    let mut now = T0_NS;
    let mut tx = Vec::new();
    let hello = session.start(now);
    session.encode_serial(&hello, &mut tx);
    let mut rx = Vec::new();
    let mut out = Vec::new();
    let mut began = false;
    for _ in 0..100_000 {
        rx.clear();
        robot.tick(&tx, &mut rx);
        tx.clear();
        now += PERIOD_NS;
        if rx.is_empty() {
            out.clear();
            session.poll(now, &mut out);
            for m in &out {
                session.encode_serial(m, &mut tx);
            }
        } else {
            session.feed_serial(&rx, now, now - PERIOD_NS + TX_AFTER_NS, &mut tx);
        }
        session.take_events();
        session.take_messages();
        if session.phase() == Phase::Connected && !began {
            session.begin(now);
            began = true;
        }
        if session.phase() == Phase::Armed && session.armed_ticks() >= WARM_ARMED {
            return Armed {
                robot,
                session,
                tx,
                now,
            };
        }
        assert!(
            session.phase() != Phase::Stopped,
            "the session stopped before arming: {:?}",
            session.stop_info()
        );
    }
    panic!("the session did not arm within 100 000 ticks");
}

/// The robot's bytes of the next `n` ticks of an armed pair.
fn record(sc: &Scenario, n: usize) -> Vec<Vec<u8>> {
    let mut a = arm(sc, None);
    let mut frames = Vec::with_capacity(n);
    for _ in 0..n {
        let mut rx = Vec::new();
        a.robot.tick(&a.tx, &mut rx);
        a.tx.clear();
        a.now += PERIOD_NS;
        a.session
            .feed_serial(&rx, a.now, a.now - PERIOD_NS + TX_AFTER_NS, &mut a.tx);
        a.session.take_messages();
        frames.push(rx);
    }
    assert_eq!(
        a.session.phase(),
        Phase::Armed,
        "the twin stopped balancing"
    );
    frames
}

/// ns per `feed_serial` of an armed session over `frames`, `samples` x `reps` after `reps`
/// warm-up ticks.
fn bench_feed(
    sc: &Scenario,
    log: Option<&Path>,
    frames: &[Vec<u8>],
    samples: usize,
    reps: usize,
) -> Vec<f64> {
    let mut a = arm(sc, log);
    let mut tx = Vec::with_capacity(64);
    let mut k = 0usize;
    let mut acc = 0u64;
    let mut out = Vec::with_capacity(samples);
    for s in 0..=samples {
        let t0 = Instant::now();
        for _ in 0..reps {
            a.now += PERIOD_NS;
            tx.clear();
            let n = a.session.feed_serial(
                black_box(&frames[k]),
                a.now,
                a.now - PERIOD_NS + TX_AFTER_NS,
                &mut tx,
            );
            acc = acc.wrapping_add(u64::from(n) + tx.len() as u64);
            k += 1;
        }
        let dt = t0.elapsed().as_nanos() as f64 / reps as f64;
        if s > 0 {
            out.push(dt);
        }
        // what the Python host drains when the notes say so (heartbeats), outside the timing
        a.session.take_messages();
        a.session.take_events();
    }
    black_box(acc);
    assert_eq!(a.session.phase(), Phase::Armed, "the session stopped");
    assert_eq!(
        tx.len(),
        ismc_proto::COMMAND_FRAME_LEN,
        "no command answered"
    );
    assert_eq!(a.session.notes() & notes::DONE, 0);
    if log.is_some() {
        a.session.finish_log(&BTreeMap::new()).expect("log closes");
    }
    out
}

/// The sensors of the recorded bytes.
fn sensors(frames: &[Vec<u8>]) -> Vec<Sensor> {
    let mut dec = FrameDecoder::new();
    let mut v = Vec::with_capacity(frames.len());
    for f in frames {
        for &b in f {
            if let Some(Ok((_, Message::Sensor(s)))) = dec.push(b) {
                v.push(s);
            }
        }
    }
    v
}

fn sensor_row(s: &Sensor) -> SensorRow {
    SensorRow {
        tick: s.tick,
        timestamp_us: s.timestamp_us,
        encoders: [s.enc_left, s.enc_right],
        gyro: s.gyro,
        accel: s.accel,
        battery_mv: s.battery_mv,
        status: s.status,
        faults: s.faults,
        cmd_age: s.cmd_age,
        refused_cmds: s.refused_cmds,
    }
}

/// A control row with computed (full-precision) floats, as the session writes them.
fn control_row(s: &Sensor, k: usize) -> ControlRow {
    let f = |c: f64| (c * (k as f64 + 1.0)).sin() * 0.1 + f64::from(s.gyro[1]);
    ControlRow {
        tick: s.tick,
        t_s: k as f64 * 1e-3,
        phase: "armed",
        estimate: [f(0.37), f(1.13), f(0.071), f(2.9)],
        x_ref: [0.0; 4],
        gamma_c_nm: 0.0,
        u0_nm: f(0.5),
        u1_nm: 0.0,
        u_nm: f(0.5),
        sigma: 0.0,
        duty_cmd: [f(0.21), f(0.22)],
        duty: [f(0.21), f(0.22)],
        flags: 1,
        cmd_tick: k as u16,
        host_faults: 0,
        saturated: false,
        yaw: None,
    }
}

fn timing_row(s: &Sensor, k: usize) -> TimingRow {
    TimingRow {
        tick: s.tick,
        rx_to_tx_us: 20.0 + (k % 7) as f64 * 0.137,
        lateness_us: (k % 13) as f64 * 1.731,
        answered: true,
    }
}

fn bench_rows_json(sensors: &[Sensor], samples: usize, reps: usize) -> Vec<f64> {
    let mut buf = Vec::with_capacity(1024);
    let mut acc = 0usize;
    let mut out = Vec::with_capacity(samples);
    let n = sensors.len();
    for s in 0..=samples {
        let t0 = Instant::now();
        for i in 0..reps {
            let k = (s * reps + i) % n;
            let sn = &sensors[k];
            buf.clear();
            serde_json::to_writer(&mut buf, &sensor_row(sn)).expect("json");
            serde_json::to_writer(&mut buf, &control_row(sn, k)).expect("json");
            serde_json::to_writer(&mut buf, &timing_row(sn, k)).expect("json");
            acc = acc.wrapping_add(black_box(&buf).len());
        }
        let dt = t0.elapsed().as_nanos() as f64 / reps as f64;
        if s > 0 {
            out.push(dt);
        }
    }
    black_box(acc);
    out
}

fn bench_rows_mcap(path: &Path, sensors: &[Sensor], samples: usize, reps: usize) -> Vec<f64> {
    let mut log = RunLog::create(path, &BTreeMap::new(), 0.25, T0_NS).expect("log");
    let st = LinkStats::default();
    let mut now = T0_NS;
    let mut out = Vec::with_capacity(samples);
    let n = sensors.len();
    for s in 0..=samples {
        let t0 = Instant::now();
        for i in 0..reps {
            let k = (s * reps + i) % n;
            let sn = &sensors[k];
            now += PERIOD_NS;
            log.sensor(now, now, &sensor_row(sn));
            log.control(now, &control_row(sn, k));
            log.timing(now, &timing_row(sn, k));
            log.maybe_flush(now, &st).expect("flush");
        }
        let dt = t0.elapsed().as_nanos() as f64 / reps as f64;
        if s > 0 {
            out.push(dt);
        }
    }
    black_box(log.messages_written);
    log.finish(&BTreeMap::new()).expect("log closes");
    out
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("usage: host --scenario ROBOT.json [--out host.json] [--quick]");
        return;
    }
    let quick = args.iter().any(|a| a == "--quick");
    let Some(path) = arg(&args, "--scenario") else {
        eprintln!("host: --scenario ROBOT.json (the robot scenario's JSON) is required");
        std::process::exit(2);
    };
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        eprintln!("host: cannot read {path}: {e}");
        std::process::exit(2);
    });
    let sc = Scenario::from_json(&text).unwrap_or_else(|e| {
        eprintln!("host: bad scenario {path}: {}: {}", e.key, e.message);
        std::process::exit(2);
    });
    let (samples, reps) = if quick { (20, 500) } else { (100, 1000) };
    let n_ticks = (samples + 1) * reps;
    let frames = record(&sc, n_ticks);
    let log_path: PathBuf =
        std::env::temp_dir().join(format!("twmr-host-bench-{}.mcap", std::process::id()));

    let feed_log = bench_feed(&sc, Some(&log_path), &frames, samples, reps);
    let log_bytes = std::fs::metadata(&log_path).map_or(0, |m| m.len());
    let feed_nolog = bench_feed(&sc, None, &frames, samples, reps);
    let sens = sensors(&frames);
    let rows_json = bench_rows_json(&sens, samples, reps);
    let rows_mcap = bench_rows_mcap(&log_path, &sens, samples, reps);
    let _ = std::fs::remove_file(&log_path);

    let rows = [
        (
            "feed_serial_log",
            "HostSession::feed_serial, MCAP log on",
            &feed_log,
        ),
        (
            "feed_serial_nolog",
            "HostSession::feed_serial, no log",
            &feed_nolog,
        ),
        (
            "log_rows_json",
            "serde_json of the 3 rows of a tick",
            &rows_json,
        ),
        ("log_rows_mcap", "RunLog sensor+control+timing", &rows_mcap),
    ];
    let mut figures = serde_json::Map::new();
    println!(
        "{:<20} {:<40} {:>10} {:>10}",
        "figure", "what", "p50 ns", "p99 ns"
    );
    for (key, what, s) in rows {
        let st = stats(s);
        println!(
            "{key:<20} {what:<40} {:>10.1} {:>10.1}",
            st["median"].as_f64().unwrap_or(f64::NAN),
            st["p99"].as_f64().unwrap_or(f64::NAN)
        );
        figures.insert(
            key.to_string(),
            json!({"what": what, "unit": "ns/tick", "stats": st}),
        );
    }
    let ticks_logged = (samples + 1) * reps;
    let out = json!({
        "quick": quick,
        "scenario": sc.name,
        "samples": samples,
        "reps_per_sample": reps,
        "recorded_ticks": frames.len(),
        "recorded_bytes": frames.iter().map(Vec::len).sum::<usize>(),
        "log_bytes_feed_serial": log_bytes,
        "log_bytes_per_tick": log_bytes as f64 / ticks_logged as f64,
        "figures": figures,
    });
    println!(
        "log {} bytes over {} ticks ({:.0} B/tick)",
        log_bytes,
        ticks_logged,
        log_bytes as f64 / ticks_logged as f64
    );
    if let Some(path) = arg(&args, "--out") {
        let text = serde_json::to_string_pretty(&out).expect("json");
        if let Err(e) = std::fs::write(&path, text) {
            eprintln!("host: cannot write {path}: {e}");
            std::process::exit(1);
        }
    }
}
