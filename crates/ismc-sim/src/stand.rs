//! The robot on a stand: the body held upright and fixed, each wheel free to turn under its
//! own motor, against its inertia and the joint friction. This is the set-up of the wheel
//! steps of `twmr calibrate` (motor and encoder direction, deadband).

use crate::config::PlantConfig;
use crate::plant::PlantInput;

/// One wheel on the stand, as seen from the fixed body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StandWheel {
    /// Inertia turning with the wheel: the wheel and its motor's rotor through the gearbox
    /// [kg m^2].
    pub inertia_kgm2: f64,
    /// Viscous friction on the wheel's speed [N m s/rad].
    pub viscous_nms_per_rad: f64,
    /// Coulomb friction torque [N m].
    pub coulomb_nm: f64,
    /// Speed band inside which the Coulomb element may stick [rad/s].
    pub stick_band: f64,
    /// Time constant with which a stuck speed is driven to zero [s].
    pub stick_relax_s: f64,
}

impl StandWheel {
    /// One of the plant's two wheels: half the wheel inertia (the plant's is both wheels), half
    /// the reflected motor inertia of `[plant.backlash]` (both motors) and half the joint
    /// friction of `[plant.friction]`.
    pub fn from_plant(cfg: &PlantConfig) -> Self {
        let f = &cfg.friction;
        Self {
            inertia_kgm2: 0.5
                * (cfg.params.wheel_inertia_kgm2 + cfg.backlash.motor_inertia_kgm2.max(0.0)),
            viscous_nms_per_rad: 0.5 * f.joint_viscous_nms_per_rad,
            coulomb_nm: 0.5 * f.joint_coulomb_nm,
            stick_band: f.stick_band,
            stick_relax_s: f.stick_relax_s,
        }
    }

    /// Angular acceleration [rad/s^2] at speed `rate` [rad/s] under `input` (Karnopp
    /// stick-slip for the Coulomb term, as the plant's).
    pub fn accel(&self, rate: f64, input: &PlantInput) -> f64 {
        let j = self.inertia_kgm2;
        let net =
            input.torque_nm - (input.emf_damping_nms_per_rad + self.viscous_nms_per_rad) * rate;
        let friction = if self.coulomb_nm <= 0.0 {
            0.0
        } else if rate.abs() < self.stick_band {
            // the friction that would bring the speed to zero with the relaxation time, if
            // the Coulomb bound allows it
            let needed = -j * rate / self.stick_relax_s - net;
            needed.clamp(-self.coulomb_nm, self.coulomb_nm)
        } else {
            -self.coulomb_nm * rate.signum()
        };
        (net + friction) / j
    }
}

/// Both wheels on the stand.
#[derive(Debug, Clone, PartialEq)]
pub struct Stand {
    /// The wheels `[left, right]`.
    pub wheels: [StandWheel; 2],
    /// Each wheel's angle relative to the body, positive forward `[left, right]` [rad].
    pub angle_rad: [f64; 2],
    /// Each wheel's speed [rad/s].
    pub rate_rad_s: [f64; 2],
}

impl Stand {
    /// The plant's wheels at rest at angle 0.
    pub fn new(cfg: &PlantConfig) -> Self {
        let w = StandWheel::from_plant(cfg);
        Self {
            wheels: [w, w],
            angle_rad: [0.0; 2],
            rate_rad_s: [0.0; 2],
        }
    }

    /// Advance one period `period_s` [s] in `substeps` RK4 steps, each wheel under its own
    /// input held over the period.
    pub fn advance(&mut self, period_s: f64, substeps: u32, inputs: &[PlantInput; 2]) {
        let h = period_s / f64::from(substeps.max(1));
        for i in 0..2 {
            let w = &self.wheels[i];
            let u = &inputs[i];
            let (mut a, mut r) = (self.angle_rad[i], self.rate_rad_s[i]);
            for _ in 0..substeps.max(1) {
                let k1 = w.accel(r, u);
                let r2 = r + 0.5 * h * k1;
                let k2 = w.accel(r2, u);
                let r3 = r + 0.5 * h * k2;
                let k3 = w.accel(r3, u);
                let r4 = r + h * k3;
                let k4 = w.accel(r4, u);
                a += h / 6.0 * (r + 2.0 * r2 + 2.0 * r3 + r4);
                r += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            }
            self.angle_rad[i] = a;
            self.rate_rad_s[i] = r;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Friction;

    fn free() -> PlantConfig {
        PlantConfig::default()
    }

    #[test]
    fn a_driven_wheel_follows_the_first_order_closed_form() {
        // J w' = tau - D w: w(t) = (tau/D)(1 - e^{-t D/J}), angle = (tau/D)(t - (J/D)(1 - e^{-t D/J}))
        let mut s = Stand::new(&free());
        let input = PlantInput {
            torque_nm: 0.2,
            emf_damping_nms_per_rad: 0.04,
            ..Default::default()
        };
        let j = s.wheels[0].inertia_kgm2;
        // half of both wheels (paper fit) and half of both reflected rotors (2 x 3e-6 x 30^2)
        assert!((j - 0.5 * (0.00212608 + 2.0 * 3.0e-6 * 900.0)).abs() < 1e-15);
        let idle = PlantInput::default();
        for _ in 0..500 {
            s.advance(0.001, 1, &[input, idle]);
        }
        let (tau, d, t) = (0.2, 0.04, 0.5);
        let e = (-t * d / j).exp();
        let w = tau / d * (1.0 - e);
        let a = tau / d * (t - j / d * (1.0 - e));
        assert!(
            (s.rate_rad_s[0] - w).abs() < 1e-9 * w,
            "{} {w}",
            s.rate_rad_s[0]
        );
        assert!(
            (s.angle_rad[0] - a).abs() < 1e-9 * a,
            "{} {a}",
            s.angle_rad[0]
        );
        // the other wheel did not move
        assert_eq!((s.angle_rad[1], s.rate_rad_s[1]), (0.0, 0.0));
    }

    #[test]
    fn coulomb_friction_holds_a_small_torque_and_slips_above_it() {
        let cfg = PlantConfig {
            friction: Friction {
                joint_coulomb_nm: 0.3, // 0.15 N m per wheel
                ..Friction::default()
            },
            ..PlantConfig::default()
        };
        let mut s = Stand::new(&cfg);
        let small = PlantInput {
            torque_nm: 0.14,
            emf_damping_nms_per_rad: 0.0,
            ..Default::default()
        };
        let big = PlantInput {
            torque_nm: 0.16,
            emf_damping_nms_per_rad: 0.0,
            ..Default::default()
        };
        for _ in 0..1000 {
            s.advance(0.001, 1, &[small, big]);
        }
        assert!(
            s.angle_rad[0].abs() < 1e-6,
            "held wheel moved {}",
            s.angle_rad[0]
        );
        // the slipping wheel accelerates with the excess torque: 0.01 N m / J over 1 s
        let j = s.wheels[1].inertia_kgm2;
        let w = 0.01 / j;
        assert!(
            (s.rate_rad_s[1] - w).abs() < 0.02 * w,
            "{} {w}",
            s.rate_rad_s[1]
        );
    }

    #[test]
    fn braking_stops_a_spinning_wheel() {
        let mut s = Stand::new(&free());
        s.rate_rad_s = [5.0, -5.0];
        let brake = PlantInput {
            torque_nm: 0.0,
            emf_damping_nms_per_rad: 0.04,
            ..Default::default()
        };
        for _ in 0..2000 {
            s.advance(0.001, 1, &[brake, brake]);
        }
        assert!(s.rate_rad_s[0].abs() < 1e-3 && s.rate_rad_s[1].abs() < 1e-3);
        // it travelled w0 J / D before stopping
        let travel = 5.0 * s.wheels[0].inertia_kgm2 / 0.04;
        assert!((s.angle_rad[0] - travel).abs() < 1e-3 * travel);
        assert!((s.angle_rad[1] + travel).abs() < 1e-3 * travel);
    }
}
