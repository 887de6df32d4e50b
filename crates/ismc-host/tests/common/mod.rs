//! What the scripted MCUs of the session tests send.

use ismc_proto::{caps, HelloAck, Message, Sensor, PROTOCOL_VERSION, SCHEMA_HASH};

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
