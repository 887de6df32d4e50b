//! The processor-in-the-loop (PIL) peripheral link: how a board port that runs in an emulator
//! (`boards/qemu-m0`) gets its encoders, IMU and battery from a plant process on the host, and
//! hands its motor outputs back, one control tick at a time.
//!
//! The wire protocol to the host stays on the board's UART, untouched; this link is a second
//! channel, to the plant only. Its frames are framed like the protocol's
//! (`COBS(kind || body || crc32c_le) || 0x00`, with [`ismc_proto::CRC32C`]), but they are not
//! protocol messages: they never reach a host, and they may be longer than 254 bytes
//! ([`Msg::Config`]).
//!
//! | kind | message | direction | body |
//! |---|---|---|---|
//! | `B` | [`Msg::Boot`] | MCU -> plant | `version u16, schema_hash u32` ([`PIL_VERSION`], [`ismc_proto::SCHEMA_HASH`]) |
//! | `C` | [`Msg::Config`] | plant -> MCU | the whole [`FirmwareConfig`], field by field ([`CONFIG_LEN`] bytes) |
//! | `A` | [`Msg::Ready`] | MCU -> plant | empty: the firmware took the configuration; later, a probe's byte is written |
//! | `R` | [`Msg::Refused`] | MCU -> plant | UTF-8 text: why the firmware refused it |
//! | `P` | [`Msg::Probe`] | plant -> MCU | empty: write one `0x00` on the protocol UART (a start-up flush PROTOCOL.md allows) |
//! | `G` | [`Msg::Go`] | plant -> MCU | empty: start ticking |
//! | `S` | [`Msg::Sample`] | plant -> MCU | `now_us u32, enc i32[2], imu_ok u8, gyro f32[3], accel f32[3], battery_v f32` |
//! | `D` | [`Msg::Drive`] | MCU -> plant | `(output u8, duty f32)[2], status u16, faults u16` |
//! | `X` | [`Msg::Panic`] | MCU -> plant | UTF-8 text: the panic message, before the MCU stops |
//!
//! Lock-step: after `Go` the plant sends the sample of tick 0. The MCU waits for one complete
//! host frame on its UART, ticks with that sample and that frame, sends `Drive` (the outputs
//! [`crate::Board::drive`] was given and the status and fault bits after the tick), then writes
//! its protocol frames to the UART. The plant answers each `Drive` by advancing one period and
//! sending the next tick's sample. So the MCU ticks once per host frame, as the virtual robot
//! does in lock-step, and the emulator's speed never shows in the result.
//!
//! Every number crosses as its IEEE-754 bits (little-endian), so the firmware in the emulator
//! sees exactly the `f32` sensor values and the configuration the in-process virtual robot's
//! firmware sees.

use crate::board::Board;
use crate::config::{FallbackConfig, FirmwareConfig};
use crate::imu::ImuReading;
use crate::motor::MotorOutput;
use ismc_core::{DriveConfig, EstimatorConfig, MotorParams, PhysicalParams};
use ismc_proto::{FailsafeMode, CRC32C};

/// Version of this link's layouts, checked at boot.
pub const PIL_VERSION: u16 = 1;

/// Message kinds (the first byte of a frame).
pub mod kind {
    /// MCU -> plant: booted.
    pub const BOOT: u8 = b'B';
    /// Plant -> MCU: the firmware configuration.
    pub const CONFIG: u8 = b'C';
    /// MCU -> plant: configuration taken (and, after that, a probe answered).
    pub const READY: u8 = b'A';
    /// MCU -> plant: configuration refused.
    pub const REFUSED: u8 = b'R';
    /// Plant -> MCU: write one 0x00 on the protocol UART.
    pub const PROBE: u8 = b'P';
    /// Plant -> MCU: start ticking.
    pub const GO: u8 = b'G';
    /// Plant -> MCU: one tick's peripherals.
    pub const SAMPLE: u8 = b'S';
    /// MCU -> plant: one tick's motor outputs and firmware state.
    pub const DRIVE: u8 = b'D';
    /// MCU -> plant: the firmware panicked.
    pub const PANIC: u8 = b'X';
}

/// Bytes of an encoded [`FirmwareConfig`].
pub const CONFIG_LEN: usize = 19 * 4 + 2 + 7 * 8 + 11 * 8 + 10 * 8 + 4 + 2 + 5 * 8;
/// Longest text a [`Msg::Refused`] or [`Msg::Panic`] carries [bytes]; longer text is cut.
pub const TEXT_LEN: usize = 160;
/// Longest un-stuffed frame: kind, the largest body, CRC.
pub const MAX_RAW_LEN: usize = 1 + CONFIG_LEN + 4;
/// Longest frame on the wire, delimiter included.
pub const MAX_WIRE_LEN: usize = cobs::max_encoding_length(MAX_RAW_LEN) + 1;

/// A short text (a refusal or a panic message), cut to [`TEXT_LEN`] bytes.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Text {
    buf: [u8; TEXT_LEN],
    len: usize,
}

impl Text {
    /// `s` cut to [`TEXT_LEN`] bytes (at a character boundary).
    pub fn new(s: &str) -> Self {
        let mut t = Self::default();
        let _ = core::fmt::Write::write_str(&mut t, s);
        t
    }

    /// The text.
    pub fn as_str(&self) -> &str {
        core::str::from_utf8(&self.buf[..self.len]).unwrap_or("(not UTF-8)")
    }
}

impl Default for Text {
    fn default() -> Self {
        Self {
            buf: [0; TEXT_LEN],
            len: 0,
        }
    }
}

impl core::fmt::Debug for Text {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        core::fmt::Debug::fmt(self.as_str(), f)
    }
}

/// Appends, cutting at [`TEXT_LEN`] bytes on a character boundary (never an error, so a panic
/// handler can format into it).
impl core::fmt::Write for Text {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        for ch in s.chars() {
            let mut b = [0u8; 4];
            let e = ch.encode_utf8(&mut b).as_bytes();
            if self.len + e.len() > TEXT_LEN {
                break;
            }
            self.buf[self.len..self.len + e.len()].copy_from_slice(e);
            self.len += e.len();
        }
        Ok(())
    }
}

/// One tick's peripherals, as the plant sampled them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// The MCU clock at sampling [us] (the plant owns time in lock-step).
    pub now_us: u32,
    /// Encoder counts `[left, right]`.
    pub encoders: [i32; 2],
    /// The IMU reading in body axes, `None` for a failed read.
    pub imu: Option<ImuReading>,
    /// Battery voltage [V] (0 = not measured).
    pub battery_v: f32,
}

/// One tick's motor outputs and the firmware's state after the tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Drive {
    /// What [`Board::drive`] was given `[left, right]`.
    pub outputs: [MotorOutput; 2],
    /// `Sensor.status` bits after the tick.
    pub status: u16,
    /// Latched fault bits after the tick.
    pub faults: u16,
}

/// A message of the PIL link (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
// The Config variant is the whole FirmwareConfig; there is no allocator to box it on the MCU,
// and one Msg is alive at a time (decoded, handled, dropped).
#[allow(clippy::large_enum_variant)]
pub enum Msg {
    /// The MCU booted; its link version and protocol schema hash.
    Boot {
        /// [`PIL_VERSION`] of the MCU.
        version: u16,
        /// [`ismc_proto::SCHEMA_HASH`] of the MCU.
        schema_hash: u32,
    },
    /// The firmware configuration.
    Config(FirmwareConfig),
    /// The firmware took the configuration.
    Ready,
    /// The firmware refused the configuration, and why.
    Refused(Text),
    /// Write one 0x00 on the protocol UART.
    Probe,
    /// Start ticking.
    Go,
    /// One tick's peripherals.
    Sample(Sample),
    /// One tick's outputs.
    Drive(Drive),
    /// The firmware panicked, with the message.
    Panic(Text),
}

/// Why a frame was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PilError {
    /// COBS did not decode, or the frame was longer than [`MAX_WIRE_LEN`].
    Framing,
    /// The CRC-32C did not match.
    Crc,
    /// An unknown kind, a body of the wrong length or a field out of its range.
    Payload,
    /// The output buffer is shorter than [`MAX_WIRE_LEN`].
    BufferTooSmall,
}

impl core::fmt::Display for PilError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            PilError::Framing => "a PIL link frame did not decode (COBS or length)",
            PilError::Crc => "a PIL link frame failed its CRC-32C",
            PilError::Payload => "a PIL link frame had an unknown kind or a malformed body",
            PilError::BufferTooSmall => "the PIL link output buffer is too small",
        })
    }
}

impl core::error::Error for PilError {}

struct Wr<'a> {
    buf: &'a mut [u8],
    n: usize,
}

impl Wr<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.n..self.n + b.len()].copy_from_slice(b);
        self.n += b.len();
    }
    fn u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }
    fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.u32(v.to_bits());
    }
    fn f64(&mut self, v: f64) {
        self.bytes(&v.to_bits().to_le_bytes());
    }
    fn f64s(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }
}

struct Rd<'a> {
    buf: &'a [u8],
    n: usize,
}

impl Rd<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], PilError> {
        let b = self.buf.get(self.n..self.n + N).ok_or(PilError::Payload)?;
        self.n += N;
        let mut out = [0u8; N];
        out.copy_from_slice(b);
        Ok(out)
    }
    fn u8(&mut self) -> Result<u8, PilError> {
        Ok(self.take::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, PilError> {
        self.take().map(u16::from_le_bytes)
    }
    fn u32(&mut self) -> Result<u32, PilError> {
        self.take().map(u32::from_le_bytes)
    }
    fn i32(&mut self) -> Result<i32, PilError> {
        self.take().map(i32::from_le_bytes)
    }
    fn f32(&mut self) -> Result<f32, PilError> {
        self.u32().map(f32::from_bits)
    }
    fn f64(&mut self) -> Result<f64, PilError> {
        self.take().map(|b| f64::from_bits(u64::from_le_bytes(b)))
    }
    fn f64x2(&mut self) -> Result<[f64; 2], PilError> {
        Ok([self.f64()?, self.f64()?])
    }
    fn f64x4(&mut self) -> Result<[f64; 4], PilError> {
        Ok([self.f64()?, self.f64()?, self.f64()?, self.f64()?])
    }
    fn f32x3(&mut self) -> Result<[f32; 3], PilError> {
        Ok([self.f32()?, self.f32()?, self.f32()?])
    }
    fn flag(&mut self) -> Result<bool, PilError> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(PilError::Payload),
        }
    }
    fn done(&self) -> Result<(), PilError> {
        if self.n == self.buf.len() {
            Ok(())
        } else {
            Err(PilError::Payload)
        }
    }
}

// The configuration is written by destructuring every struct without `..`, so a field added to
// any of them fails to compile here until the link carries it.
fn put_config(w: &mut Wr<'_>, c: &FirmwareConfig) {
    let FirmwareConfig {
        tick_rate_hz,
        watchdog_ticks,
        tilt_limit_rad,
        duty_max,
        failsafe_mode,
        command_max_age_ticks,
        hold_max_s,
        heartbeat_every_ticks,
        capabilities,
        gyro_calibration_ticks,
        imu_error_limit,
        saturation_limit_ticks,
        low_battery_v,
        low_battery_ticks,
        overrun_factor,
        max_encoder_step_counts,
        encoder_stall_ticks,
        encoder_stall_duty,
        wheel_speed_limit_rad_s,
        ack_mismatched_hello,
        fixed_tick_rate,
        model,
        estimator,
        drive,
        fallback,
    } = *c;
    for v in [tick_rate_hz, watchdog_ticks] {
        w.u32(v);
    }
    w.f32(tilt_limit_rad);
    w.f32(duty_max);
    for v in [
        failsafe_mode as u32,
        command_max_age_ticks,
        hold_max_s.to_bits(),
        heartbeat_every_ticks,
        capabilities,
        gyro_calibration_ticks,
        imu_error_limit,
        saturation_limit_ticks,
    ] {
        w.u32(v);
    }
    w.f32(low_battery_v);
    w.u32(low_battery_ticks);
    w.f32(overrun_factor);
    w.u32(max_encoder_step_counts);
    w.u32(encoder_stall_ticks);
    w.f32(encoder_stall_duty);
    w.f32(wheel_speed_limit_rad_s);
    w.u8(u8::from(ack_mismatched_hello));
    w.u8(u8::from(fixed_tick_rate));
    let PhysicalParams {
        body_mass_kg,
        com_height_m,
        wheel_radius_m,
        body_inertia_kgm2,
        wheel_mass_kg,
        wheel_inertia_kgm2,
        gravity_mps2,
    } = model;
    w.f64s(&[
        body_mass_kg,
        com_height_m,
        wheel_radius_m,
        body_inertia_kgm2,
        wheel_mass_kg,
        wheel_inertia_kgm2,
        gravity_mps2,
    ]);
    let EstimatorConfig {
        wheel_radius_m,
        gear_ratio,
        encoder_counts_per_rev,
        encoder_sign,
        gyro_sign,
        gyro_bias_rad_s,
        complementary_tau_s,
        speed_cutoff_hz,
        accel_cutoff_hz,
        accel_pitch_offset_rad,
    } = estimator;
    w.f64s(&[
        wheel_radius_m,
        gear_ratio,
        encoder_counts_per_rev,
        encoder_sign[0],
        encoder_sign[1],
        gyro_sign,
        gyro_bias_rad_s,
        complementary_tau_s,
        speed_cutoff_hz,
        accel_cutoff_hz,
        accel_pitch_offset_rad,
    ]);
    let DriveConfig {
        motor,
        duty_max,
        deadband_duty,
        pwm_resolution_counts,
        battery_compensation,
        nominal_battery_v,
        back_emf_compensation,
        motor_sign,
    } = drive;
    let MotorParams {
        resistance_ohm,
        torque_constant_nm_per_a,
        back_emf_v_s_per_rad,
        gear_ratio,
        gear_efficiency,
    } = motor;
    w.f64s(&[
        resistance_ohm,
        torque_constant_nm_per_a,
        back_emf_v_s_per_rad,
        gear_ratio,
        gear_efficiency,
        duty_max,
        deadband_duty,
        nominal_battery_v,
        motor_sign[0],
        motor_sign[1],
    ]);
    w.u32(pwm_resolution_counts);
    w.u8(u8::from(battery_compensation));
    w.u8(u8::from(back_emf_compensation));
    let FallbackConfig { gains, brake_s } = fallback;
    w.f64s(&gains);
    w.f64s(&[brake_s]);
}

fn get_config(r: &mut Rd<'_>) -> Result<FirmwareConfig, PilError> {
    let tick_rate_hz = r.u32()?;
    let watchdog_ticks = r.u32()?;
    let tilt_limit_rad = r.f32()?;
    let duty_max = r.f32()?;
    let failsafe_mode = FailsafeMode::from_u32(r.u32()?).ok_or(PilError::Payload)?;
    let command_max_age_ticks = r.u32()?;
    let hold_max_s = f32::from_bits(r.u32()?);
    let heartbeat_every_ticks = r.u32()?;
    let capabilities = r.u32()?;
    let gyro_calibration_ticks = r.u32()?;
    let imu_error_limit = r.u32()?;
    let saturation_limit_ticks = r.u32()?;
    let low_battery_v = r.f32()?;
    let low_battery_ticks = r.u32()?;
    let overrun_factor = r.f32()?;
    let max_encoder_step_counts = r.u32()?;
    let encoder_stall_ticks = r.u32()?;
    let encoder_stall_duty = r.f32()?;
    let wheel_speed_limit_rad_s = r.f32()?;
    let ack_mismatched_hello = r.flag()?;
    let fixed_tick_rate = r.flag()?;
    let model = PhysicalParams {
        body_mass_kg: r.f64()?,
        com_height_m: r.f64()?,
        wheel_radius_m: r.f64()?,
        body_inertia_kgm2: r.f64()?,
        wheel_mass_kg: r.f64()?,
        wheel_inertia_kgm2: r.f64()?,
        gravity_mps2: r.f64()?,
    };
    let estimator = EstimatorConfig {
        wheel_radius_m: r.f64()?,
        gear_ratio: r.f64()?,
        encoder_counts_per_rev: r.f64()?,
        encoder_sign: r.f64x2()?,
        gyro_sign: r.f64()?,
        gyro_bias_rad_s: r.f64()?,
        complementary_tau_s: r.f64()?,
        speed_cutoff_hz: r.f64()?,
        accel_cutoff_hz: r.f64()?,
        accel_pitch_offset_rad: r.f64()?,
    };
    let motor = MotorParams {
        resistance_ohm: r.f64()?,
        torque_constant_nm_per_a: r.f64()?,
        back_emf_v_s_per_rad: r.f64()?,
        gear_ratio: r.f64()?,
        gear_efficiency: r.f64()?,
    };
    let drive_duty_max = r.f64()?;
    let deadband_duty = r.f64()?;
    let nominal_battery_v = r.f64()?;
    let motor_sign = r.f64x2()?;
    let drive = DriveConfig {
        motor,
        duty_max: drive_duty_max,
        deadband_duty,
        pwm_resolution_counts: r.u32()?,
        battery_compensation: r.flag()?,
        nominal_battery_v,
        back_emf_compensation: r.flag()?,
        motor_sign,
    };
    let fallback = FallbackConfig {
        gains: r.f64x4()?,
        brake_s: r.f64()?,
    };
    Ok(FirmwareConfig {
        tick_rate_hz,
        watchdog_ticks,
        tilt_limit_rad,
        duty_max,
        failsafe_mode,
        command_max_age_ticks,
        hold_max_s,
        heartbeat_every_ticks,
        capabilities,
        gyro_calibration_ticks,
        imu_error_limit,
        saturation_limit_ticks,
        low_battery_v,
        low_battery_ticks,
        overrun_factor,
        max_encoder_step_counts,
        encoder_stall_ticks,
        encoder_stall_duty,
        wheel_speed_limit_rad_s,
        ack_mismatched_hello,
        fixed_tick_rate,
        model,
        estimator,
        drive,
        fallback,
    })
}

fn put_output(w: &mut Wr<'_>, o: MotorOutput) {
    match o {
        MotorOutput::Coast => {
            w.u8(0);
            w.f32(0.0);
        }
        MotorOutput::Brake => {
            w.u8(1);
            w.f32(0.0);
        }
        MotorOutput::Duty(d) => {
            w.u8(2);
            w.f32(d);
        }
    }
}

fn get_output(r: &mut Rd<'_>) -> Result<MotorOutput, PilError> {
    let k = r.u8()?;
    let d = r.f32()?;
    match k {
        0 => Ok(MotorOutput::Coast),
        1 => Ok(MotorOutput::Brake),
        2 => Ok(MotorOutput::Duty(d)),
        _ => Err(PilError::Payload),
    }
}

fn get_text(body: &[u8]) -> Text {
    let mut t = Text::default();
    let n = body.len().min(TEXT_LEN);
    t.buf[..n].copy_from_slice(&body[..n]);
    t.len = n;
    t
}

/// Encodes `msg` as one frame into `out` (at least [`MAX_WIRE_LEN`] bytes); returns the bytes
/// written, the trailing 0x00 included.
pub fn encode(msg: &Msg, out: &mut [u8]) -> Result<usize, PilError> {
    if out.len() < MAX_WIRE_LEN {
        return Err(PilError::BufferTooSmall);
    }
    let mut raw = [0u8; MAX_RAW_LEN];
    let mut w = Wr {
        buf: &mut raw,
        n: 0,
    };
    match msg {
        Msg::Boot {
            version,
            schema_hash,
        } => {
            w.u8(kind::BOOT);
            w.u16(*version);
            w.u32(*schema_hash);
        }
        Msg::Config(c) => {
            w.u8(kind::CONFIG);
            put_config(&mut w, c);
        }
        Msg::Ready => w.u8(kind::READY),
        Msg::Refused(t) => {
            w.u8(kind::REFUSED);
            w.bytes(t.as_str().as_bytes());
        }
        Msg::Probe => w.u8(kind::PROBE),
        Msg::Go => w.u8(kind::GO),
        Msg::Sample(s) => {
            w.u8(kind::SAMPLE);
            w.u32(s.now_us);
            w.u32(s.encoders[0] as u32);
            w.u32(s.encoders[1] as u32);
            let imu = s.imu.unwrap_or_default();
            w.u8(u8::from(s.imu.is_some()));
            for v in imu.gyro_rad_s.iter().chain(imu.accel_mps2.iter()) {
                w.f32(*v);
            }
            w.f32(s.battery_v);
        }
        Msg::Drive(d) => {
            w.u8(kind::DRIVE);
            put_output(&mut w, d.outputs[0]);
            put_output(&mut w, d.outputs[1]);
            w.u16(d.status);
            w.u16(d.faults);
        }
        Msg::Panic(t) => {
            w.u8(kind::PANIC);
            w.bytes(t.as_str().as_bytes());
        }
    }
    let n = w.n;
    let crc = CRC32C.checksum(&raw[..n]);
    raw[n..n + 4].copy_from_slice(&crc.to_le_bytes());
    let k = cobs::try_encode(&raw[..n + 4], out).map_err(|_| PilError::BufferTooSmall)?;
    out[k] = 0;
    Ok(k + 1)
}

/// Parses one un-stuffed frame (`kind || body || crc`).
pub fn decode_raw(raw: &[u8]) -> Result<Msg, PilError> {
    if raw.len() < 5 {
        return Err(PilError::Framing);
    }
    let (data, crc) = raw.split_at(raw.len() - 4);
    if CRC32C.checksum(data).to_le_bytes() != crc {
        return Err(PilError::Crc);
    }
    let (k, body) = (data[0], &data[1..]);
    let mut r = Rd { buf: body, n: 0 };
    let msg = match k {
        kind::BOOT => Msg::Boot {
            version: r.u16()?,
            schema_hash: r.u32()?,
        },
        kind::CONFIG => Msg::Config(get_config(&mut r)?),
        kind::READY => Msg::Ready,
        kind::REFUSED => return Ok(Msg::Refused(get_text(body))),
        kind::PROBE => Msg::Probe,
        kind::GO => Msg::Go,
        kind::SAMPLE => {
            let now_us = r.u32()?;
            let encoders = [r.i32()?, r.i32()?];
            let ok = r.flag()?;
            let reading = ImuReading {
                gyro_rad_s: r.f32x3()?,
                accel_mps2: r.f32x3()?,
            };
            Msg::Sample(Sample {
                now_us,
                encoders,
                imu: ok.then_some(reading),
                battery_v: r.f32()?,
            })
        }
        kind::DRIVE => Msg::Drive(Drive {
            outputs: [get_output(&mut r)?, get_output(&mut r)?],
            status: r.u16()?,
            faults: r.u16()?,
        }),
        kind::PANIC => return Ok(Msg::Panic(get_text(body))),
        _ => return Err(PilError::Payload),
    };
    r.done()?;
    Ok(msg)
}

/// A stream decoder: bytes in, one result per frame (a 0x00 delimiter).
#[derive(Debug, Clone)]
pub struct Decoder {
    buf: [u8; MAX_WIRE_LEN],
    len: usize,
    overrun: bool,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// An empty decoder.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_WIRE_LEN],
            len: 0,
            overrun: false,
        }
    }

    /// One byte; at a delimiter, the frame it ends (empty frames are skipped).
    pub fn push(&mut self, b: u8) -> Option<Result<Msg, PilError>> {
        if b != 0 {
            if self.len < self.buf.len() {
                self.buf[self.len] = b;
                self.len += 1;
            } else {
                self.overrun = true;
            }
            return None;
        }
        let (n, overrun) = (self.len, self.overrun);
        self.len = 0;
        self.overrun = false;
        if n == 0 {
            return None;
        }
        if overrun {
            return Some(Err(PilError::Framing));
        }
        Some(match cobs::decode_in_place(&mut self.buf[..n]) {
            Ok(m) => decode_raw(&self.buf[..m]),
            Err(_) => Err(PilError::Framing),
        })
    }
}

/// The [`Board`] of a PIL port: it reads the sample the plant sent for this tick and keeps the
/// outputs the firmware gave, for the `Drive` frame.
#[derive(Debug, Clone, Copy, Default)]
pub struct PilBoard {
    /// This tick's peripherals.
    pub sample: Sample,
    /// The outputs the firmware gave at its last [`Board::drive`].
    pub outputs: [MotorOutput; 2],
}

impl Board for PilBoard {
    fn encoders(&mut self) -> [i32; 2] {
        self.sample.encoders
    }
    fn imu(&mut self) -> Option<ImuReading> {
        self.sample.imu
    }
    fn battery_volts(&mut self) -> f32 {
        self.sample.battery_v
    }
    fn drive(&mut self, left: MotorOutput, right: MotorOutput) -> bool {
        self.outputs = [left, right];
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn odd_config() -> FirmwareConfig {
        // every field away from its default, so a field the link dropped or swapped shows
        let mut c = FirmwareConfig {
            tick_rate_hz: 321,
            watchdog_ticks: 77,
            tilt_limit_rad: 0.61,
            duty_max: 0.83,
            failsafe_mode: FailsafeMode::Brake,
            heartbeat_every_ticks: 13,
            capabilities: 0x41,
            gyro_calibration_ticks: 555,
            imu_error_limit: 4,
            saturation_limit_ticks: 99,
            low_battery_v: 8.5,
            low_battery_ticks: 12,
            overrun_factor: 2.5,
            max_encoder_step_counts: 444,
            encoder_stall_ticks: 77,
            encoder_stall_duty: 0.625,
            wheel_speed_limit_rad_s: 42.0,
            ack_mismatched_hello: false,
            fixed_tick_rate: true,
            ..FirmwareConfig::default()
        };
        let m = &mut c.model;
        m.body_mass_kg = 1.7;
        m.com_height_m = 0.14;
        m.wheel_radius_m = 0.081;
        m.body_inertia_kgm2 = 0.028;
        m.wheel_mass_kg = 2.1;
        m.wheel_inertia_kgm2 = 0.0031;
        m.gravity_mps2 = 9.79;
        let e = &mut c.estimator;
        *e = EstimatorConfig {
            wheel_radius_m: 0.079,
            gear_ratio: 31.0,
            encoder_counts_per_rev: 65.0,
            encoder_sign: [1.0, -1.0],
            gyro_sign: -1.0,
            gyro_bias_rad_s: 0.0123,
            complementary_tau_s: 0.51,
            speed_cutoff_hz: 11.0,
            accel_cutoff_hz: 6.0,
            accel_pitch_offset_rad: -0.02,
        };
        let d = &mut c.drive;
        d.motor = MotorParams {
            resistance_ohm: 2.2,
            torque_constant_nm_per_a: 0.0084,
            back_emf_v_s_per_rad: 0.0116,
            gear_ratio: 29.0,
            gear_efficiency: 0.9,
        };
        d.duty_max = 0.91;
        d.deadband_duty = 0.07;
        d.pwm_resolution_counts = 1234;
        d.battery_compensation = !d.battery_compensation;
        d.nominal_battery_v = 11.1;
        d.back_emf_compensation = !d.back_emf_compensation;
        d.motor_sign = [-1.0, 1.0];
        c.fallback = FallbackConfig {
            gains: [-1.5, -2.5, -30.5, -3.5],
            brake_s: 0.4,
        };
        c.command_max_age_ticks = 7;
        c.hold_max_s = 12.5;
        c
    }

    fn round_trip(m: &Msg) -> Msg {
        let mut out = [0u8; MAX_WIRE_LEN];
        let n = encode(m, &mut out).unwrap();
        assert_eq!(out[n - 1], 0);
        assert!(out[..n - 1].iter().all(|&b| b != 0));
        let mut d = Decoder::new();
        let mut got = None;
        for &b in &out[..n] {
            if let Some(r) = d.push(b) {
                got = Some(r.unwrap());
            }
        }
        got.unwrap()
    }

    #[test]
    fn every_message_round_trips() {
        let c = odd_config();
        assert_ne!(c, FirmwareConfig::default());
        let imu = ImuReading {
            gyro_rad_s: [0.1, -0.2, 1e-7],
            accel_mps2: [0.3, f32::MIN_POSITIVE, 9.81],
        };
        let msgs = [
            Msg::Boot {
                version: PIL_VERSION,
                schema_hash: 0xDEAD_BEEF,
            },
            Msg::Config(c),
            Msg::Ready,
            Msg::Refused(Text::new("tick_rate_hz out of range")),
            Msg::Probe,
            Msg::Go,
            Msg::Sample(Sample {
                now_us: u32::MAX,
                encoders: [-5, i32::MAX],
                imu: Some(imu),
                battery_v: 11.87,
            }),
            Msg::Sample(Sample {
                imu: None,
                ..Sample::default()
            }),
            Msg::Drive(Drive {
                outputs: [MotorOutput::Duty(-0.25), MotorOutput::Brake],
                status: 0x43,
                faults: 0x201,
            }),
            Msg::Drive(Drive::default()),
            Msg::Panic(Text::new("panicked at src/main.rs:1:1")),
        ];
        for m in &msgs {
            assert_eq!(&round_trip(m), m);
        }
    }

    #[test]
    fn the_config_length_is_what_is_written() {
        let mut raw = [0u8; MAX_RAW_LEN];
        let mut w = Wr {
            buf: &mut raw,
            n: 0,
        };
        put_config(&mut w, &FirmwareConfig::default());
        assert_eq!(w.n, CONFIG_LEN);
    }

    #[test]
    fn a_flipped_bit_or_a_cut_frame_is_refused() {
        let mut out = [0u8; MAX_WIRE_LEN];
        let n = encode(&Msg::Config(odd_config()), &mut out).unwrap();
        for i in 0..n - 1 {
            for bit in 0..8 {
                let mut f = out;
                f[i] ^= 1 << bit;
                if f[i] == 0 {
                    continue; // a new delimiter: two (bad) frames, tested by the cut below
                }
                let mut d = Decoder::new();
                let got: Option<_> = f[..n].iter().filter_map(|&b| d.push(b)).last();
                assert!(got.unwrap().is_err(), "byte {i} bit {bit} accepted");
            }
        }
        let mut d = Decoder::new();
        let mut got = out[..n / 2]
            .iter()
            .chain([0u8].iter())
            .filter_map(|&b| d.push(b));
        assert!(got.next().unwrap().is_err());
        assert!(got.next().is_none());
    }

    #[test]
    fn text_is_cut_at_a_character_boundary() {
        let long = "é".repeat(TEXT_LEN);
        let t = Text::new(&long);
        assert_eq!(t.as_str().len(), TEXT_LEN);
        assert!(t.as_str().chars().all(|c| c == 'é'));
        let t = Text::new(&"x".repeat(TEXT_LEN + 5));
        assert_eq!(t.as_str().len(), TEXT_LEN);
    }
}
