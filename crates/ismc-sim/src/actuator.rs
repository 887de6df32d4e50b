//! The H-bridge, battery and DC gear-motors between a duty command and the
//! wheel torque. The torque is affine in the motor speed (back-EMF), which the
//! plant resolves inside each RK4 stage through [`PlantInput`].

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
    /// |duty| below which the motor gives no torque (driver and static friction).
    pub deadband_duty: f64,
    /// Battery voltage [V].
    pub battery_v: f64,
    /// Timer counts at full duty (the duty is quantised to these).
    pub pwm_resolution_counts: u32,
}

impl DcMotorModel {
    /// Torque constant of one channel at the wheel per volt [N m / V].
    fn nm_per_volt(&self) -> f64 {
        let m = &self.motor;
        m.gear_ratio * m.gear_efficiency * m.torque_constant_nm_per_a / m.resistance_ohm
    }

    /// The plant input for both channels over one tick.
    pub fn input(&self, wheels: [WheelDrive; 2]) -> PlantInput {
        let m = &self.motor;
        let k = self.nm_per_volt();
        let damping_one = k * m.back_emf_v_s_per_rad * m.gear_ratio;
        let top = self.pwm_resolution_counts.max(1) as f64;
        let mut out = PlantInput::default();
        for w in wheels {
            match w {
                WheelDrive::Coast => {}
                WheelDrive::Brake => out.emf_damping_nms_per_rad += damping_one,
                WheelDrive::Duty(d) => {
                    let d = if d.is_finite() {
                        d.clamp(-1.0, 1.0)
                    } else {
                        0.0
                    };
                    let d = (d * top).round() / top;
                    let eff = if d.abs() > self.deadband_duty {
                        d.signum() * (d.abs() - self.deadband_duty)
                    } else {
                        0.0
                    };
                    out.torque_nm += k * eff * self.battery_v;
                    out.emf_damping_nms_per_rad += damping_one;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> DcMotorModel {
        DcMotorModel {
            motor: MotorParams::default(),
            deadband_duty: 0.0,
            battery_v: 12.0,
            pwm_resolution_counts: 1000,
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
}
