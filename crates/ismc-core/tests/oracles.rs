//! The control law and the lean feedforward against oracles written here from the paper's
//! formulas (`docs/ALGORITHMS.md` sections 1-3, paper-model section 7), never from the
//! crate's own output: the switching term `u1 = -rho sgn(s^T g0 sigma)`, the sliding-mode
//! reaching condition `sigma * sigma_dot < 0` under a matched disturbance, and the travel lean
//! `asin(r f_r(v) / (m_p g l))`.

use ismc_core::reference::theta_r_travel;
use ismc_core::{
    Controller, ControllerConfig, Feedforward, Mode, PhysicalParams, Profile, ReferenceConfig,
    ReferenceGenerator, SuperTwistingGains, Switching, SwitchingGain,
};

const T: f64 = 0.001;

/// `A0`, `g0` of ALGORITHMS.md section 2, from the physical parameters.
fn linear_model(m: &PhysicalParams) -> ([[f64; 4]; 4], [f64; 4]) {
    let (mp, l, r, g) = (
        m.body_mass_kg,
        m.com_height_m,
        m.wheel_radius_m,
        m.gravity_mps2,
    );
    let a = m.wheel_mass_kg + mp + m.wheel_inertia_kgm2 / (r * r);
    let b = mp * l;
    let c = m.body_inertia_kgm2 + mp * l * l;
    let d = a * c - b * b;
    let a0 = [
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, -b * b * g / d, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, a * b * g / d, 0.0],
    ];
    let g0 = [0.0, (c / r + b) / d, 0.0, -(a + b / r) / d];
    (a0, g0)
}

fn dot(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// `s`, `rho`, the switching function and `eps` in one configuration.
fn ismc(s: [f64; 4], switching: Switching, eps: f64) -> ControllerConfig {
    ControllerConfig {
        mode: Mode::Ismc,
        s,
        rho: SwitchingGain {
            rho0: 0.4,
            rho_x2: 0.3,
            rho_x4: 0.2,
        },
        switching,
        eps,
        super_twisting: SuperTwistingGains {
            lambda: 1.5,
            alpha: 20.0,
        },
        ..ControllerConfig::default()
    }
}

#[test]
fn switching_term_is_minus_rho_times_the_switching_function_of_sg_sigma() {
    // From x_init = 0 with x_ref = 0 and gamma_c = 0, the first step leaves the integral at
    // p^T 0 + q u0(0) = 0, so at the second step sigma = s^T x exactly and, by ALGORITHMS.md
    // section 3, u1 = -rho(x) f(sgn(s^T g0) sigma) with rho(x) = rho0 + rho_x2 |xdot| +
    // rho_x4 |thetadot| and u0 = -k^T x.
    let m = PhysicalParams::default();
    let (_, g0) = linear_model(&m);
    let states = [
        [0.01, -0.3, 0.02, 0.5],
        [-0.02, 0.4, -0.01, -0.2],
        [0.0, 0.1, 0.05, 0.004],
        [0.3, 0.0, 0.0, -0.003],
    ];
    // sg < 0 for the paper's s = [0, 0, 0, 1]; > 0 for its negative; a mixed projection.
    for s in [
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, 0.0, -1.0],
        [0.5, 0.0, 0.0, 1.0],
    ] {
        let sg = sgn(dot(&s, &g0));
        for (switching, eps) in [
            (Switching::Sign, 0.0),
            (Switching::Sat, 0.01),
            (Switching::Sat, 10.0),
            (Switching::Tanh, 0.01),
            (Switching::Tanh, 2.0),
            (Switching::SuperTwisting, 0.0),
        ] {
            for x in &states {
                let cfg = ismc(s, switching, eps);
                let mut c = Controller::new(cfg, &m.linearize(), T).unwrap();
                let first = c.step(&[0.0; 4], &[0.0; 4], 0.0);
                assert_eq!((first.sigma, first.u1), (0.0, 0.0));
                let o = c.step(x, &[0.0; 4], 0.0);
                let sigma = dot(&s, x);
                let z = sg * sigma;
                let rho = 0.4 + 0.3 * x[1].abs() + 0.2 * x[3].abs();
                let u1 = match switching {
                    Switching::Sign => -rho * sgn(z),
                    Switching::Sat => -rho * (z / eps).clamp(-1.0, 1.0),
                    Switching::Tanh => -rho * (z / eps).tanh(),
                    // v is still 0: the first step added T alpha sgn(0) = 0 to it
                    Switching::SuperTwisting => -(1.5 * z.abs().sqrt() * sgn(z)),
                };
                let u0 = -dot(&cfg.gains, x);
                let what = format!("{switching:?} eps {eps} s {s:?} x {x:?}");
                assert!((o.sigma - sigma).abs() < 1e-15, "{what}: sigma {}", o.sigma);
                assert!((o.u1 - u1).abs() < 1e-12, "{what}: u1 {} want {u1}", o.u1);
                assert!((o.u0 - u0).abs() < 1e-12, "{what}: u0 {} want {u0}", o.u0);
                assert_eq!(o.u, o.u0 + o.u1, "{what}");
            }
        }
    }
}

#[test]
fn super_twisting_integral_grows_by_t_alpha_sgn_z_per_step() {
    // v' = alpha sgn(z): after the second step v = T alpha sgn(z1), so at the third step, at
    // the same state (sigma unchanged but for the integral), u1 = -(lambda sqrt|z| sgn z + v).
    let m = PhysicalParams::default();
    let (_, g0) = linear_model(&m);
    let s = [0.0, 0.0, 0.0, 1.0];
    let cfg = ismc(s, Switching::SuperTwisting, 0.0);
    let mut c = Controller::new(cfg, &m.linearize(), T).unwrap();
    c.step(&[0.0; 4], &[0.0; 4], 0.0);
    let x = [0.0, 0.0, 0.0, 0.5];
    let z1 = sgn(dot(&s, &g0)) * c.step(&x, &[0.0; 4], 0.0).sigma;
    let o = c.step(&x, &[0.0; 4], 0.0);
    let z = sgn(dot(&s, &g0)) * o.sigma;
    let v = T * 20.0 * sgn(z1);
    let want = -(1.5 * z.abs().sqrt() * sgn(z) + v);
    assert!((o.u1 - want).abs() < 1e-12, "u1 {} want {want}", o.u1);
}

/// One tick of the continuous linear model `x' = A0 x + g0 w` with `w` held (RK4, 10
/// substeps): a plant written here, not the crate's ZOH discretisation.
fn advance(a0: &[[f64; 4]; 4], g0: &[f64; 4], x: &[f64; 4], w: f64) -> [f64; 4] {
    let f = |x: &[f64; 4]| -> [f64; 4] { core::array::from_fn(|i| dot(&a0[i], x) + g0[i] * w) };
    let add = |x: &[f64; 4], k: &[f64; 4], h: f64| -> [f64; 4] {
        core::array::from_fn(|i| x[i] + h * k[i])
    };
    let h = T / 10.0;
    let mut x = *x;
    for _ in 0..10 {
        let k1 = f(&x);
        let k2 = f(&add(&x, &k1, h / 2.0));
        let k3 = f(&add(&x, &k2, h / 2.0));
        let k4 = f(&add(&x, &k3, h));
        x = core::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
    }
    x
}

#[test]
fn sliding_mode_reaching_condition_holds_under_a_matched_disturbance() {
    // On the nominal plant with a matched disturbance d (it enters with the input),
    // sigma' = s^T g0 (u1 + d), so with u1 = -rho sgn(s^T g0 sigma) and rho >= rho0 > |d|:
    // sigma sigma' = s^T g0 sigma d - rho |s^T g0 sigma| < 0 whenever sigma != 0. Over one tick
    // the step of sigma is that of sigma' times T (the input is held), so every tick with
    // sigma != 0 must move sigma towards 0, and |sigma| never exceeds one tick's step.
    let m = PhysicalParams::default();
    let (a0, g0) = linear_model(&m);
    for s in [[0.0, 0.0, 0.0, 1.0], [0.2, 0.0, 0.5, 1.0]] {
        let sg = dot(&s, &g0);
        for d in [0.3f64, -0.3, 0.0] {
            let mut cfg = ismc(s, Switching::Sign, 0.0);
            cfg.rho.rho_x2 = 0.0;
            let mut c = Controller::new(cfg, &m.linearize(), T).unwrap();
            let mut x = [0.0, 0.0, 0.05, 0.0];
            let mut prev: Option<f64> = None;
            let mut moved = 0;
            for k in 0..3000 {
                let o = c.step(&x, &[0.0; 4], 0.0);
                if let Some(p) = prev.filter(|p| p.abs() > 1e-9) {
                    assert!(
                        p * (o.sigma - p) < 0.0,
                        "s {s:?} d {d}, tick {k}: sigma {p} -> {} moves away from 0",
                        o.sigma
                    );
                    moved += 1;
                }
                let rho = 0.4 + 0.2 * x[3].abs();
                let reach = sg.abs() * T * (rho + d.abs());
                assert!(
                    o.sigma.abs() <= 1.01 * reach,
                    "s {s:?} d {d}, tick {k}: |sigma| {} beyond one tick's step {reach}",
                    o.sigma
                );
                prev = Some(o.sigma);
                x = advance(&a0, &g0, &x, o.u + d);
            }
            // the condition was tested, not skipped: sigma left 0 (it chatters about it)
            if d != 0.0 {
                assert!(moved > 1000, "s {s:?} d {d}: {moved} ticks with sigma != 0");
            }
            // and the disturbance is rejected: the nominal LQR response decays towards 0
            assert!(x.iter().all(|v| v.abs() < 0.05), "s {s:?} d {d}: {x:?}");
        }
    }
}

/// `asin(r (cg_v v + cg_c sgn v) / (m_p g l))` (paper-model section 7).
fn travel_lean(m: &PhysicalParams, v: f64, cg_v: f64, cg_c: f64) -> f64 {
    let f_r = cg_v * v + cg_c * sgn(v);
    (m.wheel_radius_m * f_r / (m.body_mass_kg * m.gravity_mps2 * m.com_height_m)).asin()
}

#[test]
fn travel_lean_is_the_closed_form_and_balances_the_ground_friction() {
    let m = PhysicalParams::default();
    let (mp, l, r, g) = (
        m.body_mass_kg,
        m.com_height_m,
        m.wheel_radius_m,
        m.gravity_mps2,
    );
    for (v, cg_v, cg_c) in [
        (0.1, 0.5, 1.0),
        (0.1, 0.5, 0.0), // viscous only: 0.00196 rad
        (0.1, 0.0, 1.0), // Coulomb only
        (-0.2, 0.5, 1.0),
        (0.7, 2.0, 0.0),
        (0.0, 0.5, 1.0), // at rest sgn(0) = 0: no lean
    ] {
        let th = theta_r_travel(&m, v, cg_v, cg_c);
        let want = travel_lean(&m, v, cg_v, cg_c);
        assert!(
            (th - want).abs() < 1e-15,
            "v {v} {cg_v} {cg_c}: {th} want {want}"
        );
        // the static balance it stands for: m_p g l sin(theta) = r f_r(v)
        let f_r = cg_v * v + cg_c * sgn(v);
        assert!((mp * g * l * th.sin() - r * f_r).abs() < 1e-14, "v {v}");
    }
    assert_eq!(theta_r_travel(&m, 0.0, 0.5, 1.0), 0.0);
    // paper: 0.041 rad at 0.1 m/s with cg_v = 0.5, cg_c = 1
    assert!((theta_r_travel(&m, 0.1, 0.5, 1.0) - 0.041).abs() < 5e-4);
    // no lean can balance more than m_p g l / r: clamped to the asin range
    let big = 10.0 * mp * g * l / r;
    assert_eq!(
        theta_r_travel(&m, 1.0, 0.0, big),
        core::f64::consts::FRAC_PI_2
    );
    assert_eq!(
        theta_r_travel(&m, -1.0, 0.0, big),
        -core::f64::consts::FRAC_PI_2
    );
}

#[test]
fn travel_feedforward_leans_by_the_closed_form_and_compensates_with_a43_over_b4() {
    // theta_r = asin(r f_r(v_d) / (m_p g l)), gamma_c = -(A43/B4) theta_r with
    // A43/B4 = (a b g / D) / (-(a + b/r) / D) (paper-model section 7).
    let m = PhysicalParams::default();
    let (a0, g0) = linear_model(&m);
    let a43_over_b4 = a0[3][2] / g0[3];
    let cfg = ReferenceConfig {
        profile: Profile::RampHold {
            start_s: 1.0,
            end_s: 3.0,
            speed_mps: 0.1,
        },
        feedforward: Feedforward::Travel {
            ground_viscous_ns_per_m: 0.5,
            ground_coulomb_n: 0.0,
        },
        ..ReferenceConfig::default()
    };
    let gen = ReferenceGenerator::new(cfg, m);
    let s = gen.sample(2.0, &[0.0; 4]);
    let th = travel_lean(&m, 0.1, 0.5, 0.0);
    assert!((s.x_ref[2] - th).abs() < 1e-15, "theta_r {}", s.x_ref[2]);
    assert!(
        (s.gamma_c + a43_over_b4 * th).abs() < 1e-12,
        "gamma_c {}",
        s.gamma_c
    );
    assert_eq!((s.x_ref[1], s.x_ref[3]), (0.1, 0.0));
    // before and after the travel the planned speed is 0, and so is the lean
    for t in [0.5, 3.5] {
        let s = gen.sample(t, &[0.0; 4]);
        assert_eq!((s.x_ref[2], s.gamma_c), (0.0, 0.0), "t {t}");
    }
}

/// `s^T (Phi - I)` and `s^T Gamma` of the exact ZOH discretisation, read off the continuous
/// model integrated over one period here: `Phi e_j` from `e_j` with no input, `Gamma` from 0
/// with a unit input.
fn zoh_row(m: &PhysicalParams, s: &[f64; 4]) -> ([f64; 4], f64) {
    let (a0, g0) = linear_model(m);
    let p = core::array::from_fn(|j| {
        let mut e = [0.0; 4];
        e[j] = 1.0;
        let phi_e = advance(&a0, &g0, &e, 0.0);
        dot(s, &phi_e) - s[j]
    });
    (p, dot(s, &advance(&a0, &g0, &[0.0; 4], 1.0)))
}

#[test]
fn zoh_terms_are_s_times_phi_minus_i_and_s_times_gamma() {
    let m = PhysicalParams::default();
    for s in [[0.0, 0.0, 0.0, 1.0], [0.3, -0.2, 0.5, 1.0]] {
        let c = Controller::new(ismc(s, Switching::Sign, 0.0), &m.linearize(), T).unwrap();
        let (p, q) = c.zoh_terms();
        let (want_p, want_q) = zoh_row(&m, &s);
        for j in 0..4 {
            assert!(
                (p[j] - want_p[j]).abs() < 1e-13,
                "s {s:?}: p {p:?} want {want_p:?}"
            );
        }
        assert!((q - want_q).abs() < 1e-13, "s {s:?}: q {q} want {want_q}");
        assert!(q != 0.0 && p.iter().any(|&v| v != 0.0));
    }
}

/// A deterministic wandering state sequence, every component non-zero.
fn states(n: usize) -> impl Iterator<Item = [f64; 4]> {
    (0..n).map(|k| {
        let t = k as f64 * 0.37;
        [
            0.1 + 0.05 * t.sin(),
            -0.2 + 0.3 * (1.3 * t).cos(),
            0.02 + 0.04 * (0.7 * t).sin(),
            0.1 + 0.5 * (2.1 * t).cos(),
        ]
    })
}

#[test]
fn sigma_is_the_projection_minus_the_nominal_prediction_over_many_steps() {
    // ALGORITHMS.md section 3: sigma_k = s^T (x_k - x_0) - sum_{j<k} (p^T x_j + q u0_j) with
    // u0_j = -k^T (x_j - x_ref) + gamma_c, here with every component of s, x, x_init and
    // x_ref non-zero, and live gain changes (set_gains keeps the integral).
    let m = PhysicalParams::default();
    let (_, g0) = linear_model(&m);
    let s = [0.3, -0.2, 0.5, 1.0];
    let sg = sgn(dot(&s, &g0));
    let (p, q) = zoh_row(&m, &s);
    let x_ref = [0.05, 0.02, -0.01, 0.03];
    let gamma_c = 0.07;
    for switching in [Switching::Sign, Switching::Sat, Switching::Tanh] {
        let cfg = ismc(s, switching, 0.05);
        let mut c = Controller::new(cfg, &m.linearize(), T).unwrap();
        assert_eq!(*c.config(), cfg);
        let mut gains = cfg.gains;
        let (mut integral, mut x0) = (0.0, None);
        for (k, x) in states(200).enumerate() {
            if k == 100 {
                gains = [-5.0, -8.0, -30.0, -3.5];
                c.set_gains(gains);
                assert_eq!(c.config().gains, gains);
            }
            let x0 = *x0.get_or_insert(x);
            let o = c.step(&x, &x_ref, gamma_c);
            let u0 = -(0..4).map(|i| gains[i] * (x[i] - x_ref[i])).sum::<f64>() + gamma_c;
            let d: [f64; 4] = core::array::from_fn(|i| x[i] - x0[i]);
            let sigma = dot(&s, &d) - integral;
            let z = sg * sigma;
            let rho = 0.4 + 0.3 * x[1].abs() + 0.2 * x[3].abs();
            let u1 = match switching {
                Switching::Sign => -rho * sgn(z),
                Switching::Sat => -rho * (z / 0.05).clamp(-1.0, 1.0),
                _ => -rho * (z / 0.05).tanh(),
            };
            let what = format!("{switching:?} step {k}");
            assert!((o.u0 - u0).abs() < 1e-12, "{what}: u0 {} want {u0}", o.u0);
            assert!(
                (o.sigma - sigma).abs() < 1e-11,
                "{what}: sigma {} want {sigma}",
                o.sigma
            );
            assert!((o.u1 - u1).abs() < 1e-9, "{what}: u1 {} want {u1}", o.u1);
            integral += dot(&p, &x) + q * u0;
        }
    }
}
