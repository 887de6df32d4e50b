//! Fault injection (`ismc_vrobot::inject`): nothing changes before an injection's tick, a late
//! tick reads a later clock and steps the plant longer, and bad injections are refused.

mod common;

use ismc_proto::{FrameDecoder, Message};
use ismc_sim::PlantConfig;
use ismc_vrobot::{FaultKind, Injection, VirtualRobot, VirtualRobotOptions, Wheel};

fn robot() -> VirtualRobot {
    let mut plant = PlantConfig::default();
    plant.initial_state[2] = 0.05; // leaning: released at once, the body falls and moves
    let opts = VirtualRobotOptions {
        hold_until_armed: false,
        ..VirtualRobotOptions::default()
    };
    VirtualRobot::new(&common::dc_scenario(plant, 0.03), opts).expect("a valid scenario")
}

/// Run `n` ticks with no host; each tick's output bytes.
fn run(r: &mut VirtualRobot, n: usize) -> Vec<Vec<u8>> {
    (0..n)
        .map(|_| {
            let mut tx = Vec::new();
            r.tick(&[], &mut tx);
            tx
        })
        .collect()
}

fn at(kind: FaultKind, at_tick: u64, duration_ticks: Option<u64>) -> Injection {
    Injection {
        kind,
        at_tick,
        duration_ticks,
    }
}

#[test]
fn nothing_changes_before_the_injection_tick() {
    let (mut plain, mut hurt) = (robot(), robot());
    for inj in [
        at(FaultKind::BatteryVoltage { volts: 7.0 }, 30, None),
        at(FaultKind::ImuFailure, 30, Some(3)),
        at(FaultKind::TickLate { delay_s: 0.01 }, 30, None),
        at(
            FaultKind::EncoderJump {
                wheel: Wheel::Left,
                counts: 5000,
            },
            30,
            None,
        ),
    ] {
        hurt.inject(inj).expect("a valid injection");
    }
    let (a, b) = (run(&mut plain, 40), run(&mut hurt, 40));
    assert_eq!(a[..30], b[..30]);
    assert_eq!(plain.truth().states[..30], hurt.truth().states[..30]);
    assert_ne!(a[30], b[30]);
    // the plant step before the late tick was longer
    assert_ne!(plain.truth().states[30], hurt.truth().states[30]);
}

fn timestamps(out: &[Vec<u8>]) -> Vec<u32> {
    let mut dec = FrameDecoder::new();
    out.iter()
        .map(|tx| {
            dec.feed(tx)
                .flatten()
                .find_map(|(_, m)| match m {
                    Message::Sensor(s) => Some(s.timestamp_us),
                    _ => None,
                })
                .expect("a sensor every tick")
        })
        .collect()
}

#[test]
fn a_late_tick_reads_a_later_clock_and_the_plant_runs_longer() {
    let mut r = robot();
    let period = r.period_s();
    r.inject(at(FaultKind::TickLate { delay_s: 2.5e-3 }, 10, None))
        .expect("a valid injection");
    let ts = timestamps(&run(&mut r, 20));
    let t = &r.truth().time_s;
    for k in 1..20 {
        let want = if k == 10 { period + 2.5e-3 } else { period };
        assert_eq!(ts[k] - ts[k - 1], (want * 1e6).round() as u32, "tick {k}");
        assert!((t[k] - t[k - 1] - want).abs() < 1e-12, "tick {k}");
    }
}

#[test]
fn an_unplugged_encoder_reads_its_last_count_then_the_true_one() {
    let (mut plain, mut hurt) = (robot(), robot());
    hurt.inject(at(
        FaultKind::EncoderUnplugged {
            wheel: Wheel::Right,
        },
        20,
        Some(30),
    ))
    .expect("a valid injection");
    let enc = |out: &[Vec<u8>]| -> Vec<[i32; 2]> {
        let mut dec = FrameDecoder::new();
        out.iter()
            .map(|tx| {
                dec.feed(tx)
                    .flatten()
                    .find_map(|(_, m)| match m {
                        Message::Sensor(s) => Some([s.enc_left, s.enc_right]),
                        _ => None,
                    })
                    .expect("a sensor every tick")
            })
            .collect()
    };
    let (a, b) = (enc(&run(&mut plain, 60)), enc(&run(&mut hurt, 60)));
    assert_ne!(a[19][1], a[49][1], "the wheel turns");
    for k in 0..60 {
        assert_eq!(a[k][0], b[k][0], "left untouched, tick {k}");
        let right = if (20..50).contains(&k) {
            a[19][1]
        } else {
            a[k][1]
        };
        assert_eq!(b[k][1], right, "right, tick {k}");
    }
}

#[test]
fn bad_injections_are_refused_naming_the_parameter() {
    let mut r = robot();
    run(&mut r, 5);
    let key = |r: &mut VirtualRobot, i| r.inject(i).expect_err("refused").key;
    assert_eq!(key(&mut r, at(FaultKind::ImuFailure, 4, None)), "at_tick");
    assert_eq!(
        key(&mut r, at(FaultKind::ImuFailure, 5, Some(0))),
        "duration_ticks"
    );
    let late = FaultKind::TickLate { delay_s: 1e-3 };
    assert_eq!(key(&mut r, at(late, 5, Some(2))), "duration_ticks");
    let nan = FaultKind::BatteryVoltage { volts: f64::NAN };
    assert_eq!(key(&mut r, at(nan, 5, None)), "volts");
    assert!(r.inject(at(FaultKind::ImuFailure, 5, None)).is_ok());
}
