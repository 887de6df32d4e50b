//! The balance laws: LQR nominal control plus the integral sliding-mode
//! (ISMC) switching term (docs/MODEL.md sections 5-6, `docs/ALGORITHMS.md`
//! section 3), and the laws the paper compares against: a conventional
//! sliding-mode controller with a reaching phase and a fuzzy PD balancing
//! controller (a stand-in for the paper's FTPC), `docs/ALGORITHMS.md` sections 3.1-3.2.

use crate::linalg::{dot4, minus, plus, sgn};
use crate::model::Linearization;

/// Which law the controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
pub enum Mode {
    /// Nominal law only: `u = u0`.
    Lqr,
    /// Nominal law plus the ISMC switching term: `u = u0 + u1`.
    Ismc,
    /// Conventional sliding-mode control: linear surface `s = c^T (x - x_ref)`, equivalent
    /// control plus a constant-plus-proportional reaching law with a boundary layer
    /// ([`SmcGains`]). `u0` is the equivalent control, `u1` the reaching term, `sigma = s`.
    Smc,
    /// Fuzzy PD on the tilt and tilt rate plus a linear position/velocity term ([`FuzzyGains`]);
    /// a stand-in for the paper's fuzzy traveling-and-position controller (FTPC). `u0` is the
    /// linear outer term, `u1` the fuzzy balancing term, `sigma = 0`.
    Fuzzy,
}

impl Mode {
    /// Every mode, in the order of the docs.
    pub const ALL: [Mode; 4] = [Mode::Lqr, Mode::Ismc, Mode::Smc, Mode::Fuzzy];

    /// The name used in scenario files (`"lqr"`, `"ismc"`, `"smc"`, `"fuzzy"`).
    pub fn name(self) -> &'static str {
        match self {
            Mode::Lqr => "lqr",
            Mode::Ismc => "ismc",
            Mode::Smc => "smc",
            Mode::Fuzzy => "fuzzy",
        }
    }
}

/// The switching function applied to the sliding variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Switching {
    /// `sgn(z)`: the paper's choice; chatters.
    Sign,
    /// Boundary layer `sat(z / eps)`.
    Sat,
    /// Sigmoid `tanh(z / eps)`.
    Tanh,
    /// Super-twisting: `u1 = -(lambda |z|^(1/2) sgn(z) + v)`, `v' = alpha sgn(z)`. Continuous
    /// control that still drives `z` and its derivative to zero in finite time.
    SuperTwisting,
}

/// Gains of the super-twisting switching function.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct SuperTwistingGains {
    /// Gain on `|z|^(1/2) sgn(z)` [N m per sqrt(sigma unit)].
    pub lambda: f64,
    /// Rate of the integral term `v` [N m/s].
    pub alpha: f64,
}

impl Default for SuperTwistingGains {
    fn default() -> Self {
        Self {
            lambda: 1.5,
            alpha: 20.0,
        }
    }
}

/// Gains of the conventional sliding-mode controller ([`Mode::Smc`], `docs/ALGORITHMS.md`
/// section 3.1). The surface `c` is designed offline (`twmr.design.smc_surface`) so that the
/// sliding motion `c^T e = 0` of the linear model has chosen poles; `c^T g0` must not be 0.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct SmcGains {
    /// Sliding surface `c`, `s = c^T (x - x_ref)` [sigma units per m, m/s, rad, rad/s]. The
    /// default is the design for the default model with surface poles `-0.8 +- 0.77j, -28.8`
    /// (the LQR design's slow pair and its fast pair's real part), normalised to
    /// `c^T g0 = g0[3]` so that `s` is in rad/s like the ISMC sigma of `s = [0, 0, 0, 1]`.
    pub surface: [f64; 4],
    /// Constant reaching rate `eta` [sigma units/s], >= 0.
    pub eta: f64,
    /// Proportional reaching rate `kappa` [1/s], >= 0.
    pub kappa: f64,
    /// Boundary-layer width `phi` of `sat(s / phi)` [sigma units], > 0.
    pub boundary_layer: f64,
}

impl Default for SmcGains {
    fn default() -> Self {
        Self {
            surface: [
                9.093_633_738_884_954,
                12.117_044_043_754_394,
                31.629_941_736_062_044,
                2.638_867_213_596_798_3,
            ],
            eta: 15.0,
            kappa: 15.0,
            boundary_layer: 1.0,
        }
    }
}

/// Gains of the fuzzy PD balancing controller ([`Mode::Fuzzy`], `docs/ALGORITHMS.md`
/// section 3.2): a stand-in for the paper's FTPC, not the paper's controller.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct FuzzyGains {
    /// Tilt error that maps to the edge of the universe, `E = (theta - theta_r) / scale`
    /// [rad], > 0.
    pub theta_scale_rad: f64,
    /// Tilt-rate error that maps to the edge, `DE = (thetadot - thetadot_r) / scale`
    /// [rad/s], > 0.
    pub rate_scale_radps: f64,
    /// Torque of the output singleton `PB` (`+1`) [N m], >= 0.
    pub torque_scale_nm: f64,
    /// Outer position gain `k_x` of `u0 = -(k_x e_x + k_v e_v) + gamma_c` [N m/m].
    pub position_gain: f64,
    /// Outer velocity gain `k_v` [N m s/m].
    pub velocity_gain: f64,
}

impl Default for FuzzyGains {
    /// Near the upright the fuzzy surface is `U (E + DE)`; these scales give it the paper's
    /// LQR slopes `-k3 = 27.0228 N m/rad`, `-k4 = 2.8418 N m s/rad` with `U = 6 N m`, and the
    /// outer term the paper's `k1`, `k2`.
    fn default() -> Self {
        Self {
            theta_scale_rad: 6.0 / 27.0228,
            rate_scale_radps: 6.0 / 2.8418,
            torque_scale_nm: 6.0,
            position_gain: -7.0711,
            velocity_gain: -9.6708,
        }
    }
}

/// Switching gain `rho(x) = rho0 + rho_x2 |xdot| + rho_x4 |thetadot|`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct SwitchingGain {
    /// Constant part [N m].
    pub rho0: f64,
    /// Coefficient on `|xdot|` [N s].
    pub rho_x2: f64,
    /// Coefficient on `|thetadot|` [N m s / rad].
    pub rho_x4: f64,
}

/// Everything the controller needs, in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct ControllerConfig {
    /// Which law runs: LQR, ISMC, conventional SMC or fuzzy PD.
    pub mode: Mode,
    /// State-feedback gains `k`, `u0 = -k^T (x - x_r) + gamma_c`
    /// [N m/m, N m s/m, N m/rad, N m s/rad].
    pub gains: [f64; 4],
    /// Sliding-surface projection `s`.
    pub s: [f64; 4],
    /// Switching gain coefficients.
    pub rho: SwitchingGain,
    /// Switching function.
    pub switching: Switching,
    /// Width of the boundary layer / sigmoid in sigma units (ignored for `Sign`).
    pub eps: f64,
    /// Gains of the super-twisting switching function (used only by it).
    #[cfg_attr(feature = "serde", serde(default))]
    pub super_twisting: SuperTwistingGains,
    /// Gains of the conventional sliding-mode controller (used only by [`Mode::Smc`]).
    #[cfg_attr(feature = "serde", serde(default))]
    pub smc: SmcGains,
    /// Gains of the fuzzy PD controller (used only by [`Mode::Fuzzy`]).
    #[cfg_attr(feature = "serde", serde(default))]
    pub fuzzy: FuzzyGains,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Ismc,
            gains: [-7.0711, -9.6708, -27.0228, -2.8418],
            s: [0.0, 0.0, 0.0, 1.0],
            rho: SwitchingGain {
                rho0: 0.4,
                rho_x2: 0.0,
                rho_x4: 0.2,
            },
            switching: Switching::Sign,
            eps: 0.01,
            super_twisting: SuperTwistingGains::default(),
            smc: SmcGains::default(),
            fuzzy: FuzzyGains::default(),
        }
    }
}

impl ControllerConfig {
    /// Check the fields on their own (finite gains and projection, non-negative switching
    /// gains, `eps > 0` for the smooth switching functions). [`Controller::new`] calls it and
    /// adds the checks that need the model and the period.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for v in self.gains {
            if !v.is_finite() {
                return Err(ConfigError::NonFinite("gains"));
            }
        }
        for v in self.s {
            if !v.is_finite() {
                return Err(ConfigError::NonFinite("s"));
            }
        }
        for (name, v) in [
            ("rho0", self.rho.rho0),
            ("rho_x2", self.rho.rho_x2),
            ("rho_x4", self.rho.rho_x4),
        ] {
            if !v.is_finite() {
                return Err(ConfigError::NonFinite(name));
            }
            if v < 0.0 {
                return Err(ConfigError::NegativeGain(name));
            }
        }
        let smooth = matches!(self.switching, Switching::Sat | Switching::Tanh);
        if smooth && !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(ConfigError::NonPositiveEps);
        }
        for (name, v) in [
            ("super_twisting.lambda", self.super_twisting.lambda),
            ("super_twisting.alpha", self.super_twisting.alpha),
        ] {
            if !v.is_finite() {
                return Err(ConfigError::NonFinite(name));
            }
            if v < 0.0 {
                return Err(ConfigError::NegativeGain(name));
            }
        }
        for v in self.smc.surface {
            if !v.is_finite() {
                return Err(ConfigError::NonFinite("smc.surface"));
            }
        }
        let smc = &self.smc;
        let fz = &self.fuzzy;
        for (field, allowed, value, ok) in [
            ("smc.eta", ">= 0 [sigma units/s]", smc.eta, smc.eta >= 0.0),
            ("smc.kappa", ">= 0 [1/s]", smc.kappa, smc.kappa >= 0.0),
            (
                "smc.boundary_layer",
                "> 0 [sigma units]",
                smc.boundary_layer,
                smc.boundary_layer > 0.0,
            ),
            (
                "fuzzy.theta_scale_rad",
                "> 0 [rad]",
                fz.theta_scale_rad,
                fz.theta_scale_rad > 0.0,
            ),
            (
                "fuzzy.rate_scale_radps",
                "> 0 [rad/s]",
                fz.rate_scale_radps,
                fz.rate_scale_radps > 0.0,
            ),
            (
                "fuzzy.torque_scale_nm",
                ">= 0 [N m]",
                fz.torque_scale_nm,
                fz.torque_scale_nm >= 0.0,
            ),
            (
                "fuzzy.position_gain",
                "finite [N m/m]",
                fz.position_gain,
                true,
            ),
            (
                "fuzzy.velocity_gain",
                "finite [N m s/m]",
                fz.velocity_gain,
                true,
            ),
        ] {
            if !(value.is_finite() && ok) {
                return Err(ConfigError::OutOfRange {
                    field,
                    allowed,
                    value,
                });
            }
        }
        Ok(())
    }
}

/// Why a controller configuration was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConfigError {
    /// A number was NaN or infinite; names the field.
    NonFinite(&'static str),
    /// A switching-gain coefficient was negative; names the field.
    NegativeGain(&'static str),
    /// `eps` must be > 0 for `sat` and `tanh`.
    NonPositiveEps,
    /// `s^T g0 = 0`: the projection does not see the input, so ISMC cannot act.
    ProjectionBlind,
    /// The period must be finite and > 0.
    BadPeriod,
    /// A number outside its range: the field, what is allowed, the value given.
    OutOfRange {
        /// Dotted field name, e.g. `"smc.boundary_layer"`.
        field: &'static str,
        /// What is allowed, e.g. `"> 0 [sigma units]"`.
        allowed: &'static str,
        /// The value given.
        value: f64,
    },
    /// `c^T g0 = 0`: the SMC surface does not see the input, so no equivalent control exists.
    SurfaceBlind,
}

impl ConfigError {
    /// A human sentence saying what was wrong and what is allowed.
    pub fn message(&self) -> &'static str {
        match self {
            ConfigError::NonFinite(_) => "must be a finite number",
            ConfigError::NegativeGain(_) => "switching-gain coefficients must be >= 0",
            ConfigError::NonPositiveEps => "eps must be > 0 for the sat and tanh switching functions",
            ConfigError::ProjectionBlind => {
                "s^T g0 = 0: the sliding projection s must see the input channel (e.g. s = [0, 0, 0, 1])"
            }
            ConfigError::BadPeriod => "the control period must be a finite number of seconds > 0",
            ConfigError::OutOfRange { .. } => "out of range",
            ConfigError::SurfaceBlind => {
                "c^T g0 = 0: the SMC surface must see the input channel (design it with \
                 twmr.design.smc_surface, or give surface_poles)"
            }
        }
    }
}

/// The field (if any) and [`ConfigError::message`], e.g. `"rho0: switching-gain coefficients
/// must be >= 0"`.
impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ConfigError::NonFinite(field) | ConfigError::NegativeGain(field) => {
                write!(f, "{field}: {}", self.message())
            }
            ConfigError::OutOfRange {
                field,
                allowed,
                value,
            } => write!(f, "{field}: must be {allowed}, got {value}"),
            _ => f.write_str(self.message()),
        }
    }
}

impl core::error::Error for ConfigError {}

/// What one controller step returns.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOutput {
    /// Total torque command `u = u0 + u1` [N m].
    pub u: f64,
    /// Nominal (LQR) part [N m].
    pub u0: f64,
    /// Switching (ISMC) part [N m].
    pub u1: f64,
    /// Integral sliding variable `sigma` [units of `s^T x`].
    pub sigma: f64,
}

/// The balance controller. Construct once, call [`Controller::step`] each tick.
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    /// `s^T (Phi - I)`
    p: [f64; 4],
    /// `s^T Gamma`
    q: f64,
    /// `sgn(s^T g0)`
    sg_sign: f64,
    inv_eps: f64,
    period_s: f64,
    initialised: bool,
    x_init: [f64; 4],
    integral: f64,
    /// Super-twisting integral term [N m].
    st_v: f64,
    /// SMC: `c^T A0` of the designer's model.
    smc_ca: [f64; 4],
    /// SMC: `1 / (c^T g0)`.
    smc_inv_cg: f64,
    /// SMC: `1 / phi`.
    smc_inv_phi: f64,
    /// Fuzzy: `1 / theta_scale_rad`, `1 / rate_scale_radps`.
    fz_inv_scale: [f64; 2],
}

impl Controller {
    /// Whether [`Controller::new`] accepts `cfg` for `lin` at `period_s` [s]: its checks, in
    /// its order and with its errors, without building the controller (the matrix
    /// exponential of the zero-order hold, thousands of soft-float cycles on an MCU). A
    /// configuration check ([`crate::LoopConfig::validate`]) needs no more.
    pub fn check(
        cfg: &ControllerConfig,
        lin: &Linearization,
        period_s: f64,
    ) -> Result<(), ConfigError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(ConfigError::BadPeriod);
        }
        cfg.validate()?;
        if cfg.mode == Mode::Ismc && dot4(&cfg.s, &lin.g0) == 0.0 {
            return Err(ConfigError::ProjectionBlind);
        }
        if cfg.mode == Mode::Smc && dot4(&cfg.smc.surface, &lin.g0) == 0.0 {
            return Err(ConfigError::SurfaceBlind);
        }
        Ok(())
    }

    /// Build a controller for the model `lin` at loop period `period_s` [s].
    pub fn new(
        cfg: ControllerConfig,
        lin: &Linearization,
        period_s: f64,
    ) -> Result<Self, ConfigError> {
        Self::check(&cfg, lin, period_s)?;
        let sg = dot4(&cfg.s, &lin.g0);
        let d = lin.discretize(period_s);
        let mut p = [0.0; 4];
        for (j, pj) in p.iter_mut().enumerate() {
            let mut acc = 0.0;
            for i in 0..4 {
                let phi_minus_i = d.phi[i][j] - if i == j { 1.0 } else { 0.0 };
                acc += cfg.s[i] * phi_minus_i;
            }
            *pj = acc;
        }
        let q = dot4(&cfg.s, &d.gamma);
        let c = &cfg.smc.surface;
        let cg = dot4(c, &lin.g0);
        let mut smc_ca = [0.0; 4];
        for (j, v) in smc_ca.iter_mut().enumerate() {
            *v = c[0] * lin.a0[0][j]
                + c[1] * lin.a0[1][j]
                + c[2] * lin.a0[2][j]
                + c[3] * lin.a0[3][j];
        }
        Ok(Self {
            cfg,
            p,
            q,
            sg_sign: sgn(sg),
            inv_eps: if cfg.eps > 0.0 { 1.0 / cfg.eps } else { 0.0 },
            period_s,
            initialised: false,
            x_init: [0.0; 4],
            integral: 0.0,
            st_v: 0.0,
            smc_ca,
            smc_inv_cg: if cg != 0.0 { 1.0 / cg } else { 0.0 },
            smc_inv_phi: 1.0 / cfg.smc.boundary_layer,
            fz_inv_scale: [
                1.0 / cfg.fuzzy.theta_scale_rad,
                1.0 / cfg.fuzzy.rate_scale_radps,
            ],
        })
    }

    /// The configuration in force.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// The precomputed ZOH row `s^T (Phi - I)` and scalar `s^T Gamma`.
    pub fn zoh_terms(&self) -> ([f64; 4], f64) {
        (self.p, self.q)
    }

    /// Forget the sliding-variable history: the next step starts a new
    /// integral at `sigma = 0` (call when the controller is (re-)enabled).
    pub fn reset(&mut self) {
        self.initialised = false;
        self.integral = 0.0;
        self.st_v = 0.0;
    }

    /// Replace the gains in place (live tuning). The sliding integral is kept.
    pub fn set_gains(&mut self, gains: [f64; 4]) {
        self.cfg.gains = gains;
    }

    /// Take over the running state of `previous`, the controller this one replaces at a tick
    /// boundary (a live gain change, `docs/ALGORITHMS.md` section 3.4), so that the change is
    /// bumpless where the law allows it:
    ///
    /// - same mode and the same sliding projection `s` (bit for bit): the sliding integral,
    ///   its origin `x_init` and the super-twisting term are kept. `sigma` then runs on
    ///   continuously: the integral already holds the nominal motion predicted from the `u0`
    ///   actually applied, and from this tick on it adds the new `u0` (new `k`). New `rho` and
    ///   `eps` act on the same `sigma`;
    /// - another `s` (or another mode): the integral of the old projection means nothing for
    ///   the new one, so the sliding variable starts again at this tick: `sigma = 0` at the
    ///   first step, as at arming (no reaching phase), and the super-twisting term restarts
    ///   at 0.
    ///
    /// Neither allocates nor fails; the stateless laws ([`Mode::Smc`], [`Mode::Fuzzy`]) have
    /// nothing to keep.
    pub fn continue_from(&mut self, previous: &Controller) {
        let same = self.cfg.mode == previous.cfg.mode
            && self
                .cfg
                .s
                .iter()
                .zip(previous.cfg.s.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits());
        if same {
            self.initialised = previous.initialised;
            self.x_init = previous.x_init;
            self.integral = previous.integral;
            self.st_v = previous.st_v;
        } else {
            self.reset();
        }
    }

    /// One control step. `x`, `x_ref`: state and reference `[x, xdot, theta,
    /// thetadot]` [m, m/s, rad, rad/s]; `gamma_c`: lean compensation [N m].
    /// Does not allocate and cannot panic.
    // always inlined: a caller compiled for other instructions (ismc-sim's AVX2 run) compiles
    // only what it inlines for them (benches/README.md, "18 Dec")
    #[inline(always)]
    pub fn step(&mut self, x: &[f64; 4], x_ref: &[f64; 4], gamma_c: f64) -> StepOutput {
        match self.cfg.mode {
            Mode::Smc => return self.step_smc(x, x_ref, gamma_c),
            Mode::Fuzzy => return self.step_fuzzy(x, x_ref, gamma_c),
            Mode::Lqr | Mode::Ismc => {}
        }
        if !self.initialised {
            self.x_init = *x;
            self.integral = 0.0;
            self.st_v = 0.0;
            self.initialised = true;
        }
        let k = &self.cfg.gains;
        let s = &self.cfg.s;
        let u0 = -(k[0] * (x[0] - x_ref[0])
            + k[1] * (x[1] - x_ref[1])
            + k[2] * (x[2] - x_ref[2])
            + k[3] * (x[3] - x_ref[3]))
            + gamma_c;
        let xi = &self.x_init;
        let sigma = (s[0] * (x[0] - xi[0])
            + s[1] * (x[1] - xi[1])
            + s[2] * (x[2] - xi[2])
            + s[3] * (x[3] - xi[3]))
            - self.integral;
        let u1 = match self.cfg.mode {
            Mode::Lqr | Mode::Smc | Mode::Fuzzy => 0.0,
            Mode::Ismc => {
                let z = self.sg_sign * sigma;
                let rho = || {
                    self.cfg.rho.rho0
                        + self.cfg.rho.rho_x2 * libm::fabs(x[1])
                        + self.cfg.rho.rho_x4 * libm::fabs(x[3])
                };
                match self.cfg.switching {
                    Switching::Sign => -rho() * sgn(z),
                    Switching::Sat => -rho() * (z * self.inv_eps).clamp(-1.0, 1.0),
                    Switching::Tanh => -rho() * libm::tanh(z * self.inv_eps),
                    Switching::SuperTwisting => {
                        let st = &self.cfg.super_twisting;
                        let sz = sgn(z);
                        let u1 = -(st.lambda * libm::sqrt(libm::fabs(z)) * sz + self.st_v);
                        self.st_v += self.period_s * st.alpha * sz;
                        u1
                    }
                }
            }
        };
        let p = &self.p;
        self.integral += (p[0] * x[0] + p[1] * x[1] + p[2] * x[2] + p[3] * x[3]) + self.q * u0;
        StepOutput {
            u: u0 + u1,
            u0,
            u1,
            sigma,
        }
    }

    /// What [`Controller::step`] gives as `u` and `u0` in [`Mode::Lqr`], bit for bit, for a
    /// caller that needs nothing else (the MCU's balance failsafe): the LQR law alone, without
    /// the sliding variable and its integral, which that mode computes only to report `sigma`
    /// (here 0, as `u1`); it leaves the controller's state as it is. The zeros of a held
    /// reference cost no soft-float operation (`linalg::minus`, `linalg::plus`). In
    /// [`Mode::Ismc`] use [`Controller::step`].
    #[inline]
    pub fn step_lqr(&self, x: &[f64; 4], x_ref: &[f64; 4], gamma_c: f64) -> StepOutput {
        let k = &self.cfg.gains;
        let e = |i: usize| minus(x[i], x_ref[i]);
        let u0 = plus(
            -(k[0] * e(0) + k[1] * e(1) + k[2] * e(2) + k[3] * e(3)),
            gamma_c,
        );
        StepOutput {
            u: plus(u0, 0.0),
            u0,
            u1: 0.0,
            sigma: 0.0,
        }
    }

    /// The conventional SMC step (`docs/ALGORITHMS.md` section 3.1): no state.
    #[inline]
    fn step_smc(&self, x: &[f64; 4], x_ref: &[f64; 4], gamma_c: f64) -> StepOutput {
        let g = &self.cfg.smc;
        let c = &g.surface;
        let ca = &self.smc_ca;
        let e = [
            x[0] - x_ref[0],
            x[1] - x_ref[1],
            x[2] - x_ref[2],
            x[3] - x_ref[3],
        ];
        let s = c[0] * e[0] + c[1] * e[1] + c[2] * e[2] + c[3] * e[3];
        let u0 = -(ca[0] * e[0] + ca[1] * e[1] + ca[2] * e[2] + ca[3] * e[3]) * self.smc_inv_cg
            + gamma_c;
        let reach = g.eta * (s * self.smc_inv_phi).clamp(-1.0, 1.0) + g.kappa * s;
        let u1 = -reach * self.smc_inv_cg;
        StepOutput {
            u: u0 + u1,
            u0,
            u1,
            sigma: s,
        }
    }

    /// The fuzzy PD step (`docs/ALGORITHMS.md` section 3.2): no state.
    #[inline]
    fn step_fuzzy(&self, x: &[f64; 4], x_ref: &[f64; 4], gamma_c: f64) -> StepOutput {
        let fz = &self.cfg.fuzzy;
        let e = ((x[2] - x_ref[2]) * self.fz_inv_scale[0]).clamp(-1.0, 1.0);
        let de = ((x[3] - x_ref[3]) * self.fz_inv_scale[1]).clamp(-1.0, 1.0);
        let mu_e = memberships(e);
        let mu_de = memberships(de);
        let mut num = 0.0;
        let mut den = 0.0;
        for i in 0..5 {
            for j in 0..5 {
                let w = mu_e[i] * mu_de[j];
                num += w * FUZZY_RULES[i][j];
                den += w;
            }
        }
        // den >= 1 - rounding: the five triangles cover [-1, 1] and sum to 1 there
        let f = if den > 0.0 { num / den } else { 0.0 };
        let u0 = -(fz.position_gain * (x[0] - x_ref[0]) + fz.velocity_gain * (x[1] - x_ref[1]))
            + gamma_c;
        let u1 = fz.torque_scale_nm * f;
        StepOutput {
            u: u0 + u1,
            u0,
            u1,
            sigma: 0.0,
        }
    }
}

/// Centres of the five triangular fuzzy sets NB, NS, ZE, PS, PB on the normalised universe.
pub const FUZZY_CENTRES: [f64; 5] = [-1.0, -0.5, 0.0, 0.5, 1.0];

/// The fuzzy PD rule table: the output singleton (in units of `torque_scale_nm`) of the rule
/// "if E is set i and DE is set j", rows `i` = E from NB to PB, columns `j` = DE from NB to
/// PB. It is `clamp(i + j - 4, -2, 2) / 2`: the classic diagonal PD table.
pub const FUZZY_RULES: [[f64; 5]; 5] = [
    [-1.0, -1.0, -1.0, -0.5, 0.0],
    [-1.0, -1.0, -0.5, 0.0, 0.5],
    [-1.0, -0.5, 0.0, 0.5, 1.0],
    [-0.5, 0.0, 0.5, 1.0, 1.0],
    [0.0, 0.5, 1.0, 1.0, 1.0],
];

/// Grades of `v` (in [-1, 1]) in the five triangles of half-width 0.5 centred on
/// [`FUZZY_CENTRES`]: `max(0, 1 - 2 |v - c_i|)`.
#[inline]
fn memberships(v: f64) -> [f64; 5] {
    let mut mu = [0.0; 5];
    for (m, c) in mu.iter_mut().zip(FUZZY_CENTRES) {
        let g = 1.0 - 2.0 * libm::fabs(v - c);
        *m = if g > 0.0 { g } else { 0.0 };
    }
    mu
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::PhysicalParams;

    fn ctrl(mode: Mode) -> Controller {
        let lin = PhysicalParams::default().linearize();
        let cfg = ControllerConfig {
            mode,
            ..Default::default()
        };
        Controller::new(cfg, &lin, 0.001).unwrap()
    }

    #[test]
    fn lqr_is_minus_k_times_error() {
        let mut c = ctrl(Mode::Lqr);
        let x = [0.1, -0.2, 0.05, 0.3];
        let r = [0.02, 0.0, 0.0, 0.0];
        let out = c.step(&x, &r, 0.5);
        let k = ControllerConfig::default().gains;
        let expect = -(k[0] * 0.08 + k[1] * -0.2 + k[2] * 0.05 + k[3] * 0.3) + 0.5;
        assert!((out.u - expect).abs() < 1e-15);
        assert_eq!(out.u1, 0.0);
    }

    #[test]
    fn no_reaching_phase_and_reset() {
        let mut c = ctrl(Mode::Ismc);
        let out = c.step(&[0.0, 0.0, 0.1, 0.0], &[0.0; 4], 0.0);
        assert_eq!(out.sigma, 0.0);
        assert_eq!(out.u1, 0.0);
        // a state off the nominal prediction gives sigma != 0
        let out = c.step(&[0.0, 0.0, 0.1, 1.0], &[0.0; 4], 0.0);
        assert!(out.sigma != 0.0);
        c.reset();
        let out = c.step(&[0.0, 0.0, 0.1, 1.0], &[0.0; 4], 0.0);
        assert_eq!(out.sigma, 0.0);
    }

    #[test]
    fn smc_reaching_law_and_fuzzy_linear_region() {
        let lin = PhysicalParams::default().linearize();
        let mut c = ctrl(Mode::Smc);
        let g = SmcGains::default();
        let cg = dot4(&g.surface, &lin.g0);
        // on the surface's zero set (e = 0) only gamma_c acts; far from it the reaching term
        // is eta + kappa |s| of the right sign: ds/dt = c^T g0 u1 = -(eta sgn(s) + kappa s)
        assert_eq!(c.step(&[0.0; 4], &[0.0; 4], 0.25).u, 0.25);
        let x = [0.0, 0.0, 0.0, 2.0];
        let out = c.step(&x, &[0.0; 4], 0.0);
        let s = g.surface[3] * 2.0;
        assert_eq!(out.sigma, s);
        assert!((cg * out.u1 + g.eta + g.kappa * s).abs() < 1e-12);
        // the fuzzy law near the upright: U (E + DE) plus the outer term
        let mut f = ctrl(Mode::Fuzzy);
        let fz = FuzzyGains::default();
        let x = [0.01, 0.02, 0.01, -0.05];
        let out = f.step(&x, &[0.0; 4], 0.0);
        let fuzzy = fz.torque_scale_nm * (0.01 / fz.theta_scale_rad - 0.05 / fz.rate_scale_radps);
        assert!((out.u1 - fuzzy).abs() < 1e-12);
        assert!((out.u0 + fz.position_gain * 0.01 + fz.velocity_gain * 0.02).abs() < 1e-15);
        // saturated far out
        assert!(
            (f.step(&[0.0, 0.0, 1.0, 50.0], &[0.0; 4], 0.0).u1 - fz.torque_scale_nm).abs() < 1e-12
        );
    }

    #[test]
    fn refuses_bad_smc_and_fuzzy_values_naming_them() {
        let lin = PhysicalParams::default().linearize();
        let mut cfg = ControllerConfig {
            mode: Mode::Smc,
            ..Default::default()
        };
        cfg.smc.boundary_layer = 0.0;
        let e = Controller::new(cfg, &lin, 0.001).unwrap_err();
        assert!(matches!(
            e,
            ConfigError::OutOfRange {
                field: "smc.boundary_layer",
                ..
            }
        ));
        let mut cfg = ControllerConfig {
            mode: Mode::Smc,
            ..Default::default()
        };
        cfg.smc.surface = [1.0, 0.0, 0.0, 0.0];
        assert_eq!(
            Controller::new(cfg, &lin, 0.001).unwrap_err(),
            ConfigError::SurfaceBlind
        );
        let mut cfg = ControllerConfig::default();
        cfg.fuzzy.rate_scale_radps = -1.0;
        let e = Controller::new(cfg, &lin, 0.001).unwrap_err();
        extern crate std;
        use std::string::ToString;
        assert_eq!(
            e.to_string(),
            "fuzzy.rate_scale_radps: must be > 0 [rad/s], got -1"
        );
    }

    #[test]
    fn a_replacement_controller_continues_the_sliding_state_unless_s_changes() {
        let lin = PhysicalParams::default().linearize();
        let base = ControllerConfig {
            switching: Switching::SuperTwisting,
            ..Default::default()
        };
        let xs = |k: usize| {
            let t = k as f64 * 0.01;
            [0.01 * t, 0.02, 0.05 - 0.01 * t, 0.3 * (3.0 * t).sin()]
        };
        let mut old = Controller::new(base, &lin, 0.001).unwrap();
        let mut same = old.clone();
        for k in 0..50 {
            old.step(&xs(k), &[0.0; 4], 0.0);
            same.step(&xs(k), &[0.0; 4], 0.0);
        }
        // new k and rho, same s: the same as changing the gains in place (the integral, its
        // origin and the super-twisting term kept), bit for bit
        let cfg = ControllerConfig {
            gains: [-5.0, -8.0, -30.0, -3.5],
            rho: SwitchingGain {
                rho0: 0.7,
                ..base.rho
            },
            ..base
        };
        let mut next = Controller::new(cfg, &lin, 0.001).unwrap();
        next.continue_from(&old);
        same.set_gains(cfg.gains);
        same.cfg.rho = cfg.rho;
        for k in 50..80 {
            assert_eq!(
                next.step(&xs(k), &[0.0; 4], 0.0),
                same.step(&xs(k), &[0.0; 4], 0.0)
            );
        }
        assert!(next.step(&xs(80), &[0.0; 4], 0.0).sigma != 0.0);
        // another s: the sliding variable starts again at the first step, as at arming
        let cfg = ControllerConfig {
            s: [0.0, 0.0, 0.0, 2.0],
            ..cfg
        };
        let mut fresh = Controller::new(cfg, &lin, 0.001).unwrap();
        fresh.continue_from(&next);
        let out = fresh.step(&xs(81), &[0.0; 4], 0.0);
        assert_eq!((out.sigma, out.u1), (0.0, 0.0));
        assert!(fresh.step(&xs(82), &[0.0; 4], 0.0).sigma != 0.0);
    }

    #[test]
    fn refuses_blind_projection_and_bad_eps() {
        let lin = PhysicalParams::default().linearize();
        let cfg = ControllerConfig {
            s: [0.0, 0.0, 1.0, 0.0],
            ..Default::default()
        };
        assert_eq!(
            Controller::new(cfg, &lin, 0.001).unwrap_err(),
            ConfigError::ProjectionBlind
        );
        let cfg = ControllerConfig {
            switching: Switching::Sat,
            eps: 0.0,
            ..Default::default()
        };
        assert_eq!(
            Controller::new(cfg, &lin, 0.001).unwrap_err(),
            ConfigError::NonPositiveEps
        );
    }
}
