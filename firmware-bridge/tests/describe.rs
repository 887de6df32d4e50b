//! The MCU describes itself (PROTOCOL.md section 3, "Describe"): a `DescribeGet` after the
//! handshake is answered with the numbers of the board's configuration. The expected values
//! are the configuration's own fields, combined as the protocol defines them (counts per wheel
//! turn = counts per motor turn x gear ratio), not the firmware's output.

mod common;

use common::{cfg, MockBoard, Rig};
use ismc_proto::{caps, Describe, DescribeGet, Message};

fn describes(out: &common::Out) -> Vec<Describe> {
    out.msgs
        .iter()
        .filter_map(|m| match m {
            Message::Describe(d) => Some(*d),
            _ => None,
        })
        .collect()
}

#[test]
fn describe_get_after_the_handshake_is_answered_with_the_configuration() {
    let mut c = cfg();
    c.estimator.encoder_counts_per_rev = 48.0;
    c.estimator.gear_ratio = 19.0;
    c.estimator.encoder_sign = [1.0, -1.0];
    c.estimator.gyro_sign = -1.0;
    let mut r = Rig::new(MockBoard::upright(), c);
    assert_ne!(r.fw.config().capabilities & caps::DESCRIBE, 0);
    // before a handshake: ignored, like a parameter request
    let q = r.host.frame(&Message::DescribeGet(DescribeGet));
    assert!(describes(&r.tick(&q)).is_empty());
    let h = r.host.hello();
    r.tick(&h);
    let q = r.host.frame(&Message::DescribeGet(DescribeGet));
    let got = describes(&r.tick(&q));
    assert_eq!(
        got,
        vec![Describe {
            counts_per_wheel_rev: [912.0, 912.0], // 48 x 19
            gear_ratio: 19.0,
            encoder_sign: [1, -1],
            pitch_axis: 1,
            pitch_sign: -1,
        }]
    );
    // once per request, never per tick
    assert!(describes(&r.tick(&[])).is_empty());
}

#[test]
fn a_board_without_the_capability_does_not_answer() {
    let mut c = cfg();
    c.capabilities &= !caps::DESCRIBE;
    let mut r = Rig::new(MockBoard::upright(), c);
    let h = r.host.hello();
    let o = r.tick(&h);
    assert!(o
        .msgs
        .iter()
        .any(|m| matches!(m, Message::HelloAck(a) if a.capabilities & caps::DESCRIBE == 0)));
    let q = r.host.frame(&Message::DescribeGet(DescribeGet));
    assert!(describes(&r.tick(&q)).is_empty());
}
