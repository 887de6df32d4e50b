//! The reference generator's heading profile, the setpoint shaper's arrival and the range
//! checks of the configurations at their edges, against the docs' closed forms and stated
//! ranges (`cargo mutants` found these untested).

use ismc_core::reference::{theta_r_drive, HeadingProfile, ReferenceGenerator, Shaper};
use ismc_core::{
    DriveConfig, EstimatorConfig, PhysicalParams, ReferenceConfig, SetpointLimits, YawConfig,
};

#[test]
fn the_heading_step_holds_zero_until_its_time_and_its_value_from_then_on() {
    let cfg = ReferenceConfig {
        heading: HeadingProfile::Step {
            time_s: 2.0,
            heading_rad: 0.8,
        },
        ..ReferenceConfig::default()
    };
    let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
    assert_eq!(g.plan_heading(1.999), 0.0);
    assert_eq!(g.plan_heading(2.0), 0.8);
    assert_eq!(g.sample(2.5, &[0.0; 4]).heading_rad, 0.8);
    assert_eq!(g.sample(0.5, &[0.0; 4]).heading_rad, 0.0);
    // set_config is a generator built for the new configuration
    let mut h = ReferenceGenerator::new(ReferenceConfig::default(), PhysicalParams::default());
    assert_eq!(h.plan_heading(3.0), 0.0);
    h.set_config(cfg);
    assert_eq!(h.plan_heading(3.0), 0.8);
    assert_eq!(h.sample(3.0, &[0.0; 4]), g.sample(3.0, &[0.0; 4]));
}

#[test]
fn a_shaper_close_to_its_target_arrives_in_one_step_at_the_rate_it_took() {
    // |e| <= j dt^2, |e - rate dt| <= j dt^2 and |rate| <= j dt: the last step lands on the
    // target with the rate e / dt (docs/ALGORITHMS.md section 7.1)
    let (dt, jerk) = (1e-3, 2.0);
    let mut s = Shaper::default();
    assert!(s.at_rest());
    s.step(1e-9, 0.5, jerk, dt);
    assert_eq!(s.value, 1e-9);
    assert_eq!(s.rate, 1e-9 / dt);
    assert_eq!(s.integral, 1e-9 * dt);
    assert!(!s.at_rest());
    // far from it: the rate grows by at most j dt a step
    let mut far = Shaper::default();
    far.step(1.0, 0.5, jerk, dt);
    assert_eq!(far.rate, jerk * dt);
    assert!(!far.at_rest());
    // a value at zero with a rate is not at rest either
    let moving = Shaper {
        rate: 0.1,
        ..Shaper::default()
    };
    assert!(!moving.at_rest());
}

#[test]
fn standing_still_needs_no_lean() {
    // f_r(0) = 0 (sgn 0 = 0): no Coulomb term at standstill
    let m = PhysicalParams::default();
    assert_eq!(theta_r_drive(&m, 0.0, 0.0, 0.5, 1.0), 0.0);
    assert!(theta_r_drive(&m, 1e-6, 0.0, 0.5, 1.0) > 0.0);
}

#[test]
fn each_setpoint_limit_and_heading_field_is_refused_by_its_name() {
    let ok = SetpointLimits::default();
    assert_eq!(ok.validate(), Ok(()));
    type Set = fn(&mut SetpointLimits);
    let cases: [(&str, Set); 7] = [
        ("limits.max_speed_mps", |l| l.max_speed_mps = 0.0),
        ("limits.max_accel_mps2", |l| l.max_accel_mps2 = -1.0),
        ("limits.max_jerk_mps3", |l| l.max_jerk_mps3 = f64::NAN),
        ("limits.max_yaw_rate_radps", |l| l.max_yaw_rate_radps = 0.0),
        ("limits.max_yaw_accel_radps2", |l| {
            l.max_yaw_accel_radps2 = f64::INFINITY
        }),
        ("limits.max_yaw_jerk_radps3", |l| {
            l.max_yaw_jerk_radps3 = 0.0
        }),
        ("limits.deadman_s", |l| l.deadman_s = -0.5),
    ];
    for (field, set) in cases {
        let mut limits = ok;
        set(&mut limits);
        assert_eq!(limits.validate().expect_err(field).field, field);
        let cfg = ReferenceConfig {
            limits,
            ..ReferenceConfig::default()
        };
        assert_eq!(cfg.validate().expect_err(field).field, field);
    }
    for (field, heading) in [
        (
            "heading.time_s",
            HeadingProfile::Step {
                time_s: f64::NAN,
                heading_rad: 0.1,
            },
        ),
        (
            "heading.heading_rad",
            HeadingProfile::Step {
                time_s: 1.0,
                heading_rad: f64::INFINITY,
            },
        ),
    ] {
        let cfg = ReferenceConfig {
            heading,
            ..ReferenceConfig::default()
        };
        assert_eq!(cfg.validate().expect_err(field).field, field);
    }
}

#[test]
fn the_shared_range_checks_at_their_edges() {
    // (0, 1]: duty_max and the gear efficiency; [0, 1): the deadband; >= 1: the PWM counts;
    // 1 or -1: every sign
    let d = DriveConfig::default();
    let field = |r: Result<(), ismc_core::InvalidParam>| r.expect_err("refused").field;
    for (v, ok) in [(0.0, false), (1e-9, true), (1.0, true), (1.0 + 1e-9, false)] {
        let cfg = DriveConfig {
            duty_max: v,
            deadband_duty: 0.0,
            ..d
        };
        assert_eq!(cfg.validate().is_ok(), ok, "duty_max {v}");
    }
    for (v, ok) in [(-1e-9, false), (0.0, true), (0.999, true), (1.0, false)] {
        let cfg = DriveConfig {
            duty_max: 1.0,
            deadband_duty: v,
            ..d
        };
        assert_eq!(cfg.validate().is_ok(), ok, "deadband_duty {v}");
    }
    let zero_counts = DriveConfig {
        pwm_resolution_counts: 0,
        ..d
    };
    assert_eq!(field(zero_counts.validate()), "pwm_resolution_counts");
    let one_count = DriveConfig {
        pwm_resolution_counts: 1,
        ..d
    };
    assert_eq!(one_count.validate(), Ok(()));
    for (v, ok) in [(1.0, true), (-1.0, true), (0.0, false), (-0.5, false)] {
        let drive = DriveConfig {
            motor_sign: [1.0, v],
            ..d
        };
        assert_eq!(drive.validate().is_ok(), ok, "motor_sign {v}");
        let est = EstimatorConfig {
            gyro_sign: v,
            ..EstimatorConfig::default()
        };
        assert_eq!(est.validate().is_ok(), ok, "gyro_sign {v}");
        let yaw = YawConfig {
            gyro_sign: v,
            ..YawConfig::default()
        };
        assert_eq!(yaw.validate().is_ok(), ok, "yaw.gyro_sign {v}");
    }
    // the message without the field: what is allowed and what was given
    let e = zero_counts.validate().unwrap_err();
    assert_eq!(e.message().to_string(), "must be >= 1, got 0");
    assert_eq!(e.to_string(), "pwm_resolution_counts must be >= 1, got 0");
}
