//! The estimator's position, wheel angles and speeds from the encoders, the gyro calibrator,
//! and the duty map's edges, against closed forms (`docs/ALGORITHMS.md` sections 2 and 4):
//! terms `cargo mutants` found no Rust test holding.

use core::f64::consts::PI;
use ismc_core::{
    DriveConfig, Estimator, EstimatorConfig, GyroCalibrator, MotorParams, SensorSample,
};

const T: f64 = 0.001;

fn level(counts: [i32; 2]) -> SensorSample {
    SensorSample {
        encoder_counts: counts,
        gyro_rad_s: [0.0; 3],
        accel_mps2: [0.0, 0.0, 9.81],
        battery_v: 11.1,
    }
}

#[test]
fn the_position_is_the_mean_wheel_angle_and_the_wheel_angles_are_the_counts() {
    // level and still: theta = 0, so x = r (phi_L + phi_R) / 2 with phi_i = sign_i (n_i - n0_i)
    // 2 pi / (counts per rev * gear), from the origin of the first sample
    let cfg = EstimatorConfig {
        encoder_sign: [1.0, -1.0],
        ..EstimatorConfig::default()
    };
    let per_count = 2.0 * PI / (cfg.encoder_counts_per_rev * cfg.gear_ratio);
    let mut e = Estimator::new(cfg, T);
    let first = e.update(&level([100, -50]));
    assert_eq!(first.state[0], 0.0);
    assert_eq!(e.wheel_angles_rad(), [0.0, 0.0]);
    let est = e.update(&level([100 + 300, -50 - 120]));
    let (phi_l, phi_r) = (300.0 * per_count, 120.0 * per_count);
    assert!((e.wheel_angles_rad()[0] - phi_l).abs() < 1e-15);
    assert!((e.wheel_angles_rad()[1] - phi_r).abs() < 1e-15);
    let want = cfg.wheel_radius_m * 0.5 * (phi_l + phi_r);
    assert!(
        (est.state[0] - want).abs() < 1e-12,
        "{} vs {want}",
        est.state[0]
    );
}

#[test]
fn the_speeds_are_the_differentiated_encoders_through_a_first_order_low_pass() {
    // Level and still (theta = 0), both wheels turning at constant rates, the right encoder
    // mounted the other way round: each tick the wheel angles grow by dphi_i, so the raw
    // speeds are dphi_i / T and r (dphi_L + dphi_R) / (2 T). The filter is a first-order
    // low-pass with cut-off f (EstimatorConfig::speed_cutoff_hz) started at 0, sampled at T:
    // its step response after k differentiated samples is 1 - exp(-2 pi f k T), the
    // continuous filter's at t = k T.
    let cfg = EstimatorConfig {
        encoder_sign: [1.0, -1.0],
        speed_cutoff_hz: 7.0,
        ..EstimatorConfig::default()
    };
    let per_count = 2.0 * PI / (cfg.encoder_counts_per_rev * cfg.gear_ratio);
    let (step_l, step_r) = (3, -5);
    let dphi = [3.0 * per_count, 5.0 * per_count];
    let raw_wheel = [dphi[0] / T, dphi[1] / T];
    let raw_x = cfg.wheel_radius_m * 0.5 * (dphi[0] + dphi[1]) / T;
    let mut e = Estimator::new(cfg, T);
    let first = e.update(&level([1000, 1000]));
    assert_eq!(first.state[1], 0.0);
    assert_eq!(first.wheel_speed_rad_s, [0.0, 0.0]);
    for k in 1..=200 {
        let est = e.update(&level([1000 + step_l * k, 1000 + step_r * k]));
        let gain = 1.0 - (-2.0 * PI * cfg.speed_cutoff_hz * k as f64 * T).exp();
        if [1, 2, 10, 57, 200].contains(&k) {
            let close = |got: f64, want: f64| (got - want).abs() <= 1e-12 * want.abs();
            assert!(
                close(est.state[1], gain * raw_x),
                "k {k}: xdot {} vs {}",
                est.state[1],
                gain * raw_x
            );
            for i in 0..2 {
                let (got, want) = (est.wheel_speed_rad_s[i], gain * raw_wheel[i]);
                assert!(close(got, want), "k {k}: wheel {i} speed {got} vs {want}");
            }
        }
    }
}

#[test]
fn the_gyro_calibrator_counts_its_samples_and_averages_them() {
    let mut c = GyroCalibrator::default();
    assert_eq!(c.count(), 0);
    assert_eq!(c.bias(), None);
    for v in [0.02, 0.03, -0.01, 0.04] {
        c.add(v);
    }
    assert_eq!(c.count(), 4);
    let mean = (0.02 + 0.03 - 0.01 + 0.04) / 4.0;
    assert!((c.bias().unwrap() - mean).abs() < 1e-17);
}

fn drive() -> DriveConfig {
    // 1 V per N m at the wheel (R = kt = N = eta = 1), no deadband, no back-EMF term, an 8 V
    // supply: a wheel torque of 4 N m is a duty of exactly 0.5
    DriveConfig {
        motor: MotorParams {
            resistance_ohm: 1.0,
            torque_constant_nm_per_a: 1.0,
            back_emf_v_s_per_rad: 0.0,
            gear_ratio: 1.0,
            gear_efficiency: 1.0,
        },
        duty_max: 0.5,
        deadband_duty: 0.0,
        battery_compensation: false,
        nominal_battery_v: 8.0,
        back_emf_compensation: false,
        ..DriveConfig::default()
    }
}

#[test]
fn a_duty_of_exactly_the_limit_is_not_saturated_and_beyond_it_is() {
    let d = drive();
    assert_eq!(d.validate(), Ok(()));
    // u is split in halves over the wheels: u = 8 N m gives 4 N m a wheel
    for sign in [1.0, -1.0] {
        let at = d.torque_to_duty(sign * 8.0, 0.0, [0.0; 2], 8.0);
        assert_eq!(at.duty, [sign * 0.5; 2]);
        assert!(!at.saturated, "exactly at the limit ({sign})");
        let over = d.torque_to_duty(sign * 8.001, 0.0, [0.0; 2], 8.0);
        assert_eq!(over.duty, [sign * 0.5; 2]);
        assert!(over.saturated, "beyond the limit ({sign})");
    }
}

#[test]
fn each_motor_field_out_of_range_is_refused_by_its_name() {
    let ok = drive();
    type Set = fn(&mut MotorParams);
    let cases: [(&str, Set); 6] = [
        ("motor.resistance_ohm", |m| m.resistance_ohm = 0.0),
        ("motor.torque_constant_nm_per_a", |m| {
            m.torque_constant_nm_per_a = -0.1
        }),
        ("motor.back_emf_v_s_per_rad", |m| {
            m.back_emf_v_s_per_rad = -1e-6
        }),
        ("motor.gear_ratio", |m| m.gear_ratio = f64::NAN),
        ("motor.gear_efficiency", |m| m.gear_efficiency = 1.5),
        ("motor.gear_efficiency", |m| m.gear_efficiency = 0.0),
    ];
    for (field, set) in cases {
        let mut motor = ok.motor;
        set(&mut motor);
        assert_eq!(motor.validate().expect_err(field).field, field);
        let cfg = DriveConfig { motor, ..ok };
        assert_eq!(cfg.validate().expect_err(field).field, field);
    }
    // a motor without back-EMF is allowed (non-negative)
    assert_eq!(ok.motor.validate(), Ok(()));
}
