//! The DC motor model and the seeded generator against their closed forms and published
//! references: a scenario's modelled motors carry its figures and the plant's wiring; a
//! driven channel gives `N eta K_t / R` times the volts beyond the deadband, scaled by its
//! motor constant `k`, and damps (driven or braked) with `N^2 eta K_t K_e / R` times `k^2`;
//! the generator is SplitMix64 (its published outputs for seeds 0 and 1 234 567, and an
//! independent implementation over many seeds), its uniform the top 53 bits plus a half over
//! `2^53`, its normal the Box-Muller pair.

use ismc_core::MotorParams;
use ismc_sim::actuator::{DcMotorModel, WheelDrive};
use ismc_sim::rng::Rng;
use ismc_sim::{Actuator, Scenario};

/// A motor whose every figure differs from 1 and from the others.
fn motor() -> MotorParams {
    MotorParams {
        resistance_ohm: 2.5,
        torque_constant_nm_per_a: 0.012,
        back_emf_v_s_per_rad: 0.014,
        gear_ratio: 25.0,
        gear_efficiency: 0.8,
    }
}

#[test]
fn a_scenarios_modelled_motors_carry_its_figures_and_the_plants_wiring() {
    let mut sc = Scenario {
        actuator: Actuator::IdealTorque,
        ..Scenario::default()
    };
    assert_eq!(DcMotorModel::for_scenario(&sc), None);

    sc.actuator = Actuator::DcMotor {
        motor: motor(),
        deadband_duty: 0.07,
        battery_v: 11.1,
        pwm_resolution_counts: 800,
    };
    sc.plant.motor_reversed = [false, true];
    sc.plant.motor_constant_scale = [0.97, 1.04];
    assert_eq!(
        DcMotorModel::for_scenario(&sc),
        Some(DcMotorModel {
            motor: motor(),
            deadband_duty: 0.07,
            battery_v: 11.1,
            pwm_resolution_counts: 800,
            reversed: [false, true],
            constant_scale: [0.97, 1.04],
        })
    );
}

fn close(got: f64, want: f64, what: &str) {
    assert!(
        (got - want).abs() <= 1e-12 * want.abs().max(1e-3),
        "{what}: {got} against {want}"
    );
}

#[test]
fn a_channel_gives_volts_beyond_the_deadband_times_torque_per_volt_and_scaled_damping() {
    let m = motor();
    let (deadband, battery) = (0.05, 11.0);
    let dc = DcMotorModel {
        motor: m,
        deadband_duty: deadband,
        battery_v: battery,
        pwm_resolution_counts: 1000,
        reversed: [false; 2],
        constant_scale: [1.0, 1.3],
    };
    // at zero speed the winding carries V/R, the shaft gives K_t V / R, the wheel N eta times
    // that; turning at w the winding sees the back-EMF K_e N w against it, which takes
    // K_t K_e N w / R off the shaft and N eta times that off the wheel. A motor constant k
    // scales K_t and K_e alike.
    let per_volt = m.gear_ratio * m.gear_efficiency * m.torque_constant_nm_per_a / m.resistance_ohm;
    let damping = per_volt * m.back_emf_v_s_per_rad * m.gear_ratio;
    close(per_volt, 25.0 * 0.8 * 0.012 / 2.5, "the figures");
    close(
        dc.damping_one_nms_per_rad(),
        damping,
        "damping of one channel",
    );
    for (wheel, k) in [(0, 1.0), (1, 1.3)] {
        for duty in [0.5, -0.5, 1.0, -0.26] {
            let got = dc.channel(wheel, WheelDrive::Duty(duty));
            let beyond = duty.signum() * (duty.abs() - deadband);
            close(
                got.torque_nm,
                per_volt * k * beyond * battery,
                &format!("torque of wheel {wheel} at duty {duty}"),
            );
            close(
                got.emf_damping_nms_per_rad,
                damping * k * k,
                &format!("damping of wheel {wheel} driven"),
            );
        }
        // within the deadband: no torque, the same damping
        let got = dc.channel(wheel, WheelDrive::Duty(0.04));
        assert_eq!(got.torque_nm, 0.0);
        close(got.emf_damping_nms_per_rad, damping * k * k, "in the band");
        // braked: the shorted winding damps with k^2 as well, and drives nothing
        let got = dc.channel(wheel, WheelDrive::Brake);
        assert_eq!(got.torque_nm, 0.0);
        close(
            got.emf_damping_nms_per_rad,
            damping * k * k,
            &format!("damping of wheel {wheel} braked"),
        );
        // coasting: the winding is open
        let got = dc.channel(wheel, WheelDrive::Coast);
        assert_eq!((got.torque_nm, got.emf_damping_nms_per_rad), (0.0, 0.0));
    }
}

/// SplitMix64 written from its definition in another form: the state after `k` calls is
/// `seed + k * gamma` (mod 2^64), and the output is that state through the finaliser.
fn splitmix64(seed: u64, k: u64) -> u64 {
    const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;
    let z = seed.wrapping_add(k.wrapping_mul(GAMMA));
    let z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    let z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[test]
fn next_u64_gives_the_published_splitmix64_outputs() {
    // the reference outputs of splitmix64.c (Vigna) for seeds 0 and 1234567
    let published: [(u64, [u64; 3]); 2] = [
        (
            0,
            [
                0xE220_A839_7B1D_CDAF,
                0x6E78_9E6A_A1B9_65F4,
                0x06C4_5D18_8009_454F,
            ],
        ),
        (
            1_234_567,
            [
                6457827717110365317,
                3203168211198807973,
                9817491932198370423,
            ],
        ),
    ];
    for (seed, want) in published {
        let mut r = Rng::new(seed);
        let got = [r.next_u64(), r.next_u64(), r.next_u64()];
        assert_eq!(got, want, "seed {seed}");
    }
    // and over many seeds, the wrapping edge included, and many calls
    for seed in [
        1,
        42,
        0xDEAD_BEEF,
        u64::MAX,
        u64::MAX - 0x9E37_79B9_7F4A_7C14,
    ] {
        let mut r = Rng::new(seed);
        for k in 1..=1000 {
            assert_eq!(r.next_u64(), splitmix64(seed, k), "seed {seed} call {k}");
        }
    }
}

#[test]
fn uniform_is_the_top_53_bits_plus_a_half_over_two_to_the_53() {
    let two53 = 9_007_199_254_740_992.0; // 2^53
    for seed in [0, 7, 1_234_567] {
        let mut r = Rng::new(seed);
        for k in 1..=1000 {
            let u = r.uniform();
            let top = (splitmix64(seed, k) >> 11) as f64;
            // both the scaling by 2^-53 and the division by 2^53 are exact
            assert_eq!(u.to_bits(), ((top + 0.5) / two53).to_bits(), "seed {seed}");
            assert!(u > 0.0 && u < 1.0);
        }
    }
}

#[test]
fn normal_draws_are_box_muller_pairs_of_two_uniforms() {
    let two53 = 9_007_199_254_740_992.0;
    let uniform = |seed: u64, k: u64| ((splitmix64(seed, k) >> 11) as f64 + 0.5) / two53;
    for seed in [3, 99] {
        let mut r = Rng::new(seed);
        for pair in 0..200u64 {
            let (u1, u2) = (uniform(seed, 2 * pair + 1), uniform(seed, 2 * pair + 2));
            let rad = (-2.0 * u1.ln()).sqrt();
            let ang = 2.0 * std::f64::consts::PI * u2;
            let (a, b) = (r.normal(), r.normal());
            assert!(
                (a - rad * ang.cos()).abs() < 1e-12,
                "seed {seed} pair {pair}"
            );
            assert!(
                (b - rad * ang.sin()).abs() < 1e-12,
                "seed {seed} pair {pair}"
            );
        }
    }
}
