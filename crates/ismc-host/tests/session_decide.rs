//! What the host session decides for each sensor frame of a scripted MCU, phase by phase:
//! the handshake figures it reports, the answer while only connected, the latched-fault check
//! and `--clear-faults`, the calibration window (its length, the spread and travel limits, the
//! start lean, the yaw bias), arming, the armed checks, the end of the run, the stop's event
//! level and the time a live setpoint is given to the loop at.
//!
//! Expected values come from the doc comments of `HostOptions` and `HostSession`,
//! `firmware-bridge/PROTOCOL.md` (status bits, command flags, the Connected-phase rule of
//! section 9) and the README's start-up table, applied to the values each script chose (the
//! ticks it reports ARMED on, the gyro and accelerometer readings of its window), or from a
//! closed form named where it is used.

mod common;

use std::collections::BTreeMap;

use common::{ack, sensor, session, MS};
use ismc_host::{level, HostOptions, HostSession, Phase, StopReason};
use ismc_proto::{cmd_flags, status, Command, FaultCode, Message, ParamStatus, ParamValue, Sensor};
use ismc_sim::Scenario;

const HS: u16 = status::HANDSHAKE_DONE;
const ARMED: u16 = HS | status::ARMED;
const CAL: u16 = HS | status::CALIBRATING;
/// What the MCU reports while its balance failsafe holds the robot (PROTOCOL.md section 9).
const HOLDING: u16 = ARMED | status::FAILSAFE_ACTIVE | status::FALLBACK_BALANCING;
/// Standard gravity [m/s^2].
const G: f64 = 9.81;

/// A still robot's frame of `tick` with status `st`.
fn still(tick: u32, st: u16) -> Sensor {
    match sensor(tick, st, 0.0, 0) {
        Message::Sensor(s) => s,
        _ => unreachable!(),
    }
}

/// The accelerometer of a still body leaning forward by `theta` [rad] (PROTOCOL.md section
/// 10: `[-g sin theta, 0, g cos theta]`).
fn leaning(theta: f64) -> [f32; 3] {
    [(-G * theta.sin()) as f32, 0.0, (G * theta.cos()) as f32]
}

fn commands(out: &[Message]) -> Vec<Command> {
    out.iter()
        .filter_map(|m| match m {
            Message::Command(c) => Some(*c),
            _ => None,
        })
        .collect()
}

fn flags(out: &[Message]) -> Vec<u8> {
    commands(out).iter().map(|c| c.flags).collect()
}

/// A scripted MCU with one frame per period, connected to a fresh session.
struct Mcu {
    s: HostSession,
    tick: u32,
    t: u64,
    dt: u64,
}

impl Mcu {
    /// Connected (HelloAck at `rate_hz`, not lock-step); `begin` not yet called.
    fn connect(sc: &Scenario, opts: HostOptions, rate_hz: u16) -> Mcu {
        let mut s = HostSession::new(sc, opts, None, &BTreeMap::new(), 0).unwrap();
        let mut out = Vec::new();
        s.start(0);
        s.handle(&[ack(rate_hz, false)], MS, 0, &mut out);
        assert_eq!(s.phase(), Phase::Connected);
        let dt = (1e9 / f64::from(rate_hz)) as u64;
        Mcu {
            s,
            tick: 0,
            t: MS,
            dt,
        }
    }

    /// The default scenario (1 kHz) with `opts`, `begin` called.
    fn begun(opts: HostOptions) -> Mcu {
        let mut m = Mcu::connect(&Scenario::default(), opts, 1000);
        m.begin();
        m
    }

    fn begin(&mut self) {
        self.s.begin(self.t);
    }

    /// The next tick's frame with status `st`, edited by `edit`; what the host answered.
    fn send(&mut self, st: u16, edit: impl FnOnce(&mut Sensor)) -> Vec<Message> {
        self.tick += 1;
        self.t += self.dt;
        let mut f = still(self.tick, st);
        edit(&mut f);
        let mut out = Vec::new();
        self.s
            .handle(&[Message::Sensor(f)], self.t, self.t, &mut out);
        out
    }

    fn plain(&mut self, st: u16) -> Vec<Message> {
        self.send(st, |_| {})
    }

    /// From `begin` on with no latched fault: the frame the host answers with CALIBRATE, `n`
    /// frames of the window edited by `edit(k, frame)`, and the frame that closes it, whose
    /// answer is returned.
    fn window(&mut self, n: u32, edit: impl Fn(u32, &mut Sensor)) -> Vec<Message> {
        assert_eq!(flags(&self.plain(HS)), vec![cmd_flags::CALIBRATE]);
        for k in 0..n {
            assert_eq!(flags(&self.send(CAL, |f| edit(k, f))), vec![0]);
        }
        self.plain(HS)
    }

    /// Calibrated on a still window of 400 frames, then the MCU reports ARMED once.
    fn armed(opts: HostOptions) -> Mcu {
        let mut m = Mcu::begun(opts);
        m.window(400, |_, _| {});
        assert_eq!(m.s.phase(), Phase::Arming);
        m.plain(ARMED);
        assert_eq!(m.s.phase(), Phase::Armed);
        m
    }

    fn refusal(&self) -> String {
        let info = self.s.stop_info().expect("stopped");
        assert_eq!(info.reason, StopReason::Refused, "{}", info.message);
        info.message.clone()
    }
}

// ------------------------------------------------------------------ handshake figures

#[test]
fn the_handshake_figures_are_the_mcus_and_the_scenarios() {
    let sc = Scenario::default();
    let mut m = Mcu::connect(&sc, HostOptions::default(), 1000);
    let a = *m.s.hello_ack().expect("connected");
    // the values `common::ack` put in the HelloAck
    assert_eq!((a.tick_rate_hz, a.nonce), (1000, 0x1234));
    assert_eq!(m.s.tick_rate_hz(), 1000);
    assert!(!m.s.lockstep(), "the HelloAck did not announce LOCKSTEP");
    assert_eq!(m.s.period_s(), sc.period_s);
    assert_eq!(m.s.period_s(), 0.001, "the default scenario runs at 1 kHz");
    // "as last reported": a ParamValue of the tick rate replaces the HelloAck's
    let pv = Message::ParamValue(ParamValue {
        id: ismc_proto::ParamId::TickRateHz as u8,
        status: ParamStatus::Ok,
        value: 500,
    });
    let mut out = Vec::new();
    m.s.handle(&[pv], 2 * MS, MS, &mut out);
    assert_eq!(m.s.tick_rate_hz(), 500);
    assert_eq!(m.s.hello_ack().unwrap().tick_rate_hz, 1000);
}

#[test]
fn a_lock_step_hello_ack_makes_a_lock_step_session() {
    let mut s = session(HostOptions::default());
    assert!(s.hello_ack().is_none(), "nothing before the HelloAck");
    let mut out = Vec::new();
    s.start(0);
    s.handle(&[ack(1000, true)], MS, 0, &mut out);
    assert!(s.lockstep());
}

#[test]
fn the_controller_configuration_is_the_scenarios_then_a_live_updates() {
    let mut sc = Scenario::default();
    sc.controller.mode = ismc_core::Mode::Lqr;
    sc.controller.gains = [-6.0, -9.0, -28.0, -3.0];
    let mut m = Mcu::connect(&sc, HostOptions::default(), 1000);
    assert_eq!(m.s.controller_config(), sc.controller);
    m.begin();
    m.window(400, |_, _| {});
    m.plain(ARMED);
    let k = [-5.0, -8.0, -30.0, -3.5];
    let u = ismc_host::GainUpdate {
        k: Some(k),
        ..Default::default()
    };
    m.s.stage_gains(&u, "{}", "test", m.t).unwrap();
    m.plain(ARMED);
    let cfg = m.s.controller_config();
    assert_eq!(cfg.gains, k);
    assert_eq!(cfg.mode, ismc_core::Mode::Lqr, "only k was updated");
}

// ------------------------------------------------------------------ connected

#[test]
fn while_connected_a_held_robot_is_sent_nothing_and_any_other_a_disarm() {
    // a lock-step robot ticks only on Commands, so every Sensor is answered (the disarm is
    // always honoured); a robot the MCU's failsafe holds gets no Command, which would end the
    // hold and drop it (PROTOCOL.md section 9)
    let mut s = session(HostOptions::default());
    let mut out = Vec::new();
    s.start(0);
    s.handle(&[ack(1000, true)], MS, 0, &mut out);
    assert_eq!(s.phase(), Phase::Connected);
    out.clear();
    s.handle(&[Message::Sensor(still(1, HS))], 2 * MS, MS, &mut out);
    let c = commands(&out);
    assert_eq!(c.len(), 1, "{out:?}");
    assert_eq!((c[0].flags, c[0].duty_left, c[0].duty_right), (0, 0, 0));
    assert_eq!(c[0].tick, 1, "it names the sensor it answers");
    out.clear();
    s.handle(
        &[Message::Sensor(still(2, HOLDING))],
        3 * MS,
        2 * MS,
        &mut out,
    );
    assert!(commands(&out).is_empty(), "{out:?}");
    assert_eq!(s.phase(), Phase::Connected);
}

// ------------------------------------------------------------------ latched faults

#[test]
fn a_latched_fault_is_refused_with_its_sentence_and_the_fix() {
    let mut m = Mcu::begun(HostOptions::default());
    let tilt = FaultCode::TiltLimit;
    let out = m.send(HS | status::FAULT_LATCHED, |f| f.faults = tilt.bit());
    assert_eq!(flags(&out), vec![0], "the refusal disarms");
    let msg = m.refusal();
    assert!(msg.contains(tilt.description()), "{msg}");
    assert!(msg.contains("--clear-faults"), "{msg}");
    assert!(msg.contains("0x0002"), "TiltLimit is code 2, bit 1: {msg}");
    assert_eq!(m.s.phase(), Phase::Stopping);
}

#[test]
fn fault_bits_alone_are_a_latched_fault() {
    // faults != 0 with clean status bits: still latched
    let mut m = Mcu::begun(HostOptions::default());
    let enc = FaultCode::EncoderError;
    m.send(HS, |f| f.faults = enc.bit());
    let msg = m.refusal();
    assert!(msg.contains(enc.description()), "{msg}");
}

#[test]
fn a_failsafe_that_ran_without_fault_bits_is_refused_as_such() {
    // FAILSAFE_ACTIVE stays set until CLEAR_FAULTS (PROTOCOL.md section 9), also while no
    // fault bit is latched yet (a brake still running)
    for st in [status::FAILSAFE_ACTIVE, status::FAULT_LATCHED] {
        let mut m = Mcu::begun(HostOptions::default());
        m.plain(HS | st);
        let msg = m.refusal();
        assert!(
            msg.contains("the MCU's failsafe has run."),
            "{st:#x}: {msg}"
        );
        assert!(msg.contains("--clear-faults"), "{msg}");
    }
}

#[test]
fn clear_faults_asks_until_the_mcu_clears_them_then_calibrates() {
    let mut m = Mcu::begun(HostOptions {
        clear_faults: true,
        ..HostOptions::default()
    });
    let bit = FaultCode::WatchdogExpired.bit();
    for _ in 0..4 {
        let out = m.send(HS | status::FAULT_LATCHED | status::FAILSAFE_ACTIVE, |f| {
            f.faults = bit
        });
        assert_eq!(flags(&out), vec![cmd_flags::CLEAR_FAULTS]);
        assert_eq!(m.s.phase(), Phase::ClearingFaults);
    }
    assert!(m.s.stop_info().is_none());
    // the MCU cleared them: the calibration window is asked for on the same tick
    assert_eq!(flags(&m.plain(HS)), vec![cmd_flags::CALIBRATE]);
    assert_eq!(m.s.phase(), Phase::Calibrating);
    // the clearing is announced once, not every tick
    let ev = m.s.take_events();
    let n = ev
        .iter()
        .filter(|(l, e)| *l == level::WARNING && e.contains("clearing latched MCU faults"))
        .count();
    assert_eq!(n, 1, "{ev:?}");
}

// ------------------------------------------------------------------ the calibration window

#[test]
fn the_mcu_has_answer_timeout_ticks_to_open_the_window() {
    let mut m = Mcu::begun(HostOptions {
        answer_timeout_ticks: 10,
        ..HostOptions::default()
    });
    assert_eq!(flags(&m.plain(HS)), vec![cmd_flags::CALIBRATE]);
    // ten ticks of waiting after the request: asked again each tick, not refused
    for k in 1..=10 {
        assert_eq!(flags(&m.plain(HS)), vec![cmd_flags::CALIBRATE], "tick {k}");
        assert!(m.s.stop_info().is_none(), "refused after {k} ticks");
    }
    // the eleventh is more than it was given
    assert_eq!(flags(&m.plain(HS)), vec![0]);
    let msg = m.refusal();
    assert!(msg.contains("did not open a calibration window"), "{msg}");
}

#[test]
fn a_window_of_exactly_the_fewest_samples_arms() {
    let mut m = Mcu::begun(HostOptions::default());
    let n = HostOptions::default().calibration_min_samples;
    assert_eq!(n, 50);
    let out = m.window(n, |_, _| {});
    assert_eq!(m.s.phase(), Phase::Arming);
    assert_eq!(flags(&out), vec![cmd_flags::ARM]);
}

#[test]
fn a_window_open_just_calibration_max_s_arms_and_one_sample_more_is_refused() {
    // calibration_max_s = 0.2 s at 1 kHz: a window of 200 samples is within it
    let opts = HostOptions {
        calibration_max_s: 0.2,
        ..HostOptions::default()
    };
    let mut m = Mcu::begun(opts);
    m.window(200, |_, _| {});
    assert_eq!(m.s.phase(), Phase::Arming);
    // the 201st sample of a window that stays open is more than it was given
    let mut m = Mcu::begun(opts);
    assert_eq!(flags(&m.plain(HS)), vec![cmd_flags::CALIBRATE]);
    for k in 1..=200 {
        assert_eq!(flags(&m.plain(CAL)), vec![0], "sample {k}");
        assert!(m.s.stop_info().is_none(), "refused at sample {k}");
    }
    assert_eq!(
        flags(&m.plain(CAL)),
        vec![0],
        "the refusal answers with a disarm"
    );
    let msg = m.refusal();
    assert!(msg.contains("201 samples"), "{msg}");
    assert!(msg.contains("calibration_max_s = 0.2 s"), "{msg}");
    assert!(msg.contains("stuck"), "{msg}");
    assert!(!msg.contains("  "), "one sentence: {msg}");
    // refused is final: the window closing later does not arm
    m.plain(HS);
    assert_ne!(m.s.phase(), Phase::Arming);
}

#[test]
fn calibration_max_s_must_be_a_finite_number_above_zero() {
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let opts = HostOptions {
            calibration_max_s: bad,
            ..HostOptions::default()
        };
        let err = opts.validate().unwrap_err();
        assert!(err.starts_with("calibration_max_s = "), "{err}");
    }
}

#[test]
fn two_short_windows_are_refused_naming_the_count() {
    let mut m = Mcu::begun(HostOptions::default());
    // the first short window (joined late, say): a fresh one is asked for at once
    assert_eq!(flags(&m.window(10, |_, _| {})), vec![cmd_flags::CALIBRATE]);
    assert_eq!(m.s.phase(), Phase::Calibrating);
    // the second, short again: refused, not asked a third time
    for _ in 0..10 {
        m.plain(CAL);
    }
    assert_eq!(flags(&m.plain(HS)), vec![0]);
    let msg = m.refusal();
    assert!(
        msg.contains("the calibration window had 10 samples, fewer than 50"),
        "{msg}"
    );
}

#[test]
fn a_short_window_then_one_of_the_fewest_samples_arms() {
    let mut m = Mcu::begun(HostOptions::default());
    m.window(10, |_, _| {});
    for _ in 0..50 {
        m.plain(CAL);
    }
    assert_eq!(flags(&m.plain(HS)), vec![cmd_flags::ARM]);
    assert_eq!(m.s.phase(), Phase::Arming);
    assert!(m.s.stop_info().is_none());
}

#[test]
fn a_spread_at_the_allowed_std_arms() {
    // a square wave of +-2^-7 rad/s: mean 0, std exactly 2^-7 (every sum is exact in binary)
    let a = 1.0 / 128.0;
    let opts = HostOptions {
        calibration_max_rate_std_rad_s: a,
        ..HostOptions::default()
    };
    let mut m = Mcu::begun(opts);
    m.window(400, |k, f| {
        f.gyro[1] = (if k % 2 == 0 { a } else { -a }) as f32
    });
    assert_eq!(m.s.phase(), Phase::Arming, "{:?}", m.s.stop_info());
    assert_eq!(m.s.gyro_bias(), Some(0.0));
}

#[test]
fn encoder_travel_at_the_limit_arms_and_one_count_more_is_refused() {
    let max = HostOptions::default().calibration_max_encoder_counts;
    for (travel, arms) in [(max, true), (max + 1, false)] {
        let mut m = Mcu::begun(HostOptions::default());
        // the left wheel creeps from 100 to 100 + travel counts over the window
        m.window(400, |k, f| f.enc_left = 100 + (travel * k as i32) / 399);
        assert_eq!(m.s.phase() == Phase::Arming, arms, "travel {travel}");
        if !arms {
            let msg = m.refusal();
            assert!(
                msg.contains(&format!("encoder travel {travel} counts (allowed {max})")),
                "{msg}"
            );
        }
    }
}

#[test]
fn a_start_lean_beyond_the_arm_limit_is_refused_and_one_within_arms() {
    // the lean is the accelerometer's over the window: atan2(-a_x, a_z) of its mean
    let mut m = Mcu::begun(HostOptions::default());
    m.window(400, |_, f| f.accel = leaning(0.5));
    let msg = m.refusal();
    assert!(
        msg.contains("start lean +0.500 rad is beyond the arm limit 0.350 rad"),
        "{msg}"
    );

    let mut m = Mcu::begun(HostOptions::default());
    m.window(400, |_, f| f.accel = leaning(0.3));
    assert_eq!(m.s.phase(), Phase::Arming, "{:?}", m.s.stop_info());
    let ev = m.s.take_events();
    assert!(
        ev.iter().any(|(_, e)| e.contains("start lean +0.3000 rad")),
        "{ev:?}"
    );
}

#[test]
fn a_start_lean_equal_to_the_arm_limit_arms() {
    // "largest start lean at which the host arms": a_x = -a_z gives atan2(1, 1) = pi/4
    let opts = HostOptions {
        arm_limit_rad: std::f64::consts::FRAC_PI_4,
        ..HostOptions::default()
    };
    assert_eq!(pitch_of_equal_axes(), std::f64::consts::FRAC_PI_4);
    let mut m = Mcu::begun(opts);
    m.window(400, |_, f| f.accel = [-7.0, 0.0, 7.0]);
    assert_eq!(m.s.phase(), Phase::Arming, "{:?}", m.s.stop_info());
}

/// `atan2(1, 1)` as the estimator computes the lean (through `Estimator::accel_pitch`), to
/// show the boundary above is exactly `pi/4` on this platform.
fn pitch_of_equal_axes() -> f64 {
    ismc_core::Estimator::accel_pitch(&[-7.0, 0.0, 7.0])
}

#[test]
fn the_mounting_offset_is_taken_off_the_start_lean() {
    // an IMU pitched 0.2 rad on a level body reads gravity at 0.2 rad: the lean is 0
    let mut sc = Scenario::default();
    sc.estimator.accel_pitch_offset_rad = 0.2;
    let mut m = Mcu::connect(&sc, HostOptions::default(), 1000);
    m.begin();
    m.window(400, |_, f| f.accel = leaning(0.2));
    assert_eq!(m.s.phase(), Phase::Arming, "{:?}", m.s.stop_info());
    let ev = m.s.take_events();
    let cal = ev
        .iter()
        .find(|(_, e)| e.contains("calibrated on"))
        .unwrap();
    // +-0.0000 at 4 decimals: |lean| < 5e-5 (the f32 readings' rounding is ~1e-7)
    assert!(
        cal.1.contains("start lean +0.0000 rad") || cal.1.contains("start lean -0.0000 rad"),
        "{cal:?}"
    );
}

#[test]
fn the_yaw_bias_is_the_mean_of_the_windows_z_rate_with_the_yaw_sign() {
    // the heading loop's rate is gyro_sign * g_z - bias (ismc_core::HeadingEstimator), and the
    // bias is gyro_sign * mean(g_z) over the window: a z reading 0.1 rad/s above the window's
    // mean is a yaw rate of -0.1 rad/s with gyro_sign = -1
    let mut sc = Scenario::default();
    sc.yaw.enabled = true;
    sc.yaw.gyro_sign = -1.0;
    let mut m = Mcu::connect(&sc, HostOptions::default(), 1000);
    m.begin();
    let bias_z: f32 = 0.02;
    m.window(400, |_, f| f.gyro[2] = bias_z);
    assert_eq!(m.s.phase(), Phase::Arming);
    m.send(HS, |f| f.gyro[2] = bias_z + 0.1);
    let r = m.s.snapshot().yaw_rate_radps;
    assert!((r + 0.1).abs() < 1e-6, "{r}");
}

// ------------------------------------------------------------------ arming

#[test]
fn arming_sends_arm_until_the_mcu_reports_armed() {
    let mut m = Mcu::begun(HostOptions::default());
    assert_eq!(flags(&m.window(400, |_, _| {})), vec![cmd_flags::ARM]);
    for _ in 0..3 {
        assert_eq!(flags(&m.plain(HS)), vec![cmd_flags::ARM]);
        assert_eq!(m.s.phase(), Phase::Arming);
    }
    assert_eq!(flags(&m.plain(ARMED)), vec![cmd_flags::ARM]);
    assert_eq!(m.s.phase(), Phase::Armed);
}

#[test]
fn a_fault_while_arming_is_refused_naming_it() {
    let mut m = Mcu::begun(HostOptions::default());
    m.window(400, |_, _| {});
    let low = FaultCode::LowBattery;
    let out = m.send(HS, |f| f.faults = low.bit());
    assert_eq!(flags(&out), vec![0]);
    let msg = m.refusal();
    assert!(msg.contains("latched a fault while arming"), "{msg}");
    assert!(msg.contains(low.description()), "{msg}");
}

// ------------------------------------------------------------------ armed

#[test]
fn armed_ticks_count_the_frames_the_mcu_reports_armed() {
    let mut m = Mcu::begun(HostOptions::default());
    m.window(400, |_, _| {});
    for _ in 0..3 {
        m.plain(HS); // still arming
    }
    assert_eq!(m.s.armed_ticks(), 0);
    // the MCU reports ARMED from here on: seven frames
    for _ in 0..7 {
        m.plain(ARMED);
    }
    assert_eq!(m.s.armed_ticks(), 7);
    assert!((m.s.snapshot().armed_s - 7.0 * 0.001).abs() < 1e-12);
}

#[test]
fn run_ticks_ends_the_run_on_its_last_armed_tick_as_information() {
    let mut m = Mcu::armed(HostOptions {
        run_ticks: 5,
        ..HostOptions::default()
    });
    // the arming frame was armed tick 1
    for k in 2..5 {
        assert_eq!(flags(&m.plain(ARMED)), vec![cmd_flags::ARM], "tick {k}");
        assert!(m.s.stop_info().is_none(), "stopped at armed tick {k}");
    }
    m.s.take_events();
    assert_eq!(
        flags(&m.plain(ARMED)),
        vec![0],
        "the fifth is answered with a disarm"
    );
    let info = m.s.stop_info().expect("ended").clone();
    assert_eq!(info.reason, StopReason::End);
    // the sentence gives the run's length as run_ticks and as run_ticks periods of 1 ms
    assert!(info.message.contains("5 armed ticks"), "{}", info.message);
    assert!(info.message.contains("0.005 s"), "{}", info.message);
    assert_eq!(m.s.phase(), Phase::Stopping);
    // a run that ran to the end (exit 0) is information, printed to stdout, not an error
    let ev = m.s.take_events();
    assert!(ev.contains(&(level::INFO, info.message.clone())), "{ev:?}");
}

#[test]
fn an_interrupt_is_a_warning() {
    for r in [StopReason::Sigint, StopReason::Sigterm] {
        let mut m = Mcu::armed(HostOptions::default());
        m.s.take_events();
        m.s.request_stop(r, "interrupted", m.t);
        let ev = m.s.take_events();
        assert!(
            ev.contains(&(level::WARNING, "interrupted".to_string())),
            "{r:?}: {ev:?}"
        );
    }
}

#[test]
fn an_mcu_that_disarms_on_its_own_is_a_fault_stop() {
    let mut m = Mcu::armed(HostOptions::default());
    m.plain(ARMED);
    let out = m.plain(HS);
    assert_eq!(flags(&out), vec![0]);
    let info = m.s.stop_info().expect("stopped");
    assert_eq!(info.reason, StopReason::Fault);
    let tick = m.tick;
    // the sentence names the tick and the status the MCU reported (HANDSHAKE_DONE alone)
    assert!(info.message.contains("disarmed"), "{}", info.message);
    assert!(
        info.message.contains(&format!("tick {tick}")),
        "{}",
        info.message
    );
    assert!(info.message.contains("0x0002"), "{}", info.message);
    assert_eq!(
        m.s.armed_ticks(),
        2,
        "the disarmed frame is not an armed tick"
    );
}

#[test]
fn an_mcu_fault_while_armed_is_a_fault_stop_naming_it() {
    let mut m = Mcu::armed(HostOptions::default());
    let tilt = FaultCode::TiltLimit;
    // the frame still says ARMED: the fault bit alone stops the run
    let out = m.send(ARMED, |f| f.faults = tilt.bit());
    assert_eq!(flags(&out), vec![0]);
    let info = m.s.stop_info().expect("stopped");
    assert_eq!(info.reason, StopReason::Fault);
    let tick = m.tick;
    // the sentence names the tick and the fault, in PROTOCOL.md's words
    assert!(
        info.message.contains(&format!("tick {tick}")),
        "{}",
        info.message
    );
    assert!(
        info.message.contains(tilt.description()),
        "{}",
        info.message
    );
}

// ------------------------------------------------------------------ live setpoint time

#[test]
fn a_live_setpoints_deadman_counts_from_the_tick_it_applied_at() {
    // at 1024 Hz every loop time is a whole multiple of 2^-10 s, exact in binary, so the
    // deadman's 0.5 s is exactly 512 periods after the tick the setpoint was applied at
    let sc = Scenario {
        period_s: 1.0 / 1024.0,
        ..Scenario::default()
    };
    let deadman = sc.reference.limits.deadman_s;
    assert_eq!(deadman, 0.5);
    let mut m = Mcu::connect(&sc, HostOptions::default(), 1024);
    m.begin();
    m.window(400, |_, _| {});
    m.plain(ARMED);
    m.s.set_capture(true);
    m.plain(ARMED);
    // 0.05 m/s: reached well within 0.5 s at 0.5 m/s^2 and 2 m/s^3, then held exactly
    m.s.set_velocity(0.05, 0.0, m.t).unwrap();
    for _ in 0..600 {
        m.plain(ARMED);
    }
    let rows = m.s.take_rows();
    assert!(rows.iter().all(|r| r.host_faults == 0));
    let applied = rows[1].tick; // the first tick after the setpoint was given
    let v_at = |tick: u32| rows.iter().find(|r| r.tick == tick).unwrap().x_ref[1];
    assert!(v_at(applied) > 0.0);
    // on target until the deadman's tick, which starts the ramp to rest
    let last = applied + (deadman * 1024.0) as u32;
    for tick in applied + 400..last {
        assert_eq!(v_at(tick), 0.05, "tick {tick}");
    }
    assert!(v_at(last) < 0.05, "the deadman acts at tick {last}");
}
