//! The wheeled-inverted-pendulum model: physical parameters, the
//! linearisation at the upright (`A0`, `g0`) and its exact zero-order-hold
//! discretisation at the loop period. See `docs/ALGORITHMS.md` sections 1-2.

use crate::linalg::{expm, Mat};

/// Physical parameters of the designer's model, SI units throughout.
///
/// Defaults are the paper's values (`m_p`, `l`) and the values fitted so that
/// the paper's printed numbers come out (`r`, `I_p`, `a`); `m_w` is assumed.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct PhysicalParams {
    /// Body (pendulum) mass `m_p` [kg].
    pub body_mass_kg: f64,
    /// Height of the body's centre of mass above the wheel axle `l` [m].
    pub com_height_m: f64,
    /// Wheel radius `r` [m].
    pub wheel_radius_m: f64,
    /// Body inertia about its centre of mass `I_p` [kg m^2].
    pub body_inertia_kgm2: f64,
    /// Mass of both wheels together `m_w` [kg].
    pub wheel_mass_kg: f64,
    /// Inertia of both wheels about the axle `I_w` [kg m^2].
    pub wheel_inertia_kgm2: f64,
    /// Gravitational acceleration `g` [m/s^2].
    pub gravity_mps2: f64,
}

impl Default for PhysicalParams {
    fn default() -> Self {
        Self {
            body_mass_kg: 1.6,
            com_height_m: 0.13,
            wheel_radius_m: 0.080,
            body_inertia_kgm2: 0.0270,
            wheel_mass_kg: 2.0,
            // (a - m_w - m_p) r^2 = (3.9322 - 3.6) * 0.08^2 with a = 3.9322 kg [fit]
            wheel_inertia_kgm2: 0.00212608,
            gravity_mps2: 9.81,
        }
    }
}

pub use crate::validate::InvalidParam;

impl PhysicalParams {
    /// `a = m_w + m_p + I_w / r^2` [kg].
    pub fn a(&self) -> f64 {
        self.wheel_mass_kg
            + self.body_mass_kg
            + self.wheel_inertia_kgm2 / (self.wheel_radius_m * self.wheel_radius_m)
    }
    /// `b = m_p l` [kg m].
    pub fn b(&self) -> f64 {
        self.body_mass_kg * self.com_height_m
    }
    /// `c = I_p + m_p l^2` [kg m^2].
    pub fn c(&self) -> f64 {
        self.body_inertia_kgm2 + self.body_mass_kg * self.com_height_m * self.com_height_m
    }

    /// Check that every field is finite and strictly positive.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        use crate::validate::positive;
        positive("body_mass_kg", self.body_mass_kg)?;
        positive("com_height_m", self.com_height_m)?;
        positive("wheel_radius_m", self.wheel_radius_m)?;
        positive("body_inertia_kgm2", self.body_inertia_kgm2)?;
        positive("wheel_mass_kg", self.wheel_mass_kg)?;
        positive("wheel_inertia_kgm2", self.wheel_inertia_kgm2)?;
        positive("gravity_mps2", self.gravity_mps2)
    }

    /// Linearisation at the upright on flat ground (docs/MODEL.md section 4).
    pub fn linearize(&self) -> Linearization {
        let (a, b, c) = (self.a(), self.b(), self.c());
        let g = self.gravity_mps2;
        let r = self.wheel_radius_m;
        let d = a * c - b * b;
        Linearization {
            a0: [
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, -b * b * g / d, 0.0],
                [0.0, 0.0, 0.0, 1.0],
                [0.0, 0.0, a * b * g / d, 0.0],
            ],
            g0: [0.0, (c / r + b) / d, 0.0, -(a + b / r) / d],
        }
    }

    /// `A0[3][2] / g0[3] = -a b g r / (a r + b)` [N m / rad]: the torque per
    /// radian of steady lean on the sliding surface (docs/MODEL.md section 7).
    pub fn a43_over_b4(&self) -> f64 {
        let (a, b) = (self.a(), self.b());
        let r = self.wheel_radius_m;
        -a * b * self.gravity_mps2 * r / (a * r + b)
    }
}

/// Continuous-time linear model `xdot = A0 x + g0 u` at the upright.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearization {
    /// State matrix `A0` [SI].
    pub a0: Mat<4>,
    /// Input vector `g0` [per N m].
    pub g0: [f64; 4],
}

/// Exact zero-order-hold discretisation `x+ = Phi x + Gamma u`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discretization {
    /// `Phi = expm(A0 T)`.
    pub phi: Mat<4>,
    /// `Gamma = integral_0^T expm(A0 t) dt g0`.
    pub gamma: [f64; 4],
}

impl Linearization {
    /// Discretise at the loop period `period_s` [s] through the exponential of
    /// the augmented matrix `[[A0 T, g0 T], [0, 0]]`.
    pub fn discretize(&self, period_s: f64) -> Discretization {
        let mut aug: Mat<5> = [[0.0; 5]; 5];
        for i in 0..4 {
            for j in 0..4 {
                aug[i][j] = self.a0[i][j] * period_s;
            }
            aug[i][4] = self.g0[i] * period_s;
        }
        let e = expm(&aug);
        let mut phi = [[0.0; 4]; 4];
        let mut gamma = [0.0; 4];
        for i in 0..4 {
            phi[i][..4].copy_from_slice(&e[i][..4]);
            gamma[i] = e[i][4];
        }
        Discretization { phi, gamma }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_printed_linearisation() {
        let lin = PhysicalParams::default().linearize();
        assert!((lin.a0[1][2] - -2.5079).abs() < 5e-5);
        // the spec prints 47.4116 (truncated, not rounded): allow one unit in the last place
        assert!((lin.a0[3][2] - 47.4116).abs() < 1e-4);
        assert!((lin.g0[1] - 5.2206).abs() < 5e-5);
        assert!((lin.g0[3] - -38.599).abs() < 5e-4);
        assert!((PhysicalParams::default().a43_over_b4() - -1.2283).abs() < 5e-5);
    }

    #[test]
    fn discretisation_matches_euler_for_tiny_period() {
        let lin = PhysicalParams::default().linearize();
        let t = 1e-7;
        let d = lin.discretize(t);
        for i in 0..4 {
            for j in 0..4 {
                let euler = if i == j { 1.0 } else { 0.0 } + lin.a0[i][j] * t;
                assert!((d.phi[i][j] - euler).abs() < 1e-12);
            }
            assert!((d.gamma[i] - lin.g0[i] * t).abs() < 1e-12);
        }
    }

    #[test]
    fn validate_names_the_field() {
        let p = PhysicalParams {
            com_height_m: -1.0,
            ..Default::default()
        };
        assert_eq!(p.validate().unwrap_err().field, "com_height_m");
    }
}
