//! The start check of the MCU's self-description, driven by a scripted MCU (PROTOCOL.md section
//! 3, "Describe"): the session asks right after the HelloAck, waits for the answer before it
//! checks, and refuses an MCU that announces DESCRIBE and never answers. Expected values are
//! the scenario's own estimator numbers (the robot file's).

use std::collections::BTreeMap;

use ismc_host::{
    HostOptions, HostSession, Phase, StopReason, DESCRIBE_RESEND_S, DESCRIBE_TIMEOUT_S,
};
use ismc_proto::{
    caps, encode_payload_frame, Describe, HelloAck, Message, PROTOCOL_VERSION, SCHEMA_HASH,
};
use ismc_sim::Scenario;

const MS: u64 = 1_000_000;

fn connected(capabilities: u32) -> (HostSession, Vec<Message>) {
    let sc = Scenario::default();
    // a scripted MCU that sends no sensors: the link-loss check must not end the wait first
    let opts = HostOptions {
        link_timeout_ticks: 10_000,
        ..HostOptions::default()
    };
    let mut s = HostSession::new(&sc, opts, None, &BTreeMap::new(), 0).unwrap();
    let mut out = Vec::new();
    s.start(0);
    let ack = Message::HelloAck(HelloAck {
        protocol_version: PROTOCOL_VERSION,
        schema_hash: SCHEMA_HASH,
        tick_rate_hz: 1000,
        capabilities,
        nonce: 0x1234,
    });
    s.handle(&[ack], MS, 0, &mut out);
    assert_eq!(s.phase(), Phase::Connected);
    (s, out)
}

fn robot_files(sc: &Scenario) -> Describe {
    let e = &sc.estimator;
    let sign = |x: f64| if x < 0.0 { -1 } else { 1 };
    Describe {
        counts_per_wheel_rev: [(e.encoder_counts_per_rev * e.gear_ratio) as f32; 2],
        gear_ratio: e.gear_ratio as f32,
        encoder_sign: [sign(e.encoder_sign[0]), sign(e.encoder_sign[1])],
        pitch_axis: 1,
        pitch_sign: sign(e.gyro_sign),
    }
}

#[test]
fn the_session_asks_and_waits_for_the_answer_before_its_checks() {
    let (mut s, out) = connected(caps::DESCRIBE);
    assert!(out.iter().any(|m| matches!(m, Message::DescribeGet(_))));
    s.begin(2 * MS);
    // nothing checked yet: still connected, no refusal
    assert_eq!(s.phase(), Phase::Connected);
    let mut out = Vec::new();
    let d = robot_files(&Scenario::default());
    s.handle(&[Message::Describe(d)], 3 * MS, 2 * MS, &mut out);
    assert_eq!(s.description(), Some(&d));
    assert_eq!(s.phase(), Phase::ClearingFaults);
}

#[test]
fn a_lost_describe_get_is_asked_again_until_the_answer_arrives() {
    let (mut s, _) = connected(caps::DESCRIBE);
    let asks = |out: &[Message]| {
        out.iter()
            .filter(|m| matches!(m, Message::DescribeGet(_)))
            .count()
    };
    let at = |f: f64| MS + (DESCRIBE_RESEND_S * f * 1e9) as u64;
    let mut out = Vec::new();
    s.poll(at(0.5), &mut out);
    assert_eq!(asks(&out), 0, "asked again too soon");
    s.poll(at(1.1), &mut out);
    assert_eq!(asks(&out), 1, "the first DescribeGet was lost: ask again");
    s.poll(at(1.5), &mut out);
    assert_eq!(asks(&out), 1, "once per interval");
    s.poll(at(2.3), &mut out);
    assert_eq!(asks(&out), 2);
    // the answer arrives: no more asking, and the check goes on
    let d = robot_files(&Scenario::default());
    s.handle(&[Message::Describe(d)], at(2.4), 0, &mut out);
    let mut later = Vec::new();
    s.poll(at(5.0), &mut later);
    assert_eq!(asks(&later), 0);
    s.begin(at(5.0));
    assert_eq!(s.phase(), Phase::ClearingFaults);
}

#[test]
fn an_mcu_that_announces_describe_and_never_answers_is_refused() {
    let (mut s, _) = connected(caps::DESCRIBE);
    s.begin(2 * MS);
    let mut out = Vec::new();
    s.poll(2 * MS + (DESCRIBE_TIMEOUT_S * 0.9e9) as u64, &mut out);
    assert_eq!(s.phase(), Phase::Connected);
    s.poll(2 * MS + (DESCRIBE_TIMEOUT_S * 1.1e9) as u64, &mut out);
    let info = s.stop_info().expect("stopped");
    assert_eq!(info.reason, StopReason::Refused);
    assert!(info.message.contains("did not answer the DescribeGet"));
}

#[test]
fn without_the_capability_nothing_is_asked_and_one_warning_is_given() {
    let (mut s, out) = connected(caps::ENCODERS);
    assert!(!out.iter().any(|m| matches!(m, Message::DescribeGet(_))));
    s.begin(2 * MS);
    assert_eq!(s.phase(), Phase::ClearingFaults);
    let warned: Vec<_> = s
        .take_events()
        .into_iter()
        .filter(|(_, t)| t.contains("could not be checked"))
        .collect();
    assert_eq!(warned.len(), 1);
}

#[test]
fn a_wrong_gear_ratio_is_refused() {
    let sc = Scenario::default();
    let (mut s, _) = connected(caps::DESCRIBE);
    let d = Describe {
        gear_ratio: (sc.estimator.gear_ratio * 2.0) as f32,
        ..robot_files(&sc)
    };
    let mut out = Vec::new();
    s.handle(&[Message::Describe(d)], 2 * MS, MS, &mut out);
    s.begin(3 * MS);
    let info = s.stop_info().expect("refused");
    assert_eq!(info.reason, StopReason::Refused);
    assert!(
        info.message.contains("motor.gear_ratio"),
        "{}",
        info.message
    );
    assert!(
        !info.message.contains("counts per wheel turn"),
        "{}",
        info.message
    );
}

/// The serial frame of `d` with its pitch axis byte set to 3, which the protocol forbids
/// (type id, counts L, counts R, gear ratio: 1 + 3 x 4 bytes; then the two encoder signs).
fn forbidden_describe_frame(d: Describe) -> Vec<u8> {
    let mut payload = [0u8; 64];
    let n = Message::Describe(d).encode_payload(&mut payload).unwrap();
    assert_eq!(payload[15], d.pitch_axis, "the layout of PROTOCOL.md");
    payload[15] = 3;
    let mut frame = [0u8; 128];
    let k = encode_payload_frame(&payload[..n], 7, &mut frame).unwrap();
    frame[..k].to_vec()
}

#[test]
fn a_describe_with_a_forbidden_value_is_refused_for_what_it_says_at_once() {
    // waiting for the Describe when it arrives: refused on arrival, not after the timeout
    let (mut s, _) = connected(caps::DESCRIBE);
    s.begin(2 * MS);
    assert_eq!(s.phase(), Phase::Connected);
    let bytes = forbidden_describe_frame(robot_files(&Scenario::default()));
    let mut tx = Vec::new();
    s.feed_serial(&bytes, 3 * MS, 2 * MS, &mut tx);
    let info = s.stop_info().expect("refused on arrival");
    assert_eq!(info.reason, StopReason::Refused);
    assert!(info.message.contains("forbids"), "{}", info.message);
    assert!(
        info.message.contains("pitch axis 0, 1 or 2"),
        "{}",
        info.message
    );
    assert!(!info.message.contains("did not answer"), "{}", info.message);
    assert_eq!(s.description(), None);

    // arriving before the start checks: they refuse with the same reason when they run
    let (mut s, _) = connected(caps::DESCRIBE);
    s.feed_serial(&bytes, 2 * MS, MS, &mut tx);
    assert_eq!(s.phase(), Phase::Connected);
    s.begin(3 * MS);
    let info = s.stop_info().expect("refused at the checks");
    assert_eq!(info.reason, StopReason::Refused);
    assert!(info.message.contains("forbids"), "{}", info.message);
}

#[test]
fn a_damaged_describe_is_not_called_forbidden_and_is_asked_for_again() {
    let (mut s, _) = connected(caps::DESCRIBE);
    s.begin(2 * MS);
    let mut bytes = forbidden_describe_frame(robot_files(&Scenario::default()));
    bytes[3] ^= 0x40; // the CRC no longer holds: a damaged frame, not a forbidden value
    let mut tx = Vec::new();
    s.feed_serial(&bytes, 3 * MS, 2 * MS, &mut tx);
    assert!(s.stop_info().is_none(), "a damaged frame refused the robot");
    let mut out = Vec::new();
    s.poll(3 * MS + (DESCRIBE_RESEND_S * 1.1e9) as u64, &mut out);
    assert!(out.iter().any(|m| matches!(m, Message::DescribeGet(_))));
}

/// The check itself, on numbers chosen here.
mod mismatches {
    use ismc_host::describe::{
        describe_json, describe_mismatches, describe_text, RobotFileDescription,
    };
    use ismc_proto::Describe;

    /// `line` begins with the sentence `prefix` (the rest names the values).
    fn assert_starts(line: &str, prefix: &str) {
        assert!(
            line.starts_with(prefix),
            "{line:?} does not begin {prefix:?}"
        );
    }

    const FILE: RobotFileDescription = RobotFileDescription {
        counts_per_rev: 9999.0,
        gear_ratio: 1.0,
        encoder_sign: [-1.0, 1.0],
        gyro_pitch_sign: -1.0,
    };
    const MCU: Describe = Describe {
        counts_per_wheel_rev: [10_000.0; 2],
        gear_ratio: 1.0,
        encoder_sign: [-1, 1],
        pitch_axis: 1,
        pitch_sign: -1,
    };

    #[test]
    fn counts_agree_up_to_the_relative_tolerance_and_no_further() {
        // 9999 against 10 000: |a - b| = 1e-4 max(a, b), DESCRIBE_REL_TOL's edge, agrees
        assert_eq!(describe_mismatches(&FILE, &MCU), Vec::<String>::new());
        let off = RobotFileDescription {
            counts_per_rev: 9998.0,
            ..FILE
        };
        let m = describe_mismatches(&off, &MCU);
        assert_eq!(m.len(), 1, "{m:?}");
        assert_starts(
            &m[0],
            "encoder counts per wheel turn (left and right): the robot file gives 9998",
        );
    }

    #[test]
    fn each_sign_the_mcu_flips_is_named_with_both_values() {
        let flipped = Describe {
            encoder_sign: [1, 1],
            pitch_sign: 1,
            ..MCU
        };
        let m = describe_mismatches(&FILE, &flipped);
        assert_eq!(m.len(), 2, "{m:?}");
        assert_starts(
            &m[0],
            "left encoder sign: the robot file's encoder.sign_left is -1, the MCU's +1",
        );
        assert_starts(
            &m[1],
            "IMU pitch-rate sign: the robot file's imu.gyro_pitch_sign is -1, the MCU's +1",
        );
    }

    #[test]
    fn a_description_reads_as_json_and_as_one_sentence() {
        let d = Describe {
            counts_per_wheel_rev: [4096.0, 4100.0],
            gear_ratio: 30.0,
            ..MCU
        };
        assert_eq!(
            describe_json(&d),
            serde_json::json!({"type": "describe", "counts_per_wheel_rev": [4096.0, 4100.0],
                "gear_ratio": 30.0, "encoder_sign": [-1, 1], "pitch_axis": 1, "pitch_sign": -1})
        );
        assert_eq!(
            describe_text(&d),
            "the MCU describes itself: 4096 / 4100 encoder counts per wheel turn (left / right), \
             gear ratio 30, encoder signs -1 / +1, pitch rate on gyro[1] with sign -1"
        );
    }
}
