//! The runner's glue held to its documented semantics: how combined recorders stop a run,
//! the summary's switching frequency, the ideal actuator's split of the torques
//! (`docs/ALGORITHMS.md` section 4.1), the impulse pushes (section 5), the wheel speeds the
//! ideal sensors hand the loop (section 4.1, `phid_i`), the duty counts that reach the DC
//! motors, and the batch of summaries. Every expected value is a closed form or is recomputed
//! here from the recorded columns.

#[allow(dead_code)] // only `base` is used here
mod common;

use ismc_core::DriveConfig;
use ismc_sim::{
    ideal_input, run, simulate, simulate_batch, Actuator, Every, Push, Recorder, Scenario, Summary,
    TickRecord, Trace,
};

/// Records every tick's time and stops the run after tick `stop_after`.
struct StopAfter {
    stop_after: usize,
    times: Vec<f64>,
    asked: Vec<usize>,
}

impl StopAfter {
    fn new(stop_after: usize) -> Self {
        Self {
            stop_after,
            times: Vec::new(),
            asked: Vec::new(),
        }
    }
}

impl Recorder for StopAfter {
    fn record(&mut self, rec: &TickRecord) {
        self.times.push(rec.time_s);
    }
    fn keep_going(&mut self, tick: usize) -> bool {
        self.asked.push(tick);
        tick < self.stop_after
    }
}

fn tilted(duration_s: f64) -> Scenario {
    let mut sc = common::base(duration_s);
    sc.plant.initial_state = [0.0, 0.0, 0.1, 0.0];
    sc
}

/// The duty the drive commands for one wheel's torque `wheel_nm` [N m] at the wheel speed
/// `ws` [rad/s] relative to the body, on `supply_v` [V]: the motor inverted with back-EMF
/// compensation, the deadband added in the duty's direction, the duty limited, the motor's
/// sign applied (`DriveConfig`'s documented mapping).
fn expected_duty(drive: &DriveConfig, wheel: usize, wheel_nm: f64, ws: f64, supply_v: f64) -> f64 {
    let m = &drive.motor;
    let volts_per_nm =
        m.resistance_ohm / (m.torque_constant_nm_per_a * m.gear_ratio * m.gear_efficiency);
    let emf = if drive.back_emf_compensation {
        m.back_emf_v_s_per_rad * m.gear_ratio * ws
    } else {
        0.0
    };
    let mut d = (volts_per_nm * wheel_nm + emf) / supply_v;
    if d > 0.0 {
        d += drive.deadband_duty;
    } else if d < 0.0 {
        d -= drive.deadband_duty;
    }
    d = d.clamp(-drive.duty_max, drive.duty_max);
    d * drive.motor_sign[wheel]
}

#[test]
fn a_pair_of_recorders_stops_when_either_one_says_so_and_both_are_asked_every_tick() {
    let sc = tilted(1.0);
    // the stopping recorder second, then first: ticks 0..=9 are run either way
    let mut rec = (Summary::default(), StopAfter::new(9));
    run(&sc, &mut rec).unwrap();
    assert_eq!(rec.0.ticks, 10);
    assert_eq!(rec.1.times.len(), 10);
    assert_eq!(rec.1.asked, (0..10).collect::<Vec<_>>());

    let mut rec = (StopAfter::new(4), StopAfter::new(9));
    run(&sc, &mut rec).unwrap();
    // the first stops after tick 4; the second, which would go on, is still asked each tick
    assert_eq!(rec.0.times.len(), 5);
    assert_eq!(rec.1.times.len(), 5);
    assert_eq!(rec.1.asked, (0..5).collect::<Vec<_>>());

    // neither stops: the whole run
    let mut rec = (Summary::default(), Summary::default());
    run(&sc, &mut rec).unwrap();
    assert_eq!(rec.0.ticks, sc.n_ticks() as u64);
    assert_eq!(rec.1.ticks, sc.n_ticks() as u64);
}

#[test]
fn every_keeps_ticks_0_every_2every_and_asks_the_inner_recorder_every_tick() {
    let sc = tilted(1.0);
    // the inner recorder stops after tick 10: ticks 0..=10 run, of which 0, 3, 6, 9 are kept,
    // and it is asked after each of the eleven
    let mut rec = Every::new(3, StopAfter::new(10));
    run(&sc, &mut rec).unwrap();
    let t = sc.period_s;
    let want: Vec<f64> = [0, 3, 6, 9].iter().map(|&k| k as f64 * t).collect();
    assert_eq!(rec.inner.times, want);
    assert_eq!(rec.inner.asked, (0..11).collect::<Vec<_>>());

    // an every of 0 counts as 1
    let mut rec = Every::new(0, StopAfter::new(4));
    run(&sc, &mut rec).unwrap();
    let want: Vec<f64> = (0..5).map(|k| k as f64 * t).collect();
    assert_eq!(rec.inner.times, want);
}

#[test]
fn the_switching_frequency_is_sign_changes_over_the_time_from_first_to_last_tick() {
    let tick = |time_s: f64, u1: f64| TickRecord {
        time_s,
        u1,
        ..TickRecord::default()
    };
    // u1 = +, 0, -, + from t = 1 s to t = 2 s: the zero is skipped, two changes in 1 s
    let mut s = Summary::default();
    for (t, u1) in [(1.0, 0.3), (1.25, 0.0), (1.5, -0.2), (2.0, 0.1)] {
        s.record(&tick(t, u1));
    }
    assert_eq!(s.first_time_s, 1.0);
    assert_eq!(s.last_time_s, 2.0);
    assert_eq!(s.u1_sign_changes, 2);
    assert_eq!(s.switching_frequency_hz(), 2.0);

    // one tick (late in a run): no duration, 0 Hz by definition
    let mut one = Summary::default();
    one.record(&tick(3.0, 1.0));
    assert_eq!(one.switching_frequency_hz(), 0.0);
    // and none at all
    assert_eq!(Summary::default().switching_frequency_hz(), 0.0);
}

#[test]
fn the_ideal_actuator_splits_the_torques_into_scaled_wheel_halves() {
    // equal scales: exactly u and yaw
    let i = ideal_input(1.5, -0.25, [1.0, 1.0]);
    assert_eq!(i.torque_nm, 1.5);
    assert_eq!(i.yaw_torque_nm, -0.25);
    assert_eq!(i.emf_damping_nms_per_rad, 0.0);
    assert_eq!(i.emf_damping_diff_nms_per_rad, 0.0);

    // T_i = k_i (u -+ yaw) / 2, T = T_L + T_R, dT = T_R - T_L (section 4.1)
    for (u, yaw, k) in [
        (1.5, -0.25, [0.8, 1.1]),
        (-0.7, 0.4, [1.2, 0.9]),
        (0.3, 0.0, [1.0, 0.5]),
        (0.0, 0.6, [0.75, 1.0]),
    ] {
        let left = k[0] * (u - yaw) / 2.0;
        let right = k[1] * (u + yaw) / 2.0;
        let i = ideal_input(u, yaw, k);
        let tol = 1e-15;
        assert!(
            (i.torque_nm - (left + right)).abs() < tol,
            "T for {u} {yaw} {k:?}: {} vs {}",
            i.torque_nm,
            left + right
        );
        assert!(
            (i.yaw_torque_nm - (right - left)).abs() < tol,
            "dT for {u} {yaw} {k:?}: {} vs {}",
            i.yaw_torque_nm,
            right - left
        );
        assert_eq!(i.emf_damping_nms_per_rad, 0.0);
    }
    // a concrete case by hand: k = [0.5, 2], u = 2, yaw = 1: T_L = 0.25, T_R = 3
    let i = ideal_input(2.0, 1.0, [0.5, 2.0]);
    assert_eq!(i.torque_nm, 3.25);
    assert_eq!(i.yaw_torque_nm, 2.75);
}

#[test]
fn impulses_given_out_of_order_each_add_to_xdot_at_the_first_tick_at_their_time() {
    let mut none = tilted(0.5);
    none.plant.initial_state = [0.0, 0.0, 0.05, 0.0];
    let mut early = none.clone();
    early.plant.pushes = vec![Push::Impulse {
        time_s: 0.1,
        delta_xdot_mps: 0.25,
    }];
    let mut both = none.clone();
    // listed late first, with a force pulse (not an impulse) between them
    both.plant.pushes = vec![
        Push::Impulse {
            time_s: 0.3,
            delta_xdot_mps: -0.2,
        },
        Push::Force {
            time_s: 0.45,
            force_n: 1.0,
            duration_s: 0.01,
        },
        Push::Impulse {
            time_s: 0.1,
            delta_xdot_mps: 0.25,
        },
    ];
    let none = simulate(&none).unwrap();
    let early = simulate(&early).unwrap();
    let both = simulate(&both).unwrap();
    // tick 100 is t = 0.1 s, tick 300 t = 0.3 s
    for k in 0..100 {
        assert_eq!(both.states[k], none.states[k], "tick {k}");
    }
    let (b, n) = (both.states[100], none.states[100]);
    assert_eq!(b[1], n[1] + 0.25);
    assert_eq!([b[0], b[2], b[3]], [n[0], n[2], n[3]]);
    for k in 0..300 {
        assert_eq!(both.states[k], early.states[k], "tick {k}");
    }
    let (b, e) = (both.states[300], early.states[300]);
    assert_eq!(b[1], e[1] - 0.2);
    assert_eq!([b[0], b[2], b[3]], [e[0], e[2], e[3]]);
}

#[test]
fn ideal_sensors_without_the_yaw_loop_give_the_loop_the_wheel_speed_xdot_over_r_minus_thetadot() {
    let sc = tilted(1.0);
    assert!(!sc.yaw.enabled);
    let tr = simulate(&sc).unwrap();
    let r = sc.plant.params.wheel_radius_m;
    let supply = sc.drive.nominal_battery_v;
    let max_speed = tr.states.iter().fold(0.0_f64, |m, s| m.max(s[1].abs()));
    assert!(max_speed > 0.02, "the robot moves: {max_speed}");
    for (k, s) in tr.states.iter().enumerate() {
        assert_eq!(tr.faults[k], 0, "tick {k}");
        let ws = s[1] / r - s[3];
        for w in 0..2 {
            let want = expected_duty(&sc.drive, w, 0.5 * tr.u[k], ws, supply);
            assert!(
                (tr.duty[k][w] - want).abs() < 1e-9,
                "tick {k} wheel {w}: duty {} vs {want}",
                tr.duty[k][w]
            );
        }
    }
}

#[test]
fn ideal_sensors_give_each_wheel_its_own_speed_relative_to_the_body_with_or_without_the_yaw_loop() {
    // phid_i = (xd + s_i (W/2) psid) / (r k_i) - thd, s_L = -1, s_R = +1 (section 4.1); a robot
    // turns without the yaw loop too (unequal wheels, an initial yaw rate), and its wheels
    // still turn at their own speeds
    // (yaw loop, initial yaw rate [rad/s], wheel radius scales, initial tilt [rad]): unequal
    // wheels turning, with the loop and without; unequal wheels with no yaw rate at tick 0
    // (tilted less, so that tick 0's duty is not at its limit, where both speeds give the same);
    // equal wheels turning
    let cases = [
        (true, 1.0, [0.97, 1.03], 0.05),
        (false, 1.0, [0.97, 1.03], 0.05),
        (false, 0.0, [0.97, 1.03], 0.005),
        (false, 1.0, [1.0, 1.0], 0.05),
    ];
    for (yaw_loop, yaw_rate, scale, tilt) in cases {
        let mut sc = tilted(1.0);
        sc.plant.initial_state = [0.0, 0.1, tilt, 0.0];
        sc.yaw.enabled = yaw_loop;
        sc.plant.initial_yaw_rate_radps = yaw_rate;
        sc.plant.wheel_radius_scale = scale;
        let tr = simulate(&sc).unwrap();
        assert_eq!(tr.yaw.len(), tr.time.len());
        let r = sc.plant.params.wheel_radius_m;
        let k = sc.plant.wheel_radius_scale;
        let half_base = 0.5 * sc.plant.wheel_base_m;
        let supply = sc.drive.nominal_battery_v;
        assert_eq!(tr.yaw[0].heading[1], yaw_rate, "the yaw rate at tick 0");
        if yaw_rate != 0.0 {
            let max_rate = tr
                .yaw
                .iter()
                .fold(0.0_f64, |m, y| m.max(y.heading[1].abs()));
            assert!(max_rate >= 0.5, "it turns: {max_rate}");
        }
        let max_thd = tr.states.iter().fold(0.0_f64, |m, s| m.max(s[3].abs()));
        assert!(max_thd > 0.01, "it pitches: {max_thd}");
        assert!(
            tr.duty[0][0].abs() < sc.drive.duty_max,
            "tick 0's duty below its limit"
        );
        for (i, s) in tr.states.iter().enumerate() {
            assert_eq!(tr.faults[i], 0, "tick {i}");
            let y = &tr.yaw[i];
            let psid = y.heading[1];
            let yaw_nm = y.yaw_nm[0];
            if !yaw_loop {
                assert_eq!(yaw_nm, 0.0, "tick {i}: no yaw torque without the yaw loop");
            }
            let ws = [
                (s[1] - half_base * psid) / (r * k[0]) - s[3],
                (s[1] + half_base * psid) / (r * k[1]) - s[3],
            ];
            let wheel_nm = [0.5 * (tr.u[i] - yaw_nm), 0.5 * (tr.u[i] + yaw_nm)];
            for w in 0..2 {
                let want = expected_duty(&sc.drive, w, wheel_nm[w], ws[w], supply);
                assert!(
                    (tr.duty[i][w] - want).abs() < 1e-9,
                    "yaw loop {yaw_loop}, yaw rate {yaw_rate}, wheels {scale:?}, tick {i} wheel \
                     {w}: duty {} vs {want}",
                    tr.duty[i][w]
                );
            }
        }
    }
}

#[test]
fn the_dc_motors_get_the_commanded_counts_over_the_pwm_resolution() {
    // the DC motors: each wheel's duty is its counts / resolution; above the deadband the
    // effective duty |d| - deadband gives T_i = (N eta K_t / R) eff_i V at zero speed, and
    // damping d_i = (N eta K_t / R) K_e N; delivered tau = sum T_i - sum d_i (xd/r - thd)
    let mut sc = tilted(1.0);
    sc.plant.initial_state = [0.0, 0.0, 0.05, 0.0];
    let motor = sc.drive.motor;
    let (deadband, battery_v) = (0.03, 11.1);
    sc.actuator = Actuator::DcMotor {
        motor,
        deadband_duty: deadband,
        battery_v,
        pwm_resolution_counts: sc.drive.pwm_resolution_counts,
    };
    let tr = simulate(&sc).unwrap();
    let top = sc.drive.pwm_resolution_counts as f64;
    let r = sc.plant.params.wheel_radius_m;
    let nm_per_v = motor.gear_ratio * motor.gear_efficiency * motor.torque_constant_nm_per_a
        / motor.resistance_ohm;
    let damping_one = nm_per_v * motor.back_emf_v_s_per_rad * motor.gear_ratio;
    let mut driven = 0;
    for (k, s) in tr.states.iter().enumerate() {
        assert_eq!(tr.faults[k], 0, "tick {k}");
        let mut torque = 0.0;
        for w in 0..2 {
            // the counts: the duty rounded half away from zero
            let counts = ((tr.duty[k][w] * top).abs() + 0.5).trunc() * tr.duty[k][w].signum();
            if counts != 0.0 {
                driven += 1;
            }
            let d = counts / top;
            let eff = if d.abs() > deadband {
                d.signum() * (d.abs() - deadband)
            } else {
                0.0
            };
            torque += nm_per_v * eff * battery_v;
        }
        let want = torque - 2.0 * damping_one * (s[1] / r - s[3]);
        assert!(
            (tr.wheel_torque[k] - want).abs() < 1e-9 * want.abs().max(1.0),
            "tick {k}: {} vs {want}",
            tr.wheel_torque[k]
        );
    }
    assert!(driven > 100, "the motors were driven: {driven}");
}

#[test]
fn a_batch_gives_each_scenario_its_own_summary_in_order() {
    let a = tilted(0.2);
    let mut b = tilted(0.35);
    b.plant.initial_state[2] = -0.05;
    let out = simulate_batch(&[a.clone(), b.clone()]).unwrap();
    assert_eq!(out.len(), 2);
    for (s, sc) in out.iter().zip([&a, &b]) {
        let tr: Trace = simulate(sc).unwrap();
        let n = tr.time.len();
        assert_eq!(s.ticks, sc.n_ticks() as u64);
        assert_eq!(n, sc.n_ticks());
        assert_eq!(s.final_state, tr.states[n - 1]);
        assert_eq!(s.last_time_s, tr.time[n - 1]);
        let max_theta = tr.states.iter().fold(0.0_f64, |m, x| m.max(x[2].abs()));
        assert_eq!(s.max_abs_theta, max_theta);
    }
    assert_eq!(out[0].ticks, 200);
    assert_eq!(out[1].ticks, 350);
    // a scenario the batch cannot run is named by its index
    let mut bad = tilted(0.2);
    bad.period_s = -1.0;
    let err = simulate_batch(&[a, bad]).unwrap_err();
    assert_eq!(err.0, 1);
}

#[test]
fn with_ideal_sensors_the_yaw_loop_reads_the_true_heading_and_turns_the_robot_back() {
    // the heading reference holds 0 (`HeadingProfile::Hold`); a robot started 0.3 rad off it,
    // at rest, is turned back by the yaw law `-(k_psi (psi - psi_ref) + k_r psid)`, which
    // only acts if the loop is handed the true heading: without it the heading stays put
    let mut sc = common::base(3.0);
    sc.yaw.enabled = true;
    sc.plant.initial_heading_rad = 0.3;
    let tr = simulate(&sc).unwrap();
    let first = tr.yaw.first().unwrap();
    let last = tr.yaw.last().unwrap();
    assert_eq!(first.heading[0], 0.3);
    // the loop's own view of the heading is the truth, tick by tick
    for (i, y) in tr.yaw.iter().enumerate() {
        assert_eq!(y.heading_estimate, y.heading, "tick {i}");
    }
    assert!(
        last.heading[0].abs() < 0.1 * 0.3,
        "heading {} after 3 s",
        last.heading[0]
    );
}
