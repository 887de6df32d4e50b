//! CAN layouts: an 11-bit id map per node, the single-frame messages and the handshake
//! frames. The sensor's cyclic frames (classic and FD) are in `can_sensor`.
//!
//! Each node owns 16 consecutive standard ids from a base that is a multiple of 16 and at most
//! 0x7F0 ([`DEFAULT_CAN_BASE`] is 0x100). Offsets from the base:
//!
//! | offset | direction | content | len | sent |
//! |---|---|---|---|---|
//! | 0x0 | host -> MCU | [`Command`](crate::Command) + CRC-8/AUTOSAR | 8 | every tick |
//! | 0x1 | MCU -> host | sensor status: tick, battery, faults | 8 | every 10 ticks, and on a faults change |
//! | 0x1 (FD) | MCU -> host | [`Sensor`](crate::Sensor) in one CAN FD frame | 48 | every tick |
//! | 0x2 | MCU -> host | sensor motion: stamp, timestamp, encoders, status | 8 | every tick |
//! | 0x3 | MCU -> host | sensor gyro: stamp, rate x y z, last command seq | 8 | every tick |
//! | 0x4 | MCU -> host | sensor accel: stamp, specific force x y z | 8 | every tick |
//! | 0x5 | host -> MCU | [`DescribeGet`](crate::DescribeGet) (no data) | 0 | once at connect |
//! | 0x6, 0x7 | MCU -> host | [`Describe`](crate::Describe) parts A (counts per wheel turn) and B (gear ratio, signs, pitch axis) | 8 each | once per DescribeGet |
//! | 0x8 | MCU -> host | [`Fault`](crate::Fault) | 6 | on occurrence |
//! | 0x9 | MCU -> host | [`Heartbeat`](crate::Heartbeat) | 8 | |
//! | 0xA | host -> MCU | [`ParamGet`](crate::ParamGet) (op 0) / [`ParamSet`](crate::ParamSet) (op 1) | 2 / 6 | |
//! | 0xB | MCU -> host | [`ParamValue`](crate::ParamValue) | 6 | |
//! | 0xC | host -> MCU | [`Hello`](crate::Hello) | 8 | |
//! | 0xD, 0xE | MCU -> host | [`HelloAck`](crate::HelloAck) parts A and B | 8 each | |
//! | 0xF | | reserved | | |
//!
//! [`can_encode_message`](crate::can_encode_message) encodes any message with its layout;
//! [`CanReceiver`](crate::CanReceiver) is a node's whole receive side.

use crate::msg::type_id;
use crate::{Error, Message};
use crc::{Crc, CRC_8_AUTOSAR};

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
/// Id offset of the classic sensor status frame (tick, battery, faults), and of the CAN FD
/// sensor frame.
pub const CAN_OFF_SENSOR_STATUS: u16 = 0x1;
/// Id offset of the CAN FD sensor frame (the same id as the classic status frame: a node sends
/// one layout or the other).
pub const CAN_OFF_SENSOR_FD: u16 = 0x1;
/// Id offset of the classic sensor motion frame (stamp, timestamp, encoders, status).
pub const CAN_OFF_SENSOR_MOTION: u16 = 0x2;
/// Id offset of the classic sensor gyro frame (stamp, angular rate, last command seq).
pub const CAN_OFF_SENSOR_GYRO: u16 = 0x3;
/// Id offset of the classic sensor accel frame (stamp, specific force).
pub const CAN_OFF_SENSOR_ACCEL: u16 = 0x4;
/// Id offset of [`DescribeGet`](crate::DescribeGet): a frame with no data.
pub const CAN_OFF_DESCRIBE_GET: u16 = 0x5;
/// Id offset of the first frame of a [`Describe`](crate::Describe): the counts per wheel
/// revolution, left and right, f32 each.
pub const CAN_OFF_DESCRIBE_A: u16 = 0x6;
/// Id offset of the second frame of a [`Describe`](crate::Describe): gear ratio f32, encoder
/// signs i8 left and right, pitch axis u8, pitch sign i8.
pub const CAN_OFF_DESCRIBE_B: u16 = 0x7;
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

pub(crate) fn frame(id: u16, data: &[u8]) -> Result<CanFrame, Error> {
    CanFrame::classic(id, data).ok_or(Error::BadCanId)
}

/// Encodes a single-frame message for classic CAN: [`Command`](crate::Command), [`Fault`](crate::Fault), [`Heartbeat`](crate::Heartbeat),
/// [`ParamGet`](crate::ParamGet), [`ParamSet`](crate::ParamSet), [`ParamValue`](crate::ParamValue) or
/// [`DescribeGet`](crate::DescribeGet). Others give [`Error::Unsupported`]
/// (use [`can_encode_sensor`](crate::can_encode_sensor) for a sensor).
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
        Message::DescribeGet(_) => frame(base + CAN_OFF_DESCRIBE_GET, &[]),
        _ => Err(Error::Unsupported),
    }
}

pub(crate) fn with_type(t: u8, fields: &[u8]) -> Result<Message, Error> {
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
/// Sensor ids (0x1..=0x4) give [`Error::Unsupported`] (feed them to a
/// [`CanSensorCollector`](crate::CanSensorCollector)); ids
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
        CAN_OFF_DESCRIBE_GET => with_type(type_id::DESCRIBE_GET, d),
        CAN_OFF_SENSOR_STATUS..=CAN_OFF_SENSOR_ACCEL => Err(Error::Unsupported),
        _ => Err(Error::BadCanId),
    }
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

/// Encodes a [`Describe`](crate::Describe) as two classic frames, each of whole fields:
/// `base + 0x6` carries `counts_per_wheel_rev` left and right (f32 each), `base + 0x7` carries
/// `gear_ratio f32, encoder_sign i8 left, i8 right, pitch_axis u8, pitch_sign i8` (LE). A
/// description with a forbidden value gives [`Error::BadValue`].
pub fn can_encode_describe(d: &crate::Describe, base: u16) -> Result<[CanFrame; 2], Error> {
    check_can_base(base)?;
    // the two parts are the serial payload's 16 bytes of fields, split after the counts: one
    // layout, written once (`Message::encode_payload`), which also refuses forbidden values
    let mut p = [0u8; DESCRIBE_PAYLOAD_LEN];
    Message::Describe(*d).encode_payload(&mut p)?;
    Ok([
        frame(base + CAN_OFF_DESCRIBE_A, &p[1..9])?,
        frame(base + CAN_OFF_DESCRIBE_B, &p[9..])?,
    ])
}

/// A Describe's serial payload: the type byte and 16 bytes of fields.
const DESCRIBE_PAYLOAD_LEN: usize = 17;

/// Decodes the two frames of [`can_encode_describe`] (each of whole fields; the message is
/// complete when both have arrived). A forbidden value gives [`Error::BadValue`].
pub fn can_decode_describe(
    first: &CanFrame,
    second: &CanFrame,
    base: u16,
) -> Result<crate::Describe, Error> {
    check_can_base(base)?;
    if first.id != base + CAN_OFF_DESCRIBE_A || second.id != base + CAN_OFF_DESCRIBE_B {
        return Err(Error::BadCanId);
    }
    if first.fd || second.fd {
        return Err(Error::Unsupported);
    }
    let (a, b) = (first.data(), second.data());
    if a.len() != 8 || b.len() != 8 {
        return Err(Error::BadLength);
    }
    let mut p = [0u8; DESCRIBE_PAYLOAD_LEN];
    p[0] = type_id::DESCRIBE;
    p[1..9].copy_from_slice(a);
    p[9..].copy_from_slice(b);
    match Message::decode_payload(&p)? {
        Message::Describe(d) => Ok(d),
        _ => Err(Error::BadValue), // unreachable: the type byte says Describe
    }
}
