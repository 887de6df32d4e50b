//! `ismc-proto`: the wire protocol between the twmr host and a two-wheeled robot's MCU.
//!
//! `#![no_std]`, no allocation, no panics on any input. It provides:
//!
//! * [`Message`]: fixed little-endian payloads `[type id][fields]` ([`Message::encode_payload`],
//!   [`Message::decode_payload`]), each type with exactly one legal length;
//! * serial framing: `COBS(payload ++ link seq u8 ++ CRC-32C LE) ++ 0x00` ([`encode_frame`])
//!   and a streaming, self-resynchronising [`FrameDecoder`] with counters;
//! * CAN: a per-node 11-bit id map, single-frame messages ([`can_encode`], [`can_decode`]), the
//!   classic [`Sensor`] as self-contained cyclic frames ([`CanSensorSender`],
//!   [`CanSensorCollector`]), a one-frame CAN FD sensor layout ([`can_encode_sensor_fd`]), a
//!   node's whole receive side, [`CanReceiver`], and the bus budget of a tick
//!   ([`CAN_CLASSIC_CYCLE`], [`can_max_tick_rate_hz`]);
//! * a handshake: [`Hello`] / [`HelloAck`] carry [`PROTOCOL_VERSION`], [`SCHEMA_HASH`] and a
//!   nonce; both sides refuse a peer whose version or schema differs;
//! * the protocol's facts in one home, for hosts to read instead of copying: parameter names,
//!   units, descriptions and allowed ranges ([`ParamId::range`], checked by the firmware with
//!   [`ParamId::accepts`]), names of enum values, flag and capability bits ([`STATUS_BITS`],
//!   [`CMD_FLAG_BITS`], [`CAPABILITY_BITS`], [`MESSAGE_TYPES`]) and frame lengths
//!   ([`frame_len_of`], [`SENSOR_FRAME_LEN`], ...).
//!
//! The full specification, byte tables and worked examples are in `firmware-bridge/PROTOCOL.md`.
//!
//! ```
//! use ismc_proto::{encode_frame, Command, FrameDecoder, Message, MAX_FRAME_LEN, cmd_flags};
//!
//! // Host side: encode a command with link sequence number 42.
//! let cmd = Message::Command(Command {
//!     tick: 7, // answers the Sensor of tick 7
//!     duty_left: Command::duty_from_f32(0.25).unwrap(),
//!     duty_right: Command::duty_from_f32(-0.25).unwrap(),
//!     flags: cmd_flags::ARM,
//! });
//! let mut wire = [0u8; MAX_FRAME_LEN];
//! let n = encode_frame(&cmd, 42, &mut wire).unwrap();
//!
//! // MCU side: push received bytes one at a time; garbage before the frame is skipped.
//! let mut dec = FrameDecoder::new();
//! let mut got = None;
//! for &b in [0x13, 0x37, 0x00].iter().chain(&wire[..n]) {
//!     if let Some(Ok((seq, msg))) = dec.push(b) {
//!         got = Some((seq, msg));
//!     }
//! }
//! assert_eq!(got, Some((42, cmd)));
//! assert_eq!(dec.stats().frames_ok, 1);
//! ```
#![no_std]
#![warn(missing_docs)]

mod can;
mod can_budget;
mod can_rx;
mod can_sensor;
mod error;
mod facts;
mod frame;
mod msg;

pub use can::*;
pub use can_budget::*;
pub use can_rx::*;
pub use can_sensor::*;
pub use error::Error;
pub use facts::*;
pub use frame::*;
pub use msg::*;

/// Protocol version, carried in [`Hello`] and [`HelloAck`]. Bump on any incompatible change.
pub const PROTOCOL_VERSION: u16 = 1;

/// Canonical description of every layout of this protocol version, hashed into [`SCHEMA_HASH`].
///
/// Any change to a message layout, a type id, an enum value, a flag bit, the framing or the
/// CAN map must change this string (and so the hash): peers built from different schemas then
/// refuse each other at the handshake. Fields are `name:type` in wire order.
pub const SCHEMA: &str = concat!(
    "ismc-proto/1;",
    "frame=cobs(payload,seq:u8,crc32c:u32le),0x00;",
    "0x01 Hello{protocol_version:u16,schema_hash:u32,host_nonce:u32};",
    "0x02 HelloAck{protocol_version:u16,schema_hash:u32,tick_rate_hz:u16,capabilities:u32,nonce:u32};",
    "0x03 DescribeGet{};",
    "0x04 Describe{counts_per_wheel_rev:f32[2],gear_ratio:f32,encoder_sign:i8[2],pitch_axis:u8,",
    "pitch_sign:i8};",
    "0x10 Sensor{tick:u32,timestamp_us:u32,enc_left:i32,enc_right:i32,gyro:f32[3],accel:f32[3],",
    "battery_mv:u16,status:u16,faults:u16,cmd_age:u8,refused_cmds:u8};",
    "0x11 Command{tick:u16,duty_left:i16,duty_right:i16,flags:u8};",
    "0x20 ParamGet{id:u8};",
    "0x21 ParamSet{id:u8,value:u32};",
    "0x22 ParamValue{id:u8,status:u8,value:u32};",
    "0x30 Fault{code:u16,tick:u32};",
    "0x31 Heartbeat{tick:u32,uptime_ms:u32};",
    "cmd_flags{ARM=0,CLEAR_FAULTS=1,BRAKE=2,CALIBRATE=3,TAKEOVER=4};",
    "status{ARMED=0,HANDSHAKE_DONE=1,FAILSAFE_ACTIVE=2,FALLBACK_BALANCING=3,CALIBRATING=4,",
    "FAULT_LATCHED=5,DUTY_CLAMPED=6};",
    "caps{ENCODERS=0,BATTERY_SENSE=1,BRAKE=2,FALLBACK_BALANCE=3,PARAM_SAVE=4,CAN_FD=5,LOCKSTEP=6,",
    "DESCRIBE=7};",
    "FaultCode{WatchdogExpired=1,TiltLimit=2,DutySaturation=3,ImuReadError=4,EncoderError=5,",
    "HandshakeMismatch=6,NonFiniteCommand=7,LowBattery=8,LoopOverrun=9,WheelSpeedLimit=10,",
    "HoldExpired=11};",
    "ParamId{TickRateHz=1:u32,WatchdogTicks=2:u32,TiltLimitRad=3:f32,DutyMax=4:f32,FailsafeMode=5:u32,",
    "CommandMaxAgeTicks=6:u32,HoldMaxS=7:f32,GyroBiasRadS=8:f32};ParamReadOnly{GyroBiasRadS};",
    "FailsafeMode{Coast=0,Brake=1,Balance=2};",
    "ParamStatus{Ok=0,UnknownId=1,OutOfRange=2,Busy=3,ReadOnly=4};",
    "can{base%16,0x0 Command+crc8autosar,0x1 SensorStatus(tick:u32,battery_mv:u16,faults:u16)",
    "/10ticks+onfaults,0x2 SensorMotion(stamp:u8,timestamp_lo:u16,enc_left_lo:u16,",
    "enc_right_lo:u16,status:u8),0x3 SensorGyro(stamp:u8,gyro:i16[3]/2^-11,cmd_age:u8),",
    "0x4 SensorAccel(stamp:u8,accel:i16[3]/2^-9,refused_cmds:u8),0x1fd Sensor48,",
    "0x5 DescribeGet(),0x6 DescribeA(counts_per_wheel_rev:f32[2]),",
    "0x7 DescribeB(gear_ratio:f32,encoder_sign:i8[2],pitch_axis:u8,pitch_sign:i8),0x8 Fault,",
    "0x9 Heartbeat,0xA ParamReq(op,id[,value]),0xB ParamValue,",
    "0xC Hello(version:u16,schema:u32,nonce:u16),0xD HelloAckA(version:u16,schema:u32,",
    "tick_rate_hz:u16),0xE HelloAckB(capabilities:u32,nonce:u32)}"
);

/// 32-bit FNV-1a (offset basis 0x811C9DC5, prime 0x01000193) of `bytes`, usable in `const`.
pub const fn fnv1a32(bytes: &[u8]) -> u32 {
    let mut h: u32 = 0x811C_9DC5;
    let mut i = 0;
    while i < bytes.len() {
        h ^= bytes[i] as u32;
        h = h.wrapping_mul(0x0100_0193);
        i += 1;
    }
    h
}

/// FNV-1a 32 of the UTF-8 bytes of [`SCHEMA`], carried in [`Hello`] and [`HelloAck`].
pub const SCHEMA_HASH: u32 = fnv1a32(SCHEMA.as_bytes());

/// Highest tick rate (Hz) a full-duplex 8N1 UART at `baud` can carry with one [`Sensor`]
/// frame MCU -> host and one [`Command`] frame host -> MCU per tick (10 bits per byte, no
/// margin; USB-serial latency is not included).
pub const fn serial_max_tick_rate_hz(baud: u32) -> u32 {
    baud / (10 * SENSOR_FRAME_LEN as u32)
}
