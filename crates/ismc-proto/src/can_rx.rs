//! The CAN receive state machine of one node: every frame of the node's id map in, whole
//! messages out.

use crate::can::{
    can_decode, can_decode_describe, can_decode_hello, can_decode_hello_ack, check_can_base,
    CanFrame, CAN_OFF_DESCRIBE_A, CAN_OFF_DESCRIBE_B, CAN_OFF_HELLO, CAN_OFF_HELLO_ACK_A,
    CAN_OFF_HELLO_ACK_B, CAN_OFF_SENSOR_ACCEL, CAN_OFF_SENSOR_STATUS,
};
use crate::can_sensor::CanSensorCollector;
use crate::{Error, Message};

/// Counters kept by [`CanReceiver`]. They wrap on overflow.
///
/// Every frame pushed is counted in `frames`, and at most one of the rejection counters (see
/// [`CanReceiverStats::rejected`]); sensor frames and HelloAck or Describe part A frames that are kept for
/// later (or dropped by the sensor collector's rules) count in none.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CanReceiverStats {
    /// Frames pushed.
    pub frames: u32,
    /// Messages completed and accepted.
    pub messages: u32,
    /// Frames whose id is outside this node's 16 ids, or one of its reserved ids.
    pub foreign_id: u32,
    /// Frames with the wrong data length for their id.
    pub bad_length: u32,
    /// Command frames failing their CRC-8.
    pub bad_crc: u32,
    /// Frames holding a value the protocol forbids: an unknown parameter op, a non-finite
    /// float, reserved flag bits or bytes, an unknown fault code or status.
    pub bad_value: u32,
    /// Frames with no layout at their id: CAN FD frames other than the one-frame sensor.
    pub unsupported: u32,
    /// HelloAck or Describe part B frames with no part A before them.
    pub unpaired_ack: u32,
    /// Ticks whose classic sensor frames were dropped incomplete because a frame of a newer
    /// tick arrived (these are ticks, not frames, and are not in
    /// [`CanReceiverStats::rejected`]).
    pub incomplete_dropped: u32,
    /// Sensor frames dropped as stale: of a tick not newer than the last sensor built, or
    /// older than the tick being collected (not in [`CanReceiverStats::rejected`]).
    pub stale_frames: u32,
    /// Complete classic sensor ticks dropped because no status frame had arrived yet (not in
    /// [`CanReceiverStats::rejected`]).
    pub no_status: u32,
}

impl CanReceiverStats {
    /// Frames rejected for any reason.
    pub const fn rejected(&self) -> u32 {
        self.foreign_id
            .wrapping_add(self.bad_length)
            .wrapping_add(self.bad_crc)
            .wrapping_add(self.bad_value)
            .wrapping_add(self.unsupported)
            .wrapping_add(self.unpaired_ack)
    }
}

/// The receive side of one CAN node: builds each tick's [`Sensor`](crate::Sensor) from the
/// classic cyclic sensor frames with a [`CanSensorCollector`] (and takes the one-frame CAN FD
/// sensor), pairs the two HelloAck frames, and decodes Hello and every single-frame message.
///
/// It does not care about direction: a host pushes the MCU's frames (Sensor, Fault,
/// Heartbeat, ParamValue, HelloAck, Describe), an MCU or a virtual robot the host's (Command,
/// parameter requests, Hello, DescribeGet). HelloAck part B is paired with the last part A
/// received, and Describe part B with the last Describe part A; a part A is kept until then (a
/// newer part A replaces it). Each part carries whole fields: nothing is split across frames.
///
/// ```
/// use ismc_proto::{can_encode_hello_ack, CanReceiver, Hello, HelloAck, Message};
/// let ack = HelloAck::answer(&Hello::new(7), 1000, 0);
/// let [a, b] = can_encode_hello_ack(&ack, 0x100).unwrap();
/// let mut rx = CanReceiver::new(0x100).unwrap();
/// assert_eq!(rx.push(&a), None); // kept until part B
/// assert_eq!(rx.push(&b), Some(Ok(Message::HelloAck(ack))));
/// assert_eq!(rx.stats().messages, 1);
/// ```
#[derive(Debug, Clone)]
pub struct CanReceiver {
    base: u16,
    sensors: CanSensorCollector,
    ack_a: Option<CanFrame>,
    describe_a: Option<CanFrame>,
    describe_forbidden: bool,
    stats: CanReceiverStats,
}

impl CanReceiver {
    /// A receiver for node `base`; fails with [`Error::BadCanId`] for an illegal base (see
    /// [`check_can_base`]).
    pub const fn new(base: u16) -> Result<CanReceiver, Error> {
        if let Err(e) = check_can_base(base) {
            return Err(e);
        }
        let sensors = match CanSensorCollector::new(base) {
            Ok(s) => s,
            Err(e) => return Err(e),
        };
        Ok(CanReceiver {
            base,
            sensors,
            ack_a: None,
            describe_a: None,
            describe_forbidden: false,
            stats: CanReceiverStats {
                frames: 0,
                messages: 0,
                foreign_id: 0,
                bad_length: 0,
                bad_crc: 0,
                bad_value: 0,
                unsupported: 0,
                unpaired_ack: 0,
                incomplete_dropped: 0,
                stale_frames: 0,
                no_status: 0,
            },
        })
    }

    /// The node's base id.
    pub const fn base(&self) -> u16 {
        self.base
    }

    /// The counters so far.
    pub fn stats(&self) -> CanReceiverStats {
        let c = self.sensors.stats();
        CanReceiverStats {
            incomplete_dropped: c.incomplete_dropped,
            stale_frames: c.stale_frames,
            no_status: c.no_status,
            ..self.stats
        }
    }

    /// True once a Describe arrived whole with a value the protocol forbids.
    /// [`CanReceiver::push`] rejects it like any bad frame; this says why no Describe came,
    /// so that a host refuses the MCU for what it said, not as one that did not answer.
    pub const fn describe_forbidden(&self) -> bool {
        self.describe_forbidden
    }

    /// Forgets the sensor collector's state (partial tick, status frame, last sensor) and a
    /// pending HelloAck or Describe part A (the counters are kept).
    pub fn reset(&mut self) {
        self.sensors.reset();
        self.ack_a = None;
        self.describe_a = None;
    }

    /// Pushes one received frame. Returns `Some(Ok(message))` when a message is complete,
    /// `Some(Err(_))` when the frame (or the sensor set it completed) is rejected, and `None`
    /// when the frame was kept for a message still incomplete.
    pub fn push(&mut self, f: &CanFrame) -> Option<Result<Message, Error>> {
        self.stats.frames = self.stats.frames.wrapping_add(1);
        let r = self.decode(f)?;
        let s = &mut self.stats;
        let c = match r {
            Ok(_) => &mut s.messages,
            Err(Error::BadCanId) => &mut s.foreign_id,
            Err(Error::BadLength) => &mut s.bad_length,
            Err(Error::BadCrc) => &mut s.bad_crc,
            Err(Error::Unsupported) => &mut s.unsupported,
            Err(Error::MissingPart) => &mut s.unpaired_ack,
            Err(_) => &mut s.bad_value,
        };
        *c = c.wrapping_add(1);
        Some(r)
    }

    fn decode(&mut self, f: &CanFrame) -> Option<Result<Message, Error>> {
        if f.id < self.base || f.id > self.base + 0xF {
            return Some(Err(Error::BadCanId));
        }
        let off = f.id - self.base;
        if (CAN_OFF_SENSOR_STATUS..=CAN_OFF_SENSOR_ACCEL).contains(&off) {
            return self.sensors.push(f).map(|r| r.map(Message::Sensor));
        }
        match off {
            CAN_OFF_HELLO_ACK_A => {
                if f.fd {
                    return Some(Err(Error::Unsupported));
                }
                if f.len != 8 {
                    return Some(Err(Error::BadLength));
                }
                self.ack_a = Some(*f);
                None
            }
            CAN_OFF_HELLO_ACK_B => {
                let Some(a) = self.ack_a.take() else {
                    return Some(Err(Error::MissingPart));
                };
                if f.fd {
                    return Some(Err(Error::Unsupported));
                }
                Some(can_decode_hello_ack(&a, f, self.base).map(Message::HelloAck))
            }
            CAN_OFF_DESCRIBE_A => {
                if f.fd {
                    return Some(Err(Error::Unsupported));
                }
                if f.len != 8 {
                    return Some(Err(Error::BadLength));
                }
                self.describe_a = Some(*f);
                None
            }
            CAN_OFF_DESCRIBE_B => {
                let Some(a) = self.describe_a.take() else {
                    return Some(Err(Error::MissingPart));
                };
                let r = can_decode_describe(&a, f, self.base);
                self.describe_forbidden |= r == Err(Error::BadValue);
                Some(r.map(Message::Describe))
            }
            CAN_OFF_HELLO => {
                if f.fd {
                    return Some(Err(Error::Unsupported));
                }
                Some(can_decode_hello(f, self.base).map(Message::Hello))
            }
            _ => Some(can_decode(f, self.base)),
        }
    }
}
