//! The controller configuration's ranges at their edges, as the docs state them: a bound that
//! says `>= 0` takes 0 and refuses the next number below it, a bound that says `> 0` refuses
//! 0, and each refusal names its field. (`cargo mutants` found these edges untested: a `<`
//! made `<=` passed every test.)

use ismc_core::{ConfigError, Controller, ControllerConfig, Mode, PhysicalParams};

const T: f64 = 0.001;

fn check(cfg: &ControllerConfig) -> Result<(), ConfigError> {
    Controller::check(cfg, &PhysicalParams::default().linearize(), T)
}

/// The field an error names, for the errors that name one.
fn field(e: ConfigError) -> &'static str {
    match e {
        ConfigError::NonFinite(f) | ConfigError::NegativeGain(f) => f,
        ConfigError::OutOfRange { field, .. } => field,
        other => panic!("an error without a field: {other:?}"),
    }
}

#[test]
fn the_mode_names_are_the_scenario_files() {
    let names: Vec<&str> = Mode::ALL.iter().map(|m| m.name()).collect();
    assert_eq!(names, ["lqr", "ismc", "smc", "fuzzy"]);
}

#[test]
fn the_period_must_be_finite_and_above_zero() {
    let cfg = ControllerConfig::default();
    let lin = PhysicalParams::default().linearize();
    for bad in [0.0, -1e-3, f64::INFINITY, f64::NAN] {
        assert_eq!(
            Controller::check(&cfg, &lin, bad),
            Err(ConfigError::BadPeriod),
            "{bad}"
        );
        assert!(Controller::new(cfg, &lin, bad).is_err(), "{bad}");
    }
    assert_eq!(Controller::check(&cfg, &lin, f64::MIN_POSITIVE), Ok(()));
}

#[test]
fn the_super_twisting_gains_take_zero_and_refuse_below_it() {
    let ok = ControllerConfig::default();
    for (name, set) in [
        (
            "super_twisting.lambda",
            (|c: &mut ControllerConfig, v: f64| c.super_twisting.lambda = v)
                as fn(&mut ControllerConfig, f64),
        ),
        ("super_twisting.alpha", |c, v| c.super_twisting.alpha = v),
    ] {
        let mut cfg = ok;
        set(&mut cfg, 0.0);
        assert_eq!(check(&cfg), Ok(()), "{name} = 0");
        set(&mut cfg, -1e-9);
        assert_eq!(check(&cfg), Err(ConfigError::NegativeGain(name)));
        set(&mut cfg, f64::NAN);
        assert_eq!(check(&cfg), Err(ConfigError::NonFinite(name)));
    }
}

#[test]
fn the_smc_and_fuzzy_ranges_at_their_edges() {
    type Set = fn(&mut ControllerConfig, f64);
    // (field, setter, whether 0 is allowed)
    let cases: [(&str, Set, bool); 6] = [
        ("smc.eta", |c, v| c.smc.eta = v, true),
        ("smc.kappa", |c, v| c.smc.kappa = v, true),
        ("smc.boundary_layer", |c, v| c.smc.boundary_layer = v, false),
        (
            "fuzzy.theta_scale_rad",
            |c, v| c.fuzzy.theta_scale_rad = v,
            false,
        ),
        (
            "fuzzy.rate_scale_radps",
            |c, v| c.fuzzy.rate_scale_radps = v,
            false,
        ),
        (
            "fuzzy.torque_scale_nm",
            |c, v| c.fuzzy.torque_scale_nm = v,
            true,
        ),
    ];
    for (name, set, zero_ok) in cases {
        let mut cfg = ControllerConfig::default();
        set(&mut cfg, 0.0);
        if zero_ok {
            assert_eq!(check(&cfg), Ok(()), "{name} = 0 is allowed");
        } else {
            assert_eq!(field(check(&cfg).unwrap_err()), name, "{name} = 0");
        }
        set(&mut cfg, -1e-9);
        assert_eq!(field(check(&cfg).unwrap_err()), name, "{name} < 0");
        set(&mut cfg, f64::INFINITY);
        assert_eq!(field(check(&cfg).unwrap_err()), name, "{name} = inf");
        set(&mut cfg, 1e-9);
        assert_eq!(check(&cfg), Ok(()), "{name} > 0");
    }
    // the fuzzy outer gains take any finite number, of either sign
    for set in [
        (|c: &mut ControllerConfig, v: f64| c.fuzzy.position_gain = v) as Set,
        |c, v| c.fuzzy.velocity_gain = v,
    ] {
        let mut cfg = ControllerConfig::default();
        set(&mut cfg, -3.0);
        assert_eq!(check(&cfg), Ok(()));
        set(&mut cfg, f64::NAN);
        assert!(check(&cfg).is_err());
    }
}
