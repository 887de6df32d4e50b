//! Many robots at once, fast, with the same results as running each alone.
//!
//! [`simulate_many`] runs a batch of scenarios and returns one [`Summary`] per scenario,
//! **bit for bit** the summary [`crate::run`] gives for that scenario alone.
//!
//! * Robots whose scenario the vectorised path covers ([`scalar_reason`] returns `None`) are
//!   grouped by what their loop shares (tick count, period, substeps, delay, control law) and
//!   run [`LANES`] at a time: the plant state, the controller state and the summary are laid
//!   out across robots (structure of arrays, `[f64; LANES]` per quantity), so each step of the
//!   plant's RK4 and of the control law is a loop over lanes that the compiler vectorises.
//!   The reference generator and the safety monitor are the core's own, called per lane.
//!   The lanes evaluate the same floating-point expressions in the same order as the
//!   single-robot plant and controller (no fused multiply-add), which is why the results agree
//!   to the bit; `tests/batch.rs` checks that.
//! * Any other robot runs [`crate::run`] itself, on its own.
//!
//! Chunks of lanes and single robots are spread over a rayon pool of
//! [`BatchOptions::threads`] threads; the results do not depend on the number of threads.

use rayon::prelude::*;

use crate::config::{Actuator, Push, Scenario, ScenarioError, Sensors};
use crate::plant::{plain_accel, shifted_taylor, PlainDrive, Plant};
use crate::runner::{run, sorted_impulses, Summary};
use crate::trig::sin_cos;
use ismc_core::linalg::{dot4, sgn};
use ismc_core::{
    Controller, DriveConfig, Mode, ReferenceGenerator, SafetyMonitor, SuperTwistingGains, Switching,
};

/// Robots per vectorised chunk.
pub const LANES: usize = 16;

type Lane = [f64; LANES];

/// How to run a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchOptions {
    /// Threads of the rayon pool (0: one per logical CPU).
    pub threads: usize,
    /// Use the vectorised path where it applies (`false` runs every robot through
    /// [`crate::run`]; for comparisons).
    pub vectorise: bool,
    /// Compile the lanes for AVX2 where the CPU has it (x86-64; the results are the same,
    /// IEEE arithmetic being exact lane by lane; `false` keeps the baseline SSE2 code).
    pub avx2: bool,
}

impl Default for BatchOptions {
    fn default() -> Self {
        Self {
            threads: 1,
            vectorise: true,
            avx2: true,
        }
    }
}

/// What a batch gives back.
#[derive(Debug, Clone, Default)]
pub struct BatchOutput {
    /// One summary per scenario, in the order given.
    pub summaries: Vec<Summary>,
    /// Whether each scenario ran on the vectorised path.
    pub vectorised: Vec<bool>,
}

/// Why `sc` runs on its own through [`crate::run`] rather than in vectorised lanes (`None`: it
/// is vectorised). The reason names the scenario key.
pub fn scalar_reason(sc: &Scenario) -> Option<&'static str> {
    if !matches!(sc.sensors, Sensors::Ideal) {
        return Some("sensors: modelled sensors (noise, encoders, the estimator)");
    }
    if !matches!(sc.actuator, Actuator::IdealTorque) {
        return Some("actuator: the DC-motor actuator");
    }
    let f = &sc.plant.friction;
    if f.joint_coulomb_nm > 0.0 || f.ground_coulomb_n > 0.0 {
        return Some("plant.friction: Coulomb (stick-slip) friction");
    }
    if sc.plant.backlash.width_rad > 0.0 {
        return Some("plant.backlash: drivetrain backlash");
    }
    if sc
        .plant
        .pushes
        .iter()
        .any(|p| matches!(p, Push::Force { .. }))
    {
        return Some("plant.pushes: force pushes (impulses are vectorised)");
    }
    if law_code(sc).is_none() {
        return Some("controller.mode: only lqr and ismc are vectorised");
    }
    // the lanes are planar (equations (1), (2) only): anything that turns or splits the
    // wheels runs alone, through the full plant
    if sc.turns() {
        return Some(
            "yaw: the heading loop, a setpoint script, a heading profile, wheels or motors that \
             differ or an initial yaw (the lanes are planar)",
        );
    }
    None
}

/// The control law as a small number (chunks share it): LQR 0, ISMC sign/sat/tanh/super-twisting
/// 1..=4; `None` for a law the lanes do not implement.
fn law_code(sc: &Scenario) -> Option<u8> {
    let c = &sc.controller;
    if matches!(c.mode, Mode::Lqr) {
        return Some(0);
    }
    if !matches!(c.mode, Mode::Ismc) {
        return None;
    }
    if matches!(c.switching, Switching::Sign) {
        Some(1)
    } else if matches!(c.switching, Switching::Sat) {
        Some(2)
    } else if matches!(c.switching, Switching::Tanh) {
        Some(3)
    } else if matches!(c.switching, Switching::SuperTwisting) {
        Some(4)
    } else {
        None
    }
}

/// What one work item gives: `(index, summary)` pairs, or the first error with its index.
type PartResult = Result<Vec<(usize, Summary)>, (usize, ScenarioError)>;

/// Run every scenario and return its summary: bit for bit what [`crate::run`] with a
/// [`Summary`] gives for it alone. Errors name the index of the first scenario refused.
pub fn simulate_many(
    scenarios: &[Scenario],
    opts: &BatchOptions,
) -> Result<BatchOutput, (usize, ScenarioError)> {
    let pool = pool(opts.threads)?;
    let checked: Vec<Result<(), ScenarioError>> =
        pool.install(|| scenarios.par_iter().map(|sc| sc.validate()).collect());
    first_error(checked)?;
    run_validated(scenarios, opts, &pool)
}

/// [`simulate_many`] of scenarios given as JSON ([`Scenario::from_json`]), parsed and
/// validated in the pool. Errors name the index of the first scenario refused.
pub fn simulate_many_json(
    jsons: &[String],
    opts: &BatchOptions,
) -> Result<BatchOutput, (usize, ScenarioError)> {
    let pool = pool(opts.threads)?;
    let parsed: Vec<Result<Scenario, ScenarioError>> =
        pool.install(|| jsons.par_iter().map(|j| Scenario::from_json(j)).collect());
    let scenarios = first_error(parsed)?;
    run_validated(&scenarios, opts, &pool)
}

/// Where [`OverrideKey::place`] writes: the number of a scenario a key names.
type Place = fn(&mut Scenario) -> &mut f64;

/// The numbers of a scenario a batch may set robot by robot ([`simulate_many_overrides`]):
/// each key as [`Scenario::validate`] names it, and where it lives.
static OVERRIDE_KEYS: &[(&str, Place)] = &[
    ("duration_s", |s| &mut s.duration_s),
    ("model.body_mass_kg", |s| &mut s.model.body_mass_kg),
    ("model.com_height_m", |s| &mut s.model.com_height_m),
    ("model.wheel_radius_m", |s| &mut s.model.wheel_radius_m),
    ("model.body_inertia_kgm2", |s| {
        &mut s.model.body_inertia_kgm2
    }),
    ("model.wheel_mass_kg", |s| &mut s.model.wheel_mass_kg),
    ("model.wheel_inertia_kgm2", |s| {
        &mut s.model.wheel_inertia_kgm2
    }),
    ("model.gravity_mps2", |s| &mut s.model.gravity_mps2),
    ("plant.params.body_mass_kg", |s| {
        &mut s.plant.params.body_mass_kg
    }),
    ("plant.params.com_height_m", |s| {
        &mut s.plant.params.com_height_m
    }),
    ("plant.params.wheel_radius_m", |s| {
        &mut s.plant.params.wheel_radius_m
    }),
    ("plant.params.body_inertia_kgm2", |s| {
        &mut s.plant.params.body_inertia_kgm2
    }),
    ("plant.params.wheel_mass_kg", |s| {
        &mut s.plant.params.wheel_mass_kg
    }),
    ("plant.params.wheel_inertia_kgm2", |s| {
        &mut s.plant.params.wheel_inertia_kgm2
    }),
    ("plant.params.gravity_mps2", |s| {
        &mut s.plant.params.gravity_mps2
    }),
    ("plant.slope_rad", |s| &mut s.plant.slope_rad),
    ("plant.friction.joint_viscous_nms_per_rad", |s| {
        &mut s.plant.friction.joint_viscous_nms_per_rad
    }),
    ("plant.friction.joint_coulomb_nm", |s| {
        &mut s.plant.friction.joint_coulomb_nm
    }),
    ("plant.friction.ground_viscous_ns_per_m", |s| {
        &mut s.plant.friction.ground_viscous_ns_per_m
    }),
    ("plant.friction.ground_coulomb_n", |s| {
        &mut s.plant.friction.ground_coulomb_n
    }),
    ("plant.initial_state[0]", |s| &mut s.plant.initial_state[0]),
    ("plant.initial_state[1]", |s| &mut s.plant.initial_state[1]),
    ("plant.initial_state[2]", |s| &mut s.plant.initial_state[2]),
    ("plant.initial_state[3]", |s| &mut s.plant.initial_state[3]),
    ("plant.fall_angle_rad", |s| &mut s.plant.fall_angle_rad),
    ("controller.gains[0]", |s| &mut s.controller.gains[0]),
    ("controller.gains[1]", |s| &mut s.controller.gains[1]),
    ("controller.gains[2]", |s| &mut s.controller.gains[2]),
    ("controller.gains[3]", |s| &mut s.controller.gains[3]),
    ("controller.s[0]", |s| &mut s.controller.s[0]),
    ("controller.s[1]", |s| &mut s.controller.s[1]),
    ("controller.s[2]", |s| &mut s.controller.s[2]),
    ("controller.s[3]", |s| &mut s.controller.s[3]),
    ("controller.rho.rho0", |s| &mut s.controller.rho.rho0),
    ("controller.rho.rho_x2", |s| &mut s.controller.rho.rho_x2),
    ("controller.rho.rho_x4", |s| &mut s.controller.rho.rho_x4),
    ("controller.eps", |s| &mut s.controller.eps),
    ("controller.super_twisting.lambda", |s| {
        &mut s.controller.super_twisting.lambda
    }),
    ("controller.super_twisting.alpha", |s| {
        &mut s.controller.super_twisting.alpha
    }),
    ("safety.tilt_limit_rad", |s| &mut s.safety.tilt_limit_rad),
];

/// A number of the scenario that [`simulate_many_overrides`] sets robot by robot, named as
/// [`Scenario::validate`] names it (`plant.initial_state[2]`, `controller.gains[0]`...).
#[derive(Clone, Copy)]
pub struct OverrideKey {
    name: &'static str,
    place: Place,
}

impl core::fmt::Debug for OverrideKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "OverrideKey({})", self.name)
    }
}

impl OverrideKey {
    /// The key named `key`, or an error that lists the keys allowed.
    pub fn parse(key: &str) -> Result<Self, ScenarioError> {
        OVERRIDE_KEYS
            .iter()
            .find(|(name, _)| *name == key)
            .map(|&(name, place)| Self { name, place })
            .ok_or_else(|| ScenarioError {
                key: key.into(),
                message: format!(
                    "cannot be set robot by robot; the keys allowed are {}",
                    Self::names().collect::<Vec<_>>().join(", ")
                ),
            })
    }

    /// Every key allowed, in a fixed order.
    pub fn names() -> impl Iterator<Item = &'static str> {
        OVERRIDE_KEYS.iter().map(|(name, _)| *name)
    }

    /// The key's name.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// Set the number this key names in `sc` to `value`.
    pub fn set(&self, sc: &mut Scenario, value: f64) {
        *(self.place)(sc) = value;
    }
}

/// [`simulate_many`] of `robots` copies of `base`, robot `i` with `keys[j]` set to
/// `values[i * keys.len() + j]`: bit for bit the batch of the scenarios that JSON with those
/// numbers would give (the numbers must be finite, as JSON's are), without a text to parse
/// per robot. Each copy is validated ([`Scenario::validate`]); errors name the index of the
/// first robot refused (with the key and the value), or index 0 for a bad `base` or a
/// `values` of the wrong length. Nothing derived from a key is recomputed: setting `model.*`
/// leaves `controller.gains` as they are, as the JSON would.
pub fn simulate_many_overrides(
    base: &Scenario,
    keys: &[OverrideKey],
    values: &[f64],
    robots: usize,
    opts: &BatchOptions,
) -> Result<BatchOutput, (usize, ScenarioError)> {
    base.validate().map_err(|e| (0, e))?;
    if values.len() != robots * keys.len() {
        return Err((
            0,
            ScenarioError {
                key: "values".into(),
                message: format!(
                    "must hold {robots} robots x {} keys = {} numbers, got {}",
                    keys.len(),
                    robots * keys.len(),
                    values.len()
                ),
            },
        ));
    }
    let pool = pool(opts.threads)?;
    let k = keys.len();
    let built: Vec<Result<Scenario, ScenarioError>> = pool.install(|| {
        (0..robots)
            .into_par_iter()
            .map(|i| {
                let mut sc = base.clone();
                for (key, &v) in keys.iter().zip(&values[i * k..(i + 1) * k]) {
                    if !v.is_finite() {
                        return Err(ScenarioError {
                            key: key.name.into(),
                            message: format!("must be finite, got {v}"),
                        });
                    }
                    key.set(&mut sc, v);
                }
                if k > 0 {
                    sc.validate()?;
                }
                Ok(sc)
            })
            .collect()
    });
    let scenarios = first_error(built)?;
    run_validated(&scenarios, opts, &pool)
}

/// The values, or the error of the lowest index.
fn first_error<T>(v: Vec<Result<T, ScenarioError>>) -> Result<Vec<T>, (usize, ScenarioError)> {
    v.into_iter()
        .enumerate()
        .map(|(i, r)| r.map_err(|e| (i, e)))
        .collect()
}

fn pool(threads: usize) -> Result<rayon::ThreadPool, (usize, ScenarioError)> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| {
            (
                0,
                ScenarioError {
                    key: "threads".into(),
                    message: format!("cannot start a pool of {threads} threads: {e}"),
                },
            )
        })
}

/// [`simulate_many`] of scenarios already validated, in `pool`.
fn run_validated(
    scenarios: &[Scenario],
    opts: &BatchOptions,
    pool: &rayon::ThreadPool,
) -> Result<BatchOutput, (usize, ScenarioError)> {
    // group the vectorisable robots by what a chunk's lanes must share
    let mut groups: std::collections::BTreeMap<(usize, u64, u32, u32, u8), Vec<usize>> =
        Default::default();
    let mut work: Vec<Vec<usize>> = Vec::new();
    let mut vectorised = vec![false; scenarios.len()];
    for (i, sc) in scenarios.iter().enumerate() {
        match (opts.vectorise, scalar_reason(sc), law_code(sc)) {
            (true, None, Some(law)) => {
                vectorised[i] = true;
                groups
                    .entry((
                        sc.n_ticks(),
                        sc.period_s.to_bits(),
                        sc.substeps,
                        sc.delay_ticks,
                        law,
                    ))
                    .or_default()
                    .push(i);
            }
            _ => work.push(vec![i]),
        }
    }
    for idx in groups.into_values() {
        for chunk in idx.chunks(LANES) {
            work.push(chunk.to_vec());
        }
    }
    let done: Vec<PartResult> = pool.install(|| {
        work.par_iter()
            .map(|idx| {
                if idx.len() == 1 && !vectorised[idx[0]] {
                    let mut s = Summary::default();
                    run(&scenarios[idx[0]], &mut s).map_err(|e| (idx[0], e))?;
                    Ok(vec![(idx[0], s)])
                } else {
                    let lanes: Vec<&Scenario> = idx.iter().map(|&i| &scenarios[i]).collect();
                    Ok(idx
                        .iter()
                        .copied()
                        .zip(run_lanes(&lanes, opts.avx2))
                        .collect())
                }
            })
            .collect()
    });
    let mut summaries = vec![Summary::default(); scenarios.len()];
    for part in done {
        for (i, s) in part? {
            summaries[i] = s;
        }
    }
    Ok(BatchOutput {
        summaries,
        vectorised,
    })
}

/// The plant constants of the lanes.
struct LaneParams {
    a: Lane,
    b: Lane,
    c: Lane,
    ms_g_sin_phi: Lane,
    g: Lane,
    inv_r: Lane,
    phi_zero: [bool; LANES],
    cos_phi: Lane,
    sin_phi: Lane,
    cjv: Lane,
    cgv: Lane,
}

#[inline(always)]
fn lanes(f: impl FnMut(usize) -> f64) -> Lane {
    core::array::from_fn(f)
}

/// [`Plant::rhs`] for plants without Coulomb friction, backlash or force pushes (the only ones
/// a chunk holds), lane by lane: `[xdot, xddot, thetadot, thetaddot]`, by the single plant's
/// [`plain_accel`] with the drive terms `drive` ([`DriveLanes::new`]).
#[inline(always)]
fn rhs_lanes(p: &LaneParams, s: &[Lane; 4], drive: &DriveLanes, trig: &(Lane, Lane)) -> [Lane; 4] {
    let mut xdd = [0.0; LANES];
    let mut thdd = [0.0; LANES];
    for i in 0..LANES {
        let (st, ct) = (trig.0[i], trig.1[i]);
        let sn_mixed = st * p.cos_phi[i] + ct * p.sin_phi[i];
        let co_mixed = ct * p.cos_phi[i] - st * p.sin_phi[i];
        let sn = if p.phi_zero[i] { st } else { sn_mixed };
        let co = if p.phi_zero[i] { ct } else { co_mixed };
        (xdd[i], thdd[i]) = plain_accel(
            p.a[i],
            p.b[i],
            p.c[i],
            p.b[i] * p.g[i],
            &drive.lane(i),
            s[1][i],
            s[3][i],
            (sn, co, st),
        );
    }
    [s[1], xdd, s[3], thdd]
}

/// [`PlainDrive`] across the lanes, for one held torque per lane.
struct DriveLanes {
    h1_0: Lane,
    h1_xd: Lane,
    h1_thd: Lane,
    h2_0: Lane,
    h2_xd: Lane,
    h2_thd: Lane,
}

impl DriveLanes {
    /// The drive terms of each lane's torque `torque` [N m] (an ideal torque actuator: no
    /// back-EMF damping, as the single runner's [`crate::ideal_input`]).
    #[inline(always)]
    fn new(p: &LaneParams, torque: &Lane) -> Self {
        let d: [PlainDrive; LANES] = core::array::from_fn(|i| {
            PlainDrive::new(
                torque[i],
                0.0,
                p.inv_r[i],
                p.ms_g_sin_phi[i],
                p.cjv[i],
                p.cgv[i],
            )
        });
        Self {
            h1_0: lanes(|i| d[i].h1_0),
            h1_xd: lanes(|i| d[i].h1_xd),
            h1_thd: lanes(|i| d[i].h1_thd),
            h2_0: lanes(|i| d[i].h2_0),
            h2_xd: lanes(|i| d[i].h2_xd),
            h2_thd: lanes(|i| d[i].h2_thd),
        }
    }

    /// Lane `i`'s terms.
    #[inline(always)]
    fn lane(&self, i: usize) -> PlainDrive {
        PlainDrive {
            h1_0: self.h1_0[i],
            h1_xd: self.h1_xd[i],
            h1_thd: self.h1_thd[i],
            h2_0: self.h2_0[i],
            h2_xd: self.h2_xd[i],
            h2_thd: self.h2_thd[i],
        }
    }
}

#[inline(always)]
fn axpy_lanes(s: &[Lane; 4], h: f64, k: &[Lane; 4]) -> [Lane; 4] {
    let mut o = [[0.0; LANES]; 4];
    for j in 0..4 {
        for i in 0..LANES {
            o[j][i] = s[j][i] + h * k[j][i];
        }
    }
    o
}

/// `(sin, cos)` of each lane's angle `theta` after a stage step `h k` (its angle's rate `k` [rad/s]
/// over `h` [s]), as [`crate::plant`]'s `shifted` computes it.
#[inline(always)]
fn shifted_lanes(base: &(Lane, Lane), theta: &Lane, h: f64, k: &Lane) -> (Lane, Lane) {
    let mut s = [0.0; LANES];
    let mut c = [0.0; LANES];
    for i in 0..LANES {
        let (si, ci) = shifted_taylor((base.0[i], base.1[i]), h * k[i]);
        s[i] = si;
        c[i] = ci;
    }
    // A lane whose stage step is larger takes `sin_cos` of its angle, as `shifted` does.
    // Such steps are rare (|theta_dot| > 2 rad/s at 1 kHz): the test over all lanes comes
    // first, so that the usual tick does not evaluate `sin_cos` for every lane and then
    // throw it away (a vectorised conditional would compute it for all of them).
    let far: [bool; LANES] = core::array::from_fn(|i| (h * k[i]).abs() > 2e-3);
    if far.iter().any(|&f| f) {
        for i in 0..LANES {
            if far[i] {
                (s[i], c[i]) = sin_cos(theta[i]);
            }
        }
    }
    (s, c)
}

/// [`Plant::rk4`] lane by lane.
#[inline(always)]
fn rk4_lanes(p: &LaneParams, st: &mut [Lane; 4], dt: f64, torque: &Lane) {
    let s = *st;
    let mut base = ([0.0; LANES], [0.0; LANES]);
    for i in 0..LANES {
        (base.0[i], base.1[i]) = sin_cos(s[2][i]);
    }
    let drive = DriveLanes::new(p, torque);
    let k1 = rhs_lanes(p, &s, &drive, &base);
    let s2 = axpy_lanes(&s, 0.5 * dt, &k1);
    let k2 = rhs_lanes(
        p,
        &s2,
        &drive,
        &shifted_lanes(&base, &s2[2], 0.5 * dt, &k1[2]),
    );
    let s3 = axpy_lanes(&s, 0.5 * dt, &k2);
    let k3 = rhs_lanes(
        p,
        &s3,
        &drive,
        &shifted_lanes(&base, &s3[2], 0.5 * dt, &k2[2]),
    );
    let s4 = axpy_lanes(&s, dt, &k3);
    let k4 = rhs_lanes(p, &s4, &drive, &shifted_lanes(&base, &s4[2], dt, &k3[2]));
    for j in 0..4 {
        for i in 0..LANES {
            st[j][i] = s[j][i] + dt / 6.0 * (k1[j][i] + 2.0 * k2[j][i] + 2.0 * k3[j][i] + k4[j][i]);
        }
    }
}

/// Everything a lane's ZOH terms `(p, q)` and the sign of `s . g0` are computed from, as bits:
/// the designer's model, the period and the sliding surface `s`. Lanes with equal keys share
/// one computation (the same inputs give the same bits).
fn zoh_key(sc: &Scenario) -> [u64; 12] {
    let m = &sc.model;
    let s = &sc.controller.s;
    [
        m.body_mass_kg.to_bits(),
        m.com_height_m.to_bits(),
        m.wheel_radius_m.to_bits(),
        m.body_inertia_kgm2.to_bits(),
        m.wheel_mass_kg.to_bits(),
        m.wheel_inertia_kgm2.to_bits(),
        m.gravity_mps2.to_bits(),
        sc.period_s.to_bits(),
        s[0].to_bits(),
        s[1].to_bits(),
        s[2].to_bits(),
        s[3].to_bits(),
    ]
}

/// The control law's constants and state, lane by lane (as in [`Controller`]).
struct LaneControl {
    law: u8,
    k: [Lane; 4],
    s: [Lane; 4],
    p: [Lane; 4],
    q: Lane,
    sg_sign: Lane,
    rho0: Lane,
    rho_x2: Lane,
    rho_x4: Lane,
    inv_eps: Lane,
    st_lambda: Lane,
    st_alpha: Lane,
    period_s: f64,
    x_init: [Lane; 4],
    integral: Lane,
    st_v: Lane,
}

impl LaneControl {
    fn new(lanes_sc: &[&Scenario; LANES], law: u8) -> Self {
        let cfg = |i: usize| &lanes_sc[i].controller;
        let mut k = [[0.0; LANES]; 4];
        let mut s = [[0.0; LANES]; 4];
        let mut p = [[0.0; LANES]; 4];
        let mut q = [0.0; LANES];
        let mut sg_sign = [0.0; LANES];
        let keys: [[u64; 12]; LANES] = core::array::from_fn(|i| zoh_key(lanes_sc[i]));
        for i in 0..LANES {
            let sc = lanes_sc[i];
            // the ZOH terms (a matrix exponential) of an earlier lane with the same inputs
            if let Some(e) = (0..i).find(|&e| keys[e] == keys[i]) {
                for j in 0..4 {
                    p[j][i] = p[j][e];
                }
                q[i] = q[e];
                sg_sign[i] = sg_sign[e];
            } else {
                let lin = sc.model.linearize();
                // validated by the caller: the core builds the same controller in `run`
                let ctrl = Controller::new(sc.controller, &lin, sc.period_s).ok();
                let (pi, qi) = ctrl.map_or(([0.0; 4], 0.0), |c| c.zoh_terms());
                for j in 0..4 {
                    p[j][i] = pi[j];
                }
                q[i] = qi;
                sg_sign[i] = sgn(dot4(&cfg(i).s, &lin.g0));
            }
            for j in 0..4 {
                k[j][i] = cfg(i).gains[j];
                s[j][i] = cfg(i).s[j];
            }
        }
        let st = |i: usize| -> SuperTwistingGains { cfg(i).super_twisting };
        Self {
            law,
            k,
            s,
            p,
            q,
            sg_sign,
            rho0: lanes(|i| cfg(i).rho.rho0),
            rho_x2: lanes(|i| cfg(i).rho.rho_x2),
            rho_x4: lanes(|i| cfg(i).rho.rho_x4),
            inv_eps: lanes(|i| {
                if cfg(i).eps > 0.0 {
                    1.0 / cfg(i).eps
                } else {
                    0.0
                }
            }),
            st_lambda: lanes(|i| st(i).lambda),
            st_alpha: lanes(|i| st(i).alpha),
            period_s: lanes_sc[0].period_s,
            x_init: [[0.0; LANES]; 4],
            integral: [0.0; LANES],
            st_v: [0.0; LANES],
        }
    }

    /// [`Controller::step`] for every lane; returns `(u, u1)`.
    #[inline(always)]
    fn step(&mut self, x: &[Lane; 4], x_ref: &[Lane; 4], gamma_c: &Lane) -> (Lane, Lane) {
        let mut u = [0.0; LANES];
        let mut u1 = [0.0; LANES];
        let mut u0 = [0.0; LANES];
        let (k, s, xi) = (&self.k, &self.s, &self.x_init);
        let mut z = [0.0; LANES];
        for i in 0..LANES {
            u0[i] = -(k[0][i] * (x[0][i] - x_ref[0][i])
                + k[1][i] * (x[1][i] - x_ref[1][i])
                + k[2][i] * (x[2][i] - x_ref[2][i])
                + k[3][i] * (x[3][i] - x_ref[3][i]))
                + gamma_c[i];
            let sigma = (s[0][i] * (x[0][i] - xi[0][i])
                + s[1][i] * (x[1][i] - xi[1][i])
                + s[2][i] * (x[2][i] - xi[2][i])
                + s[3][i] * (x[3][i] - xi[3][i]))
                - self.integral[i];
            z[i] = self.sg_sign[i] * sigma;
        }
        let rho = |i: usize| {
            self.rho0[i] + self.rho_x2[i] * x[1][i].abs() + self.rho_x4[i] * x[3][i].abs()
        };
        match self.law {
            1 => {
                for i in 0..LANES {
                    u1[i] = -rho(i) * sgn(z[i]);
                }
            }
            2 => {
                for i in 0..LANES {
                    u1[i] = -rho(i) * (z[i] * self.inv_eps[i]).clamp(-1.0, 1.0);
                }
            }
            3 => {
                for i in 0..LANES {
                    u1[i] = -rho(i) * libm::tanh(z[i] * self.inv_eps[i]);
                }
            }
            4 => {
                for i in 0..LANES {
                    let sz = sgn(z[i]);
                    u1[i] = -(self.st_lambda[i] * libm::sqrt(libm::fabs(z[i])) * sz + self.st_v[i]);
                    self.st_v[i] += self.period_s * self.st_alpha[i] * sz;
                }
            }
            _ => {}
        }
        let p = &self.p;
        for i in 0..LANES {
            self.integral[i] +=
                (p[0][i] * x[0][i] + p[1][i] * x[1][i] + p[2][i] * x[2][i] + p[3][i] * x[3][i])
                    + self.q[i] * u0[i];
            u[i] = u0[i] + u1[i];
        }
        (u, u1)
    }
}

/// [`run_lanes_generic`], compiled for AVX2 when `avx2` is asked for and the CPU has it.
fn run_lanes(given: &[&Scenario], avx2: bool) -> Vec<Summary> {
    #[cfg(target_arch = "x86_64")]
    if avx2 && std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: `run_lanes_avx2` only requires the CPU to support AVX2, which was checked
        // on the line above; it is otherwise a safe function.
        #[allow(unsafe_code)]
        return unsafe { run_lanes_avx2(given) };
    }
    let _ = avx2;
    run_lanes_generic(given)
}

/// [`run_lanes_generic`] with AVX2 enabled (no FMA: Rust never fuses `a * b + c`, and FMA is
/// not enabled either, so every lane rounds as the scalar code does).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_lanes_avx2(given: &[&Scenario]) -> Vec<Summary> {
    run_lanes_generic(given)
}

/// Run up to [`LANES`] scenarios that share tick count, period, substeps, delay and control
/// law, as [`crate::run`] runs each; returns their summaries in order. Missing lanes are filled
/// with copies of the first (their results are dropped).
#[inline(always)]
fn run_lanes_generic(given: &[&Scenario]) -> Vec<Summary> {
    let n = given.len();
    let sc: [&Scenario; LANES] = core::array::from_fn(|i| given[if i < n { i } else { 0 }]);
    let s0 = sc[0];
    let n_ticks = s0.n_ticks();
    let period = s0.period_s;
    let substeps = s0.substeps;
    let delay = s0.delay_ticks as usize;
    let plants: Vec<Plant> = sc.iter().map(|s| Plant::new(&s.plant)).collect();
    let pp = LaneParams {
        a: lanes(|i| plants[i].a),
        b: lanes(|i| plants[i].b),
        c: lanes(|i| plants[i].c),
        ms_g_sin_phi: lanes(|i| plants[i].ms_g_sin_phi),
        g: lanes(|i| plants[i].g),
        inv_r: lanes(|i| plants[i].inv_r),
        phi_zero: core::array::from_fn(|i| plants[i].phi == 0.0),
        cos_phi: lanes(|i| plants[i].cos_phi),
        sin_phi: lanes(|i| plants[i].sin_phi),
        cjv: lanes(|i| plants[i].cjv),
        cgv: lanes(|i| plants[i].cgv),
    };
    let mut st: [Lane; 4] = core::array::from_fn(|j| lanes(|i| plants[i].state[j]));
    let law = law_code(s0).unwrap_or(0);
    let mut ctrl = LaneControl::new(&sc, law);
    let refgen: Vec<ReferenceGenerator> = sc
        .iter()
        .map(|s| ReferenceGenerator::new(s.reference, s.model))
        .collect();
    let ref_constant: [bool; LANES] = core::array::from_fn(|i| refgen[i].is_hold());
    let mut safety: Vec<SafetyMonitor> = sc.iter().map(|s| SafetyMonitor::new(s.safety)).collect();
    let drive: Vec<DriveConfig> = sc.iter().map(|s| s.drive).collect();
    // once, as `BalanceLoop` does (`torque_to_duty_with` is `torque_to_duty` bit for bit)
    let volts_per_nm = lanes(|i| drive[i].volts_per_wheel_nm());
    // the duty mapping matters to the summary only through the saturation fault
    let needs_duty: [bool; LANES] =
        core::array::from_fn(|i| sc[i].safety.saturation_limit_ticks > 0);
    let battery_v = lanes(|i| sc[i].drive.nominal_battery_v);
    let wheel_r = lanes(|i| sc[i].plant.params.wheel_radius_m);
    let fall = lanes(|i| sc[i].plant.fall_angle_rad);
    let impulses: Vec<Vec<(f64, f64)>> = sc.iter().map(|s| sorted_impulses(s)).collect();
    let mut next_impulse = [0usize; LANES];
    let mut fallen = [false; LANES];
    let mut ring: Vec<Lane> = vec![[0.0; LANES]; delay];
    let mut head = 0usize;

    // the summary, lane by lane
    let mut u_tv = [0.0; LANES];
    let mut last_u = [0.0; LANES];
    let mut last_sign = [0.0f64; LANES];
    let mut sign_changes = [0u64; LANES];
    let mut max_th = [0.0; LANES];
    let mut max_u = [0.0; LANES];
    let mut mse = [0.0; LANES];
    let mut fallen_at: [Option<f64>; LANES] = [None; LANES];
    let mut faults = [0u16; LANES];
    let mut final_state = [[0.0; 4]; LANES];
    let mut final_x_ref = [[0.0; 4]; LANES];

    let mut x_ref = [[0.0; LANES]; 4];
    let mut gamma_c = [0.0; LANES];
    let mut torque = [0.0; LANES];
    let h = period / substeps as f64;
    for k in 0..n_ticks {
        let t = k as f64 * period;
        for i in 0..LANES {
            let imp = &impulses[i];
            while next_impulse[i] < imp.len() && imp[next_impulse[i]].0 <= t + 1e-12 {
                if !fallen[i] {
                    st[1][i] += imp[next_impulse[i]].1;
                }
                next_impulse[i] += 1;
            }
        }
        let truth = st;
        for i in 0..LANES {
            // a Hold (with no live setpoint: the lanes give none) was sampled at tick 0 for
            // good (`ReferenceGenerator::is_hold`)
            if k > 0 && ref_constant[i] {
                continue;
            }
            let xi = [truth[0][i], truth[1][i], truth[2][i], truth[3][i]];
            let r = refgen[i].sample(t, &xi);
            for j in 0..4 {
                x_ref[j][i] = r.x_ref[j];
            }
            gamma_c[i] = r.gamma_c;
        }
        if k == 0 {
            ctrl.x_init = truth;
            ctrl.integral = [0.0; LANES];
            ctrl.st_v = [0.0; LANES];
        }
        let (u, u1) = ctrl.step(&truth, &x_ref, &gamma_c);
        for i in 0..LANES {
            let saturated = if needs_duty[i] {
                let ws = truth[1][i] / wheel_r[i] - truth[3][i];
                drive[i]
                    .torque_to_duty_with(volts_per_nm[i], u[i], 0.0, [ws, ws], battery_v[i])
                    .saturated
            } else {
                false
            };
            let xi = [truth[0][i], truth[1][i], truth[2][i], truth[3][i]];
            let values = [u[i], battery_v[i], 0.0, 0.0, 0.0];
            faults[i] = safety[i].check(&xi, &values, saturated);
            torque[i] = if faults[i] != 0 { 0.0 } else { u[i] };
        }
        let applied = if delay == 0 {
            torque
        } else {
            let a = ring[head];
            ring[head] = torque;
            head = (head + 1) % delay;
            a
        };
        // the summary of this tick (as `Summary::record`)
        let ticks_f = (k + 1) as f64;
        for i in 0..LANES {
            if k > 0 {
                u_tv[i] += (u[i] - last_u[i]).abs();
            }
            last_u[i] = u[i];
            let sign = sgn(u1[i]);
            let flip = sign != 0.0 && last_sign[i] != 0.0 && sign != last_sign[i];
            sign_changes[i] += flip as u64;
            if sign != 0.0 {
                last_sign[i] = sign;
            }
            max_th[i] = f64::max(max_th[i], truth[2][i].abs());
            max_u[i] = f64::max(max_u[i], u[i].abs());
            let e = truth[0][i] - x_ref[0][i];
            mse[i] += (e * e - mse[i]) / ticks_f;
        }
        for i in 0..LANES {
            if fallen[i] && fallen_at[i].is_none() {
                fallen_at[i] = Some(t);
            }
        }
        if k + 1 == n_ticks {
            for i in 0..LANES {
                final_state[i] = [truth[0][i], truth[1][i], truth[2][i], truth[3][i]];
                final_x_ref[i] = [x_ref[0][i], x_ref[1][i], x_ref[2][i], x_ref[3][i]];
            }
        }
        // the plant, for the lanes still standing
        let before = st;
        for _ in 0..substeps {
            rk4_lanes(&pp, &mut st, h, &applied);
        }
        for i in 0..LANES {
            if fallen[i] {
                for j in 0..4 {
                    st[j][i] = before[j][i];
                }
                continue;
            }
            let th = st[2][i];
            if th.abs() < fall[i] && th.is_finite() {
                continue;
            }
            st[1][i] = 0.0;
            st[3][i] = 0.0;
            st[2][i] = if th.is_finite() {
                th.signum() * fall[i]
            } else {
                0.0
            };
            fallen[i] = true;
        }
    }
    (0..n)
        .map(|i| {
            if n_ticks == 0 {
                return Summary::default();
            }
            Summary {
                final_state: final_state[i],
                final_x_ref: final_x_ref[i],
                first_time_s: 0.0,
                last_time_s: (n_ticks - 1) as f64 * period,
                u_total_variation: u_tv[i],
                u1_sign_changes: sign_changes[i],
                fallen_at_s: fallen_at[i],
                max_abs_theta: max_th[i],
                max_abs_u: max_u[i],
                mse_position: mse[i],
                faults: faults[i],
                fallen: fallen_at[i].is_some(),
                ticks: n_ticks as u64,
                last_u: last_u[i],
                last_u1_sign: last_sign[i] as i8,
            }
        })
        .collect()
}
