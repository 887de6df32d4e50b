//! Message types and their fixed little-endian payload layouts.
//!
//! A payload is `[type id u8][fields...]`; every message type has exactly one legal length
//! (see [`Message::payload_len`]). Layouts are tabulated in `firmware-bridge/PROTOCOL.md`.

use crate::{Error, PROTOCOL_VERSION, SCHEMA_HASH};

/// Message type ids (the first payload byte).
pub mod type_id {
    /// [`Hello`](super::Hello), host -> MCU.
    pub const HELLO: u8 = 0x01;
    /// [`HelloAck`](super::HelloAck), MCU -> host.
    pub const HELLO_ACK: u8 = 0x02;
    /// [`DescribeGet`](super::DescribeGet), host -> MCU: ask for the [`Describe`](super::Describe).
    pub const DESCRIBE_GET: u8 = 0x03;
    /// [`Describe`](super::Describe), MCU -> host: the MCU's encoders and IMU mounting.
    pub const DESCRIBE: u8 = 0x04;
    /// [`Sensor`](super::Sensor), MCU -> host, once per control tick.
    pub const SENSOR: u8 = 0x10;
    /// [`Command`](super::Command), host -> MCU.
    pub const COMMAND: u8 = 0x11;
    /// [`ParamGet`](super::ParamGet), host -> MCU.
    pub const PARAM_GET: u8 = 0x20;
    /// [`ParamSet`](super::ParamSet), host -> MCU.
    pub const PARAM_SET: u8 = 0x21;
    /// [`ParamValue`](super::ParamValue), MCU -> host (reply to get and set).
    pub const PARAM_VALUE: u8 = 0x22;
    /// [`Fault`](super::Fault), MCU -> host, event.
    pub const FAULT: u8 = 0x30;
    /// [`Heartbeat`](super::Heartbeat), both directions.
    pub const HEARTBEAT: u8 = 0x31;
}

/// Capability bits of [`HelloAck::capabilities`].
pub mod caps {
    /// Wheel encoders are fitted and reported.
    pub const ENCODERS: u32 = 1 << 0;
    /// Battery voltage is measured (otherwise `battery_mv` is 0).
    pub const BATTERY_SENSE: u32 = 1 << 1;
    /// The motor driver can actively brake (short the windings).
    pub const BRAKE: u32 = 1 << 2;
    /// The MCU can run the local fallback balance loop on link loss (`FailsafeMode::Balance`).
    pub const FALLBACK_BALANCE: u32 = 1 << 3;
    /// Parameters can be saved to non-volatile memory.
    pub const PARAM_SAVE: u32 = 1 << 4;
    /// The MCU speaks the CAN FD layout.
    pub const CAN_FD: u32 = 1 << 5;
    /// The MCU ticks once per Command frame received from the host instead of on its own clock
    /// (a test device such as the virtual robot in lock-step); other frames are answered
    /// without a tick. A host must then send one Command to start it (a disarm), answer every
    /// Sensor, and may resend its last Command when an answer is lost; it must not expect
    /// wall-clock tick timing.
    pub const LOCKSTEP: u32 = 1 << 6;
    /// The MCU answers a [`DescribeGet`](super::DescribeGet) with a
    /// [`Describe`](super::Describe): its encoder counts, gear ratio, encoder signs and IMU
    /// mounting, for the host to check its robot file against before arming.
    pub const DESCRIBE: u32 = 1 << 7;
}

/// Bits of [`Command::flags`]. Bits 5..=7 are reserved and must be zero.
pub mod cmd_flags {
    /// Drive the motors. Without it the MCU applies its disarmed state (coast) and ignores duty.
    pub const ARM: u8 = 1 << 0;
    /// Clear latched faults and leave failsafe (only honoured while `ARM` is clear).
    pub const CLEAR_FAULTS: u8 = 1 << 1;
    /// Actively brake both wheels instead of applying duty.
    pub const BRAKE: u8 = 1 << 2;
    /// (Re)start the MCU's gyro-bias calibration window (only honoured while `ARM` is clear,
    /// no failsafe is running and no window is already open). The MCU sets
    /// `status::CALIBRATING` for the whole window, so the host calibrates on the same samples.
    pub const CALIBRATE: u8 = 1 << 3;
    /// With `ARM`: take over from the balance failsafe without disarming (bumpless). Only
    /// honoured while the failsafe holds the robot (`status::FALLBACK_BALANCING`) and after a
    /// handshake made since it started; ignored otherwise (plain `ARM` rules apply).
    pub const TAKEOVER: u8 = 1 << 4;
    /// All defined bits; any other bit makes the command invalid.
    pub const ALL: u8 = ARM | CLEAR_FAULTS | BRAKE | CALIBRATE | TAKEOVER;
}

/// Bits of [`Sensor::status`].
pub mod status {
    /// Motors are armed.
    pub const ARMED: u16 = 1 << 0;
    /// A `Hello`/`HelloAck` handshake succeeded since boot.
    pub const HANDSHAKE_DONE: u16 = 1 << 1;
    /// The link watchdog expired and the failsafe action is running.
    pub const FAILSAFE_ACTIVE: u16 = 1 << 2;
    /// The local fallback balance loop is in control.
    pub const FALLBACK_BALANCING: u16 = 1 << 3;
    /// Gyro bias calibration is in progress (keep the robot still).
    pub const CALIBRATING: u16 = 1 << 4;
    /// At least one fault is latched (see `Sensor::faults`).
    pub const FAULT_LATCHED: u16 = 1 << 5;
    /// The last command's duty was clamped to `DutyMax`.
    pub const DUTY_CLAMPED: u16 = 1 << 6;
}

/// Fault codes, carried by [`Fault`] events and as bits in [`Sensor::faults`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u16)]
pub enum FaultCode {
    /// No command arrived within `WatchdogTicks`.
    WatchdogExpired = 1,
    /// Tilt exceeded `TiltLimitRad`.
    TiltLimit = 2,
    /// Duty stayed saturated at `DutyMax` too long.
    DutySaturation = 3,
    /// The IMU did not answer or returned invalid data.
    ImuReadError = 4,
    /// An encoder jumped implausibly or stopped counting while driven.
    EncoderError = 5,
    /// The host's `Hello` had another protocol version or schema hash.
    HandshakeMismatch = 6,
    /// A command carried a non-finite or out-of-range value.
    NonFiniteCommand = 7,
    /// Battery voltage fell below the brownout threshold.
    LowBattery = 8,
    /// The control loop missed its deadline.
    LoopOverrun = 9,
    /// A wheel exceeded its speed limit.
    WheelSpeedLimit = 10,
    /// The balance failsafe held the robot for `HoldMaxS` and no host took over.
    HoldExpired = 11,
}

impl FaultCode {
    /// Every fault code, in code order.
    pub const ALL: [FaultCode; 11] = [
        FaultCode::WatchdogExpired,
        FaultCode::TiltLimit,
        FaultCode::DutySaturation,
        FaultCode::ImuReadError,
        FaultCode::EncoderError,
        FaultCode::HandshakeMismatch,
        FaultCode::NonFiniteCommand,
        FaultCode::LowBattery,
        FaultCode::LoopOverrun,
        FaultCode::WheelSpeedLimit,
        FaultCode::HoldExpired,
    ];

    /// The wire value.
    pub const fn code(self) -> u16 {
        self as u16
    }

    /// The code for a wire value, if it is known.
    pub const fn from_code(code: u16) -> Option<FaultCode> {
        if code >= 1 && code as usize <= Self::ALL.len() {
            Some(Self::ALL[code as usize - 1])
        } else {
            None
        }
    }

    /// This fault's bit in [`Sensor::faults`]: `1 << (code - 1)`.
    pub const fn bit(self) -> u16 {
        1 << (self as u16 - 1)
    }

    /// A human sentence saying what happened.
    pub const fn description(&self) -> &'static str {
        match self {
            FaultCode::WatchdogExpired => {
                "Link watchdog expired: no valid command arrived in time; the failsafe action ran."
            }
            FaultCode::TiltLimit => {
                "Tilt limit exceeded: the robot leaned past the configured limit and was disarmed."
            }
            FaultCode::DutySaturation => {
                "Duty saturation: the motors were held at maximum duty for too long."
            }
            FaultCode::ImuReadError => {
                "IMU read error: the inertial sensor did not answer or returned invalid data."
            }
            FaultCode::EncoderError => {
                "Encoder error: a wheel encoder jumped implausibly or stopped counting."
            }
            FaultCode::HandshakeMismatch => {
                "Handshake mismatch: the host speaks another protocol version or message schema."
            }
            FaultCode::NonFiniteCommand => {
                "Invalid command: a command carried a non-finite or out-of-range value."
            }
            FaultCode::LowBattery => {
                "Low battery: the supply voltage fell below the brownout threshold."
            }
            FaultCode::LoopOverrun => "Control loop overrun: the MCU missed its tick deadline.",
            FaultCode::WheelSpeedLimit => {
                "Wheel speed limit exceeded: a wheel spun faster than allowed."
            }
            FaultCode::HoldExpired => {
                "Hold expired: the balance failsafe held the robot for HoldMaxS and no host took \
                 over; it disarmed."
            }
        }
    }
}

/// Parameter ids for [`ParamGet`], [`ParamSet`] and [`ParamValue`].
///
/// Values travel as a raw `u32`: integer parameters as the integer, float parameters as
/// IEEE-754 single-precision bits (`f32::to_bits`). See [`ParamId::kind`]; names, units and
/// allowed ranges are [`ParamId::name`], [`ParamId::unit`] and [`ParamId::range`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum ParamId {
    /// Control tick rate in Hz (u32).
    TickRateHz = 1,
    /// Link watchdog timeout in control ticks (u32).
    WatchdogTicks = 2,
    /// Tilt limit in radians (f32) past which the MCU disarms.
    TiltLimitRad = 3,
    /// Maximum duty magnitude as a fraction of full scale, 0..=1 (f32).
    DutyMax = 4,
    /// Action on watchdog expiry (u32, see [`FailsafeMode`]).
    FailsafeMode = 5,
    /// Oldest Command, in ticks, the MCU still applies (u32; see [`Command::tick`]).
    CommandMaxAgeTicks = 6,
    /// Longest the balance failsafe holds the robot before it disarms, in seconds (f32).
    HoldMaxS = 7,
    /// The MCU's calibrated pitch-rate gyro bias in rad/s (f32, read-only: a set is answered
    /// with [`ParamStatus::ReadOnly`]); a host taking over a holding robot uses it.
    GyroBiasRadS = 8,
}

impl ParamId {
    /// Every parameter id, in id order.
    pub const ALL: [ParamId; 8] = [
        ParamId::TickRateHz,
        ParamId::WatchdogTicks,
        ParamId::TiltLimitRad,
        ParamId::DutyMax,
        ParamId::FailsafeMode,
        ParamId::CommandMaxAgeTicks,
        ParamId::HoldMaxS,
        ParamId::GyroBiasRadS,
    ];

    /// The id for a wire value, if it is known.
    pub const fn from_u8(id: u8) -> Option<ParamId> {
        if id >= 1 && id as usize <= Self::ALL.len() {
            Some(Self::ALL[id as usize - 1])
        } else {
            None
        }
    }

    /// True when the value is an `f32` carried as its bits, false for a `u32`
    /// (see [`ParamId::kind`]).
    pub const fn is_float(self) -> bool {
        matches!(self.kind(), crate::ParamKind::F32)
    }
}

/// What the MCU does when the link watchdog expires (value of `ParamId::FailsafeMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum FailsafeMode {
    /// Zero duty, windings open: a balancing robot falls over.
    Coast = 0,
    /// Short the windings: the wheels lock, the robot falls over more slowly.
    Brake = 1,
    /// Run the local fallback balance loop: hold the robot where the link was lost until a
    /// host takes over, `HoldMaxS` passes, the battery runs low or a fault latches.
    Balance = 2,
}

impl FailsafeMode {
    /// The mode for a wire value, if it is known.
    pub const fn from_u32(v: u32) -> Option<FailsafeMode> {
        match v {
            0 => Some(FailsafeMode::Coast),
            1 => Some(FailsafeMode::Brake),
            2 => Some(FailsafeMode::Balance),
            _ => None,
        }
    }
}

/// Result of a parameter request, in [`ParamValue::status`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum ParamStatus {
    /// The value is the parameter's current value (after the set, for a set).
    Ok = 0,
    /// The MCU does not know this id; `value` is 0.
    UnknownId = 1,
    /// The requested value was out of range; `value` is the unchanged current value.
    OutOfRange = 2,
    /// The parameter cannot be changed while armed; `value` is the unchanged current value.
    Busy = 3,
    /// The parameter is read-only; `value` is its current value.
    ReadOnly = 4,
}

impl ParamStatus {
    /// The status for a wire value, if it is known.
    pub const fn from_u8(v: u8) -> Option<ParamStatus> {
        match v {
            0 => Some(ParamStatus::Ok),
            1 => Some(ParamStatus::UnknownId),
            2 => Some(ParamStatus::OutOfRange),
            3 => Some(ParamStatus::Busy),
            4 => Some(ParamStatus::ReadOnly),
            _ => None,
        }
    }
}

/// Host -> MCU: opens a session. Its layout is frozen across protocol versions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Hello {
    /// The host's [`PROTOCOL_VERSION`].
    pub protocol_version: u16,
    /// The host's [`SCHEMA_HASH`].
    pub schema_hash: u32,
    /// A random number the MCU must echo in its [`HelloAck`].
    pub host_nonce: u32,
}

impl Hello {
    /// A `Hello` carrying this crate's version and schema hash.
    pub const fn new(host_nonce: u32) -> Hello {
        Hello {
            protocol_version: PROTOCOL_VERSION,
            schema_hash: SCHEMA_HASH,
            host_nonce,
        }
    }

    /// MCU side: does the host speak our protocol?
    pub const fn check(&self) -> Result<(), Error> {
        check_peer(self.protocol_version, self.schema_hash)
    }
}

/// MCU -> host: answer to [`Hello`]. Its layout is frozen across protocol versions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct HelloAck {
    /// The MCU's [`PROTOCOL_VERSION`].
    pub protocol_version: u16,
    /// The MCU's [`SCHEMA_HASH`].
    pub schema_hash: u32,
    /// The MCU's control tick rate in Hz.
    pub tick_rate_hz: u16,
    /// Capability bits, see [`caps`].
    pub capabilities: u32,
    /// The `host_nonce` of the `Hello` being answered.
    pub nonce: u32,
}

impl HelloAck {
    /// The answer to `hello` carrying this crate's version and schema hash.
    pub const fn answer(hello: &Hello, tick_rate_hz: u16, capabilities: u32) -> HelloAck {
        HelloAck {
            protocol_version: PROTOCOL_VERSION,
            schema_hash: SCHEMA_HASH,
            tick_rate_hz,
            capabilities,
            nonce: hello.host_nonce,
        }
    }

    /// Host side: is this the answer to our `Hello` from an MCU that speaks our protocol?
    pub const fn check(&self, host_nonce: u32) -> Result<(), Error> {
        if self.nonce != host_nonce {
            return Err(Error::NonceMismatch);
        }
        check_peer(self.protocol_version, self.schema_hash)
    }
}

const fn check_peer(version: u16, schema: u32) -> Result<(), Error> {
    if version != PROTOCOL_VERSION {
        Err(Error::VersionMismatch)
    } else if schema != SCHEMA_HASH {
        Err(Error::SchemaMismatch)
    } else {
        Ok(())
    }
}

/// MCU -> host: one control tick's measurements. All floats must be finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    /// Control tick counter (wraps).
    pub tick: u32,
    /// MCU clock at sampling, microseconds (wraps after about 71.6 minutes).
    pub timestamp_us: u32,
    /// Left wheel encoder count (signed, forward positive, wraps).
    pub enc_left: i32,
    /// Right wheel encoder count (signed, forward positive, wraps).
    pub enc_right: i32,
    /// Angular rate about body x, y, z in rad/s.
    pub gyro: [f32; 3],
    /// Specific force along body x, y, z in m/s^2.
    pub accel: [f32; 3],
    /// Battery voltage in millivolts (0 when not measured).
    pub battery_mv: u16,
    /// Status bits, see [`status`].
    pub status: u16,
    /// Latched fault bits, [`FaultCode::bit`] of each latched fault.
    pub faults: u16,
    /// Age, in ticks, of the Command applied on this tick: this tick's number minus one (the
    /// tick of the newest Sensor sent before it) minus the tick the Command names (see
    /// [`Command::tick`]). 0 means the host answered the newest Sensor in time. 255
    /// ([`Sensor::NO_COMMAND`]) when no fresh Command was applied on this tick.
    pub cmd_age: u8,
    /// Commands refused since boot, wrapping: stale (older than `CommandMaxAgeTicks`), not
    /// newer than the last one applied (a duplicate or a replay), naming a tick not yet sent,
    /// or carrying a forbidden value.
    pub refused_cmds: u8,
}

impl Sensor {
    /// [`Sensor::cmd_age`] when no fresh Command was applied on the tick.
    pub const NO_COMMAND: u8 = 255;

    /// Battery voltage in volts.
    pub fn battery_volts(&self) -> f32 {
        f32::from(self.battery_mv) / 1000.0
    }
}

/// Host -> MCU: wheel duty for the next tick. Also feeds the link watchdog.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Command {
    /// The low 16 bits of the [`Sensor::tick`] this command answers (its freshness: the MCU
    /// refuses an ARM, CLEAR_FAULTS or CALIBRATE command older than `CommandMaxAgeTicks` or
    /// not newer than the last one it applied).
    pub tick: u16,
    /// Left duty in units of 1/32767 of full scale, -32767..=32767 (-32768 is invalid).
    pub duty_left: i16,
    /// Right duty in units of 1/32767 of full scale, -32767..=32767 (-32768 is invalid).
    pub duty_right: i16,
    /// Flag bits, see [`cmd_flags`]; reserved bits must be zero.
    pub flags: u8,
}

impl Command {
    /// Full-scale duty in wire units.
    pub const DUTY_FULL_SCALE: i16 = 32767;

    /// Converts a duty fraction (-1..=1, clamped) into wire units; `None` if it is not finite.
    pub fn duty_from_f32(x: f32) -> Option<i16> {
        if !x.is_finite() {
            return None;
        }
        let c = x.clamp(-1.0, 1.0) * f32::from(Self::DUTY_FULL_SCALE);
        // Round half away from zero without libm; |c| <= 32767 so the cast cannot saturate.
        let r = if c >= 0.0 { c + 0.5 } else { c - 0.5 };
        Some(r as i16)
    }

    /// Converts wire units into a duty fraction.
    pub fn duty_to_f32(d: i16) -> f32 {
        f32::from(d) / f32::from(Self::DUTY_FULL_SCALE)
    }
}

/// Host -> MCU: read a parameter; answered by [`ParamValue`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ParamGet {
    /// Raw parameter id (see [`ParamId`]); unknown ids are answered with `UnknownId`.
    pub id: u8,
}

/// Host -> MCU: write a parameter; answered by [`ParamValue`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ParamSet {
    /// Raw parameter id (see [`ParamId`]).
    pub id: u8,
    /// Raw value: `u32`, or `f32` bits for float parameters.
    pub value: u32,
}

impl ParamSet {
    /// A set of a float parameter.
    pub fn float(id: ParamId, value: f32) -> ParamSet {
        ParamSet {
            id: id as u8,
            value: value.to_bits(),
        }
    }

    /// A set of an integer parameter.
    pub fn int(id: ParamId, value: u32) -> ParamSet {
        ParamSet {
            id: id as u8,
            value,
        }
    }
}

/// MCU -> host: a parameter's value, answer to [`ParamGet`] and [`ParamSet`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ParamValue {
    /// Raw parameter id, as requested.
    pub id: u8,
    /// Outcome of the request.
    pub status: ParamStatus,
    /// Raw current value: `u32`, or `f32` bits for float parameters.
    pub value: u32,
}

impl ParamValue {
    /// The value read as `f32` bits.
    pub fn value_f32(&self) -> f32 {
        f32::from_bits(self.value)
    }
}

/// MCU -> host: a fault was raised (sent once per occurrence; also latched in `Sensor::faults`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Fault {
    /// What happened.
    pub code: FaultCode,
    /// Control tick at which it happened.
    pub tick: u32,
}

impl Fault {
    /// The sentence for this fault's code.
    pub const fn description(&self) -> &'static str {
        self.code.description()
    }
}

/// Liveness in either direction, e.g. while disarmed and no commands flow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Heartbeat {
    /// The sender's control tick (host: its loop counter).
    pub tick: u32,
    /// The sender's uptime in milliseconds (wraps).
    pub uptime_ms: u32,
}

/// Host -> MCU: ask for the MCU's [`Describe`]. It has no fields. Only an MCU announcing
/// [`caps::DESCRIBE`] answers it, after a matching handshake (like a [`ParamGet`]); it never
/// ticks a lock-step MCU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct DescribeGet;

/// MCU -> host: how the MCU's raw readings relate to the robot, the numbers a host converts
/// with (PROTOCOL.md section 10). Sent once per [`DescribeGet`], not per tick.
///
/// The [`Sensor`] carries the IMU in SI units already mapped to body axes, so no IMU
/// sensitivity is needed; what can disagree with a robot file is which body axis is the pitch
/// axis and its sign.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Describe {
    /// Encoder counts per **wheel** revolution, after quadrature decoding, `[left, right]`:
    /// the motor-shaft counts per motor turn times the gear ratio [counts/rev]. Finite, > 0.
    pub counts_per_wheel_rev: [f32; 2],
    /// Gear ratio the MCU's own estimator uses: motor turns per wheel turn [1]. Finite, > 0.
    pub gear_ratio: f32,
    /// Sign that turns each raw encoder count into forward-positive travel, `[left, right]`:
    /// +1 when it counts up as the wheel turns forward, -1 when it is wired to count down.
    /// The MCU does not apply it to `Sensor.enc_*`; a host must. +1 or -1.
    pub encoder_sign: [i8; 2],
    /// Index (0, 1, 2 = body x, y, z) of the `Sensor.gyro` axis that carries the pitch rate.
    /// This protocol version puts it at 1 (body y); an MCU reporting another index has a board
    /// axis map the host cannot use.
    pub pitch_axis: u8,
    /// Sign that turns `Sensor.gyro[pitch_axis]` into the body pitching further forward: +1 or
    /// -1.
    pub pitch_sign: i8,
}

impl Describe {
    /// True when every field holds an allowed value (finite positive counts and gear ratio,
    /// signs of +-1, a pitch axis of 0..=2).
    pub fn valid(&self) -> bool {
        let pos = |x: f32| x.is_finite() && x > 0.0;
        let sign = |s: i8| s == 1 || s == -1;
        pos(self.counts_per_wheel_rev[0])
            && pos(self.counts_per_wheel_rev[1])
            && pos(self.gear_ratio)
            && sign(self.encoder_sign[0])
            && sign(self.encoder_sign[1])
            && self.pitch_axis <= 2
            && sign(self.pitch_sign)
    }
}

/// Any protocol message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// See [`Hello`].
    Hello(Hello),
    /// See [`HelloAck`].
    HelloAck(HelloAck),
    /// See [`DescribeGet`].
    DescribeGet(DescribeGet),
    /// See [`Describe`].
    Describe(Describe),
    /// See [`Sensor`].
    Sensor(Sensor),
    /// See [`Command`].
    Command(Command),
    /// See [`ParamGet`].
    ParamGet(ParamGet),
    /// See [`ParamSet`].
    ParamSet(ParamSet),
    /// See [`ParamValue`].
    ParamValue(ParamValue),
    /// See [`Fault`].
    Fault(Fault),
    /// See [`Heartbeat`].
    Heartbeat(Heartbeat),
}

/// Length of the largest payload (a [`Sensor`]), type byte included.
pub const MAX_PAYLOAD_LEN: usize = 49;

/// Exact payload length (type byte included) of a message type id, `None` if unknown.
pub const fn payload_len_of(id: u8) -> Option<usize> {
    match id {
        type_id::HELLO => Some(11),
        type_id::HELLO_ACK => Some(17),
        type_id::DESCRIBE_GET => Some(1),
        type_id::DESCRIBE => Some(17),
        type_id::SENSOR => Some(49),
        type_id::COMMAND => Some(8),
        type_id::PARAM_GET => Some(2),
        type_id::PARAM_SET => Some(6),
        type_id::PARAM_VALUE => Some(7),
        type_id::FAULT => Some(7),
        type_id::HEARTBEAT => Some(9),
        _ => None,
    }
}

struct W<'a> {
    b: &'a mut [u8],
    p: usize,
}

impl W<'_> {
    fn put(&mut self, bytes: &[u8]) {
        self.b[self.p..self.p + bytes.len()].copy_from_slice(bytes);
        self.p += bytes.len();
    }
    fn u8(&mut self, v: u8) {
        self.put(&[v]);
    }
    fn u16(&mut self, v: u16) {
        self.put(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.put(&v.to_le_bytes());
    }
    fn i16(&mut self, v: i16) {
        self.put(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.put(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.put(&v.to_le_bytes());
    }
}

struct R<'a> {
    b: &'a [u8],
    p: usize,
}

impl R<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.b[self.p..self.p + N]);
        self.p += N;
        a
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.take())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
}

fn finite3(v: &[f32; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn command_valid(c: &Command) -> bool {
    c.flags & !cmd_flags::ALL == 0 && c.duty_left != i16::MIN && c.duty_right != i16::MIN
}

impl Message {
    /// This message's type id (first payload byte).
    pub const fn type_id(&self) -> u8 {
        match self {
            Message::Hello(_) => type_id::HELLO,
            Message::HelloAck(_) => type_id::HELLO_ACK,
            Message::DescribeGet(_) => type_id::DESCRIBE_GET,
            Message::Describe(_) => type_id::DESCRIBE,
            Message::Sensor(_) => type_id::SENSOR,
            Message::Command(_) => type_id::COMMAND,
            Message::ParamGet(_) => type_id::PARAM_GET,
            Message::ParamSet(_) => type_id::PARAM_SET,
            Message::ParamValue(_) => type_id::PARAM_VALUE,
            Message::Fault(_) => type_id::FAULT,
            Message::Heartbeat(_) => type_id::HEARTBEAT,
        }
    }

    /// Exact payload length of this message, type byte included.
    pub const fn payload_len(&self) -> usize {
        match payload_len_of(self.type_id()) {
            Some(n) => n,
            None => 0, // unreachable: every variant has a length
        }
    }

    /// Checks the field values the protocol forbids (see [`Error::BadValue`]).
    pub fn validate(&self) -> Result<(), Error> {
        let ok = match self {
            Message::Sensor(s) => finite3(&s.gyro) && finite3(&s.accel),
            Message::Command(c) => command_valid(c),
            Message::Describe(d) => d.valid(),
            _ => true,
        };
        if ok {
            Ok(())
        } else {
            Err(Error::BadValue)
        }
    }

    /// Writes the payload (type byte first) into `buf` and returns its length.
    ///
    /// Fails with [`Error::BufferTooSmall`] or, for forbidden field values, [`Error::BadValue`].
    pub fn encode_payload(&self, buf: &mut [u8]) -> Result<usize, Error> {
        let n = self.payload_len();
        if buf.len() < n {
            return Err(Error::BufferTooSmall);
        }
        self.validate()?;
        let mut w = W { b: buf, p: 0 };
        w.u8(self.type_id());
        match self {
            Message::Hello(m) => {
                w.u16(m.protocol_version);
                w.u32(m.schema_hash);
                w.u32(m.host_nonce);
            }
            Message::HelloAck(m) => {
                w.u16(m.protocol_version);
                w.u32(m.schema_hash);
                w.u16(m.tick_rate_hz);
                w.u32(m.capabilities);
                w.u32(m.nonce);
            }
            Message::DescribeGet(_) => {}
            Message::Describe(m) => {
                w.f32(m.counts_per_wheel_rev[0]);
                w.f32(m.counts_per_wheel_rev[1]);
                w.f32(m.gear_ratio);
                w.u8(m.encoder_sign[0] as u8);
                w.u8(m.encoder_sign[1] as u8);
                w.u8(m.pitch_axis);
                w.u8(m.pitch_sign as u8);
            }
            Message::Sensor(m) => {
                w.u32(m.tick);
                w.u32(m.timestamp_us);
                w.i32(m.enc_left);
                w.i32(m.enc_right);
                for v in m.gyro {
                    w.f32(v);
                }
                for v in m.accel {
                    w.f32(v);
                }
                w.u16(m.battery_mv);
                w.u16(m.status);
                w.u16(m.faults);
                w.u8(m.cmd_age);
                w.u8(m.refused_cmds);
            }
            Message::Command(m) => {
                w.u16(m.tick);
                w.i16(m.duty_left);
                w.i16(m.duty_right);
                w.u8(m.flags);
            }
            Message::ParamGet(m) => w.u8(m.id),
            Message::ParamSet(m) => {
                w.u8(m.id);
                w.u32(m.value);
            }
            Message::ParamValue(m) => {
                w.u8(m.id);
                w.u8(m.status as u8);
                w.u32(m.value);
            }
            Message::Fault(m) => {
                w.u16(m.code.code());
                w.u32(m.tick);
            }
            Message::Heartbeat(m) => {
                w.u32(m.tick);
                w.u32(m.uptime_ms);
            }
        }
        debug_assert_eq!(w.p, n);
        Ok(n)
    }

    /// Parses a payload (type byte first). The length must be exactly the type's length.
    ///
    /// Fails with [`Error::UnknownType`], [`Error::BadLength`] or [`Error::BadValue`].
    pub fn decode_payload(buf: &[u8]) -> Result<Message, Error> {
        let t = *buf.first().ok_or(Error::BadLength)?;
        let n = payload_len_of(t).ok_or(Error::UnknownType)?;
        if buf.len() != n {
            return Err(Error::BadLength);
        }
        let mut r = R { b: buf, p: 1 };
        let m = match t {
            type_id::HELLO => Message::Hello(Hello {
                protocol_version: r.u16(),
                schema_hash: r.u32(),
                host_nonce: r.u32(),
            }),
            type_id::HELLO_ACK => Message::HelloAck(HelloAck {
                protocol_version: r.u16(),
                schema_hash: r.u32(),
                tick_rate_hz: r.u16(),
                capabilities: r.u32(),
                nonce: r.u32(),
            }),
            type_id::DESCRIBE_GET => Message::DescribeGet(DescribeGet),
            type_id::DESCRIBE => Message::Describe(Describe {
                counts_per_wheel_rev: [r.f32(), r.f32()],
                gear_ratio: r.f32(),
                encoder_sign: [r.u8() as i8, r.u8() as i8],
                pitch_axis: r.u8(),
                pitch_sign: r.u8() as i8,
            }),
            type_id::SENSOR => Message::Sensor(Sensor {
                tick: r.u32(),
                timestamp_us: r.u32(),
                enc_left: r.i32(),
                enc_right: r.i32(),
                gyro: [r.f32(), r.f32(), r.f32()],
                accel: [r.f32(), r.f32(), r.f32()],
                battery_mv: r.u16(),
                status: r.u16(),
                faults: r.u16(),
                cmd_age: r.u8(),
                refused_cmds: r.u8(),
            }),
            type_id::COMMAND => Message::Command(Command {
                tick: r.u16(),
                duty_left: r.i16(),
                duty_right: r.i16(),
                flags: r.u8(),
            }),
            type_id::PARAM_GET => Message::ParamGet(ParamGet { id: r.u8() }),
            type_id::PARAM_SET => Message::ParamSet(ParamSet {
                id: r.u8(),
                value: r.u32(),
            }),
            type_id::PARAM_VALUE => Message::ParamValue(ParamValue {
                id: r.u8(),
                status: ParamStatus::from_u8(r.u8()).ok_or(Error::BadValue)?,
                value: r.u32(),
            }),
            type_id::FAULT => Message::Fault(Fault {
                code: FaultCode::from_code(r.u16()).ok_or(Error::BadValue)?,
                tick: r.u32(),
            }),
            type_id::HEARTBEAT => Message::Heartbeat(Heartbeat {
                tick: r.u32(),
                uptime_ms: r.u32(),
            }),
            _ => return Err(Error::UnknownType),
        };
        debug_assert_eq!(r.p, n);
        m.validate()?;
        Ok(m)
    }
}
