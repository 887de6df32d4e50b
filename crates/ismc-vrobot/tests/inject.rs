//! Fault injection (`ismc_vrobot::inject`): nothing changes before an injection's tick, a late
//! tick reads a later clock and steps the plant longer, and bad injections are refused.

mod common;

use ismc_proto::{FrameDecoder, Message, Sensor};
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

/// `f` of each tick's Sensor in `out` (one a tick).
fn per_sensor<T>(out: &[Vec<u8>], f: impl Fn(&Sensor) -> T) -> Vec<T> {
    let mut dec = FrameDecoder::new();
    out.iter()
        .map(|tx| {
            dec.feed(tx)
                .flatten()
                .find_map(|(_, m)| match m {
                    Message::Sensor(s) => Some(f(&s)),
                    _ => None,
                })
                .expect("a sensor every tick")
        })
        .collect()
}

fn timestamps(out: &[Vec<u8>]) -> Vec<u32> {
    per_sensor(out, |s| s.timestamp_us)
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
    let enc = |out: &[Vec<u8>]| per_sensor(out, |s| [s.enc_left, s.enc_right]);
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

/// Each tick's Sensor of `out`: `(tick, timestamp_us, status)`.
fn sensors(out: &[Vec<u8>]) -> Vec<(u32, u32, u16)> {
    per_sensor(out, |s| (s.tick, s.timestamp_us, s.status))
}

#[test]
fn a_reset_starts_the_firmware_again_as_at_power_on_and_the_world_runs_on() {
    let (mut plain, mut hurt) = (robot(), robot());
    let reset = 30;
    hurt.inject(at(FaultKind::McuReset, reset, None))
        .expect("a valid injection");
    let (a, b) = (run(&mut plain, 80), run(&mut hurt, 80));
    // nothing changes before it
    assert_eq!(a[..30], b[..30]);
    // from the reset on, the MCU's frames are a freshly powered MCU's: its tick, its clock
    // and its status from 0, as a robot just built sends them on its first ticks
    let fresh = sensors(&run(&mut robot(), 50));
    let after = sensors(&b[30..]);
    assert_eq!(after, fresh);
    // and not the frames the MCU would have sent had it not reset
    assert_ne!(sensors(&a[30..]), after);
    // the world does not reset: the robot's time runs on, one period a tick
    let t = &hurt.truth().time_s;
    let period = hurt.period_s();
    for k in 1..80 {
        assert!((t[k] - t[k - 1] - period).abs() < 1e-12, "tick {k}");
    }
    assert_eq!(hurt.ticks(), 80);
    // a reset happens once: no duration
    let mut r = robot();
    let err = r
        .inject(at(FaultKind::McuReset, 5, Some(3)))
        .expect_err("refused");
    assert_eq!(err.key, "duration_ticks");
}

#[test]
fn each_kind_has_the_name_the_readme_table_gives_it() {
    // README.md, "Fault injection on the virtual robot": the kind column
    let wheel = Wheel::Left;
    let kinds = [
        (FaultKind::BatteryVoltage { volts: 8.0 }, "battery_voltage"),
        (FaultKind::TickLate { delay_s: 1e-3 }, "tick_late"),
        (FaultKind::EncoderJump { wheel, counts: 3 }, "encoder_jump"),
        (FaultKind::EncoderUnplugged { wheel }, "encoder_unplugged"),
        (FaultKind::ImuFailure, "imu_failure"),
        (FaultKind::McuReset, "mcu_reset"),
    ];
    for (kind, name) in kinds {
        assert_eq!(kind.name(), name);
    }
    let names: Vec<&str> = kinds.iter().map(|(_, n)| *n).collect();
    assert_eq!(FaultKind::NAMES.to_vec(), names);
    assert_eq!(Wheel::from_name("left"), Some(Wheel::Left));
    assert_eq!(Wheel::from_name("right"), Some(Wheel::Right));
    assert_eq!(Wheel::from_name("Left"), None);
    assert_eq!(Wheel::from_name(""), None);
}

#[test]
fn each_parameter_is_checked_at_its_edge() {
    // the README's table: volts and delay_s finite and > 0, counts non-zero
    let mut r = robot();
    let key = |r: &mut VirtualRobot, kind| r.inject(at(kind, 0, None)).map_err(|e| e.key);
    for volts in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let kind = FaultKind::BatteryVoltage { volts };
        assert_eq!(key(&mut r, kind), Err("volts"), "{volts}");
    }
    for delay_s in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        let kind = FaultKind::TickLate { delay_s };
        assert_eq!(key(&mut r, kind), Err("delay_s"), "{delay_s}");
    }
    let wheel = Wheel::Right;
    assert_eq!(
        key(&mut r, FaultKind::EncoderJump { wheel, counts: 0 }),
        Err("counts")
    );
    // the smallest values past each edge are accepted
    let tiny = f64::MIN_POSITIVE;
    assert_eq!(
        key(&mut r, FaultKind::BatteryVoltage { volts: tiny }),
        Ok(())
    );
    assert_eq!(key(&mut r, FaultKind::TickLate { delay_s: tiny }), Ok(()));
    for counts in [-1, 1] {
        assert_eq!(
            key(&mut r, FaultKind::EncoderJump { wheel, counts }),
            Ok(())
        );
    }
}

#[test]
fn a_refusal_reads_as_its_parameter_then_what_is_allowed() {
    let mut r = robot();
    run(&mut r, 3);
    let err = r
        .inject(at(FaultKind::ImuFailure, 1, None))
        .expect_err("in the past");
    assert_eq!(err.key, "at_tick");
    let text = err.to_string();
    assert_eq!(text, format!("at_tick: {}", err.message));
    assert!(err.message.contains("at_tick >= 3"), "{text}");
}
