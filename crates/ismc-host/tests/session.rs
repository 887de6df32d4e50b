//! The host session driven by a scripted MCU: start checks, the calibration window, the stop
//! and the timing figures, each against a value the script chose.

mod common;

use std::collections::BTreeMap;

use common::{ack, flags_of, sensor, serial, session, MS};
use ismc_host::{HostOptions, HostSession, Phase, StopReason};
use ismc_proto::{cmd_flags, status, Message};
use ismc_sim::Scenario;

fn connect(s: &mut HostSession, rate_hz: u16) {
    let mut out = Vec::new();
    s.start(0);
    s.handle(&[ack(rate_hz, false)], MS, 0, &mut out);
    assert_eq!(s.phase(), Phase::Connected);
    s.begin(MS);
}

#[test]
fn a_period_mismatch_is_refused_with_both_rates_and_the_fix() {
    let mut s = session(HostOptions::default()); // the default scenario runs at 1 kHz
    connect(&mut s, 500);
    let info = s.stop_info().expect("refused");
    assert_eq!(info.reason, StopReason::Refused);
    assert!(info.message.contains("500 Hz"), "{}", info.message);
    assert!(info.message.contains("period_s=0.002"), "{}", info.message);
    assert_eq!(StopReason::Refused.exit_status(), 4);
}

/// Runs a scripted calibration window of `n` ticks whose gyro reads `gyro(k)`; returns the
/// session after the window closed.
fn calibrate(gyro: impl Fn(u32) -> f32, n: u32) -> HostSession {
    let mut s = session(HostOptions::default());
    connect(&mut s, 1000);
    let mut out = Vec::new();
    let base = status::HANDSHAKE_DONE;
    let mut t = 2 * MS;
    // the MCU is not calibrating: the host asks for a window
    s.handle(&[sensor(1, base, 0.0, 0)], t, t, &mut out);
    assert!(flags_of(&out).contains(&cmd_flags::CALIBRATE));
    for k in 0..n {
        t += MS;
        out.clear();
        let g = gyro(k);
        s.handle(
            &[sensor(2 + k, base | status::CALIBRATING, g, 0)],
            t,
            t,
            &mut out,
        );
        assert_eq!(flags_of(&out), vec![0], "disarmed during the window");
    }
    t += MS;
    out.clear();
    s.handle(&[sensor(2 + n, base, 0.0, 0)], t, t, &mut out);
    s
}

#[test]
fn the_bias_is_the_mean_of_the_shared_window() {
    // a bias of 0.03 rad/s with a +-0.002 square wave on top: mean 0.03, std 0.002
    let s = calibrate(|k| if k % 2 == 0 { 0.032 } else { 0.028 }, 400);
    let b = s.gyro_bias().expect("calibrated");
    assert!((b - 0.03).abs() < 1e-6, "{b}");
    assert_eq!(s.phase(), Phase::Arming);
}

#[test]
fn a_robot_that_moved_during_calibration_is_refused_naming_the_rate() {
    // a 0.05 rad/s square wave: std 0.05, over the 0.01 allowed
    let s = calibrate(|k| if (k / 50) % 2 == 0 { 0.05 } else { -0.05 }, 400);
    let info = s.stop_info().expect("refused");
    assert_eq!(info.reason, StopReason::Refused);
    assert!(info.message.contains("moved"), "{}", info.message);
    assert!(
        info.message.contains("std 0.0500 rad/s"),
        "{}",
        info.message
    );
    assert!(s.gyro_bias().is_none());
}

#[test]
fn a_window_too_short_is_reopened_once_then_refused() {
    let s = calibrate(|_| 0.0, 10);
    assert_eq!(
        s.phase(),
        Phase::Calibrating,
        "a second window is asked for"
    );
}

#[test]
fn lateness_follows_a_slow_mcu_clock() {
    // the MCU's clock runs 200 ppm slow against the host's: arrivals drift by 0.2 us a tick
    let mut s = session(HostOptions {
        link_timeout_ticks: 1000,
        ..HostOptions::default()
    });
    connect(&mut s, 1000);
    let mut out = Vec::new();
    for k in 1..60_000u32 {
        let rx = 2 * MS + u64::from(k) * (MS + 200);
        out.clear();
        s.handle(
            &[sensor(k, status::HANDSHAKE_DONE, 0.0, 0)],
            rx,
            rx,
            &mut out,
        );
    }
    let snap = s.snapshot();
    // 60 s of drift is 12 ms; the baseline follows it to within one 2 s block (0.4 ms)
    assert!(snap.lateness_p99_us < 900.0, "{}", snap.lateness_p99_us);
    assert!(snap.lateness_p99_us > 100.0, "{}", snap.lateness_p99_us);
}

#[test]
fn missed_ticks_are_counted() {
    let mut s = session(HostOptions::default());
    connect(&mut s, 1000);
    let mut out = Vec::new();
    for (i, k) in [1u32, 2, 5, 6, 10].iter().enumerate() {
        let t = (3 + i as u64) * MS;
        s.handle(
            &[sensor(*k, status::HANDSHAKE_DONE, 0.0, 0)],
            t,
            t,
            &mut out,
        );
    }
    assert_eq!(s.stats().missed_ticks, 2 + 3);
    assert_eq!(s.stats().sensors, 5);
}

#[test]
fn silence_is_link_loss_with_a_disarm() {
    let mut s = session(HostOptions::default());
    connect(&mut s, 1000);
    let mut out = Vec::new();
    s.handle(
        &[sensor(1, status::HANDSHAKE_DONE, 0.0, 0)],
        2 * MS,
        2 * MS,
        &mut out,
    );
    out.clear();
    s.poll(2 * MS + 2 * MS, &mut out);
    assert!(
        s.stop_info().is_none(),
        "two periods of silence are not yet a loss"
    );
    s.poll(2 * MS + 3 * MS + 1, &mut out);
    let info = s.stop_info().expect("lost");
    assert_eq!(info.reason, StopReason::LinkLost);
    assert_eq!(flags_of(&out), vec![0], "one disarm goes out");
    assert_eq!(s.phase(), Phase::Stopping);
}

#[test]
fn bad_options_are_refused_by_name() {
    let sc = Scenario::default();
    let opts = HostOptions {
        arm_limit_rad: f64::NAN,
        ..HostOptions::default()
    };
    let e = HostSession::new(&sc, opts, None, &BTreeMap::new(), 0)
        .err()
        .unwrap();
    assert!(e.contains("arm_limit_rad"), "{e}");
}

#[test]
fn a_lock_step_robot_is_asked_again_only_for_a_damaged_frame() {
    let mut s = session(HostOptions::default());
    let mut tx = Vec::new();
    s.start(0);
    s.feed_serial(&serial(&ack(1000, true), 0), MS, 0, &mut tx);
    assert!(s.lockstep());
    s.begin(MS);
    tx.clear();
    s.feed_serial(
        &serial(&sensor(1, status::HANDSHAKE_DONE, 0.0, 0), 1),
        2 * MS,
        MS,
        &mut tx,
    );
    assert!(!tx.is_empty(), "the sensor is answered");
    let resent = s.stats().resent_commands;
    // the rest of the tick's output on its own (a UART hands it over byte by byte): a whole
    // heartbeat, no sensor in it; nothing to resend
    let hb = Message::Heartbeat(ismc_proto::Heartbeat {
        tick: 1,
        uptime_ms: 1,
    });
    tx.clear();
    s.feed_serial(&serial(&hb, 2), 3 * MS, 2 * MS, &mut tx);
    assert!(tx.is_empty());
    assert_eq!(s.stats().resent_commands, resent);
    // the next tick's sensor frame with a flipped bit: the robot did answer, the answer did not
    // survive, so the last command goes out again at once
    let mut bad = serial(&sensor(2, status::HANDSHAKE_DONE, 0.0, 0), 3);
    bad[5] ^= 0x10;
    s.feed_serial(&bad, 4 * MS, 3 * MS, &mut tx);
    assert_eq!(s.stats().resent_commands, resent + 1);
    assert!(!tx.is_empty());
}

/// A session calibrated on a still window and armed, capturing its `/control` rows; returns it
/// with the next tick and receive time.
fn armed_session() -> (HostSession, u32, u64) {
    let mut s = calibrate(|_| 0.0, 400);
    assert_eq!(s.phase(), Phase::Arming);
    s.set_capture(true);
    let mut out = Vec::new();
    let st = status::HANDSHAKE_DONE | status::ARMED;
    let (mut tick, mut t) = (403, 404 * MS);
    for _ in 0..5 {
        s.handle(&[sensor(tick, st, 0.01, 3)], t, t, &mut out);
        tick += 1;
        t += MS;
    }
    assert_eq!(s.phase(), Phase::Armed);
    (s, tick, t)
}

fn u0_of(k: &[f64; 4], r: &ismc_host::ControlRow) -> f64 {
    -(k[0] * (r.estimate[0] - r.x_ref[0])
        + k[1] * (r.estimate[1] - r.x_ref[1])
        + k[2] * (r.estimate[2] - r.x_ref[2])
        + k[3] * (r.estimate[3] - r.x_ref[3]))
        + r.gamma_c_nm
}

#[test]
fn a_staged_gain_update_runs_from_the_next_tick_on_and_only_while_armed() {
    use ismc_host::GainUpdate;
    let st = status::HANDSHAKE_DONE | status::ARMED;
    // before arming there is nothing to tune
    let mut early = calibrate(|_| 0.0, 400);
    let u = GainUpdate {
        k: Some([-5.0, -8.0, -30.0, -3.5]),
        ..Default::default()
    };
    let (_, why) = early.stage_gains(&u, "{}", "test", 0).unwrap_err();
    assert!(why.contains("not running yet (phase arming)"), "{why}");
    assert!(
        why.ends_with("live gains apply once the robot is armed"),
        "{why}"
    );

    let (mut s, mut tick, mut t) = armed_session();
    let old_k = s.gains().k;
    let mut out = Vec::new();
    s.take_rows();
    let id = s.stage_gains(&u, r#"{"op":"set"}"#, "test", t).unwrap();
    assert_eq!(s.pending_gains(), Some(id));
    assert_eq!(
        s.gains().k,
        old_k,
        "nothing changes before the tick boundary"
    );
    // a second update waits for the first
    assert!(s
        .stage_gains(&u, "{}", "test", t)
        .unwrap_err()
        .1
        .contains("still waiting"));
    for _ in 0..3 {
        s.handle(&[sensor(tick, st, 0.01, 3)], t, t, &mut out);
        tick += 1;
        t += MS;
    }
    let rows = s.take_rows();
    assert_eq!(s.gains().k, u.k.unwrap());
    let res = s.take_gain_results();
    let applied = res.iter().find(|r| r.applied).expect("applied");
    assert_eq!((applied.id, applied.tick), (id, Some(rows[0].tick)));
    assert_eq!(applied.staged_tick, Some(rows[0].tick - 1));
    // the first tick after staging already runs the new k (an independent evaluation of
    // u0 = -k (x - x_ref) + gamma_c on the row's own estimate and reference)
    for r in &rows {
        assert!(
            (r.u0_nm - u0_of(&u.k.unwrap(), r)).abs() < 1e-12,
            "tick {}",
            r.tick
        );
        assert!((r.u0_nm - u0_of(&old_k, r)).abs() > 1e-6);
    }
    // refusals change nothing and say why
    let high = GainUpdate {
        rho0: Some(100.0),
        ..Default::default()
    };
    let (_, why) = s.stage_gains(&high, "{}", "test", t).unwrap_err();
    assert!(why.contains("stall torque"), "{why}");
    let blind = GainUpdate {
        s: Some([0.0, 0.0, 1.0, 0.0]),
        ..Default::default()
    };
    let (_, why) = s.stage_gains(&blind, "{}", "test", t).unwrap_err();
    assert!(why.contains("s^T g0 = 0"), "{why}");
    assert_eq!(s.pending_gains(), None);
    // an update still waiting when the run stops is dropped, and says so
    s.stage_gains(&high_ok(), "{}", "test", t).unwrap();
    s.request_stop(StopReason::Sigterm, "stop", t);
    let res = s.take_gain_results();
    let last = res.last().unwrap();
    assert!(
        !last.applied && last.reason.contains("stopped (sigterm)"),
        "{last:?}"
    );
    assert_eq!(s.gains().k, u.k.unwrap());
}

fn high_ok() -> ismc_host::GainUpdate {
    ismc_host::GainUpdate {
        rho0: Some(0.6),
        eps: Some(0.02),
        ..Default::default()
    }
}

/// One scripted sensor message `ms` ms after the start, its tick the same number.
fn tick_at(s: &mut HostSession, ms: u32, st: u16) {
    let mut out = Vec::new();
    let t = u64::from(ms) * MS;
    s.handle(&[sensor(ms, st, 0.0, 0)], t, t, &mut out);
}

#[test]
fn a_live_setpoint_applies_at_the_next_armed_tick_and_is_dropped_before() {
    let mut s = calibrate(|_| 0.0, 100);
    assert_eq!(s.phase(), Phase::Arming);
    let base = status::HANDSHAKE_DONE;
    let armed = base | status::ARMED;
    // given while arming: dropped, with one warning, and nothing applied
    s.set_velocity(0.2, 0.0, 200 * MS).unwrap();
    tick_at(&mut s, 201, base);
    let ev = s.take_events();
    assert!(
        ev.iter().any(|(l, e)| *l == 3 && e.contains("dropped")),
        "{ev:?}"
    );
    assert_eq!(s.snapshot().setpoint, [0.0, 0.0]);
    tick_at(&mut s, 202, armed);
    assert_eq!(s.phase(), Phase::Armed);
    // given while armed: applied at the next tick, with that tick's loop time
    let t_before = s.loop_time_s();
    s.set_velocity(0.3, 0.0, 202 * MS).unwrap();
    assert_eq!(
        s.snapshot().setpoint,
        [0.0, 0.0],
        "not before the next tick"
    );
    tick_at(&mut s, 203, armed);
    assert_eq!(s.snapshot().setpoint, [0.3, 0.0]);
    assert!((s.loop_time_s() - t_before - 1e-3).abs() < 1e-12);
    // a turn without the yaw loop (the default scenario's) is refused by the loop, once
    s.set_velocity(0.1, 0.5, 203 * MS).unwrap();
    tick_at(&mut s, 204, armed);
    assert_eq!(s.snapshot().setpoint, [0.3, 0.0]);
    let ev = s.take_events();
    assert!(
        ev.iter().any(|(_, e)| e.contains("refused by the loop")),
        "{ev:?}"
    );
    // a value that is not a number never gets in
    assert!(s.set_velocity(f64::NAN, 0.0, 204 * MS).is_err());
    assert!(s.set_velocity(0.0, f64::INFINITY, 204 * MS).is_err());
}

/// What the MCU reports while its balance failsafe holds the robot up (PROTOCOL.md section 9).
const HOLDING: u16 =
    status::HANDSHAKE_DONE | status::ARMED | status::FAILSAFE_ACTIVE | status::FALLBACK_BALANCING;

/// A session connected to an MCU whose HelloAck says `rate_hz` and whose first sensor frame
/// has status `st`; `begin` has run. Returns it with everything it sent so far.
fn connect_seeing(rate_hz: u16, st: u16) -> (HostSession, Vec<Message>) {
    let mut s = session(HostOptions::default());
    let mut out = Vec::new();
    s.start(0);
    s.handle(
        &[ack(rate_hz, false), sensor(7, st, 0.0, 0)],
        MS,
        0,
        &mut out,
    );
    assert_eq!(s.phase(), Phase::Connected);
    s.begin(MS);
    (s, out)
}

/// `n` more sensor frames with status `st`, one a millisecond, from tick `from` on (tick 7
/// came at 1 ms); returns what the session sent in answer.
fn feed(s: &mut HostSession, st: u16, from: u32, n: u32) -> Vec<Message> {
    let mut out = Vec::new();
    for k in from..from + n {
        let t = u64::from(k - 6) * MS;
        s.handle(&[sensor(k, st, 0.0, 0)], t, t, &mut out);
        s.poll(t, &mut out);
    }
    out
}

#[test]
fn a_refusal_leaves_a_robot_the_mcu_holds_as_it_is_and_disarms_any_other() {
    // a holding robot: the refusal sends no Command at all (a disarm would end the hold and
    // drop the robot), the session ends at once, and the message says what was left
    let (mut s, mut out) = connect_seeing(500, HOLDING);
    out.extend(feed(&mut s, HOLDING, 8, 50));
    assert_eq!(
        flags_of(&out),
        Vec::<u8>::new(),
        "nothing sent to the motors"
    );
    assert_eq!(s.phase(), Phase::Stopped);
    let info = s.stop_info().expect("refused");
    assert_eq!(info.reason, StopReason::Refused);
    assert!(info.left_held && !info.disarm_confirmed);
    assert!(info.message.contains("500 Hz"), "{}", info.message);
    assert!(
        info.message
            .contains("left as it is, held by the MCU's balance failsafe"),
        "{}",
        info.message
    );
    // the same refusal to a robot that is not held: the safe stop's disarm goes out
    for st in [
        status::HANDSHAKE_DONE,
        status::HANDSHAKE_DONE | status::ARMED,
    ] {
        let (mut s, mut out) = connect_seeing(500, st);
        out.extend(feed(&mut s, st, 8, 5));
        let flags = flags_of(&out);
        assert!(!flags.is_empty() && flags.iter().all(|f| f & cmd_flags::ARM == 0));
        let info = s.stop_info().expect("refused");
        assert_eq!(info.reason, StopReason::Refused);
        assert!(!info.left_held);
        assert!(!info.message.contains("left as it is"), "{}", info.message);
    }
}

#[test]
fn an_unanswered_bias_request_ends_the_takeover_without_a_command() {
    let (mut s, mut out) = connect_seeing(1000, HOLDING);
    assert_eq!(s.phase(), Phase::TakingOver);
    out.extend(feed(&mut s, HOLDING, 8, 1));
    let asked = out.iter().any(
        |m| matches!(m, Message::ParamGet(p) if p.id == ismc_proto::ParamId::GyroBiasRadS as u8),
    );
    assert!(asked, "{out:?}");
    let timeout = HostOptions::default().answer_timeout_ticks;
    let out = feed(&mut s, HOLDING, 9, timeout + 5);
    assert_eq!(flags_of(&out), Vec::<u8>::new());
    let info = s.stop_info().expect("gave up");
    assert_eq!(info.reason, StopReason::Refused);
    assert!(info.left_held, "{}", info.message);
    assert_eq!(s.phase(), Phase::Stopped);
}

#[test]
fn a_stop_the_user_asks_for_during_a_takeover_still_disarms() {
    // Ctrl-C while the host waits to take over: the user's stop, so the disarm goes out
    let (mut s, _) = connect_seeing(1000, HOLDING);
    assert_eq!(s.phase(), Phase::TakingOver);
    feed(&mut s, HOLDING, 8, 3);
    s.request_stop(StopReason::Sigint, "interrupted", 5 * MS);
    let out = feed(&mut s, HOLDING, 11, 3);
    let flags = flags_of(&out);
    assert!(!flags.is_empty() && flags.iter().all(|f| f & cmd_flags::ARM == 0));
    let info = s.stop_info().expect("stopped");
    assert!(!info.left_held);
    assert_eq!(s.phase(), Phase::Stopping);
}

#[test]
fn a_session_that_only_connected_ends_without_a_disarm_to_a_held_robot() {
    // `twmr robot params` to a robot the MCU holds: it reads and goes, the hold untouched;
    // to any other robot its end sends the safe stop's disarm
    for (st, held) in [(HOLDING, true), (status::HANDSHAKE_DONE, false)] {
        let mut s = session(HostOptions::default());
        let mut out = Vec::new();
        s.start(0);
        s.handle(&[ack(1000, false), sensor(7, st, 0.0, 0)], MS, 0, &mut out);
        out.extend(feed(&mut s, st, 8, 3));
        s.request_stop(StopReason::End, "parameters read", 4 * MS);
        out.extend(feed(&mut s, st, 11, 3));
        let info = s.stop_info().expect("ended");
        assert_eq!(info.left_held, held, "{}", info.message);
        assert_eq!(flags_of(&out).is_empty(), held, "{:?}", flags_of(&out));
    }
}

#[test]
fn the_live_view_shows_the_time_armed_as_armed_ticks_times_the_period() {
    let (s, _, _) = armed_session();
    // the script sent five ARMED sensors at 1 kHz: the host counts them from its arming tick
    let n = s.armed_ticks();
    assert!((1..=5).contains(&n), "{n}");
    assert_eq!(s.period_s(), 0.001);
    let armed_s = s.snapshot().armed_s;
    assert!(
        (armed_s - n as f64 * 0.001).abs() < 1e-15,
        "{armed_s} for {n} ticks"
    );
}
