//! The batch's vectorised lanes (`ismc_sim::batch`) at the corners the shared spread
//! (`tests/common`) leaves at their defaults: switching gains that grow with the speeds,
//! lean feedforward (a compensation torque), super-twisting gains, impulses exactly at the
//! tick tolerance, after a fall and two at once, a fast-spinning body (the stage steps past
//! the small-angle branch), saturation at speed, delays and substeps other than the spread's,
//! a group whose last chunk holds one robot, one-tick runs, and the robots the lanes refuse.
//! The oracle is the batch's documented contract: every summary bit for bit what
//! `ismc_sim::run` gives for the robot alone; and each summary field against its closed form
//! over the single runner's trace (`ismc_sim::simulate`).

#[allow(dead_code)] // only `base` is used here
mod common;
#[path = "common/summary.rs"]
mod summary;

use common::base;
use ismc_core::{Feedforward, Mode, Profile, Switching};
use ismc_sim::{
    scalar_reason, simulate, simulate_many, simulate_many_overrides, Actuator, BatchOptions,
    Friction, OverrideKey, Push, Scenario, Summary, LANES,
};
use summary::{alone, bits};

/// `got` is `want`: every field, the public floats by their bits.
#[track_caller]
fn same(got: &Summary, want: &Summary, what: &str) {
    assert_eq!(bits(got), bits(want), "{what}");
    assert_eq!(got, want, "{what}");
}

const LAWS: [(Mode, Switching); 5] = [
    (Mode::Lqr, Switching::Sign),
    (Mode::Ismc, Switching::Sign),
    (Mode::Ismc, Switching::Sat),
    (Mode::Ismc, Switching::Tanh),
    (Mode::Ismc, Switching::SuperTwisting),
];

/// Robot `j` of a law's group of `LANES + 1` (two chunks, the second of one robot).
fn corner(mode: Mode, sw: Switching, j: usize) -> Scenario {
    let f = j as f64;
    let mut sc = base(0.3);
    sc.controller.mode = mode;
    sc.controller.switching = sw;
    sc.controller.eps = 0.01 + 0.004 * f;
    sc.controller.rho.rho0 = 0.05 + 0.01 * f;
    // gains on |xdot| and |thetadot| (the default rho_x2 is 0)
    sc.controller.rho.rho_x2 = 0.2 * (j % 3) as f64;
    sc.controller.rho.rho_x4 = 0.1 * (j % 4) as f64;
    sc.controller.super_twisting.lambda = 1.0 + 0.1 * f;
    sc.controller.super_twisting.alpha = 10.0 + 2.0 * f;
    sc.plant.initial_state = [
        0.04 * f - 0.3,
        0.1 * (j % 5) as f64 - 0.2,
        0.12 - 0.015 * f,
        0.3 - 0.05 * f,
    ];
    match j % 4 {
        // a constant lean and compensation torque (gamma_c != 0)
        0 => {
            sc.reference.feedforward = Feedforward::Constant {
                theta_r_rad: 0.01 * (f - 8.0) / 8.0,
                gamma_c_nm: 0.06 * (8.0 - f) / 8.0,
            }
        }
        // travel with the friction feedforward
        1 => {
            sc.reference.feedforward = Feedforward::Travel {
                ground_viscous_ns_per_m: 0.5,
                ground_coulomb_n: 0.1 * f,
            };
            sc.reference.profile = Profile::RampHold {
                start_s: 0.05,
                end_s: 0.25,
                speed_mps: 0.2 - 0.03 * f,
            };
        }
        _ => {}
    }
    match j {
        // a body spinning fast: its stage steps (h thetadot / 2) are beyond 2e-3 rad
        5 => sc.plant.initial_state[3] = 6.0,
        6 => sc.plant.initial_state[3] = -9.0,
        // an impulse exactly at tick 100's tolerance (t + 1e-12), and one just after it
        // (applied at tick 101)
        7 => sc.plant.pushes.push(Push::Impulse {
            time_s: 100.0 * sc.period_s + 1e-12,
            delta_xdot_mps: 0.4,
        }),
        8 => sc.plant.pushes.push(Push::Impulse {
            time_s: (100.0 * sc.period_s + 1e-12).next_up(),
            delta_xdot_mps: 0.4,
        }),
        // two at once, given out of order
        9 => {
            sc.plant.pushes.push(Push::Impulse {
                time_s: 0.21,
                delta_xdot_mps: -0.2,
            });
            sc.plant.pushes.push(Push::Impulse {
                time_s: 0.2,
                delta_xdot_mps: 0.5,
            });
            sc.plant.pushes.push(Push::Impulse {
                time_s: 0.2,
                delta_xdot_mps: 0.25,
            });
        }
        // falls early, then an impulse (which a body on the ground does not take)
        10 => {
            sc.plant.initial_state[2] = 0.9;
            sc.plant.pushes.push(Push::Impulse {
                time_s: 0.2,
                delta_xdot_mps: 0.5,
            });
        }
        // slopes, friction
        11 => {
            sc.plant.slope_rad = -0.05;
            sc.plant.friction.joint_viscous_nms_per_rad = 0.02;
        }
        12 => {
            sc.plant.slope_rad = 0.04;
            sc.plant.friction.ground_viscous_ns_per_m = 0.3;
        }
        // saturating at speed (the back-EMF term of the duty counts)
        13 => {
            sc.safety.saturation_limit_ticks = 4;
            sc.drive.duty_max = 0.25;
            sc.plant.initial_state[1] = 1.5;
        }
        // the designer's model off, twice the same (the second shares the first's ZOH
        // terms), then a surface of its own
        14 | 15 => {
            sc.model.com_height_m *= 1.2;
            sc.model.body_mass_kg *= 0.9;
        }
        16 => sc.controller.s = [0.1, 0.3, 0.8, 1.0],
        _ => {}
    }
    sc
}

/// The lane robots: each law's group of `LANES + 1`, a few with delays and substeps of their
/// own, and one-tick runs.
fn corners() -> Vec<Scenario> {
    let mut out = Vec::new();
    for (mode, sw) in LAWS {
        for j in 0..=LANES {
            out.push(corner(mode, sw, j));
        }
    }
    for (k, (mode, sw)) in LAWS.into_iter().enumerate() {
        let mut sc = corner(mode, sw, 3 + k);
        sc.delay_ticks = 1 + k as u32;
        out.push(sc);
        let mut sc = corner(mode, sw, 4 + k);
        sc.substeps = 3;
        out.push(sc);
        let mut sc = corner(mode, sw, 7);
        sc.duration_s = sc.period_s;
        out.push(sc);
        out.push(speed_gain_only(mode, sw));
    }
    out
}

/// A robot whose switching gain grows with the speeds alone (`rho0 = 0`), which falls: on
/// the ground its speeds are 0, and so is `u1` (zeros between signs, which the sign count
/// skips).
fn speed_gain_only(mode: Mode, sw: Switching) -> Scenario {
    let mut sc = corner(mode, sw, 10);
    sc.controller.rho.rho0 = 0.0;
    sc.controller.rho.rho_x2 = 0.5;
    sc.controller.rho.rho_x4 = 0.2;
    sc
}

fn opts(threads: usize, avx2: bool) -> BatchOptions {
    BatchOptions {
        threads,
        vectorise: true,
        avx2,
    }
}

#[test]
fn the_corners_equal_the_single_runner_bit_for_bit() {
    let scs = corners();
    let want: Vec<Summary> = scs.iter().map(alone).collect();
    for o in [opts(2, true)] {
        let got = simulate_many(&scs, &o).expect("batch runs");
        assert!(got.vectorised.iter().all(|v| *v));
        for (i, s) in got.summaries.iter().enumerate() {
            same(s, &want[i], &format!("robot {i} ({o:?})"));
        }
    }
    // the corners mean something: robots fall, saturate, switch, and the two impulses
    // around the tolerance land on different ticks
    assert!(want.iter().any(|s| s.fallen));
    assert!(want.iter().filter(|s| !s.fallen).count() > 40);
    assert!(want
        .iter()
        .any(|s| s.faults & ismc_core::safety::fault::SATURATION != 0));
    assert!(want.iter().any(|s| s.u1_sign_changes > 3));
    assert_ne!(bits(&want[7]), bits(&want[8]));
}

#[test]
fn an_impulse_at_the_tolerance_lands_on_that_tick_and_one_past_it_on_the_next() {
    // section 5's impulses: applied at the first tick whose time t has time_s <= t + 1e-12
    for (j, tick) in [(7, 100), (8, 101)] {
        let sc = corner(Mode::Lqr, Switching::Sign, j);
        let tr = simulate(&sc).unwrap();
        let jump: Vec<f64> = (1..tr.states.len())
            .map(|k| tr.states[k][1] - tr.states[k - 1][1])
            .collect();
        // the largest change of speed from one tick to the next is the push, recorded at
        // the tick it is applied
        let (k, dv) = jump
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
            .unwrap();
        assert_eq!(k + 1, tick, "robot {j}");
        assert!((dv - 0.4).abs() < 0.05, "robot {j}: {dv}");
        let got = simulate_many(std::slice::from_ref(&sc), &opts(1, true)).unwrap();
        assert!(got.vectorised[0]);
        same(&got.summaries[0], &alone(&sc), "alone");
    }
}

#[test]
fn each_summary_field_is_its_closed_form_over_the_trace() {
    let scs: Vec<Scenario> = (0..=LANES)
        .map(|j| corner(Mode::Ismc, Switching::Sat, j))
        .chain([
            corner(Mode::Ismc, Switching::Sign, 13),
            speed_gain_only(Mode::Ismc, Switching::Sign),
        ])
        .collect();
    let got = simulate_many(&scs, &opts(1, true)).unwrap();
    for (i, sc) in scs.iter().enumerate() {
        assert!(got.vectorised[i]);
        let s = &got.summaries[i];
        let tr = simulate(sc).unwrap();
        let n = tr.time.len();
        assert_eq!(s.ticks, n as u64, "robot {i}");
        assert_eq!(s.first_time_s, 0.0);
        assert_eq!(s.last_time_s, (n - 1) as f64 * sc.period_s, "robot {i}");
        assert_eq!(s.final_state, tr.states[n - 1], "robot {i}");
        assert_eq!(s.final_x_ref, tr.x_ref[n - 1], "robot {i}");
        let max_th = tr.states.iter().map(|x| x[2].abs()).fold(0.0, f64::max);
        assert_eq!(s.max_abs_theta, max_th, "robot {i}");
        let max_u = tr.u.iter().map(|u| u.abs()).fold(0.0, f64::max);
        assert_eq!(s.max_abs_u, max_u, "robot {i}");
        let tv: f64 = tr.u.windows(2).map(|w| (w[1] - w[0]).abs()).sum();
        assert!(
            (s.u_total_variation - tv).abs() <= 1e-9 * tv.max(1.0),
            "robot {i}: {} {tv}",
            s.u_total_variation
        );
        let mse = tr
            .states
            .iter()
            .zip(&tr.x_ref)
            .map(|(x, r)| (x[0] - r[0]).powi(2))
            .sum::<f64>()
            / n as f64;
        assert!(
            (s.mse_position - mse).abs() <= 1e-9 * mse.max(1e-12),
            "robot {i}: {} {mse}",
            s.mse_position
        );
        // sign changes of u1, zeros skipped
        let signs: Vec<f64> = tr
            .u1
            .iter()
            .filter(|u| **u != 0.0)
            .map(|u| u.signum())
            .collect();
        let flips = signs.windows(2).filter(|w| w[0] != w[1]).count();
        assert_eq!(s.u1_sign_changes, flips as u64, "robot {i}");
        assert_eq!(s.faults, *tr.faults.last().unwrap(), "robot {i}");
        assert_eq!(s.fallen_at_s, tr.fallen_at_s, "robot {i}");
        assert_eq!(s.fallen, tr.fallen_at_s.is_some(), "robot {i}");
    }
    // robot 10 fell, robot 17 saturated; robot 18 fell, its u1 0 on the ground after a sign
    assert!(got.summaries[10].fallen);
    assert!(got.summaries[LANES + 1].faults & ismc_core::safety::fault::SATURATION != 0);
    let s = &got.summaries[LANES + 2];
    assert!(s.fallen, "{s:?}");
    let tr = simulate(&scs[LANES + 2]).unwrap();
    let n = tr.u1.len();
    assert!(tr.u1[n - 1] == 0.0 && tr.u1.iter().any(|u| *u != 0.0));
}

#[test]
fn robots_the_lanes_refuse_run_alone_and_name_their_key() {
    let mut cases: Vec<(Scenario, &str)> = Vec::new();
    let mut sc = corner(Mode::Ismc, Switching::Sat, 2);
    sc.plant.friction = Friction {
        ground_coulomb_n: 0.2,
        ..Default::default()
    };
    cases.push((sc, "plant.friction"));
    let mut sc = corner(Mode::Ismc, Switching::Sat, 2);
    sc.plant.friction.joint_coulomb_nm = 0.05;
    cases.push((sc, "plant.friction"));
    let mut sc = corner(Mode::Lqr, Switching::Sign, 3);
    sc.plant.backlash.width_rad = 0.02;
    cases.push((sc, "plant.backlash"));
    for mode in [Mode::Smc, Mode::Fuzzy] {
        let mut sc = base(0.3);
        sc.controller.mode = mode;
        sc.plant.initial_state[2] = 0.05;
        cases.push((sc, "controller.mode"));
    }
    let mut sc = base(0.3);
    sc.yaw.enabled = true;
    cases.push((sc, "yaw"));
    let mut sc = base(0.3);
    sc.plant.initial_heading_rad = 0.3;
    cases.push((sc, "yaw"));
    let mut sc = base(0.3);
    sc.actuator = Actuator::DcMotor {
        motor: Default::default(),
        deadband_duty: 0.0,
        battery_v: 12.0,
        pwm_resolution_counts: 1000,
    };
    cases.push((sc, "actuator"));
    let mut sc = base(0.3);
    sc.sensors = common::modelled_sensors(0.0);
    cases.push((sc, "sensors"));
    let mut sc = base(0.3);
    sc.plant.pushes.push(Push::Force {
        time_s: 0.1,
        force_n: 2.0,
        duration_s: 0.05,
    });
    cases.push((sc, "plant.pushes"));
    // and one the lanes take, among them
    let plain = corner(Mode::Ismc, Switching::Sat, 1);
    assert_eq!(scalar_reason(&plain), None);
    let mut scs: Vec<Scenario> = cases.iter().map(|c| c.0.clone()).collect();
    scs.push(plain);
    for (sc, key) in &cases {
        let why = scalar_reason(sc).unwrap_or_else(|| panic!("{key}: vectorised"));
        assert!(why.starts_with(key), "{key}: {why}");
    }
    for o in [opts(1, true), opts(2, true)] {
        let got = simulate_many(&scs, &o).unwrap();
        for (i, sc) in scs.iter().enumerate() {
            assert_eq!(got.vectorised[i], i + 1 == scs.len(), "robot {i}");
            same(&got.summaries[i], &alone(sc), &format!("robot {i}"));
        }
    }
    // the Coulomb robots differ from the same robots without the friction: running them in
    // the (frictionless) lanes would show
    let mut free = cases[0].0.clone();
    free.plant.friction = Friction::default();
    assert_ne!(bits(&alone(&free)), bits(&alone(&cases[0].0)));
}

#[test]
fn overrides_of_the_gains_the_spread_leaves_alone_equal_the_single_runner() {
    let mut base = corner(Mode::Ismc, Switching::Tanh, 2);
    base.reference.feedforward = Feedforward::Constant {
        theta_r_rad: 0.0,
        gamma_c_nm: 0.0,
    };
    let names = [
        "controller.rho.rho_x2",
        "controller.rho.rho_x4",
        "controller.eps",
        "plant.initial_state[1]",
    ];
    let keys: Vec<OverrideKey> = names
        .iter()
        .map(|k| OverrideKey::parse(k).unwrap())
        .collect();
    let robots = LANES + 3;
    let values: Vec<f64> = (0..robots)
        .flat_map(|i| {
            let f = i as f64;
            [0.1 * f, 0.5 - 0.02 * f, 0.005 + 0.002 * f, 0.3 - 0.04 * f]
        })
        .collect();
    let got = simulate_many_overrides(&base, &keys, &values, robots, &opts(2, true)).unwrap();
    for i in 0..robots {
        let mut sc = base.clone();
        for (k, v) in keys.iter().zip(&values[i * keys.len()..]) {
            k.set(&mut sc, *v);
        }
        assert!(got.vectorised[i]);
        same(&got.summaries[i], &alone(&sc), &format!("robot {i}"));
    }
}

#[test]
fn override_keys_print_their_name_and_a_wrong_count_says_how_many() {
    let key = OverrideKey::parse("controller.rho.rho_x2").unwrap();
    assert_eq!(format!("{key:?}"), "OverrideKey(controller.rho.rho_x2)");
    let keys = [
        OverrideKey::parse("plant.initial_state[2]").unwrap(),
        OverrideKey::parse("controller.eps").unwrap(),
        OverrideKey::parse("plant.slope_rad").unwrap(),
    ];
    let sc = base(0.1);
    let (i, e) =
        simulate_many_overrides(&sc, &keys, &[0.0; 10], 4, &BatchOptions::default()).unwrap_err();
    assert_eq!((i, e.key.as_str()), (0, "values"));
    assert!(
        e.message.contains("4 robots x 3 keys = 12 numbers, got 10"),
        "{}",
        e.message
    );
    let e = simulate_many_overrides(&sc, &keys, &[0.0; 12], 4, &BatchOptions::default());
    assert_eq!(e.unwrap().summaries.len(), 4);
}

#[test]
fn a_stage_step_of_exactly_2e_3_rad_takes_the_same_branch_in_both_runners() {
    // `plant::shifted`: a stage whose angle step `h k` is at most 2e-3 rad in magnitude takes
    // the Taylor series, a larger one `sin_cos`. At 1 kHz the first stage's step is
    // 0.5 * 0.001 * thetadot, exactly 2e-3 for thetadot = 4 rad/s (8 rad/s at two substeps):
    // the batch's lanes must choose as the single plant does, at the boundary itself.
    let mut scs = Vec::new();
    for (law, (mode, sw)) in LAWS.into_iter().enumerate() {
        for (thd, substeps) in [(4.0, 1), (-4.0, 1), (8.0, 2), (-8.0, 2)] {
            let mut sc = corner(mode, sw, 2 + law);
            sc.duration_s = 0.05;
            sc.substeps = substeps;
            sc.plant.initial_state[2] = 0.05 * law as f64 - 0.1;
            sc.plant.initial_state[3] = thd;
            assert_eq!(
                0.5 * (sc.period_s / substeps as f64) * thd,
                2e-3 * thd.signum()
            );
            scs.push(sc);
        }
    }
    let got = simulate_many(&scs, &opts(1, true)).unwrap();
    for (i, sc) in scs.iter().enumerate() {
        assert!(got.vectorised[i]);
        same(&got.summaries[i], &alone(sc), &format!("robot {i}"));
    }
}

#[test]
fn a_body_whose_tilt_lands_exactly_on_the_fall_angle_lies_down() {
    // "once |theta| reaches fall_angle_rad the body lies on the ground": a robot falling
    // freely, then the same robot with its fall angle set to the tilt it reaches at a tick K
    // (so the step into tick K ends exactly on the fall angle)
    for (mode, sw) in LAWS {
        let mut sc = corner(mode, sw, 10);
        sc.plant.fall_angle_rad = 1.5;
        let tr = simulate(&sc).unwrap();
        let k = tr
            .states
            .iter()
            .position(|x| x[2].abs() > 1.2)
            .expect("the body tips past 1.2 rad");
        let mut at = sc.clone();
        at.plant.fall_angle_rad = tr.states[k][2].abs();
        let want = alone(&at);
        assert!(want.fallen);
        assert_eq!(want.fallen_at_s, Some(tr.time[k]));
        assert_eq!(want.final_state[2], tr.states[k][2]);
        let got = simulate_many(&[at.clone(), sc.clone()], &opts(1, true)).unwrap();
        assert!(got.vectorised[0]);
        same(&got.summaries[0], &want, "on the fall angle");
        same(&got.summaries[1], &alone(&sc), "past it");
    }
}

#[test]
fn the_back_emf_alone_saturates_a_robot_cruising_at_its_reference_speed() {
    // an LQR robot already travelling at its ramp's speed, upright (the ramp started a second
    // before tick 0, from where it puts the robot at 0 m then): its error is about zero, and
    // so is its torque, and the duty is the back-EMF compensation's
    // K_e N (xdot / r - thetadot) / V_supply plus the deadband. With duty_max below that the
    // saturation fault trips on the back-EMF term alone; without the compensation the same
    // robot runs on. Both as `ismc_sim::run` gives them, lane for lane.
    let mut cruising = base(0.5);
    let v0 = 0.5;
    cruising.controller.mode = Mode::Lqr;
    cruising.plant.initial_state[1] = v0;
    cruising.reference.start_position_m = -v0;
    cruising.reference.profile = Profile::RampHold {
        start_s: -1.0,
        end_s: 10.0,
        speed_mps: v0,
    };
    let d = &cruising.drive;
    let wheel_speed = v0 / cruising.plant.params.wheel_radius_m;
    let emf_duty =
        d.motor.back_emf_v_s_per_rad * d.motor.gear_ratio * wheel_speed / d.nominal_battery_v;
    // the compensation alone is past the new limit by a margin the torque cannot close
    cruising.drive.duty_max = 0.8 * (emf_duty + d.deadband_duty);
    cruising.safety.saturation_limit_ticks = 1;
    assert!(cruising.drive.duty_max > 2.0 * cruising.drive.deadband_duty);
    let mut uncompensated = cruising.clone();
    uncompensated.drive.back_emf_compensation = false;
    let scs = [cruising, uncompensated];
    let want: Vec<Summary> = scs.iter().map(alone).collect();
    assert_ne!(
        want[0].faults & ismc_core::safety::fault::SATURATION,
        0,
        "the back-EMF term saturates the duty"
    );
    assert_eq!(want[1].faults, 0, "without it the same robot runs on");
    for o in [opts(1, true), opts(1, false)] {
        let got = simulate_many(&scs, &o).expect("batch runs");
        assert!(got.vectorised.iter().all(|v| *v), "{:?}", got.vectorised);
        for (i, s) in got.summaries.iter().enumerate() {
            same(s, &want[i], &format!("robot {i} ({o:?})"));
        }
    }
}
