//! What the scripted MCUs of the session tests send.

// each test file compiles this module on its own and uses only some of it
#![allow(dead_code)]

use ismc_proto::{caps, status, HelloAck, Message, Sensor, PROTOCOL_VERSION, SCHEMA_HASH};

/// One millisecond [ns].
pub const MS: u64 = 1_000_000;

/// The MCU's HelloAck at `rate_hz` [Hz], lock-step or not.
pub fn ack(rate_hz: u16, lockstep: bool) -> Message {
    Message::HelloAck(HelloAck {
        protocol_version: PROTOCOL_VERSION,
        schema_hash: SCHEMA_HASH,
        tick_rate_hz: rate_hz,
        capabilities: caps::ENCODERS | if lockstep { caps::LOCKSTEP } else { 0 },
        nonce: 0x1234,
    })
}

/// A still robot's sensor message of `tick` with status `st`, pitch rate `gyro_y` [rad/s]
/// and both encoders at `enc` counts.
pub fn sensor(tick: u32, st: u16, gyro_y: f32, enc: i32) -> Message {
    Message::Sensor(Sensor {
        tick,
        timestamp_us: tick * 1000,
        enc_left: enc,
        enc_right: enc,
        gyro: [0.0, gyro_y, 0.0],
        accel: [0.0, 0.0, 9.81],
        battery_mv: 11_100,
        status: st,
        faults: 0,
        cmd_age: 255,
        refused_cmds: 0,
    })
}

/// What a still MCU sends from `tick` on through the calibration window the host asks for:
/// one sensor message before the window (the host answers it with the calibrate request), 400
/// in it, and the one that closes it. The host is arming after the last.
pub fn still_window(tick: u32) -> Vec<Message> {
    let base = status::HANDSHAKE_DONE;
    let mut m = vec![sensor(tick, base, 0.0, 0)];
    m.extend((1..=400).map(|k| sensor(tick + k, base | status::CALIBRATING, 0.0, 0)));
    m.push(sensor(tick + 401, base, 0.0, 0));
    m
}
