//! Shared test helpers: a seeded PRNG and random valid messages.
#![allow(dead_code)]

use ismc_proto::*;

/// SplitMix64: tiny, fast, deterministic.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }
    pub fn u16(&mut self) -> u16 {
        self.u32() as u16
    }
    pub fn u8(&mut self) -> u8 {
        self.u32() as u8
    }
    /// Uniform in 0..n (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() >> 11) % n as u64) as usize
    }
    /// True with probability p.
    pub fn chance(&mut self, p: f64) -> bool {
        ((self.next_u64() >> 11) as f64) < p * (1u64 << 53) as f64
    }
    pub fn f32(&mut self) -> f32 {
        (self.u32() as i32) as f32 / 1.0e5
    }
    /// Small values often (so payloads contain plenty of 0x00 bytes for COBS to stuff).
    pub fn small_or_any(&mut self) -> u32 {
        match self.below(3) {
            0 => 0,
            1 => self.u32() & 0xFF,
            _ => self.u32(),
        }
    }
}

pub fn random_sensor(r: &mut Rng) -> Sensor {
    Sensor {
        tick: r.u32(),
        timestamp_us: r.small_or_any(),
        enc_left: r.small_or_any() as i32,
        enc_right: r.u32() as i32,
        gyro: [r.f32(), 0.0, r.f32()],
        accel: [r.f32(), r.f32(), 9.81],
        battery_mv: r.u16(),
        status: r.small_or_any() as u16,
        faults: r.small_or_any() as u16,
        cmd_age: r.u8(),
        refused_cmds: r.u8(),
    }
}

pub fn random_command(r: &mut Rng) -> Command {
    let d = |r: &mut Rng| (r.u16() as i16).max(-32767);
    Command {
        tick: r.u16(),
        duty_left: d(r),
        duty_right: d(r),
        flags: r.u8() & cmd_flags::ALL,
    }
}

pub fn random_message(r: &mut Rng) -> Message {
    match r.below(10) {
        0 => Message::Hello(Hello::new(r.u32())),
        1 => Message::HelloAck(HelloAck {
            protocol_version: r.u16(),
            schema_hash: r.u32(),
            tick_rate_hz: r.u16(),
            capabilities: r.small_or_any(),
            nonce: r.u32(),
        }),
        2 | 3 => Message::Sensor(random_sensor(r)),
        4 => Message::Command(random_command(r)),
        5 => Message::ParamGet(ParamGet { id: r.u8() }),
        6 => Message::ParamSet(ParamSet {
            id: r.u8(),
            value: r.small_or_any(),
        }),
        7 => Message::Fault(Fault {
            code: FaultCode::ALL[r.below(FaultCode::ALL.len())],
            tick: r.small_or_any(),
        }),
        8 => Message::ParamValue(ParamValue {
            id: r.u8(),
            status: [
                ParamStatus::Ok,
                ParamStatus::UnknownId,
                ParamStatus::OutOfRange,
                ParamStatus::Busy,
            ][r.below(4)],
            value: r.small_or_any(),
        }),
        _ => Message::Heartbeat(Heartbeat {
            tick: r.small_or_any(),
            uptime_ms: r.small_or_any(),
        }),
    }
}

pub fn encode(msg: &Message, seq: u8) -> Vec<u8> {
    let mut out = [0u8; MAX_FRAME_LEN];
    let n = encode_frame(msg, seq, &mut out).unwrap();
    out[..n].to_vec()
}
