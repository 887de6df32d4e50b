//! The SIL plant (`plant.rs`) held to the model's documented equations
//! (`docs/ALGORITHMS.md` sections 4, 4.1 and 5; the backlash and push semantics of
//! `config.rs`'s docs). The oracle is a second implementation of the right-hand side written
//! here from those equations alone: the mass matrix solved by Cramer's rule, the generalised
//! forces term by term, the per-wheel torques of section 4.1, and the Karnopp stick-slip rule
//! as the prose states it. It is compared with `Plant::rhs` / `Plant::rhs_full` at many
//! states, and a classical RK4 over it with `Plant::rk4` / `Plant::advance`. Beside it,
//! closed forms and physical laws: the stuck element's relaxation `-v / t_stick`, the
//! equilibrium on a slope, the push window `[t0, t0 + duration)`, the fall clamp, and the
//! encoder angles `(x + s_i (W/2) psi) / r_i - th + beta`.

use ismc_sim::plant::{N_STATES, N_YAW, PSI, PSI_DOT, WORLD_X, WORLD_Y};
use ismc_sim::{Plant, PlantConfig, PlantInput, Push};

// ----------------------------------------------------------------------------------------
// The reference model, from docs/ALGORITHMS.md section 4 and 4.1.
// ----------------------------------------------------------------------------------------

/// Everything the documented right-hand side needs, read from a `PlantConfig`.
struct Ref {
    a: f64,
    b: f64,
    c: f64,
    ms: f64,
    g: f64,
    r: f64,
    l: f64,
    phi: f64,
    cjv: f64,
    cjc: f64,
    cgv: f64,
    cgc: f64,
    band: f64,
    relax: f64,
    bl_width: f64,
    bl_k: f64,
    bl_c: f64,
    bl_jm: f64,
    w_base: f64,
    j_yaw: f64,
    c_psi: f64,
    r_wheel: [f64; 2],
    /// `(t0, duration, force)` of each force pulse.
    pulses: Vec<(f64, f64, f64)>,
}

impl Ref {
    fn new(cfg: &PlantConfig) -> Self {
        let p = &cfg.params;
        // section 1: a = m_w + m_p + I_w / r^2, b = m_p l, c = I_p + m_p l^2, M_s = m_w + m_p
        let r = p.wheel_radius_m;
        Self {
            a: p.wheel_mass_kg + p.body_mass_kg + p.wheel_inertia_kgm2 / (r * r),
            b: p.body_mass_kg * p.com_height_m,
            c: p.body_inertia_kgm2 + p.body_mass_kg * p.com_height_m.powi(2),
            ms: p.wheel_mass_kg + p.body_mass_kg,
            g: p.gravity_mps2,
            r,
            l: p.com_height_m,
            phi: cfg.slope_rad,
            cjv: cfg.friction.joint_viscous_nms_per_rad,
            cjc: cfg.friction.joint_coulomb_nm,
            cgv: cfg.friction.ground_viscous_ns_per_m,
            cgc: cfg.friction.ground_coulomb_n,
            band: cfg.friction.stick_band,
            relax: cfg.friction.stick_relax_s,
            bl_width: cfg.backlash.width_rad,
            bl_k: cfg.backlash.stiffness_nm_per_rad,
            bl_c: cfg.backlash.damping_nms_per_rad,
            bl_jm: cfg.backlash.motor_inertia_kgm2,
            w_base: cfg.wheel_base_m,
            j_yaw: cfg.yaw_inertia_kgm2,
            c_psi: cfg.yaw_friction_nms_per_rad,
            r_wheel: [r * cfg.wheel_radius_scale[0], r * cfg.wheel_radius_scale[1]],
            pulses: cfg
                .pushes
                .iter()
                .filter_map(|p| match *p {
                    Push::Force {
                        time_s,
                        force_n,
                        duration_s,
                    } => Some((time_s, duration_s, force_n)),
                    Push::Impulse { .. } => None,
                })
                .collect(),
        }
    }

    /// The horizontal push force at time `t`: each pulse acts on `[t0, t0 + duration)`.
    fn push(&self, t: f64) -> f64 {
        self.pulses
            .iter()
            .filter(|&&(t0, d, _)| t >= t0 && t < t0 + d)
            .map(|&(_, _, f)| f)
            .sum()
    }

    /// The backlash contact torque: nothing inside the free play `|beta| <= width / 2`, a
    /// spring-damper on the penetration beyond it.
    fn contact(&self, beta: f64, betad: f64) -> f64 {
        let h = 0.5 * self.bl_width;
        if beta > h {
            self.bl_k * (beta - h) + self.bl_c * betad
        } else if beta < -h {
            self.bl_k * (beta + h) + self.bl_c * betad
        } else {
            0.0
        }
    }

    /// `M z = rhs` with `M = [[a, b co], [b co, c]]`, by Cramer's rule.
    fn solve(&self, co: f64, rhs: [f64; 2]) -> [f64; 2] {
        let m12 = self.b * co;
        let det = self.a * self.c - m12 * m12;
        [
            (rhs[0] * self.c - m12 * rhs[1]) / det,
            (self.a * rhs[1] - m12 * rhs[0]) / det,
        ]
    }

    /// The Karnopp Coulomb parts `(Tc, Fc)` as section 4's prose states them.
    fn karnopp(&self, xd: f64, thd: f64, h: [f64; 2], co: f64) -> (f64, f64) {
        // the sign with sgn(0) = 0 that section 4 writes
        let sg = ismc_core::linalg::sgn;
        let joint = self.cjc > 0.0 && thd.abs() < self.band;
        let ground = self.cgc > 0.0 && xd.abs() < self.band;
        let mut tc = self.cjc * sg(thd);
        let mut fc = self.cgc * sg(xd);
        // the accelerations are affine in (Tc, Fc): M acc = [h1 + Tc/r - Fc, h2 - Tc]
        let acc0 = self.solve(co, h);
        let e_t = self.solve(co, [1.0 / self.r, -1.0]);
        let e_f = self.solve(co, [-1.0, 0.0]);
        // targets of a stuck element: acceleration -v / t_stick
        let rx = -xd / self.relax - acc0[0];
        let rt = -thd / self.relax - acc0[1];
        let clamp = |v: f64, bound: f64| v.max(-bound).min(bound);
        let joint_with = |fc: f64| clamp((rt - e_f[1] * fc) / e_t[1], self.cjc);
        let ground_with = |tc: f64| clamp((rx - e_t[0] * tc) / e_f[0], self.cgc);
        match (joint, ground) {
            (true, true) => {
                let det = e_t[0] * e_f[1] - e_f[0] * e_t[1];
                let t_req = (rx * e_f[1] - e_f[0] * rt) / det;
                let f_req = (e_t[0] * rt - e_t[1] * rx) / det;
                let t_over = t_req.abs() > self.cjc;
                let f_over = f_req.abs() > self.cgc;
                if !t_over && !f_over {
                    tc = t_req;
                    fc = f_req;
                } else if t_over && f_over {
                    tc = self.cjc * sg(t_req);
                    fc = self.cgc * sg(f_req);
                } else if t_over {
                    tc = self.cjc * sg(t_req);
                    fc = ground_with(tc);
                } else {
                    fc = self.cgc * sg(f_req);
                    tc = joint_with(fc);
                }
            }
            (true, false) => tc = joint_with(fc),
            (false, true) => fc = ground_with(tc),
            (false, false) => {}
        }
        (tc, fc)
    }

    /// The documented right-hand side of the pitch states `s` and the yaw states `y`.
    fn rhs(
        &self,
        t: f64,
        s: &[f64; N_STATES],
        y: &[f64; N_YAW],
        u: &PlantInput,
    ) -> ([f64; N_STATES], [f64; N_YAW]) {
        let [_x, xd, th, thd, beta, betad] = *s;
        let psid = y[PSI_DOT];
        // section 4.1: per wheel (s_L = -1, s_R = +1)
        let sides = [-1.0, 1.0];
        let mut tau = [0.0; 2];
        for i in 0..2 {
            let t_i = 0.5 * (u.torque_nm + sides[i] * u.yaw_torque_nm);
            let d_i = 0.5 * (u.emf_damping_nms_per_rad + sides[i] * u.emf_damping_diff_nms_per_rad);
            let phid_i = (xd + sides[i] * 0.5 * self.w_base * psid) / self.r_wheel[i] - thd;
            tau[i] = t_i - d_i * phid_i;
        }
        let backlash = self.bl_width > 0.0;
        // the common mode U: the wheels' sum, or the contact torque with backlash; the
        // differential mode is the wheels' difference either way
        let big_u = if backlash {
            self.contact(beta, betad)
        } else {
            tau[0] + tau[1]
        };
        let dtau = tau[1] - tau[0];
        let (tl, tr) = (0.5 * (big_u - dtau), 0.5 * (big_u + dtau));
        let q_x = tl / self.r_wheel[0] + tr / self.r_wheel[1];
        let q_psi = 0.5 * self.w_base * (tr / self.r_wheel[1] - tl / self.r_wheel[0]);
        // section 4: Q_x for u / r and U for u
        let f = self.push(t);
        let h1 = self.b * (th + self.phi).sin() * thd * thd - self.ms * self.g * self.phi.sin()
            + q_x
            + self.cjv * thd / self.r
            - self.cgv * xd
            + f * self.phi.cos();
        let h2 = self.b * self.g * th.sin() - (big_u + self.cjv * thd) + f * self.l * th.cos();
        let co = (th + self.phi).cos();
        let (tc, fc) = if self.cjc > 0.0 || self.cgc > 0.0 {
            self.karnopp(xd, thd, [h1, h2], co)
        } else {
            (0.0, 0.0)
        };
        let [xdd, thdd] = self.solve(co, [h1 + tc / self.r - fc, h2 - tc]);
        let mut out = [xd, xdd, thd, thdd, 0.0, 0.0];
        if backlash {
            // the motor side (speed alpha_dot + betad relative to the body, at the wheel)
            // is driven by T - e (alpha_dot + betad) and held back by the contact torque:
            // J_m (alpha_dd + beta_dd) = drive - U
            let alpha_dot = xd / self.r - thd;
            let drive = u.torque_nm - u.emf_damping_nms_per_rad * (alpha_dot + betad);
            let alpha_dd = xdd / self.r - thdd;
            out[4] = betad;
            out[5] = (drive - big_u) / self.bl_jm - alpha_dd;
        }
        let psidd = (q_psi - self.c_psi * psid) / self.j_yaw;
        let yaw = [psid, psidd, xd * y[PSI].cos(), xd * y[PSI].sin()];
        (out, yaw)
    }

    /// One classical RK4 step over all ten states.
    fn rk4(
        &self,
        t: f64,
        dt: f64,
        s: &[f64; N_STATES],
        y: &[f64; N_YAW],
        u: &PlantInput,
    ) -> ([f64; N_STATES], [f64; N_YAW]) {
        fn ax<const N: usize>(a: &[f64; N], h: f64, k: &[f64; N]) -> [f64; N] {
            let mut o = *a;
            for i in 0..N {
                o[i] += h * k[i];
            }
            o
        }
        let (k1, q1) = self.rhs(t, s, y, u);
        let (k2, q2) = self.rhs(
            t + 0.5 * dt,
            &ax(s, 0.5 * dt, &k1),
            &ax(y, 0.5 * dt, &q1),
            u,
        );
        let (k3, q3) = self.rhs(
            t + 0.5 * dt,
            &ax(s, 0.5 * dt, &k2),
            &ax(y, 0.5 * dt, &q2),
            u,
        );
        let (k4, q4) = self.rhs(t + dt, &ax(s, dt, &k3), &ax(y, dt, &q3), u);
        let mut so = *s;
        let mut yo = *y;
        for i in 0..N_STATES {
            so[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        for i in 0..N_YAW {
            yo[i] += dt / 6.0 * (q1[i] + 2.0 * q2[i] + 2.0 * q3[i] + q4[i]);
        }
        (so, yo)
    }
}

// ----------------------------------------------------------------------------------------
// Helpers
// ----------------------------------------------------------------------------------------

/// A small deterministic generator (SplitMix64) for test states.
struct Gen(u64);

impl Gen {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in `[-m, m]`.
    fn sym(&mut self, m: f64) -> f64 {
        m * (2.0 * self.next() - 1.0)
    }
}

fn close(got: f64, want: f64, tol: f64) -> bool {
    (got - want).abs() <= tol * (1.0 + want.abs())
}

fn assert_close_slice(got: &[f64], want: &[f64], tol: f64, what: &str) {
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            close(*g, *w, tol),
            "{what}: [{i}] got {g:e}, want {w:e}\n got {got:?}\nwant {want:?}"
        );
    }
}

/// A plant with every documented smooth term switched on: slope, viscous joint and ground
/// friction, a non-default geometry.
fn smooth_cfg() -> PlantConfig {
    let mut cfg = PlantConfig {
        slope_rad: 0.07,
        ..Default::default()
    };
    cfg.friction.joint_viscous_nms_per_rad = 0.011;
    cfg.friction.ground_viscous_ns_per_m = 0.37;
    cfg.params.body_mass_kg = 1.9;
    cfg.params.com_height_m = 0.17;
    cfg.params.wheel_radius_m = 0.065;
    cfg.params.body_inertia_kgm2 = 0.031;
    cfg.params.wheel_mass_kg = 0.6;
    cfg.params.wheel_inertia_kgm2 = 0.0009;
    cfg.params.gravity_mps2 = 9.79;
    cfg.wheel_base_m = 0.23;
    cfg.yaw_inertia_kgm2 = 0.041;
    cfg.yaw_friction_nms_per_rad = 0.013;
    cfg
}

fn random_input(g: &mut Gen) -> PlantInput {
    PlantInput {
        torque_nm: g.sym(1.5),
        emf_damping_nms_per_rad: 0.2 * g.next(),
        yaw_torque_nm: 0.0,
        emf_damping_diff_nms_per_rad: 0.0,
    }
}

fn random_state(g: &mut Gen) -> [f64; N_STATES] {
    [g.sym(1.0), g.sym(1.2), g.sym(0.6), g.sym(3.0), 0.0, 0.0]
}

/// `Plant::rhs_full` against the reference at `n` states drawn by `state`, `yaw`, `input`.
fn compare_rhs(
    cfg: &PlantConfig,
    n: usize,
    seed: u64,
    mut draw: impl FnMut(&mut Gen) -> ([f64; N_STATES], [f64; N_YAW], PlantInput, f64),
) {
    let plant = Plant::new(cfg);
    let oracle = Ref::new(cfg);
    let mut g = Gen(seed);
    for k in 0..n {
        let (s, y, u, t) = draw(&mut g);
        let (got, got_y) = plant.rhs_full(t, &s, &y, &u);
        let (want, want_y) = oracle.rhs(t, &s, &y, &u);
        let what = format!("case {k}: t {t}, s {s:?}, y {y:?}, u {u:?}");
        assert_close_slice(&got, &want, 1e-9, &what);
        assert_close_slice(&got_y, &want_y, 1e-9, &what);
        if y == [0.0; N_YAW] {
            // `rhs` reads the plant's own yaw states, which are at rest here
            assert_close_slice(&plant.rhs(t, &s, &u), &want, 1e-9, &what);
        }
    }
}

// ----------------------------------------------------------------------------------------
// The right-hand side against the reference
// ----------------------------------------------------------------------------------------

#[test]
fn smooth_rhs_matches_the_documented_equations() {
    compare_rhs(&smooth_cfg(), 300, 1, |g| {
        (random_state(g), [0.0; N_YAW], random_input(g), g.next())
    });
}

#[test]
fn smooth_rhs_on_the_flat_matches_the_documented_equations() {
    // phi = 0 takes the code's shortcut sin(th + phi) = sin th
    let cfg = PlantConfig {
        slope_rad: 0.0,
        ..smooth_cfg()
    };
    compare_rhs(&cfg, 200, 2, |g| {
        (random_state(g), [0.0; N_YAW], random_input(g), 0.0)
    });
}

#[test]
fn yawing_rhs_with_equal_wheels_matches_section_4_1() {
    compare_rhs(&smooth_cfg(), 300, 3, |g| {
        let mut u = random_input(g);
        u.yaw_torque_nm = g.sym(0.4);
        u.emf_damping_diff_nms_per_rad = g.sym(0.05);
        let y = [g.sym(3.0), g.sym(4.0), g.sym(2.0), g.sym(2.0)];
        (random_state(g), y, u, 0.0)
    });
}

#[test]
fn yawing_rhs_with_unequal_wheels_matches_section_4_1() {
    let cfg = PlantConfig {
        wheel_radius_scale: [0.96, 1.03],
        ..smooth_cfg()
    };
    compare_rhs(&cfg, 300, 4, |g| {
        let mut u = random_input(g);
        u.yaw_torque_nm = g.sym(0.4);
        // equal motors (dD = 0) a third of the time
        u.emf_damping_diff_nms_per_rad = if g.next() < 0.33 { 0.0 } else { g.sym(0.05) };
        let y = [g.sym(3.0), g.sym(4.0), g.sym(2.0), g.sym(2.0)];
        (random_state(g), y, u, 0.0)
    });
}

fn backlash_cfg() -> PlantConfig {
    let mut cfg = smooth_cfg();
    cfg.backlash.width_rad = 0.03;
    cfg.backlash.stiffness_nm_per_rad = 150.0;
    cfg.backlash.damping_nms_per_rad = 0.4;
    cfg.backlash.motor_inertia_kgm2 = 0.004;
    cfg
}

fn backlash_state(g: &mut Gen) -> [f64; N_STATES] {
    let mut s = random_state(g);
    // inside the play (|beta| <= 0.015) a third of the time, beyond it on either side
    s[4] = g.sym(0.045);
    s[5] = g.sym(2.0);
    s
}

#[test]
fn backlash_rhs_matches_the_contact_model() {
    compare_rhs(&backlash_cfg(), 300, 5, |g| {
        (backlash_state(g), [0.0; N_YAW], random_input(g), 0.0)
    });
}

#[test]
fn backlash_rhs_while_yawing_matches_section_4_1() {
    for scale in [[1.0, 1.0], [1.04, 0.97]] {
        let cfg = PlantConfig {
            wheel_radius_scale: scale,
            ..backlash_cfg()
        };
        compare_rhs(&cfg, 200, 6, |g| {
            let mut u = random_input(g);
            u.yaw_torque_nm = g.sym(0.4);
            u.emf_damping_diff_nms_per_rad = g.sym(0.05);
            let y = [g.sym(3.0), g.sym(4.0), 0.0, 0.0];
            (backlash_state(g), y, u, 0.0)
        });
    }
}

#[test]
fn push_force_rhs_matches_the_documented_forcing() {
    let mut cfg = smooth_cfg();
    cfg.pushes = vec![
        Push::Force {
            time_s: 0.25,
            force_n: 3.0,
            duration_s: 0.5,
        },
        Push::Force {
            time_s: 0.5,
            force_n: -1.25,
            duration_s: 0.1,
        },
        Push::Impulse {
            time_s: 0.1,
            delta_xdot_mps: 1.0,
        },
    ];
    compare_rhs(&cfg, 300, 7, |g| {
        (random_state(g), [0.0; N_YAW], random_input(g), g.next())
    });
}

fn coulomb_cfg(cjc: f64, cgc: f64) -> PlantConfig {
    let mut cfg = smooth_cfg();
    cfg.friction.joint_coulomb_nm = cjc;
    cfg.friction.ground_coulomb_n = cgc;
    cfg.friction.stick_band = 0.02;
    cfg.friction.stick_relax_s = 0.01;
    cfg
}

/// A speed inside the band (half of the time) or outside it.
fn near_band(g: &mut Gen, band: f64) -> f64 {
    if g.next() < 0.5 {
        g.sym(band)
    } else {
        g.sym(10.0 * band)
    }
}

#[test]
fn karnopp_rhs_matches_section_4_for_every_combination() {
    // joint only, ground only, both; bounds from tight (always slipping) to loose (sticking)
    for (k, (cjc, cgc)) in [
        (0.05, 0.0),
        (0.0, 2.0),
        (0.05, 2.0),
        (0.6, 0.4),
        (0.01, 20.0),
        (2.0, 20.0),
        (0.002, 0.05),
    ]
    .into_iter()
    .enumerate()
    {
        let cfg = coulomb_cfg(cjc, cgc);
        compare_rhs(&cfg, 400, 100 + k as u64, |g| {
            let mut s = random_state(g);
            s[1] = near_band(g, 0.02);
            s[3] = near_band(g, 0.02);
            s[2] = g.sym(0.2);
            let mut u = random_input(g);
            u.torque_nm = g.sym(0.8);
            (s, [0.0; N_YAW], u, 0.0)
        });
    }
}

#[test]
fn karnopp_rhs_with_pushes_slope_and_yaw_matches_section_4() {
    let mut cfg = coulomb_cfg(0.08, 1.5);
    cfg.wheel_radius_scale = [1.02, 0.99];
    cfg.pushes = vec![Push::Force {
        time_s: 0.0,
        force_n: 2.0,
        duration_s: 0.5,
    }];
    compare_rhs(&cfg, 400, 200, |g| {
        let mut s = random_state(g);
        s[1] = near_band(g, 0.02);
        s[3] = near_band(g, 0.02);
        let mut u = random_input(g);
        u.yaw_torque_nm = g.sym(0.3);
        u.emf_damping_diff_nms_per_rad = g.sym(0.03);
        (s, [g.sym(1.0), g.sym(2.0), 0.0, 0.0], u, g.next())
    });
}

// ----------------------------------------------------------------------------------------
// Closed forms and laws
// ----------------------------------------------------------------------------------------

#[test]
fn a_stuck_element_relaxes_at_minus_v_over_t_stick() {
    // Section 4: inside the band, with its bound not reached, an element's acceleration is
    // -v / t_stick. Generous bounds and a small torque keep both stuck.
    let cfg = coulomb_cfg(5.0, 50.0);
    let plant = Plant::new(&cfg);
    for (xd, thd) in [(0.01, -0.015), (-0.004, 0.0), (0.0, 0.019), (0.0, 0.0)] {
        let s = [0.0, xd, 0.05, thd, 0.0, 0.0];
        let u = PlantInput {
            torque_nm: 0.1,
            ..Default::default()
        };
        let d = plant.rhs(0.0, &s, &u);
        assert!(close(d[1], -xd / 0.01, 1e-9), "xdd {} for xd {xd}", d[1]);
        assert!(
            close(d[3], -thd / 0.01, 1e-9),
            "thdd {} for thd {thd}",
            d[3]
        );
    }
    // joint only stuck (ground has no Coulomb part): thdd = -thd / t_stick whatever xdd is,
    // also with the ground exactly at rest (its Coulomb part is 0, not 0 / 0)
    let plant = Plant::new(&coulomb_cfg(5.0, 0.0));
    for xd in [0.5, 0.0] {
        let s = [0.0, xd, 0.1, 0.007, 0.0, 0.0];
        let d = plant.rhs(0.0, &s, &PlantInput::default());
        assert!(close(d[3], -0.7, 1e-9), "thdd {} at xd {xd}", d[3]);
        assert!(d[1].is_finite(), "xdd {} at xd {xd}", d[1]);
    }
    // ground only stuck: xdd = -xd / t_stick, also with the joint exactly at rest
    let plant = Plant::new(&coulomb_cfg(0.0, 50.0));
    for thd in [0.8, 0.0] {
        let s = [0.0, -0.012, 0.1, thd, 0.0, 0.0];
        let d = plant.rhs(0.0, &s, &PlantInput::default());
        assert!(close(d[1], 1.2, 1e-9), "xdd {} at thd {thd}", d[1]);
        assert!(d[3].is_finite(), "thdd {} at thd {thd}", d[3]);
    }
}

#[test]
fn a_slipping_element_pushes_back_with_its_full_bound() {
    // Outside the band, Tc = cj_c sgn(thd) and Fc = cg_c sgn(xd): the accelerations differ
    // from the friction-free ones by M^-1 [Tc/r - Fc, -Tc]. Worked at theta = 0, phi = 0
    // with the defaults (a, b, c of section 1), no input, at rest in the pitch angle.
    let mut cfg = coulomb_cfg(0.2, 1.5);
    cfg.slope_rad = 0.0;
    cfg.friction.joint_viscous_nms_per_rad = 0.0;
    cfg.friction.ground_viscous_ns_per_m = 0.0;
    let p = &cfg.params;
    let (a, b, c) = (
        p.wheel_mass_kg + p.body_mass_kg + p.wheel_inertia_kgm2 / p.wheel_radius_m.powi(2),
        p.body_mass_kg * p.com_height_m,
        p.body_inertia_kgm2 + p.body_mass_kg * p.com_height_m.powi(2),
    );
    let r = p.wheel_radius_m;
    let det = a * c - b * b;
    let plant = Plant::new(&cfg);
    for (xd, thd) in [(0.5f64, 0.3f64), (-0.5, 0.3), (0.5, -0.3), (-0.5, -0.3)] {
        let s = [0.0, xd, 0.0, thd, 0.0, 0.0];
        let tc = 0.2 * thd.signum();
        let fc = 1.5 * xd.signum();
        // h1 = b sin(0) thd^2 = 0, h2 = 0: R = [Tc/r - Fc, -Tc]
        let r1 = tc / r - fc;
        let r2 = -tc;
        let xdd = (c * r1 - b * r2) / det;
        let thdd = (a * r2 - b * r1) / det;
        let d = plant.rhs(0.0, &s, &PlantInput::default());
        assert!(close(d[1], xdd, 1e-12), "xdd {} want {xdd}", d[1]);
        assert!(close(d[3], thdd, 1e-12), "thdd {} want {thdd}", d[3]);
    }
}

#[test]
fn at_rest_upright_on_a_slope_the_accelerations_are_worked_by_hand() {
    // At rest, upright (th = 0), on a slope phi: h2 = b g sin 0 - u = -u and
    // h1 = -M_s g sin phi + u / r, and M's off-diagonal is b cos(0 + phi): so
    // [xdd, thdd] = [[a, b cos phi], [b cos phi, c]]^-1 [u/r - M_s g sin phi, -u].
    let cfg = PlantConfig {
        slope_rad: 0.1,
        ..Default::default()
    };
    let p = &cfg.params;
    let r = p.wheel_radius_m;
    let a = p.wheel_mass_kg + p.body_mass_kg + p.wheel_inertia_kgm2 / (r * r);
    let b = p.body_mass_kg * p.com_height_m;
    let c = p.body_inertia_kgm2 + p.body_mass_kg * p.com_height_m.powi(2);
    let ms = p.wheel_mass_kg + p.body_mass_kg;
    let m12 = b * 0.1f64.cos();
    let det = a * c - m12 * m12;
    let plant = Plant::new(&cfg);
    for u in [0.0, 0.4, -0.7] {
        let h1 = u / r - ms * p.gravity_mps2 * 0.1f64.sin();
        let h2 = -u;
        let d = plant.rhs(
            0.0,
            &[0.3, 0.0, 0.0, 0.0, 0.0, 0.0],
            &PlantInput {
                torque_nm: u,
                ..Default::default()
            },
        );
        assert!(
            close(d[1], (c * h1 - m12 * h2) / det, 1e-12),
            "xdd {}",
            d[1]
        );
        assert!(
            close(d[3], (a * h2 - m12 * h1) / det, 1e-12),
            "thdd {}",
            d[3]
        );
    }
}

#[test]
fn the_push_acts_on_its_half_open_window_only() {
    // A force pulse from t0 for `duration`: on at t0, off at t0 + duration (section 5:
    // "force pulses evaluated at the RK4 stage times"; config: "held for a while").
    // At rest upright on the flat without input, the only forcing is F: R = [F, F l].
    let mut cfg = PlantConfig {
        pushes: vec![Push::Force {
            time_s: 0.5,
            force_n: 4.0,
            duration_s: 0.25,
        }],
        ..Default::default()
    };
    let oracle = Ref::new(&cfg);
    let plant = Plant::new(&cfg);
    let s = [0.0; N_STATES];
    let u = PlantInput::default();
    let m = |t: f64| plant.rhs(t, &s, &u);
    let (m12, det) = (oracle.b, oracle.a * oracle.c - oracle.b * oracle.b);
    let xdd_on = (oracle.c * 4.0 - m12 * 4.0 * oracle.l) / det;
    let thdd_on = (oracle.a * 4.0 * oracle.l - m12 * 4.0) / det;
    for t in [0.0, 0.4999, 0.75, 0.8, 10.0] {
        let d = m(t);
        assert_eq!((d[1], d[3]), (0.0, 0.0), "push felt at t = {t}");
    }
    for t in [0.5, 0.6, 0.7499] {
        let d = m(t);
        assert!(close(d[1], xdd_on, 1e-12), "xdd {} at {t}", d[1]);
        assert!(close(d[3], thdd_on, 1e-12), "thdd {} at {t}", d[3]);
    }
    // two overlapping pulses add
    cfg.pushes.push(Push::Force {
        time_s: 0.6,
        force_n: -1.0,
        duration_s: 1.0,
    });
    let plant = Plant::new(&cfg);
    let d = plant.rhs(0.7, &s, &u);
    assert!(close(d[1], xdd_on * 0.75, 1e-12), "xdd {}", d[1]);
    let d = plant.rhs(1.0, &s, &u);
    assert!(close(d[1], -xdd_on * 0.25, 1e-12), "xdd {}", d[1]);
}

#[test]
fn wheel_torque_is_the_drive_torque_or_the_contact_torque() {
    // no backlash: T - e alpha_dot, alpha_dot = xd / r - thd
    let cfg = smooth_cfg();
    let plant = Plant::new(&cfg);
    let r = cfg.params.wheel_radius_m;
    let u = PlantInput {
        torque_nm: 0.7,
        emf_damping_nms_per_rad: 0.15,
        ..Default::default()
    };
    let s = [0.1, 0.4, 0.2, -1.1, 0.0, 0.0];
    let want = 0.7 - 0.15 * (0.4 / r + 1.1);
    assert!(close(plant.wheel_torque(&s, &u), want, 1e-13));
    // backlash: zero inside the play, k (|beta| - w/2) sgn(beta) + c betad beyond it
    let cfg = backlash_cfg(); // width 0.03, k 150, c 0.4
    let plant = Plant::new(&cfg);
    for (beta, betad, want) in [
        (0.0, 3.0, 0.0),
        (0.014, -2.0, 0.0),
        (-0.0149, 5.0, 0.0),
        (0.025, 0.0, 150.0 * 0.01),
        (0.025, -1.0, 150.0 * 0.01 - 0.4),
        (-0.035, 0.0, -150.0 * 0.02),
        (-0.035, 2.0, -150.0 * 0.02 + 0.8),
    ] {
        let s = [0.0, 0.3, 0.1, 0.2, beta, betad];
        let got = plant.wheel_torque(&s, &u);
        assert!(
            close(got, want, 1e-12),
            "beta {beta} betad {betad}: {got} want {want}"
        );
    }
}

#[test]
fn wheel_angles_follow_rolling_without_slip() {
    // section 4.1: phi_i = (x + s_i (W/2) psi) / r_i - th + beta
    for scale in [[1.0, 1.0], [0.95, 1.05]] {
        for psi in [0.0, 0.7, -2.1] {
            let cfg = PlantConfig {
                wheel_radius_scale: scale,
                wheel_base_m: 0.3,
                initial_heading_rad: psi,
                ..Default::default()
            };
            let mut plant = Plant::new(&cfg);
            plant.state = [0.45, 0.0, 0.12, 0.0, 0.004, 0.0];
            let r = cfg.params.wheel_radius_m;
            let want = [
                (0.45 - 0.15 * psi) / (r * scale[0]) - 0.12 + 0.004,
                (0.45 + 0.15 * psi) / (r * scale[1]) - 0.12 + 0.004,
            ];
            let got = plant.wheel_angles_rad();
            assert_close_slice(&got, &want, 1e-13, &format!("scale {scale:?} psi {psi}"));
        }
    }
}

#[test]
fn check_fallen_clamps_at_the_fall_angle() {
    let mut plant = Plant::new(&PlantConfig::default());
    // below the angle: nothing changes
    plant.state = [0.1, 0.2, 0.99, 0.3, 0.01, 0.4];
    plant.yaw = [0.1, 0.5, 0.2, 0.3];
    assert!(!plant.check_fallen(1.0));
    assert_eq!(plant.state, [0.1, 0.2, 0.99, 0.3, 0.01, 0.4]);
    assert_eq!(plant.yaw, [0.1, 0.5, 0.2, 0.3]);
    // reaching it: fallen, frozen at the angle with its sign, velocities zero
    for (th, want) in [(1.0, 1.0), (1.3, 1.0), (-1.0, -1.0), (-2.0, -1.0)] {
        plant.state = [0.1, 0.2, th, 0.3, 0.01, 0.4];
        plant.yaw = [0.1, 0.5, 0.2, 0.3];
        assert!(plant.check_fallen(1.0), "th {th}");
        assert_eq!(plant.state, [0.1, 0.0, want, 0.0, 0.01, 0.0], "th {th}");
        assert_eq!(plant.yaw, [0.1, 0.0, 0.2, 0.3], "th {th}");
    }
    // a non-finite angle counts as fallen and is put back at 0
    for th in [f64::NAN, f64::INFINITY] {
        plant.state = [0.1, 0.2, th, 0.3, 0.01, 0.4];
        assert!(plant.check_fallen(1.0));
        assert_eq!(plant.state, [0.1, 0.0, 0.0, 0.0, 0.01, 0.0]);
    }
}

// ----------------------------------------------------------------------------------------
// Integration (section 5)
// ----------------------------------------------------------------------------------------

/// `Plant::rk4` and `Plant::advance` against the reference RK4 from random states.
fn compare_steps(cfg: &PlantConfig, seed: u64, input: impl Fn(&mut Gen) -> PlantInput) {
    let oracle = Ref::new(cfg);
    let mut g = Gen(seed);
    for k in 0..40 {
        let mut plant = Plant::new(cfg);
        let mut s = random_state(&mut g);
        s[2] = g.sym(0.3);
        if cfg.backlash.width_rad > 0.0 {
            s[4] = g.sym(0.03);
            s[5] = g.sym(0.5);
        }
        // with the yaw drawn, each of psi and psidot is at rest in some cases: a step from
        // a yaw at rest must still turn the robot if the input or the wheels make it
        let y = if cfg.initial_yaw_rate_radps != 0.0 {
            let psi = if k % 4 < 2 { g.sym(1.0) } else { 0.0 };
            let psid = if k % 2 == 0 { g.sym(2.0) } else { 0.0 };
            [psi, psid, g.sym(1.0), g.sym(1.0)]
        } else {
            [0.0, 0.0, g.sym(1.0), g.sym(1.0)]
        };
        let u = input(&mut g);
        let t = g.next();
        plant.state = s;
        plant.yaw = y;
        let dt = 1e-3;
        plant.rk4(t, dt, &u);
        let (ws, wy) = oracle.rk4(t, dt, &s, &y, &u);
        let what = format!("rk4 case {k}: s {s:?} y {y:?} u {u:?}");
        assert_close_slice(&plant.state, &ws, 1e-10, &what);
        assert_close_slice(&plant.yaw, &wy, 1e-10, &what);
        // advance: 4 substeps of a 2 ms period, the input held
        let mut plant = Plant::new(cfg);
        plant.state = s;
        plant.yaw = y;
        plant.advance(t, 2e-3, 4, &u);
        let (mut ws, mut wy) = (s, y);
        for i in 0..4 {
            (ws, wy) = oracle.rk4(t + i as f64 * 5e-4, 5e-4, &ws, &wy, &u);
        }
        let what = format!("advance case {k}: s {s:?} y {y:?} u {u:?}");
        assert_close_slice(&plant.state, &ws, 1e-10, &what);
        assert_close_slice(&plant.yaw, &wy, 1e-10, &what);
    }
}

#[test]
fn rk4_of_a_plain_plant_matches_classical_rk4() {
    compare_steps(&smooth_cfg(), 11, random_input);
    let flat = PlantConfig {
        slope_rad: 0.0,
        ..smooth_cfg()
    };
    compare_steps(&flat, 12, random_input);
}

#[test]
fn rk4_with_pushes_coulomb_or_backlash_matches_classical_rk4() {
    let mut pushed = smooth_cfg();
    pushed.pushes = vec![Push::Force {
        time_s: 0.3,
        force_n: 2.5,
        duration_s: 0.4,
    }];
    compare_steps(&pushed, 13, random_input);
    // slipping Coulomb friction (speeds far outside the band): smooth over a step
    compare_steps(&coulomb_cfg(0.05, 0.8), 14, random_input);
    compare_steps(&backlash_cfg(), 15, random_input);
}

#[test]
fn rk4_while_yawing_matches_classical_rk4() {
    // a yaw torque, a damping difference, both or neither
    let yawing = |g: &mut Gen| {
        let pick = g.next();
        PlantInput {
            yaw_torque_nm: if pick < 0.5 { g.sym(0.4) } else { 0.0 },
            emf_damping_diff_nms_per_rad: if pick > 0.25 && pick < 0.75 {
                g.sym(0.05)
            } else {
                0.0
            },
            ..random_input(g)
        }
    };
    let cfg = PlantConfig {
        initial_yaw_rate_radps: 1.0, // marks "draw a yaw state" for compare_steps
        ..smooth_cfg()
    };
    compare_steps(&cfg, 16, yawing);
    let cfg = PlantConfig {
        wheel_radius_scale: [0.97, 1.02],
        ..cfg
    };
    compare_steps(&cfg, 17, yawing);
    let cfg = PlantConfig {
        initial_yaw_rate_radps: 1.0,
        ..backlash_cfg()
    };
    compare_steps(&cfg, 18, yawing);
}

#[test]
fn a_planar_step_carries_the_world_position_along_x() {
    // yaw at rest at heading 0: X advances by exactly what x does, Y and psi stay
    let mut plant = Plant::new(&smooth_cfg());
    plant.state = [0.2, 0.5, 0.1, -0.3, 0.0, 0.0];
    plant.yaw = [0.0, 0.0, 1.0, -2.0];
    let u = PlantInput {
        torque_nm: 0.3,
        ..Default::default()
    };
    for i in 0..10 {
        plant.rk4(i as f64 * 1e-3, 1e-3, &u);
    }
    plant.advance(0.01, 0.01, 5, &u);
    assert!(close(plant.yaw[WORLD_X], 1.0 + plant.state[0] - 0.2, 1e-12));
    assert_eq!(plant.yaw[WORLD_Y], -2.0);
    assert_eq!(plant.yaw[PSI], 0.0);
}

#[test]
fn equal_wheels_decouple_the_pitch_from_the_yaw_to_the_bit() {
    // Section 4.1: with equal radii and equal motors (dD = 0) the pitch does not see the
    // yaw, and plant.rs promises the planar plant's pitch "bit for bit". Here with a slope,
    // viscous frictions, and then Coulomb friction and a push, and backlash: a turning
    // robot (yaw torque, yaw rate, heading) against a straight one, step by step.
    let mut pushed = coulomb_cfg(0.05, 0.8);
    pushed.pushes = vec![Push::Force {
        time_s: 0.01,
        force_n: 1.5,
        duration_s: 0.02,
    }];
    for cfg in [smooth_cfg(), pushed, backlash_cfg()] {
        let mut straight = Plant::new(&cfg);
        let mut turning = Plant::new(&cfg);
        let s0 = [0.1, 0.3, 0.08, -0.4, 0.02, 0.1];
        straight.state = s0;
        turning.state = s0;
        turning.yaw = [0.4, 0.7, 0.0, 0.0];
        for k in 0..50 {
            let t = k as f64 * 1e-3;
            let u = PlantInput {
                torque_nm: 0.2 * (40.0 * t).sin(),
                emf_damping_nms_per_rad: 0.06,
                ..Default::default()
            };
            let yawing = PlantInput {
                yaw_torque_nm: 0.15,
                ..u
            };
            if k % 2 == 0 {
                straight.rk4(t, 1e-3, &u);
                turning.rk4(t, 1e-3, &yawing);
            } else {
                straight.advance(t, 1e-3, 2, &u);
                turning.advance(t, 1e-3, 2, &yawing);
            }
            for i in 0..N_STATES {
                assert_eq!(
                    straight.state[i].to_bits(),
                    turning.state[i].to_bits(),
                    "step {k} state {i}: {} vs {}",
                    straight.state[i],
                    turning.state[i]
                );
            }
        }
        assert_eq!(straight.yaw[PSI], 0.0);
        assert!(turning.yaw[PSI] > 0.4, "it turned: {}", turning.yaw[PSI]);
    }
}

#[test]
fn long_fast_steps_match_classical_rk4() {
    // Steps of 50 ms at up to 6 rad/s turn the body by up to 0.3 rad within a step, so the
    // stage angles are far from the step's start: their sines must be the true ones
    // (section 5: "larger steps call sin_cos"), not a short Taylor series.
    for (k, cfg) in [smooth_cfg(), backlash_cfg()].into_iter().enumerate() {
        let oracle = Ref::new(&cfg);
        let mut g = Gen(40 + k as u64);
        for case in 0..30 {
            let mut s = random_state(&mut g);
            s[2] = g.sym(0.3);
            s[3] = g.sym(6.0);
            let y = [0.0, 0.0, 0.0, 0.0];
            let u = random_input(&mut g);
            let mut plant = Plant::new(&cfg);
            plant.state = s;
            plant.rk4(0.0, 0.05, &u);
            let (ws, wy) = oracle.rk4(0.0, 0.05, &s, &y, &u);
            let what = format!("case {case}: s {s:?} u {u:?}");
            assert_close_slice(&plant.state, &ws, 1e-10, &what);
            assert_close_slice(&plant.yaw, &wy, 1e-10, &what);
            // and with the yaw moving (the other integrator)
            let y = [0.3, 0.5, 0.0, 0.0];
            let mut plant = Plant::new(&cfg);
            plant.state = s;
            plant.yaw = y;
            plant.advance(0.0, 0.1, 2, &u);
            let (ws, wy) = oracle.rk4(0.0, 0.05, &s, &y, &u);
            let (ws, wy) = oracle.rk4(0.05, 0.05, &ws, &wy, &u);
            assert_close_slice(&plant.state, &ws, 1e-10, &what);
            assert_close_slice(&plant.yaw, &wy, 1e-10, &what);
        }
    }
}

#[test]
fn stage_angles_are_exact_under_a_strong_gravity_gain() {
    // With gravity scaled up 10^4 times, the pitch acceleration is `~ (a b g / det) sin th`
    // with a gain of about 5e5 1/s^2: an error of e in a stage's sin(th) moves thetadot after
    // one 1 ms step by about 300 e. Upright at th = 0 and 3.5 rad/s, the middle stages sit at
    // th = 1.75e-3 rad, inside the range where plant.rs shifts the angle by a series (section
    // 5: "exact to below 1e-19"); the step must still be the reference RK4's to a few ulps.
    let mut cfg = PlantConfig::default();
    cfg.params.gravity_mps2 = 9.81e4;
    let oracle = Ref::new(&cfg);
    for (th, thd) in [(0.0, 3.5), (0.0, -3.9), (1e-4, 2.0), (-2e-4, -3.0)] {
        let s = [0.0, 0.0, th, thd, 0.0, 0.0];
        let mut plant = Plant::new(&cfg);
        plant.state = s;
        let u = PlantInput::default();
        plant.rk4(0.0, 1e-3, &u);
        let (ws, _) = oracle.rk4(0.0, 1e-3, &s, &[0.0; N_YAW], &u);
        let mut yawing = Plant::new(&cfg);
        yawing.state = s;
        yawing.yaw = [0.0, 0.2, 0.0, 0.0];
        yawing.rk4(0.0, 1e-3, &u);
        // the two agree to about 2e-16 here; the series' last terms move the result by ~1e-13
        for i in 0..4 {
            let (p, y, w) = (plant.state[i], yawing.state[i], ws[i]);
            assert!(close(p, w, 2e-15), "th {th} thd {thd} [{i}]: {p} vs {w}");
            assert!(
                close(y, w, 2e-15),
                "yawing th {th} thd {thd} [{i}]: {y} vs {w}"
            );
        }
    }
}

#[test]
fn pushes_are_felt_at_the_rk4_stage_times() {
    // Section 5: force pulses are evaluated at the RK4 stage times t, t + h/2, t + h/2,
    // t + h. Steps started at eighths of a step around both edges of a 1.3-step pulse put
    // every stage on either side of an edge in some case; each step is the reference's.
    let dt = 1e-3;
    let t0 = 0.1;
    for (k, base) in [smooth_cfg(), backlash_cfg(), coulomb_cfg(0.05, 0.8)]
        .into_iter()
        .enumerate()
    {
        let cfg = PlantConfig {
            pushes: vec![Push::Force {
                time_s: t0,
                force_n: 5.0,
                duration_s: 1.3 * dt,
            }],
            ..base
        };
        let oracle = Ref::new(&cfg);
        for j in -12..24 {
            let t = t0 + j as f64 * dt / 8.0;
            let s = [0.0, 0.2, 0.05, 0.3, 0.02, 0.1];
            let s = if k == 1 {
                s
            } else {
                [s[0], s[1], s[2], s[3], 0.0, 0.0]
            };
            let u = PlantInput {
                torque_nm: 0.1,
                emf_damping_nms_per_rad: 0.05,
                ..Default::default()
            };
            for y in [[0.0; N_YAW], [0.2, 0.5, 0.0, 0.0]] {
                let mut plant = Plant::new(&cfg);
                plant.state = s;
                plant.yaw = y;
                plant.rk4(t, dt, &u);
                let (ws, wy) = oracle.rk4(t, dt, &s, &y, &u);
                let what = format!("cfg {k} rk4 from t0 + {j}/8 step, yaw {y:?}");
                assert_close_slice(&plant.state, &ws, 1e-12, &what);
                assert_close_slice(&plant.yaw, &wy, 1e-12, &what);
                // advance: a period of two steps, the second starting at t + dt
                let mut plant = Plant::new(&cfg);
                plant.state = s;
                plant.yaw = y;
                plant.advance(t, 2.0 * dt, 2, &u);
                let (ws, wy) = oracle.rk4(t, dt, &s, &y, &u);
                let (ws, wy) = oracle.rk4(t + dt, dt, &ws, &wy, &u);
                let what = format!("cfg {k} advance from t0 + {j}/8 step, yaw {y:?}");
                assert_close_slice(&plant.state, &ws, 1e-12, &what);
                assert_close_slice(&plant.yaw, &wy, 1e-12, &what);
            }
        }
    }
}

#[test]
fn barely_turning_steps_match_classical_rk4() {
    // Near rest the stage angles differ from the step's start by h k, below a nanoradian
    // here: each stage's sin and cos must be those of its own angle (section 5). A stage that
    // took a wrong shift (say 0.5 / h instead of 0.5 h times the rate) would still be inside
    // the series' range at these rates and would move the pitch visibly.
    let mut pushed = smooth_cfg();
    pushed.pushes = vec![Push::Force {
        time_s: 0.0,
        force_n: 0.01,
        duration_s: 1.0,
    }];
    for (k, cfg) in [PlantConfig::default(), smooth_cfg(), pushed, backlash_cfg()]
        .into_iter()
        .enumerate()
    {
        let oracle = Ref::new(&cfg);
        for (th, thd) in [(0.0, 1e-6), (0.0, -3e-6), (2e-7, 5e-7), (-1e-8, 0.0)] {
            for y in [[0.0; N_YAW], [0.0, 1e-6, 0.0, 0.0]] {
                let s = [0.0, 1e-6, th, thd, 0.0, 0.0];
                let u = PlantInput::default();
                let mut plant = Plant::new(&cfg);
                plant.state = s;
                plant.yaw = y;
                plant.rk4(0.0, 1e-3, &u);
                let (ws, wy) = oracle.rk4(0.0, 1e-3, &s, &y, &u);
                // absolute errors far below the states' own size (~1e-6 .. 1e-9)
                for i in 0..N_STATES {
                    let (p, w) = (plant.state[i], ws[i]);
                    assert!(
                        (p - w).abs() <= 1e-13 * (1e-6 + w.abs()),
                        "cfg {k} th {th} thd {thd} y {y:?} [{i}]: {p:e} vs {w:e}"
                    );
                }
                for i in 0..N_YAW {
                    let (p, w) = (plant.yaw[i], wy[i]);
                    assert!(
                        (p - w).abs() <= 1e-13 * (1e-6 + w.abs()),
                        "cfg {k} yaw [{i}]: {p:e} vs {w:e}"
                    );
                }
            }
        }
    }
}

#[test]
fn stage_cosines_are_exact_under_a_nearly_singular_mass_matrix() {
    // The stage cosines enter the mass matrix's determinant `det = a c - (b cos)^2`. With a
    // nearly massless wheel and body inertia, `det` is about 1e-4 of `b^2` (here
    // `(m_w + I_w/r^2)(I_p + m_p l^2) + m_p I_p ~ 1e-6` against `b^2 = 0.01`), so a relative
    // error e in a stage's cos(th) moves that stage's accelerations by about
    // `2 b^2 / det e ~ 2e4 e`. Upright at th = 0 with |thd| = 3.8 rad/s and h = 1 ms, the
    // stage-1 pitch acceleration is 0 (h1 = h2 = 0 at rest upright on the flat), so stages 2
    // and 3 sit at th = +-h/2 thd = +-1.9e-3 rad: inside the series' range (section 5: "exact
    // to below 1e-19"). A cosine off by 1e-14 there (say `cd`'s `d4 (1/24 - d2/720)` with
    // `d2 + 1/720` for `d2 / 720`: +d4/720 = 1.8e-14) moves the speeds after the step by ~2e-10
    // relative; rounding, amplified alike, stays below 2e4 ulp ~ 2e-12.
    let mut cfg = PlantConfig::default();
    cfg.params.body_mass_kg = 1.0;
    cfg.params.com_height_m = 0.1;
    cfg.params.wheel_mass_kg = 1e-6;
    cfg.params.wheel_inertia_kgm2 = 1e-12;
    cfg.params.body_inertia_kgm2 = 1e-6;
    let oracle = Ref::new(&cfg);
    // the amplification claimed above, from the reference's own terms
    let det = oracle.a * oracle.c - oracle.b * oracle.b;
    assert!(det > 0.0 && det < 2e-4 * oracle.b * oracle.b, "det {det}");
    for thd in [3.8, -3.8, 3.0] {
        let s = [0.0, 0.0, 0.0, thd, 0.0, 0.0];
        let u = PlantInput::default();
        let (ws, wy) = oracle.rk4(0.0, 1e-3, &s, &[0.0; N_YAW], &u);
        // the plain integrator, the pitch integrator (a push, due long after this step, makes
        // the plant not plain) and the yawing one
        let mut pushed = cfg.clone();
        pushed.pushes = vec![Push::Force {
            time_s: 10.0,
            force_n: 1.0,
            duration_s: 1.0,
        }];
        for (k, (c, y)) in [
            (cfg.clone(), [0.0; N_YAW]),
            (pushed, [0.0; N_YAW]),
            (cfg.clone(), [0.0, 1e-9, 0.0, 0.0]),
        ]
        .into_iter()
        .enumerate()
        {
            let mut plant = Plant::new(&c);
            plant.state = s;
            plant.yaw = y;
            plant.rk4(0.0, 1e-3, &u);
            let (ws, wy) = if y == [0.0; N_YAW] {
                (ws, wy)
            } else {
                oracle.rk4(0.0, 1e-3, &s, &y, &u)
            };
            let what = format!("integrator {k}, thd {thd}");
            assert_close_slice(&plant.state, &ws, 1e-11, &what);
            assert_close_slice(&plant.yaw, &wy, 1e-11, &what);
        }
    }
}
