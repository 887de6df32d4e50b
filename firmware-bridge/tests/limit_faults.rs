//! The armed-only limit faults: LowBattery, LoopOverrun, EncoderError, WheelSpeedLimit.
//! Each latches (disarming) with one Fault frame when its threshold is crossed, and just
//! under the threshold nothing trips.

mod common;

use common::{cfg, MockBoard, Out, Rig};
use firmware_bridge::{FirmwareConfig, MotorOutput, State};
use ismc_proto::{status, FaultCode};

/// One tick with a fresh ARM command (keeps the watchdog fed).
fn fed(r: &mut Rig<MockBoard>) -> Out {
    let c = r.host.arm();
    r.tick(&c)
}

fn assert_quiet(o: &Out, what: &str) {
    let s = o.sensor();
    assert!(o.faults().is_empty(), "{what}: {:?}", o.faults());
    assert_eq!(s.faults, 0, "{what}");
    assert_ne!(s.status & status::ARMED, 0, "{what}: still armed");
}

/// `o` is the tick that latched `code`: one Fault frame, the bit set, ARMED clear, coasting;
/// later ticks (even with ARM) stay disarmed and send no second Fault frame.
fn assert_latched(r: &mut Rig<MockBoard>, o: &Out, code: FaultCode) {
    assert_eq!(o.faults(), vec![code]);
    let s = o.sensor();
    assert_eq!(s.faults, code.bit());
    assert_ne!(s.status & status::FAULT_LATCHED, 0);
    assert_eq!(s.status & status::ARMED, 0);
    assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    assert_eq!(r.fw.state(), State::Faulted);
    for _ in 0..20 {
        let o = fed(r);
        assert!(
            o.faults().is_empty(),
            "{code:?} sent once: {:?}",
            o.faults()
        );
        assert_eq!(o.sensor().faults, code.bit());
        assert_eq!(o.sensor().status & status::ARMED, 0);
    }
}

fn rig(c: FirmwareConfig) -> Rig<MockBoard> {
    let mut r = Rig::new(MockBoard::upright(), c);
    r.connect_and_arm();
    r
}

#[test]
fn defaults_are_documented_values() {
    let c = FirmwareConfig::default();
    assert_eq!(c.low_battery_v, 9.0);
    assert_eq!(c.low_battery_ticks, 100);
    assert_eq!(c.overrun_factor, 1.5);
    assert_eq!(c.max_encoder_step_counts, 1000);
    assert_eq!(c.wheel_speed_limit_rad_s, 50.0);
}

#[test]
fn low_battery_latches_after_the_debounce() {
    let mut r = rig(FirmwareConfig {
        low_battery_v: 9.0,
        low_battery_ticks: 10,
        ..cfg()
    });
    // Just above the threshold, and 0 V ("not measured"), never trip.
    for v in [9.01, 0.0] {
        r.fw.board_mut().volts = v;
        for k in 0..200 {
            assert_quiet(&fed(&mut r), &format!("{v} V k={k}"));
        }
    }
    // 9 ticks below, then one above: the debounce restarts.
    for _ in 0..2 {
        r.fw.board_mut().volts = 8.99;
        for k in 0..9 {
            assert_quiet(&fed(&mut r), &format!("low k={k}"));
        }
        r.fw.board_mut().volts = 12.0;
        assert_quiet(&fed(&mut r), "recovered");
    }
    r.fw.board_mut().volts = 8.99;
    for k in 0..9 {
        assert_quiet(&fed(&mut r), &format!("low k={k}"));
    }
    let o = fed(&mut r);
    assert_latched(&mut r, &o, FaultCode::LowBattery);
}

#[test]
fn low_battery_off_at_zero() {
    let mut r = rig(FirmwareConfig {
        low_battery_v: 0.0,
        low_battery_ticks: 1,
        ..cfg()
    });
    r.fw.board_mut().volts = 1.0;
    for k in 0..200 {
        assert_quiet(&fed(&mut r), &format!("k={k}"));
    }
}

#[test]
fn loop_overrun_latches_past_the_factor() {
    // 1 kHz: the rig advances now_us by 1000 us per tick; 1.5 periods = 1500 us.
    let mut r = rig(FirmwareConfig {
        overrun_factor: 1.5,
        ..cfg()
    });
    for k in 0..10 {
        assert_quiet(&fed(&mut r), &format!("k={k}"));
    }
    r.now_us += 500; // exactly 1.5 periods: not more than the factor
    assert_quiet(&fed(&mut r), "1500 us");
    r.now_us += 501; // 1501 us
    let o = fed(&mut r);
    assert_latched(&mut r, &o, FaultCode::LoopOverrun);

    // 0 = off: a 10-period gap does not trip.
    let mut r = rig(FirmwareConfig {
        overrun_factor: 0.0,
        ..cfg()
    });
    r.now_us += 9000;
    assert_quiet(&fed(&mut r), "off");
}

#[test]
fn encoder_jump_latches_encoder_error() {
    let mut r = rig(FirmwareConfig {
        max_encoder_step_counts: 1000,
        // the jump would also read as a wheel-speed spike
        wheel_speed_limit_rad_s: 0.0,
        ..cfg()
    });
    // Steps of exactly the limit, both ways and on either wheel, do not trip.
    for (i, d) in [(0, 1000), (1, -1000), (0, -1000), (1, 1000)] {
        r.fw.board_mut().enc[i] += d;
        assert_quiet(&fed(&mut r), &format!("wheel {i} step {d}"));
    }
    // Wrapping of the i32 counter is not a jump (a counter that starts near i32::MAX: the
    // first sample is not compared with anything).
    let mut w = Rig::new(
        MockBoard::upright(),
        FirmwareConfig {
            max_encoder_step_counts: 1000,
            wheel_speed_limit_rad_s: 0.0,
            ..cfg()
        },
    );
    w.fw.board_mut().enc = [0, i32::MAX - 5];
    w.connect_and_arm();
    w.fw.board_mut().enc[1] = w.fw.board().enc[1].wrapping_add(10);
    assert_quiet(&fed(&mut w), "wrap");
    assert!(w.fw.board().enc[1] < 0, "wrapped");

    // One count more than the limit latches.
    r.fw.board_mut().enc[1] -= 1001;
    let o = fed(&mut r);
    assert_latched(&mut r, &o, FaultCode::EncoderError);
}

#[test]
fn an_encoder_jump_is_an_encoder_error_not_also_a_wheel_speed_limit() {
    // the default wheel-speed limit on: the jump reads as a speed of thousands of rad/s, but
    // a speed estimated from an encoder found broken on this tick is not judged
    let mut r = rig(cfg());
    assert!(r.fw.config().wheel_speed_limit_rad_s > 0.0);
    r.fw.board_mut().enc[0] += 1001;
    let o = fed(&mut r);
    assert_latched(&mut r, &o, FaultCode::EncoderError);
}

#[test]
fn wheel_speed_limit_latches_above_the_limit() {
    // counts_to_rad = 2 pi / (64 * 30); at 1 kHz, 15 counts/tick = 49.09 rad/s and
    // 16 counts/tick = 52.36 rad/s; the speed low-pass approaches them from below.
    let mut r = rig(FirmwareConfig {
        wheel_speed_limit_rad_s: 50.0,
        ..cfg()
    });
    for k in 0..500 {
        r.fw.board_mut().enc[0] += 15;
        r.fw.board_mut().enc[1] -= 15;
        assert_quiet(&fed(&mut r), &format!("15 counts/tick k={k}"));
    }
    let w = r.fw.estimate().wheel_speed_rad_s;
    assert!(w[0] > 49.0 && w[0] < 50.0 && w[1] < -49.0, "{w:?}");
    let mut latched = None;
    for k in 0..500 {
        r.fw.board_mut().enc[1] -= 16;
        r.fw.board_mut().enc[0] += 15;
        let o = fed(&mut r);
        if !o.faults().is_empty() {
            latched = Some((k, o));
            break;
        }
        assert_quiet(&o, &format!("accelerating k={k}"));
    }
    let (_, o) = latched.expect("WheelSpeedLimit raised");
    assert!(r.fw.estimate().wheel_speed_rad_s[1] < -50.0);
    assert_latched(&mut r, &o, FaultCode::WheelSpeedLimit);
}

#[test]
fn duty_saturation_latches_after_exactly_the_limit_of_consecutive_ticks_at_duty_max() {
    // Relay mode: a Command at (or past) DutyMax on either wheel counts a saturated tick; any
    // tick below it on both wheels starts the count again. `saturation_limit_ticks` such ticks
    // in a row latch DutySaturation.
    let mut c = cfg();
    c.saturation_limit_ticks = 5;
    c.duty_max = 0.5;
    let mut r = Rig::new(MockBoard::upright(), c);
    r.connect_and_arm();
    let drive = |r: &mut Rig<MockBoard>, left: f32, right: f32| {
        let cmd = r.host.command(left, right, ismc_proto::cmd_flags::ARM);
        r.tick(&cmd)
    };
    // four at the limit (one wheel is enough), one below, four more: never five in a row
    for (l, rt) in [
        (0.5, 0.0),
        (0.0, -0.9),
        (0.7, 0.7),
        (-0.5, 0.1),
        (0.49, -0.49),
    ] {
        let o = drive(&mut r, l, rt);
        assert_quiet(&o, &format!("({l}, {rt})"));
    }
    for _ in 0..4 {
        let o = drive(&mut r, 0.6, 0.0);
        assert_quiet(&o, "four saturated ticks");
    }
    let o = drive(&mut r, 0.6, 0.0);
    assert_latched(&mut r, &o, FaultCode::DutySaturation);
}

#[test]
fn duty_saturation_is_off_at_zero_and_below_duty_max() {
    for (limit, duty) in [(0u32, 1.0f32), (3, 0.45)] {
        let mut c = cfg();
        c.saturation_limit_ticks = limit;
        c.duty_max = 0.5;
        let mut r = Rig::new(MockBoard::upright(), c);
        r.connect_and_arm();
        for _ in 0..50 {
            let cmd = r.host.command(duty, -duty, ismc_proto::cmd_flags::ARM);
            let o = r.tick(&cmd);
            assert_quiet(&o, &format!("limit {limit}, duty {duty}"));
        }
    }
}

#[test]
fn an_encoder_that_stops_counting_under_drive_latches_encoder_error() {
    // A wheel commanded at |duty| >= encoder_stall_duty whose encoder does not count for
    // encoder_stall_ticks consecutive ticks latches EncoderError; one count, a lighter duty or
    // the other wheel moving alone starts the count again.
    let mut c = cfg();
    c.encoder_stall_ticks = 20;
    c.encoder_stall_duty = 0.5;
    c.wheel_speed_limit_rad_s = 0.0;
    let mut r = Rig::new(MockBoard::upright(), c);
    r.connect_and_arm();
    let drive = |r: &mut Rig<MockBoard>, left: f32, right: f32| {
        let cmd = r.host.command(left, right, ismc_proto::cmd_flags::ARM);
        r.tick(&cmd)
    };
    // The first driven tick sets the duty; the stall is counted from the samples after it.
    assert_quiet(&drive(&mut r, 0.0, 0.6), "first");
    // right wheel at 0.6, its encoder still, for 19 ticks; then it counts once
    for k in 0..19 {
        assert_quiet(&drive(&mut r, 0.0, 0.6), &format!("stalled {k}"));
    }
    r.fw.board_mut().enc[1] += 1;
    assert_quiet(&drive(&mut r, 0.0, 0.6), "it counted");
    // under the stall duty it may stand still as long as it likes
    for k in 0..100 {
        assert_quiet(&drive(&mut r, 0.49, -0.49), &format!("light {k}"));
    }
    // left at -0.5 (the magnitude counts), right moving: the left one latches on the 20th
    // sample after the tick that first drove it
    for k in 0..=20 {
        r.fw.board_mut().enc[1] += 3;
        let o = drive(&mut r, -0.5, 0.6);
        if k < 20 {
            assert_quiet(&o, &format!("left stalled {k}"));
        } else {
            assert_latched(&mut r, &o, FaultCode::EncoderError);
        }
    }
}

#[test]
fn the_stalled_encoder_check_is_off_at_zero_and_refuses_a_bad_duty() {
    let mut c = cfg();
    c.encoder_stall_ticks = 0;
    c.wheel_speed_limit_rad_s = 0.0;
    let mut r = Rig::new(MockBoard::upright(), c);
    r.connect_and_arm();
    for k in 0..1000 {
        let cmd = r.host.command(0.9, 0.9, ismc_proto::cmd_flags::ARM);
        assert_quiet(&r.tick(&cmd), &format!("off {k}"));
    }
    for bad in [0.0f32, -0.1, 1.5, f32::NAN] {
        let e = firmware_bridge::Firmware::new(
            MockBoard::upright(),
            FirmwareConfig {
                encoder_stall_duty: bad,
                ..cfg()
            },
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("encoder_stall_duty must be in (0, 1]"),
            "{bad}: {e}"
        );
    }
}
