//! Sensor models: quadrature encoders on the motor shafts, an IMU (gyro with
//! bias and noise, accelerometer that sees gravity and the motion) at a
//! height on the body, and a battery monitor.

use crate::actuator::DcMotorModel;
use crate::config::{Scenario, Sensors};
use crate::plant::{Plant, PlantInput, N_STATES, PSI_DOT};
use crate::rng::Rng;
use ismc_core::SensorSample;

/// Parameters of the modelled sensors.
#[derive(Debug, Clone, Copy)]
pub struct SensorModel {
    /// Encoder counts per motor revolution.
    pub counts_per_rev: f64,
    /// Gear ratio between motor (encoder) and wheel.
    pub gear_ratio: f64,
    /// Gyro pitch bias [rad/s].
    pub gyro_bias_rad_s: f64,
    /// Gyro vertical (yaw) bias [rad/s].
    pub gyro_z_bias_rad_s: f64,
    /// Gyro noise standard deviation [rad/s].
    pub gyro_noise_rad_s: f64,
    /// Accelerometer noise standard deviation [m/s^2].
    pub accel_noise_mps2: f64,
    /// IMU height above the axle [m].
    pub imu_height_m: f64,
    /// Battery measurement noise [V].
    pub battery_noise_v: f64,
    /// Wheel radius of the true robot [m].
    pub wheel_radius_m: f64,
    /// Ground slope [rad].
    pub slope_rad: f64,
    /// Gravity [m/s^2].
    pub gravity_mps2: f64,
    /// Encoders wired backwards `[left, right]` (they count down for forward travel).
    pub encoder_reversed: [bool; 2],
    /// The gyro's pitch channel reads reversed (`PlantConfig::gyro_pitch_reversed`).
    pub gyro_pitch_reversed: bool,
    /// Pitch of the IMU's mounting on the body [rad]: the accelerometer reads the lean plus
    /// this.
    pub accel_pitch_offset_rad: f64,
}

impl SensorModel {
    /// The sensors of a scenario, when they are modelled (`None` for ideal sensors). The
    /// encoders' gear ratio is the true motors' (the estimator's with an ideal actuator).
    pub fn for_scenario(sc: &Scenario) -> Option<Self> {
        match sc.sensors {
            Sensors::Ideal => None,
            Sensors::Modelled {
                encoder_counts_per_rev,
                gyro_bias_rad_s,
                gyro_z_bias_rad_s,
                gyro_noise_rad_s,
                accel_noise_mps2,
                imu_height_m,
                battery_noise_v,
                accel_pitch_offset_rad,
                ..
            } => Some(Self {
                counts_per_rev: encoder_counts_per_rev,
                gear_ratio: DcMotorModel::for_scenario(sc)
                    .map_or(sc.estimator.gear_ratio, |m| m.motor.gear_ratio),
                gyro_bias_rad_s,
                gyro_z_bias_rad_s,
                gyro_noise_rad_s,
                accel_noise_mps2,
                imu_height_m,
                battery_noise_v,
                wheel_radius_m: sc.plant.params.wheel_radius_m,
                slope_rad: sc.plant.slope_rad,
                gravity_mps2: sc.plant.params.gravity_mps2,
                encoder_reversed: sc.plant.encoder_reversed,
                gyro_pitch_reversed: sc.plant.gyro_pitch_reversed,
                accel_pitch_offset_rad,
            }),
        }
    }

    /// Encoder counts for a motor-side wheel angle relative to the body [rad].
    pub fn counts(&self, motor_side_wheel_angle_rad: f64) -> i32 {
        let turns = motor_side_wheel_angle_rad * self.gear_ratio / (2.0 * core::f64::consts::PI);
        (turns * self.counts_per_rev).floor() as i32
    }

    /// Specific force in body axes `[forward, up-the-body]` [m/s^2] for the
    /// state `s` and accelerations `xdd`, `thdd`.
    pub fn specific_force(&self, s: &[f64; N_STATES], xdd: f64, thdd: f64) -> [f64; 2] {
        let (th, thd) = (s[2], s[3]);
        let h = self.imu_height_m;
        let (sp, cp) = self.slope_rad.sin_cos();
        let (st, ct) = th.sin_cos();
        let ax = xdd * cp + h * (thdd * ct - thd * thd * st);
        let az = xdd * sp + h * (-thdd * st - thd * thd * ct) + self.gravity_mps2;
        [ax * ct - az * st, ax * st + az * ct]
    }

    /// Encoder counts `[left, right]` for each wheel's motor-side angle relative to the body
    /// [rad], with the wiring of [`SensorModel::encoder_reversed`].
    pub fn encoder_counts(&self, wheel_rad: [f64; 2]) -> [i32; 2] {
        let mut out = [0; 2];
        for (i, c) in out.iter_mut().enumerate() {
            let a = if self.encoder_reversed[i] {
                -wheel_rad[i]
            } else {
                wheel_rad[i]
            };
            *c = self.counts(a);
        }
        out
    }

    /// The specific force `[forward, up]` in the accelerometer's axes, which are pitched by
    /// [`SensorModel::accel_pitch_offset_rad`] from the body's [m/s^2].
    pub fn mounted(&self, f: [f64; 2]) -> [f64; 2] {
        let d = self.accel_pitch_offset_rad;
        if d == 0.0 {
            return f;
        }
        let (sd, cd) = d.sin_cos();
        [f[0] * cd - f[1] * sd, f[0] * sd + f[1] * cd]
    }

    /// Sample every sensor at time `t` with the plant under `input`.
    /// `held_still` models the robot held at its pose during calibration.
    pub fn sample(
        &self,
        rng: &mut Rng,
        plant: &Plant,
        t: f64,
        input: &PlantInput,
        battery_v: f64,
        held_still: bool,
    ) -> SensorSample {
        self.sample_wheels(
            rng,
            plant,
            t,
            input,
            battery_v,
            held_still,
            plant.wheel_angles_rad(),
        )
    }

    /// [`SensorModel::sample`] with each wheel's motor-side angle relative to the body given
    /// `[left, right]` [rad] (the wheels of a robot on a stand turn on their own).
    #[allow(clippy::too_many_arguments)]
    pub fn sample_wheels(
        &self,
        rng: &mut Rng,
        plant: &Plant,
        t: f64,
        input: &PlantInput,
        battery_v: f64,
        held_still: bool,
        wheel_rad: [f64; 2],
    ) -> SensorSample {
        let s = plant.state;
        let (xdd, thdd, thd) = if held_still {
            (0.0, 0.0, 0.0)
        } else {
            let d = plant.rhs(t, &s, input);
            (d[1], d[3], s[3])
        };
        let mut still = s;
        if held_still {
            still[1] = 0.0;
            still[3] = 0.0;
        }
        let f = self.mounted(self.specific_force(&still, xdd, thdd));
        let encoder_counts = self.encoder_counts(wheel_rad);
        let mut gyro_y = thd + self.gyro_bias_rad_s + self.gyro_noise_rad_s * rng.normal();
        if self.gyro_pitch_reversed {
            gyro_y = -gyro_y;
        }
        let mut gyro_x = self.gyro_noise_rad_s * rng.normal();
        let mut gyro_z = self.gyro_noise_rad_s * rng.normal();
        let ax = f[0] + self.accel_noise_mps2 * rng.normal();
        let mut ay = self.accel_noise_mps2 * rng.normal();
        let az = f[1] + self.accel_noise_mps2 * rng.normal();
        // the yaw rate seen by the body's axes (pitched by theta): z reads psid cos(theta),
        // x reads -psid sin(theta); the lateral accelerometer the axle's centripetal
        // acceleration xdot psid (docs/ALGORITHMS.md section 4.2). Nothing is added at zero
        // yaw rate and bias, so a planar run reads bit for bit what it read before.
        let psid = if held_still { 0.0 } else { plant.yaw[PSI_DOT] };
        if psid != 0.0 {
            let (st, ct) = s[2].sin_cos();
            gyro_z += psid * ct;
            gyro_x -= psid * st;
            ay += s[1] * psid;
        }
        if self.gyro_z_bias_rad_s != 0.0 {
            gyro_z += self.gyro_z_bias_rad_s;
        }
        SensorSample {
            encoder_counts,
            gyro_rad_s: [gyro_x, gyro_y, gyro_z],
            accel_mps2: [ax, ay, az],
            battery_v: battery_v + self.battery_noise_v * rng.normal(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> SensorModel {
        SensorModel {
            counts_per_rev: 64.0,
            gear_ratio: 30.0,
            gyro_bias_rad_s: 0.0,
            gyro_z_bias_rad_s: 0.0,
            gyro_noise_rad_s: 0.0,
            accel_noise_mps2: 0.0,
            imu_height_m: 0.1,
            battery_noise_v: 0.0,
            wheel_radius_m: 0.08,
            slope_rad: 0.0,
            gravity_mps2: 9.81,
            encoder_reversed: [false; 2],
            gyro_pitch_reversed: false,
            accel_pitch_offset_rad: 0.0,
        }
    }

    #[test]
    fn accelerometer_at_rest_sees_tilted_gravity() {
        let m = model();
        let th: f64 = 0.2;
        let f = m.specific_force(&[0.0, 0.0, th, 0.0, 0.0, 0.0], 0.0, 0.0);
        assert!((f[0] - -9.81 * th.sin()).abs() < 1e-12);
        assert!((f[1] - 9.81 * th.cos()).abs() < 1e-12);
    }

    #[test]
    fn accelerometer_upright_sees_forward_acceleration() {
        let m = model();
        let f = m.specific_force(&[0.0; N_STATES], 2.0, 0.0);
        assert!((f[0] - 2.0).abs() < 1e-12 && (f[1] - 9.81).abs() < 1e-12);
    }

    #[test]
    fn encoder_quantisation() {
        let m = model();
        // one count = 2 pi / (64 * 30) rad at the wheel
        let one = 2.0 * core::f64::consts::PI / (64.0 * 30.0);
        assert_eq!(m.counts(0.5 * one), 0);
        assert_eq!(m.counts(1.5 * one), 1);
        assert_eq!(m.counts(-0.5 * one), -1);
    }

    #[test]
    fn a_reversed_encoder_counts_down_for_forward_travel() {
        let m = SensorModel {
            encoder_reversed: [false, true],
            ..model()
        };
        let one = 2.0 * core::f64::consts::PI / (64.0 * 30.0);
        // 10.5 counts forward: the straight encoder reads 10, the reversed one floor(-10.5)
        assert_eq!(m.encoder_counts([10.5 * one, 10.5 * one]), [10, -11]);
        assert_eq!(m.encoder_counts([-3.5 * one, 2.5 * one]), [-4, -3]);
    }

    #[test]
    fn a_pitched_mounting_adds_to_the_accelerometer_pitch() {
        let (th, off, g): (f64, f64, f64) = (0.1, -0.04, 9.81);
        let m = SensorModel {
            accel_pitch_offset_rad: off,
            ..model()
        };
        let f = m.mounted(m.specific_force(&[0.0, 0.0, th, 0.0, 0.0, 0.0], 0.0, 0.0));
        let pitch = (-f[0]).atan2(f[1]);
        assert!((pitch - (th + off)).abs() < 1e-12, "{pitch}");
        assert!((f[0].hypot(f[1]) - g).abs() < 1e-12);
        // a level mounting changes nothing, bit for bit
        let f0 = model().specific_force(&[0.0, 0.0, th, 0.0, 0.0, 0.0], 0.3, 0.2);
        assert_eq!(model().mounted(f0), f0);
    }
}
