//! The H-bridge, battery and DC gear-motors between a duty command and the
//! wheel torque. The torque is affine in the motor speed (back-EMF), which the
//! plant resolves inside each RK4 stage through [`PlantInput`].

use crate::config::{Actuator, Scenario};
use crate::plant::PlantInput;
use ismc_core::MotorParams;

/// What one H-bridge channel does over a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WheelDrive {
    /// Both low-side switches open: no torque, no back-EMF current.
    Coast,
    /// Motor terminals shorted: no drive, back-EMF braking.
    Brake,
    /// PWM at this duty in [-1, 1] (sign = direction).
    Duty(f64),
}

/// The true drive electronics and motors, one per wheel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DcMotorModel {
    /// Motor parameters.
    pub motor: MotorParams,
    /// |duty| at or below which the motor gives no torque (driver and static friction);
    /// above it the effective duty is `|duty| - deadband_duty`.
    pub deadband_duty: f64,
    /// Battery voltage [V].
    pub battery_v: f64,
    /// Timer counts at full duty (the duty is quantised to these).
    pub pwm_resolution_counts: u32,
    /// Channels wired backwards `[left, right]`: a positive duty turns that wheel backwards.
    pub reversed: [bool; 2],
    /// Each motor's constant (`K_t` and `K_e` together, the same constant in SI units) as a
    /// multiple of `motor`'s `[left, right]`: torque per volt scales with it, back-EMF
    /// damping with its square.
    pub constant_scale: [f64; 2],
}

impl DcMotorModel {
    /// The true motors of a scenario, when its actuator is modelled (`None` for the ideal
    /// torque actuator).
    pub fn for_scenario(sc: &Scenario) -> Option<Self> {
        match sc.actuator {
            Actuator::IdealTorque => None,
            Actuator::DcMotor {
                motor,
                deadband_duty,
                battery_v,
                pwm_resolution_counts,
            } => Some(Self {
                motor,
                deadband_duty,
                battery_v,
                pwm_resolution_counts,
                reversed: sc.plant.motor_reversed,
                constant_scale: sc.plant.motor_constant_scale,
            }),
        }
    }

    /// Torque constant of one channel at the wheel per volt [N m / V].
    fn nm_per_volt(&self) -> f64 {
        let m = &self.motor;
        m.gear_ratio * m.gear_efficiency * m.torque_constant_nm_per_a / m.resistance_ohm
    }

    /// Back-EMF damping of one channel at the wheel while it is driven or braked
    /// [N m s/rad].
    pub fn damping_one_nms_per_rad(&self) -> f64 {
        self.nm_per_volt() * self.motor.back_emf_v_s_per_rad * self.motor.gear_ratio
    }

    /// What one channel (`0` left, `1` right) gives its wheel over a tick: torque at zero
    /// speed, positive forward, and back-EMF damping.
    pub fn channel(&self, wheel: usize, drive: WheelDrive) -> PlantInput {
        let mut out = PlantInput::default();
        let k = self.constant_scale.get(wheel).copied().unwrap_or(1.0);
        match drive {
            WheelDrive::Coast => {}
            WheelDrive::Brake => {
                out.emf_damping_nms_per_rad = self.damping_one_nms_per_rad() * k * k;
            }
            WheelDrive::Duty(d) => {
                let top = self.pwm_resolution_counts.max(1) as f64;
                let d = if d.is_finite() {
                    d.clamp(-1.0, 1.0)
                } else {
                    0.0
                };
                let d = (d * top).round() / top;
                let d = if self.reversed.get(wheel).copied().unwrap_or(false) {
                    -d
                } else {
                    d
                };
                let eff = if d.abs() > self.deadband_duty {
                    d.signum() * (d.abs() - self.deadband_duty)
                } else {
                    0.0
                };
                out.torque_nm = self.nm_per_volt() * k * eff * self.battery_v;
                out.emf_damping_nms_per_rad = self.damping_one_nms_per_rad() * k * k;
            }
        }
        out
    }

    /// Both channels over one tick, one input per wheel.
    pub fn wheel_inputs(&self, wheels: [WheelDrive; 2]) -> [PlantInput; 2] {
        [self.channel(0, wheels[0]), self.channel(1, wheels[1])]
    }

    /// The plant input for both channels over one tick: the sums (the common mode, which
    /// drives equations (1), (2)) and the right-minus-left differences (the yaw).
    pub fn input(&self, wheels: [WheelDrive; 2]) -> PlantInput {
        let mut out = PlantInput::default();
        let [l, r] = self.wheel_inputs(wheels);
        for w in [l, r] {
            out.torque_nm += w.torque_nm;
            out.emf_damping_nms_per_rad += w.emf_damping_nms_per_rad;
        }
        out.yaw_torque_nm = r.torque_nm - l.torque_nm;
        out.emf_damping_diff_nms_per_rad = r.emf_damping_nms_per_rad - l.emf_damping_nms_per_rad;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> DcMotorModel {
        DcMotorModel {
            // the datasheet motor, unrounded: the tests check its datasheet figures
            motor: MotorParams::from_datasheet(12.0, 5.5, 1.37, 330.0, 30.0),
            deadband_duty: 0.0,
            battery_v: 12.0,
            pwm_resolution_counts: 1000,
            reversed: [false; 2],
            constant_scale: [1.0; 2],
        }
    }

    #[test]
    fn full_duty_gives_stall_torque_at_zero_speed() {
        // datasheet stall torque 1.37 N m per wheel at 12 V
        let i = model().input([WheelDrive::Duty(1.0), WheelDrive::Duty(1.0)]);
        assert!((i.torque_nm - 2.0 * 1.37).abs() < 1e-9);
    }

    #[test]
    fn free_speed_balances_the_back_emf() {
        let m = model();
        let i = m.input([WheelDrive::Duty(1.0), WheelDrive::Coast]);
        let free = 330.0 * core::f64::consts::PI / 30.0; // 330 rpm at the wheel
        assert!((i.torque_nm - i.emf_damping_nms_per_rad * free).abs() < 1e-9);
    }

    #[test]
    fn coast_and_brake() {
        let m = model();
        let c = m.input([WheelDrive::Coast, WheelDrive::Coast]);
        assert_eq!(c, PlantInput::default());
        let b = m.input([WheelDrive::Brake, WheelDrive::Brake]);
        assert_eq!(b.torque_nm, 0.0);
        assert!(b.emf_damping_nms_per_rad > 0.0);
    }

    #[test]
    fn deadband_gives_no_torque_below_and_the_excess_above() {
        let m = DcMotorModel {
            deadband_duty: 0.08,
            ..model()
        };
        // stall torque per wheel at full effective duty, 12 V: 1.37 N m (datasheet)
        for d in [0.0, 0.05, 0.08, -0.08] {
            let i = m.channel(0, WheelDrive::Duty(d));
            assert_eq!(i.torque_nm, 0.0, "duty {d}");
            // the driver still switches: the winding is in circuit, so back-EMF damps
            assert!(i.emf_damping_nms_per_rad > 0.0);
        }
        let i = m.channel(1, WheelDrive::Duty(0.3));
        assert!((i.torque_nm - 1.37 * (0.3 - 0.08)).abs() < 1e-9);
        let i = m.channel(1, WheelDrive::Duty(-0.3));
        assert!((i.torque_nm + 1.37 * (0.3 - 0.08)).abs() < 1e-9);
    }

    #[test]
    fn a_reversed_channel_drives_its_wheel_backwards() {
        let m = DcMotorModel {
            reversed: [false, true],
            ..model()
        };
        let [l, r] = m.wheel_inputs([WheelDrive::Duty(0.5), WheelDrive::Duty(0.5)]);
        assert!((l.torque_nm - 0.5 * 1.37).abs() < 1e-9);
        assert!((r.torque_nm + 0.5 * 1.37).abs() < 1e-9);
        assert_eq!(l.emf_damping_nms_per_rad, r.emf_damping_nms_per_rad);
        // on the lumped plant the two cancel, and turn the robot
        let both = m.input([WheelDrive::Duty(0.5), WheelDrive::Duty(0.5)]);
        assert!(both.torque_nm.abs() < 1e-12);
        assert!((both.yaw_torque_nm + 2.0 * 0.5 * 1.37).abs() < 1e-9);
        assert_eq!(
            both.emf_damping_nms_per_rad,
            2.0 * l.emf_damping_nms_per_rad
        );
    }
}
