//! # ismc-vrobot
//!
//! The virtual robot: the real `firmware-bridge` state machine (handshake,
//! watchdog, failsafe, fallback balance loop) running on simulated peripherals
//! ([`SimBoard`]) over the `ismc-sim` plant, sensor and motor models. It takes
//! the host's bytes and returns the MCU's bytes one tick at a time, so a pty or
//! slcan server can put it behind a real byte path, and it keeps its own record
//! of ground truth and of the firmware's state changes.
//!
//! On a stand ([`VirtualRobotOptions::on_stand`]) the body is held upright and fixed and
//! each wheel turns on its own under its motor ([`ismc_sim::stand`]): the set-up of the
//! wheel steps of `twmr calibrate`.
//!
//! Processor in the loop ([`PilPlant`]): the same plant, sensors and stepping with the firmware
//! taken out, served to the firmware running on an emulated MCU over the PIL link
//! (`firmware_bridge::pil`).
//! In real time, [`realtime::RealtimeRunner`] ticks the robot on its own thread with absolute
//! deadlines, serving it on a pty with the serial protocol or as an slcan adapter
//! ([`slcan`]).

#![warn(missing_docs)]

pub mod inject;
pub mod realtime;
pub mod rtsys;
pub mod slcan;

pub use inject::{FaultKind, InjectError, Injection, Wheel};

use firmware_bridge::{Board, Firmware, FirmwareConfig, FirmwareError, ImuReading, MotorOutput};
use ismc_proto::{
    caps, encode_frame, status, CanFrame, CanReceiver, CanSender, FailsafeMode, FrameDecoder,
    MAX_FRAME_LEN,
};
use ismc_sim::actuator::{DcMotorModel, WheelDrive};
use ismc_sim::plant::{Plant, PlantInput};
use ismc_sim::rng::Rng;
use ismc_sim::sensors::SensorModel;
use ismc_sim::stand::Stand;
use ismc_sim::{Scenario, ScenarioError};

/// Simulated peripherals: encoders, IMU and battery read from the plant;
/// H-bridges into the DC-motor model.
#[derive(Debug, Clone)]
pub struct SimBoard {
    /// The true robot.
    pub plant: Plant,
    sensors: SensorModel,
    motors: DcMotorModel,
    rng: Rng,
    applied: PlantInput,
    /// Time since the robot was released [s].
    pub time_s: f64,
    /// True while the robot is held still (before the first arming).
    pub held: bool,
    cache: Option<ismc_core::SensorSample>,
    drive_log: [MotorOutput; 2],
    /// The wheels on the stand, when the robot is on one (the body is then fixed).
    pub stand: Option<Stand>,
    wheel_inputs: [PlantInput; 2],
    /// Scheduled faults ([`SimBoard::inject`]).
    injections: Vec<Injection>,
    /// The tick under way (set by the world before the firmware samples).
    tick: u64,
    /// The battery voltage of the scenario [V] (the motors' when no injection acts).
    battery_nominal_v: f64,
    /// The encoder counts read last `[left, right]` (an unplugged encoder keeps reading them).
    last_counts: [i32; 2],
}

impl SimBoard {
    fn sample(&mut self) -> ismc_core::SensorSample {
        if let Some(s) = self.cache {
            return s;
        }
        let s = match &self.stand {
            // the body is fixed on the stand: it reads as held still, the wheels turn
            Some(stand) => self.sensors.sample_wheels(
                &mut self.rng,
                &self.plant,
                self.time_s,
                &self.applied,
                self.motors.battery_v,
                true,
                stand.angle_rad,
            ),
            None => self.sensors.sample(
                &mut self.rng,
                &self.plant,
                self.time_s,
                &self.applied,
                self.motors.battery_v,
                self.held,
            ),
        };
        self.cache = Some(s);
        s
    }

    /// The outputs the firmware applied last `[left, right]`.
    pub fn last_outputs(&self) -> [MotorOutput; 2] {
        self.drive_log
    }

    /// The faults scheduled so far.
    pub fn injections(&self) -> &[Injection] {
        &self.injections
    }

    /// Before tick `tick` samples: the battery voltage in force on it.
    fn begin_tick(&mut self, tick: u64) {
        self.tick = tick;
        let mut v = self.battery_nominal_v;
        for i in self.injections.iter().filter(|i| i.active(tick)) {
            if let FaultKind::BatteryVoltage { volts } = i.kind {
                v = volts;
            }
        }
        self.motors.battery_v = v;
    }

    /// Whether a [`FaultKind::McuReset`] is scheduled for tick `tick`.
    fn resets_at(&self, tick: u64) -> bool {
        self.injections
            .iter()
            .any(|i| i.kind == FaultKind::McuReset && i.at_tick == tick)
    }

    /// How late the MCU clock runs on tick `tick`, from the [`FaultKind::TickLate`] at or
    /// before it [s].
    fn clock_late_s(&self, tick: u64) -> f64 {
        self.injections
            .iter()
            .filter_map(|i| match i.kind {
                FaultKind::TickLate { delay_s } if i.at_tick <= tick => Some(delay_s),
                _ => None,
            })
            .sum()
    }

    /// Each wheel's true angle relative to the body, positive forward `[left, right]` [rad]
    /// (on the ground the plant's `(x -+ (W/2) psi) / r_i - theta`, plus the backlash
    /// coordinate).
    pub fn wheel_angles_rad(&self) -> [f64; 2] {
        match &self.stand {
            Some(stand) => stand.angle_rad,
            None => self.plant.wheel_angles_rad(),
        }
    }
}

fn f32x3(v: [f64; 3]) -> [f32; 3] {
    [v[0] as f32, v[1] as f32, v[2] as f32]
}

impl Board for SimBoard {
    fn encoders(&mut self) -> [i32; 2] {
        self.cache = None;
        let mut counts = self.sample().encoder_counts;
        let tick = self.tick;
        for inj in &self.injections {
            match inj.kind {
                FaultKind::EncoderJump { wheel, counts: c } if inj.at_tick <= tick => {
                    let w = wheel as usize;
                    counts[w] = counts[w].wrapping_add(c);
                }
                _ => {}
            }
        }
        for inj in self.injections.iter().filter(|i| i.active(tick)) {
            if let FaultKind::EncoderUnplugged { wheel } = inj.kind {
                counts[wheel as usize] = self.last_counts[wheel as usize];
            }
        }
        self.last_counts = counts;
        counts
    }
    fn imu(&mut self) -> Option<ImuReading> {
        let tick = self.tick;
        let failed = self
            .injections
            .iter()
            .any(|i| i.kind == FaultKind::ImuFailure && i.active(tick));
        if failed {
            return None;
        }
        let s = self.sample();
        Some(ImuReading {
            gyro_rad_s: f32x3(s.gyro_rad_s),
            accel_mps2: f32x3(s.accel_mps2),
        })
    }
    fn battery_volts(&mut self) -> f32 {
        self.sample().battery_v as f32
    }
    fn drive(&mut self, left: MotorOutput, right: MotorOutput) -> bool {
        let map = |o: MotorOutput| match o {
            MotorOutput::Coast => WheelDrive::Coast,
            MotorOutput::Brake => WheelDrive::Brake,
            MotorOutput::Duty(d) => WheelDrive::Duty(f64::from(d)),
        };
        let wheels = [map(left), map(right)];
        self.applied = self.motors.input(wheels);
        self.wheel_inputs = self.motors.wheel_inputs(wheels);
        self.drive_log = [left, right];
        true
    }
}

/// A change of the firmware's status or fault bits, as the virtual robot saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Event {
    /// MCU tick.
    pub tick: u64,
    /// Status bits after the change (`ismc_proto::status`).
    pub status: u16,
    /// Latched fault bits after the change.
    pub faults: u16,
}

/// Ground truth, one row per tick.
#[derive(Debug, Clone, Default)]
pub struct Truth {
    /// MCU tick.
    pub tick: Vec<u64>,
    /// Time since release [s] (0 while held).
    pub time_s: Vec<f64>,
    /// True state at the start of the tick.
    pub states: Vec<[f64; 4]>,
    /// True heading, yaw rate and world position at the start of the tick `[psi, psidot, X, Y]`
    /// [rad, rad/s, m, m].
    pub yaw: Vec<[f64; 4]>,
    /// Duty the firmware applied (0 for coast/brake) `[left, right]`.
    pub duty: Vec<[f64; 2]>,
    /// Status bits.
    pub status: Vec<u16>,
    /// Fault bits.
    pub faults: Vec<u16>,
}

/// Virtual-robot options beyond the scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualRobotOptions {
    /// What the firmware does when the host goes silent.
    pub failsafe: FailsafeMode,
    /// Ticks without a valid command before the failsafe acts.
    pub watchdog_ticks: u32,
    /// Hold the robot still at its initial pose until the first arming.
    pub hold_until_armed: bool,
    /// The robot ticks once per host frame (advertised as `caps::LOCKSTEP` in the HelloAck).
    pub lockstep: bool,
    /// The robot sits on a stand: the body is held upright (`theta = 0`) and fixed for the
    /// whole run, whatever the scenario's initial state, and each wheel turns freely under
    /// its own motor with its inertia and the joint friction.
    pub on_stand: bool,
    /// The firmware announces `caps::DESCRIBE` and answers a `DescribeGet` from its
    /// configuration (the scenario's robot file). Off, it behaves as firmware older than the
    /// Describe message: a host cannot check its robot file against it.
    pub describe: bool,
}

impl Default for VirtualRobotOptions {
    fn default() -> Self {
        Self {
            failsafe: FailsafeMode::Balance,
            watchdog_ticks: 50,
            hold_until_armed: true,
            lockstep: true,
            on_stand: false,
            describe: true,
        }
    }
}

/// Why a virtual robot could not be built.
#[derive(Debug, Clone, PartialEq)]
pub enum VirtualRobotError {
    /// The scenario was refused.
    Scenario(ScenarioError),
    /// The firmware configuration was refused.
    Firmware(FirmwareError),
}

impl core::fmt::Display for VirtualRobotError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            VirtualRobotError::Scenario(e) => write!(f, "{e}"),
            VirtualRobotError::Firmware(e) => write!(f, "firmware configuration refused: {e}"),
        }
    }
}

impl std::error::Error for VirtualRobotError {}

/// The robot's world around its MCU, one tick at a time: the plant advances under the outputs
/// the firmware applied, the robot is held still until it is first armed, and every tick
/// leaves a row of ground truth. The in-process [`VirtualRobot`] and the processor-in-the-loop
/// [`PilPlant`] both step their [`SimBoard`] through it, so the two cannot drift apart.
#[derive(Debug, Clone)]
struct World {
    period_s: f64,
    substeps: u32,
    fall_angle_rad: f64,
    ticks: u64,
    released_at: Option<u64>,
    fallen_at: Option<u64>,
    truth: Truth,
    events: Vec<Event>,
    last: (u16, u16),
    /// True state and time at the start of the tick under way.
    start: ([f64; 4], f64),
    /// True `[psi, psidot, X, Y]` at the start of the tick under way.
    start_yaw: [f64; 4],
    /// How late the tick under way runs ([`FaultKind::TickLate`]) [s].
    late_s: f64,
}

impl World {
    fn new(sc: &Scenario) -> Self {
        Self {
            period_s: sc.period_s,
            substeps: sc.substeps,
            fall_angle_rad: sc.plant.fall_angle_rad,
            ticks: 0,
            released_at: None,
            fallen_at: None,
            truth: Truth::default(),
            events: Vec::new(),
            last: (0, 0),
            start: ([0.0; 4], 0.0),
            start_yaw: [0.0; 4],
            late_s: 0.0,
        }
    }

    /// The MCU clock of the tick under way [us] (wrapping), after [`World::begin`]: its
    /// scheduled time, plus the lateness injected up to it.
    fn now_us(&self) -> u32 {
        ((self.ticks as f64 * self.period_s + self.late_s) * 1e6).round() as u64 as u32
    }

    /// Before the firmware samples: note the true state the tick starts from, and put the
    /// board's injected faults of this tick in force.
    fn begin(&mut self, board: &mut SimBoard) {
        board.begin_tick(self.ticks);
        self.late_s = board.clock_late_s(self.ticks);
        let s = board.plant.state;
        self.start = ([s[0], s[1], s[2], s[3]], board.time_s);
        self.start_yaw = board.plant.yaw;
    }

    /// After the firmware's tick (`st`, `faults` its status and fault bits): release the robot
    /// at its first arming, advance the plant (or the stand) one period under the outputs
    /// `board` was given, and record the tick.
    fn end(&mut self, board: &mut SimBoard, st: u16, faults: u16) {
        if (st, faults) != self.last {
            self.events.push(Event {
                tick: self.ticks,
                status: st,
                faults,
            });
            self.last = (st, faults);
        }
        // a robot held until armed is released at its first arming; one never held has no
        // release (`released_at` stays None)
        if board.held && st & status::ARMED != 0 {
            board.held = false;
            self.released_at = Some(self.ticks);
        }
        let outputs = board.last_outputs();
        let duty = outputs.map(|o| match o {
            MotorOutput::Duty(d) => f64::from(d),
            _ => 0.0,
        });
        // a late next tick: the outputs of this one act that much longer
        let dt = self.period_s + (board.clock_late_s(self.ticks + 1) - self.late_s);
        if let Some(stand) = board.stand.as_mut() {
            stand.advance(dt, self.substeps, &board.wheel_inputs);
            if !board.held {
                board.time_s += dt;
            }
        } else if !board.held && self.fallen_at.is_none() {
            let t = board.time_s;
            let input = board.applied;
            board.plant.advance(t, dt, self.substeps, &input);
            board.time_s += dt;
            if board.plant.check_fallen(self.fall_angle_rad) {
                self.fallen_at = Some(self.ticks);
            }
        }
        let (state, time_s) = self.start;
        self.truth.tick.push(self.ticks);
        self.truth.time_s.push(time_s);
        self.truth.states.push(state);
        self.truth.yaw.push(self.start_yaw);
        self.truth.duty.push(duty);
        self.truth.status.push(st);
        self.truth.faults.push(faults);
        self.ticks += 1;
    }
}

/// The firmware configuration a virtual robot of `sc` runs with: the scenario's rate, limits
/// (`[safety]` tilt limit and saturation limit, the drive's `duty_max`), calibration window,
/// model, estimator, drive mapping and (as fallback gains) its controller's gains, and the
/// failsafe and watchdog of `opts`; the other limits are [`FirmwareConfig::default`]'s. Its
/// `Describe` answer is so the scenario's estimator's (from its robot file), unless
/// `opts.describe` is off.
pub fn firmware_config(sc: &Scenario, opts: &VirtualRobotOptions) -> FirmwareConfig {
    let rate = (1.0 / sc.period_s).round();
    let mut cfg = FirmwareConfig {
        tick_rate_hz: rate as u32,
        watchdog_ticks: opts.watchdog_ticks,
        failsafe_mode: opts.failsafe,
        tilt_limit_rad: sc.safety.tilt_limit_rad as f32,
        duty_max: sc.drive.duty_max as f32,
        // the same check as the host's (ismc_core::SafetyConfig): |duty| at duty_max this long
        saturation_limit_ticks: sc.safety.saturation_limit_ticks,
        gyro_calibration_ticks: sc.calibration_ticks(),
        model: sc.model,
        estimator: sc.estimator,
        drive: sc.drive,
        // the world steps at the scenario's period: a new TickRateHz would leave the HelloAck
        // and the timestamps disagreeing with it, so the robot refuses one
        fixed_tick_rate: true,
        ..FirmwareConfig::default()
    };
    cfg.fallback.gains = sc.controller.gains;
    if opts.lockstep {
        cfg.capabilities |= caps::LOCKSTEP;
    }
    if !opts.describe {
        cfg.capabilities &= !caps::DESCRIBE;
    }
    cfg
}

impl SimBoard {
    /// The simulated peripherals of `sc` (checked first): its true plant, DC motors and
    /// sensors, the noise seeded by the scenario's seed; held still until armed when `opts`
    /// says so, on a stand when it says so.
    pub fn new(sc: &Scenario, opts: &VirtualRobotOptions) -> Result<Self, VirtualRobotError> {
        sc.validate().map_err(VirtualRobotError::Scenario)?;
        let motors = ismc_sim::actuator::DcMotorModel::for_scenario(sc).ok_or_else(|| {
            VirtualRobotError::Scenario(ScenarioError {
                key: "actuator".into(),
                message: "the virtual robot drives DC motors: use actuator = \"dc_motor\"".into(),
            })
        })?;
        let sensors = ismc_sim::sensors::SensorModel::for_scenario(sc).ok_or_else(|| {
            VirtualRobotError::Scenario(ScenarioError {
                key: "sensors".into(),
                message: "the virtual robot has real sensors: use sensors = \"modelled\"".into(),
            })
        })?;
        let battery_nominal_v = motors.battery_v;
        let mut plant = Plant::new(&sc.plant);
        if opts.on_stand {
            plant.state = [0.0; ismc_sim::plant::N_STATES];
        }
        Ok(SimBoard {
            stand: opts.on_stand.then(|| Stand::new(&sc.plant)),
            wheel_inputs: [PlantInput::default(); 2],
            plant,
            sensors,
            motors,
            rng: Rng::new(sc.seed),
            applied: PlantInput::default(),
            time_s: 0.0,
            held: opts.hold_until_armed,
            cache: None,
            drive_log: [MotorOutput::Coast; 2],
            injections: Vec::new(),
            tick: 0,
            battery_nominal_v,
            last_counts: [0; 2],
        })
    }
}

/// The firmware on simulated peripherals over the SIL plant.
pub struct VirtualRobot {
    fw: Firmware<SimBoard>,
    /// The world's clock at the firmware's last power-on [us] (its own clock counts from it).
    boot_us: u32,
    world: World,
    /// Lock-step: the bytes of a host frame not yet complete.
    partial: Vec<u8>,
}

/// The ground-truth accessors the in-process and the PIL robot share.
macro_rules! world_accessors {
    () => {
        /// Control period [s].
        pub fn period_s(&self) -> f64 {
            self.world.period_s
        }
        /// Ticks run so far.
        pub fn ticks(&self) -> u64 {
            self.world.ticks
        }
        /// Tick at which the robot held until armed was released (its first arming), if it
        /// was; None for a robot never held (`hold_until_armed` false).
        pub fn released_at(&self) -> Option<u64> {
            self.world.released_at
        }
        /// Tick at which the body hit the ground, if it did.
        pub fn fallen_at(&self) -> Option<u64> {
            self.world.fallen_at
        }
        /// Ground truth so far.
        pub fn truth(&self) -> &Truth {
            &self.world.truth
        }
        /// Status and fault changes so far.
        pub fn events(&self) -> &[Event] {
            &self.world.events
        }
    };
}

mod pil;
pub use pil::{PilPhase, PilPlant, PilPlantError};

impl VirtualRobot {
    /// Build from a scenario: its true plant, sensors and DC motors, and its
    /// model, estimator and drive mapping for the firmware's fallback loop.
    pub fn new(sc: &Scenario, opts: VirtualRobotOptions) -> Result<Self, VirtualRobotError> {
        let board = SimBoard::new(sc, &opts)?;
        let fw = Firmware::new(board, firmware_config(sc, &opts))
            .map_err(VirtualRobotError::Firmware)?;
        Ok(Self {
            fw,
            boot_us: 0,
            world: World::new(sc),
            partial: Vec::new(),
        })
    }

    /// Lock-step (PROTOCOL.md section 10): the host's bytes `rx`, any split, as a lock-step MCU
    /// takes them. Each complete Command frame is one [`VirtualRobot::tick`] (its answers and
    /// Sensor appended to `tx`); every other frame (a Hello, a parameter request, a heartbeat,
    /// a damaged frame, a stray 0x00) is handled without a tick ([`Firmware::service`]).
    /// Returns the ticks run.
    pub fn lockstep(&mut self, rx: &[u8], tx: &mut Vec<u8>) -> u32 {
        let mut ticks = 0;
        for &b in rx {
            self.partial.push(b);
            if b != 0 {
                continue;
            }
            // the buffer is taken out for the frame's handling and put back, emptied: its
            // allocation serves every frame
            let mut frame = core::mem::take(&mut self.partial);
            if ismc_proto::frame_is_command(&frame) {
                self.tick(&frame, tx);
                ticks += 1;
            } else {
                self.fw
                    .service(&frame, &mut |f: &[u8]| tx.extend_from_slice(f));
            }
            frame.clear();
            self.partial = frame;
        }
        ticks
    }

    /// One MCU tick: the firmware reads the simulated sensors, consumes `rx`
    /// (bytes from the host), drives the motors and appends its frames to `tx`;
    /// then the plant advances one period.
    pub fn tick(&mut self, rx: &[u8], tx: &mut Vec<u8>) {
        self.world.begin(self.fw.board_mut());
        if self.fw.board().resets_at(self.world.ticks) {
            self.restart_firmware();
        }
        let now_us = self.world.now_us().wrapping_sub(self.boot_us);
        self.fw
            .tick(now_us, rx, &mut |f: &[u8]| tx.extend_from_slice(f));
        let (st, faults) = (self.fw.status(), self.fw.faults());
        self.world.end(self.fw.board_mut(), st, faults);
    }

    /// A [`FaultKind::McuReset`]: the firmware as at power-on around the same board (the
    /// robot's peripherals and its motion are the world's), its clock from 0 at this tick.
    fn restart_firmware(&mut self) {
        // the firmware's own configuration built it before, so it builds it again
        if let Ok(fw) = Firmware::new(self.fw.board().clone(), *self.fw.config()) {
            self.fw = fw;
            self.boot_us = self.world.now_us();
        }
    }

    world_accessors!();

    /// The firmware (read-only).
    pub fn firmware(&self) -> &Firmware<SimBoard> {
        &self.fw
    }
    /// Each wheel's true angle relative to the body `[left, right]` [rad], positive forward.
    pub fn wheel_angles_rad(&self) -> [f64; 2] {
        self.fw.board().wheel_angles_rad()
    }
    /// Schedule a fault on the robot's peripherals or clock ([`inject`](crate::inject)),
    /// checked first: it may not start before [`VirtualRobot::ticks`] and its values must be in
    /// range ([`Injection::check`]).
    pub fn inject(&mut self, injection: Injection) -> Result<(), InjectError> {
        let now = self.world.ticks;
        injection.check(now)?;
        self.fw.board_mut().injections.push(injection);
        Ok(())
    }

    /// True when the robot is on a stand.
    pub fn on_stand(&self) -> bool {
        self.fw.board().stand.is_some()
    }
}

/// The robot's CAN transceiver, modelled as a bridge between the bus and the firmware's serial
/// frame endpoint: host frames are received with a [`CanReceiver`], handed to the firmware as
/// serial frames, and the firmware's frames go back out with their CAN layouts through a
/// [`CanSender`] (on classic CAN the sensor as its cyclic frames: three a tick, and the status
/// frame every 10 ticks and on a faults change).
#[derive(Debug, Clone)]
pub struct CanAdapter {
    rx: CanReceiver,
    tx: CanSender,
    from_fw: FrameDecoder,
    seq: u8,
}

impl CanAdapter {
    /// An adapter for node `base_id`, sending the sensor as one CAN FD frame when `fd`; fails
    /// for an illegal base id (see [`ismc_proto::check_can_base`]).
    pub fn new(base_id: u16, fd: bool) -> Result<Self, ismc_proto::Error> {
        Ok(Self {
            rx: CanReceiver::new(base_id)?,
            tx: CanSender::new(base_id, fd)?,
            from_fw: FrameDecoder::new(),
            seq: 0,
        })
    }

    /// Lock-step over CAN (PROTOCOL.md section 10): each host frame in `rx`, in order; a
    /// Command frame (the node's base id, classic) is one tick, every other frame is handled
    /// without one ([`Firmware::service`]). The MCU's frames are appended to `tx`. Returns the
    /// ticks run.
    pub fn lockstep(
        &mut self,
        robot: &mut VirtualRobot,
        rx: &[CanFrame],
        tx: &mut Vec<CanFrame>,
    ) -> u32 {
        let mut ticks = 0;
        for f in rx {
            if f.id == self.rx.base() + ismc_proto::CAN_OFF_COMMAND && !f.fd {
                self.tick(robot, core::slice::from_ref(f), tx);
                ticks += 1;
            } else {
                let bytes = self.frames_to_firmware(core::slice::from_ref(f));
                let mut out = Vec::with_capacity(2 * MAX_FRAME_LEN);
                robot
                    .fw
                    .service(&bytes, &mut |b: &[u8]| out.extend_from_slice(b));
                self.firmware_to_frames(&out, tx);
            }
        }
        ticks
    }

    /// One MCU tick of `robot` over CAN: the host's frames `rx` in, the MCU's frames appended
    /// to `tx`. Frames the receiver refuses are dropped (and counted in
    /// [`CanAdapter::receiver`]).
    pub fn tick(&mut self, robot: &mut VirtualRobot, rx: &[CanFrame], tx: &mut Vec<CanFrame>) {
        let bytes = self.frames_to_firmware(rx);
        let mut out = Vec::with_capacity(2 * MAX_FRAME_LEN);
        robot.tick(&bytes, &mut out);
        self.firmware_to_frames(&out, tx);
    }

    /// The host's CAN frames as the serial frames the firmware takes.
    fn frames_to_firmware(&mut self, rx: &[CanFrame]) -> Vec<u8> {
        let mut bytes = Vec::new();
        for f in rx {
            let mut buf = [0u8; MAX_FRAME_LEN];
            let n = match self.rx.push(f) {
                Some(Ok(m)) => encode_frame(&m, self.seq, &mut buf).ok(),
                // A Command whose CRC-8 holds but whose value the protocol forbids (duty
                // -32768, reserved flags): the firmware is the one to refuse it, and it reports
                // a Fault(NonFiniteCommand) as it does over serial.
                Some(Err(ismc_proto::Error::BadValue))
                    if f.id == self.rx.base() + ismc_proto::CAN_OFF_COMMAND && !f.fd =>
                {
                    let mut payload = [0u8; 8];
                    payload[0] = ismc_proto::type_id::COMMAND;
                    payload[1..].copy_from_slice(&f.data[..7]);
                    ismc_proto::encode_payload_frame(&payload, self.seq, &mut buf).ok()
                }
                _ => None,
            };
            if let Some(n) = n {
                self.seq = self.seq.wrapping_add(1);
                bytes.extend_from_slice(&buf[..n]);
            }
        }
        bytes
    }

    /// The firmware's serial frames `out` as CAN frames, appended to `tx`.
    fn firmware_to_frames(&mut self, out: &[u8], tx: &mut Vec<CanFrame>) {
        for (_, m) in self.from_fw.feed(out).flatten() {
            if let Ok(frames) = self.tx.encode(&m) {
                tx.extend_from_slice(frames.as_slice());
            }
        }
    }

    /// The receive side, with its counters.
    pub fn receiver(&self) -> &CanReceiver {
        &self.rx
    }
}
