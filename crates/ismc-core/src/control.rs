//! The balance law: LQR nominal control plus the integral sliding-mode
//! (ISMC) switching term (docs/MODEL.md sections 5-6, `docs/ALGORITHMS.md`
//! section 3).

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
    /// LQR or ISMC.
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
        Ok(())
    }
}

/// Why a controller configuration was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
}

impl Controller {
    /// Build a controller for the model `lin` at loop period `period_s` [s].
    pub fn new(
        cfg: ControllerConfig,
        lin: &Linearization,
        period_s: f64,
    ) -> Result<Self, ConfigError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(ConfigError::BadPeriod);
        }
        cfg.validate()?;
        let sg = dot4(&cfg.s, &lin.g0);
        if cfg.mode == Mode::Ismc && sg == 0.0 {
            return Err(ConfigError::ProjectionBlind);
        }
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

    /// One control step. `x`, `x_ref`: state and reference `[x, xdot, theta,
    /// thetadot]` [m, m/s, rad, rad/s]; `gamma_c`: lean compensation [N m].
    /// Does not allocate and cannot panic.
    #[inline]
    pub fn step(&mut self, x: &[f64; 4], x_ref: &[f64; 4], gamma_c: f64) -> StepOutput {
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
            Mode::Lqr => 0.0,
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
