//! Protocol facts in one home: names, units, descriptions and allowed ranges of the
//! parameters, names of the enums, flag bits and message types, and frame lengths.
//!
//! Hosts in other languages (the Python package through `twmr._core`) read these instead of
//! copying them. Everything here is `const`; names of flag bits and enum values are the ones in
//! [`SCHEMA`](crate::SCHEMA) (a test holds them equal).

use crate::frame::frame_len_for_payload;
use crate::msg::{caps, cmd_flags, payload_len_of, status, type_id};
use crate::{FailsafeMode, FaultCode, ParamId, ParamStatus};

/// Byte-wise string equality usable in `const fn`.
const fn str_eq(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// How a parameter's value is carried in the raw `u32` of [`ParamSet`](crate::ParamSet) and
/// [`ParamValue`](crate::ParamValue).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ParamKind {
    /// The integer itself.
    U32,
    /// IEEE-754 single-precision bits (`f32::to_bits`).
    F32,
}

impl ParamKind {
    /// `"u32"` or `"f32"`.
    pub const fn name(self) -> &'static str {
        match self {
            ParamKind::U32 => "u32",
            ParamKind::F32 => "f32",
        }
    }
}

/// The allowed values of a parameter: `min <= v <= max`, or `min < v <= max` when
/// `min_exclusive`.
///
/// A `u32` parameter is compared as the integer (every `u32` is exact in `f64`); an `f32`
/// parameter as the `f32` on the wire widened to `f64`, and it must be finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamRange {
    /// Lower bound.
    pub min: f64,
    /// Upper bound (inclusive).
    pub max: f64,
    /// True when `min` itself is not allowed.
    pub min_exclusive: bool,
}

impl ParamRange {
    /// Is `v` inside the range? NaN and infinities never are.
    pub const fn contains(&self, v: f64) -> bool {
        // The bounds are finite, so +-inf fall outside; NaN compares false but is excluded
        // explicitly.
        let not_nan = !v.is_nan();
        let above_min = if self.min_exclusive {
            v > self.min
        } else {
            v >= self.min
        };
        not_nan && above_min && v <= self.max
    }
}

/// `"10 ..= 5000"`, or `"> 0 and <= 1"` when the lower bound is exclusive.
impl core::fmt::Display for ParamRange {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.min_exclusive {
            write!(f, "> {} and <= {}", self.min, self.max)
        } else {
            write!(f, "{} ..= {}", self.min, self.max)
        }
    }
}

impl ParamId {
    /// The snake_case name hosts use (`tick_rate_hz`, `watchdog_ticks`, `tilt_limit_rad`,
    /// `duty_max`, `failsafe_mode`).
    pub const fn name(self) -> &'static str {
        match self {
            ParamId::TickRateHz => "tick_rate_hz",
            ParamId::WatchdogTicks => "watchdog_ticks",
            ParamId::TiltLimitRad => "tilt_limit_rad",
            ParamId::DutyMax => "duty_max",
            ParamId::FailsafeMode => "failsafe_mode",
            ParamId::CommandMaxAgeTicks => "command_max_age_ticks",
            ParamId::HoldMaxS => "hold_max_s",
            ParamId::GyroBiasRadS => "gyro_bias_rad_s",
        }
    }

    /// The parameter called `name` (see [`ParamId::name`]), if there is one.
    pub const fn from_name(name: &str) -> Option<ParamId> {
        let mut i = 0;
        while i < Self::ALL.len() {
            if str_eq(Self::ALL[i].name(), name) {
                return Some(Self::ALL[i]);
            }
            i += 1;
        }
        None
    }

    /// How the value is carried on the wire.
    pub const fn kind(self) -> ParamKind {
        match self {
            ParamId::TiltLimitRad
            | ParamId::DutyMax
            | ParamId::HoldMaxS
            | ParamId::GyroBiasRadS => ParamKind::F32,
            ParamId::TickRateHz
            | ParamId::WatchdogTicks
            | ParamId::FailsafeMode
            | ParamId::CommandMaxAgeTicks => ParamKind::U32,
        }
    }

    /// The unit of the value (`""` for a dimensionless value or a mode).
    pub const fn unit(self) -> &'static str {
        match self {
            ParamId::TickRateHz => "Hz",
            ParamId::WatchdogTicks | ParamId::CommandMaxAgeTicks => "ticks",
            ParamId::HoldMaxS => "s",
            ParamId::GyroBiasRadS => "rad/s",
            ParamId::TiltLimitRad => "rad",
            ParamId::DutyMax | ParamId::FailsafeMode => "",
        }
    }

    /// One line saying what the parameter does.
    pub const fn description(self) -> &'static str {
        match self {
            ParamId::TickRateHz => "control tick rate; cannot change while armed or in failsafe",
            ParamId::WatchdogTicks => {
                "ticks without a valid command before the failsafe action starts"
            }
            ParamId::TiltLimitRad => "tilt past which the MCU latches TiltLimit and disarms",
            ParamId::DutyMax => "largest duty magnitude, as a fraction of full scale",
            ParamId::FailsafeMode => {
                "action on watchdog expiry: coast, brake, or balance (hold until a host takes over)"
            }
            ParamId::CommandMaxAgeTicks => {
                "oldest command (ticks behind the newest sensor) still applied and fed to the \
                 watchdog"
            }
            ParamId::HoldMaxS => "longest the balance failsafe holds before it disarms",
            ParamId::GyroBiasRadS => "the MCU's calibrated pitch-rate gyro bias (read-only)",
        }
    }

    /// The allowed values. This is the one home of the limits: the firmware checks
    /// [`ParamId::accepts`], hosts read the range.
    pub const fn range(self) -> ParamRange {
        const fn incl(min: f64, max: f64) -> ParamRange {
            ParamRange {
                min,
                max,
                min_exclusive: false,
            }
        }
        match self {
            ParamId::TickRateHz => incl(10.0, 5000.0),
            ParamId::WatchdogTicks => incl(1.0, 60_000.0),
            ParamId::TiltLimitRad => incl(0.05, 1.5),
            ParamId::DutyMax => ParamRange {
                min: 0.0,
                max: 1.0,
                min_exclusive: true,
            },
            ParamId::FailsafeMode => incl(0.0, (FailsafeMode::ALL.len() - 1) as f64),
            ParamId::CommandMaxAgeTicks => incl(0.0, 100.0),
            ParamId::HoldMaxS => ParamRange {
                min: 0.0,
                max: 3600.0,
                min_exclusive: true,
            },
            ParamId::GyroBiasRadS => incl(-10.0, 10.0),
        }
    }

    /// True for a parameter the MCU reports but a host cannot set ([`ParamId::GyroBiasRadS`]);
    /// a set is answered with [`ParamStatus::ReadOnly`](crate::ParamStatus::ReadOnly).
    pub const fn read_only(self) -> bool {
        matches!(self, ParamId::GyroBiasRadS)
    }

    /// The raw wire value read as a number: the integer, or the `f32` widened to `f64`.
    pub const fn raw_to_f64(self, raw: u32) -> f64 {
        match self.kind() {
            ParamKind::U32 => raw as f64,
            ParamKind::F32 => f32::from_bits(raw) as f64,
        }
    }

    /// Is the raw wire value `raw` allowed for this parameter (see [`ParamId::range`])?
    pub const fn accepts(self, raw: u32) -> bool {
        self.range().contains(self.raw_to_f64(raw))
    }
}

impl FailsafeMode {
    /// Every mode, in value order.
    pub const ALL: [FailsafeMode; 3] = [
        FailsafeMode::Coast,
        FailsafeMode::Brake,
        FailsafeMode::Balance,
    ];

    /// `"coast"`, `"brake"` or `"balance"`.
    pub const fn name(self) -> &'static str {
        match self {
            FailsafeMode::Coast => "coast",
            FailsafeMode::Brake => "brake",
            FailsafeMode::Balance => "balance",
        }
    }

    /// The mode called `name` (see [`FailsafeMode::name`]), if there is one.
    pub const fn from_name(name: &str) -> Option<FailsafeMode> {
        let mut i = 0;
        while i < Self::ALL.len() {
            if str_eq(Self::ALL[i].name(), name) {
                return Some(Self::ALL[i]);
            }
            i += 1;
        }
        None
    }
}

impl ParamStatus {
    /// Every status, in value order.
    pub const ALL: [ParamStatus; 5] = [
        ParamStatus::Ok,
        ParamStatus::UnknownId,
        ParamStatus::OutOfRange,
        ParamStatus::Busy,
        ParamStatus::ReadOnly,
    ];

    /// A few words for a host to show: `"ok"`, `"unknown id"`, `"out of range"`,
    /// `"busy (not while armed)"`.
    pub const fn description(self) -> &'static str {
        match self {
            ParamStatus::Ok => "ok",
            ParamStatus::UnknownId => "unknown id",
            ParamStatus::OutOfRange => "out of range",
            ParamStatus::Busy => "busy (not while armed)",
            ParamStatus::ReadOnly => "read-only",
        }
    }
}

impl FaultCode {
    /// The CamelCase name, as in [`SCHEMA`](crate::SCHEMA) (`"WatchdogExpired"`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            FaultCode::WatchdogExpired => "WatchdogExpired",
            FaultCode::TiltLimit => "TiltLimit",
            FaultCode::DutySaturation => "DutySaturation",
            FaultCode::ImuReadError => "ImuReadError",
            FaultCode::EncoderError => "EncoderError",
            FaultCode::HandshakeMismatch => "HandshakeMismatch",
            FaultCode::NonFiniteCommand => "NonFiniteCommand",
            FaultCode::LowBattery => "LowBattery",
            FaultCode::LoopOverrun => "LoopOverrun",
            FaultCode::WheelSpeedLimit => "WheelSpeedLimit",
            FaultCode::HoldExpired => "HoldExpired",
        }
    }
}

/// Names and masks of the [`Sensor::status`](crate::Sensor::status) bits, in bit order.
pub const STATUS_BITS: [(&str, u16); 7] = [
    ("ARMED", status::ARMED),
    ("HANDSHAKE_DONE", status::HANDSHAKE_DONE),
    ("FAILSAFE_ACTIVE", status::FAILSAFE_ACTIVE),
    ("FALLBACK_BALANCING", status::FALLBACK_BALANCING),
    ("CALIBRATING", status::CALIBRATING),
    ("FAULT_LATCHED", status::FAULT_LATCHED),
    ("DUTY_CLAMPED", status::DUTY_CLAMPED),
];

/// Names and masks of the [`Command::flags`](crate::Command::flags) bits, in bit order.
pub const CMD_FLAG_BITS: [(&str, u8); 5] = [
    ("ARM", cmd_flags::ARM),
    ("CLEAR_FAULTS", cmd_flags::CLEAR_FAULTS),
    ("BRAKE", cmd_flags::BRAKE),
    ("CALIBRATE", cmd_flags::CALIBRATE),
    ("TAKEOVER", cmd_flags::TAKEOVER),
];

/// Names and masks of the [`HelloAck::capabilities`](crate::HelloAck::capabilities) bits, in
/// bit order.
pub const CAPABILITY_BITS: [(&str, u32); 8] = [
    ("ENCODERS", caps::ENCODERS),
    ("BATTERY_SENSE", caps::BATTERY_SENSE),
    ("BRAKE", caps::BRAKE),
    ("FALLBACK_BALANCE", caps::FALLBACK_BALANCE),
    ("PARAM_SAVE", caps::PARAM_SAVE),
    ("CAN_FD", caps::CAN_FD),
    ("LOCKSTEP", caps::LOCKSTEP),
    ("DESCRIBE", caps::DESCRIBE),
];

/// The snake_case name of every message type and its type id, in id order. Hosts use these
/// names for the message kinds (the Python dicts' `"type"`).
pub const MESSAGE_TYPES: [(&str, u8); 11] = [
    ("hello", type_id::HELLO),
    ("hello_ack", type_id::HELLO_ACK),
    ("describe_get", type_id::DESCRIBE_GET),
    ("describe", type_id::DESCRIBE),
    ("sensor", type_id::SENSOR),
    ("command", type_id::COMMAND),
    ("param_get", type_id::PARAM_GET),
    ("param_set", type_id::PARAM_SET),
    ("param_value", type_id::PARAM_VALUE),
    ("fault", type_id::FAULT),
    ("heartbeat", type_id::HEARTBEAT),
];

/// The snake_case name of a message type id (see [`MESSAGE_TYPES`]), `None` if unknown.
pub const fn message_type_name(id: u8) -> Option<&'static str> {
    let mut i = 0;
    while i < MESSAGE_TYPES.len() {
        if MESSAGE_TYPES[i].1 == id {
            return Some(MESSAGE_TYPES[i].0);
        }
        i += 1;
    }
    None
}

/// The type id of the message type called `name` (see [`MESSAGE_TYPES`]), `None` if unknown.
pub const fn message_type_id(name: &str) -> Option<u8> {
    let mut i = 0;
    while i < MESSAGE_TYPES.len() {
        if str_eq(MESSAGE_TYPES[i].0, name) {
            return Some(MESSAGE_TYPES[i].1);
        }
        i += 1;
    }
    None
}

/// Bytes on the wire (delimiter included) of a serial frame of message type `id`, `None` if
/// the type is unknown. Every type has one length.
pub const fn frame_len_of(id: u8) -> Option<usize> {
    match payload_len_of(id) {
        Some(n) => Some(frame_len_for_payload(n)),
        None => None,
    }
}

const fn known_frame_len(id: u8) -> usize {
    match frame_len_of(id) {
        Some(n) => n,
        None => 0, // unreachable for the ids below; a unit test checks every constant
    }
}

/// Bytes on the wire of a serial [`Hello`](crate::Hello) frame.
pub const HELLO_FRAME_LEN: usize = known_frame_len(type_id::HELLO);
/// Bytes on the wire of a serial [`HelloAck`](crate::HelloAck) frame.
pub const HELLO_ACK_FRAME_LEN: usize = known_frame_len(type_id::HELLO_ACK);
/// Bytes on the wire of a serial [`DescribeGet`](crate::DescribeGet) frame.
pub const DESCRIBE_GET_FRAME_LEN: usize = known_frame_len(type_id::DESCRIBE_GET);
/// Bytes on the wire of a serial [`Describe`](crate::Describe) frame.
pub const DESCRIBE_FRAME_LEN: usize = known_frame_len(type_id::DESCRIBE);
/// Bytes on the wire of a serial [`Sensor`](crate::Sensor) frame (the largest frame).
pub const SENSOR_FRAME_LEN: usize = known_frame_len(type_id::SENSOR);
/// Bytes on the wire of a serial [`Command`](crate::Command) frame.
pub const COMMAND_FRAME_LEN: usize = known_frame_len(type_id::COMMAND);
/// Bytes on the wire of a serial [`ParamGet`](crate::ParamGet) frame.
pub const PARAM_GET_FRAME_LEN: usize = known_frame_len(type_id::PARAM_GET);
/// Bytes on the wire of a serial [`ParamSet`](crate::ParamSet) frame.
pub const PARAM_SET_FRAME_LEN: usize = known_frame_len(type_id::PARAM_SET);
/// Bytes on the wire of a serial [`ParamValue`](crate::ParamValue) frame.
pub const PARAM_VALUE_FRAME_LEN: usize = known_frame_len(type_id::PARAM_VALUE);
/// Bytes on the wire of a serial [`Fault`](crate::Fault) frame.
pub const FAULT_FRAME_LEN: usize = known_frame_len(type_id::FAULT);
/// Bytes on the wire of a serial [`Heartbeat`](crate::Heartbeat) frame.
pub const HEARTBEAT_FRAME_LEN: usize = known_frame_len(type_id::HEARTBEAT);
