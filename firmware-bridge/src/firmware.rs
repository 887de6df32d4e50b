//! The per-tick firmware state machine.

use crate::board::Board;
use crate::config::{FirmwareConfig, Params};
use crate::imu::ImuReading;
use crate::motor::MotorOutput;
use crate::tick_checks::{below_tick_limit, overran};
use ismc_core::{
    BalanceLoop, ControllerConfig, Estimate, LoopConfig, LoopConfigError, Mode, ReferenceConfig,
    SafetyConfig, SensorSample, YawConfig,
};
use ismc_proto::{
    caps, cmd_flags, encode_frame, status, Command, Error as ProtoError, FailsafeMode, Fault,
    FaultCode, FrameDecoder, Heartbeat, Hello, HelloAck, Message, ParamId, ParamStatus, ParamValue,
    Sensor, MAX_FRAME_LEN,
};

/// Why [`Firmware::new`] refused a configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FirmwareError {
    /// An initial parameter value is out of its range (see [`ParamId::range`]).
    Param(ParamId),
    /// The fallback balance loop (model, estimator, drive or LQR gains) refused its
    /// configuration; names the section and field.
    Loop(LoopConfigError),
    /// `imu_error_limit` must be at least 1.
    ImuErrorLimit,
    /// `encoder_stall_duty` must be in (0, 1].
    EncoderStallDuty,
}

/// A sentence naming what was wrong and what is allowed.
impl core::fmt::Display for FirmwareError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FirmwareError::Param(id) => {
                let unit = id.unit();
                let sep = if unit.is_empty() { "" } else { " " };
                write!(
                    f,
                    "initial {} out of range: allowed {}{sep}{unit}",
                    id.name(),
                    id.range()
                )
            }
            FirmwareError::Loop(e) => write!(f, "fallback balance loop refused: {e}"),
            FirmwareError::ImuErrorLimit => f.write_str(
                "imu_error_limit must be at least 1 (consecutive failed IMU reads that latch \
                 ImuReadError)",
            ),
            FirmwareError::EncoderStallDuty => f.write_str(
                "encoder_stall_duty must be in (0, 1] (the |duty| at which a wheel whose \
                 encoder does not count is a stalled encoder)",
            ),
        }
    }
}

impl core::error::Error for FirmwareError {}

/// The coarse state, for display (the exact bits are in [`Firmware::status`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Motors coasted, ready to arm (after the handshake, with no fault latched).
    Disarmed,
    /// Following host Commands.
    Armed,
    /// The link watchdog expired; the failsafe is running or has run. Leave with CLEAR_FAULTS.
    Failsafe(FailsafePhase),
    /// A fault is latched; motors coasted until CLEAR_FAULTS.
    Faulted,
}

/// Where the failsafe is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailsafePhase {
    /// Brake mode: windings shorted.
    Braking,
    /// Balance mode: the local LQR loop holds the robot at the position where the link was lost.
    Balancing,
    /// The failsafe action has finished; motors coasted, disarmed.
    Done,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Failsafe {
    Off,
    Braking { ticks_left: u32 },
    Balancing { elapsed: u32 },
    Done,
}

/// The Commands of one tick, sorted by [`Firmware::offer`].
#[derive(Debug, Default, Clone, Copy)]
struct Commands {
    /// The fresh Command naming the newest tick, with its age [ticks].
    fresh: Option<(Command, u16)>,
    /// The last refused Command that only stops.
    stale_stop: Option<Command>,
}

/// The MCU firmware: protocol endpoint, watchdog, failsafe and limits around a [`Board`].
///
/// Call [`Firmware::tick`] once per control period from the timer interrupt (or a loop that
/// waits for it), with the bytes received since the previous tick.
#[derive(Debug)]
pub struct Firmware<B> {
    board: B,
    cfg: FirmwareConfig,
    params: Params,
    decoder: FrameDecoder,
    /// The core's balance loop: the estimator every tick, and the whole loop in the balance
    /// failsafe (the same code as the host's and the SIL's).
    balance: BalanceLoop,
    sample_now: SensorSample,
    calib_left: u32,
    sample_in_window: bool,
    est: Estimate,
    est_valid: bool,
    imu: ImuReading,
    imu_errors: u32,
    battery_v: f32,
    enc: [i32; 2],
    enc_seen: bool,
    enc_step: u32,
    /// Per wheel: consecutive armed ticks driven at `encoder_stall_duty` or more without a count.
    stall_ticks: [u32; 2],
    low_battery_ticks: u32,
    tick: u32,
    now_us: u32,
    last_now_us: Option<u32>,
    uptime_us: u64,
    link_seq: u8,
    handshake: bool,
    armed: bool,
    faults: u16,
    failsafe: Failsafe,
    since_cmd: u32,
    /// The tick named by the last fresh Command applied in this session.
    last_cmd_tick: Option<u16>,
    /// `Sensor::cmd_age` of this tick.
    cmd_age: u8,
    /// `Sensor::refused_cmds` (wrapping).
    refused_cmds: u8,
    /// A handshake happened while the balance failsafe holds: a `TAKEOVER` may end it.
    takeover_ok: bool,
    /// Commands [`Firmware::service`] received, for the next tick.
    pending: Commands,
    active: Option<Command>,
    duty_clamped: bool,
    saturated_ticks: u32,
    output: [MotorOutput; 2],
    drive_errors: u32,
    tx_errors: u32,
}

fn ticks_for(seconds: f64, rate_hz: u32) -> u32 {
    let t = seconds * rate_hz as f64;
    if t.is_finite() && t >= 1.0 {
        libm::round(t) as u32
    } else {
        1
    }
}

/// The fallback balance loop's configuration at `rate_hz`: the LQR law with the fallback
/// gains around the MCU's own estimator and drive mapping, holding its position. Its own tilt
/// check is set to pi/2 (lying down) and its saturation check is off: the firmware enforces the
/// host-settable `TiltLimitRad` and its `saturation_limit_ticks` itself, before the loop runs.
fn loop_config(cfg: &FirmwareConfig, rate_hz: u32) -> LoopConfig {
    LoopConfig {
        period_s: 1.0 / rate_hz as f64,
        model: cfg.model,
        controller: ControllerConfig {
            mode: Mode::Lqr,
            gains: cfg.fallback.gains,
            ..ControllerConfig::default()
        },
        reference: ReferenceConfig::default(),
        drive: cfg.drive,
        estimator: cfg.estimator,
        safety: SafetyConfig {
            tilt_limit_rad: core::f64::consts::FRAC_PI_2,
            saturation_limit_ticks: 0,
        },
        // no heading loop in the failsafe: it holds the position for at most hold_max_s, and
        // the heading estimate and yaw law would cost the M0 soft-float cycles every tick
        yaw: YawConfig::default(),
    }
}

/// The initial parameters and the fallback loop of `cfg`, or why [`Firmware::new`] refuses it.
fn checked(cfg: &FirmwareConfig) -> Result<(Params, BalanceLoop), FirmwareError> {
    let params = Params {
        tick_rate_hz: cfg.tick_rate_hz,
        watchdog_ticks: cfg.watchdog_ticks,
        tilt_limit_rad: cfg.tilt_limit_rad,
        duty_max: cfg.duty_max,
        failsafe_mode: cfg.failsafe_mode,
        command_max_age_ticks: cfg.command_max_age_ticks,
        hold_max_s: cfg.hold_max_s,
    };
    if let Some(id) = params.first_invalid() {
        return Err(FirmwareError::Param(id));
    }
    if cfg.imu_error_limit == 0 {
        return Err(FirmwareError::ImuErrorLimit);
    }
    if !(cfg.encoder_stall_duty > 0.0 && cfg.encoder_stall_duty <= 1.0) {
        return Err(FirmwareError::EncoderStallDuty);
    }
    let balance =
        BalanceLoop::new(&loop_config(cfg, params.tick_rate_hz)).map_err(FirmwareError::Loop)?;
    Ok((params, balance))
}

impl FirmwareConfig {
    /// What [`Firmware::new`] would say of this configuration, without a board: a PIL plant
    /// checks the configuration it is about to send to the emulated MCU with it.
    pub fn validate(&self) -> Result<(), FirmwareError> {
        checked(self).map(|_| ())
    }
}

impl<B: Board> Firmware<B> {
    /// Firmware around `board`, configured by `cfg`. Nothing is driven until the first tick,
    /// which coasts both motors.
    pub fn new(board: B, cfg: FirmwareConfig) -> Result<Self, FirmwareError> {
        let (params, balance) = checked(&cfg)?;
        Ok(Self {
            board,
            balance,
            sample_now: SensorSample::default(),
            calib_left: cfg.gyro_calibration_ticks,
            sample_in_window: false,
            cfg,
            params,
            decoder: FrameDecoder::new(),
            est: Estimate::default(),
            est_valid: false,
            imu: ImuReading::default(),
            imu_errors: 0,
            battery_v: 0.0,
            enc: [0; 2],
            enc_seen: false,
            enc_step: 0,
            stall_ticks: [0; 2],
            low_battery_ticks: 0,
            tick: 0,
            now_us: 0,
            last_now_us: None,
            uptime_us: 0,
            link_seq: 0,
            handshake: false,
            armed: false,
            faults: 0,
            failsafe: Failsafe::Off,
            since_cmd: 0,
            last_cmd_tick: None,
            cmd_age: Sensor::NO_COMMAND,
            refused_cmds: 0,
            takeover_ok: false,
            pending: Commands::default(),
            active: None,
            duty_clamped: false,
            saturated_ticks: 0,
            output: [MotorOutput::Coast; 2],
            drive_errors: 0,
            tx_errors: 0,
        })
    }

    /// One control tick.
    ///
    /// * `now_us`: the MCU clock at sampling [us] (wrapping), reported in the Sensor frame;
    /// * `rx`: every byte received from the host since the previous tick (any split into
    ///   frames: partial frames are kept for the next tick);
    /// * `tx`: called once per outgoing frame with its complete wire bytes (delimiter
    ///   included), in order: answers (HelloAck, ParamValue), Fault events, Sensor, Heartbeat.
    ///
    /// Order: sample encoders, IMU and battery and update the estimator; decode `rx` and
    /// handle every frame (of the fresh Commands, the one naming the newest tick wins; see
    /// [`Firmware::command_is_fresh`]); run the watchdog, the tilt check,
    /// the armed-only limits (LowBattery, LoopOverrun, EncoderError, WheelSpeedLimit) and the
    /// failsafe; drive the motors; send the Sensor frame (and a Heartbeat every
    /// `heartbeat_every_ticks`).
    pub fn tick<T: FnMut(&[u8])>(&mut self, now_us: u32, rx: &[u8], tx: &mut T) {
        let mut overrun = false;
        if let Some(prev) = self.last_now_us {
            let dt_us = now_us.wrapping_sub(prev);
            self.uptime_us += u64::from(dt_us);
            overrun = overran(dt_us, self.params.tick_rate_hz, self.cfg.overrun_factor);
        }
        self.last_now_us = Some(now_us);
        self.now_us = now_us;
        self.duty_clamped = false;
        self.cmd_age = Sensor::NO_COMMAND;

        self.sample(tx);

        let got = self.receive(rx, tx);
        match (got.fresh, got.stale_stop) {
            (Some((c, age)), _) => {
                self.since_cmd = 0;
                self.last_cmd_tick = Some(c.tick);
                self.cmd_age = age.min(u16::from(Sensor::NO_COMMAND - 1)) as u8;
                self.on_command(c, tx);
            }
            (None, Some(c)) => {
                // a stale command that only stops: stopping is always safe, so it is honoured,
                // but it does not feed the watchdog
                self.since_cmd = self.since_cmd.saturating_add(1);
                self.on_command(c, tx);
            }
            (None, None) => self.since_cmd = self.since_cmd.saturating_add(1),
        }

        if self.armed
            && self.failsafe == Failsafe::Off
            && self.since_cmd >= self.params.watchdog_ticks
        {
            self.enter_failsafe(tx);
        }

        if self.armed
            && self.est_valid
            && libm::fabs(self.est.state[2]) > f64::from(self.params.tilt_limit_rad)
        {
            self.latch(FaultCode::TiltLimit, tx);
        }
        self.check_limits(overrun, tx);

        let out = self.compute_output(tx);
        self.output = out;
        if !self.board.drive(out[0], out[1]) {
            self.drive_errors = self.drive_errors.wrapping_add(1);
        }

        let sensor = Sensor {
            tick: self.tick,
            timestamp_us: now_us,
            enc_left: self.enc[0],
            enc_right: self.enc[1],
            gyro: self.imu.gyro_rad_s,
            accel: self.imu.accel_mps2,
            battery_mv: battery_mv(self.battery_v),
            status: self.status(),
            faults: self.faults,
            cmd_age: self.cmd_age,
            refused_cmds: self.refused_cmds,
        };
        self.send(tx, &Message::Sensor(sensor));
        let k = self.cfg.heartbeat_every_ticks;
        if k > 0 && self.tick.is_multiple_of(k) {
            let hb = Heartbeat {
                tick: self.tick,
                uptime_ms: (self.uptime_us / 1000) as u32,
            };
            self.send(tx, &Message::Heartbeat(hb));
        }
        self.tick = self.tick.wrapping_add(1);
    }

    fn sample<T: FnMut(&[u8])>(&mut self, tx: &mut T) {
        let enc = self.board.encoders();
        // The first tick has no previous count (the counters may start anywhere).
        let steps: [u32; 2] = if !self.enc_seen {
            [0; 2]
        } else {
            core::array::from_fn(|i| enc[i].wrapping_sub(self.enc[i]).unsigned_abs())
        };
        self.enc_step = steps[0].max(steps[1]);
        // A wheel driven hard on the previous tick whose encoder did not move: count it.
        let hard = self.cfg.encoder_stall_duty;
        for (i, n) in self.stall_ticks.iter_mut().enumerate() {
            let driven = match self.output[i] {
                MotorOutput::Duty(d) => self.armed && self.enc_seen && libm::fabsf(d) >= hard,
                _ => false,
            };
            *n = if driven && steps[i] == 0 {
                n.saturating_add(1)
            } else {
                0
            };
        }
        self.enc = enc;
        self.enc_seen = true;
        let imu = self.board.imu().filter(ImuReading::is_finite);
        self.battery_v = self.board.battery_volts();
        let lim = self.cfg.low_battery_v;
        // 0 V (or a non-finite reading) is "not measured" and resets the debounce.
        let low =
            lim > 0.0 && self.battery_v.is_finite() && self.battery_v > 0.0 && self.battery_v < lim;
        self.low_battery_ticks = if low {
            self.low_battery_ticks.saturating_add(1)
        } else {
            0
        };
        let Some(r) = imu else {
            self.sample_in_window = false;
            self.imu_errors = self.imu_errors.saturating_add(1);
            if self.imu_errors >= self.cfg.imu_error_limit {
                self.est_valid = false;
                self.latch(FaultCode::ImuReadError, tx);
            }
            return;
        };
        self.imu_errors = 0;
        self.imu = r;
        let f = |v: [f32; 3]| [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])];
        let s = SensorSample {
            encoder_counts: self.enc,
            gyro_rad_s: f(r.gyro_rad_s),
            accel_mps2: f(r.accel_mps2),
            battery_v: f64::from(self.battery_v),
        };
        self.sample_in_window = self.calib_left > 0;
        if self.calib_left > 0 {
            self.balance.calibration_sample(&s);
            self.calib_left -= 1;
            if self.calib_left == 0 {
                self.balance.finish_calibration();
                self.balance.reset();
            }
        }
        self.sample_now = s;
        self.est = self.balance.observe(&s);
        self.est_valid = self.est.state.iter().all(|v| v.is_finite());
        if !self.est_valid {
            self.latch(FaultCode::ImuReadError, tx);
        }
    }

    /// Handle `rx` without a control tick, for a lock-step board (`caps::LOCKSTEP`, PROTOCOL.md
    /// section 10) that ticks only on Commands: a Hello and parameter requests are answered at
    /// once (`tx`), as in a tick; a Command is sorted as in a tick and kept for the next one.
    /// Nothing is sampled, driven or sent otherwise, and the tick count does not move.
    pub fn service<T: FnMut(&[u8])>(&mut self, rx: &[u8], tx: &mut T) {
        self.pending = self.receive(rx, tx);
    }

    /// Decode `rx` and handle every frame; the Commands sorted so far (those `service` kept,
    /// then these), which the caller applies or keeps.
    fn receive<T: FnMut(&[u8])>(&mut self, rx: &[u8], tx: &mut T) -> Commands {
        let mut got = core::mem::take(&mut self.pending);
        for &b in rx {
            if let Some(r) = self.decoder.push(b) {
                self.on_frame(r, &mut got, tx);
            }
        }
        got
    }

    /// The age of a Command naming `tick` (see [`Command::tick`]): the tick of the newest
    /// Sensor sent minus `tick`, or `None` when it names a tick not sent yet (or nothing was
    /// sent yet).
    fn command_age(&self, tick: u16) -> Option<u16> {
        if self.tick == 0 {
            return None;
        }
        let newest_sent = self.tick.wrapping_sub(1) as u16;
        let age = newest_sent.wrapping_sub(tick);
        (age < 0x8000).then_some(age)
    }

    /// True when the MCU applies a Command naming `tick` as fresh: it answers one of the last
    /// `CommandMaxAgeTicks + 1` Sensors sent, and names a later tick than the last Command
    /// applied in this session (so a duplicate or a replay is refused).
    pub fn command_is_fresh(&self, tick: u16) -> bool {
        let young = matches!(self.command_age(tick), Some(a)
            if u32::from(a) <= self.params.command_max_age_ticks);
        let newer = self
            .last_cmd_tick
            .is_none_or(|t| (tick.wrapping_sub(t) as i16) > 0);
        young && newer
    }

    /// Sort one valid Command: the freshest one wins; a refused one is counted, and kept only
    /// when it merely stops (ARM, CLEAR_FAULTS and CALIBRATE clear).
    fn offer(&mut self, c: Command, got: &mut Commands) {
        if self.command_is_fresh(c.tick) {
            let age = self.command_age(c.tick).unwrap_or(0);
            if got
                .fresh
                .is_none_or(|(n, _)| (c.tick.wrapping_sub(n.tick) as i16) >= 0)
            {
                got.fresh = Some((c, age));
            }
            return;
        }
        self.refused_cmds = self.refused_cmds.wrapping_add(1);
        if c.flags & (cmd_flags::ARM | cmd_flags::CLEAR_FAULTS | cmd_flags::CALIBRATE) == 0 {
            got.stale_stop = Some(c);
        }
    }

    fn on_frame<T: FnMut(&[u8])>(
        &mut self,
        r: Result<(u8, Message), ProtoError>,
        got: &mut Commands,
        tx: &mut T,
    ) {
        let msg = match r {
            Ok((_seq, m)) => m,
            // A good CRC around a forbidden value: from the host that is a Command with duty
            // -32768 or reserved flags. Refuse it (the frame is dropped), count it, say so.
            Err(ProtoError::BadValue) if self.handshake => {
                self.refused_cmds = self.refused_cmds.wrapping_add(1);
                self.event(FaultCode::NonFiniteCommand, tx);
                return;
            }
            Err(_) => return,
        };
        match msg {
            Message::Hello(h) => self.on_hello(&h, tx),
            Message::Command(c) if self.handshake => self.offer(c, got),
            Message::ParamGet(g) if self.handshake => {
                let pv = match ParamId::from_u8(g.id) {
                    Some(ParamId::GyroBiasRadS) => ParamValue {
                        id: g.id,
                        status: ParamStatus::Ok,
                        value: (self.balance.gyro_bias_rad_s() as f32).to_bits(),
                    },
                    Some(id) => ParamValue {
                        id: g.id,
                        status: ParamStatus::Ok,
                        value: self.params.get(id),
                    },
                    None => ParamValue {
                        id: g.id,
                        status: ParamStatus::UnknownId,
                        value: 0,
                    },
                };
                self.send(tx, &Message::ParamValue(pv));
            }
            Message::ParamSet(s) if self.handshake => {
                let pv = self.param_set(s.id, s.value);
                self.send(tx, &Message::ParamValue(pv));
            }
            // Only a board that announces DESCRIBE answers (an older one would not know it).
            Message::DescribeGet(_)
                if self.handshake && self.cfg.capabilities & caps::DESCRIBE != 0 =>
            {
                let d = self.cfg.describe();
                self.send(tx, &Message::Describe(d));
            }
            // Commands and params before the handshake, heartbeats (they do not feed the
            // watchdog) and MCU -> host types are ignored.
            _ => {}
        }
    }

    fn on_hello<T: FnMut(&[u8])>(&mut self, h: &Hello, tx: &mut T) {
        let ok = h.check().is_ok();
        if self.armed && self.failsafe == Failsafe::Off {
            // A (re)connecting host starts from disarmed; a running failsafe keeps running.
            self.armed = false;
            self.active = None;
        }
        // a new session: its commands are not compared with the last host's
        self.last_cmd_tick = None;
        let ack = HelloAck::answer(h, self.params.tick_rate_hz as u16, self.cfg.capabilities);
        if ok {
            self.handshake = true;
            self.faults &= !FaultCode::HandshakeMismatch.bit();
            self.since_cmd = 0;
            self.takeover_ok = matches!(self.failsafe, Failsafe::Balancing { .. });
            self.send(tx, &Message::HelloAck(ack));
        } else {
            self.handshake = false;
            self.faults |= FaultCode::HandshakeMismatch.bit();
            self.event(FaultCode::HandshakeMismatch, tx);
            if self.cfg.ack_mismatched_hello {
                self.send(tx, &Message::HelloAck(ack));
            }
        }
    }

    fn param_set(&mut self, raw_id: u8, value: u32) -> ParamValue {
        let Some(id) = ParamId::from_u8(raw_id) else {
            return ParamValue {
                id: raw_id,
                status: ParamStatus::UnknownId,
                value: 0,
            };
        };
        if id == ParamId::GyroBiasRadS {
            return ParamValue {
                id: raw_id,
                status: ParamStatus::ReadOnly,
                value: (self.balance.gyro_bias_rad_s() as f32).to_bits(),
            };
        }
        let busy = id == ParamId::TickRateHz && (self.armed || self.failsafe != Failsafe::Off);
        let status = if busy {
            ParamStatus::Busy
        } else {
            match self.params.with(id, value) {
                None => ParamStatus::OutOfRange,
                Some(p) => {
                    let new_rate =
                        id == ParamId::TickRateHz && p.tick_rate_hz != self.params.tick_rate_hz;
                    if new_rate && self.cfg.fixed_tick_rate {
                        ParamStatus::OutOfRange
                    } else if new_rate {
                        match self.balance.set_period(1.0 / p.tick_rate_hz as f64) {
                            Ok(()) => {
                                self.params = p;
                                ParamStatus::Ok
                            }
                            Err(_) => ParamStatus::OutOfRange,
                        }
                    } else {
                        self.params = p;
                        ParamStatus::Ok
                    }
                }
            }
        };
        ParamValue {
            id: raw_id,
            status,
            value: self.params.get(id),
        }
    }

    fn on_command<T: FnMut(&[u8])>(&mut self, c: Command, tx: &mut T) {
        let dl = Command::duty_to_f32(c.duty_left);
        let dr = Command::duty_to_f32(c.duty_right);
        if !(dl.is_finite() && dr.is_finite())
            || c.duty_left == i16::MIN
            || c.duty_right == i16::MIN
        {
            self.event(FaultCode::NonFiniteCommand, tx);
            return;
        }
        if c.flags & cmd_flags::ARM == 0 {
            if c.flags & cmd_flags::CLEAR_FAULTS != 0 {
                self.faults = 0;
                self.failsafe = Failsafe::Off;
                self.saturated_ticks = 0;
                self.imu_errors = 0;
            } else if matches!(
                self.failsafe,
                Failsafe::Braking { .. } | Failsafe::Balancing { .. }
            ) {
                // The host is back and asks for the motors off: end the failsafe action now.
                self.finish_failsafe(tx);
            }
            self.armed = false;
            self.active = None;
            if c.flags & cmd_flags::CALIBRATE != 0
                && self.failsafe == Failsafe::Off
                && self.calib_left == 0
            {
                // A host asks for a calibration window it shares: start a fresh one, so a host
                // that connects after the boot calibration still calibrates on still samples.
                self.balance.restart_calibration();
                self.calib_left = self.cfg.gyro_calibration_ticks.max(1);
            }
            return;
        }
        // ARM with TAKEOVER while the balance failsafe holds, from a host that handshook since
        // it began: the host's commands drive the motors from this tick on, without a disarm.
        if c.flags & cmd_flags::TAKEOVER != 0
            && self.takeover_ok
            && matches!(self.failsafe, Failsafe::Balancing { .. })
            && self.armed
            && self.faults == 0
        {
            self.failsafe = Failsafe::Off;
            self.takeover_ok = false;
            self.active = Some(c);
            return;
        }
        // ARM set. During or after a failsafe, or with a latched fault, it is refused: the
        // host must send CLEAR_FAULTS (with ARM clear), then a fresh ARM.
        if self.failsafe != Failsafe::Off
            || self.faults != 0
            || self.calib_left > 0
            || self.sample_in_window
        {
            return;
        }
        self.armed = true;
        self.active = Some(c);
    }

    fn enter_failsafe<T: FnMut(&[u8])>(&mut self, tx: &mut T) {
        self.active = None;
        match self.params.failsafe_mode {
            FailsafeMode::Coast => self.finish_failsafe(tx),
            FailsafeMode::Brake => {
                self.failsafe = Failsafe::Braking {
                    ticks_left: ticks_for(self.cfg.fallback.brake_s, self.params.tick_rate_hz),
                }
            }
            FailsafeMode::Balance if self.est_valid => {
                // a fresh LQR law (the controller only: the estimator keeps its origin) and
                // no fault left from an earlier failsafe
                self.balance.controller_mut().reset();
                self.balance.clear_faults();
                self.balance.hold_at(self.est.state[0]);
                self.takeover_ok = false;
                self.failsafe = Failsafe::Balancing { elapsed: 0 };
            }
            FailsafeMode::Balance => self.finish_failsafe(tx),
        }
    }

    fn finish_failsafe<T: FnMut(&[u8])>(&mut self, tx: &mut T) {
        self.armed = false;
        self.active = None;
        self.failsafe = Failsafe::Done;
        self.latch(FaultCode::WatchdogExpired, tx);
    }

    fn compute_output<T: FnMut(&[u8])>(&mut self, tx: &mut T) -> [MotorOutput; 2] {
        const COAST: [MotorOutput; 2] = [MotorOutput::Coast; 2];
        if !self.armed {
            if matches!(
                self.failsafe,
                Failsafe::Braking { .. } | Failsafe::Balancing { .. }
            ) {
                // Disarmed by a fault while the failsafe ran.
                self.finish_failsafe(tx);
            }
            return COAST;
        }
        let duty_max = f64::from(self.params.duty_max);
        match self.failsafe {
            Failsafe::Braking { ticks_left } => {
                if ticks_left == 0 {
                    self.finish_failsafe(tx);
                    COAST
                } else {
                    self.failsafe = Failsafe::Braking {
                        ticks_left: ticks_left - 1,
                    };
                    [MotorOutput::Brake; 2]
                }
            }
            Failsafe::Balancing { elapsed } => {
                // hold until a host takes over, a fault latches (the battery included), or
                // HoldMaxS passes
                let elapsed = elapsed + 1;
                let hold_max = f64::from(self.params.hold_max_s);
                let rate = self.params.tick_rate_hz;
                if !below_tick_limit(elapsed, self.params.hold_max_s, rate)
                    && elapsed >= ticks_for(hold_max, rate)
                {
                    self.latch(FaultCode::HoldExpired, tx);
                    self.finish_failsafe(tx);
                    return COAST;
                }
                self.failsafe = Failsafe::Balancing { elapsed };
                // the reference is a hold (BalanceLoop::hold_at): it has no time to follow
                let d = self
                    .balance
                    .step_estimated_duty(0.0, &self.est, &self.sample_now);
                if d.faults != 0 {
                    // the loop refused its inputs (a non-finite value): no drive
                    return COAST;
                }
                let mut out = COAST;
                for (o, &di) in out.iter_mut().zip(d.duty.iter()) {
                    let c = di.clamp(-duty_max, duty_max);
                    if d.command.saturated || c != di {
                        self.duty_clamped = true;
                    }
                    *o = if c.is_finite() {
                        MotorOutput::Duty(c as f32)
                    } else {
                        MotorOutput::Coast
                    };
                }
                out
            }
            Failsafe::Done => COAST,
            Failsafe::Off => {
                let Some(c) = self.active else {
                    return COAST;
                };
                if c.flags & cmd_flags::BRAKE != 0 {
                    self.saturated_ticks = 0;
                    return [MotorOutput::Brake; 2];
                }
                let dm = self.params.duty_max;
                let mut out = COAST;
                let mut at_max = false;
                for (o, raw) in out.iter_mut().zip([c.duty_left, c.duty_right]) {
                    let d = Command::duty_to_f32(raw);
                    let cl = d.clamp(-dm, dm);
                    if cl != d {
                        self.duty_clamped = true;
                    }
                    at_max |= libm::fabsf(cl) >= dm;
                    *o = MotorOutput::Duty(cl);
                }
                self.saturated_ticks = if at_max { self.saturated_ticks + 1 } else { 0 };
                let lim = self.cfg.saturation_limit_ticks;
                if lim > 0 && self.saturated_ticks >= lim {
                    self.latch(FaultCode::DutySaturation, tx);
                    return COAST;
                }
                out
            }
        }
    }

    /// The armed-only limits: LowBattery, LoopOverrun, EncoderError, WheelSpeedLimit.
    fn check_limits<T: FnMut(&[u8])>(&mut self, overrun: bool, tx: &mut T) {
        if !self.armed {
            return;
        }
        if self.low_battery_ticks >= self.cfg.low_battery_ticks.max(1) {
            self.latch(FaultCode::LowBattery, tx);
        }
        if overrun {
            self.latch(FaultCode::LoopOverrun, tx);
        }
        let max_step = self.cfg.max_encoder_step_counts;
        let stalled = self.cfg.encoder_stall_ticks;
        let encoder_bad = (max_step > 0 && self.enc_step > max_step)
            || (stalled > 0 && self.stall_ticks.iter().any(|&n| n >= stalled));
        if encoder_bad {
            self.latch(FaultCode::EncoderError, tx);
        }
        // a wheel speed estimated from an encoder found broken on this tick says nothing
        let w = f64::from(self.cfg.wheel_speed_limit_rad_s);
        if w > 0.0
            && !encoder_bad
            && self.est_valid
            && self
                .est
                .wheel_speed_rad_s
                .iter()
                .any(|&s| libm::fabs(s) > w)
        {
            self.latch(FaultCode::WheelSpeedLimit, tx);
        }
    }

    /// Latch `code` (disarming) and send its Fault frame once per occurrence.
    fn latch<T: FnMut(&[u8])>(&mut self, code: FaultCode, tx: &mut T) {
        if code != FaultCode::WatchdogExpired {
            self.armed = false;
            self.active = None;
        }
        if self.faults & code.bit() == 0 {
            self.faults |= code.bit();
            self.event(code, tx);
        }
    }

    fn event<T: FnMut(&[u8])>(&mut self, code: FaultCode, tx: &mut T) {
        let f = Fault {
            code,
            tick: self.tick,
        };
        self.send(tx, &Message::Fault(f));
    }

    fn send<T: FnMut(&[u8])>(&mut self, tx: &mut T, msg: &Message) {
        let mut buf = [0u8; MAX_FRAME_LEN];
        match encode_frame(msg, self.link_seq, &mut buf) {
            Ok(n) => {
                self.link_seq = self.link_seq.wrapping_add(1);
                tx(&buf[..n]);
            }
            Err(_) => self.tx_errors = self.tx_errors.wrapping_add(1),
        }
    }

    /// The `Sensor.status` bits as of the last tick.
    pub fn status(&self) -> u16 {
        let mut s = 0;
        if self.armed {
            s |= status::ARMED;
        }
        if self.handshake {
            s |= status::HANDSHAKE_DONE;
        }
        if self.failsafe != Failsafe::Off {
            s |= status::FAILSAFE_ACTIVE;
        }
        if matches!(self.failsafe, Failsafe::Balancing { .. }) {
            s |= status::FALLBACK_BALANCING;
        }
        // exactly the frames whose sample is in the window, so that a host that averages the
        // flagged frames uses the MCU's own samples
        if self.sample_in_window {
            s |= status::CALIBRATING;
        }
        if self.faults != 0 {
            s |= status::FAULT_LATCHED;
        }
        if self.duty_clamped {
            s |= status::DUTY_CLAMPED;
        }
        s
    }

    /// The coarse state.
    pub fn state(&self) -> State {
        match self.failsafe {
            Failsafe::Braking { .. } => State::Failsafe(FailsafePhase::Braking),
            Failsafe::Balancing { .. } => State::Failsafe(FailsafePhase::Balancing),
            Failsafe::Done => State::Failsafe(FailsafePhase::Done),
            Failsafe::Off if self.faults != 0 => State::Faulted,
            Failsafe::Off if self.armed => State::Armed,
            Failsafe::Off => State::Disarmed,
        }
    }

    /// Latched fault bits (`bit code - 1` per `FaultCode`).
    pub fn faults(&self) -> u16 {
        self.faults
    }
    /// The parameters in force.
    pub fn params(&self) -> &Params {
        &self.params
    }
    /// The configuration given at construction.
    pub fn config(&self) -> &FirmwareConfig {
        &self.cfg
    }
    /// The latest state estimate `[x, xdot, theta, thetadot]` and wheel speeds.
    pub fn estimate(&self) -> &Estimate {
        &self.est
    }
    /// The motor outputs applied at the last tick `[left, right]`.
    pub fn output(&self) -> [MotorOutput; 2] {
        self.output
    }
    /// Ticks run so far (the `tick` of the next Sensor frame).
    pub fn tick_count(&self) -> u32 {
        self.tick
    }
    /// Ticks since the last valid Command.
    pub fn ticks_since_command(&self) -> u32 {
        self.since_cmd
    }
    /// Receive-side link counters.
    pub fn link_stats(&self) -> ismc_proto::DecoderStats {
        self.decoder.stats()
    }
    /// Ticks on which [`Board::drive`] reported a hardware error.
    pub fn drive_errors(&self) -> u32 {
        self.drive_errors
    }
    /// The board.
    pub fn board(&self) -> &B {
        &self.board
    }
    /// The board, mutably (a SIL harness updates its simulated sensors through this).
    pub fn board_mut(&mut self) -> &mut B {
        &mut self.board
    }
    /// Replace the fallback LQR gains (takes effect at the next failsafe).
    pub fn set_fallback_gains(&mut self, gains: [f64; 4]) {
        self.cfg.fallback.gains = gains;
        self.balance.controller_mut().set_gains(gains);
    }
}

fn battery_mv(v: f32) -> u16 {
    if v.is_finite() && v > 0.0 {
        libm::roundf((v * 1000.0).min(65535.0)) as u16
    } else {
        0
    }
}
