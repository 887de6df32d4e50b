//! The virtual robot's world and wiring (`ismc_vrobot`'s `World`, `SimBoard`,
//! `firmware_config` and `CanAdapter`): what the firmware is configured with, what the simulated
//! peripherals read, when the robot is released and how its ground truth and events are kept,
//! and how a CAN Command with a forbidden value reaches the firmware.
//!
//! The expected values come from the documents, not from running the code:
//! - `firmware_config`'s doc comment and `firmware-bridge/src/config.rs` (each
//!   `FirmwareConfig` field and its default): the rate is `1 / period_s`, the limits are the
//!   scenario's `[safety]` and its drive's `duty_max`, the calibration window is
//!   `Scenario::calibration_ticks`, the model, estimator, drive and fallback gains are the
//!   scenario's, failsafe and watchdog come from the options, the tick rate is fixed, and the
//!   capabilities are the default ones plus `LOCKSTEP` (when lock-step) minus `DESCRIBE` (when
//!   `describe` is off);
//! - the scenario of `tests/common` (a 12 V battery without noise, so a Sensor reads
//!   12 000 mV) and `inject`'s documentation (an encoder jump adds its counts from its tick on,
//!   an IMU failure makes the IMU unreadable while active, `FirmwareConfig::imu_error_limit`'s
//!   default of 5 consecutive failed reads latches `ImuReadError`);
//! - the accessors' doc comments: `released_at` is the tick of the first arming of a robot held
//!   still until then (when `hold_until_armed`; a robot never held has none), `Truth::time_s` is the
//!   time since release (0 while held), a fallen body stays on the ground, and `events` has an
//!   entry exactly when the status or fault bits change;
//! - `firmware-bridge/PROTOCOL.md` sections 6 and 9: a classic Command frame at `base + 0x0`
//!   with a good CRC-8 and duty -32768 is refused with a `Fault(NonFiniteCommand)`, as over
//!   serial; a `ParamReq` whose op byte is neither 0 (get) nor 1 (set) is a bad frame, dropped.

mod common;

use firmware_bridge::FirmwareConfig;
use ismc_proto::{
    caps, cmd_flags, encode_frame, encode_payload_frame, status, type_id, CanFrame, CanReceiver,
    Command, FailsafeMode, Fault, FaultCode, FrameDecoder, Hello, Message, Sensor, CAN_OFF_COMMAND,
    CAN_OFF_PARAM_REQ, CRC8_AUTOSAR, DEFAULT_CAN_BASE, MAX_FRAME_LEN,
};
use ismc_sim::{PlantConfig, Scenario};
use ismc_vrobot::{
    firmware_config, CanAdapter, FaultKind, Injection, VirtualRobot, VirtualRobotOptions, Wheel,
};

/// The initial lean of the robots that must move once released [rad].
const LEAN_RAD: f64 = 0.05;

/// The shared DC-motor scenario, upright or leaning `lean_rad` forward.
fn scenario(lean_rad: f64) -> Scenario {
    let mut plant = PlantConfig::default();
    plant.initial_state[2] = lean_rad;
    common::dc_scenario(plant, 0.03)
}

fn robot(sc: &Scenario, opts: VirtualRobotOptions) -> VirtualRobot {
    VirtualRobot::new(sc, opts).expect("a valid scenario")
}

/// Options that never hold the robot still (no host needed to see it move).
fn not_held() -> VirtualRobotOptions {
    VirtualRobotOptions {
        hold_until_armed: false,
        ..VirtualRobotOptions::default()
    }
}

fn injection(kind: FaultKind, at_tick: u64, duration_ticks: Option<u64>) -> Injection {
    Injection {
        kind,
        at_tick,
        duration_ticks,
    }
}

/// Run `n` ticks with no host; the Sensor frame of each.
fn run_silent(r: &mut VirtualRobot, n: usize) -> Vec<Sensor> {
    let mut dec = FrameDecoder::new();
    (0..n)
        .map(|_| {
            let mut tx = Vec::new();
            r.tick(&[], &mut tx);
            dec.feed(&tx)
                .flatten()
                .find_map(|(_, m)| match m {
                    Message::Sensor(s) => Some(s),
                    _ => None,
                })
                .expect("a sensor every tick")
        })
        .collect()
}

/// A host over the serial protocol, one tick per call, keeping what the robot sent.
struct Host {
    robot: VirtualRobot,
    dec: FrameDecoder,
    seq: u8,
    /// The newest Sensor tick: the freshness each Command names.
    sensor_tick: u16,
    /// Every message the robot sent, in order.
    received: Vec<Message>,
}

impl Host {
    /// A host that has said Hello (on tick 0) to a robot of `sc` with `opts`.
    fn connected(sc: &Scenario, opts: VirtualRobotOptions) -> Self {
        let mut h = Self {
            robot: robot(sc, opts),
            dec: FrameDecoder::new(),
            seq: 0,
            sensor_tick: 0,
            received: Vec::new(),
        };
        h.send(&Message::Hello(Hello::new(7)));
        h
    }

    fn frame(&mut self, m: &Message) -> Vec<u8> {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(m, self.seq, &mut buf).expect("encodable");
        self.seq = self.seq.wrapping_add(1);
        buf[..n].to_vec()
    }

    /// One tick with the bytes `rx`.
    fn tick_with(&mut self, rx: &[u8]) {
        let mut tx = Vec::new();
        self.robot.tick(rx, &mut tx);
        for (_, m) in self.dec.feed(&tx).flatten() {
            if let Message::Sensor(s) = &m {
                self.sensor_tick = s.tick as u16;
            }
            self.received.push(m);
        }
    }

    /// One tick with the message `m`.
    fn send(&mut self, m: &Message) {
        let f = self.frame(m);
        self.tick_with(&f);
    }

    /// `ticks` ticks, each with a fresh zero-duty Command carrying `flags`.
    fn command(&mut self, flags: u8, ticks: u32) {
        for _ in 0..ticks {
            let c = Command {
                tick: self.sensor_tick,
                duty_left: 0,
                duty_right: 0,
                flags,
            };
            self.send(&Message::Command(c));
        }
    }

    fn faults_reported(&self) -> Vec<FaultCode> {
        self.received
            .iter()
            .filter_map(|m| match m {
                Message::Fault(f) => Some(f.code),
                _ => None,
            })
            .collect()
    }
}

/// The first tick whose recorded status has `ARMED`.
fn first_armed_tick(r: &VirtualRobot) -> Option<u64> {
    let t = r.truth();
    t.status
        .iter()
        .position(|s| s & status::ARMED != 0)
        .map(|k| t.tick[k])
}

/// A host that waits out the calibration window of `sc` and then sends ARM for `armed_ticks`
/// ticks (then nothing more).
fn armed_session(sc: &Scenario, opts: VirtualRobotOptions, armed_ticks: u32) -> Host {
    let mut h = Host::connected(sc, opts);
    h.command(0, sc.calibration_ticks() + 10);
    h.command(cmd_flags::ARM, armed_ticks);
    h
}

// --- firmware_config --------------------------------------------------------------------------

/// A scenario whose every value `firmware_config` takes differs from `FirmwareConfig`'s default.
fn unusual_scenario() -> Scenario {
    let mut sc = scenario(0.0);
    sc.period_s = 0.002;
    sc.safety.tilt_limit_rad = 0.4;
    sc.safety.saturation_limit_ticks = 250;
    sc.drive.duty_max = 0.8;
    sc.drive.nominal_battery_v = 11.1;
    sc.model.body_mass_kg *= 1.1;
    sc.estimator.complementary_tau_s *= 2.0;
    sc.controller.gains = [-1.5, -2.5, -30.0, -3.5];
    sc
}

#[test]
fn the_firmware_runs_with_the_scenario_rate_limits_model_and_the_options_failsafe() {
    let sc = unusual_scenario();
    let opts = VirtualRobotOptions {
        failsafe: FailsafeMode::Coast,
        watchdog_ticks: 80,
        ..VirtualRobotOptions::default()
    };
    let r = robot(&sc, opts);
    let cfg = *r.firmware().config();
    assert_eq!(cfg, firmware_config(&sc, &opts));
    let def = FirmwareConfig::default();
    // 2 ms a tick is 500 Hz; the 50 ms calibration window of the scenario is 25 of its ticks
    assert_eq!(cfg.tick_rate_hz, 500);
    assert_ne!(def.tick_rate_hz, 500);
    assert_eq!(cfg.gyro_calibration_ticks, 25);
    assert_eq!(cfg.watchdog_ticks, 80);
    assert_eq!(cfg.failsafe_mode, FailsafeMode::Coast);
    assert_ne!(def.failsafe_mode, FailsafeMode::Coast);
    assert_eq!(cfg.tilt_limit_rad, 0.4f32);
    assert_ne!(def.tilt_limit_rad, 0.4f32);
    assert_eq!(cfg.duty_max, 0.8f32);
    assert_ne!(def.duty_max, 0.8f32);
    assert_eq!(cfg.saturation_limit_ticks, 250);
    assert_ne!(def.saturation_limit_ticks, 250);
    assert_eq!(cfg.model, sc.model);
    assert_ne!(def.model, sc.model);
    assert_eq!(cfg.estimator, sc.estimator);
    assert_ne!(def.estimator, sc.estimator);
    assert_eq!(cfg.drive, sc.drive);
    assert_ne!(def.drive, sc.drive);
    assert_eq!(cfg.fallback.gains, sc.controller.gains);
    // the world steps at the scenario's period: the tick rate cannot be changed
    assert!(cfg.fixed_tick_rate);
    assert!(!def.fixed_tick_rate);
    // the limits the scenario does not name are the default's
    assert_eq!(cfg.imu_error_limit, def.imu_error_limit);
    assert_eq!(cfg.low_battery_v, def.low_battery_v);
    assert_eq!(cfg.command_max_age_ticks, def.command_max_age_ticks);
}

#[test]
fn capabilities_are_the_defaults_with_lockstep_and_describe_as_the_options_say() {
    let sc = scenario(0.0);
    let default_caps = FirmwareConfig::default().capabilities;
    assert_ne!(default_caps & caps::DESCRIBE, 0);
    assert_eq!(default_caps & caps::LOCKSTEP, 0);
    for (lockstep, describe, want) in [
        (true, true, default_caps | caps::LOCKSTEP),
        (false, true, default_caps),
        (
            true,
            false,
            (default_caps | caps::LOCKSTEP) & !caps::DESCRIBE,
        ),
        (false, false, default_caps & !caps::DESCRIBE),
    ] {
        let opts = VirtualRobotOptions {
            lockstep,
            describe,
            ..VirtualRobotOptions::default()
        };
        let h = Host::connected(&sc, opts);
        assert_eq!(
            h.robot.firmware().config().capabilities,
            want,
            "lockstep {lockstep}, describe {describe}"
        );
        // and the HelloAck announces them
        let ack = h.received.iter().find_map(|m| match m {
            Message::HelloAck(a) => Some(a.capabilities),
            _ => None,
        });
        assert_eq!(ack, Some(want), "lockstep {lockstep}, describe {describe}");
    }
}

#[test]
fn on_stand_says_whether_the_robot_is_on_a_stand() {
    let sc = scenario(0.0);
    for on_stand in [false, true] {
        let opts = VirtualRobotOptions {
            on_stand,
            ..VirtualRobotOptions::default()
        };
        assert_eq!(robot(&sc, opts).on_stand(), on_stand);
    }
}

// --- the simulated peripherals ----------------------------------------------------------------

#[test]
fn the_sensor_reads_the_scenario_battery_then_the_injected_voltage() {
    let mut r = robot(&scenario(LEAN_RAD), not_held());
    r.inject(injection(
        FaultKind::BatteryVoltage { volts: 7.5 },
        20,
        None,
    ))
    .expect("a valid injection");
    let s = run_silent(&mut r, 30);
    for (k, s) in s.iter().enumerate() {
        let want = if k < 20 { 12_000 } else { 7_500 };
        assert_eq!(s.battery_mv, want, "tick {k}");
    }
}

#[test]
fn injections_lists_what_was_scheduled_in_order() {
    let mut r = robot(&scenario(0.0), not_held());
    assert!(r.firmware().board().injections().is_empty());
    let a = injection(FaultKind::ImuFailure, 5, Some(2));
    let b = injection(FaultKind::BatteryVoltage { volts: 10.0 }, 8, None);
    r.inject(a).expect("a valid injection");
    r.inject(b).expect("a valid injection");
    assert_eq!(r.firmware().board().injections(), &[a, b]);
}

#[test]
fn an_encoder_jump_offsets_that_wheel_from_its_tick_on() {
    let sc = scenario(LEAN_RAD);
    let (mut plain, mut hurt) = (robot(&sc, not_held()), robot(&sc, not_held()));
    hurt.inject(injection(
        FaultKind::EncoderJump {
            wheel: Wheel::Left,
            counts: 7,
        },
        20,
        None,
    ))
    .expect("a valid injection");
    let (a, b) = (run_silent(&mut plain, 40), run_silent(&mut hurt, 40));
    for k in 0..40 {
        let offset = if k < 20 { 0 } else { 7 };
        assert_eq!(b[k].enc_left, a[k].enc_left + offset, "left, tick {k}");
        assert_eq!(b[k].enc_right, a[k].enc_right, "right, tick {k}");
    }
}

#[test]
fn an_imu_failure_latches_imu_read_error_on_its_fifth_failed_read() {
    let mut r = robot(&scenario(0.0), not_held());
    r.inject(injection(FaultKind::ImuFailure, 20, Some(10)))
        .expect("a valid injection");
    run_silent(&mut r, 40);
    let bit = FaultCode::ImuReadError.bit();
    // failed reads on ticks 20, 21, 22, 23, 24: the fifth latches
    for (k, f) in r.truth().faults.iter().enumerate() {
        assert_eq!(f & bit != 0, k >= 24, "tick {k}: faults {f:#x}");
    }
}

#[test]
fn other_injections_leave_the_imu_readable() {
    let mut r = robot(&scenario(0.0), not_held());
    r.inject(injection(
        FaultKind::BatteryVoltage { volts: 11.0 },
        5,
        None,
    ))
    .expect("a valid injection");
    r.inject(injection(
        FaultKind::EncoderUnplugged {
            wheel: Wheel::Right,
        },
        5,
        Some(20),
    ))
    .expect("a valid injection");
    run_silent(&mut r, 40);
    assert!(r.truth().faults.iter().all(|&f| f == 0));
}

// --- release, ground truth and events ---------------------------------------------------------

#[test]
fn a_held_robot_stays_at_its_pose_until_first_armed_then_moves_and_falls() {
    let sc = scenario(LEAN_RAD);
    let mut h = Host::connected(&sc, VirtualRobotOptions::default());
    h.command(0, sc.calibration_ticks() + 10);
    assert_eq!(h.robot.released_at(), None, "not armed yet");
    h.command(cmd_flags::ARM, 30);
    // then a stop (disarmed): the robot falls on its own and the run goes on past the fall
    h.command(0, 1000);
    let r = &h.robot;
    let armed = first_armed_tick(r).expect("the robot armed");
    assert!(
        r.truth().status[armed as usize + 1] & status::ARMED != 0,
        "armed for more than one tick"
    );
    assert_eq!(r.released_at(), Some(armed), "released at the first arming");
    let t = r.truth();
    let initial = sc.plant.initial_state;
    let period = r.period_s();
    let rel = armed as usize;
    for k in 0..=rel {
        assert_eq!(t.states[k], initial, "held, tick {k}");
        assert_eq!(t.time_s[k], 0.0, "held, tick {k}");
    }
    assert_ne!(t.states[rel + 1], initial, "released, the body moves");
    let fallen = r.fallen_at().expect("the leaning robot fell") as usize;
    assert!(fallen > rel);
    for k in rel + 1..=fallen + 1 {
        let want = (k - rel) as f64 * period;
        assert!(
            (t.time_s[k] - want).abs() < 1e-9,
            "tick {k}: {}",
            t.time_s[k]
        );
    }
    // on the ground the plant stops
    let n = t.states.len();
    assert!(n > fallen + 10);
    for k in fallen + 1..n {
        assert_eq!(t.states[k], t.states[fallen + 1], "fallen, tick {k}");
        assert_eq!(t.time_s[k], t.time_s[fallen + 1], "fallen, tick {k}");
    }
}

#[test]
fn a_robot_not_held_moves_and_counts_time_from_its_first_tick() {
    let mut r = robot(&scenario(LEAN_RAD), not_held());
    run_silent(&mut r, 50);
    assert_eq!(first_armed_tick(&r), None, "never armed");
    let t = r.truth();
    assert_eq!(t.tick, (0..50).collect::<Vec<u64>>());
    for k in 0..50 {
        let want = k as f64 * r.period_s();
        assert!((t.time_s[k] - want).abs() < 1e-9, "tick {k}");
    }
    assert_ne!(t.states[49], scenario(LEAN_RAD).plant.initial_state);
    // never held, so never released, even once armed (the accessor's doc)
    assert_eq!(r.released_at(), None);
    let h = armed_session(&scenario(0.0), not_held(), 40);
    assert!(first_armed_tick(&h.robot).is_some(), "armed");
    assert_eq!(h.robot.released_at(), None);
}

#[test]
fn on_a_stand_the_clock_starts_at_the_first_arming() {
    let sc = scenario(0.0);
    let opts = VirtualRobotOptions {
        on_stand: true,
        ..VirtualRobotOptions::default()
    };
    let h = armed_session(&sc, opts, 40);
    let r = &h.robot;
    let armed = first_armed_tick(r).expect("the robot armed") as usize;
    assert_eq!(r.released_at(), Some(armed as u64));
    let t = r.truth();
    for k in 0..=armed {
        assert_eq!(t.time_s[k], 0.0, "held, tick {k}");
    }
    for k in armed + 1..t.time_s.len() {
        let want = (k - armed) as f64 * r.period_s();
        assert!(
            (t.time_s[k] - want).abs() < 1e-9,
            "tick {k}: {}",
            t.time_s[k]
        );
    }
}

#[test]
fn events_are_exactly_the_changes_of_status_and_faults() {
    // handshake, calibration, arming, an IMU fault that disarms, its clearing: several changes
    let sc = scenario(0.0);
    let mut h = armed_session(&sc, VirtualRobotOptions::default(), 20);
    let now = h.robot.ticks();
    h.robot
        .inject(injection(FaultKind::ImuFailure, now, Some(10)))
        .expect("a valid injection");
    h.command(cmd_flags::ARM, 30);
    h.command(cmd_flags::CLEAR_FAULTS, 10);
    let r = &h.robot;
    let t = r.truth();
    let mut want = Vec::new();
    let mut last = (0u16, 0u16);
    for k in 0..t.tick.len() {
        let now = (t.status[k], t.faults[k]);
        if now != last {
            want.push((t.tick[k], now.0, now.1));
            last = now;
        }
    }
    let got: Vec<(u64, u16, u16)> = r
        .events()
        .iter()
        .map(|e| (e.tick, e.status, e.faults))
        .collect();
    assert!(want.len() >= 4, "{want:?}");
    assert_eq!(got, want);
    assert!(t.faults.iter().any(|&f| f != 0), "a fault latched");
}

// --- CAN --------------------------------------------------------------------------------------

/// A robot behind a classic-CAN adapter at the default base, after a Hello.
fn can_session() -> (VirtualRobot, CanAdapter) {
    let mut r = robot(&scenario(0.0), VirtualRobotOptions::default());
    let mut can = CanAdapter::new(DEFAULT_CAN_BASE, false).expect("a legal base");
    let hello =
        ismc_proto::can_encode_message(&Message::Hello(Hello::new(9)), DEFAULT_CAN_BASE, false)
            .expect("encodable");
    let mut tx = Vec::new();
    can.lockstep(&mut r, hello.as_slice(), &mut tx);
    (r, can)
}

/// A classic Command frame naming tick 0 with `duty_left` (raw), its CRC-8 good.
fn can_command_raw(duty_left: i16) -> CanFrame {
    let mut d = [0u8; 8];
    d[2..4].copy_from_slice(&duty_left.to_le_bytes());
    d[7] = CRC8_AUTOSAR.checksum(&d[..7]);
    CanFrame::classic(DEFAULT_CAN_BASE + CAN_OFF_COMMAND, &d).expect("a classic frame")
}

/// One tick of `r` over `can` with `rx`; the Fault messages the host receives.
fn can_tick_faults(r: &mut VirtualRobot, can: &mut CanAdapter, rx: &[CanFrame]) -> Vec<Fault> {
    let mut host = CanReceiver::new(DEFAULT_CAN_BASE).expect("a legal base");
    let mut tx = Vec::new();
    can.tick(r, rx, &mut tx);
    tx.iter()
        .filter_map(|f| match host.push(f)? {
            Ok(Message::Fault(f)) => Some(f),
            _ => None,
        })
        .collect()
}

#[test]
fn a_can_command_with_a_forbidden_duty_is_refused_as_over_serial() {
    let (mut r, mut can) = can_session();
    let faults = can_tick_faults(&mut r, &mut can, &[can_command_raw(i16::MIN)]);
    assert_eq!(
        faults.iter().map(|f| f.code).collect::<Vec<_>>(),
        [FaultCode::NonFiniteCommand]
    );
    // the same Command over serial (its raw payload framed as is) is refused the same way
    let mut h = Host::connected(&scenario(0.0), VirtualRobotOptions::default());
    let mut payload = [0u8; 8];
    payload[0] = type_id::COMMAND;
    payload[3..5].copy_from_slice(&i16::MIN.to_le_bytes());
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = encode_payload_frame(&payload, 1, &mut buf).expect("framed");
    h.tick_with(&buf[..n]);
    assert_eq!(h.faults_reported(), [FaultCode::NonFiniteCommand]);
    // an allowed duty is no fault
    let faults = can_tick_faults(&mut r, &mut can, &[can_command_raw(-32767)]);
    assert!(faults.is_empty(), "{faults:?}");
}

#[test]
fn a_can_param_request_with_an_unknown_op_is_dropped_not_read_as_a_command() {
    let (mut r, mut can) = can_session();
    // op 2 is neither get nor set; the bytes after it would read as a Command with duty -32768
    let mut d = [0u8; 7];
    d[0] = 2;
    d[2..4].copy_from_slice(&i16::MIN.to_le_bytes());
    let f = CanFrame::classic(DEFAULT_CAN_BASE + CAN_OFF_PARAM_REQ, &d).expect("a classic frame");
    let before = can.receiver().stats().bad_value;
    let faults = can_tick_faults(&mut r, &mut can, &[f]);
    assert!(faults.is_empty(), "{faults:?}");
    assert_eq!(can.receiver().stats().bad_value, before + 1);
}
