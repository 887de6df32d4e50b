//! The host session's option checks, stop reasons, caller notes, link counters, live-view
//! figures and message forms. Expected values come from the doc comments of `HostOptions`,
//! `StopReason`, `notes`, `Snapshot` and `LinkStats`, from PROTOCOL.md (field names, the fault
//! table's sentences through `FaultCode::description`) and from what each script sent.

mod common;

use std::collections::BTreeMap;

use common::{ack, sensor, serial, MS};
use ismc_host::{
    describe_mcu_faults, message_json, notes, HostOptions, HostSession, Phase, StopReason,
};
use ismc_proto::{status, Command, FaultCode, Heartbeat, Message};
use ismc_sim::Scenario;
use serde_json::json;

fn session() -> HostSession {
    HostSession::new(
        &Scenario::default(),
        HostOptions::default(),
        None,
        &BTreeMap::new(),
        0,
    )
    .unwrap()
}

fn refused(opts: HostOptions, name: &str) {
    let e = opts.validate().expect_err(name);
    assert!(e.starts_with(name), "{name}: {e}");
}

#[test]
fn each_positive_option_refuses_zero_negative_and_non_finite_values_by_name() {
    assert_eq!(HostOptions::default().validate(), Ok(()));
    type Set = fn(&mut HostOptions, f64);
    let options: [(&str, Set); 8] = [
        ("arm_limit_rad", |o, v| o.arm_limit_rad = v),
        ("calibration_max_rate_std_rad_s", |o, v| {
            o.calibration_max_rate_std_rad_s = v
        }),
        ("lockstep_resend_s", |o, v| o.lockstep_resend_s = v),
        ("lockstep_timeout_s", |o, v| o.lockstep_timeout_s = v),
        ("stop_timeout_s", |o, v| o.stop_timeout_s = v),
        ("hello_retry_s", |o, v| o.hello_retry_s = v),
        ("hello_timeout_s", |o, v| o.hello_timeout_s = v),
        ("flush_every_s", |o, v| o.flush_every_s = v),
    ];
    for (name, set) in options {
        for bad in [0.0, -0.0, -1e-9, -1.0, f64::NAN, f64::INFINITY] {
            let mut o = HostOptions::default();
            set(&mut o, bad);
            refused(o, name);
        }
        let mut o = HostOptions::default();
        set(&mut o, 1e-9); // "a finite number > 0": the smallest ones are fine
        assert_eq!(o.validate(), Ok(()), "{name}");
    }
}

#[test]
fn the_count_and_voltage_options_keep_to_their_ranges() {
    let with = |f: fn(&mut HostOptions)| {
        let mut o = HostOptions::default();
        f(&mut o);
        o
    };
    // calibration_max_encoder_counts >= 0
    refused(
        with(|o| o.calibration_max_encoder_counts = -1),
        "calibration_max_encoder_counts",
    );
    assert_eq!(
        with(|o| o.calibration_max_encoder_counts = 0).validate(),
        Ok(())
    );
    // link_timeout_ticks >= 1
    refused(with(|o| o.link_timeout_ticks = 0), "link_timeout_ticks");
    assert_eq!(with(|o| o.link_timeout_ticks = 1).validate(), Ok(()));
    // low_battery_v finite and >= 0 (0 = 85 % of the nominal battery)
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        refused(
            HostOptions {
                low_battery_v: bad,
                ..HostOptions::default()
            },
            "low_battery_v",
        );
    }
    assert_eq!(with(|o| o.low_battery_v = 0.0).validate(), Ok(()));
    // the nonce is 16 bits and not 0
    for bad in [0, 0x1_0000, 0x1_0001, u32::MAX] {
        refused(
            HostOptions {
                nonce: bad,
                ..HostOptions::default()
            },
            "nonce",
        );
    }
    for ok in [1, 0xFFFF] {
        let o = HostOptions {
            nonce: ok,
            ..HostOptions::default()
        };
        assert_eq!(o.validate(), Ok(()), "nonce {ok}");
    }
}

#[test]
fn a_caller_may_request_the_exits_it_sees_and_not_the_hosts_own_conclusions() {
    // a caller ends a run at its end, on Ctrl-C or SIGTERM, on an exception, or when its link
    // fails; failsafe, faults and refusals are the session's findings, never requested
    let requestable = ["end", "sigint", "sigterm", "exception", "link_lost"];
    for r in StopReason::ALL {
        let got = StopReason::requested(r.name());
        if requestable.contains(&r.name()) {
            assert_eq!(got, Some(r), "{}", r.name());
        } else {
            assert_eq!(got, None, "{}", r.name());
        }
    }
    assert_eq!(StopReason::requested("END"), None);
    assert_eq!(StopReason::requested(""), None);
}

#[test]
fn the_notes_are_distinct_bits() {
    let all = [notes::EVENTS, notes::MESSAGES, notes::DONE, notes::GAINS];
    for (i, a) in all.iter().enumerate() {
        assert_eq!(a.count_ones(), 1, "note {i}");
        for b in &all[i + 1..] {
            assert_eq!(a & b, 0);
        }
    }
}

#[test]
fn each_note_is_raised_by_what_it_names_and_cleared_by_taking_it() {
    let mut s = session();
    assert_eq!(s.notes(), 0);
    // a caller's event: EVENTS, with its level clamped to 1..=5
    s.note(9, "gamepad lost", MS);
    s.note(0, "idle", MS);
    assert_eq!(s.notes(), notes::EVENTS);
    assert_eq!(
        s.take_events(),
        vec![(5, "gamepad lost".to_string()), (1, "idle".to_string())]
    );
    assert_eq!(s.notes(), 0);
    // a message other than a sensor: MESSAGES
    let mut out = Vec::new();
    s.start(0);
    s.handle(&[ack(1000, false)], MS, 0, &mut out);
    s.take_events();
    // the HelloAck is one of them: taken here
    assert_ne!(s.notes() & notes::MESSAGES, 0);
    assert_eq!(s.take_messages().len(), 1);
    assert_eq!(s.notes() & notes::MESSAGES, 0);
    let hb = Message::Heartbeat(Heartbeat {
        tick: 7,
        uptime_ms: 7,
    });
    s.handle(&[hb], 2 * MS, MS, &mut out);
    assert_ne!(s.notes() & notes::MESSAGES, 0);
    assert_eq!(s.notes() & notes::DONE, 0);
    let m = s.take_messages();
    assert_eq!(m.len(), 1, "{m:?}");
    let j: serde_json::Value = serde_json::from_str(&m[0]).unwrap();
    assert_eq!(
        (j["type"].as_str(), j["tick"].as_u64()),
        (Some("heartbeat"), Some(7))
    );
    assert_eq!(s.notes() & notes::MESSAGES, 0);
    // a stopped session: DONE
    s.request_stop(StopReason::End, "done", 3 * MS);
    let mut t = 3 * MS;
    while s.phase() != Phase::Stopped {
        t += MS;
        s.poll(t, &mut out);
        assert!(t < 2_000 * MS, "the stop never finished");
    }
    assert_ne!(s.notes() & notes::DONE, 0);
    // a refused gain update: GAINS
    s.refuse_gains("k=1", "test", "no", t);
    assert_ne!(s.notes() & notes::GAINS, 0);
    assert_eq!(s.take_gain_results().len(), 1);
    assert_eq!(s.notes() & notes::GAINS, 0);
}

#[test]
fn the_link_counters_count_each_kind_of_damage_and_the_live_view_adds_them_up() {
    let mut s = session();
    let mut tx = Vec::new();
    s.start(0);
    let mut rx = serial(&ack(1000, false), 0);
    let st = status::HANDSHAKE_DONE;
    // two good sensor frames (ticks 1 and 4: two ticks missed between them)
    rx.extend(serial(&sensor(1, st, 0.0, 0), 1));
    rx.extend(serial(&sensor(4, st, 0.0, 0), 2));
    // one with a bit flipped: a CRC error
    let mut crc = serial(&sensor(5, st, 0.0, 0), 3);
    crc[6] ^= 0x01;
    rx.extend(crc);
    // three bytes that are no COBS frame: a framing error (a code byte past the end)
    rx.extend([0x05, 0x11, 0x00]);
    // an intact frame of an unknown type 0x7F: a payload error
    let mut buf = [0u8; ismc_proto::MAX_FRAME_LEN];
    let n = ismc_proto::encode_payload_frame(&[0x7F, 1, 2, 3], 4, &mut buf).unwrap();
    rx.extend(&buf[..n]);
    // more bytes than any frame holds before a delimiter: an overrun
    rx.extend(std::iter::repeat_n(0x22, ismc_proto::MAX_FRAME_LEN + 10));
    rx.push(0);
    s.feed_serial(&rx, 2 * MS, 0, &mut tx);
    s.add_can_rejected(3);
    let st = s.stats();
    assert_eq!(st.frames_ok, 3, "{st:?}");
    assert_eq!(st.crc_errors, 1, "{st:?}");
    assert_eq!(st.framing_errors, 1, "{st:?}");
    assert_eq!(st.payload_errors, 1, "{st:?}");
    assert_eq!(st.overruns, 1, "{st:?}");
    assert_eq!(st.can_rejected, 3, "{st:?}");
    assert_eq!(st.missed_ticks, 2, "{st:?}");
    // "decoder errors plus missed ticks"
    let snap = s.snapshot();
    assert_eq!(snap.link_errors, 1 + 1 + 1 + 3 + 2);
    assert_eq!(snap.tick, 4);
    assert!((snap.battery_v - 11.1).abs() < 1e-12, "{}", snap.battery_v);
    assert_eq!(snap.status, status::HANDSHAKE_DONE);
}

#[test]
fn describe_mcu_faults_gives_each_set_bits_sentence_in_table_order() {
    assert_eq!(describe_mcu_faults(0), "");
    let (a, b) = (FaultCode::WatchdogExpired, FaultCode::LowBattery);
    assert_eq!(describe_mcu_faults(a.bit()), a.description());
    let both = format!("{} {}", a.description(), b.description());
    assert_eq!(describe_mcu_faults(a.bit() | b.bit()), both);
    assert_eq!(describe_mcu_faults(b.bit() | a.bit()), both);
    // every bit at once: every sentence once
    let all: u16 = FaultCode::ALL.iter().map(|c| c.bit()).fold(0, |x, y| x | y);
    let text = describe_mcu_faults(all);
    for c in FaultCode::ALL {
        assert_eq!(text.matches(c.description()).count(), 1, "{c:?}");
    }
}

#[test]
fn a_message_in_json_has_the_protocols_field_names() {
    let s = sensor(42, status::ARMED, 0.5, -7);
    assert_eq!(
        message_json(&s),
        json!({"type": "sensor", "tick": 42, "timestamp_us": 42_000, "encoders": [-7, -7],
            "gyro": [0.0, 0.5, 0.0], "accel": [0.0, 0.0, 9.81f32], "battery_mv": 11_100,
            "status": status::ARMED, "faults": 0, "cmd_age": 255, "refused_cmds": 0})
    );
    let c = Message::Command(Command {
        tick: 9,
        duty_left: 16384,
        duty_right: -32767,
        flags: 1,
    });
    // duty is i16 / 32767 (PROTOCOL.md)
    let j = message_json(&c);
    assert_eq!(j["type"], "command");
    assert_eq!(j["flags"], 1);
    let d = j["duty"].as_array().unwrap();
    assert!(
        (d[0].as_f64().unwrap() - 16384.0 / 32767.0).abs() < 1e-6,
        "{j}"
    );
    assert!((d[1].as_f64().unwrap() + 1.0).abs() < 1e-6, "{j}");
}
