//! The conventional SMC and the fuzzy PD stand-in against `docs/ALGORITHMS.md` sections 3.1
//! and 3.2, written again here from the text: the surface and its equivalent control from the
//! designer's `A0` and `g0`, the clamped reaching law, the triangles, the rule table's closed
//! form `clamp(i + j - 4, -2, 2) / 2` and the weighted mean. The Python oracle
//! (`tests/test_controller_family.py`) holds the same laws to 1e-12 through the bindings; this
//! holds the core itself, so that `cargo mutants` over `ismc-core` sees them.

use ismc_core::control::{FUZZY_CENTRES, FUZZY_RULES};
use ismc_core::{Controller, ControllerConfig, FuzzyGains, Mode, PhysicalParams, SmcGains};

const T: f64 = 0.001;

/// States and references that put every term of both laws to work: inside and outside the
/// SMC boundary layer, both fuzzy inputs in the interior, at a clamp, and between two sets.
fn cases() -> Vec<([f64; 4], [f64; 4], f64)> {
    vec![
        ([0.01, -0.02, 0.03, 0.1], [0.0; 4], 0.0),
        ([0.001, 0.0, 0.002, -0.01], [0.0; 4], 0.05),
        ([0.3, 0.4, -0.07, 0.5], [0.1, 0.2, 0.01, -0.1], 0.25),
        ([-0.5, 1.2, 0.4, -3.0], [0.2, -0.3, 0.05, 0.2], -0.4),
        ([0.02, 0.0, -0.011, 0.7], [-0.01, 0.05, 0.1, 0.0], 0.1),
        ([1.0, -1.0, 0.12, 1.3], [0.0, 0.0, 0.0, 0.0], 0.0),
    ]
}

fn close(got: f64, want: f64, what: &str) {
    assert!(
        (got - want).abs() <= 1e-12 * (1.0 + want.abs()),
        "{what}: {got} vs {want}"
    );
}

#[test]
fn the_smc_step_is_the_documented_law() {
    let smc = SmcGains {
        surface: [3.0, 4.5, 20.0, 1.7],
        eta: 2.5,
        kappa: 6.0,
        boundary_layer: 0.4,
    };
    let cfg = ControllerConfig {
        mode: Mode::Smc,
        smc,
        ..ControllerConfig::default()
    };
    let lin = PhysicalParams::default().linearize();
    let (a, g) = (lin.a0, lin.g0);
    let c = smc.surface;
    let ca: Vec<f64> = (0..4)
        .map(|j| c[0] * a[0][j] + c[1] * a[1][j] + c[2] * a[2][j] + c[3] * a[3][j])
        .collect();
    let cg = c[0] * g[0] + c[1] * g[1] + c[2] * g[2] + c[3] * g[3];
    let mut ctrl = Controller::new(cfg, &lin, T).unwrap();
    let (mut inside, mut outside) = (0, 0);
    for (x, xr, gamma_c) in cases() {
        let e: Vec<f64> = (0..4).map(|i| x[i] - xr[i]).collect();
        let s: f64 = (0..4).map(|i| c[i] * e[i]).sum();
        let u0 = -(0..4).map(|i| ca[i] * e[i]).sum::<f64>() / cg + gamma_c;
        let sat = (s / smc.boundary_layer).clamp(-1.0, 1.0);
        let u1 = -(smc.eta * sat + smc.kappa * s) / cg;
        if (s / smc.boundary_layer).abs() < 1.0 {
            inside += 1;
        } else {
            outside += 1;
        }
        // twice: the law has no state
        for _ in 0..2 {
            let o = ctrl.step(&x, &xr, gamma_c);
            close(o.sigma, s, "sigma");
            close(o.u0, u0, "u0");
            close(o.u1, u1, "u1");
            close(o.u, u0 + u1, "u");
        }
    }
    assert!(
        inside > 0 && outside > 0,
        "{inside} inside, {outside} outside"
    );
}

/// `clamp(i + j - 4, -2, 2) / 2`, the table's closed form.
fn rule(i: usize, j: usize) -> f64 {
    ((i + j) as f64 - 4.0).clamp(-2.0, 2.0) / 2.0
}

/// `max(0, 1 - 2 |v - c|)` for each centre.
fn grades(v: f64) -> [f64; 5] {
    [-1.0, -0.5, 0.0, 0.5, 1.0].map(|c: f64| (1.0 - 2.0 * (v - c).abs()).max(0.0))
}

#[test]
fn the_fuzzy_table_and_sets_are_the_documented_ones() {
    assert_eq!(FUZZY_CENTRES, [-1.0, -0.5, 0.0, 0.5, 1.0]);
    for (i, row) in FUZZY_RULES.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            assert_eq!(*v, rule(i, j), "rule ({i}, {j})");
        }
    }
}

#[test]
fn the_fuzzy_step_is_the_documented_law() {
    let fz = FuzzyGains {
        theta_scale_rad: 0.15,
        rate_scale_radps: 1.1,
        torque_scale_nm: 4.0,
        position_gain: -3.0,
        velocity_gain: -2.0,
    };
    let cfg = ControllerConfig {
        mode: Mode::Fuzzy,
        fuzzy: fz,
        ..ControllerConfig::default()
    };
    let mut ctrl = Controller::new(cfg, &PhysicalParams::default().linearize(), T).unwrap();
    let (mut clamped, mut interior) = (0, 0);
    for (x, xr, gamma_c) in cases() {
        let e_raw = (x[2] - xr[2]) / fz.theta_scale_rad;
        let de_raw = (x[3] - xr[3]) / fz.rate_scale_radps;
        for v in [e_raw, de_raw] {
            if v.abs() >= 1.0 {
                clamped += 1;
            } else {
                interior += 1;
            }
        }
        let (me, mde) = (
            grades(e_raw.clamp(-1.0, 1.0)),
            grades(de_raw.clamp(-1.0, 1.0)),
        );
        let (mut num, mut den) = (0.0, 0.0);
        for i in 0..5 {
            for j in 0..5 {
                num += me[i] * mde[j] * rule(i, j);
                den += me[i] * mde[j];
            }
        }
        close(den, 1.0, "the sets sum to 1");
        let u0 = -(fz.position_gain * (x[0] - xr[0]) + fz.velocity_gain * (x[1] - xr[1])) + gamma_c;
        let u1 = fz.torque_scale_nm * num / den;
        for _ in 0..2 {
            let o = ctrl.step(&x, &xr, gamma_c);
            close(o.u0, u0, "u0");
            close(o.u1, u1, "u1");
            close(o.u, u0 + u1, "u");
            assert_eq!(o.sigma, 0.0);
        }
    }
    assert!(
        clamped > 0 && interior > 0,
        "{clamped} clamped, {interior} interior"
    );
}

#[test]
fn the_fuzzy_law_is_the_lqr_slope_near_the_upright_with_the_defaults() {
    // section 3.2: near the upright the surface is U (E + DE), so with the default scales the
    // tilt terms are the paper's -k3, -k4 (27.0228 N m/rad, 2.8418 N m s/rad)
    let cfg = ControllerConfig {
        mode: Mode::Fuzzy,
        ..ControllerConfig::default()
    };
    let mut ctrl = Controller::new(cfg, &PhysicalParams::default().linearize(), T).unwrap();
    let (th, thd) = (1e-3, 2e-3);
    let o = ctrl.step(&[0.0, 0.0, th, thd], &[0.0; 4], 0.0);
    close(o.u1, 27.0228 * th + 2.8418 * thd, "u1 in the linear region");
}
