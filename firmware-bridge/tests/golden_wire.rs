//! The firmware's own wire output, pinned byte for byte to the golden vectors (computed by
//! the independent generator `crates/ismc-proto/tests/oracle/golden_vectors.py`), and its
//! reading of golden host frames: the firmware goes through `ismc_proto`, but nothing else
//! holds what it actually puts on the wire to the specification.

mod common;

use common::{cfg, MockBoard};
use firmware_bridge::{Firmware, MotorOutput};
use ismc_proto::status;

const VECTORS: &str = include_str!("../../crates/ismc-proto/tests/golden_vectors.txt");

fn golden(name: &str) -> Vec<u8> {
    let hex = VECTORS
        .lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.split_once(" = ").filter(|(k, _)| *k == name))
        .unwrap_or_else(|| panic!("no golden vector {name}"))
        .1;
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
        .collect()
}

/// One tick with `rx`; every frame the firmware sent, as its wire bytes.
fn tick(fw: &mut Firmware<MockBoard>, now_us: u32, rx: &[u8]) -> Vec<Vec<u8>> {
    let mut frames = Vec::new();
    fw.tick(now_us, rx, &mut |f: &[u8]| frames.push(f.to_vec()));
    frames
}

#[test]
fn firmware_answers_the_golden_hello_with_the_golden_hello_ack() {
    // The golden HelloAck is the answer to the golden Hello (nonce 0xDEADBEEF) of an MCU at
    // 1000 Hz with capabilities 0x0F, sent as the MCU's first frame (link seq 0): the
    // firmware's defaults without DESCRIBE (bit 7, which the golden vector predates).
    let mut c = cfg();
    assert_eq!((c.tick_rate_hz, c.capabilities), (1000, 0x8F));
    c.capabilities &= !ismc_proto::caps::DESCRIBE;
    let mut fw = Firmware::new(MockBoard::upright(), c).unwrap();
    let out = tick(&mut fw, 0, &golden("frame.hello"));
    assert_eq!(out[0], golden("frame.hello_ack"));
    assert_ne!(fw.status() & status::HANDSHAKE_DONE, 0);

    // The golden Command (tick 1234, duty +-8192 counts, ARM) answers the Sensor of tick 1234:
    // sent on the next tick, it is fresh and arms the MCU at +-8192/32767.
    let mut now = 0;
    while fw.tick_count() < 1235 {
        now += 1000;
        tick(&mut fw, now, &[]);
    }
    tick(&mut fw, now + 1000, &golden("frame.command"));
    assert_eq!(fw.tick_count(), 1236);
    assert_ne!(fw.status() & status::ARMED, 0);
    let d = (8192.0f64 / 32767.0) as f32;
    assert_eq!(
        fw.board().out,
        [MotorOutput::Duty(d), MotorOutput::Duty(-d)]
    );
    // The golden ParamSet (TiltLimitRad = 0.75f32) is applied.
    tick(&mut fw, now + 2000, &golden("frame.param_set"));
    assert_eq!(fw.params().tilt_limit_rad, 0.75);
}
