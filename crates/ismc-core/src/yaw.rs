//! The heading (yaw) loop: the heading estimate from the encoder difference fused with the
//! gyro's vertical axis, and the yaw law on `[heading error, yaw-rate error]` that gives the
//! differential wheel torque `yaw_nm` (right minus left), which [`crate::DriveConfig`] splits
//! over the wheels. `docs/ALGORITHMS.md` section 6; the model is `docs/MODEL.md` section 12.
//!
//! The yaw model (decoupled from the pitch, the standard two-wheeled inverted pendulum
//! linearisation): `J psidd = (W / (2 r)) yaw_nm - c psid`, with the yaw inertia `J`, the wheel
//! base `W`, the wheel radius `r` and the yaw friction `c`.

use crate::linalg::signed;
use crate::reference::RefSample;
use crate::validate::{finite, non_negative, positive, unit_sign, InvalidParam};

/// The yaw loop's configuration (SI units). Off by default: a scenario or robot turns it on
/// (`[controller.yaw] enabled = true`); the MCU's balance failsafe runs without it.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct YawConfig {
    /// Run the heading estimate and the yaw law. Off: `yaw_nm = 0`, the loop is the pitch loop
    /// alone, bit for bit.
    pub enabled: bool,
    /// Gains `[k_psi, k_r]` of `yaw_nm = -(k_psi (psi - psi_d) + k_r (psid - omega_d)) + ff`
    /// [N m/rad, N m s/rad] (`twmr.design.yaw_lqr`). The default is the LQR design of the
    /// default robot with `Q = diag(1, 0.02)`, `R = 1`.
    pub gains: [f64; 2],
    /// Distance between the wheels' contact points `W` [m] (the designer's).
    pub wheel_base_m: f64,
    /// Yaw inertia about the vertical axis through the axle centre, wheels included, `J`
    /// [kg m^2] (the designer's).
    pub yaw_inertia_kgm2: f64,
    /// Viscous yaw friction `c` [N m s/rad] (the designer's).
    pub yaw_friction_nms_per_rad: f64,
    /// Add the model's feedforward `ff = (2 r / W) (J domega_d/dt + c omega_d)` for a live
    /// yaw-rate setpoint.
    pub feedforward: bool,
    /// Time constant of the heading's complementary filter [s]: below `1/tau` the encoder
    /// heading wins, above it the integrated gyro.
    pub heading_tau_s: f64,
    /// Sign applied to the gyro's vertical (z) channel so that it reads `+psid`
    /// (counter-clockwise seen from above).
    pub gyro_sign: f64,
    /// Gyro z-channel bias to subtract [rad/s] (the start value; the start-up calibration
    /// replaces it).
    pub gyro_bias_rad_s: f64,
}

impl Default for YawConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            gains: [1.0, 0.245_258_492_684_927],
            wheel_base_m: 0.2,
            yaw_inertia_kgm2: 0.03,
            yaw_friction_nms_per_rad: 0.02,
            feedforward: true,
            heading_tau_s: 1.0,
            gyro_sign: 1.0,
            gyro_bias_rad_s: 0.0,
        }
    }
}

impl YawConfig {
    /// Check the ranges; the error names the field (`yaw.<field>`) and what is allowed.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        finite("yaw.gains[0]", self.gains[0])?;
        finite("yaw.gains[1]", self.gains[1])?;
        positive("yaw.wheel_base_m", self.wheel_base_m)?;
        positive("yaw.yaw_inertia_kgm2", self.yaw_inertia_kgm2)?;
        non_negative(
            "yaw.yaw_friction_nms_per_rad",
            self.yaw_friction_nms_per_rad,
        )?;
        positive("yaw.heading_tau_s", self.heading_tau_s)?;
        unit_sign("yaw.gyro_sign", self.gyro_sign)?;
        finite("yaw.gyro_bias_rad_s", self.gyro_bias_rad_s)
    }
}

/// The heading estimate: `psi_enc = (r / W) (phi_R - phi_L)` from the wheel angles, fused
/// with the integrated gyro z rate by a complementary filter, and the yaw rate from the gyro.
#[derive(Debug, Clone)]
pub struct HeadingEstimator {
    period_s: f64,
    alpha: f64,
    one_minus_alpha: f64,
    /// `r / W` [m/m].
    enc_per_rad: f64,
    gyro_sign: f64,
    bias: f64,
    initialised: bool,
    heading: f64,
    rate: f64,
}

impl HeadingEstimator {
    /// An estimator for `cfg` with wheel radius `wheel_radius_m` [m] at period `period_s` [s].
    pub fn new(cfg: &YawConfig, wheel_radius_m: f64, period_s: f64) -> Self {
        let tau = cfg.heading_tau_s;
        let alpha = tau / (tau + period_s);
        Self {
            period_s,
            alpha,
            one_minus_alpha: 1.0 - alpha,
            enc_per_rad: wheel_radius_m / cfg.wheel_base_m,
            gyro_sign: cfg.gyro_sign,
            bias: cfg.gyro_bias_rad_s,
            initialised: false,
            heading: 0.0,
            rate: 0.0,
        }
    }

    /// Start again: the next update takes the encoder heading as it is.
    pub fn reset(&mut self) {
        self.initialised = false;
    }

    /// Subtract `bias_rad_s` [rad/s] from the gyro z channel from now on.
    pub fn set_gyro_bias(&mut self, bias_rad_s: f64) {
        self.bias = bias_rad_s;
    }

    /// The gyro z bias subtracted now [rad/s].
    pub fn gyro_bias_rad_s(&self) -> f64 {
        self.bias
    }

    /// One sample: each wheel's angle relative to the body `[left, right]` [rad] (from the
    /// origin of [`crate::Estimator`]) and the raw gyro z reading [rad/s]. Returns
    /// `(heading [rad], yaw rate [rad/s])`:
    ///
    /// ```text
    /// rate    = gyro_sign * gz - bias
    /// psi_enc = (r / W) (phi_R - phi_L)
    /// heading = psi_enc                                            (first sample)
    ///         = alpha (heading + T rate) + (1 - alpha) psi_enc      alpha = tau / (tau + T)
    /// ```
    #[inline]
    pub fn update(&mut self, wheel_rad: [f64; 2], gyro_z_rad_s: f64) -> (f64, f64) {
        let rate = signed(self.gyro_sign, gyro_z_rad_s) - self.bias;
        let enc = self.enc_per_rad * (wheel_rad[1] - wheel_rad[0]);
        if self.initialised {
            self.heading =
                self.alpha * (self.heading + self.period_s * rate) + self.one_minus_alpha * enc;
        } else {
            self.heading = enc;
            self.initialised = true;
        }
        self.rate = rate;
        (self.heading, rate)
    }

    /// The last estimate `(heading [rad], yaw rate [rad/s])`.
    pub fn estimate(&self) -> (f64, f64) {
        (self.heading, self.rate)
    }
}

/// The yaw law. No allocation, no state.
#[derive(Debug, Clone, Copy)]
pub struct YawController {
    k_psi: f64,
    k_r: f64,
    /// `2 r J / W` [N m s^2/rad] (0 without feedforward).
    ff_accel: f64,
    /// `2 r c / W` [N m s/rad] (0 without feedforward).
    ff_rate: f64,
}

impl YawController {
    /// The law of `cfg` for wheel radius `wheel_radius_m` [m] (the designer's).
    pub fn new(cfg: &YawConfig, wheel_radius_m: f64) -> Self {
        let (ff_accel, ff_rate) = if cfg.feedforward {
            let k = 2.0 * wheel_radius_m / cfg.wheel_base_m;
            (k * cfg.yaw_inertia_kgm2, k * cfg.yaw_friction_nms_per_rad)
        } else {
            (0.0, 0.0)
        };
        Self {
            k_psi: cfg.gains[0],
            k_r: cfg.gains[1],
            ff_accel,
            ff_rate,
        }
    }

    /// The yaw torque demand [N m] (right minus left) for the heading `heading_rad` [rad] and
    /// yaw rate `yaw_rate_radps` [rad/s] against the reference `r`:
    /// `-(k_psi (psi - psi_d) + k_r (psid - omega_d)) + (ff_accel domega_d/dt + ff_rate omega_d)`.
    #[inline]
    pub fn demand(&self, heading_rad: f64, yaw_rate_radps: f64, r: &RefSample) -> f64 {
        let e_psi = heading_rad - r.heading_rad;
        let e_r = yaw_rate_radps - r.yaw_rate_radps;
        -(self.k_psi * e_psi + self.k_r * e_r)
            + (self.ff_accel * r.yaw_accel_radps2 + self.ff_rate * r.yaw_rate_radps)
    }
}
