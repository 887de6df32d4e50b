//! Reference generation: the planned position/velocity profile and the lean
//! feedforward `theta_r`, `gamma_c` (docs/MODEL.md sections 7-8).

use crate::linalg::sgn;
use crate::model::PhysicalParams;

/// The planned position profile.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(
    feature = "serde",
    serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)
)]
pub enum Profile {
    /// Stay at the start position.
    Hold,
    /// The paper's profile: constant speed from `start_s` to `end_s`, then hold.
    RampHold {
        /// Start of travel [s].
        start_s: f64,
        /// End of travel [s].
        end_s: f64,
        /// Travel speed [m/s] (negative travels backwards).
        speed_mps: f64,
    },
    /// Trapezoidal velocity profile (triangular when the distance is short).
    Trapezoid {
        /// Start of travel [s].
        start_s: f64,
        /// Signed distance to travel [m].
        distance_m: f64,
        /// Cruise speed limit [m/s], > 0.
        max_speed_mps: f64,
        /// Acceleration limit [m/s^2], > 0.
        max_accel_mps2: f64,
    },
}

/// Lean feedforward: the reference lean `theta_r` and compensation `gamma_c`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(
    feature = "serde",
    serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)
)]
pub enum Feedforward {
    /// `theta_r = 0`, `gamma_c = 0` (the designer does not know the friction).
    None,
    /// Lean into the ground friction while travelling (section 7):
    /// `theta_r = asin(r f_r(v_d) / (m_p g l))`, `gamma_c = -(A43/B4) theta_r`.
    Travel {
        /// Viscous ground-friction coefficient the designer assumes [N s/m].
        ground_viscous_ns_per_m: f64,
        /// Coulomb ground-friction force the designer assumes [N].
        ground_coulomb_n: f64,
    },
    /// A constant `theta_r` [rad] and `gamma_c` [N m], e.g. from a measured
    /// equilibrium lean on a slope: `gamma_c = (k3 - A43/B4) theta_e`.
    Constant {
        /// Reference lean [rad].
        theta_r_rad: f64,
        /// Compensation torque [N m].
        gamma_c_nm: f64,
    },
}

/// Reference generator configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct ReferenceConfig {
    /// Position at which the profile starts [m].
    pub start_position_m: f64,
    /// Planned profile.
    pub profile: Profile,
    /// Forward-only travel: while the plan moves, the position reference is
    /// never behind the measured position, so the position error never asks
    /// the wheels to reverse against the direction of travel.
    pub forward_only: bool,
    /// Lean feedforward.
    pub feedforward: Feedforward,
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        Self {
            start_position_m: 0.0,
            profile: Profile::Hold,
            forward_only: false,
            feedforward: Feedforward::None,
        }
    }
}

/// One sample of the reference.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefSample {
    /// Reference state `[x_d, xdot_d, theta_r, 0]`.
    pub x_ref: [f64; 4],
    /// Compensation torque `gamma_c` [N m].
    pub gamma_c: f64,
}

/// Travel lean for a speed (section 7): `asin(r f_r(v) / (m_p g l))` [rad],
/// clamped to the physically meaningful range of `asin`.
pub fn theta_r_travel(
    model: &PhysicalParams,
    speed_mps: f64,
    ground_viscous_ns_per_m: f64,
    ground_coulomb_n: f64,
) -> f64 {
    let f_r = ground_viscous_ns_per_m * speed_mps + ground_coulomb_n * sgn(speed_mps);
    let arg =
        model.wheel_radius_m * f_r / (model.body_mass_kg * model.gravity_mps2 * model.com_height_m);
    libm::asin(arg.clamp(-1.0, 1.0))
}

/// Evaluates the reference each tick. No allocation.
#[derive(Debug, Clone)]
pub struct ReferenceGenerator {
    cfg: ReferenceConfig,
    model: PhysicalParams,
    a43_over_b4: f64,
}

impl ReferenceGenerator {
    /// Build a generator for the designer's model.
    pub fn new(cfg: ReferenceConfig, model: PhysicalParams) -> Self {
        Self {
            cfg,
            a43_over_b4: model.a43_over_b4(),
            model,
        }
    }

    /// Follow `cfg` from now on, for the same model: what `ReferenceGenerator::new(cfg,
    /// model)` would be, without computing the model's constants again (a soft-float MCU
    /// pays thousands of cycles for them when its balance failsafe starts a hold).
    pub fn set_config(&mut self, cfg: ReferenceConfig) {
        self.cfg = cfg;
    }

    /// Planned position [m] and velocity [m/s] at time `t_s`.
    pub fn plan(&self, t_s: f64) -> (f64, f64) {
        let x0 = self.cfg.start_position_m;
        match self.cfg.profile {
            Profile::Hold => (x0, 0.0),
            Profile::RampHold {
                start_s,
                end_s,
                speed_mps,
            } => {
                if t_s <= start_s {
                    (x0, 0.0)
                } else if t_s < end_s {
                    (x0 + speed_mps * (t_s - start_s), speed_mps)
                } else {
                    (x0 + speed_mps * (end_s - start_s), 0.0)
                }
            }
            Profile::Trapezoid {
                start_s,
                distance_m,
                max_speed_mps,
                max_accel_mps2,
            } => {
                let dir = sgn(distance_m);
                let dist = libm::fabs(distance_m);
                let mut t_acc = max_speed_mps / max_accel_mps2;
                let mut v_peak = max_speed_mps;
                if max_accel_mps2 * t_acc * t_acc > dist {
                    v_peak = libm::sqrt(dist * max_accel_mps2);
                    t_acc = v_peak / max_accel_mps2;
                }
                let d_acc = 0.5 * max_accel_mps2 * t_acc * t_acc;
                let t_cruise = if v_peak > 0.0 {
                    (dist - 2.0 * d_acc) / v_peak
                } else {
                    0.0
                };
                let t = t_s - start_s;
                let (pos, vel) = if t <= 0.0 {
                    (0.0, 0.0)
                } else if t < t_acc {
                    (0.5 * max_accel_mps2 * t * t, max_accel_mps2 * t)
                } else if t < t_acc + t_cruise {
                    (d_acc + v_peak * (t - t_acc), v_peak)
                } else if t < 2.0 * t_acc + t_cruise {
                    let td = 2.0 * t_acc + t_cruise - t;
                    (dist - 0.5 * max_accel_mps2 * td * td, max_accel_mps2 * td)
                } else {
                    (dist, 0.0)
                };
                (x0 + dir * pos, dir * vel)
            }
        }
    }

    /// The reference at time `t_s` given the measured state `x_meas` (used by
    /// the forward-only mode).
    pub fn sample(&self, t_s: f64, x_meas: &[f64; 4]) -> RefSample {
        let (mut x_d, v_d) = self.plan(t_s);
        if self.cfg.forward_only {
            let ahead = (v_d > 0.0 && x_meas[0] > x_d) || (v_d < 0.0 && x_meas[0] < x_d);
            if ahead {
                x_d = x_meas[0];
            }
        }
        let (theta_r, gamma_c) = match self.cfg.feedforward {
            Feedforward::None => (0.0, 0.0),
            Feedforward::Travel {
                ground_viscous_ns_per_m,
                ground_coulomb_n,
            } => {
                let th =
                    theta_r_travel(&self.model, v_d, ground_viscous_ns_per_m, ground_coulomb_n);
                (th, -self.a43_over_b4 * th)
            }
            Feedforward::Constant {
                theta_r_rad,
                gamma_c_nm,
            } => (theta_r_rad, gamma_c_nm),
        };
        RefSample {
            x_ref: [x_d, v_d, theta_r, 0.0],
            gamma_c,
        }
    }
}

impl ReferenceGenerator {
    /// Whether the planned position profile is a [`Profile::Hold`]. With no live setpoint,
    /// [`ReferenceGenerator::sample`] then gives the same `x_ref` and `gamma_c` at every time
    /// and for every measured state: the planned velocity is 0, so the forward-only rule never
    /// moves the position and the travel feedforward is that of standing still. The batch
    /// (`ismc_sim::batch`, which gives no live setpoint) samples such a generator once.
    pub fn is_hold(&self) -> bool {
        matches!(self.cfg.profile, Profile::Hold)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_ramp_reaches_1_2_m() {
        let cfg = ReferenceConfig {
            profile: Profile::RampHold {
                start_s: 3.0,
                end_s: 15.0,
                speed_mps: 0.1,
            },
            ..Default::default()
        };
        let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
        assert_eq!(g.plan(2.0), (0.0, 0.0));
        let (x, v) = g.plan(9.0);
        assert!((x - 0.6).abs() < 1e-12 && v == 0.1);
        let (x, v) = g.plan(20.0);
        assert!((x - 1.2).abs() < 1e-12 && v == 0.0);
    }

    #[test]
    fn trapezoid_closed_form() {
        let cfg = ReferenceConfig {
            profile: Profile::Trapezoid {
                start_s: 1.0,
                distance_m: 1.0,
                max_speed_mps: 0.5,
                max_accel_mps2: 0.25,
            },
            ..Default::default()
        };
        let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
        // t_acc = 2 s, d_acc = 0.5 m, so no cruise: triangular at v_peak = 0.5
        assert!((g.plan(3.0).0 - 0.5).abs() < 1e-12);
        assert!((g.plan(3.0).1 - 0.5).abs() < 1e-12);
        assert!((g.plan(5.0).0 - 1.0).abs() < 1e-12);
        assert!((g.plan(9.0).0 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn travel_lean_is_paper_value() {
        let m = PhysicalParams::default();
        let th = theta_r_travel(&m, 0.1, 0.5, 1.0);
        assert!((th - 0.0412).abs() < 5e-5);
    }

    #[test]
    fn forward_only_never_behind_measured() {
        let cfg = ReferenceConfig {
            profile: Profile::RampHold {
                start_s: 0.0,
                end_s: 10.0,
                speed_mps: 0.1,
            },
            forward_only: true,
            ..Default::default()
        };
        let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
        let s = g.sample(1.0, &[0.3, 0.0, 0.0, 0.0]);
        assert_eq!(s.x_ref[0], 0.3);
        let s = g.sample(1.0, &[0.05, 0.0, 0.0, 0.0]);
        assert!((s.x_ref[0] - 0.1).abs() < 1e-12);
    }

    #[test]
    fn a_hold_samples_the_same_at_every_time_and_state() {
        // the property the batch relies on to sample a Hold once: the oracle is the sample
        // at t = 0 from the upright state, against other times and states, for every
        // feedforward and both forward_only settings (x_ref and gamma_c, bit for bit)
        let feedforwards = [
            Feedforward::None,
            Feedforward::Travel {
                ground_viscous_ns_per_m: 0.7,
                ground_coulomb_n: 0.3,
            },
            Feedforward::Constant {
                theta_r_rad: 0.01,
                gamma_c_nm: -0.02,
            },
        ];
        for ff in feedforwards {
            for forward_only in [false, true] {
                let cfg = ReferenceConfig {
                    profile: Profile::Hold,
                    forward_only,
                    feedforward: ff,
                    ..Default::default()
                };
                let cfg = ReferenceConfig {
                    start_position_m: 0.25,
                    ..cfg
                };
                let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
                assert!(g.is_hold());
                let first = g.sample(0.0, &[0.0; 4]);
                for (t, x) in [(0.5, 1.0), (3.0, -2.0), (1e4, 0.25), (7.0, f64::NAN)] {
                    let s = g.sample(t, &[x, 0.3, -0.1, 2.0]);
                    for j in 0..4 {
                        assert_eq!(s.x_ref[j].to_bits(), first.x_ref[j].to_bits(), "{ff:?}");
                    }
                    assert_eq!(s.gamma_c.to_bits(), first.gamma_c.to_bits());
                }
            }
        }
        let moving = ReferenceConfig {
            profile: Profile::RampHold {
                start_s: 1.0,
                end_s: 2.0,
                speed_mps: 0.1,
            },
            ..Default::default()
        };
        let g = ReferenceGenerator::new(moving, PhysicalParams::default());
        assert!(!g.is_hold());
        assert_ne!(
            g.sample(0.0, &[0.0; 4]).x_ref,
            g.sample(1.5, &[0.0; 4]).x_ref
        );
    }
}
