//! The balance failsafe against a mock board whose sensors the test sets: its output limit, its
//! hold and what ends it, and a new host's takeover, with expectations derived from the
//! configuration.

mod common;

use common::{cfg, MockBoard, Out, Rig};
use firmware_bridge::{FailsafePhase, MotorOutput, State};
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
fn a_still_robot_is_held_for_hold_max_s_then_disarmed_with_hold_expired() {
    // The robot stands still on the mock board. The old rule disarmed a robot at rest after
    // 0.5 s, and a balancing robot then fell from standstill; now the failsafe holds until
    // HoldMaxS passes (PROTOCOL.md section 6), set here to 0.4 s = 400 ticks at 1 kHz, from
    // the tick the watchdog expired (the first) to the one that disarms.
    let mut r = Rig::new(MockBoard::upright(), cfg());
    let h = r.host.hello();
    let p = r
        .host
        .frame(&Message::ParamSet(ParamSet::float(ParamId::HoldMaxS, 0.4)));
    r.tick(&[h, p].concat());
    assert_eq!(r.fw.params().hold_max_s, 0.4);
    lose_link(&mut r, BALANCING);
    let mut ticks = 1;
    loop {
        let o = r.tick(&[]);
        ticks += 1;
        if r.fw.state() == DONE {
            assert_eq!(
                o.faults(),
                vec![FaultCode::HoldExpired, FaultCode::WatchdogExpired]
            );
            assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
            break;
        }
        assert!(o.faults().is_empty());
        assert!(ticks < 400, "balancing at the cap");
    }
    assert_eq!(ticks, 400, "ended on tick {ticks}");
}

#[test]
fn by_default_the_hold_outlasts_a_host_restart() {
    // The default HoldMaxS is 30 s (FirmwareConfig docs): 10 s after the link was lost a still
    // robot is still balanced, driving duty, with no fault.
    let c = cfg();
    assert_eq!(c.hold_max_s, 30.0);
    let mut r = Rig::new(MockBoard::upright(), c);
    lose_link(&mut r, BALANCING);
    for tick in 0..10_000 {
        let o = r.tick(&[]);
        assert_eq!(r.fw.state(), BALANCING, "tick {tick}");
        assert!(o.faults().is_empty(), "tick {tick}");
        assert!(matches!(r.fw.board().out[0], MotorOutput::Duty(_)));
    }
}

#[test]
fn a_low_battery_ends_the_hold_and_says_why() {
    let c = cfg();
    let mut r = Rig::new(MockBoard::upright(), c);
    lose_link(&mut r, BALANCING);
    r.fw.board_mut().volts = 0.9 * c.low_battery_v;
    // LowBattery latches on the low_battery_ticks-th consecutive low sample
    for _ in 1..c.low_battery_ticks {
        let o = r.tick(&[]);
        assert_eq!(r.fw.state(), BALANCING);
        assert!(o.faults().is_empty());
    }
    let o = r.tick(&[]);
    assert_eq!(r.fw.state(), DONE);
    assert_eq!(r.fw.board().out, [MotorOutput::Coast; 2]);
    assert_eq!(
        o.faults(),
        vec![FaultCode::LowBattery, FaultCode::WatchdogExpired]
    );
}

#[test]
fn a_new_host_takes_over_the_hold_without_a_disarm() {
    use ismc_proto::cmd_flags::{ARM, TAKEOVER};
    let mut board = MockBoard::upright();
    board.tilt(0.03);
    let mut r = Rig::new(board, cfg());
    lose_link(&mut r, BALANCING);
    for _ in 0..200 {
        r.tick(&[]);
    }
    // A TAKEOVER before a new handshake is no takeover (and a plain ARM is refused as ever).
    for flags in [ARM | TAKEOVER, ARM] {
        let a = r.host.command(0.1, 0.1, flags);
        r.tick(&a);
        assert_eq!(r.fw.state(), BALANCING, "flags {flags:#x}");
    }
    // A new host handshakes: the hold goes on, and says so.
    let h = r.host.hello();
    let o = r.tick(&h);
    assert_eq!(r.fw.state(), BALANCING);
    assert_ne!(o.sensor().status & status::FALLBACK_BALANCING, 0);
    // A plain ARM from it is still refused; ARM | TAKEOVER hands it the motors on that tick.
    let a = r.host.command(0.1, 0.1, ARM);
    r.tick(&a);
    assert_eq!(r.fw.state(), BALANCING);
    let t = r.host.command(0.25, -0.125, ARM | TAKEOVER);
    let o = r.tick(&t);
    assert_eq!(r.fw.state(), State::Armed);
    let st = o.sensor().status;
    assert_ne!(st & status::ARMED, 0);
    assert_eq!(
        st & (status::FAILSAFE_ACTIVE | status::FALLBACK_BALANCING),
        0
    );
    assert!(o.faults().is_empty(), "no fault: {:?}", o.faults());
    let want = [0.25f32, -0.125]
        .map(|d| ismc_proto::Command::duty_to_f32(ismc_proto::Command::duty_from_f32(d).unwrap()));
    assert_eq!(
        r.fw.board().out,
        [MotorOutput::Duty(want[0]), MotorOutput::Duty(want[1])]
    );
    // and it then follows the host's plain ARM commands
    let a = r.host.command(-0.05, -0.05, ARM);
    r.tick(&a);
    assert_eq!(r.fw.state(), State::Armed);
    let MotorOutput::Duty(d) = r.fw.board().out[0] else {
        panic!("{:?}", r.fw.board().out)
    };
    assert!((d + 0.05).abs() < 1e-4);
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
