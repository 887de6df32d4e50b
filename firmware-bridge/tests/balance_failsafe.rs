//! The balance failsafe against a mock board whose sensors the test sets: its output limit and
//! its rest rule, with expectations derived from the configuration.

mod common;

use common::{cfg, MockBoard, Rig};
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
