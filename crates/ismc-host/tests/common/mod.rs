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

/// A session for `sc` with `opts`: no log, no metadata, created at 0 ns.
pub fn session_of(sc: &ismc_sim::Scenario, opts: ismc_host::HostOptions) -> ismc_host::HostSession {
    ismc_host::HostSession::new(sc, opts, None, &std::collections::BTreeMap::new(), 0).unwrap()
}

/// A session for the default scenario (1 kHz) with `opts`.
pub fn session(opts: ismc_host::HostOptions) -> ismc_host::HostSession {
    session_of(&ismc_sim::Scenario::default(), opts)
}

/// The flags of the Commands in `out`.
pub fn flags_of(out: &[Message]) -> Vec<u8> {
    out.iter()
        .filter_map(|m| match m {
            Message::Command(c) => Some(c.flags),
            _ => None,
        })
        .collect()
}

/// `m` as one serial frame with link sequence number `seq`, delimiter included.
pub fn serial(m: &Message, seq: u8) -> Vec<u8> {
    let mut buf = [0u8; ismc_proto::MAX_FRAME_LEN];
    let n = ismc_proto::encode_frame(m, seq, &mut buf).unwrap();
    buf[..n].to_vec()
}

/// A file in the temporary directory (named by this process and `name`), removed when dropped.
pub struct TmpFile(pub std::path::PathBuf);

impl TmpFile {
    pub fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("twmr-{}-{name}", std::process::id()));
        let _ = std::fs::remove_file(&p);
        TmpFile(p)
    }
}

impl Drop for TmpFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}
