//! Construction-time configuration and the run-time parameters.

use ismc_core::{ControllerConfig, DriveConfig, EstimatorConfig, PhysicalParams, SafetyConfig};
use ismc_proto::{caps, Describe, FailsafeMode, ParamId};

/// The local fallback balance loop and the brake failsafe. How long the balance failsafe
/// holds is the host-settable `HoldMaxS` ([`FirmwareConfig::hold_max_s`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FallbackConfig {
    /// LQR gains `k` for `u = -k^T (x - x_hold)` [N m/m, N m s/m, N m/rad, N m s/rad].
    pub gains: [f64; 4],
    /// How long the brake failsafe shorts the windings before disarming [s].
    pub brake_s: f64,
}

impl Default for FallbackConfig {
    fn default() -> Self {
        Self {
            // the core's default LQR gains (the paper's k), one home for them
            gains: ControllerConfig::default().gains,
            brake_s: 0.5,
        }
    }
}

/// Everything [`crate::Firmware::new`] needs. The first seven fields are the initial values of
/// the host-settable parameters ([`Params`]); the rest are fixed at construction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirmwareConfig {
    /// Initial `TickRateHz`: the rate at which [`crate::Firmware::tick`] is called [Hz].
    pub tick_rate_hz: u32,
    /// Initial `WatchdogTicks`.
    pub watchdog_ticks: u32,
    /// Initial `TiltLimitRad`.
    pub tilt_limit_rad: f32,
    /// Initial `DutyMax`.
    pub duty_max: f32,
    /// Initial `FailsafeMode`.
    pub failsafe_mode: FailsafeMode,
    /// Initial `CommandMaxAgeTicks`: the oldest Command (ticks behind the newest Sensor sent)
    /// that is still applied and feeds the watchdog. The default, 5, is 5 ms at 1 kHz: over
    /// twice the 99th-percentile command age the slcan benchmark measures.
    pub command_max_age_ticks: u32,
    /// Initial `HoldMaxS`: the longest the balance failsafe holds the robot before it
    /// disarms with `HoldExpired` [s]. The default is 30 s.
    pub hold_max_s: f32,
    /// A Heartbeat frame every this many ticks (0 = never).
    pub heartbeat_every_ticks: u32,
    /// Capability bits announced in HelloAck (see `ismc_proto::caps`).
    pub capabilities: u32,
    /// Ticks of gyro-bias calibration at start-up (robot held still; arming refused meanwhile).
    pub gyro_calibration_ticks: u32,
    /// Consecutive failed IMU reads that latch `ImuReadError` (>= 1).
    pub imu_error_limit: u32,
    /// Consecutive ticks at `|duty| >= DutyMax` that latch `DutySaturation` (0 = off).
    pub saturation_limit_ticks: u32,
    /// Battery voltage below which `LowBattery` latches while armed [V] (0 = off). A measured
    /// 0 V means "not measured" and never trips. The default, 9.0 V, is 3.0 V per cell of a
    /// 3S pack (the 12 V default robot, `python/twmr/robots/default.toml`).
    pub low_battery_v: f32,
    /// Consecutive ticks below `low_battery_v` before `LowBattery` latches (debounce against
    /// load sag) [ticks]; 0 counts as 1.
    pub low_battery_ticks: u32,
    /// `LoopOverrun` latches while armed when `now_us` advanced by more than this many tick
    /// periods (`1 / TickRateHz`) since the previous tick [periods] (0 = off).
    pub overrun_factor: f32,
    /// `EncoderError` latches while armed when an encoder count changed by more than this in
    /// one tick [counts/tick] (0 = off). The default, 1000, is about 100 times the default
    /// robot's motor free speed at 1 kHz (10.6 counts/tick) and still above it down to 11 Hz.
    pub max_encoder_step_counts: u32,
    /// `EncoderError` also latches while armed when a wheel was driven at `|duty| >=
    /// encoder_stall_duty` for this many consecutive ticks and its encoder did not count once
    /// (a broken or unplugged encoder, or a stalled motor) [ticks] (0 = off). The default,
    /// 500, is 0.5 s at 1 kHz: the reference motor at half duty turns its wheel about 9 rad/s,
    /// some 2 700 counts/s, so a working encoder counts within a tick or two.
    pub encoder_stall_ticks: u32,
    /// The `|duty|` at or above which a wheel counts as driven for `encoder_stall_ticks`, in
    /// (0, 1].
    pub encoder_stall_duty: f32,
    /// `WheelSpeedLimit` latches while armed when either wheel's estimated speed relative to
    /// the body exceeds this [rad/s] (0 = off). The default, 50 rad/s, is above the default
    /// robot's motor free speed at 12 V (330 rpm, 34.6 rad/s).
    pub wheel_speed_limit_rad_s: f32,
    /// Answer a mismatching Hello with our own HelloAck (as PROTOCOL.md section 5 says), so the
    /// host can show both versions. The handshake is refused either way.
    pub ack_mismatched_hello: bool,
    /// The board's tick clock cannot be reprogrammed (the virtual robot and the PIL plant step
    /// their world at the scenario's period): a `TickRateHz` other than the one in force is
    /// refused with `OutOfRange`, so the HelloAck, the timestamps and the world stay consistent.
    pub fixed_tick_rate: bool,
    /// The designer's model (for the fallback loop's discretisation).
    pub model: PhysicalParams,
    /// The on-MCU estimator (encoders + IMU complementary filter).
    pub estimator: EstimatorConfig,
    /// Torque to duty for the fallback loop.
    pub drive: DriveConfig,
    /// Fallback loop and brake failsafe.
    pub fallback: FallbackConfig,
}

impl Default for FirmwareConfig {
    fn default() -> Self {
        Self {
            tick_rate_hz: 1000,
            watchdog_ticks: 50,
            // the core's limits, one home for them
            tilt_limit_rad: SafetyConfig::default().tilt_limit_rad as f32,
            duty_max: DriveConfig::default().duty_max as f32,
            failsafe_mode: FailsafeMode::Balance,
            command_max_age_ticks: 5,
            hold_max_s: 30.0,
            heartbeat_every_ticks: 100,
            capabilities: caps::ENCODERS
                | caps::BATTERY_SENSE
                | caps::BRAKE
                | caps::FALLBACK_BALANCE
                | caps::DESCRIBE,
            gyro_calibration_ticks: 1000,
            imu_error_limit: 5,
            saturation_limit_ticks: 0,
            low_battery_v: 9.0,
            low_battery_ticks: 100,
            overrun_factor: 1.5,
            max_encoder_step_counts: 1000,
            encoder_stall_ticks: 500,
            encoder_stall_duty: 0.5,
            wheel_speed_limit_rad_s: 50.0,
            ack_mismatched_hello: true,
            fixed_tick_rate: false,
            model: PhysicalParams::default(),
            estimator: EstimatorConfig::default(),
            drive: DriveConfig::default(),
            fallback: FallbackConfig::default(),
        }
    }
}

impl FirmwareConfig {
    /// The MCU's answer to a `DescribeGet` (PROTOCOL.md section 3, "Describe"): the numbers
    /// this configuration's own estimator converts the board's readings with, so a host
    /// converts them the same way. Counts per wheel turn are the estimator's
    /// `encoder_counts_per_rev * gear_ratio` (both wheels: the configuration has one encoder
    /// type); the encoder signs are `encoder_sign`; the pitch rate is `gyro[1]` (the estimator
    /// reads that axis, after the board's [`crate::AxisMap`]) with the sign `gyro_sign`.
    pub fn describe(&self) -> Describe {
        let e = &self.estimator;
        let per_wheel = (e.encoder_counts_per_rev * e.gear_ratio) as f32;
        let sign = |x: f64| if x < 0.0 { -1i8 } else { 1i8 };
        Describe {
            counts_per_wheel_rev: [per_wheel; 2],
            gear_ratio: e.gear_ratio as f32,
            encoder_sign: [sign(e.encoder_sign[0]), sign(e.encoder_sign[1])],
            pitch_axis: 1,
            pitch_sign: sign(e.gyro_sign),
        }
    }
}

/// The host-settable parameters in force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Control tick rate [Hz].
    pub tick_rate_hz: u32,
    /// Link watchdog timeout [ticks].
    pub watchdog_ticks: u32,
    /// Tilt limit [rad].
    pub tilt_limit_rad: f32,
    /// Max |duty|.
    pub duty_max: f32,
    /// Action on watchdog expiry.
    pub failsafe_mode: FailsafeMode,
    /// Oldest Command still applied [ticks].
    pub command_max_age_ticks: u32,
    /// Longest balance-failsafe hold [s].
    pub hold_max_s: f32,
}

impl Params {
    /// The raw wire value of `id` (0 for the read-only [`ParamId::GyroBiasRadS`], which the
    /// firmware answers itself).
    pub fn get(&self, id: ParamId) -> u32 {
        match id {
            ParamId::TickRateHz => self.tick_rate_hz,
            ParamId::WatchdogTicks => self.watchdog_ticks,
            ParamId::TiltLimitRad => self.tilt_limit_rad.to_bits(),
            ParamId::DutyMax => self.duty_max.to_bits(),
            ParamId::FailsafeMode => self.failsafe_mode as u32,
            ParamId::CommandMaxAgeTicks => self.command_max_age_ticks,
            ParamId::HoldMaxS => self.hold_max_s.to_bits(),
            ParamId::GyroBiasRadS => 0,
        }
    }

    /// `self` with `id` set to the raw wire value `raw`, or `None` if it is out of range (or
    /// read-only).
    ///
    /// The ranges are the protocol's, [`ParamId::range`] (checked by [`ParamId::accepts`]).
    pub fn with(&self, id: ParamId, raw: u32) -> Option<Params> {
        if id.read_only() || !id.accepts(raw) {
            return None;
        }
        let mut p = *self;
        match id {
            ParamId::TickRateHz => p.tick_rate_hz = raw,
            ParamId::WatchdogTicks => p.watchdog_ticks = raw,
            ParamId::TiltLimitRad => p.tilt_limit_rad = f32::from_bits(raw),
            ParamId::DutyMax => p.duty_max = f32::from_bits(raw),
            ParamId::FailsafeMode => p.failsafe_mode = FailsafeMode::from_u32(raw)?,
            ParamId::CommandMaxAgeTicks => p.command_max_age_ticks = raw,
            ParamId::HoldMaxS => p.hold_max_s = f32::from_bits(raw),
            ParamId::GyroBiasRadS => return None,
        }
        Some(p)
    }

    /// True when every value is in range.
    pub fn valid(&self) -> bool {
        self.first_invalid().is_none()
    }

    /// The first settable parameter, in [`ParamId::ALL`]'s order, whose value is out of its
    /// range ([`ParamId::range`]); `None` when every value is in range.
    pub fn first_invalid(&self) -> Option<ParamId> {
        ParamId::ALL
            .into_iter()
            .find(|&id| !id.read_only() && self.with(id, self.get(id)).is_none())
    }
}
