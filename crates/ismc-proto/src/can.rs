//! CAN layouts: an 11-bit id map per node, single-frame messages, the 7-part classic split of
//! [`Sensor`] with its [`CanSensorAssembler`], and the one-frame CAN FD sensor layout.
//!
//! Each node owns 16 consecutive standard ids from a base that is a multiple of 16 and at most
//! 0x7F0 ([`DEFAULT_CAN_BASE`] is 0x100). Offsets from the base:
//!
//! | offset | direction | content | len |
//! |---|---|---|---|
//! | 0x0 | host -> MCU | [`Command`](crate::Command) + CRC-8/AUTOSAR | 8 |
//! | 0x1..=0x7 | MCU -> host | [`Sensor`] parts 0..=6 (classic) | 8 each |
//! | 0x1 (FD) | MCU -> host | [`Sensor`] in one CAN FD frame | 48 |
//! | 0x8 | MCU -> host | [`Fault`](crate::Fault) | 6 |
//! | 0x9 | MCU -> host | [`Heartbeat`](crate::Heartbeat) | 8 |
//! | 0xA | host -> MCU | [`ParamGet`](crate::ParamGet) (op 0) / [`ParamSet`](crate::ParamSet) (op 1) | 2 / 6 |
//! | 0xB | MCU -> host | [`ParamValue`](crate::ParamValue) | 6 |
//! | 0xC..=0xF | | reserved (handshake) | |
//!
//! [`can_encode_message`] encodes any message with its layout; [`CanReceiver`](crate::CanReceiver)
//! is a node's whole receive side.

use crate::msg::type_id;
use crate::{Error, Message, Sensor};
use crc::{Crc, CRC_16_IBM_3740, CRC_8_AUTOSAR};

/// CRC-16/IBM-3740 (a.k.a. CCITT-FALSE): poly 0x1021, init 0xFFFF, no reflection, xorout 0,
/// check("123456789") = 0x29B1. Protects a reassembled classic-CAN [`Sensor`].
pub static CRC16_CCITT_FALSE: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);

/// CRC-8/AUTOSAR: poly 0x2F, init 0xFF, no reflection, xorout 0xFF, check = 0xDF.
/// Last byte of a CAN [`Command`](crate::Command) frame.
pub static CRC8_AUTOSAR: Crc<u8> = Crc::<u8>::new(&CRC_8_AUTOSAR);

/// Default base id of node 0. Node `n` conventionally uses `0x100 + 0x10 * n`.
pub const DEFAULT_CAN_BASE: u16 = 0x100;
/// Standard ids a node owns, from its base; a base is a multiple of this.
pub const CAN_IDS_PER_NODE: u16 = 16;
/// Highest legal base id: the last 16 ids of the 11-bit id space.
pub const CAN_BASE_MAX: u16 = 0x800 - CAN_IDS_PER_NODE;
/// Id offset of [`Command`](crate::Command).
pub const CAN_OFF_COMMAND: u16 = 0x0;
/// Id offset of sensor part 0 (parts 0..=6 use offsets 0x1..=0x7), and of the FD sensor frame.
pub const CAN_OFF_SENSOR: u16 = 0x1;
/// Id offset of [`Fault`](crate::Fault).
pub const CAN_OFF_FAULT: u16 = 0x8;
/// Id offset of the MCU's [`Heartbeat`](crate::Heartbeat).
pub const CAN_OFF_HEARTBEAT: u16 = 0x9;
/// Id offset of parameter requests ([`ParamGet`](crate::ParamGet), [`ParamSet`](crate::ParamSet)).
pub const CAN_OFF_PARAM_REQ: u16 = 0xA;
/// Id offset of [`ParamValue`](crate::ParamValue).
pub const CAN_OFF_PARAM_VALUE: u16 = 0xB;
/// Id offset of the host's [`Hello`](crate::Hello) on CAN (one classic frame; the nonce is
/// carried as its low 16 bits).
pub const CAN_OFF_HELLO: u16 = 0xC;
/// Id offset of the first frame of a [`HelloAck`](crate::HelloAck): version, schema, tick rate.
pub const CAN_OFF_HELLO_ACK_A: u16 = 0xD;
/// Id offset of the second frame of a [`HelloAck`](crate::HelloAck): capabilities, nonce.
pub const CAN_OFF_HELLO_ACK_B: u16 = 0xE;
/// Number of classic frames a [`Sensor`] is split into.
pub const CAN_SENSOR_PARTS: usize = 7;
/// Data bytes of the CAN FD sensor frame.
pub const CAN_FD_SENSOR_LEN: u8 = 48;

/// Sensor field bytes (the serial payload without its type byte).
const BODY: usize = 48;
/// Bytes of the classic split stream: body without the stamp byte, then CRC-16 LE.
const STREAM: usize = BODY - 1 + 2;

/// A CAN frame with an 11-bit id, classic (up to 8 bytes) or FD (up to 64 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrame {
    /// Standard 11-bit identifier.
    pub id: u16,
    /// Number of valid bytes in `data`.
    pub len: u8,
    /// True for a CAN FD frame (with bit-rate switch), false for classic.
    pub fd: bool,
    /// Payload; bytes past `len` are zero.
    pub data: [u8; 64],
}

impl CanFrame {
    /// A classic frame; `None` if `id` exceeds 11 bits or `data` exceeds 8 bytes.
    pub fn classic(id: u16, data: &[u8]) -> Option<CanFrame> {
        Self::build(id, data, false)
    }

    /// A CAN FD frame; `None` if `id` exceeds 11 bits or `data.len()` is not a legal FD length
    /// (0..=8, 12, 16, 20, 24, 32, 48, 64).
    pub fn fd(id: u16, data: &[u8]) -> Option<CanFrame> {
        Self::build(id, data, true)
    }

    fn build(id: u16, data: &[u8], fd: bool) -> Option<CanFrame> {
        let n = data.len();
        let ok = if fd {
            matches!(n, 0..=8 | 12 | 16 | 20 | 24 | 32 | 48 | 64)
        } else {
            n <= 8
        };
        if id > 0x7FF || !ok {
            return None;
        }
        let mut f = CanFrame {
            id,
            len: n as u8,
            fd,
            data: [0; 64],
        };
        f.data[..n].copy_from_slice(data);
        Some(f)
    }

    /// The valid payload bytes.
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(64)]
    }
}

/// Checks that `base` is a legal node base id (a multiple of [`CAN_IDS_PER_NODE`], at most
/// [`CAN_BASE_MAX`] = 0x7F0).
pub const fn check_can_base(base: u16) -> Result<(), Error> {
    if base.is_multiple_of(CAN_IDS_PER_NODE) && base <= CAN_BASE_MAX {
        Ok(())
    } else {
        Err(Error::BadCanId)
    }
}

fn frame(id: u16, data: &[u8]) -> Result<CanFrame, Error> {
    CanFrame::classic(id, data).ok_or(Error::BadCanId)
}

/// Encodes a single-frame message for classic CAN: [`Command`](crate::Command), [`Fault`](crate::Fault), [`Heartbeat`](crate::Heartbeat),
/// [`ParamGet`](crate::ParamGet), [`ParamSet`](crate::ParamSet) or [`ParamValue`](crate::ParamValue). Others give [`Error::Unsupported`]
/// (use [`can_encode_sensor`] for a sensor).
pub fn can_encode(msg: &Message, base: u16) -> Result<CanFrame, Error> {
    check_can_base(base)?;
    msg.validate()?;
    let mut p = [0u8; 64];
    let n = msg.encode_payload(&mut p)?;
    let f = &p[1..n]; // fields without the type byte
    match msg {
        Message::Command(_) => {
            let mut d = [0u8; 8];
            d[..7].copy_from_slice(f);
            d[7] = CRC8_AUTOSAR.checksum(&d[..7]);
            frame(base + CAN_OFF_COMMAND, &d)
        }
        Message::Fault(_) => frame(base + CAN_OFF_FAULT, f),
        Message::Heartbeat(_) => frame(base + CAN_OFF_HEARTBEAT, f),
        Message::ParamGet(g) => frame(base + CAN_OFF_PARAM_REQ, &[0, g.id]),
        Message::ParamSet(s) => {
            let v = s.value.to_le_bytes();
            frame(base + CAN_OFF_PARAM_REQ, &[1, s.id, v[0], v[1], v[2], v[3]])
        }
        Message::ParamValue(_) => frame(base + CAN_OFF_PARAM_VALUE, f),
        _ => Err(Error::Unsupported),
    }
}

fn with_type(t: u8, fields: &[u8]) -> Result<Message, Error> {
    let mut p = [0u8; 64];
    let n = fields.len();
    if n + 1 > p.len() {
        return Err(Error::BadLength);
    }
    p[0] = t;
    p[1..=n].copy_from_slice(fields);
    Message::decode_payload(&p[..=n])
}

/// Decodes a single-frame classic CAN message of node `base` (see [`can_encode`]).
///
/// Sensor part ids give [`Error::Unsupported`] (feed them to a [`CanSensorAssembler`]); ids
/// outside the node's map give [`Error::BadCanId`]; FD frames give [`Error::Unsupported`].
pub fn can_decode(frame: &CanFrame, base: u16) -> Result<Message, Error> {
    check_can_base(base)?;
    if frame.id < base || frame.id > base + 0xF {
        return Err(Error::BadCanId);
    }
    if frame.fd {
        return Err(Error::Unsupported);
    }
    let d = frame.data();
    match frame.id - base {
        CAN_OFF_COMMAND => {
            if d.len() != 8 {
                return Err(Error::BadLength);
            }
            if CRC8_AUTOSAR.checksum(&d[..7]) != d[7] {
                return Err(Error::BadCrc);
            }
            with_type(type_id::COMMAND, &d[..7])
        }
        CAN_OFF_FAULT => with_type(type_id::FAULT, d),
        CAN_OFF_HEARTBEAT => with_type(type_id::HEARTBEAT, d),
        CAN_OFF_PARAM_REQ => match d.first() {
            Some(0) => with_type(type_id::PARAM_GET, &d[1..]),
            Some(1) => with_type(type_id::PARAM_SET, &d[1..]),
            Some(_) => Err(Error::BadValue),
            None => Err(Error::BadLength),
        },
        CAN_OFF_PARAM_VALUE => with_type(type_id::PARAM_VALUE, d),
        0x1..=0x7 => Err(Error::Unsupported),
        _ => Err(Error::BadCanId),
    }
}

fn sensor_body(s: &Sensor) -> Result<[u8; BODY], Error> {
    let mut p = [0u8; BODY + 1];
    Message::Sensor(*s).encode_payload(&mut p)?;
    let mut b = [0u8; BODY];
    b.copy_from_slice(&p[1..]);
    Ok(b)
}

fn sensor_from_body(b: &[u8]) -> Result<Sensor, Error> {
    match with_type(type_id::SENSOR, b)? {
        Message::Sensor(s) => Ok(s),
        _ => Err(Error::UnknownType),
    }
}

/// Splits a sensor over 7 classic frames with ids `base + 1 ..= base + 7`.
///
/// Every part starts with the stamp `tick as u8`. The 48 sensor field bytes (serial payload
/// without its type byte) minus their first byte (which is the stamp), followed by the
/// CRC-16/CCITT-FALSE of all 48 field bytes (LE), make a 49-byte stream; part `k` carries
/// stream bytes `7k .. 7k+7` in data bytes 1..8.
pub fn can_encode_sensor(s: &Sensor, base: u16) -> Result<[CanFrame; CAN_SENSOR_PARTS], Error> {
    check_can_base(base)?;
    let body = sensor_body(s)?;
    let mut stream = [0u8; STREAM];
    stream[..BODY - 1].copy_from_slice(&body[1..]);
    stream[BODY - 1..].copy_from_slice(&CRC16_CCITT_FALSE.checksum(&body).to_le_bytes());
    let mut out = [CanFrame {
        id: 0,
        len: 0,
        fd: false,
        data: [0; 64],
    }; CAN_SENSOR_PARTS];
    for (k, f) in out.iter_mut().enumerate() {
        let mut d = [0u8; 8];
        d[0] = body[0];
        d[1..].copy_from_slice(&stream[7 * k..7 * k + 7]);
        *f = frame(base + CAN_OFF_SENSOR + k as u16, &d)?;
    }
    Ok(out)
}

/// Encodes a sensor as one 48-byte CAN FD frame with id `base + 1` (the 48 sensor field
/// bytes; the FD frame's own CRC-17 protects it, there is no extra CRC).
pub fn can_encode_sensor_fd(s: &Sensor, base: u16) -> Result<CanFrame, Error> {
    check_can_base(base)?;
    let body = sensor_body(s)?;
    CanFrame::fd(base + CAN_OFF_SENSOR, &body).ok_or(Error::BadCanId)
}

/// Decodes the one-frame CAN FD sensor layout (see [`can_encode_sensor_fd`]).
pub fn can_decode_sensor_fd(frame: &CanFrame, base: u16) -> Result<Sensor, Error> {
    check_can_base(base)?;
    if frame.id != base + CAN_OFF_SENSOR || !frame.fd {
        return Err(Error::BadCanId);
    }
    if frame.len != CAN_FD_SENSOR_LEN {
        return Err(Error::BadLength);
    }
    sensor_from_body(frame.data())
}

/// Counters kept by [`CanSensorAssembler`]. They wrap on overflow.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AssemblerStats {
    /// Sensors reassembled and accepted.
    pub sensors_ok: u32,
    /// Incomplete part sets dropped because a part of another tick arrived.
    pub incomplete_dropped: u32,
    /// Complete sets rejected by the CRC-16 (mixed ticks with equal stamps, corruption).
    pub crc_errors: u32,
    /// Sensor-id frames with a wrong length, or complete sets with an invalid field value.
    pub bad_frames: u32,
}

/// Reassembles classic-CAN sensor parts (and passes CAN FD sensor frames through).
///
/// It keeps one set of parts, all with the same stamp. A part with another stamp, or a part
/// whose slot is already filled with different bytes (a stale set whose stamp came round
/// again), drops the incomplete set and starts a new one, so parts of different ticks are not
/// combined; an exact duplicate of a part is harmless. When all 7 parts are present the
/// CRC-16 over the reassembled fields must match.
#[derive(Debug, Clone)]
pub struct CanSensorAssembler {
    base: u16,
    stamp: u8,
    have: u8,
    parts: [[u8; 7]; CAN_SENSOR_PARTS],
    stats: AssemblerStats,
}

impl CanSensorAssembler {
    /// An assembler for node `base`; fails with [`Error::BadCanId`] for an illegal base.
    pub const fn new(base: u16) -> Result<CanSensorAssembler, Error> {
        if let Err(e) = check_can_base(base) {
            return Err(e);
        }
        Ok(CanSensorAssembler {
            base,
            stamp: 0,
            have: 0,
            parts: [[0; 7]; CAN_SENSOR_PARTS],
            stats: AssemblerStats {
                sensors_ok: 0,
                incomplete_dropped: 0,
                crc_errors: 0,
                bad_frames: 0,
            },
        })
    }

    /// The counters so far.
    pub const fn stats(&self) -> AssemblerStats {
        self.stats
    }

    /// Drops the partial set.
    pub fn reset(&mut self) {
        self.have = 0;
    }

    /// Pushes one received frame. Frames that are not this node's sensor frames give `None`.
    /// Returns `Some(Ok(sensor))` when a set completes and checks, `Some(Err(_))` when a
    /// sensor frame or a completed set is rejected.
    pub fn push(&mut self, frame: &CanFrame) -> Option<Result<Sensor, Error>> {
        let first = self.base + CAN_OFF_SENSOR;
        if frame.id < first || frame.id >= first + CAN_SENSOR_PARTS as u16 {
            return None;
        }
        if frame.fd {
            if frame.id != first {
                return None;
            }
            let r = can_decode_sensor_fd(frame, self.base);
            self.count(&r);
            return Some(r);
        }
        if frame.len != 8 {
            self.stats.bad_frames = self.stats.bad_frames.wrapping_add(1);
            return Some(Err(Error::BadLength));
        }
        let k = usize::from(frame.id - first);
        let stamp = frame.data[0];
        let refill = self.have & (1 << k) != 0 && self.parts[k] != frame.data[1..8];
        if self.have != 0 && (stamp != self.stamp || refill) {
            self.stats.incomplete_dropped = self.stats.incomplete_dropped.wrapping_add(1);
            self.have = 0;
        }
        self.stamp = stamp;
        self.parts[k].copy_from_slice(&frame.data[1..8]);
        self.have |= 1 << k;
        if self.have != (1 << CAN_SENSOR_PARTS) - 1 {
            return None;
        }
        self.have = 0;
        let mut stream = [0u8; CAN_SENSOR_PARTS * 7];
        for (chunk, part) in stream.chunks_exact_mut(7).zip(self.parts.iter()) {
            chunk.copy_from_slice(part);
        }
        let mut body = [0u8; BODY];
        body[0] = stamp;
        body[1..].copy_from_slice(&stream[..BODY - 1]);
        let crc = u16::from_le_bytes([stream[BODY - 1], stream[BODY]]);
        let r = if CRC16_CCITT_FALSE.checksum(&body) != crc {
            Err(Error::BadCrc)
        } else {
            sensor_from_body(&body)
        };
        self.count(&r);
        Some(r)
    }

    fn count(&mut self, r: &Result<Sensor, Error>) {
        let s = &mut self.stats;
        let c = match r {
            Ok(_) => &mut s.sensors_ok,
            Err(Error::BadCrc) => &mut s.crc_errors,
            Err(_) => &mut s.bad_frames,
        };
        *c = c.wrapping_add(1);
    }
}

/// The CAN frames of one message, in sending order (at most [`CAN_SENSOR_PARTS`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrames {
    frames: [CanFrame; CAN_SENSOR_PARTS],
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
            }; CAN_SENSOR_PARTS],
            len: fs.len().min(CAN_SENSOR_PARTS),
        };
        out.frames[..out.len].copy_from_slice(&fs[..out.len]);
        out
    }

    /// The frames.
    pub fn as_slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }
}

/// Encodes any message for node `base` with the layout its type has on CAN: a [`Sensor`] as 7
/// classic parts (or one FD frame when `fd`), a [`Hello`](crate::Hello) as one frame, a
/// [`HelloAck`](crate::HelloAck) as its two frames, everything else as [`can_encode`] does.
pub fn can_encode_message(msg: &Message, base: u16, fd: bool) -> Result<CanFrames, Error> {
    Ok(match msg {
        Message::Sensor(s) if fd => CanFrames::of(&[can_encode_sensor_fd(s, base)?]),
        Message::Sensor(s) => CanFrames::of(&can_encode_sensor(s, base)?),
        Message::Hello(h) => CanFrames::of(&[can_encode_hello(h, base)?]),
        Message::HelloAck(a) => CanFrames::of(&can_encode_hello_ack(a, base)?),
        other => CanFrames::of(&[can_encode(other, base)?]),
    })
}

/// Worst-case bits on the bus of one classic frame with an 11-bit id and `dlc` data bytes,
/// including worst-case bit stuffing and the 3-bit interframe space.
pub const fn can_classic_frame_bits(dlc: u32) -> u32 {
    let stuffable = 34 + 8 * dlc;
    stuffable + (stuffable - 1) / 4 + 13
}

/// Highest tick rate (Hz) at which classic CAN at `bitrate` carries one [`Command`](crate::Command) and one
/// split [`Sensor`] (8 full frames) per tick in the worst case, with the bus otherwise idle.
pub const fn can_classic_max_tick_rate_hz(bitrate: u32) -> u32 {
    bitrate / ((1 + CAN_SENSOR_PARTS as u32) * can_classic_frame_bits(8))
}

/// Encodes a [`Hello`](crate::Hello) as one classic frame at `base + 0xC`:
/// `protocol_version u16, schema_hash u32, host_nonce low 16 bits u16` (LE). A nonce above
/// 0xFFFF gives [`Error::BadValue`]: on CAN the host picks 16-bit nonces.
pub fn can_encode_hello(h: &crate::Hello, base: u16) -> Result<CanFrame, Error> {
    check_can_base(base)?;
    let nonce = u16::try_from(h.host_nonce).map_err(|_| Error::BadValue)?;
    let mut d = [0u8; 8];
    d[..2].copy_from_slice(&h.protocol_version.to_le_bytes());
    d[2..6].copy_from_slice(&h.schema_hash.to_le_bytes());
    d[6..].copy_from_slice(&nonce.to_le_bytes());
    frame(base + CAN_OFF_HELLO, &d)
}

/// Decodes the frame of [`can_encode_hello`].
pub fn can_decode_hello(f: &CanFrame, base: u16) -> Result<crate::Hello, Error> {
    check_can_base(base)?;
    if f.id != base + CAN_OFF_HELLO || f.fd {
        return Err(Error::BadCanId);
    }
    let d = f.data();
    if d.len() != 8 {
        return Err(Error::BadLength);
    }
    Ok(crate::Hello {
        protocol_version: u16::from_le_bytes([d[0], d[1]]),
        schema_hash: u32::from_le_bytes([d[2], d[3], d[4], d[5]]),
        host_nonce: u32::from(u16::from_le_bytes([d[6], d[7]])),
    })
}

/// Encodes a [`HelloAck`](crate::HelloAck) as two classic frames: `base + 0xD` carries
/// `protocol_version u16, schema_hash u32, tick_rate_hz u16`, `base + 0xE` carries
/// `capabilities u32, nonce u32` (LE). The host takes the pair in that order.
pub fn can_encode_hello_ack(a: &crate::HelloAck, base: u16) -> Result<[CanFrame; 2], Error> {
    check_can_base(base)?;
    let mut d = [0u8; 8];
    d[..2].copy_from_slice(&a.protocol_version.to_le_bytes());
    d[2..6].copy_from_slice(&a.schema_hash.to_le_bytes());
    d[6..].copy_from_slice(&a.tick_rate_hz.to_le_bytes());
    let mut e = [0u8; 8];
    e[..4].copy_from_slice(&a.capabilities.to_le_bytes());
    e[4..].copy_from_slice(&a.nonce.to_le_bytes());
    Ok([
        frame(base + CAN_OFF_HELLO_ACK_A, &d)?,
        frame(base + CAN_OFF_HELLO_ACK_B, &e)?,
    ])
}

/// Decodes the two frames of [`can_encode_hello_ack`].
pub fn can_decode_hello_ack(
    first: &CanFrame,
    second: &CanFrame,
    base: u16,
) -> Result<crate::HelloAck, Error> {
    check_can_base(base)?;
    if first.id != base + CAN_OFF_HELLO_ACK_A || second.id != base + CAN_OFF_HELLO_ACK_B {
        return Err(Error::BadCanId);
    }
    let (d, e) = (first.data(), second.data());
    if d.len() != 8 || e.len() != 8 || first.fd || second.fd {
        return Err(Error::BadLength);
    }
    Ok(crate::HelloAck {
        protocol_version: u16::from_le_bytes([d[0], d[1]]),
        schema_hash: u32::from_le_bytes([d[2], d[3], d[4], d[5]]),
        tick_rate_hz: u16::from_le_bytes([d[6], d[7]]),
        capabilities: u32::from_le_bytes([e[0], e[1], e[2], e[3]]),
        nonce: u32::from_le_bytes([e[4], e[5], e[6], e[7]]),
    })
}
