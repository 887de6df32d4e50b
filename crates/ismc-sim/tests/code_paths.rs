//! `run` compiled twice: its AVX2 code (on a CPU that has AVX2, as this project's machines do)
//! against its baseline code (`run_baseline`), every column of every tick bit for bit, over the
//! spread of robots the batch tests use and the plant's and the loop's other paths (the yaw
//! loop with a setpoint script, DC motors, backlash, unequal wheels, the SMC and fuzzy laws).

mod common;

use ismc_core::{Mode, MotorParams};
use ismc_sim::{run, run_baseline, run_uses_avx2, Actuator, Scenario, Setpoint, Trace};

/// Every number of a trace, floats by their bits (so NaN and -0 count), in one list.
fn bits(t: &Trace) -> Vec<u64> {
    let mut out = Vec::new();
    let f = |v: &f64| v.to_bits();
    out.extend(t.time.iter().map(f));
    for rows in [&t.states, &t.estimates, &t.x_ref] {
        out.extend(rows.iter().flatten().map(f));
    }
    for col in [&t.u, &t.u0, &t.u1, &t.sigma, &t.gamma_c, &t.wheel_torque] {
        out.extend(col.iter().map(f));
    }
    out.extend(t.duty.iter().flatten().map(f));
    out.extend(t.faults.iter().map(|v| u64::from(*v)));
    out.push(t.fallen_at_s.map_or(u64::MAX, |v| v.to_bits()));
    for y in &t.yaw {
        let nums = [
            y.heading,
            y.world_xy,
            y.heading_estimate,
            y.heading_ref,
            y.yaw_nm,
        ];
        out.extend(nums.iter().flatten().map(f));
        out.push(y.v_ref_mps.to_bits());
        out.push(u64::from(y.yaw_limited));
    }
    out
}

fn traced(sc: &Scenario, baseline: bool) -> Trace {
    let mut t = Trace::for_scenario(sc, sc.n_ticks());
    if baseline {
        run_baseline(sc, &mut t).expect("scenario runs");
    } else {
        run(sc, &mut t).expect("scenario runs");
    }
    t
}

/// The robots beyond the batch spread: the paths of the plant and the loop it leaves out.
fn others() -> Vec<Scenario> {
    let mut out = Vec::new();
    // the yaw loop, turning on a setpoint script, from modelled sensors
    let mut turning = common::base(1.5);
    turning.yaw.enabled = true;
    turning.setpoints = vec![
        Setpoint {
            t_s: 0.1,
            v_mps: 0.2,
            omega_radps: 0.8,
        },
        Setpoint {
            t_s: 0.9,
            v_mps: 0.0,
            omega_radps: -0.5,
        },
    ];
    let mut sensed = turning.clone();
    sensed.sensors = common::modelled_sensors(0.003);
    out.push(turning);
    out.push(sensed);
    // DC motors from a battery, through the duty mapping's counts
    let mut motors = common::base(1.0);
    motors.actuator = Actuator::DcMotor {
        motor: MotorParams::default(),
        deadband_duty: 0.03,
        battery_v: 11.1,
        pwm_resolution_counts: 1000,
    };
    motors.plant.initial_state[2] = 0.08;
    out.push(motors);
    // drivetrain backlash, and wheels of unequal radius (the per-wheel forces)
    let mut backlash = common::base(1.0);
    backlash.plant.backlash.width_rad = 0.02;
    backlash.plant.initial_state[2] = 0.05;
    out.push(backlash);
    let mut unequal = common::base(1.0);
    unequal.plant.wheel_radius_scale = [1.0, 1.02];
    unequal.plant.initial_state[2] = 0.05;
    out.push(unequal);
    // the conventional SMC and the fuzzy stand-in
    for mode in [Mode::Smc, Mode::Fuzzy] {
        let mut sc = common::base(1.0);
        sc.controller.mode = mode;
        sc.plant.initial_state[2] = 0.1;
        out.push(sc);
    }
    out
}

#[test]
fn the_avx2_code_gives_the_baseline_codes_trace_bit_for_bit() {
    let scs: Vec<Scenario> = common::spread().into_iter().chain(others()).collect();
    let mut turned = 0;
    for (i, sc) in scs.iter().enumerate() {
        let fast = traced(sc, false);
        let base = traced(sc, true);
        assert_eq!(
            fast.time.len(),
            sc.n_ticks(),
            "robot {i}: every tick recorded"
        );
        assert!(
            bits(&fast) == bits(&base),
            "robot {i}: the two codes differ"
        );
        turned += usize::from(!fast.yaw.is_empty());
    }
    // the comparison covered the yaw side too, and the runs did something
    assert!(turned >= 3, "{turned} runs kept the yaw side");
    let moved = scs
        .iter()
        .filter(|sc| traced(sc, false).states.iter().any(|s| s[0] != 0.0))
        .count();
    assert!(moved > scs.len() / 2);
}

#[test]
fn run_takes_the_avx2_code_exactly_where_the_cpu_has_it() {
    #[cfg(target_arch = "x86_64")]
    assert_eq!(run_uses_avx2(), std::arch::is_x86_feature_detected!("avx2"));
    #[cfg(not(target_arch = "x86_64"))]
    assert!(!run_uses_avx2());
}
