//! The host session's link side against a scripted MCU: the handshake retries and timeout,
//! link loss (real-time and lock-step), the repeated disarm while stopping and its timeout, a
//! stopped session staying stopped, the lock-step resend, lateness and stale sensors, the
//! takeover of a robot the MCU's balance failsafe holds, the duty-clamp and low-battery events,
//! and the counters, messages and log rows the session hands back.
//!
//! Expected values come from the contract: the doc comments of `HostOptions` and
//! `HostSession`, `firmware-bridge/PROTOCOL.md` (frame lengths, status bits, the takeover of
//! section 9), `docs/LOG_FORMAT.md` and the README's field-host section, applied to the
//! values each script chose (times, ticks, voltages). Times are in ns unless named otherwise;
//! the default scenario runs at 1 kHz (a 1 ms period).

mod common;

use std::collections::BTreeMap;

use common::{ack, flags_of, sensor, serial, session, still_window, TmpFile, MS};
use ismc_host::{level, HostOptions, HostSession, Phase, StopReason, TAKEOVER_WARMUP_S};
use ismc_proto::{
    cmd_flags, status, FaultCode, Heartbeat, Message, ParamId, ParamSet, ParamStatus, ParamValue,
};
use ismc_sim::Scenario;
use serde_json::Value;

/// The default scenario's control period [s].
const PERIOD_S: f64 = 0.001;
const US: u64 = 1_000;
const BASE: u16 = status::HANDSHAKE_DONE;
const ARMED: u16 = BASE | status::ARMED;
/// What the MCU reports while its balance failsafe holds the robot up (PROTOCOL.md section 9).
const HOLDING: u16 = BASE | status::ARMED | status::FAILSAFE_ACTIVE | status::FALLBACK_BALANCING;

/// A session that has had the HelloAck of a 1 kHz MCU at 1 ms (not begun).
fn connected(opts: HostOptions, lockstep: bool) -> (HostSession, Vec<Message>) {
    let mut s = session(opts);
    let mut out = Vec::new();
    s.start(0);
    s.handle(&[ack(1000, lockstep)], MS, 0, &mut out);
    assert_eq!(s.phase(), Phase::Connected);
    (s, out)
}

/// The scripts' clock: sensor `tick` arrives at `tick + 1` ms (tick 1 right after the
/// HelloAck at 1 ms), when it is on time.
fn at(tick: u32) -> u64 {
    (u64::from(tick) + 1) * MS
}

fn sensor_with(tick: u32, st: u16, battery_mv: u16, faults: u16) -> Message {
    let Message::Sensor(mut s) = sensor(tick, st, 0.0, 0) else {
        unreachable!()
    };
    s.battery_mv = battery_mv;
    s.faults = faults;
    Message::Sensor(s)
}

/// Handles one read of `msgs` at `t` and returns what the session sent.
fn read(s: &mut HostSession, msgs: &[Message], t: u64) -> Vec<Message> {
    let mut out = Vec::new();
    s.handle(msgs, t, t, &mut out);
    out
}

/// A session calibrated on a still window and armed; returns it with the next tick.
fn armed() -> (HostSession, u32) {
    let (mut s, _) = connected(HostOptions::default(), false);
    s.begin(MS);
    for m in still_window(1) {
        let Message::Sensor(x) = m else {
            unreachable!()
        };
        read(&mut s, &[m], at(x.tick));
    }
    assert_eq!(s.phase(), Phase::Arming);
    read(&mut s, &[sensor(403, ARMED, 0.0, 0)], at(403));
    assert_eq!(s.phase(), Phase::Armed);
    (s, 404)
}

fn events_with(ev: &[(u8, String)], text: &str) -> Vec<(u8, String)> {
    ev.iter()
        .filter(|(_, e)| e.contains(text))
        .cloned()
        .collect()
}

// ------------------------------------------------------------------ handshake

#[test]
fn an_unanswered_hello_is_retried_then_ends_as_link_loss_without_a_command() {
    let opts = HostOptions::default(); // hello_retry_s 0.2, hello_timeout_s 2.0
    let mut s = session(opts);
    assert!(matches!(s.start(0), Message::Hello(_)));
    // polls every 0.7 ms: no poll falls on a multiple of 200 ms or on 2 s exactly
    let step = 700 * US;
    let mut hellos = vec![0u64];
    let mut t = 0;
    while s.stop_info().is_none() {
        t += step;
        let mut out = Vec::new();
        s.poll(t, &mut out);
        assert_eq!(
            flags_of(&out),
            Vec::<u8>::new(),
            "no Command before a HelloAck"
        );
        if out.iter().any(|m| matches!(m, Message::Hello(_))) {
            hellos.push(t);
        }
        assert!(t < 3_000 * MS, "never gave up");
    }
    // resent at the first poll past each 0.2 s since the last one
    for w in hellos.windows(2) {
        let gap = w[1] - w[0];
        assert!(gap > 200 * MS && gap <= 200 * MS + step, "{hellos:?}");
    }
    assert!(hellos.len() >= 9, "{hellos:?}");
    // it gives up at the first poll past 2 s
    assert!(t > 2_000 * MS && t <= 2_000 * MS + step, "{t}");
    let info = s.stop_info().unwrap();
    assert_eq!(info.reason, StopReason::LinkLost);
    assert!(
        info.message.contains("no hello_ack within 2 s"),
        "{}",
        info.message
    );
    assert_eq!(info.reason.exit_status(), 3);
    // nothing was armed: no disarm to wait for
    assert_eq!(s.phase(), Phase::Stopped);
}

// ------------------------------------------------------------------ link loss and the stop

#[test]
fn link_loss_while_armed_disarms_repeats_the_disarm_and_gives_up_after_the_stop_timeout() {
    let opts = HostOptions::default(); // link 3 ticks, stop 0.25 s
    let (mut s, tick) = armed();
    let last = at(tick);
    let out = read(&mut s, &[sensor(tick, ARMED, 0.0, 0)], last);
    assert_eq!(flags_of(&out), vec![cmd_flags::ARM]);
    // polls every 0.7 ms: none falls exactly on a limit (3 ms, 20 ms, 250 ms)
    let step = 700 * US;
    let mut t = last;
    let mut lost_at = None;
    let mut disarms = Vec::new();
    while s.phase() != Phase::Stopped {
        t += step;
        let mut out = Vec::new();
        s.poll(t, &mut out);
        let flags = flags_of(&out);
        assert!(flags.iter().all(|&f| f == 0), "only disarms: {flags:?}");
        if s.stop_info().is_some() && lost_at.is_none() {
            lost_at = Some(t);
            assert_eq!(flags, vec![0], "the disarm goes out with the loss");
        }
        disarms.extend(flags.iter().map(|_| t));
        assert!(t < last + 1_000 * MS, "never stopped");
    }
    // lost at the first poll past 3 silent periods
    let lost_at = lost_at.unwrap();
    assert!(lost_at - last > 3 * MS && lost_at - last <= 3 * MS + step);
    let info = s.stop_info().unwrap().clone();
    assert_eq!(info.reason, StopReason::LinkLost);
    assert!(info.message.starts_with("link lost"), "{}", info.message);
    assert!(!info.disarm_confirmed && !info.left_held);
    // nothing answers: the disarm is repeated once per max(2 periods, lockstep_resend_s) =
    // 20 ms of silence, at the first poll past it
    assert!(disarms.len() >= 10, "{disarms:?}");
    for w in disarms.windows(2) {
        let gap = w[1] - w[0];
        assert!(gap > 20 * MS && gap <= 20 * MS + step, "{disarms:?}");
    }
    // gave up at the first poll past stop_timeout_s after the loss
    let stop_ns = (opts.stop_timeout_s * 1e9) as u64;
    assert!(t - lost_at > stop_ns && t - lost_at <= stop_ns + step);
    let ev = s.take_events();
    assert_eq!(
        events_with(&ev, "did not confirm the disarm").len(),
        1,
        "{ev:?}"
    );
    // stopped is final: more silence sends nothing and keeps the reason
    for k in 1..=100 {
        let mut out = Vec::new();
        s.poll(t + k * 10 * MS, &mut out);
        assert!(out.is_empty(), "{out:?}");
    }
    assert_eq!(s.phase(), Phase::Stopped);
    assert_eq!(s.stop_info(), Some(&info));
}

#[test]
fn a_write_the_caller_reports_defers_the_repeated_disarm() {
    // the repeat is for "nothing sent": a disarm the caller wrote (reported as the previous
    // answer's write time) counts as sent
    let (mut s, _) = connected(HostOptions::default(), false);
    read(&mut s, &[sensor(1, BASE, 0.0, 0)], at(1)); // at 2 ms
    s.request_stop(StopReason::Sigint, "interrupted", 3 * MS);
    assert_eq!(s.phase(), Phase::Stopping);
    // the caller's disarm got out at 12 ms (a slow port), reported with the next read
    let mut out = Vec::new();
    s.handle(&[], 12 * MS + 500 * US, 12 * MS, &mut out);
    assert!(flags_of(&out).is_empty());
    // 23 ms after the last sensor, but only 13 ms after that write: no repeat yet
    s.poll(25 * MS, &mut out);
    assert_eq!(flags_of(&out), Vec::<u8>::new());
    // 21 ms after the write: repeated
    s.poll(33 * MS, &mut out);
    assert_eq!(flags_of(&out), vec![0]);
}

#[test]
fn a_lock_step_robot_gets_the_last_command_again_and_is_lost_only_after_its_own_timeout() {
    let opts = HostOptions::default(); // resend 0.02 s, lock-step timeout 2 s
    let (mut s, out) = connected(opts, true);
    assert_eq!(
        flags_of(&out),
        vec![0],
        "a disarm starts the lock-step robot"
    );
    let mut out = Vec::new();
    s.handle(&[sensor(1, BASE, 0.0, 0)], at(1), MS, &mut out);
    let Some(Message::Command(answer)) = out.first().copied() else {
        panic!("{out:?}")
    };
    let step = 700 * US;
    let mut t = at(1);
    let mut resent = Vec::new();
    while s.stop_info().is_none() {
        t += step;
        let mut out = Vec::new();
        s.poll(t, &mut out);
        if s.stop_info().is_some() {
            // the loss: one disarm
            assert_eq!(flags_of(&out), vec![0]);
            break;
        }
        for m in &out {
            assert_eq!(*m, Message::Command(answer), "the same command again");
            resent.push(t);
        }
        assert!(t < 3_000 * MS, "never lost");
    }
    // the first resend at the first poll past 20 ms after the last read, then every 20 ms
    assert!(resent[0] - at(1) > 20 * MS && resent[0] - at(1) <= 20 * MS + step);
    for w in resent.windows(2) {
        assert!(w[1] - w[0] > 20 * MS && w[1] - w[0] <= 20 * MS + step);
    }
    assert_eq!(s.stats().resent_commands, resent.len() as u64);
    // lost at the first poll past 2 s of silence, not after the real-time 3 periods
    let silent = t - at(1);
    assert!(
        silent > 2_000 * MS && silent <= 2_000 * MS + step,
        "{silent}"
    );
    assert_eq!(s.stop_info().unwrap().reason, StopReason::LinkLost);
    assert_eq!(s.phase(), Phase::Stopping);
}

// ------------------------------------------------------------------ waiting

#[test]
fn the_wait_for_input_is_short_enough_for_the_timers_poll_runs() {
    // the caller waits at most wait_s before it polls: within a period, a real-time robot's
    // link-loss check runs less than a period after its deadline; a lock-step robot's resend
    // goes out no later than one resend time after it is due
    let (s, _) = connected(HostOptions::default(), false);
    let w = s.wait_s();
    assert!(w > 0.0 && w <= PERIOD_S, "{w}");
    let (s, _) = connected(HostOptions::default(), true);
    let w = s.wait_s();
    assert!(
        w > 0.0 && w <= HostOptions::default().lockstep_resend_s,
        "{w}"
    );
}

// ------------------------------------------------------------------ lateness

/// Feeds `(tick, rx)` sensors one read each; returns the ticks answered with a Command.
fn answered(s: &mut HostSession, script: &[(u32, u64)]) -> Vec<u32> {
    let mut ticks = Vec::new();
    for &(tick, rx) in script {
        if !flags_of(&read(s, &[sensor(tick, BASE, 0.0, 0)], rx)).is_empty() {
            ticks.push(tick);
        }
    }
    ticks
}

fn stale_opts() -> HostOptions {
    HostOptions {
        stale_after_ticks: 2,
        link_timeout_ticks: 10,
        ..HostOptions::default()
    }
}

#[test]
fn a_sensor_more_than_stale_after_ticks_periods_late_is_not_answered() {
    let (mut s, _) = connected(stale_opts(), false);
    let mut script: Vec<(u32, u64)> = (1..=9).map(|k| (k, at(k))).collect();
    script.extend([
        (10, at(10) + 2_500 * US), // 2.5 periods late: stale
        (13, at(13)),
        (14, at(14) + 1_500 * US), // 1.5 periods late: answered
        (16, at(16)),
        (17, at(17)),
    ]);
    let ticks = answered(&mut s, &script);
    let all: Vec<u32> = script.iter().map(|&(k, _)| k).collect();
    let expected: Vec<u32> = all.into_iter().filter(|&k| k != 10).collect();
    assert_eq!(ticks, expected);
    // both late ones are more than one period late
    assert_eq!(s.stats().late_ticks, 2);
}

#[test]
fn lateness_counts_from_the_earliest_arrival_even_when_the_first_sensor_came_late() {
    let (mut s, _) = connected(stale_opts(), false);
    let script = [
        (1, at(1) + 2_500 * US), // the first: no earlier arrival to compare with
        (4, at(4)),
        (5, at(5)),
        (8, at(8) + 2_500 * US), // 2.5 periods later than ticks 4 and 5: stale
        (11, at(11)),
    ];
    assert_eq!(answered(&mut s, &script), vec![1, 4, 5, 11]);
}

#[test]
fn a_late_sensor_right_after_a_two_second_block_of_mcu_time_is_still_late() {
    // the baseline is the earliest arrival over the last two 2 s blocks of MCU time: the
    // first sensor of a new block is compared with the block before
    let (mut s, _) = connected(stale_opts(), false);
    let mut script: Vec<(u32, u64)> = (1..2000).map(|k| (k, at(k))).collect();
    // tick 2000 is MCU time 2.000 s, the first of the second block
    script.extend([(2000, at(2000) + 2_500 * US), (2003, at(2003))]);
    let ticks = answered(&mut s, &script);
    assert_eq!(ticks.len(), 2000, "all but one");
    assert!(!ticks.contains(&2000));
    assert!(ticks.contains(&2003));
}

// ------------------------------------------------------------------ the takeover

/// A session that has had the HelloAck of a 1 kHz MCU and its first sensor (tick 7, at 1 ms)
/// showing the balance failsafe holding the robot (not begun); returns it with what it sent.
fn connected_held(opts: HostOptions) -> (HostSession, Vec<Message>) {
    let mut s = session(opts);
    let mut out = Vec::new();
    s.start(0);
    s.handle(
        &[ack(1000, false), sensor(7, HOLDING, 0.0, 0)],
        MS,
        0,
        &mut out,
    );
    (s, out)
}

/// A session whose MCU's balance failsafe holds the robot (ticks 7 and on, tick `k` at
/// `k - 6` ms), which has asked for and got the MCU's gyro bias after tick 8; returns it in the
/// phase `TakingOver` with what it sent so far.
fn held(opts: HostOptions) -> (HostSession, Vec<Message>) {
    let (mut s, mut out) = connected_held(opts);
    s.begin(MS);
    assert_eq!(s.phase(), Phase::TakingOver);
    out.extend(read(&mut s, &[sensor(8, HOLDING, 0.0, 0)], 2 * MS));
    let asked = out
        .iter()
        .any(|m| matches!(m, Message::ParamGet(p) if p.id == ParamId::GyroBiasRadS as u8));
    assert!(asked, "{out:?}");
    let bias = Message::ParamValue(ParamValue {
        id: ParamId::GyroBiasRadS as u8,
        status: ParamStatus::Ok,
        value: 0.004f32.to_bits(),
    });
    out.extend(read(&mut s, &[bias], 2 * MS + 500 * US));
    assert_eq!(s.gyro_bias(), Some(f64::from(0.004f32)));
    (s, out)
}

fn held_at(tick: u32) -> u64 {
    u64::from(tick - 6) * MS
}

/// The holding sensors of `ticks`, each read on time ([`held_at`]); what the host sent.
fn hold_through(s: &mut HostSession, ticks: std::ops::Range<u32>) -> Vec<Message> {
    let mut sent = Vec::new();
    for tick in ticks {
        sent.extend(read(s, &[sensor(tick, HOLDING, 0.0, 0)], held_at(tick)));
    }
    sent
}

/// The warm-up of `held`: the holding sensors from tick 9 until the first Command; returns
/// the tick it answered and everything sent up to it.
fn warm_up(s: &mut HostSession) -> (u32, Vec<Message>) {
    let mut sent = Vec::new();
    for tick in 9..2000 {
        let out = read(s, &[sensor(tick, HOLDING, 0.0, 0)], held_at(tick));
        let got = !flags_of(&out).is_empty();
        sent.extend(out);
        if got {
            return (tick, sent);
        }
    }
    panic!("no Command in 2000 ticks");
}

#[test]
fn a_held_robot_is_taken_over_after_the_warm_up_with_arm_and_takeover() {
    let (mut s, _) = held(HostOptions::default());
    let (first, sent) = warm_up(&mut s);
    // TAKEOVER_WARMUP_S of sensors at 1 kHz: the 500th sensor after the bias is answered, and
    // nothing at all before it (a Command that only stops would end the hold)
    let warm = (TAKEOVER_WARMUP_S / PERIOD_S).round() as u32;
    assert_eq!(warm, 500);
    assert_eq!(first, 9 + warm - 1);
    assert_eq!(flags_of(&sent), vec![cmd_flags::ARM | cmd_flags::TAKEOVER]);
    assert_eq!(s.phase(), Phase::TakingOver);
    // the host's loop time starts at that tick
    assert_eq!(s.loop_time_s(), 0.0);
    // the MCU has not handed over yet: the same request, the loop's time going on
    for k in 1..=2u32 {
        let tick = first + k;
        let out = read(&mut s, &[sensor(tick, HOLDING, 0.0, 0)], held_at(tick));
        assert_eq!(flags_of(&out), vec![cmd_flags::ARM | cmd_flags::TAKEOVER]);
        assert!((s.loop_time_s() - f64::from(k) * PERIOD_S).abs() < 1e-12);
    }
    // the MCU applied it: armed, failsafe and fallback clear; the host is in control
    let tick = first + 3;
    let out = read(&mut s, &[sensor(tick, ARMED, 0.0, 0)], held_at(tick));
    assert_eq!(s.phase(), Phase::Armed);
    assert_eq!(flags_of(&out), vec![cmd_flags::ARM]);
    assert!((s.loop_time_s() - 3.0 * PERIOD_S).abs() < 1e-12);
    let ev = s.take_events();
    let took = events_with(&ev, "took over from the MCU's balance failsafe");
    assert_eq!(took.len(), 1, "{ev:?}");
    assert_eq!(took[0].0, level::INFO);
    assert!(s.stop_info().is_none());
}

#[test]
fn a_hold_that_ends_before_the_mcu_hands_over_is_a_failsafe_stop_not_a_takeover() {
    // the host sent ARM | TAKEOVER, then the MCU shows itself disarmed with no failsafe
    // running (it reset, or another command stopped it): the hold is gone, nothing was taken
    let (mut s, _) = held(HostOptions::default());
    let (first, _) = warm_up(&mut s);
    let tick = first + 1;
    let out = read(&mut s, &[sensor(tick, BASE, 0.0, 0)], held_at(tick));
    assert_eq!(flags_of(&out), vec![0]);
    let info = s.stop_info().expect("stopped");
    assert_eq!(info.reason, StopReason::Failsafe);
    assert!(info.message.contains("stopped holding before the takeover"));
    assert!(info.message.contains("it disarmed"), "{}", info.message);
    assert_eq!(s.phase(), Phase::Stopping);
    let ev = s.take_events();
    assert!(events_with(&ev, "took over").is_empty(), "{ev:?}");
}

#[test]
fn a_hold_that_ends_during_the_warm_up_stops_the_takeover_with_nothing_armed() {
    let expired = FaultCode::HoldExpired.bit() | FaultCode::WatchdogExpired.bit();
    for (st, faults) in [
        // the hold ran out: disarmed, the faults latched
        (
            BASE | status::FAILSAFE_ACTIVE | status::FAULT_LATCHED,
            expired,
        ),
        // ARMED gone with FALLBACK_BALANCING still shown: not held either
        (
            BASE | status::FAILSAFE_ACTIVE | status::FALLBACK_BALANCING,
            0,
        ),
    ] {
        let (mut s, mut sent) = held(HostOptions::default());
        sent.extend(hold_through(&mut s, 9..100));
        sent.extend(read(
            &mut s,
            &[sensor_with(100, st, 11_100, faults)],
            held_at(100),
        ));
        let info = s.stop_info().expect("stopped");
        assert_eq!(info.reason, StopReason::Failsafe, "0x{st:04x}");
        assert_eq!(info.reason.exit_status(), 1);
        if faults != 0 {
            assert!(info.message.contains("Hold expired"), "{}", info.message);
        }
        let flags = flags_of(&sent);
        assert!(flags.iter().all(|f| f & cmd_flags::ARM == 0), "{flags:?}");
    }
}

#[test]
fn the_bias_may_come_within_answer_timeout_ticks_and_not_later() {
    // the MCU has answer_timeout_ticks ticks to report its bias: the host gives up at the
    // next one, leaving the hold as it is
    let opts = HostOptions {
        answer_timeout_ticks: 10,
        ..HostOptions::default()
    };
    let (mut s, mut out) = connected_held(opts);
    s.begin(MS);
    out.extend(hold_through(&mut s, 8..18));
    assert_eq!(s.phase(), Phase::TakingOver, "ten ticks without the bias");
    assert!(s.stop_info().is_none());
    out.extend(read(&mut s, &[sensor(18, HOLDING, 0.0, 0)], held_at(18)));
    let info = s.stop_info().expect("gave up");
    assert_eq!(info.reason, StopReason::Refused);
    assert!(info.message.contains("within 10 ticks"), "{}", info.message);
    assert!(info.left_held);
    assert_eq!(s.phase(), Phase::Stopped);
    assert_eq!(flags_of(&out), Vec::<u8>::new());
}

// ------------------------------------------------------------------ events of the sensors

/// An armed session, its next tick, and what feeds it `n` frames with status `st`, tick after
/// tick from there.
fn armed_feed() -> (HostSession, u32, impl FnMut(&mut HostSession, u16, u32)) {
    let (s, first) = armed();
    let mut tick = first;
    let feed = move |s: &mut HostSession, st: u16, n: u32| {
        for _ in 0..n {
            read(s, &[sensor(tick, st, 0.0, 0)], at(tick));
            tick += 1;
        }
    };
    (s, first, feed)
}

#[test]
fn a_duty_clamp_episode_is_reported_once_when_it_starts_and_once_when_it_ends() {
    let (mut s, first, mut feed) = armed_feed();
    s.take_events();
    let clamped = ARMED | status::DUTY_CLAMPED;
    feed(&mut s, ARMED, 5);
    assert!(s.take_events().is_empty());
    let start = first + 5; // the first clamped tick
    feed(&mut s, clamped, 5);
    // one unclamped tick inside the episode does not split it
    feed(&mut s, ARMED, 1);
    feed(&mut s, clamped, 3);
    let ev = s.take_events();
    assert_eq!(ev.len(), 1, "{ev:?}");
    assert_eq!(ev[0].0, level::WARNING);
    assert!(ev[0].1.contains("duty clamped"), "{ev:?}");
    assert!(ev[0].1.contains(&format!("(tick {start})")), "{ev:?}");
    // a long quiet stretch (1 s) ends it, counting its 8 clamped ticks
    feed(&mut s, ARMED, 1000);
    let ev = s.take_events();
    assert_eq!(ev.len(), 1, "{ev:?}");
    assert_eq!(ev[0].0, level::INFO);
    assert!(ev[0].1.contains("episode ended: 8 clamped ticks"), "{ev:?}");
    // the next clamp is a new episode
    feed(&mut s, clamped, 1);
    let ev = s.take_events();
    assert_eq!(events_with(&ev, "duty clamped").len(), 1, "{ev:?}");
    assert_eq!(s.phase(), Phase::Armed);
}

/// A connected session with `low_battery_v` = 10 V (and a link that does not time out), its
/// events taken, and what feeds it `n` frames at `mv` millivolts, tick after tick.
fn battery_watch() -> (HostSession, impl FnMut(&mut HostSession, u16, u32)) {
    let opts = HostOptions {
        low_battery_v: 10.0,
        link_timeout_ticks: 1000,
        ..HostOptions::default()
    };
    let (mut s, _) = connected(opts, false);
    s.take_events();
    let mut tick = 1;
    let feed = move |s: &mut HostSession, mv: u16, n: u32| {
        for _ in 0..n {
            read(s, &[sensor_with(tick, BASE, mv, 0)], at(tick));
            tick += 1;
        }
    };
    (s, feed)
}

#[test]
fn low_battery_is_reported_once_for_a_battery_that_stays_under_the_limit() {
    let (mut s, mut feed) = battery_watch();
    feed(&mut s, 11_100, 500);
    // 0 mV is "not measured" (PROTOCOL.md section 3), and 10.000 V is not under 10 V
    feed(&mut s, 0, 500);
    feed(&mut s, 10_000, 500);
    // short sags under load (10 ticks, then back up) are not a low battery
    for _ in 0..20 {
        feed(&mut s, 9_500, 10);
        feed(&mut s, 11_100, 1);
    }
    assert!(s.take_events().is_empty());
    // a battery under the limit for a whole second
    feed(&mut s, 9_500, 1000);
    let ev = s.take_events();
    assert_eq!(ev.len(), 1, "{ev:?}");
    assert_eq!(ev[0].0, level::WARNING);
    assert!(
        ev[0].1.contains("low battery: 9.50 V, under 10.00 V"),
        "{ev:?}"
    );
    // once per run
    feed(&mut s, 9_500, 500);
    feed(&mut s, 11_100, 10);
    feed(&mut s, 9_500, 500);
    assert!(s.take_events().is_empty());
    assert_eq!(s.phase(), Phase::Connected, "an event, not a stop");
}

#[test]
fn the_clamp_episode_ends_on_its_hundredth_quiet_frame_and_not_before() {
    // CLAMP_EPISODE_END_TICKS = 100, as the README states
    assert_eq!(ismc_host::CLAMP_EPISODE_END_TICKS, 100);
    let (mut s, _, mut feed) = armed_feed();
    let clamped = ARMED | status::DUTY_CLAMPED;
    feed(&mut s, clamped, 2);
    s.take_events();
    // 99 quiet frames, then a clamped one: still the same episode
    feed(&mut s, ARMED, 99);
    feed(&mut s, clamped, 1);
    assert!(s.take_events().is_empty());
    feed(&mut s, ARMED, 99);
    assert!(s.take_events().is_empty());
    feed(&mut s, ARMED, 1);
    let ev = s.take_events();
    assert_eq!(ev.len(), 1, "{ev:?}");
    assert!(ev[0].1.contains("episode ended: 3 clamped ticks"), "{ev:?}");
}

#[test]
fn low_battery_is_raised_on_the_hundredth_frame_under_the_limit_and_not_before() {
    // LOW_BATTERY_EVENT_TICKS = 100, as the README states
    assert_eq!(ismc_host::LOW_BATTERY_EVENT_TICKS, 100);
    let (mut s, mut feed) = battery_watch();
    // 99 under, one back up: the count starts again
    feed(&mut s, 9_900, 99);
    feed(&mut s, 10_100, 1);
    feed(&mut s, 9_900, 99);
    assert!(s.take_events().is_empty());
    feed(&mut s, 9_900, 1);
    let ev = s.take_events();
    assert_eq!(events_with(&ev, "low battery: 9.90 V").len(), 1, "{ev:?}");
}

// ------------------------------------------------------------------ counters and messages

#[test]
fn non_sensor_messages_are_handed_over_once_as_json() {
    let (mut s, _) = connected(HostOptions::default(), false);
    let hb = Message::Heartbeat(Heartbeat {
        tick: 1,
        uptime_ms: 77,
    });
    read(&mut s, &[sensor(1, BASE, 0.0, 0), hb], at(1));
    let got: Vec<Value> = s
        .take_messages()
        .iter()
        .map(|m| serde_json::from_str(m).expect("JSON"))
        .collect();
    assert_eq!(got.len(), 2, "{got:?}");
    assert_eq!(got[0]["type"], "hello_ack");
    assert_eq!(got[0]["tick_rate_hz"], 1000);
    assert_eq!(got[1]["type"], "heartbeat");
    assert_eq!(got[1]["uptime_ms"], 77);
    assert!(s.take_messages().is_empty(), "each message once");
}

#[test]
fn the_serial_byte_counters_count_every_byte_both_ways() {
    // frame lengths from PROTOCOL.md section 2: Hello 18 B, HelloAck 24 B, Sensor 56 B,
    // Command 15 B
    let mut s = session(HostOptions::default());
    let mut tx = Vec::new();
    let hello = s.start(0);
    s.encode_serial(&hello, &mut tx);
    assert_eq!(tx.len(), 18);
    let rx1 = serial(&ack(1000, false), 0);
    s.feed_serial(&rx1, MS, 0, &mut tx);
    assert_eq!(s.phase(), Phase::Connected);
    let rx2 = serial(&sensor(1, BASE, 0.0, 0), 1);
    s.feed_serial(&rx2, at(1), MS, &mut tx);
    assert_eq!(tx.len(), 18 + 15, "the Command answering the sensor");
    let st = s.stats();
    assert_eq!((rx1.len(), rx2.len()), (24, 56));
    assert_eq!(st.rx_bytes, 24 + 56);
    assert_eq!(st.tx_bytes, 18 + 15);
}

#[test]
fn rejected_can_frames_are_counted_as_link_errors() {
    let (mut s, _) = connected(HostOptions::default(), false);
    s.add_can_rejected(3);
    s.add_can_rejected(2);
    assert_eq!(s.stats().can_rejected, 5);
    assert_eq!(s.snapshot().link_errors, 5);
}

// ------------------------------------------------------------------ the log

/// `(topic, publish time [ns], data)` of every message in the finished log at `path`.
fn log_rows(path: &std::path::Path) -> Vec<(String, u64, Value)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .expect("an MCAP file")
        .map(|m| {
            let m = m.expect("a complete log");
            (
                m.channel.topic.clone(),
                m.publish_time,
                serde_json::from_slice(&m.data).expect("JSON"),
            )
        })
        .collect()
}

#[test]
fn the_log_has_every_message_sent_but_commands_and_each_answers_write_time() {
    let f = TmpFile::new("messages.mcap");
    let sc = Scenario::default();
    let opts = HostOptions::default();
    let mut s = HostSession::new(&sc, opts, Some(&f.0), &BTreeMap::new(), 0).unwrap();
    let mut out = Vec::new();
    s.start(0);
    s.handle(&[ack(1000, false)], MS, 0, &mut out);
    let set = Message::ParamSet(ParamSet {
        id: ParamId::WatchdogTicks as u8,
        value: 100,
    });
    s.outgoing(&set, MS + 100 * US);
    // a sensor read at 2 ms, its answer written 150 us later (reported with the next read)
    out.clear();
    s.handle(&[sensor(1, BASE, 0.0, 0)], at(1), MS, &mut out);
    assert_eq!(flags_of(&out), vec![0], "answered with a disarm");
    s.handle(
        &[sensor(2, BASE, 0.0, 0)],
        at(2),
        at(1) + 150 * US,
        &mut out,
    );
    s.request_stop(StopReason::End, "done", at(2));
    s.finish_log(&BTreeMap::new()).unwrap();
    let rows = log_rows(&f.0);
    let tx: Vec<&Value> = rows
        .iter()
        .filter(|(topic, _, d)| topic == "/messages" && d["direction"] == "tx")
        .map(|(_, _, d)| &d["message"])
        .collect();
    assert_eq!(tx.len(), 2, "{tx:?}");
    assert_eq!(tx[0]["type"], "hello");
    assert_eq!(tx[1]["type"], "param_set");
    assert_eq!(tx[1]["id"], ParamId::WatchdogTicks as u8);
    assert_eq!(tx[1]["value"], 100);
    let timing: Vec<&Value> = rows
        .iter()
        .filter(|(topic, _, d)| topic == "/timing" && d["tick"] == 1)
        .map(|(_, _, d)| d)
        .collect();
    assert_eq!(timing.len(), 1, "{rows:?}");
    assert_eq!(timing[0]["answered"], true);
    assert_eq!(timing[0]["rx_to_tx_us"].as_f64(), Some(150.0));
}

#[test]
fn the_sensor_rows_publish_time_is_the_mcu_clock_unwrapped() {
    // LOG_FORMAT.md: `publish_time` of `/sensor` is the MCU's `timestamp_us` unwrapped, in
    // ns; an MCU up for 71.6 min wraps its u32 microsecond clock between these ticks
    let f = TmpFile::new("mcu-clock.mcap");
    let sc = Scenario::default();
    let mut s =
        HostSession::new(&sc, HostOptions::default(), Some(&f.0), &BTreeMap::new(), 0).unwrap();
    let mut out = Vec::new();
    s.start(0);
    s.handle(&[ack(1000, false)], MS, 0, &mut out);
    // the third is 2^32 + 704 us unwrapped
    let stamps: [u32; 3] = [4_294_966_000, 4_294_967_000, 704];
    for (k, ts) in stamps.iter().enumerate() {
        let Message::Sensor(mut x) = sensor(k as u32 + 1, BASE, 0.0, 0) else {
            unreachable!()
        };
        x.timestamp_us = *ts;
        read(&mut s, &[Message::Sensor(x)], at(k as u32 + 1));
    }
    s.request_stop(StopReason::End, "done", at(3));
    s.finish_log(&BTreeMap::new()).unwrap();
    let publish: Vec<u64> = log_rows(&f.0)
        .into_iter()
        .filter(|(topic, _, _)| topic == "/sensor")
        .map(|(_, p, _)| p)
        .collect();
    let wrap = 1u64 << 32;
    assert_eq!(
        publish,
        vec![
            4_294_966_000 * 1000,
            4_294_967_000 * 1000,
            (wrap + 704) * 1000
        ]
    );
}

#[test]
fn a_link_lost_before_the_takeover_leaves_the_held_robot_as_it_is() {
    // README: "A host that stops before it ever had the motors also leaves a held robot as it
    // is, because a disarm would end the hold and drop the robot": a stall of more than
    // link_timeout_ticks periods during the warm-up is such a stop
    let (mut s, mut sent) = held(HostOptions::default());
    sent.extend(hold_through(&mut s, 9..20));
    let mut out = Vec::new();
    s.poll(held_at(19) + 4 * MS, &mut out);
    let info = s.stop_info().expect("lost");
    assert_eq!(info.reason, StopReason::LinkLost);
    assert!(info.left_held, "{info:?}");
    assert!(info.message.contains("left as it is"), "{}", info.message);
    assert_eq!(s.phase(), Phase::Stopped);
    // and later polls, or a sensor that comes back, get no Command either
    s.poll(held_at(19) + 100 * MS, &mut out);
    out.extend(read(&mut s, &[sensor(120, HOLDING, 0.0, 0)], held_at(120)));
    sent.extend(out);
    assert_eq!(flags_of(&sent), Vec::<u8>::new(), "{sent:?}");
}

#[test]
fn a_link_lost_while_only_connected_to_a_held_robot_sends_nothing() {
    let (mut s, mut out) = connected_held(HostOptions::default());
    s.poll(5 * MS, &mut out);
    let info = s.stop_info().expect("lost");
    assert_eq!(info.reason, StopReason::LinkLost);
    assert!(info.left_held);
    assert_eq!(flags_of(&out), Vec::<u8>::new(), "{out:?}");
}

// ------------------------------------------------------------------ the MCU restarts

/// What a session stopped by a restarted MCU says and does: the stop is a fault (the robot
/// side failed), and the sentence names the restart.
fn assert_restart_stop(s: &HostSession) -> String {
    let info = s.stop_info().expect("stopped").clone();
    assert_eq!(info.reason, StopReason::Fault, "{}", info.message);
    assert!(info.message.contains("restarted"), "{}", info.message);
    assert!(!info.left_held);
    info.message
}

#[test]
fn an_mcu_that_restarts_while_armed_ends_the_run_as_a_restart_not_a_disarm() {
    // PROTOCOL.md section 5 (6): after a reset the MCU's ticks start again at 0 and its
    // status has HANDSHAKE_DONE clear
    let (mut s, tick) = armed();
    read(&mut s, &[sensor(tick, ARMED, 0.0, 0)], at(tick));
    let out = read(&mut s, &[sensor(0, 0, 0.0, 0)], at(tick + 1));
    // a disarm goes out with the stop (the reset MCU is disarmed anyway)
    assert_eq!(flags_of(&out), vec![0]);
    let msg = assert_restart_stop(&s);
    assert!(
        msg.contains(&format!("from {tick} to 0")),
        "names the tick that went back: {msg}"
    );
    assert!(msg.contains("0x0000"), "{msg}");
    assert!(!msg.contains("  "), "one sentence: {msg}");
    // the next sensor shows ARMED clear: the disarm is confirmed and the session is done
    read(&mut s, &[sensor(1, 0, 0.0, 0)], at(tick + 2));
    assert_eq!(s.phase(), Phase::Stopped);
    assert!(s.stop_info().unwrap().disarm_confirmed);
    let ev = s.take_events();
    assert_eq!(events_with(&ev, "restarted").len(), 1, "{ev:?}");
    assert!(events_with(&ev, "disarmed on its own").is_empty(), "{ev:?}");
}

#[test]
fn an_mcu_that_restarts_while_the_host_calibrates_is_reported_at_once() {
    let (mut s, _) = connected(HostOptions::default(), false);
    s.begin(MS);
    // into the window
    for k in 1..=20 {
        let st = if k == 1 {
            BASE
        } else {
            BASE | status::CALIBRATING
        };
        read(&mut s, &[sensor(k, st, 0.0, 0)], at(k));
    }
    assert_eq!(s.phase(), Phase::Calibrating);
    // the restarted MCU opens its own boot window, without the handshake
    read(&mut s, &[sensor(0, status::CALIBRATING, 0.0, 0)], at(21));
    let msg = assert_restart_stop(&s);
    assert!(msg.contains("from 20 to 0"), "{msg}");
}

#[test]
fn a_restart_that_lands_on_a_later_tick_is_still_a_restart() {
    // a reset MCU whose first tick happens to be newer than the host's newest (a short
    // session): the handshake bit alone says it, with no tick to name
    let (mut s, _) = connected(HostOptions::default(), false);
    read(&mut s, &[sensor(1, BASE, 0.0, 0)], at(1));
    assert_eq!(s.phase(), Phase::Connected);
    read(&mut s, &[sensor(5, 0, 0.0, 0)], at(5));
    let msg = assert_restart_stop(&s);
    assert!(!msg.contains("went back"), "{msg}");
}

#[test]
fn a_hello_the_mcu_could_not_accept_is_named_as_such() {
    // PROTOCOL.md section 5 (2): a mismatched Hello clears HANDSHAKE_DONE and raises
    // HandshakeMismatch; the MCU did not restart
    let (mut s, tick) = armed();
    let faults = FaultCode::HandshakeMismatch.bit();
    read(&mut s, &[sensor_with(tick, 0, 11_100, faults)], at(tick));
    let info = s.stop_info().unwrap().clone();
    assert_eq!(info.reason, StopReason::Fault);
    assert!(info.message.contains("handshake"), "{}", info.message);
    assert!(!info.message.contains("restarted"), "{}", info.message);
    assert!(
        !info.message.contains("  "),
        "one sentence: {}",
        info.message
    );
}

#[test]
fn sensors_before_the_handshake_and_while_stopping_are_not_a_restart() {
    // before the HelloAck the MCU streams without HANDSHAKE_DONE: nothing is wrong
    let mut s = session(HostOptions::default());
    s.start(0);
    read(&mut s, &[sensor(7, 0, 0.0, 0)], MS);
    assert!(s.stop_info().is_none());
    // a stop asked for, then the MCU resets while the host waits for the disarm: the stop
    // keeps its own reason
    let (mut s, tick) = armed();
    s.request_stop(StopReason::Sigint, "interrupted", at(tick));
    read(&mut s, &[sensor(0, 0, 0.0, 0)], at(tick));
    assert_eq!(s.stop_info().unwrap().reason, StopReason::Sigint);
}

// ------------------------------------------------------------------ another host

/// The MCU's HelloAck to a Hello with `nonce` (PROTOCOL.md section 5: it echoes the nonce).
fn ack_to(nonce: u32) -> Message {
    let Message::HelloAck(mut a) = ack(1000, false) else {
        unreachable!()
    };
    a.nonce = nonce;
    Message::HelloAck(a)
}

#[test]
fn a_helloack_to_another_hosts_nonce_while_armed_stops_the_run_and_sends_nothing_more() {
    // on a shared CAN bus a second host's Hello reaches the same MCU, and its HelloAck
    // reaches this host too: the robot would take commands from both. PROTOCOL.md section 9:
    // the MCU disarms itself at a Hello (or its failsafe holds the robot for the new host),
    // and a Command that only stops ends such a hold: this host must go quiet, not disarm
    let (mut s, tick) = armed();
    let ours = HostOptions::default().nonce;
    let out = read(&mut s, &[ack_to(ours ^ 0x5555)], at(tick));
    assert!(flags_of(&out).is_empty(), "{out:?}");
    assert_eq!(s.phase(), Phase::Stopped);
    // the sensors that follow (the other host's session) get no answer, and neither does
    // silence
    let out = read(&mut s, &[sensor(tick, ARMED, 0.0, 0)], at(tick + 1));
    assert!(flags_of(&out).is_empty(), "{out:?}");
    let mut out = Vec::new();
    s.poll(at(tick + 500), &mut out);
    assert!(out.is_empty(), "{out:?}");
    let info = s.stop_info().unwrap().clone();
    assert_eq!(info.reason, StopReason::LinkLost);
    assert!(info.message.contains("another host"), "{}", info.message);
    assert!(
        !info.message.contains("  "),
        "one sentence: {}",
        info.message
    );
    assert!(
        info.message.contains(&format!("0x{:04x}", ours ^ 0x5555)),
        "{}",
        info.message
    );
    assert!(!info.left_held);
}

#[test]
fn a_repeated_helloack_to_this_hosts_own_nonce_is_not_another_host() {
    // the answer to one of this host's own hello retries, arriving late
    let (mut s, tick) = armed();
    let ours = HostOptions::default().nonce;
    read(&mut s, &[ack_to(ours)], at(tick));
    assert!(s.stop_info().is_none());
    read(&mut s, &[sensor(tick, ARMED, 0.0, 0)], at(tick));
    assert_eq!(s.phase(), Phase::Armed);
}

#[test]
fn another_host_connecting_to_a_held_robot_leaves_the_hold_to_it() {
    // before this host has the motors: no disarm, which would drop the held robot
    let (mut s, _) = held(HostOptions::default());
    let ours = HostOptions::default().nonce;
    let out = read(&mut s, &[ack_to(ours + 1)], held_at(9));
    assert!(flags_of(&out).is_empty(), "{out:?}");
    let info = s.stop_info().unwrap().clone();
    assert_eq!(info.reason, StopReason::LinkLost);
    assert!(info.left_held, "{}", info.message);
}
