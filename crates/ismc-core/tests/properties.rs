//! Properties of the control step that must hold for any input.

use ismc_core::{Controller, ControllerConfig, Mode, PhysicalParams, Switching, SwitchingGain};
use proptest::prelude::*;

fn config(mode: Mode, switching: Switching, eps: f64, rho: (f64, f64, f64)) -> ControllerConfig {
    ControllerConfig {
        mode,
        switching,
        eps,
        rho: SwitchingGain {
            rho0: rho.0,
            rho_x2: rho.1,
            rho_x4: rho.2,
        },
        ..Default::default()
    }
}

proptest! {
    /// The step never panics, and for finite inputs gives finite outputs with
    /// |u1| <= rho(x) and u = u0 + u1 exactly.
    #[test]
    fn step_is_total_and_bounded(
        xs in prop::collection::vec(prop::array::uniform4(-10.0f64..10.0), 1..50),
        sw in 0usize..3,
        eps in 1e-4f64..1.0,
        rho in (0.0f64..3.0, 0.0f64..1.0, 0.0f64..1.0),
    ) {
        let switching = [Switching::Sign, Switching::Sat, Switching::Tanh][sw];
        let lin = PhysicalParams::default().linearize();
        let mut c = Controller::new(config(Mode::Ismc, switching, eps, rho), &lin, 0.001).unwrap();
        for x in &xs {
            let o = c.step(x, &[0.0; 4], 0.0);
            prop_assert!(o.u.is_finite() && o.sigma.is_finite());
            let bound = rho.0 + rho.1 * x[1].abs() + rho.2 * x[3].abs();
            prop_assert!(o.u1.abs() <= bound + 1e-12);
            prop_assert_eq!(o.u, o.u0 + o.u1);
        }
    }

    /// Same inputs, same outputs, bit for bit (replay).
    #[test]
    fn step_is_deterministic(xs in prop::collection::vec(prop::array::uniform4(-1.0f64..1.0), 1..30)) {
        let lin = PhysicalParams::default().linearize();
        let cfg = ControllerConfig::default();
        let mut a = Controller::new(cfg, &lin, 0.001).unwrap();
        let mut b = Controller::new(cfg, &lin, 0.001).unwrap();
        for x in &xs {
            let (oa, ob) = (a.step(x, &[0.0; 4], 0.1), b.step(x, &[0.0; 4], 0.1));
            prop_assert_eq!(oa.u.to_bits(), ob.u.to_bits());
            prop_assert_eq!(oa.sigma.to_bits(), ob.sigma.to_bits());
        }
    }
}

/// Non-finite inputs do not panic (the safety monitor catches them downstream).
#[test]
fn nan_input_does_not_panic() {
    let lin = PhysicalParams::default().linearize();
    let mut c = Controller::new(ControllerConfig::default(), &lin, 0.001).unwrap();
    let o = c.step(&[f64::NAN, 0.0, f64::INFINITY, 0.0], &[0.0; 4], 0.0);
    assert!(!o.u.is_finite());
}

/// On the sliding surface the plant follows the nominal model: driving the
/// nominal discrete model itself with u keeps sigma at zero (to rounding).
#[test]
fn sigma_stays_zero_on_the_nominal_discrete_model() {
    let model = PhysicalParams::default();
    let lin = model.linearize();
    let d = lin.discretize(0.001);
    let cfg = config(Mode::Lqr, Switching::Sign, 0.01, (0.0, 0.0, 0.0));
    let mut c = Controller::new(cfg, &lin, 0.001).unwrap();
    let mut x = [0.0, 0.0, 0.1, 0.0];
    for _ in 0..5000 {
        let o = c.step(&x, &[0.0; 4], 0.0);
        assert!(o.sigma.abs() < 1e-12, "sigma {}", o.sigma);
        let mut nx = [0.0; 4];
        for i in 0..4 {
            for j in 0..4 {
                nx[i] += d.phi[i][j] * x[j];
            }
            nx[i] += d.gamma[i] * o.u0;
        }
        x = nx;
    }
}

#[test]
fn errors_print_what_was_wrong_and_what_is_allowed() {
    use ismc_core::ConfigError;
    let lin = PhysicalParams::default().linearize();
    let e = Controller::new(
        config(Mode::Ismc, Switching::Sign, 0.01, (-1.0, 0.0, 0.0)),
        &lin,
        1e-3,
    )
    .unwrap_err();
    assert_eq!(e, ConfigError::NegativeGain("rho0"));
    assert_eq!(
        e.to_string(),
        "rho0: switching-gain coefficients must be >= 0"
    );
    assert_eq!(
        ConfigError::BadPeriod.to_string(),
        "the control period must be a finite number of seconds > 0"
    );
    let bad = PhysicalParams {
        body_mass_kg: f64::NAN,
        ..Default::default()
    };
    assert_eq!(
        bad.validate().unwrap_err().to_string(),
        "body_mass_kg must be a finite number > 0, got NaN"
    );
    // each config type's validate() names its field and what is allowed
    let drive = ismc_core::DriveConfig {
        deadband_duty: 0.96,
        ..Default::default()
    };
    assert_eq!(
        drive.validate().unwrap_err().to_string(),
        "deadband_duty must be below duty_max, got 0.96"
    );
    let est = ismc_core::EstimatorConfig {
        accel_pitch_offset_rad: 0.6,
        ..Default::default()
    };
    assert_eq!(
        est.validate().unwrap_err().to_string(),
        "accel_pitch_offset_rad must be in [-0.5, 0.5] rad, got 0.6"
    );
    let safety = ismc_core::SafetyConfig {
        tilt_limit_rad: 0.0,
        ..Default::default()
    };
    assert_eq!(
        safety.validate().unwrap_err().to_string(),
        "tilt_limit_rad must be a finite number > 0, got 0"
    );
    // and the loop names the section
    let cfg = ismc_core::LoopConfig {
        period_s: 0.001,
        model: PhysicalParams::default(),
        controller: ismc_core::ControllerConfig::default(),
        reference: ismc_core::ReferenceConfig::default(),
        drive: ismc_core::DriveConfig::default(),
        estimator: est,
        safety: ismc_core::SafetyConfig::default(),
        yaw: ismc_core::YawConfig::default(),
    };
    assert_eq!(
        ismc_core::BalanceLoop::new(&cfg).unwrap_err().to_string(),
        "estimator.accel_pitch_offset_rad must be in [-0.5, 0.5] rad, got 0.6"
    );
    // every default is valid
    assert!(ismc_core::LoopConfig {
        estimator: ismc_core::EstimatorConfig::default(),
        ..cfg
    }
    .validate()
    .is_ok());
}
