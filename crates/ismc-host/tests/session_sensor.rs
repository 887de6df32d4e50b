//! What the host session does with each message from the MCU, driven by a scripted MCU: the
//! sensor tick gaps, late and stale sensors, the sensor rate, the live stream of rows, the
//! battery voltage the duty is computed for, the MCU's Fault, ParamValue, HelloAck and Describe
//! messages, and the numbering of live gain updates.
//!
//! Expected values come from the contract (the doc comments of `HostSession`, `HostOptions`
//! and `LinkStats`, `firmware-bridge/PROTOCOL.md` for the Sensor fields and scales, the
//! ParamValue statuses and the FaultCode sentences) and from the values the script chose
//! (arrival times, ticks, battery millivolts), with the closed forms written out next to each.

mod common;

use common::{ack, session, session_of, MS};
use ismc_host::{GainUpdate, HostOptions, HostSession, Phase};
use ismc_proto::{
    status, Describe, Fault, FaultCode, Message, ParamId, ParamStatus, ParamValue, Sensor,
};
use ismc_sim::Scenario;
use serde_json::Value;

const BASE: u16 = status::HANDSHAKE_DONE;
const ARMED: u16 = status::HANDSHAKE_DONE | status::ARMED;
/// What the MCU reports while its balance failsafe holds the robot up (PROTOCOL.md section 9).
const HOLDING: u16 =
    status::HANDSHAKE_DONE | status::ARMED | status::FAILSAFE_ACTIVE | status::FALLBACK_BALANCING;

/// A still robot's sensor of `tick` (its MCU clock at `tick` ms), status `st`, pitch rate
/// `gyro_y` [rad/s], both encoders at 0, battery `battery_mv` [mV].
fn raw(tick: u32, st: u16, gyro_y: f32, battery_mv: u16) -> Sensor {
    Sensor {
        tick,
        timestamp_us: tick.wrapping_mul(1000),
        enc_left: 0,
        enc_right: 0,
        gyro: [0.0, gyro_y, 0.0],
        accel: [0.0, 0.0, 9.81],
        battery_mv,
        status: st,
        faults: 0,
        cmd_age: 255,
        refused_cmds: 0,
    }
}

fn sensor(tick: u32, st: u16) -> Message {
    Message::Sensor(raw(tick, st, 0.0, 11_100))
}

/// Handshake with a 1 kHz MCU (the default scenario's rate) at 1 ms; `begin` not called.
fn connect(s: &mut HostSession, lockstep: bool) {
    let mut out = Vec::new();
    s.start(0);
    s.handle(&[ack(1000, lockstep)], MS, 0, &mut out);
    assert_eq!(s.phase(), Phase::Connected);
}

fn commands(out: &[Message]) -> Vec<ismc_proto::Command> {
    out.iter()
        .filter_map(|m| match m {
            Message::Command(c) => Some(*c),
            _ => None,
        })
        .collect()
}

/// One read of `msgs` at `rx_ns`; returns the Commands the session answered with.
fn read(s: &mut HostSession, msgs: &[Message], rx_ns: u64) -> Vec<ismc_proto::Command> {
    let mut out = Vec::new();
    s.handle(msgs, rx_ns, rx_ns, &mut out);
    commands(&out)
}

/// A session through a still calibration window of 100 samples and armed; returns it with the
/// next tick (its sensor is due at `tick + 1` ms).
fn armed(sc: &Scenario) -> (HostSession, u32) {
    let mut s = session_of(sc, HostOptions::default());
    connect(&mut s, false);
    s.begin(MS);
    let at = |k: u32| u64::from(k + 1) * MS;
    read(&mut s, &[sensor(1, BASE)], at(1));
    for k in 2..102 {
        read(&mut s, &[sensor(k, BASE | status::CALIBRATING)], at(k));
    }
    read(&mut s, &[sensor(102, BASE)], at(102));
    assert_eq!(s.phase(), Phase::Arming);
    read(&mut s, &[sensor(103, ARMED)], at(103));
    assert_eq!(s.phase(), Phase::Armed);
    (s, 104)
}

// ---------------------------------------------------------------------- sensor ticks

#[test]
fn only_the_newest_sensor_of_a_read_is_answered() {
    // after a stall the caller hands over several sensors at once: one answer, to the newest
    // (HostOptions::stale_after_ticks), whose tick is the freshness the MCU checks
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    let cmds = read(
        &mut s,
        &[sensor(1, BASE), sensor(2, BASE), sensor(3, BASE)],
        4 * MS,
    );
    assert_eq!(cmds.len(), 1, "{cmds:?}");
    assert_eq!(cmds[0].tick, 3);
    assert_eq!(s.stats().sensors, 3, "all three are counted");
}

#[test]
fn a_repeated_or_reordered_tick_is_no_gap_and_the_counter_wraps() {
    // LinkStats::missed_ticks: ticks never seen. 1, 2, 4 misses tick 3; tick 3 arriving late
    // after 4, and a repeated 4, add nothing
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    for (i, k) in [1u32, 2, 4, 3, 4, 4].into_iter().enumerate() {
        read(&mut s, &[sensor(k, BASE)], (2 + i as u64) * MS);
    }
    assert_eq!(s.stats().missed_ticks, 1);
    // the u32 tick wraps: MAX - 1, MAX, 0 is no gap, then 2 misses tick 1
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    for (i, k) in [u32::MAX - 1, u32::MAX, 0, 2].into_iter().enumerate() {
        read(&mut s, &[sensor(k, BASE)], (2 + i as u64) * MS);
    }
    assert_eq!(s.stats().missed_ticks, 1);
    assert_eq!(s.stats().sensors, 4);
}

#[test]
fn a_tick_older_than_the_newest_is_stepped_as_one_period_like_a_repeat() {
    // an older tick carries no new time of the MCU's: the loop steps it as it steps a repeated
    // tick (one period), not as a gap of the wrapped difference. Two sessions see the same
    // armed ticks at a steady pitch rate, then one gets tick 109 again after 110 (reordered),
    // the other 110 again (repeated), both with the same readings; then both get 111.
    let sc = Scenario::default();
    let rate = 0.05f32;
    let lean_after = |late: u32| {
        let (mut s, tick) = armed(&sc);
        s.set_capture(true);
        let at = |k: u32| u64::from(k + 1) * MS;
        for k in tick..=110 {
            read(
                &mut s,
                &[Message::Sensor(raw(k, ARMED, rate, 11_100))],
                at(k),
            );
        }
        read(
            &mut s,
            &[Message::Sensor(raw(late, ARMED, rate, 11_100))],
            at(111) - MS / 2,
        );
        read(
            &mut s,
            &[Message::Sensor(raw(111, ARMED, rate, 11_100))],
            at(111),
        );
        let rows = s.take_rows();
        let theta: Vec<f64> = rows.iter().map(|r| r.estimate[2]).collect();
        (theta, s.stats().missed_ticks)
    };
    let (reordered, missed_r) = lean_after(109);
    let (repeated, missed_p) = lean_after(110);
    assert_eq!(reordered.len(), repeated.len());
    let n = reordered.len();
    // the lean moves by about one period of the rate at the late tick, not by fifty
    let step = (reordered[n - 2] - reordered[n - 3]).abs();
    assert!(
        step < 3.0 * f64::from(rate) * 1e-3,
        "{step} rad in one sensor"
    );
    for (a, b) in reordered.iter().zip(&repeated) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    assert_eq!((missed_r, missed_p), (0, 0));
    // and the newest tick stays the reference: 1, 2, 4, 3, 5 misses tick 3 once (counted when
    // the gap opened), the late 3 and then 5 after 4 add nothing
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    for (i, k) in [1u32, 2, 4, 3, 5].into_iter().enumerate() {
        read(&mut s, &[sensor(k, BASE)], (2 + i as u64) * MS);
    }
    assert_eq!(s.stats().missed_ticks, 1);
}

/// One sensor every 20 ticks of a 1 kHz MCU (far enough apart that a late one never arrives
/// after the next), tick `k` due at `k + 1` ms; sensor `i` (from 1) arrives `late_us[i - 1]`
/// after its slot [us]. The earliest arrival (a punctual one) is the baseline. Returns the
/// numbers of the sensors answered.
fn late_run(s: &mut HostSession, late_us: &[u64]) -> Vec<usize> {
    let mut answered = Vec::new();
    for (i, late) in late_us.iter().enumerate() {
        let k = 1 + 20 * i as u32;
        let rx = (u64::from(k) + 1) * MS + late * 1000;
        if !read(s, &[sensor(k, BASE)], rx).is_empty() {
            answered.push(i + 1);
        }
    }
    answered
}

#[test]
fn a_tick_more_than_one_period_late_is_counted_late() {
    // LinkStats::late_ticks: "ticks that arrived more than one period late" (1 ms here):
    // on time, 0.5 ms and exactly 1 ms late are not; 1.5 ms and 3 ms late are
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    late_run(&mut s, &[0, 0, 0, 500, 0, 1000, 0, 1500, 0, 3000, 0]);
    assert_eq!(s.stats().late_ticks, 2);
}

#[test]
fn on_time_ticks_are_not_late() {
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    late_run(&mut s, &[0; 20]);
    assert_eq!(s.stats().late_ticks, 0);
}

#[test]
fn a_stale_sensor_is_not_answered_on_a_real_time_link() {
    // stale_after_ticks = 2 at 1 kHz: a sensor more than 2 ms later than the earliest
    // arrival is not answered; 1.5 ms late still is, and so is every punctual one
    let opts = HostOptions {
        stale_after_ticks: 2,
        ..HostOptions::default()
    };
    let mut s = session(opts);
    connect(&mut s, false);
    let answered = late_run(&mut s, &[0, 0, 1500, 0, 3000, 0, 2500, 0]);
    assert_eq!(answered, vec![1, 2, 3, 4, 6, 8]);
    assert_eq!(s.stats().sensors, 8, "a stale sensor still counts");
}

#[test]
fn without_the_stale_check_a_late_sensor_is_answered() {
    // stale_after_ticks = 0 (the default) is off: even 5 ms late is answered
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    let answered = late_run(&mut s, &[0, 0, 5000, 0, 1500]);
    assert_eq!(answered, vec![1, 2, 3, 4, 5]);
}

#[test]
fn the_stale_check_is_for_a_real_time_robot_only() {
    // a lock-step robot ticks on the host's commands: its arrival times say nothing
    let opts = HostOptions {
        stale_after_ticks: 2,
        ..HostOptions::default()
    };
    let mut s = session(opts);
    connect(&mut s, true);
    assert!(s.lockstep());
    let answered = late_run(&mut s, &[0, 0, 5000, 0, 10_000]);
    assert_eq!(answered, vec![1, 2, 3, 4, 5]);
    assert_eq!(s.stats().late_ticks, 0);
}

#[test]
fn the_sensor_rate_is_counted_over_one_second_windows() {
    // the session starts its window at 0 (its creation); sensors every 1 ms from 2 ms on.
    // Before a full second has passed there is no rate yet; at 1000 ms the window holds the
    // 999 sensors of 2..=1000 ms over 1 s (999 Hz), the next one the 1000 of 1001..=2000 ms
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    for k in 1..=998u32 {
        read(&mut s, &[sensor(k, BASE)], u64::from(k + 1) * MS);
    }
    assert_eq!(s.snapshot().rate_hz, 0.0, "no window closed yet");
    read(&mut s, &[sensor(999, BASE)], 1000 * MS);
    assert!(
        (s.snapshot().rate_hz - 999.0).abs() < 1e-9,
        "{}",
        s.snapshot().rate_hz
    );
    for k in 1000..=1998u32 {
        read(&mut s, &[sensor(k, BASE)], u64::from(k + 1) * MS);
    }
    assert!(
        (s.snapshot().rate_hz - 999.0).abs() < 1e-9,
        "not yet the next window"
    );
    read(&mut s, &[sensor(1999, BASE)], 2000 * MS);
    assert!(
        (s.snapshot().rate_hz - 1000.0).abs() < 1e-9,
        "{}",
        s.snapshot().rate_hz
    );
}

// ---------------------------------------------------------------------- the live stream

fn json(text: &str) -> Value {
    serde_json::from_str(text).unwrap()
}

#[test]
fn the_live_stream_has_a_sensor_and_a_control_row_per_tick_at_the_log_time() {
    // log time = receive time + epoch_offset_ns
    let offset = 1_700_000_000_000_000_000i64;
    let mut s = session(HostOptions {
        epoch_offset_ns: offset,
        ..HostOptions::default()
    });
    connect(&mut s, false);
    assert!(s.take_live().is_empty(), "off by default");
    read(&mut s, &[sensor(1, BASE)], 2 * MS);
    assert!(s.take_live().is_empty(), "nothing kept while off");
    s.set_live(true);
    read(&mut s, &[sensor(2, BASE)], 3 * MS);
    read(&mut s, &[sensor(3, BASE)], 4 * MS);
    let rows = s.take_live();
    assert_eq!(rows.len(), 4, "{rows:?}");
    for (i, (ch, t, text)) in rows.iter().enumerate() {
        let tick = 2 + i as u64 / 2;
        assert_eq!(*ch, (i % 2) as u8, "channel 0 /sensor, then 1 /control");
        assert_eq!(*t as i64, (tick + 1) as i64 * MS as i64 + offset);
        assert_eq!(json(text)["tick"], tick, "{text}");
    }
    assert_eq!(json(&rows[0].2)["battery_mv"], 11_100);
    assert_eq!(json(&rows[1].2)["phase"], "connected");
    assert!(s.take_live().is_empty(), "taken rows are gone");
    s.set_live(false);
    read(&mut s, &[sensor(4, BASE)], 5 * MS);
    assert!(s.take_live().is_empty());
}

#[test]
fn the_live_stream_keeps_the_newest_ten_thousand_rows() {
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    s.set_live(true);
    // 5003 ticks make 10 006 rows: the oldest 6 (ticks 1..=3) are dropped
    for k in 1..=5003u32 {
        read(&mut s, &[sensor(k, BASE)], u64::from(k + 1) * MS);
    }
    let rows = s.take_live();
    assert_eq!(rows.len(), 10_000);
    assert_eq!(rows[0].0, 0);
    assert_eq!(json(&rows[0].2)["tick"], 4);
    assert_eq!(rows[9_999].0, 1);
    assert_eq!(json(&rows[9_999].2)["tick"], 5003);
}

// ---------------------------------------------------------------------- the estimator input

#[test]
fn the_duty_is_computed_for_the_measured_battery_voltage() {
    // battery_mv = 12 000 mV is 12.000 V (PROTOCOL.md: Sensor.battery_mv in mV). With the
    // encoders still the wheel speed is 0 (no back-EMF term), the yaw loop off and the
    // default drive compensating the battery: each wheel's duty is
    // R / (k_t N eta) * u / 2 / 12.0 V plus the deadband duty in the direction of u
    let sc = Scenario::default();
    assert!(sc.drive.battery_compensation && !sc.yaw.enabled);
    let m = &sc.drive.motor;
    let volts_per_nm =
        m.resistance_ohm / (m.torque_constant_nm_per_a * m.gear_ratio * m.gear_efficiency);
    let (mut s, tick) = armed(&sc);
    s.set_capture(true);
    for k in tick..tick + 20 {
        let msg = Message::Sensor(raw(k, ARMED, 0.05, 12_000));
        read(&mut s, &[msg], u64::from(k + 1) * MS);
    }
    assert_eq!(s.phase(), Phase::Armed);
    let rows = s.take_rows();
    assert_eq!(rows.len(), 20);
    for r in &rows {
        assert!(
            r.u_nm.abs() > 1e-4,
            "a lean rate gives a torque: {}",
            r.u_nm
        );
        let d = volts_per_nm * r.u_nm / 2.0 / 12.0 + sc.drive.deadband_duty * r.u_nm.signum();
        assert!(d.abs() < sc.drive.duty_max, "unclamped: {d}");
        for w in r.duty_cmd {
            assert!(
                (w - d).abs() < 1e-9,
                "tick {}: duty {w}, expected {d}",
                r.tick
            );
        }
    }
}

// ---------------------------------------------------------------------- other MCU messages

#[test]
fn an_mcu_fault_message_is_an_error_event_naming_the_fault_and_its_tick() {
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    s.take_events();
    s.take_messages(); // the HelloAck
    let f = Message::Fault(Fault {
        code: FaultCode::TiltLimit,
        tick: 100_500,
    });
    read(&mut s, &[f], 2 * MS);
    let ev = s.take_events();
    assert_eq!(ev.len(), 1, "{ev:?}");
    assert_eq!(ev[0].0, ismc_host::level::ERROR);
    assert!(ev[0].1.contains("tick 100500"), "{}", ev[0].1);
    // PROTOCOL.md's FaultCode table, code 2
    assert!(
        ev[0].1.contains(
            "Tilt limit exceeded: the robot leaned past the configured limit and was disarmed."
        ),
        "{}",
        ev[0].1
    );
    let msgs = s.take_messages();
    assert_eq!(msgs.len(), 1);
    assert_eq!(json(&msgs[0])["type"], "fault");
    assert_eq!(json(&msgs[0])["code"], 2);
}

#[test]
fn a_heartbeat_is_handed_on_without_an_event() {
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    s.take_events();
    s.take_messages(); // the HelloAck
    let hb = Message::Heartbeat(ismc_proto::Heartbeat {
        tick: 7,
        uptime_ms: 99,
    });
    read(&mut s, &[hb], 2 * MS);
    assert!(s.take_events().is_empty());
    let msgs = s.take_messages();
    assert_eq!(msgs.len(), 1);
    assert_eq!(json(&msgs[0])["uptime_ms"], 99);
}

#[test]
fn a_second_hello_ack_does_not_restart_the_session() {
    // the answer to a hello retry can arrive after the session went on: it changes nothing
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    s.begin(MS);
    assert_eq!(s.phase(), Phase::ClearingFaults);
    s.take_events();
    read(&mut s, &[ack(500, false)], 2 * MS);
    assert_eq!(s.phase(), Phase::ClearingFaults);
    assert_eq!(s.tick_rate_hz(), 1000);
    assert!(s.take_events().is_empty());
}

fn param(id: u8, st: ParamStatus, value: u32) -> Message {
    Message::ParamValue(ParamValue {
        id,
        status: st,
        value,
    })
}

#[test]
fn the_tick_rate_follows_an_ok_tick_rate_param_value_only() {
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    assert_eq!(s.tick_rate_hz(), 1000, "from the HelloAck");
    let tick_rate = ParamId::TickRateHz as u8;
    // an unknown id is answered with value 0 (PROTOCOL.md): not a rate
    read(
        &mut s,
        &[param(tick_rate, ParamStatus::UnknownId, 0)],
        2 * MS,
    );
    assert_eq!(s.tick_rate_hz(), 1000);
    // another parameter's value is not the tick rate
    let watchdog = ParamId::WatchdogTicks as u8;
    read(&mut s, &[param(watchdog, ParamStatus::Ok, 50)], 3 * MS);
    assert_eq!(s.tick_rate_hz(), 1000);
    read(&mut s, &[param(tick_rate, ParamStatus::Ok, 500)], 4 * MS);
    assert_eq!(s.tick_rate_hz(), 500);
    // and the start check then refuses the 1 kHz scenario against the 500 Hz MCU
    s.begin(5 * MS);
    let info = s.stop_info().expect("refused");
    assert!(info.message.contains("500 Hz"), "{}", info.message);
}

/// A session connected to a robot the MCU's balance failsafe holds, taking over.
fn taking_over() -> HostSession {
    let mut s = session(HostOptions::default());
    let mut out = Vec::new();
    s.start(0);
    s.handle(
        &[
            ack(1000, false),
            Message::Sensor(raw(7, HOLDING, 0.0, 11_100)),
        ],
        MS,
        0,
        &mut out,
    );
    s.begin(MS);
    assert_eq!(s.phase(), Phase::TakingOver);
    s
}

#[test]
fn a_takeover_takes_the_mcu_gyro_bias_from_its_param_value() {
    let bias = ParamId::GyroBiasRadS as u8;
    let mut s = taking_over();
    // an MCU that does not know the parameter, and another parameter's f32 value: no bias
    // (all within a period of the last sensor, at 1 ms: the link is not lost meanwhile)
    read(
        &mut s,
        &[param(bias, ParamStatus::UnknownId, 0)],
        MS + 100_000,
    );
    let tilt = ParamId::TiltLimitRad as u8;
    read(
        &mut s,
        &[param(tilt, ParamStatus::Ok, 0.75f32.to_bits())],
        MS + 200_000,
    );
    assert_eq!(s.gyro_bias(), None);
    assert_eq!(
        s.tick_rate_hz(),
        1000,
        "no value is taken for the tick rate"
    );
    s.take_events();
    read(
        &mut s,
        &[param(bias, ParamStatus::Ok, 0.0125f32.to_bits())],
        MS + 300_000,
    );
    assert_eq!(s.gyro_bias(), Some(f64::from(0.0125f32)));
    let ev = s.take_events();
    assert!(ev.iter().any(|(_, e)| e.contains("warming")), "{ev:?}");
}

#[test]
fn a_gyro_bias_param_value_outside_a_takeover_is_not_the_bias() {
    // the host's bias comes from its own calibration window; a `twmr robot params` read of
    // the MCU's bias does not set it
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    let bias = ParamId::GyroBiasRadS as u8;
    read(
        &mut s,
        &[param(bias, ParamStatus::Ok, 0.0125f32.to_bits())],
        2 * MS,
    );
    assert_eq!(s.gyro_bias(), None);
    assert_eq!(s.tick_rate_hz(), 1000);
}

fn describe() -> Describe {
    Describe {
        counts_per_wheel_rev: [1920.0, 1920.0],
        gear_ratio: 30.0,
        encoder_sign: [1, 1],
        pitch_axis: 1,
        pitch_sign: 1,
    }
}

#[test]
fn a_repeated_describe_is_taken_once() {
    // the answer to a resent DescribeGet: the first description stands, one event for it
    let mut s = session(HostOptions::default());
    connect(&mut s, false);
    s.take_events();
    s.take_messages(); // the HelloAck
    let first = describe();
    let second = Describe {
        gear_ratio: 50.0,
        ..first
    };
    read(&mut s, &[Message::Describe(first)], 2 * MS);
    read(&mut s, &[Message::Describe(second)], 3 * MS);
    assert_eq!(s.description(), Some(&first));
    assert_eq!(s.take_events().len(), 1);
    assert_eq!(s.take_messages().len(), 2, "both are handed on");
}

// ---------------------------------------------------------------------- live gains

#[test]
fn rho0_may_go_up_to_the_drive_stall_torque() {
    // 2 (duty_max - deadband_duty) V_nominal / (R / (k_t N eta)), here on a 7.4 V battery
    let mut sc = Scenario::default();
    sc.drive.nominal_battery_v = 7.4;
    let d = &sc.drive;
    let m = &d.motor;
    let volts_per_nm =
        m.resistance_ohm / (m.torque_constant_nm_per_a * m.gear_ratio * m.gear_efficiency);
    let stall = 2.0 * (d.duty_max - d.deadband_duty) * 7.4 / volts_per_nm;
    let s = session_of(&sc, HostOptions::default());
    assert!(
        (s.rho0_max_nm() - stall).abs() < 1e-12 * stall,
        "{}",
        s.rho0_max_nm()
    );
}

#[test]
fn live_gain_updates_are_numbered_in_order_staged_or_refused() {
    let (mut s, tick) = armed(&Scenario::default());
    s.set_live(true);
    let t = u64::from(tick) * MS;
    // a refusal the caller made (an unstable k): number 1, logged and handed back
    assert_eq!(s.refuse_gains("{\"k\":1}", "alice", "unstable", t), 1);
    let ok = GainUpdate {
        eps: Some(0.02),
        ..Default::default()
    };
    assert_eq!(s.stage_gains(&ok, "{}", "bob", t), Ok(2));
    // one at a time: the next is refused with the next number
    let (id, why) = s.stage_gains(&ok, "{}", "bob", t).unwrap_err();
    assert_eq!(id, 3);
    assert!(why.contains("update 2 is still waiting"), "{why}");
    assert_eq!(s.refuse_gains("{}", "carol", "bad request", t), 4);
    let res = s.take_gain_results();
    let ids: Vec<(u64, bool)> = res.iter().map(|r| (r.id, r.applied)).collect();
    assert_eq!(ids, vec![(1, false), (3, false), (4, false)]);
    assert_eq!(res[0].reason, "unstable");
    let ev = s.take_events();
    assert!(
        ev.iter().any(|(l, e)| *l == ismc_host::level::WARNING
            && e.contains("gain update 1 from alice")
            && e.contains("unstable")),
        "{ev:?}"
    );
    // the refusals are on the live stream's /gains channel
    let gains: Vec<Value> = s
        .take_live()
        .into_iter()
        .filter(|r| r.0 == 3)
        .map(|r| json(&r.2))
        .collect();
    let ids: Vec<Option<u64>> = gains.iter().map(|g| g["id"].as_u64()).collect();
    assert_eq!(ids, vec![Some(1), Some(3), Some(4)]);
    assert!(gains.iter().all(|g| g["status"] == "refused"));
    // the staged one applies at the next tick and keeps its number
    read(
        &mut s,
        &[Message::Sensor(raw(tick, ARMED, 0.0, 11_100))],
        t + MS,
    );
    let res = s.take_gain_results();
    assert_eq!(res.len(), 1);
    assert_eq!(
        (res[0].id, res[0].applied, res[0].tick),
        (2, true, Some(tick))
    );
    assert_eq!(s.gains().eps, 0.02);
}
