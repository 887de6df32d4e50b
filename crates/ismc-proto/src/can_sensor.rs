//! The sensor on CAN: self-contained cyclic frames on classic CAN, one frame on CAN FD.
//!
//! **Classic CAN.** Every tick the MCU sends three 8-byte frames, each one message under its
//! own id and decodable alone; byte 0 of each is the **stamp**, the low byte of the tick:
//!
//! | id | frame | bytes |
//! |---|---|---|
//! | base + 0x2 | motion | stamp u8, timestamp_us low 16 bits, enc_left low 16, enc_right low 16, status u8 |
//! | base + 0x3 | gyro | stamp u8, gyro x, y, z i16 ([`CAN_GYRO_LSB_RAD_S`]), cmd_age u8 |
//! | base + 0x4 | accel | stamp u8, accel x, y, z i16 ([`CAN_ACCEL_LSB_MPS2`]), refused_cmds u8 |
//!
//! and, every [`CAN_STATUS_EVERY_TICKS`] ticks and on any tick whose `faults` differ from the
//! last status frame sent, before the tick's other frames:
//!
//! | id | frame | bytes |
//! |---|---|---|
//! | base + 0x1 | status | tick u32 (its low byte is the stamp), battery_mv u16, faults u16 |
//!
//! Nothing is reassembled from bytes of several frames. A [`CanSensorCollector`] pairs the
//! three per-tick frames of one stamp and builds the [`Sensor`] of that tick from their
//! fields, the newest status frame (full tick, battery, faults) and the previous sensor it
//! built (to extend the narrow counters); see [`CanSensorCollector`] for the exact rules.
//!
//! **CAN FD.** One 48-byte FD frame at base + 0x1: the 48 serial Sensor field bytes (the
//! serial payload without its type byte), exact, every tick.

use crate::can::{
    check_can_base, frame, with_type, CanFrame, CAN_OFF_SENSOR_ACCEL, CAN_OFF_SENSOR_FD,
    CAN_OFF_SENSOR_GYRO, CAN_OFF_SENSOR_MOTION, CAN_OFF_SENSOR_STATUS,
};
use crate::msg::type_id;
use crate::{
    can_encode, can_encode_describe, can_encode_hello, can_encode_hello_ack, Error, Message, Sensor,
};

/// A classic-CAN status frame goes out at least every this many ticks (on ticks that are a
/// multiple of it), and also on any tick whose `faults` differ from the last one sent.
pub const CAN_STATUS_EVERY_TICKS: u32 = 10;
/// LSB of the classic-CAN gyro fields: 2^-11 rad/s (about 4.88e-4 rad/s, 0.028 deg/s); the
/// i16 range is +-16 rad/s (+-917 deg/s). Finer than the MPU-6050's raw LSB at its +-1000
/// deg/s range (5.3e-4 rad/s), and it covers the +-500 deg/s range the firmware uses.
pub const CAN_GYRO_LSB_RAD_S: f32 = 1.0 / 2048.0;
/// LSB of the classic-CAN accel fields: 2^-9 m/s^2 (about 1.95e-3 m/s^2, 0.2 mg); the i16
/// range is +-64 m/s^2 (+-6.5 g). Finer than the MPU-6050's raw LSB at its +-8 g range
/// (2.39e-3 m/s^2), and it covers the +-4 g range the firmware uses.
pub const CAN_ACCEL_LSB_MPS2: f32 = 1.0 / 512.0;
/// Data bytes of the CAN FD sensor frame.
pub const CAN_FD_SENSOR_LEN: u8 = 48;
/// Most CAN frames one message takes (a classic sensor with its status frame).
pub const CAN_MAX_FRAMES_PER_MESSAGE: usize = 4;

/// The quantised value of `x` in units of `lsb`: rounded to nearest (halves away from zero),
/// saturated to -32767..=32767. `x` must be finite.
pub fn can_quantise(x: f32, lsb: f32) -> i16 {
    let y = (f64::from(x) / f64::from(lsb)).clamp(-32767.0, 32767.0);
    let r = if y >= 0.0 { y + 0.5 } else { y - 0.5 };
    r as i16 // truncates toward zero: with the 0.5 above, rounds halves away from zero
}

/// One classic-CAN sensor frame, decoded on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CanSensorFrame {
    /// base + 0x1: the slow state of the tick `tick`.
    Status {
        /// The whole tick counter; its low byte is the stamp.
        tick: u32,
        /// Battery voltage [mV] (0 = not measured).
        battery_mv: u16,
        /// Latched fault bits.
        faults: u16,
    },
    /// base + 0x2.
    Motion {
        /// Low byte of the tick.
        stamp: u8,
        /// Low 16 bits of `timestamp_us`.
        timestamp_lo: u16,
        /// Low 16 bits of `enc_left`, `enc_right`.
        enc_lo: [u16; 2],
        /// `status` (bits 0..=7; the protocol defines bits 0..=6).
        status: u8,
    },
    /// base + 0x3.
    Gyro {
        /// Low byte of the tick.
        stamp: u8,
        /// Angular rate x, y, z in units of [`CAN_GYRO_LSB_RAD_S`].
        raw: [i16; 3],
        /// `cmd_age` (see [`Sensor::cmd_age`]).
        cmd_age: u8,
    },
    /// base + 0x4.
    Accel {
        /// Low byte of the tick.
        stamp: u8,
        /// Specific force x, y, z in units of [`CAN_ACCEL_LSB_MPS2`].
        raw: [i16; 3],
        /// `refused_cmds` (see [`Sensor::refused_cmds`]).
        refused_cmds: u8,
    },
}

impl CanSensorFrame {
    /// The stamp (low byte of the tick) of the frame.
    pub const fn stamp(&self) -> u8 {
        match self {
            CanSensorFrame::Status { tick, .. } => *tick as u8,
            CanSensorFrame::Motion { stamp, .. }
            | CanSensorFrame::Gyro { stamp, .. }
            | CanSensorFrame::Accel { stamp, .. } => *stamp,
        }
    }

    /// The frame for node `base`.
    pub fn encode(&self, base: u16) -> Result<CanFrame, Error> {
        check_can_base(base)?;
        let mut d = [0u8; 8];
        let off = match *self {
            CanSensorFrame::Status {
                tick,
                battery_mv,
                faults,
            } => {
                d[..4].copy_from_slice(&tick.to_le_bytes());
                d[4..6].copy_from_slice(&battery_mv.to_le_bytes());
                d[6..].copy_from_slice(&faults.to_le_bytes());
                CAN_OFF_SENSOR_STATUS
            }
            CanSensorFrame::Motion {
                stamp,
                timestamp_lo,
                enc_lo,
                status,
            } => {
                d[0] = stamp;
                d[1..3].copy_from_slice(&timestamp_lo.to_le_bytes());
                d[3..5].copy_from_slice(&enc_lo[0].to_le_bytes());
                d[5..7].copy_from_slice(&enc_lo[1].to_le_bytes());
                d[7] = status;
                CAN_OFF_SENSOR_MOTION
            }
            CanSensorFrame::Gyro {
                stamp,
                raw,
                cmd_age,
            } => {
                d[0] = stamp;
                put3(&mut d, raw);
                d[7] = cmd_age;
                CAN_OFF_SENSOR_GYRO
            }
            CanSensorFrame::Accel {
                stamp,
                raw,
                refused_cmds,
            } => {
                d[0] = stamp;
                put3(&mut d, raw);
                d[7] = refused_cmds;
                CAN_OFF_SENSOR_ACCEL
            }
        };
        frame(base + off, &d)
    }

    /// Decodes a classic frame of node `base` at one of the four sensor ids. Other ids give
    /// [`Error::BadCanId`], FD frames [`Error::Unsupported`], a length other than 8
    /// [`Error::BadLength`].
    pub fn decode(f: &CanFrame, base: u16) -> Result<CanSensorFrame, Error> {
        check_can_base(base)?;
        if f.id < base + CAN_OFF_SENSOR_STATUS || f.id > base + CAN_OFF_SENSOR_ACCEL {
            return Err(Error::BadCanId);
        }
        if f.fd {
            return Err(Error::Unsupported);
        }
        let d = f.data();
        if d.len() != 8 {
            return Err(Error::BadLength);
        }
        let u16at = |i: usize| u16::from_le_bytes([d[i], d[i + 1]]);
        let raw3 = || [u16at(1) as i16, u16at(3) as i16, u16at(5) as i16];
        Ok(match f.id - base {
            CAN_OFF_SENSOR_STATUS => CanSensorFrame::Status {
                tick: u32::from_le_bytes([d[0], d[1], d[2], d[3]]),
                battery_mv: u16at(4),
                faults: u16at(6),
            },
            CAN_OFF_SENSOR_MOTION => CanSensorFrame::Motion {
                stamp: d[0],
                timestamp_lo: u16at(1),
                enc_lo: [u16at(3), u16at(5)],
                status: d[7],
            },
            CAN_OFF_SENSOR_GYRO => CanSensorFrame::Gyro {
                stamp: d[0],
                raw: raw3(),
                cmd_age: d[7],
            },
            _ => CanSensorFrame::Accel {
                stamp: d[0],
                raw: raw3(),
                refused_cmds: d[7],
            },
        })
    }
}

fn put3(d: &mut [u8; 8], raw: [i16; 3]) {
    for (k, v) in raw.iter().enumerate() {
        d[1 + 2 * k..3 + 2 * k].copy_from_slice(&v.to_le_bytes());
    }
}

/// The four classic frames of `s`: status, motion, gyro, accel (see the module docs).
///
/// Fails with [`Error::BadValue`] for non-finite floats or a status above 0xFF (the classic
/// layout carries status bits 0..=7).
pub fn can_sensor_frames(s: &Sensor) -> Result<[CanSensorFrame; 4], Error> {
    Message::Sensor(*s).validate()?;
    let status = u8::try_from(s.status).map_err(|_| Error::BadValue)?;
    let stamp = s.tick as u8;
    let q = |v: [f32; 3], lsb: f32| v.map(|x| can_quantise(x, lsb));
    Ok([
        CanSensorFrame::Status {
            tick: s.tick,
            battery_mv: s.battery_mv,
            faults: s.faults,
        },
        CanSensorFrame::Motion {
            stamp,
            timestamp_lo: s.timestamp_us as u16,
            enc_lo: [s.enc_left as u16, s.enc_right as u16],
            status,
        },
        CanSensorFrame::Gyro {
            stamp,
            raw: q(s.gyro, CAN_GYRO_LSB_RAD_S),
            cmd_age: s.cmd_age,
        },
        CanSensorFrame::Accel {
            stamp,
            raw: q(s.accel, CAN_ACCEL_LSB_MPS2),
            refused_cmds: s.refused_cmds,
        },
    ])
}

/// Encodes a sensor as its four classic frames, status first (ids base + 1, 2, 3, 4). A
/// stateless encoding: a cyclic sender sends the status frame only when it is due, with a
/// [`CanSensorSender`].
pub fn can_encode_sensor(s: &Sensor, base: u16) -> Result<[CanFrame; 4], Error> {
    check_can_base(base)?;
    let [a, b, c, d] = can_sensor_frames(s)?;
    Ok([
        a.encode(base)?,
        b.encode(base)?,
        c.encode(base)?,
        d.encode(base)?,
    ])
}

/// Encodes a sensor as one 48-byte CAN FD frame with id `base + 1` (the 48 sensor field
/// bytes; the FD frame's own CRC-17 protects it).
pub fn can_encode_sensor_fd(s: &Sensor, base: u16) -> Result<CanFrame, Error> {
    check_can_base(base)?;
    let mut p = [0u8; 49];
    Message::Sensor(*s).encode_payload(&mut p)?;
    CanFrame::fd(base + CAN_OFF_SENSOR_FD, &p[1..]).ok_or(Error::BadCanId)
}

/// Decodes the one-frame CAN FD sensor layout (see [`can_encode_sensor_fd`]).
pub fn can_decode_sensor_fd(frame: &CanFrame, base: u16) -> Result<Sensor, Error> {
    check_can_base(base)?;
    if frame.id != base + CAN_OFF_SENSOR_FD || !frame.fd {
        return Err(Error::BadCanId);
    }
    if frame.len != CAN_FD_SENSOR_LEN {
        return Err(Error::BadLength);
    }
    match with_type(type_id::SENSOR, frame.data())? {
        Message::Sensor(s) => Ok(s),
        _ => Err(Error::UnknownType),
    }
}

/// The MCU side of the classic sensor layout: which frames each tick's sensor goes out as.
///
/// The status frame is due on ticks that are a multiple of [`CAN_STATUS_EVERY_TICKS`], on the
/// first sensor sent, and on any tick whose `faults` differ from the last status frame sent;
/// it goes first, so that the receiver has it before the tick's other frames.
#[derive(Debug, Clone, Default)]
pub struct CanSensorSender {
    last_faults: Option<u16>,
}

impl CanSensorSender {
    /// A sender that has sent nothing yet.
    pub const fn new() -> CanSensorSender {
        CanSensorSender { last_faults: None }
    }

    /// The frames of `s` for node `base`: `[status,] motion, gyro, accel`.
    pub fn encode(&mut self, s: &Sensor, base: u16) -> Result<CanFrames, Error> {
        let all = can_encode_sensor(s, base)?;
        let due =
            s.tick.is_multiple_of(CAN_STATUS_EVERY_TICKS) || self.last_faults != Some(s.faults);
        if due {
            self.last_faults = Some(s.faults);
            Ok(CanFrames::of(&all))
        } else {
            Ok(CanFrames::of(&all[1..]))
        }
    }
}

/// Counters kept by [`CanSensorCollector`]. They wrap on overflow.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CanSensorStats {
    /// Sensors built and yielded (classic and FD).
    pub sensors_ok: u32,
    /// Ticks whose frame set was dropped incomplete because a frame of a newer tick arrived
    /// (sets, not frames).
    pub incomplete_dropped: u32,
    /// Per-tick frames dropped because their tick was not newer than the last sensor built,
    /// or older than the set being collected (late, duplicated after use, or stale).
    pub stale_frames: u32,
    /// Complete sets dropped because no status frame had arrived yet.
    pub no_status: u32,
}

#[derive(Debug, Clone, Copy)]
struct Last {
    tick: u32,
    timestamp_us: u32,
    enc: [i32; 2],
}

#[derive(Debug, Clone, Copy)]
struct Set {
    tick: u32,
    have: u8,
    motion: (u16, [u16; 2], u8),
    gyro: ([i16; 3], u8),
    accel: ([i16; 3], u8),
}

/// The host side of the classic sensor layout: pairs the per-tick frames of one stamp and
/// builds that tick's [`Sensor`] (CAN FD sensor frames pass straight through).
///
/// Rules, in full:
///
/// 1. A **status** frame replaces the kept status unless its tick is older than the kept
///    one's. Until the first one arrives no sensor is built (complete sets are counted in
///    [`CanSensorStats::no_status`]).
/// 2. A per-tick frame's **tick** is the one with its stamp nearest to the newest tick known
///    (the last sensor built, or the kept status frame's tick if newer): within -128..=+127
///    ticks of it.
/// 3. A frame whose tick is not newer than the last sensor built, or older than the set being
///    collected, is **stale**: dropped alone, counted in [`CanSensorStats::stale_frames`].
/// 4. A frame of a **newer** tick than the set being collected drops that set, incomplete
///    ([`CanSensorStats::incomplete_dropped`]), and starts the new tick's set. The same
///    happens for a frame whose slot in the set is already filled with other bytes; an exact
///    duplicate is ignored. Frames of two ticks are therefore never combined.
/// 5. When motion, gyro and accel of one tick are all in, the sensor is built: `tick` as in
///    rule 2; `battery_mv` and `faults` from the kept status frame; `status` and the IMU
///    fields from the frames (the IMU in SI units, exact multiples of the LSBs); the
///    **narrow counters** extended against the last sensor built: `enc_left`/`enc_right` by
///    the signed 16-bit difference of their low bits (exact while a wheel moves less than
///    32 767 counts between two sensors received), `timestamp_us` by the unsigned 16-bit
///    difference (exact while less than 65.5 ms pass); for the first sensor they are the low
///    bits sign-extended (encoders) or zero-extended (timestamp). `cmd_age` and
///    `refused_cmds` are carried whole (8 bits).
///
/// So a missing frame costs exactly its tick (the host sees a missed tick), a late frame costs
/// nothing but itself, and the sensor yielded is always that of the newest complete tick.
/// Ticks are exact unless 128 or more ticks pass without a status frame or a sensor (the next
/// status frame puts them right); differences of the encoder counts and timestamps are exact
/// under the bounds above, their absolute values are those of the MCU modulo 2^16.
#[derive(Debug, Clone)]
pub struct CanSensorCollector {
    base: u16,
    status: Option<(u32, u16, u16)>,
    set: Option<Set>,
    last: Option<Last>,
    stats: CanSensorStats,
}

/// True when tick `a` is later than tick `b` (wrapping, within half the range).
const fn newer(a: u32, b: u32) -> bool {
    let d = a.wrapping_sub(b);
    d != 0 && d < 1 << 31
}

impl CanSensorCollector {
    /// A collector for node `base`; fails with [`Error::BadCanId`] for an illegal base.
    pub const fn new(base: u16) -> Result<CanSensorCollector, Error> {
        if let Err(e) = check_can_base(base) {
            return Err(e);
        }
        Ok(CanSensorCollector {
            base,
            status: None,
            set: None,
            last: None,
            stats: CanSensorStats {
                sensors_ok: 0,
                incomplete_dropped: 0,
                stale_frames: 0,
                no_status: 0,
            },
        })
    }

    /// The counters so far.
    pub const fn stats(&self) -> CanSensorStats {
        self.stats
    }

    /// Forgets everything but the counters: the set, the status frame, the last sensor.
    pub fn reset(&mut self) {
        self.set = None;
        self.status = None;
        self.last = None;
    }

    /// Pushes one frame. Frames outside the node's four sensor ids give `None`. Returns
    /// `Some(Ok(sensor))` when a sensor is built, `Some(Err(_))` when the frame is rejected
    /// (see [`CanSensorFrame::decode`]), and `None` when it was kept or dropped by the rules
    /// above.
    pub fn push(&mut self, f: &CanFrame) -> Option<Result<Sensor, Error>> {
        let base = self.base;
        if f.id < base + CAN_OFF_SENSOR_STATUS || f.id > base + CAN_OFF_SENSOR_ACCEL {
            return None;
        }
        if f.fd {
            if f.id != base + CAN_OFF_SENSOR_FD {
                return Some(Err(Error::Unsupported));
            }
            let r = can_decode_sensor_fd(f, base);
            if r.is_ok() {
                self.stats.sensors_ok = self.stats.sensors_ok.wrapping_add(1);
            }
            return Some(r);
        }
        let frame = match CanSensorFrame::decode(f, base) {
            Ok(x) => x,
            Err(e) => return Some(Err(e)),
        };
        if let CanSensorFrame::Status {
            tick,
            battery_mv,
            faults,
        } = frame
        {
            if !matches!(self.status, Some((t, _, _)) if newer(t, tick)) {
                self.status = Some((tick, battery_mv, faults));
            }
            return None;
        }
        let tick = self.tick_of(frame.stamp());
        let stale = match (self.last, self.set) {
            (Some(l), _) if !newer(tick, l.tick) => true,
            (_, Some(s)) => newer(s.tick, tick),
            _ => false,
        };
        if stale {
            self.stats.stale_frames = self.stats.stale_frames.wrapping_add(1);
            return None;
        }
        let mut set = match self.set {
            Some(s) if s.tick == tick => s,
            other => {
                if other.is_some() {
                    self.dropped();
                }
                Set {
                    tick,
                    have: 0,
                    motion: (0, [0; 2], 0),
                    gyro: ([0; 3], 0),
                    accel: ([0; 3], 0),
                }
            }
        };
        let (bit, same) = match frame {
            CanSensorFrame::Motion {
                timestamp_lo,
                enc_lo,
                status,
                ..
            } => {
                let v = (timestamp_lo, enc_lo, status);
                let same = set.motion == v;
                set.motion = v;
                (1, same)
            }
            CanSensorFrame::Gyro { raw, cmd_age, .. } => {
                let same = set.gyro == (raw, cmd_age);
                set.gyro = (raw, cmd_age);
                (2, same)
            }
            CanSensorFrame::Accel {
                raw, refused_cmds, ..
            } => {
                let same = set.accel == (raw, refused_cmds);
                set.accel = (raw, refused_cmds);
                (4, same)
            }
            CanSensorFrame::Status { .. } => return None, // handled above
        };
        if set.have & bit != 0 {
            if same {
                return None; // an exact duplicate
            }
            // the slot holds another tick's bytes under the same stamp: start afresh
            self.dropped();
            set.have = 0;
        }
        set.have |= bit;
        if set.have != 7 {
            self.set = Some(set);
            return None;
        }
        self.set = None;
        let Some((_, battery_mv, faults)) = self.status else {
            self.stats.no_status = self.stats.no_status.wrapping_add(1);
            return None;
        };
        let s = self.build(&set, battery_mv, faults);
        self.stats.sensors_ok = self.stats.sensors_ok.wrapping_add(1);
        Some(Ok(s))
    }

    fn dropped(&mut self) {
        self.stats.incomplete_dropped = self.stats.incomplete_dropped.wrapping_add(1);
    }

    /// Rule 2: the tick with stamp `stamp` nearest to the newest tick known.
    fn tick_of(&self, stamp: u8) -> u32 {
        let known = match (self.last, self.status) {
            (Some(l), Some((t, _, _))) if newer(t, l.tick) => Some(t),
            (Some(l), _) => Some(l.tick),
            (None, Some((t, _, _))) => Some(t),
            (None, None) => None,
        };
        match known {
            Some(k) => {
                let d = stamp.wrapping_sub(k as u8) as i8;
                k.wrapping_add(d as i32 as u32)
            }
            None => u32::from(stamp),
        }
    }

    fn build(&mut self, set: &Set, battery_mv: u16, faults: u16) -> Sensor {
        let (ts_lo, enc_lo, status) = set.motion;
        let (gyro, cmd_age) = set.gyro;
        let (accel, refused_cmds) = set.accel;
        let (timestamp_us, enc) = match self.last {
            Some(l) => (
                l.timestamp_us
                    .wrapping_add(u32::from(ts_lo.wrapping_sub(l.timestamp_us as u16))),
                [0, 1].map(|i| {
                    let d = enc_lo[i].wrapping_sub(l.enc[i] as u16) as i16;
                    l.enc[i].wrapping_add(i32::from(d))
                }),
            ),
            None => (u32::from(ts_lo), enc_lo.map(|e| i32::from(e as i16))),
        };
        let si = |raw: [i16; 3], lsb: f32| raw.map(|v| f32::from(v) * lsb);
        self.last = Some(Last {
            tick: set.tick,
            timestamp_us,
            enc,
        });
        Sensor {
            tick: set.tick,
            timestamp_us,
            enc_left: enc[0],
            enc_right: enc[1],
            gyro: si(gyro, CAN_GYRO_LSB_RAD_S),
            accel: si(accel, CAN_ACCEL_LSB_MPS2),
            battery_mv,
            status: u16::from(status),
            faults,
            cmd_age,
            refused_cmds,
        }
    }
}

/// The CAN frames of one message, in sending order (at most [`CAN_MAX_FRAMES_PER_MESSAGE`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrames {
    frames: [CanFrame; CAN_MAX_FRAMES_PER_MESSAGE],
    len: usize,
}

impl CanFrames {
    fn of(fs: &[CanFrame]) -> CanFrames {
        let mut out = CanFrames {
            frames: [CanFrame {
                id: 0,
                len: 0,
                fd: false,
                data: [0; 64],
            }; CAN_MAX_FRAMES_PER_MESSAGE],
            len: fs.len().min(CAN_MAX_FRAMES_PER_MESSAGE),
        };
        out.frames[..out.len].copy_from_slice(&fs[..out.len]);
        out
    }

    /// The frames.
    pub fn as_slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }
}

/// Encodes any message for node `base` with the layout its type has on CAN, statelessly: a
/// [`Sensor`] as its four classic frames (status included) or one FD frame when `fd`, a
/// [`Hello`](crate::Hello) as one frame, a [`HelloAck`](crate::HelloAck) and a
/// [`Describe`](crate::Describe) as their two frames each (the same classic frames on an FD
/// link),
/// everything else as [`can_encode`] does. A cyclic sender uses a [`CanSender`].
pub fn can_encode_message(msg: &Message, base: u16, fd: bool) -> Result<CanFrames, Error> {
    Ok(match msg {
        Message::Sensor(s) if fd => CanFrames::of(&[can_encode_sensor_fd(s, base)?]),
        Message::Sensor(s) => CanFrames::of(&can_encode_sensor(s, base)?),
        Message::Hello(h) => CanFrames::of(&[can_encode_hello(h, base)?]),
        Message::HelloAck(a) => CanFrames::of(&can_encode_hello_ack(a, base)?),
        Message::Describe(d) => CanFrames::of(&can_encode_describe(d, base)?),
        other => CanFrames::of(&[can_encode(other, base)?]),
    })
}

/// The sending side of a node: [`can_encode_message`], but classic sensors go out as a
/// [`CanSensorSender`] says (the status frame only when due).
#[derive(Debug, Clone)]
pub struct CanSender {
    base: u16,
    fd: bool,
    sensors: CanSensorSender,
}

impl CanSender {
    /// A sender for node `base`, with the CAN FD sensor layout when `fd`; fails with
    /// [`Error::BadCanId`] for an illegal base.
    pub const fn new(base: u16, fd: bool) -> Result<CanSender, Error> {
        if let Err(e) = check_can_base(base) {
            return Err(e);
        }
        Ok(CanSender {
            base,
            fd,
            sensors: CanSensorSender::new(),
        })
    }

    /// The frames of `msg`, in sending order.
    pub fn encode(&mut self, msg: &Message) -> Result<CanFrames, Error> {
        match msg {
            Message::Sensor(s) if !self.fd => self.sensors.encode(s, self.base),
            other => can_encode_message(other, self.base, self.fd),
        }
    }
}
