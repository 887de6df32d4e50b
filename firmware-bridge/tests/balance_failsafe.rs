//! The balance failsafe against a mock board whose sensors the test sets: its output limit and
//! its rest rule, with expectations derived from the configuration.

mod common;

use common::{cfg, MockBoard, Out, Rig};
use firmware_bridge::{FailsafePhase, FirmwareConfig, MotorOutput, State};
use ismc_proto::{status, FaultCode, Message, ParamId, ParamSet};

const BALANCING: State = State::Failsafe(FailsafePhase::Balancing);
const DONE: State = State::Failsafe(FailsafePhase::Done);

#[test]
fn balance_failsafe_never_drives_past_duty_max() {
    // A small DutyMax and a lean the fallback LQR answers with far more torque than that:
    // u = -k3 theta = 27 N m/rad * 0.2 rad = 5.4 N m, about 23 V per motor on a 12 V battery,
    // so the drive mapping saturates at its own limit (0.95) and only the firmware's DutyMax
    // clamp keeps the duty at 0.2.
    let duty_max = 0.2f32;
    for lean in [0.2f32, -0.2] {
        let mut r = Rig::new(MockBoard::upright(), cfg());
        r.fw.board_mut().tilt(lean);
        let h = r.host.hello();
        let p = r.host.frame(&Message::ParamSet(ParamSet::float(
            ParamId::DutyMax,
            duty_max,
        )));
        r.tick(&[h, p].concat());
        assert_eq!(r.fw.params().duty_max, duty_max);
        let a = r.host.arm();
        r.tick(&a);
        let mut balancing = 0;
        let mut at_limit = 0;
        for _ in 0..2000 {
            let o = r.tick(&[]);
            if r.fw.state() == DONE {
                break;
            }
            if r.fw.state() != BALANCING {
                continue;
            }
            balancing += 1;
            for out in r.fw.board().out {
                let MotorOutput::Duty(d) = out else {
                    panic!("the fallback drives duty, got {out:?}");
                };
                assert!(d.abs() <= duty_max, "lean {lean}: duty {d} past {duty_max}");
                assert_eq!(d.signum(), lean.signum(), "it drives under the lean");
                if d.abs() == duty_max {
                    at_limit += 1;
                    assert_ne!(o.sensor().status & status::DUTY_CLAMPED, 0);
                }
            }
        }
        // the clamp really was in play, on both wheels, on every balancing tick
        assert!(balancing > 100, "lean {lean}: balanced {balancing} ticks");
        assert_eq!(at_limit, 2 * balancing, "lean {lean}");
    }
}

/// Meters of travel per encoder count of `c`'s estimator.
fn metres_per_count(c: &FirmwareConfig) -> f64 {
    let e = &c.estimator;
    2.0 * core::f64::consts::PI * e.wheel_radius_m / (e.encoder_counts_per_rev * e.gear_ratio)
}

/// The rest rule of the balance failsafe, for the threshold `rest_speed_mps` and hold time
/// `rest_hold_s` the caller expects (not read back from `c`): with the robot rolling 20 %
/// above the rest speed the failsafe keeps balancing for three hold times; 20 % below, it ends
/// on exactly the hold-th consecutive tick whose estimate is below both rest thresholds.
fn check_rest_rule(mut c: FirmwareConfig, rest_speed_mps: f64, rest_hold_s: f64) {
    // A fine encoder, so that whole counts per tick give speeds 20 % either side of the
    // threshold. The robot rolls at a constant speed (the mock board does not answer the
    // motors); the estimator's speed settles on counts * metres_per_count * rate.
    c.estimator.encoder_counts_per_rev = 64_000.0;
    let rate = f64::from(c.tick_rate_hz);
    let per_tick = metres_per_count(&c) * rate; // m/s per count per tick
    let above = (1.2 * rest_speed_mps / per_tick).ceil() as i32;
    let below = (0.8 * rest_speed_mps / per_tick).floor() as i32;
    let (v_above, v_below) = (f64::from(above) * per_tick, f64::from(below) * per_tick);
    assert!(v_above > 1.15 * rest_speed_mps && v_above < 1.25 * rest_speed_mps);
    assert!(v_below < 0.85 * rest_speed_mps && v_below > 0.75 * rest_speed_mps);
    let hold = (rest_hold_s * rate).round() as u32; // ticks at rest before disarming
    let cap = (c.fallback.max_duration_s * rate).round() as u32;
    assert!(
        4 * hold + 300 < cap,
        "the test fits in the failsafe's time cap"
    );
    let rest_rate = c.fallback.rest_rate_rad_s; // the gyro reads 0: always below it

    let mut r = Rig::new(MockBoard::upright(), c);
    let roll = |r: &mut Rig<MockBoard>, counts: i32, rx: &[u8]| {
        let e = &mut r.fw.board_mut().enc;
        *e = [e[0] + counts, e[1] + counts];
        r.tick(rx)
    };
    let h = r.host.hello();
    roll(&mut r, above, &h);
    // Armed and fed for 0.3 s: the speed estimate settles above the threshold.
    for _ in 0..300 {
        let a = r.host.arm();
        roll(&mut r, above, &a);
    }
    assert_eq!(r.fw.state(), State::Armed);
    // The link drops; the watchdog starts the balance failsafe.
    let mut ticks = 0;
    while r.fw.state() != BALANCING {
        roll(&mut r, above, &[]);
        ticks += 1;
        assert!(ticks <= r.fw.params().watchdog_ticks, "no failsafe");
    }
    // Three rest-hold times just above the rest speed: it keeps balancing.
    for _ in 0..3 * hold {
        let o = roll(&mut r, above, &[]);
        let v = r.fw.estimate().state[1];
        assert!(v > rest_speed_mps, "estimated speed {v}");
        assert_eq!(
            r.fw.state(),
            BALANCING,
            "disarmed at {v} m/s, above {rest_speed_mps}"
        );
        assert!(o.faults().is_empty());
    }
    // Just below it: the failsafe ends on the hold-th consecutive tick whose estimate is below
    // both rest thresholds (the speed estimate needs a few ticks to fall below), sending
    // WatchdogExpired.
    let mut at_rest = 0;
    for _ in 0..hold + 100 {
        let o = roll(&mut r, below, &[]);
        let s = r.fw.estimate().state;
        let still = s[1].abs() < rest_speed_mps && s[3].abs() < rest_rate;
        at_rest = if still { at_rest + 1 } else { 0 };
        if at_rest == hold {
            assert_eq!(r.fw.state(), DONE);
            assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
            assert_eq!(o.faults(), vec![FaultCode::WatchdogExpired]);
            return;
        }
        assert_eq!(r.fw.state(), BALANCING, "{at_rest} ticks at rest of {hold}");
        assert!(o.faults().is_empty());
    }
    panic!("still balancing {at_rest} ticks below {rest_speed_mps} m/s");
}

#[test]
fn balance_failsafe_rests_by_the_documented_rule() {
    // firmware-bridge/README.md and the README: "at rest (|xdot| < 0.05 m/s and
    // |thetadot| < 0.1 rad/s for 0.5 s)".
    check_rest_rule(cfg(), 0.05, 0.5);
}

#[test]
fn balance_failsafe_rests_by_its_configured_thresholds() {
    let mut c = cfg();
    c.fallback.rest_speed_mps = 0.02;
    c.fallback.rest_hold_s = 0.2;
    check_rest_rule(c, 0.02, 0.2);
}

/// Handshake and arm on `r`, then drop the link: ticks until the failsafe runs `phase`.
fn lose_link(r: &mut Rig<MockBoard>, phase: State) -> Out {
    r.connect_and_arm();
    for _ in 0..=r.fw.params().watchdog_ticks {
        let o = r.tick(&[]);
        if r.fw.state() == phase {
            return o;
        }
    }
    panic!("no {phase:?} after the watchdog");
}

#[test]
fn the_fallback_is_the_lqr_law_on_the_hold_position_through_the_motor_model() {
    // Closed forms (docs/ALGORITHMS.md): u = -k^T (x - [x_hold, 0, 0, 0]) (LQR, no switching
    // term), V = R / (K_t N eta) * u/2 + K_e N omega per wheel, duty = V / V_batt plus the
    // deadband in the duty's direction. A lean the LQR answers well inside DutyMax.
    let c = cfg();
    let mut board = MockBoard::upright();
    board.tilt(0.05);
    let mut r = Rig::new(board, c);
    lose_link(&mut r, BALANCING);
    let x_hold = r.fw.estimate().state[0];
    let k = c.fallback.gains;
    let m = c.drive.motor;
    for tick in 0..300 {
        // the robot is also pushed along (a count every 5 ticks, 0.05 m/s), so the position
        // and speed errors grow
        if tick % 5 == 0 {
            let e = &mut r.fw.board_mut().enc;
            *e = [e[0] + 1, e[1] + 1];
        }
        r.tick(&[]);
        assert_eq!(r.fw.state(), BALANCING, "tick {tick}");
        let est = *r.fw.estimate();
        let err = [
            est.state[0] - x_hold,
            est.state[1],
            est.state[2],
            est.state[3],
        ];
        let u = -(0..4).map(|i| k[i] * err[i]).sum::<f64>();
        let volts_per_nm =
            m.resistance_ohm / (m.torque_constant_nm_per_a * m.gear_ratio * m.gear_efficiency);
        for (w, out) in r.fw.board().out.iter().enumerate() {
            let v = volts_per_nm * u / 2.0
                + m.back_emf_v_s_per_rad * m.gear_ratio * est.wheel_speed_rad_s[w];
            let d = v / 12.0; // the mock board's battery
            let want = d + c.drive.deadband_duty * d.signum();
            assert!(
                want.abs() < 0.9,
                "tick {tick}: the test stays off the limits ({want})"
            );
            let MotorOutput::Duty(got) = *out else {
                panic!("tick {tick}: {out:?}")
            };
            assert!(
                (f64::from(got) - want).abs() < 2e-6,
                "tick {tick} wheel {w}: duty {got}, the LQR law gives {want}"
            );
        }
    }
}

#[test]
fn a_zero_rest_threshold_never_counts_as_at_rest_and_the_time_cap_ends_it() {
    // The robot stands still on the mock board: speed and pitch rate are exactly 0. "At rest"
    // is strictly below both thresholds, so a threshold of 0 never holds and the failsafe
    // balances until max_duration_s, then disarms with WatchdogExpired.
    for (speed, rate) in [(0.0, 0.1), (0.05, 0.0)] {
        let mut c = cfg();
        c.fallback.rest_speed_mps = speed;
        c.fallback.rest_rate_rad_s = rate;
        c.fallback.rest_hold_s = 0.05;
        c.fallback.max_duration_s = 0.4;
        let cap = 400; // max_duration_s x 1 kHz
        let mut r = Rig::new(MockBoard::upright(), c);
        lose_link(&mut r, BALANCING);
        // ticks from the expiry (the first) to the one that disarms
        let mut ticks = 1;
        loop {
            let o = r.tick(&[]);
            ticks += 1;
            assert_eq!(r.fw.estimate().state[1], 0.0);
            assert_eq!(r.fw.estimate().state[3], 0.0);
            if r.fw.state() == DONE {
                assert_eq!(o.faults(), vec![FaultCode::WatchdogExpired]);
                break;
            }
            assert!(ticks < cap, "rest ({speed}, {rate}): balancing at the cap");
        }
        assert_eq!(ticks, cap, "rest ({speed}, {rate}): ended on tick {ticks}");
    }
    // and with positive thresholds the still robot rests after rest_hold_s (50 ticks)
    let mut c = cfg();
    c.fallback.rest_hold_s = 0.05;
    let mut r = Rig::new(MockBoard::upright(), c);
    lose_link(&mut r, BALANCING);
    let mut balancing = 1;
    while r.fw.state() == BALANCING {
        r.tick(&[]);
        balancing += 1;
    }
    assert_eq!(r.fw.state(), DONE);
    assert_eq!(balancing, 50);
}

#[test]
fn a_brake_shorter_than_a_tick_brakes_for_one_tick() {
    // brake_s = 0.2 ticks: the brake failsafe still shorts the windings for one whole tick
    // (a duration below one tick rounds up to one), then coasts and reports.
    let mut c = cfg();
    c.failsafe_mode = ismc_proto::FailsafeMode::Brake;
    c.fallback.brake_s = 0.0002;
    let mut r = Rig::new(MockBoard::upright(), c);
    lose_link(&mut r, State::Failsafe(FailsafePhase::Braking));
    assert_eq!(r.fw.board().out, [MotorOutput::Brake; 2]);
    let o = r.tick(&[]);
    assert_eq!(r.fw.state(), DONE);
    assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    assert_eq!(o.faults(), vec![FaultCode::WatchdogExpired]);
}

#[test]
fn duty_clamped_is_set_by_the_drive_limit_and_by_duty_max_each_alone() {
    // DUTY_CLAMPED in the fallback: (a) the drive mapping saturates at its own 0.95 while
    // DutyMax = 1 does not cut further; (b) DutyMax cuts a duty the drive did not saturate.
    for (lean, duty_max, what) in [(0.3f32, 1.0f32, "drive limit"), (0.05, 0.2, "DutyMax")] {
        let mut board = MockBoard::upright();
        board.tilt(lean);
        let mut r = Rig::new(board, cfg());
        let h = r.host.hello();
        let p = r.host.frame(&Message::ParamSet(ParamSet::float(
            ParamId::DutyMax,
            duty_max,
        )));
        r.tick(&[h, p].concat());
        let o = lose_link(&mut r, BALANCING);
        let MotorOutput::Duty(d) = r.fw.board().out[0] else {
            panic!("{what}: {:?}", r.fw.board().out)
        };
        match what {
            "drive limit" => assert_eq!(d, 0.95),
            _ => assert!(d == duty_max, "{what}: {d}"),
        }
        assert_ne!(o.sensor().status & status::DUTY_CLAMPED, 0, "{what}");
    }
}
