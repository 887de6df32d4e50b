//! `proto`: timing of the `ismc_proto` codec, driven by `benches/link.py`.
//!
//! ```text
//! cargo run --release -p ismc-bench --bin proto -- --out proto.json [--quick]
//! ```
//!
//! Figures, in ns per frame (or per CAN tick), median and p99 over samples; each
//! sample times many repetitions with `std::time::Instant`, inputs vary per repetition
//! (the sensor tick) and every result goes through `black_box`:
//!
//! * `encode_sensor`, `encode_command`: `ismc_proto::encode_frame` into a stack buffer
//!   (payload, seq, CRC-32C, COBS, delimiter);
//! * `decode_sensor`: `FrameDecoder::push` over every byte of a whole 56-byte sensor frame
//!   (the frames are encoded before timing);
//! * `can_encode_sensor`: the classic cyclic frames of one tick's sensor
//!   (`CanSensorSender::encode`: 3 frames, and the status frame every 10 ticks);
//! * `can_assemble_sensor`: `CanSensorCollector::push` of those frames, consecutive ticks,
//!   until the tick's sensor is built.

use std::hint::black_box;
use std::time::Instant;

use ismc_bench::{arg, stats};
use ismc_proto::{
    encode_frame, CanFrames, CanSensorCollector, CanSensorSender, Command, FrameDecoder, Message,
    Sensor, COMMAND_FRAME_LEN, DEFAULT_CAN_BASE, MAX_FRAME_LEN, SENSOR_FRAME_LEN,
};
use serde_json::json;

/// A sensor as a balancing robot sends it a moment after release.
fn sensor(tick: u32) -> Sensor {
    Sensor {
        tick,
        timestamp_us: tick.wrapping_mul(1000),
        enc_left: 1234 + tick as i32,
        enc_right: -987 + tick as i32,
        gyro: [0.0012, -0.0431, 0.0007],
        accel: [0.213, -0.018, 9.79],
        battery_mv: 12_150,
        status: 0b11,
        faults: 0,
        cmd_age: 0,
        refused_cmds: 0,
    }
}

/// ns per call of `f(i)` over `reps` calls, `samples` times.
fn bench(samples: usize, reps: usize, mut f: impl FnMut(usize) -> usize) -> Vec<f64> {
    let mut acc = 0usize;
    for i in 0..reps {
        acc = acc.wrapping_add(f(i));
    }
    let mut out = Vec::with_capacity(samples);
    for _ in 0..samples {
        let t0 = Instant::now();
        for i in 0..reps {
            acc = acc.wrapping_add(f(i));
        }
        out.push(t0.elapsed().as_nanos() as f64 / reps as f64);
    }
    black_box(acc);
    out
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("usage: proto [--out proto.json] [--quick]");
        return;
    }
    let quick = args.iter().any(|a| a == "--quick");
    let (samples, reps) = if quick { (30, 5_000) } else { (100, 20_000) };
    let base = DEFAULT_CAN_BASE;

    let encode_sensor = bench(samples, reps, |i| {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let msg = Message::Sensor(sensor(black_box(i as u32)));
        let n = encode_frame(&msg, i as u8, &mut buf).expect("sensor encodes");
        black_box(&buf);
        n
    });
    let encode_command = bench(samples, reps, |i| {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let msg = Message::Command(Command {
            tick: black_box(i as u16),
            duty_left: 1200,
            duty_right: -1150,
            flags: 1,
        });
        let n = encode_frame(&msg, i as u8, &mut buf).expect("command encodes");
        black_box(&buf);
        n
    });

    // 256 distinct sensor frames, encoded before timing
    let frames: Vec<Vec<u8>> = (0..256u32)
        .map(|t| {
            let mut buf = [0u8; MAX_FRAME_LEN];
            let n = encode_frame(&Message::Sensor(sensor(t)), t as u8, &mut buf).unwrap();
            buf[..n].to_vec()
        })
        .collect();
    assert!(frames.iter().all(|f| f.len() == SENSOR_FRAME_LEN));
    let mut dec = FrameDecoder::new();
    let decode_sensor = bench(samples, reps, |i| {
        let mut got = 0usize;
        for &b in black_box(&frames[i & 0xFF]).iter() {
            if let Some(r) = dec.push(b) {
                let (seq, msg) = r.expect("sensor frame decodes");
                black_box(&msg);
                got += usize::from(seq) + 1;
            }
        }
        got
    });
    assert_eq!(dec.stats().crc_errors, 0);

    let mut tx = CanSensorSender::new();
    let can_encode = bench(samples, reps, |i| {
        let frames = tx
            .encode(&sensor(black_box(i as u32)), base)
            .expect("encodes");
        black_box(&frames);
        frames.as_slice().len()
    });
    // consecutive ticks, as the collector takes them; it starts afresh with each sample
    let mut tx = CanSensorSender::new();
    let ticks: Vec<CanFrames> = (0..reps as u32)
        .map(|t| tx.encode(&sensor(t), base).unwrap())
        .collect();
    let mut rx = CanSensorCollector::new(base).expect("default base");
    let can_assemble = bench(samples, reps, |i| {
        if i == 0 {
            rx.reset();
        }
        let mut got = 0usize;
        for f in black_box(&ticks[i]).as_slice() {
            if let Some(r) = rx.push(f) {
                let s = r.expect("the tick's sensor is built");
                black_box(&s);
                got += s.tick as usize;
            }
        }
        got
    });
    let st = rx.stats();
    assert_eq!(
        (st.incomplete_dropped, st.stale_frames, st.no_status),
        (0, 0, 0)
    );

    let rows = [
        (
            "encode_sensor",
            "encode_frame(Sensor), 56 B",
            &encode_sensor,
        ),
        (
            "encode_command",
            "encode_frame(Command), 15 B",
            &encode_command,
        ),
        ("decode_sensor", "FrameDecoder::push x 56 B", &decode_sensor),
        (
            "can_encode_sensor",
            "CanSensorSender::encode, 3.1 frames",
            &can_encode,
        ),
        (
            "can_assemble_sensor",
            "CanSensorCollector::push x 3.1",
            &can_assemble,
        ),
    ];
    let mut figures = serde_json::Map::new();
    println!(
        "{:<22} {:<32} {:>10} {:>10}",
        "figure", "what", "p50 ns", "p99 ns"
    );
    for (key, what, s) in rows {
        let st = stats(s);
        println!(
            "{key:<22} {what:<32} {:>10.1} {:>10.1}",
            st["median"].as_f64().unwrap_or(f64::NAN),
            st["p99"].as_f64().unwrap_or(f64::NAN)
        );
        figures.insert(
            key.to_string(),
            json!({"what": what, "unit": "ns/frame", "stats": st}),
        );
    }
    let out = json!({
        "quick": quick,
        "samples": samples,
        "reps_per_sample": reps,
        "sensor_frame_len": SENSOR_FRAME_LEN,
        "command_frame_len": COMMAND_FRAME_LEN,
        "figures": figures,
    });
    if let Some(path) = arg(&args, "--out") {
        let text = serde_json::to_string_pretty(&out).expect("json");
        if let Err(e) = std::fs::write(&path, text) {
            eprintln!("proto: cannot write {path}: {e}");
            std::process::exit(1);
        }
    }
}
