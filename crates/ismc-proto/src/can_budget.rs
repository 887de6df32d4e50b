//! The CAN bus budget: worst-case frame lengths and the frames a tick puts on the bus.
//!
//! The frame tables ([`CAN_CLASSIC_CYCLE`], [`CAN_FD_CYCLE`]) are the one home of "which
//! frames, how long, how often": hosts (the Python package through `twmr._core`) read them for
//! their start-up budget check instead of typing frame counts.

use crate::can::{CAN_OFF_COMMAND, CAN_OFF_SENSOR_STATUS};
use crate::can_sensor::{CAN_FD_SENSOR_LEN, CAN_STATUS_EVERY_TICKS};
use crate::{CAN_OFF_SENSOR_ACCEL, CAN_OFF_SENSOR_FD, CAN_OFF_SENSOR_GYRO, CAN_OFF_SENSOR_MOTION};

/// Worst-case bits on the bus of one classic frame with an 11-bit id and `dlc` data bytes
/// (0..=8), including worst-case bit stuffing and the 3-bit interframe space:
/// `47 + 8 dlc + floor((34 + 8 dlc - 1) / 4)`; 135 for 8 bytes.
pub const fn can_classic_frame_bits(dlc: u32) -> u32 {
    let stuffable = 34 + 8 * dlc;
    stuffable + (stuffable - 1) / 4 + 13
}

/// Worst-case bits of one CAN FD frame with an 11-bit id, bit-rate switch and `len` data
/// bytes (a legal FD length), as `(nominal, data)`: the bits sent at the nominal (arbitration)
/// rate and at the data rate.
///
/// Nominal: SOF, id, RRS, IDE, FDF, res, BRS (17 bits) with worst-case stuffing
/// `floor(16 / 4)`, then CRC delimiter, ACK slot and delimiter, EOF and interframe space (13).
/// Data: ESI, DLC and the data (`5 + 8 len`) with worst-case stuffing `floor((5 + 8 len - 1)
/// / 4)`, then the stuff count and CRC (4 + 17 bits up to 16 data bytes, 4 + 21 above) with
/// their fixed stuff bits (6, or 7 with the CRC-21). 48 bytes: (34, 518).
pub const fn can_fd_frame_bits(len: u32) -> (u32, u32) {
    let nominal = 17 + 16 / 4 + 13;
    let dynamic = 5 + 8 * len;
    let (crc, fixed) = if len <= 16 { (4 + 17, 6) } else { (4 + 21, 7) };
    (nominal, dynamic + (dynamic - 1) / 4 + crc + fixed)
}

/// Who sends a cyclic frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CanSide {
    /// The host.
    Host,
    /// The MCU.
    Mcu,
}

/// One frame a control tick puts on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanCyclicFrame {
    /// The frame's name (`command`, `sensor_status`, `sensor_motion`, ...).
    pub name: &'static str,
    /// Id offset from the node's base.
    pub offset: u16,
    /// Data bytes.
    pub len: u8,
    /// A CAN FD frame (with bit-rate switch).
    pub fd: bool,
    /// Sent once every this many ticks (1 = every tick); the bus-load figures average it.
    pub every_ticks: u32,
    /// Who sends it.
    pub sender: CanSide,
}

impl CanCyclicFrame {
    /// Worst-case `(nominal, data)` bits of one such frame; a classic frame has no data-rate
    /// bits.
    pub const fn bits(&self) -> (u32, u32) {
        if self.fd {
            can_fd_frame_bits(self.len as u32)
        } else {
            (can_classic_frame_bits(self.len as u32), 0)
        }
    }
}

const fn cyc(
    name: &'static str,
    offset: u16,
    len: u8,
    fd: bool,
    every_ticks: u32,
    sender: CanSide,
) -> CanCyclicFrame {
    CanCyclicFrame {
        name,
        offset,
        len,
        fd,
        every_ticks,
        sender,
    }
}

/// The frames of one tick on classic CAN: the host's Command and the MCU's three per-tick
/// sensor frames every tick, its status frame every [`CAN_STATUS_EVERY_TICKS`] ticks (also on
/// a faults change, which the average leaves out: faults latch, so changes are rare).
pub const CAN_CLASSIC_CYCLE: [CanCyclicFrame; 5] = [
    cyc("command", CAN_OFF_COMMAND, 8, false, 1, CanSide::Host),
    cyc(
        "sensor_status",
        CAN_OFF_SENSOR_STATUS,
        8,
        false,
        CAN_STATUS_EVERY_TICKS,
        CanSide::Mcu,
    ),
    cyc(
        "sensor_motion",
        CAN_OFF_SENSOR_MOTION,
        8,
        false,
        1,
        CanSide::Mcu,
    ),
    cyc(
        "sensor_gyro",
        CAN_OFF_SENSOR_GYRO,
        8,
        false,
        1,
        CanSide::Mcu,
    ),
    cyc(
        "sensor_accel",
        CAN_OFF_SENSOR_ACCEL,
        8,
        false,
        1,
        CanSide::Mcu,
    ),
];

/// The frames of one tick with the CAN FD layout: the classic Command and one FD sensor frame.
pub const CAN_FD_CYCLE: [CanCyclicFrame; 2] = [
    cyc("command", CAN_OFF_COMMAND, 8, false, 1, CanSide::Host),
    cyc(
        "sensor_fd",
        CAN_OFF_SENSOR_FD,
        CAN_FD_SENSOR_LEN,
        true,
        1,
        CanSide::Mcu,
    ),
];

/// The bus load a tick rate may use at most: 60 %, so that other nodes, error frames and
/// retransmissions keep room. Hosts refuse a tick rate above it.
pub const CAN_MAX_BUS_LOAD: f64 = 0.6;

/// The frames of one tick with the classic layout, or the CAN FD one when `fd`.
pub const fn can_cycle(fd: bool) -> &'static [CanCyclicFrame] {
    if fd {
        &CAN_FD_CYCLE
    } else {
        &CAN_CLASSIC_CYCLE
    }
}

/// Average worst-case bus time [s] of one tick of `cycle`, at `bitrate` nominal and
/// `data_bitrate` data-phase bit/s (the latter used by FD frames only).
pub fn can_tick_time_s(cycle: &[CanCyclicFrame], bitrate: u32, data_bitrate: u32) -> f64 {
    cycle
        .iter()
        .map(|f| {
            let (n, d) = f.bits();
            let t = f64::from(n) / f64::from(bitrate) + f64::from(d) / f64::from(data_bitrate);
            t / f64::from(f.every_ticks)
        })
        .sum()
}

/// Average worst-case bits of one tick of classic `cycle` (nominal rate only).
pub fn can_classic_bits_per_tick(cycle: &[CanCyclicFrame]) -> f64 {
    cycle
        .iter()
        .map(|f| f64::from(f.bits().0) / f64::from(f.every_ticks))
        .sum()
}

/// Highest tick rate [Hz] at which `cycle` uses at most `max_load` (0..=1) of the bus.
pub fn can_max_tick_rate_hz(
    cycle: &[CanCyclicFrame],
    bitrate: u32,
    data_bitrate: u32,
    max_load: f64,
) -> f64 {
    max_load / can_tick_time_s(cycle, bitrate, data_bitrate)
}

/// Highest tick rate (Hz, rounded down) classic CAN at `bitrate` carries with the classic
/// layout ([`CAN_CLASSIC_CYCLE`]) at [`CAN_MAX_BUS_LOAD`]: 1 084 Hz at 1 Mbit/s.
pub fn can_classic_max_tick_rate_hz(bitrate: u32) -> u32 {
    can_max_tick_rate_hz(&CAN_CLASSIC_CYCLE, bitrate, bitrate, CAN_MAX_BUS_LOAD) as u32
}
