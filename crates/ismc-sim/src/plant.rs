//! The true robot: equations (1), (2) of the paper model with Karnopp
//! stick-slip Coulomb friction, optional drivetrain backlash and a DC-motor
//! input that is affine in the motor speed (back-EMF), and beside them the decoupled yaw
//! degree of freedom driven by the differential wheel torque, with per-wheel asymmetry of the
//! wheel radius, and the robot's position and heading in the world, integrated by
//! fixed-step RK4 (`docs/ALGORITHMS.md` sections 4-5).

use crate::config::{PlantConfig, Push};

/// Number of plant states: `[x, xdot, theta, thetadot, beta, betadot]`,
/// where `beta` is the backlash coordinate (motor side minus wheel side, at
/// the wheel) and stays 0 without backlash.
pub const N_STATES: usize = 6;

/// Number of yaw states, [`Plant::yaw`]: `[psi, psidot, X, Y]`, the heading (counter-clockwise
/// seen from above, 0 along the world `X` axis), its rate, and the axle centre in the world [m].
pub const N_YAW: usize = 4;
/// Index of the heading `psi` [rad] in [`Plant::yaw`].
pub const PSI: usize = 0;
/// Index of the yaw rate `psidot` [rad/s] in [`Plant::yaw`].
pub const PSI_DOT: usize = 1;
/// Index of the world position `X` [m] in [`Plant::yaw`].
pub const WORLD_X: usize = 2;
/// Index of the world position `Y` [m] in [`Plant::yaw`].
pub const WORLD_Y: usize = 3;

/// The drive input held over one tick. The torque that reaches the
/// drivetrain is `torque_nm - emf_damping_nms_per_rad * omega`, with `omega`
/// the motor-side speed relative to the body at the wheel [rad/s]. An ideal
/// torque source has zero damping. Per wheel (`docs/ALGORITHMS.md` section 4.1):
/// `T_L = (torque_nm - yaw_torque_nm) / 2`, `T_R = (torque_nm + yaw_torque_nm) / 2`, and the
/// same for the damping with `emf_damping_diff_nms_per_rad`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantInput {
    /// Torque at zero speed, both wheels [N m].
    pub torque_nm: f64,
    /// Back-EMF damping, both wheels [N m s/rad].
    pub emf_damping_nms_per_rad: f64,
    /// Torque at zero speed, right wheel minus left wheel [N m].
    pub yaw_torque_nm: f64,
    /// Back-EMF damping, right wheel minus left wheel [N m s/rad].
    pub emf_damping_diff_nms_per_rad: f64,
}

/// The drive terms of a plain plant's accelerations ([`plain_accel`]) under one held input.
/// With `T` the torque, `e` the back-EMF damping, `r` the wheel radius and the viscous
/// frictions `c_jv`, `c_gv`, the joint torque `tau_v = T - e (xdot / r - thetadot) + c_jv
/// thetadot` is affine in the two speeds, and so are the generalised forces
/// `h1 = b sin(theta+phi) thetadot^2 - m g sin phi + tau_v / r - c_gv xdot` and
/// `h2 = b g sin theta - tau_v` (`docs/ALGORITHMS.md` section 4). Their coefficients are
/// computed once per step, so a stage's accelerations wait on one multiply-add per speed
/// rather than on the chain through `tau_v` (a single robot's tick is one long dependency
/// chain). The single-robot plant and the batch lanes ([`crate::batch`]) both use this, so
/// they agree bit for bit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PlainDrive {
    /// `h1` at rest: `T / r - m g sin phi` [N].
    pub h1_0: f64,
    /// `d h1 / d xdot = -(e / r^2 + c_gv)` [N s/m].
    pub h1_xd: f64,
    /// `d h1 / d thetadot` without the centripetal term: `(e + c_jv) / r` [N s/rad].
    pub h1_thd: f64,
    /// `h2` at rest without gravity: `-T` [N m].
    pub h2_0: f64,
    /// `d h2 / d xdot = e / r` [N s].
    pub h2_xd: f64,
    /// `d h2 / d thetadot = -(e + c_jv)` [N m s/rad].
    pub h2_thd: f64,
}

impl PlainDrive {
    /// The coefficients for torque `torque_nm` [N m] and back-EMF damping `emf_nms` [N m s/rad]
    /// on a plant with `1 / r` = `inv_r` [1/m], `m g sin phi` = `ms_g_sin_phi` [N] and the
    /// viscous frictions `cjv` [N m s/rad], `cgv` [N s/m].
    #[inline(always)]
    pub(crate) fn new(
        torque_nm: f64,
        emf_nms: f64,
        inv_r: f64,
        ms_g_sin_phi: f64,
        cjv: f64,
        cgv: f64,
    ) -> Self {
        let e_j = emf_nms + cjv;
        Self {
            h1_0: torque_nm * inv_r - ms_g_sin_phi,
            h1_xd: -(emf_nms * inv_r * inv_r + cgv),
            h1_thd: e_j * inv_r,
            h2_0: -torque_nm,
            h2_xd: emf_nms * inv_r,
            h2_thd: -e_j,
        }
    }
}

/// The generalised forces `(h1, h2)` [N, N m] of a plant whose joint torque is affine in the
/// speeds ([`PlainDrive`]), with the inertia term `b`, `b g` = `bg`, the speeds `xd`, `thd`,
/// `sn = sin(theta + phi)` and `st = sin theta`, before any push force or Coulomb term.
#[inline(always)]
pub(crate) fn affine_forces(
    b: f64,
    bg: f64,
    d: &PlainDrive,
    xd: f64,
    thd: f64,
    sn: f64,
    st: f64,
) -> (f64, f64) {
    // `bg st + h2_0` waits on the angle only, which each stage knows a stage before its speeds
    let h1 = (b * sn * thd) * thd + ((d.h1_0 + d.h1_xd * xd) + d.h1_thd * thd);
    let h2 = ((bg * st + d.h2_0) + d.h2_xd * xd) + d.h2_thd * thd;
    (h1, h2)
}

/// The mass matrix `[[a, b co], [b co, c]]` (`co = cos(theta + phi)`) inverted by its
/// determinant, as the three products `(a, b co, c) / det` that multiply the forces:
/// `xddot = c/det r1 - b co/det r2`, `thetaddot = a/det r2 - b co/det r1`. It depends on the
/// angle only, so it is off the chain through the speeds.
#[inline(always)]
pub(crate) fn inverse_mass(a: f64, b: f64, c: f64, co: f64) -> (f64, f64, f64) {
    let (bco, inv_det) = mass_terms(a, b, c, co);
    (a * inv_det, bco * inv_det, c * inv_det)
}

/// The mass matrix's off-diagonal `b co` and `1 / det` (`det = a c - (b co)^2`), which
/// [`inverse_mass`] and the Karnopp solve both start from.
#[inline(always)]
fn mass_terms(a: f64, b: f64, c: f64, co: f64) -> (f64, f64) {
    let bco = b * co;
    (bco, 1.0 / (a * c - bco * bco))
}

/// `(xddot, thetaddot)` from the forces `(r1, r2)` and [`inverse_mass`]'s `(ai, bi, ci)`.
#[inline(always)]
pub(crate) fn accelerations((ai, bi, ci): (f64, f64, f64), r1: f64, r2: f64) -> (f64, f64) {
    (ci * r1 - bi * r2, ai * r2 - bi * r1)
}

/// `(xddot, thetaddot)` of a plain plant ([`Plant::plain`]: no backlash, Coulomb friction or
/// push force) from the inertia terms `a, b, c`, `b g` = `bg`, the drive terms `d`, the speeds
/// `xd`, `thd` and `sn = sin(theta + phi)`, `co = cos(theta + phi)`, `st = sin theta`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn plain_accel(
    a: f64,
    b: f64,
    c: f64,
    bg: f64,
    d: &PlainDrive,
    xd: f64,
    thd: f64,
    (sn, co, st): (f64, f64, f64),
) -> (f64, f64) {
    let inv_m = inverse_mass(a, b, c, co);
    let (h1, h2) = affine_forces(b, bg, d, xd, thd, sn, st);
    accelerations(inv_m, h1, h2)
}

/// Plant parameters, precomputed.
#[derive(Debug, Clone)]
pub struct Plant {
    pub(crate) a: f64,
    pub(crate) b: f64,
    pub(crate) c: f64,
    pub(crate) ms_g_sin_phi: f64,
    pub(crate) g: f64,
    /// `b g` [kg m^2/s^2].
    pub(crate) bg: f64,
    pub(crate) r: f64,
    pub(crate) l: f64,
    pub(crate) inv_r: f64,
    pub(crate) phi: f64,
    pub(crate) cos_phi: f64,
    pub(crate) sin_phi: f64,
    pub(crate) cjv: f64,
    pub(crate) cjc: f64,
    pub(crate) cgv: f64,
    pub(crate) cgc: f64,
    pub(crate) band: f64,
    pub(crate) inv_relax: f64,
    pub(crate) backlash_half: f64,
    pub(crate) backlash_k: f64,
    pub(crate) backlash_c: f64,
    pub(crate) inv_motor_j: f64,
    pub(crate) has_backlash: bool,
    pub(crate) has_coulomb: bool,
    pub(crate) forces: Vec<(f64, f64, f64)>,
    /// Half the wheel base `W / 2` [m].
    pub(crate) half_base: f64,
    /// `W / (2 r)` [m/m].
    pub(crate) half_base_over_r: f64,
    /// `1 / J` [1/(kg m^2)].
    pub(crate) inv_yaw_inertia: f64,
    /// Yaw friction `c_psi` [N m s/rad].
    pub(crate) yaw_friction: f64,
    /// The wheel radii differ: the per-wheel forces of section 4.1.
    pub(crate) asymmetric_radii: bool,
    /// `1 / r_L`, `1 / r_R` [1/m].
    pub(crate) inv_r_wheel: [f64; 2],
    /// Current state.
    pub state: [f64; N_STATES],
    /// Current yaw state `[psi, psidot, X, Y]` ([`PSI`], [`PSI_DOT`], [`WORLD_X`], [`WORLD_Y`]).
    pub yaw: [f64; N_YAW],
}

impl Plant {
    /// Build from the plant configuration, at its initial state.
    pub fn new(cfg: &PlantConfig) -> Self {
        let p = &cfg.params;
        let f = &cfg.friction;
        let bl = &cfg.backlash;
        let mut state = [0.0; N_STATES];
        state[..4].copy_from_slice(&cfg.initial_state);
        let yaw = [
            cfg.initial_heading_rad,
            cfg.initial_yaw_rate_radps,
            0.0,
            0.0,
        ];
        let forces = cfg
            .pushes
            .iter()
            .filter_map(|p| match *p {
                Push::Force {
                    time_s,
                    force_n,
                    duration_s,
                } => Some((time_s, time_s + duration_s, force_n)),
                Push::Impulse { .. } => None,
            })
            .collect();
        Self {
            a: p.a(),
            b: p.b(),
            c: p.c(),
            ms_g_sin_phi: (p.wheel_mass_kg + p.body_mass_kg) * p.gravity_mps2 * cfg.slope_rad.sin(),
            g: p.gravity_mps2,
            bg: p.b() * p.gravity_mps2,
            r: p.wheel_radius_m,
            l: p.com_height_m,
            inv_r: 1.0 / p.wheel_radius_m,
            phi: cfg.slope_rad,
            cos_phi: cfg.slope_rad.cos(),
            sin_phi: cfg.slope_rad.sin(),
            cjv: f.joint_viscous_nms_per_rad,
            cjc: f.joint_coulomb_nm,
            cgv: f.ground_viscous_ns_per_m,
            cgc: f.ground_coulomb_n,
            band: f.stick_band,
            inv_relax: 1.0 / f.stick_relax_s,
            backlash_half: 0.5 * bl.width_rad,
            backlash_k: bl.stiffness_nm_per_rad,
            backlash_c: bl.damping_nms_per_rad,
            inv_motor_j: if bl.motor_inertia_kgm2 > 0.0 {
                1.0 / bl.motor_inertia_kgm2
            } else {
                0.0
            },
            has_backlash: bl.width_rad > 0.0,
            has_coulomb: f.joint_coulomb_nm > 0.0 || f.ground_coulomb_n > 0.0,
            forces,
            half_base: 0.5 * cfg.wheel_base_m,
            half_base_over_r: 0.5 * cfg.wheel_base_m / p.wheel_radius_m,
            inv_yaw_inertia: 1.0 / cfg.yaw_inertia_kgm2,
            yaw_friction: cfg.yaw_friction_nms_per_rad,
            asymmetric_radii: cfg.wheel_radius_scale[0] != 1.0 || cfg.wheel_radius_scale[1] != 1.0,
            inv_r_wheel: [
                1.0 / (p.wheel_radius_m * cfg.wheel_radius_scale[0]),
                1.0 / (p.wheel_radius_m * cfg.wheel_radius_scale[1]),
            ],
            state,
            yaw,
        }
    }

    /// Each wheel's angle relative to the body `[left, right]` [rad] on the ground (rolling
    /// without slip): `(x -+ (W/2) psi) / r_i - theta + beta`.
    pub fn wheel_angles_rad(&self) -> [f64; 2] {
        let s = &self.state;
        let psi = self.yaw[PSI];
        if self.asymmetric_radii || psi != 0.0 {
            let d = self.half_base * psi;
            [
                (s[0] - d) * self.inv_r_wheel[0] - s[2] + s[4],
                (s[0] + d) * self.inv_r_wheel[1] - s[2] + s[4],
            ]
        } else {
            let w = s[0] / self.r - s[2] + s[4];
            [w, w]
        }
    }

    /// Push force active at time `t` [N].
    #[inline]
    fn push_force(&self, t: f64) -> f64 {
        let mut f = 0.0;
        for &(t0, t1, force) in &self.forces {
            if t >= t0 && t < t1 {
                f += force;
            }
        }
        f
    }

    /// The torque the drivetrain delivers to the wheels for state `s` [N m]
    /// (the contact torque with backlash).
    pub fn wheel_torque(&self, s: &[f64; N_STATES], input: &PlantInput) -> f64 {
        let alpha_dot = s[1] / self.r - s[3];
        if self.has_backlash {
            self.contact_torque(s)
        } else {
            input.torque_nm - input.emf_damping_nms_per_rad * alpha_dot
        }
    }

    #[inline]
    fn contact_torque(&self, s: &[f64; N_STATES]) -> f64 {
        let beta = s[4];
        let h = self.backlash_half;
        if beta > h {
            self.backlash_k * (beta - h) + self.backlash_c * s[5]
        } else if beta < -h {
            self.backlash_k * (beta + h) + self.backlash_c * s[5]
        } else {
            0.0
        }
    }

    /// Time derivative of the state at time `t` [s].
    #[inline]
    pub fn rhs(&self, t: f64, s: &[f64; N_STATES], input: &PlantInput) -> [f64; N_STATES] {
        self.rhs_full(t, s, &self.yaw, input).0
    }

    /// Time derivative of the pitch states `s` and the yaw states `y` at time `t` [s].
    #[inline]
    pub fn rhs_full(
        &self,
        t: f64,
        s: &[f64; N_STATES],
        y: &[f64; N_YAW],
        input: &PlantInput,
    ) -> ([f64; N_STATES], [f64; N_YAW]) {
        self.rhs_trig::<true>(t, s, y, input, crate::trig::sin_cos(s[2]))
    }

    /// Whether the yaw stays at rest over a step under `input`: equal wheels, no yaw torque or
    /// damping difference, no heading or yaw rate. The pitch is then the planar plant's, bit
    /// for bit, and the step integrates the pitch states only (`X` follows `x`).
    #[inline(always)]
    fn planar(&self, input: &PlantInput) -> bool {
        !self.asymmetric_radii
            && self.yaw[PSI] == 0.0
            && self.yaw[PSI_DOT] == 0.0
            && input.yaw_torque_nm == 0.0
            && input.emf_damping_diff_nms_per_rad == 0.0
    }

    /// [`Plant::rhs_full`] with `(sin theta, cos theta)` supplied by the caller; without `YAW`
    /// the yaw terms are left out (they are zero for a planar step: [`Plant::planar`]) and the
    /// yaw derivative is zero.
    #[inline(always)]
    fn rhs_trig<const YAW: bool>(
        &self,
        t: f64,
        s: &[f64; N_STATES],
        y: &[f64; N_YAW],
        input: &PlantInput,
        (st, ct): (f64, f64),
    ) -> ([f64; N_STATES], [f64; N_YAW]) {
        let (xd, thd) = (s[1], s[3]);
        let psid = y[PSI_DOT];
        let alpha_dot = xd * self.inv_r - thd;
        let (mut u, drive) = if self.has_backlash {
            let drive = input.torque_nm - input.emf_damping_nms_per_rad * (alpha_dot + s[5]);
            (self.contact_torque(s), drive)
        } else {
            (
                input.torque_nm - input.emf_damping_nms_per_rad * alpha_dot,
                0.0,
            )
        };
        // the differential mode (section 4.1): w = (W/2) psid / r is each wheel's speed
        // relative to the body beyond the common alpha_dot (right +w, left -w)
        let w = self.half_base_over_r * psid;
        let dd = input.emf_damping_diff_nms_per_rad;
        let (q_psi, extra_x) = if !YAW {
            (0.0, 0.0)
        } else if self.asymmetric_radii {
            // per wheel, with each wheel's own radius
            let v = self.half_base * psid;
            let rel = [
                (xd - v) * self.inv_r_wheel[0] - thd,
                (xd + v) * self.inv_r_wheel[1] - thd,
            ];
            let t_l = 0.5 * (input.torque_nm - input.yaw_torque_nm)
                - 0.5 * (input.emf_damping_nms_per_rad - dd) * rel[0];
            let t_r = 0.5 * (input.torque_nm + input.yaw_torque_nm)
                - 0.5 * (input.emf_damping_nms_per_rad + dd) * rel[1];
            if !self.has_backlash {
                u = t_l + t_r;
            }
            let dtau = t_r - t_l;
            // split the common torque as the wheels deliver it; each pushes with 1 / r_i
            let (tl, tr) = (0.5 * (u - dtau), 0.5 * (u + dtau));
            let extra =
                tl * (self.inv_r_wheel[0] - self.inv_r) + tr * (self.inv_r_wheel[1] - self.inv_r);
            let q_psi = self.half_base * (tr * self.inv_r_wheel[1] - tl * self.inv_r_wheel[0]);
            (q_psi, extra)
        } else {
            if dd != 0.0 && !self.has_backlash {
                u -= dd * w;
            }
            let dtau = input.yaw_torque_nm - dd * alpha_dot - input.emf_damping_nms_per_rad * w;
            (self.half_base_over_r * dtau, 0.0)
        };
        let psidd = (q_psi - self.yaw_friction * psid) * self.inv_yaw_inertia;
        // the joint torque is `T - e alpha_dot` (affine in the speeds, [`PlainDrive`]) unless
        // backlash carries it, the wheels differ, or a damping difference adds to it
        let affine = !self.has_backlash && !(YAW && (self.asymmetric_radii || dd != 0.0));
        // sin(th + phi), cos(th + phi) by angle addition
        let (sn, co) = if self.phi == 0.0 {
            (st, ct)
        } else {
            (
                st * self.cos_phi + ct * self.sin_phi,
                ct * self.cos_phi - st * self.sin_phi,
            )
        };
        let (a, b, c) = (self.a, self.b, self.c);
        let inv_m = inverse_mass(a, b, c, co);
        let (mut h1, mut h2) = if affine {
            // the plain plant's forces, bit for bit: equal wheels decouple the pitch from the
            // yaw to the bit
            affine_forces(b, self.bg, &self.plain_drive(input), xd, thd, sn, st)
        } else {
            let tau_v = u + self.cjv * thd;
            (
                b * sn * thd * thd - self.ms_g_sin_phi + tau_v * self.inv_r - self.cgv * xd,
                b * self.g * st - tau_v,
            )
        };
        if !self.forces.is_empty() {
            let force = self.push_force(t);
            h1 += force * self.cos_phi;
            h2 += force * self.l * ct;
        }
        if YAW && self.asymmetric_radii {
            h1 += extra_x;
        }
        let (r1, r2) = if self.has_coulomb {
            let (bco, inv_det) = mass_terms(a, b, c, co);
            let (tc, fc) = self.coulomb(xd, thd, h1, h2, a, bco, c, inv_det);
            (h1 + tc * self.inv_r - fc, h2 - tc)
        } else {
            (h1, h2)
        };
        let (xdd, thdd) = accelerations(inv_m, r1, r2);
        let mut out = [xd, xdd, thd, thdd, 0.0, 0.0];
        if self.has_backlash {
            let alpha_dd = xdd * self.inv_r - thdd;
            out[4] = s[5];
            out[5] = (drive - u) * self.inv_motor_j - alpha_dd;
        }
        let yaw_out = if !YAW {
            [0.0; N_YAW]
        } else {
            let (sin_psi, cos_psi) = if y[PSI] == 0.0 {
                (0.0, 1.0)
            } else {
                crate::trig::sin_cos(y[PSI])
            };
            [psid, psidd, xd * cos_psi, xd * sin_psi]
        };
        (out, yaw_out)
    }

    /// Karnopp stick-slip: the Coulomb joint torque `Tc` and ground force
    /// `Fc` (`docs/ALGORITHMS.md` section 4).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn coulomb(
        &self,
        xd: f64,
        thd: f64,
        h1: f64,
        h2: f64,
        a: f64,
        bco: f64,
        c: f64,
        inv_det: f64,
    ) -> (f64, f64) {
        let joint_cand = self.cjc > 0.0 && thd.abs() < self.band;
        let ground_cand = self.cgc > 0.0 && xd.abs() < self.band;
        let mut tc = self.cjc * sgn(thd);
        let mut fc = self.cgc * sgn(xd);
        if !joint_cand && !ground_cand {
            return (tc, fc);
        }
        // accelerations without Coulomb terms, and the effect of each
        let xdd0 = (c * h1 - bco * h2) * inv_det;
        let thdd0 = (a * h2 - bco * h1) * inv_det;
        let et_x = (c / self.r + bco) * inv_det;
        let et_t = -(bco / self.r + a) * inv_det;
        let ef_x = -c * inv_det;
        let ef_t = bco * inv_det;
        let tx = -xd * self.inv_relax; // target xdd when stuck
        let tt = -thd * self.inv_relax; // target thdd when stuck
        let ground_alone = |tc: f64| clamp_to(((tx - xdd0) - et_x * tc) / ef_x, self.cgc);
        let joint_alone = |fc: f64| clamp_to(((tt - thdd0) - ef_t * fc) / et_t, self.cjc);
        match (joint_cand, ground_cand) {
            (true, true) => {
                let det = et_x * ef_t - ef_x * et_t;
                let rx = tx - xdd0;
                let rt = tt - thdd0;
                let t_req = (rx * ef_t - ef_x * rt) / det;
                let f_req = (et_x * rt - et_t * rx) / det;
                let t_over = t_req.abs() > self.cjc;
                let f_over = f_req.abs() > self.cgc;
                match (t_over, f_over) {
                    (false, false) => {
                        tc = t_req;
                        fc = f_req;
                    }
                    (true, true) => {
                        tc = self.cjc * sgn(t_req);
                        fc = self.cgc * sgn(f_req);
                    }
                    (true, false) => {
                        tc = self.cjc * sgn(t_req);
                        fc = ground_alone(tc);
                    }
                    (false, true) => {
                        fc = self.cgc * sgn(f_req);
                        tc = joint_alone(fc);
                    }
                }
            }
            (true, false) => tc = joint_alone(fc),
            (false, true) => fc = ground_alone(tc),
            (false, false) => {}
        }
        (tc, fc)
    }

    /// Whether the plant has none of the optional elements: no backlash, no Coulomb friction,
    /// no push force. A planar step of such a plant is [`Plant::rk4_plain`].
    #[inline(always)]
    fn plain(&self) -> bool {
        !self.has_backlash && !self.has_coulomb && self.forces.is_empty()
    }

    /// The drive terms of [`plain_accel`] for `input`.
    #[inline(always)]
    fn plain_drive(&self, input: &PlantInput) -> PlainDrive {
        PlainDrive::new(
            input.torque_nm,
            input.emf_damping_nms_per_rad,
            self.inv_r,
            self.ms_g_sin_phi,
            self.cjv,
            self.cgv,
        )
    }

    /// `[xdot, xddot, thetadot, thetaddot]` of a plain plant at the pitch states `s` with
    /// `(sin theta, cos theta)` = `(st, ct)`.
    #[inline(always)]
    fn plain_rhs(&self, s: &[f64; 4], d: &PlainDrive, (st, ct): (f64, f64)) -> [f64; 4] {
        let (sn, co) = if self.phi == 0.0 {
            (st, ct)
        } else {
            (
                st * self.cos_phi + ct * self.sin_phi,
                ct * self.cos_phi - st * self.sin_phi,
            )
        };
        let (xdd, thdd) = plain_accel(self.a, self.b, self.c, self.bg, d, s[1], s[3], (sn, co, st));
        [s[1], opaque(xdd), s[3], opaque(thdd)]
    }

    /// One RK4 step of a plain plant's four pitch states with the yaw at rest ([`Plant::plain`],
    /// [`Plant::planar`]): [`Plant::rk4_pitch`]'s step with the accelerations of
    /// [`plain_accel`]. The backlash states stay 0.
    #[inline(always)]
    fn rk4_plain(&mut self, dt: f64, d: &PlainDrive) {
        let s = [self.state[0], self.state[1], self.state[2], self.state[3]];
        let base = crate::trig::sin_cos_near_zero(s[2]);
        let k1 = self.plain_rhs(&s, d, base);
        let s2 = axpy(&s, 0.5 * dt, &k1);
        let k2 = self.plain_rhs(&s2, d, shifted(base, s2[2], 0.5 * dt * k1[2]));
        let s3 = axpy(&s, 0.5 * dt, &k2);
        let k3 = self.plain_rhs(&s3, d, shifted(base, s3[2], 0.5 * dt * k2[2]));
        let s4 = axpy(&s, dt, &k3);
        let k4 = self.plain_rhs(&s4, d, shifted(base, s4[2], dt * k3[2]));
        for i in 0..4 {
            self.state[i] = opaque(s[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        }
    }

    /// Advance by `dt` [s] from time `t` [s] with one classical RK4 step.
    #[inline]
    pub fn rk4(&mut self, t: f64, dt: f64, input: &PlantInput) {
        if self.planar(input) {
            // the yaw stays at rest: the pitch states alone, X follows x (what RK4 gives X
            // for Xd = xd, up to rounding)
            let x0 = self.state[0];
            if self.plain() {
                self.rk4_plain(dt, &self.plain_drive(input));
            } else {
                self.rk4_pitch(t, dt, input);
            }
            self.yaw[WORLD_X] += self.state[0] - x0;
        } else {
            self.rk4_both(t, dt, input);
        }
    }

    /// One RK4 step of the pitch states with the yaw at rest.
    #[inline(always)]
    fn rk4_pitch(&mut self, t: f64, dt: f64, input: &PlantInput) {
        let s = self.state;
        let y = self.yaw;
        // the stage angles differ from theta by a few milliradians at most: their sines
        // and cosines follow from one sin_cos by angle addition (see `shifted`)
        let base = crate::trig::sin_cos_near_zero(s[2]);
        let k1 = self.rhs_trig::<false>(t, &s, &y, input, base).0;
        let s2 = axpy(&s, 0.5 * dt, &k1);
        let trig2 = shifted(base, s2[2], 0.5 * dt * k1[2]);
        let k2 = self
            .rhs_trig::<false>(t + 0.5 * dt, &s2, &y, input, trig2)
            .0;
        let s3 = axpy(&s, 0.5 * dt, &k2);
        let trig3 = shifted(base, s3[2], 0.5 * dt * k2[2]);
        let k3 = self
            .rhs_trig::<false>(t + 0.5 * dt, &s3, &y, input, trig3)
            .0;
        let s4 = axpy(&s, dt, &k3);
        let trig4 = shifted(base, s4[2], dt * k3[2]);
        let k4 = self.rhs_trig::<false>(t + dt, &s4, &y, input, trig4).0;
        for i in 0..N_STATES {
            self.state[i] = s[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }

    /// One RK4 step of the pitch and the yaw states together (the same expressions, stage by
    /// stage). Out of line: a planar run's step ([`Plant::rk4_pitch`]) compiles as it did
    /// before the yaw existed.
    #[inline(never)]
    fn rk4_both(&mut self, t: f64, dt: f64, input: &PlantInput) {
        let (s, y) = (self.state, self.yaw);
        let base = crate::trig::sin_cos_near_zero(s[2]);
        let (k1, q1) = self.rhs_trig::<true>(t, &s, &y, input, base);
        let (s2, y2) = (axpy(&s, 0.5 * dt, &k1), axpy(&y, 0.5 * dt, &q1));
        let trig2 = shifted(base, s2[2], 0.5 * dt * k1[2]);
        let (k2, q2) = self.rhs_trig::<true>(t + 0.5 * dt, &s2, &y2, input, trig2);
        let (s3, y3) = (axpy(&s, 0.5 * dt, &k2), axpy(&y, 0.5 * dt, &q2));
        let trig3 = shifted(base, s3[2], 0.5 * dt * k2[2]);
        let (k3, q3) = self.rhs_trig::<true>(t + 0.5 * dt, &s3, &y3, input, trig3);
        let (s4, y4) = (axpy(&s, dt, &k3), axpy(&y, dt, &q3));
        let trig4 = shifted(base, s4[2], dt * k3[2]);
        let (k4, q4) = self.rhs_trig::<true>(t + dt, &s4, &y4, input, trig4);
        for i in 0..N_STATES {
            self.state[i] = s[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        for i in 0..N_YAW {
            self.yaw[i] = y[i] + dt / 6.0 * (q1[i] + 2.0 * q2[i] + 2.0 * q3[i] + q4[i]);
        }
    }

    /// Once `|theta|` reaches `fall_angle_rad` the body lies on the ground:
    /// freeze it there (velocities zero) and return true.
    pub fn check_fallen(&mut self, fall_angle_rad: f64) -> bool {
        let th = self.state[2];
        if th.abs() < fall_angle_rad && th.is_finite() {
            return false;
        }
        self.state[1] = 0.0;
        self.state[3] = 0.0;
        self.state[5] = 0.0;
        self.yaw[PSI_DOT] = 0.0;
        self.state[2] = if th.is_finite() {
            th.signum() * fall_angle_rad
        } else {
            0.0
        };
        true
    }

    /// Advance one control period `period_s` [s] in `substeps` RK4 steps. Always inlined, so
    /// that it takes the instruction set of its caller ([`crate::run`]'s AVX2 compilation).
    #[inline(always)]
    pub fn advance(&mut self, t: f64, period_s: f64, substeps: u32, input: &PlantInput) {
        let h = period_s / substeps as f64;
        // the input is held: a step that starts planar stays planar (the yaw acceleration is
        // exactly 0), so the choice is made once for the period
        if self.planar(input) {
            let x0 = self.state[0];
            if self.plain() {
                let d = self.plain_drive(input);
                for _ in 0..substeps {
                    self.rk4_plain(h, &d);
                }
            } else {
                for i in 0..substeps {
                    self.rk4_pitch(t + i as f64 * h, h, input);
                }
            }
            self.yaw[WORLD_X] += self.state[0] - x0;
        } else {
            for i in 0..substeps {
                self.rk4_both(t + i as f64 * h, h, input);
            }
        }
    }
}

/// `(sin, cos)` of `theta = theta0 + delta` from `(sin theta0, cos theta0)`. A stage passes
/// its step `h k` as `delta`, not `theta - theta0`: the two differ by the rounding of `theta`
/// (below 1e-17 rad), and the product is known one subtraction sooner. For
/// `|delta| <= 2e-3` the Taylor series of `sin delta`, `cos delta` used here are exact to
/// below 1e-22; larger steps call [`crate::trig::sin_cos`] directly. (The batch runner,
/// [`crate::batch`], evaluates the same expressions lane by lane.)
#[inline(always)]
pub(crate) fn shifted((s0, c0): (f64, f64), theta: f64, delta: f64) -> (f64, f64) {
    if delta.abs() > 2e-3 {
        return crate::trig::sin_cos(theta);
    }
    shifted_taylor((s0, c0), delta)
}

/// The Taylor branch of [`shifted`] (for `|delta| <= 2e-3`): `sin delta` to `delta^5 / 120`
/// and `cos delta` to `delta^6 / 720`, grouped by powers of `delta^2` (Estrin) so that the
/// terms are computed side by side rather than one after the other.
#[inline(always)]
pub(crate) fn shifted_taylor((s0, c0): (f64, f64), delta: f64) -> (f64, f64) {
    let d2 = delta * delta;
    let d4 = d2 * d2;
    let sd = delta + (delta * d2) * (d2 * (1.0 / 120.0) - 1.0 / 6.0);
    let cd = (1.0 - 0.5 * d2) + d4 * (1.0 / 24.0 - d2 * (1.0 / 720.0));
    (s0 * cd + c0 * sd, c0 * cd - s0 * sd)
}

/// `v`, hidden from the optimiser: on x86-64 an empty `asm!` names `v` as its input and
/// output register, so the compiler can no longer see that the value is unchanged. Each
/// stage's two accelerations ([`Plant::plain_rhs`]) and the four state updates of an RK4 step
/// ([`Plant::rk4_plain`]) pass through it. Without it LLVM's SLP vectoriser packs them into
/// vector registers with inserts and shuffles, which lengthen a tick's dependency chain: the
/// plain plant's step took about 63 ns with them and 55 ns without, in [`crate::run`]'s AVX2
/// code on this project's 2-core VM. No instruction is emitted, and the bits are the same.
#[inline(always)]
fn opaque(v: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        let mut v = v;
        // SAFETY: the template is a comment: it executes nothing, touches no memory, stack or
        // flags (as its options declare), and leaves `v` in its register as it found it.
        #[allow(unsafe_code)]
        unsafe {
            core::arch::asm!(
                "/* {0} */",
                inout(xmm_reg) v,
                options(pure, nomem, nostack, preserves_flags)
            );
        }
        v
    }
    #[cfg(not(target_arch = "x86_64"))]
    v
}

#[inline(always)]
fn axpy<const N: usize>(s: &[f64; N], h: f64, k: &[f64; N]) -> [f64; N] {
    let mut o = [0.0; N];
    for i in 0..N {
        o[i] = s[i] + h * k[i];
    }
    o
}

#[inline]
fn sgn(v: f64) -> f64 {
    ismc_core::linalg::sgn(v)
}

#[inline]
fn clamp_to(v: f64, bound: f64) -> f64 {
    v.clamp(-bound, bound)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Friction;

    #[test]
    fn shifted_trig_matches_sin_cos() {
        for &th in &[-1.3, -0.2, 0.0, 0.1, 0.7, 1.4] {
            for &d in &[-2e-3, -1e-4, 0.0, 3e-7, 1.5e-3, 2e-3, 0.01] {
                let (s, c) = shifted(f64::sin_cos(th), th + d, d);
                let (es, ec) = (th + d).sin_cos();
                assert!((s - es).abs() < 4e-16 && (c - ec).abs() < 4e-16, "{th} {d}");
            }
        }
    }

    #[test]
    fn upright_is_an_equilibrium() {
        let p = Plant::new(&PlantConfig::default());
        let d = p.rhs(0.0, &[0.0; N_STATES], &PlantInput::default());
        assert!(d.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn ground_coulomb_holds_a_small_torque() {
        // Body held upright with its pitch stuck by the joint Coulomb element,
        // ground stuck: a torque too small to overcome ground stiction moves nothing.
        let cfg = PlantConfig {
            friction: Friction {
                joint_coulomb_nm: 0.3,
                ground_coulomb_n: 1.0,
                ..Default::default()
            },
            ..Default::default()
        };
        let mut p = Plant::new(&cfg);
        let input = PlantInput {
            torque_nm: 0.01,
            emf_damping_nms_per_rad: 0.0,
            ..Default::default()
        };
        for i in 0..1000 {
            p.rk4(i as f64 * 1e-3, 1e-3, &input);
        }
        assert!(p.state[0].abs() < 1e-9, "x moved: {}", p.state[0]);
        assert!(p.state[2].abs() < 1e-9, "theta moved: {}", p.state[2]);
    }

    #[test]
    fn slipping_when_torque_exceeds_stiction() {
        let cfg = PlantConfig {
            friction: Friction {
                ground_coulomb_n: 1.0,
                ..Default::default()
            },
            ..Default::default()
        };
        let mut p = Plant::new(&cfg);
        let input = PlantInput {
            torque_nm: 0.5,
            emf_damping_nms_per_rad: 0.0,
            ..Default::default()
        };
        for i in 0..100 {
            p.rk4(i as f64 * 1e-3, 1e-3, &input);
        }
        assert!(p.state[0] > 1e-4);
    }
}
