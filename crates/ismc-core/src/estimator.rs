//! State estimation from the wheel encoders and the IMU: a complementary
//! filter for the pitch, the gyro for the pitch rate, and the encoders (plus
//! the pitch, since they measure the wheel relative to the body) for the
//! position, differentiated and low-pass filtered for the speed.

use core::f64::consts::PI;

use crate::linalg::{half, minus, signed};
use crate::validate::{finite, non_negative, pitch_offset, positive, unit_sign, InvalidParam};

/// Estimator configuration (SI).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct EstimatorConfig {
    /// Wheel radius [m].
    pub wheel_radius_m: f64,
    /// Gear ratio (motor turns per wheel turn); encoders sit on the motor shaft.
    pub gear_ratio: f64,
    /// Encoder counts per motor revolution (after quadrature decoding).
    pub encoder_counts_per_rev: f64,
    /// Sign applied to each encoder `[left, right]` so that forward travel counts up.
    pub encoder_sign: [f64; 2],
    /// Sign applied to the gyro pitch channel so that it reads `+thetadot`.
    pub gyro_sign: f64,
    /// Gyro pitch-rate bias to subtract [rad/s] (from start-up calibration).
    pub gyro_bias_rad_s: f64,
    /// Complementary-filter time constant [s]: below `1/tau` the
    /// accelerometer angle wins, above it the integrated gyro.
    pub complementary_tau_s: f64,
    /// Cut-off of the first-order low-pass on the differentiated speed [Hz]. Default 10 Hz:
    /// one encoder count a tick is `2 pi r / (N counts) * rate` = 0.26 m/s of raw speed on the
    /// default robot (1920 counts a wheel turn, r = 0.08 m) at 1 kHz, and a first-order filter
    /// passes noise power in proportion to its cut-off, so 10 Hz carries `sqrt(3)` less
    /// quantisation noise into the `k2 xdot` term than 30 Hz. It lags the speed by
    /// `atan(f / 10 Hz)`: under 1 degree at the default LQR's slow closed-loop pair (0.8 rad/s,
    /// the travel mode the speed feedback damps). Every validated figure (the paper's scenarios,
    /// the field host) was measured with it, and the MCU's balance failsafe balances with it
    /// (`firmware-bridge/tests/sil_balance.rs`).
    pub speed_cutoff_hz: f64,
    /// Cut-off of the first-order low-pass on the accelerometer vector, applied before the
    /// pitch is computed from it [Hz]; 0 turns it off. Filtering the vector (not the angle)
    /// keeps zero-mean vibration, such as ISMC chattering, from rectifying into a lean bias
    /// through the nonlinear `atan2`.
    pub accel_cutoff_hz: f64,
    /// Pitch the accelerometer reads when the body is level [rad] (its mounting offset, from
    /// `twmr calibrate`); subtracted from the accelerometer pitch.
    pub accel_pitch_offset_rad: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            wheel_radius_m: 0.08,
            gear_ratio: 30.0,
            encoder_counts_per_rev: 64.0,
            encoder_sign: [1.0, 1.0],
            gyro_sign: 1.0,
            gyro_bias_rad_s: 0.0,
            complementary_tau_s: 0.5,
            speed_cutoff_hz: 10.0,
            accel_cutoff_hz: 5.0,
            accel_pitch_offset_rad: 0.0,
        }
    }
}

impl EstimatorConfig {
    /// Check the ranges; the error names the field and what is allowed.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        positive("wheel_radius_m", self.wheel_radius_m)?;
        positive("gear_ratio", self.gear_ratio)?;
        positive("encoder_counts_per_rev", self.encoder_counts_per_rev)?;
        unit_sign("encoder_sign[0]", self.encoder_sign[0])?;
        unit_sign("encoder_sign[1]", self.encoder_sign[1])?;
        unit_sign("gyro_sign", self.gyro_sign)?;
        finite("gyro_bias_rad_s", self.gyro_bias_rad_s)?;
        positive("complementary_tau_s", self.complementary_tau_s)?;
        positive("speed_cutoff_hz", self.speed_cutoff_hz)?;
        non_negative("accel_cutoff_hz", self.accel_cutoff_hz)?;
        pitch_offset("accel_pitch_offset_rad", self.accel_pitch_offset_rad)
    }
}

/// One tick of raw sensor data as the MCU reports it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorSample {
    /// Encoder counts `[left, right]` (cumulative, wrapping i32).
    pub encoder_counts: [i32; 2],
    /// Gyro `[x, y, z]` [rad/s]; `y` is the pitch axis.
    pub gyro_rad_s: [f64; 3],
    /// Accelerometer `[x, y, z]` [m/s^2], body frame: `x` forward, `z` up the body.
    pub accel_mps2: [f64; 3],
    /// Battery voltage [V].
    pub battery_v: f64,
}

/// The estimated state and the wheel speeds used for back-EMF.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Estimate {
    /// `[x, xdot, theta, thetadot]` [m, m/s, rad, rad/s].
    pub state: [f64; 4],
    /// Each wheel's speed relative to the body `[left, right]` [rad/s].
    pub wheel_speed_rad_s: [f64; 2],
}

/// Complementary-filter estimator. No allocation.
#[derive(Debug, Clone)]
pub struct Estimator {
    cfg: EstimatorConfig,
    period_s: f64,
    alpha: f64,
    /// `1 - alpha`, once (the MCU pays a soft-float subtraction for it every tick otherwise).
    one_minus_alpha: f64,
    beta: f64,
    beta_accel: f64,
    accel: [f64; 3],
    counts_to_rad: f64,
    initialised: bool,
    theta: f64,
    speed: f64,
    last_x: f64,
    last_wheel: [f64; 2],
    wheel_speed: [f64; 2],
    origin: [i32; 2],
    x_origin: f64,
}

impl Estimator {
    /// An estimator for loop period `period_s` [s].
    pub fn new(cfg: EstimatorConfig, period_s: f64) -> Self {
        let tau = cfg.complementary_tau_s;
        let alpha = tau / (tau + period_s);
        Self {
            alpha,
            one_minus_alpha: 1.0 - alpha,
            beta: 1.0 - libm::exp(-2.0 * PI * cfg.speed_cutoff_hz * period_s),
            beta_accel: if cfg.accel_cutoff_hz > 0.0 {
                1.0 - libm::exp(-2.0 * PI * cfg.accel_cutoff_hz * period_s)
            } else {
                1.0
            },
            accel: [0.0; 3],
            counts_to_rad: 2.0 * PI / (cfg.encoder_counts_per_rev * cfg.gear_ratio),
            cfg,
            period_s,
            initialised: false,
            theta: 0.0,
            speed: 0.0,
            last_x: 0.0,
            last_wheel: [0.0; 2],
            wheel_speed: [0.0; 2],
            origin: [0; 2],
            x_origin: 0.0,
        }
    }

    /// Start again: the next sample sets the position origin and the pitch.
    pub fn reset(&mut self) {
        self.initialised = false;
    }

    /// Each wheel's angle relative to the body at the last update `[left, right]` [rad], from
    /// the origin the first sample set, with the encoder signs applied.
    #[inline]
    pub fn wheel_angles_rad(&self) -> [f64; 2] {
        self.last_wheel
    }

    /// Set the gyro bias [rad/s], e.g. after [`GyroCalibrator`] has finished.
    pub fn set_gyro_bias(&mut self, bias_rad_s: f64) {
        self.cfg.gyro_bias_rad_s = bias_rad_s;
    }

    /// Pitch from the accelerometer alone [rad], before the mounting offset
    /// [`EstimatorConfig::accel_pitch_offset_rad`] is subtracted.
    pub fn accel_pitch(accel: &[f64; 3]) -> f64 {
        libm::atan2(-accel[0], accel[2])
    }

    /// Update with one sample; returns the estimate.
    pub fn update(&mut self, s: &SensorSample) -> Estimate {
        // `signed`, `half` and `minus` are `gyro_sign * v`, `encoder_sign * v`, `0.5 * v` and
        // `v - offset` bit for bit, without the soft-float operations an MCU pays for where
        // the sign is 1 or -1 or the offset 0 (benches/README.md, PIL benchmark)
        let rate = signed(self.cfg.gyro_sign, s.gyro_rad_s[1]) - self.cfg.gyro_bias_rad_s;
        if self.initialised {
            for i in 0..3 {
                self.accel[i] += self.beta_accel * (s.accel_mps2[i] - self.accel[i]);
            }
        } else {
            self.accel = s.accel_mps2;
        }
        let th_acc = minus(
            Self::accel_pitch(&self.accel),
            self.cfg.accel_pitch_offset_rad,
        );
        if !self.initialised {
            self.origin = s.encoder_counts;
        }
        let mut wheel = [0.0; 2];
        for (i, w) in wheel.iter_mut().enumerate() {
            let d = s.encoder_counts[i].wrapping_sub(self.origin[i]);
            *w = signed(self.cfg.encoder_sign[i], d as f64) * self.counts_to_rad;
        }
        if !self.initialised {
            self.theta = th_acc;
            self.speed = 0.0;
            self.wheel_speed = [0.0; 2];
            // the position origin is where the wheel stands at the first sample, whatever the lean
            self.x_origin = self.cfg.wheel_radius_m * th_acc;
        } else {
            self.theta =
                self.alpha * (self.theta + self.period_s * rate) + self.one_minus_alpha * th_acc;
        }
        let x = self.cfg.wheel_radius_m * (half(wheel[0] + wheel[1]) + self.theta) - self.x_origin;
        if self.initialised {
            let raw = (x - self.last_x) / self.period_s;
            self.speed += self.beta * (raw - self.speed);
            for i in 0..2 {
                let raw = (wheel[i] - self.last_wheel[i]) / self.period_s;
                self.wheel_speed[i] += self.beta * (raw - self.wheel_speed[i]);
            }
        }
        self.initialised = true;
        self.last_x = x;
        self.last_wheel = wheel;
        Estimate {
            state: [x, self.speed, self.theta, rate],
            wheel_speed_rad_s: self.wheel_speed,
        }
    }
}

/// Averages the gyro pitch channel while the robot is held still.
#[derive(Debug, Clone, Default)]
pub struct GyroCalibrator {
    sum: f64,
    n: u32,
}

impl GyroCalibrator {
    /// Add one still sample [rad/s] (already multiplied by the gyro sign).
    pub fn add(&mut self, pitch_rate_rad_s: f64) {
        self.sum += pitch_rate_rad_s;
        self.n += 1;
    }
    /// Samples so far.
    pub fn count(&self) -> u32 {
        self.n
    }
    /// Mean bias [rad/s], or `None` before any sample.
    pub fn bias(&self) -> Option<f64> {
        if self.n == 0 {
            None
        } else {
            Some(self.sum / self.n as f64)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn static_tilt_from_accelerometer() {
        let mut e = Estimator::new(EstimatorConfig::default(), 0.001);
        let th: f64 = 0.1;
        let g = 9.81;
        let s = SensorSample {
            accel_mps2: [-g * th.sin(), 0.0, g * th.cos()],
            ..Default::default()
        };
        let est = e.update(&s);
        assert!((est.state[2] - th).abs() < 1e-12);
        // the origin is where the robot starts, whatever its lean
        assert_eq!(est.state[0], 0.0);
        // leaning further with the wheel fixed relative to the body rolls the wheel by r dtheta
        let th2: f64 = 0.12;
        let mut e = Estimator::new(
            EstimatorConfig {
                complementary_tau_s: 1e-9,
                accel_cutoff_hz: 0.0,
                ..EstimatorConfig::default()
            },
            0.001,
        );
        e.update(&s);
        let est = e.update(&SensorSample {
            accel_mps2: [-g * th2.sin(), 0.0, g * th2.cos()],
            ..Default::default()
        });
        assert!((est.state[0] - 0.08 * (th2 - th)).abs() < 1e-7);
    }

    #[test]
    fn encoder_counts_to_position() {
        let cfg = EstimatorConfig::default();
        let mut e = Estimator::new(cfg, 0.001);
        let up = SensorSample {
            accel_mps2: [0.0, 0.0, 9.81],
            ..Default::default()
        };
        e.update(&up);
        // one full wheel turn
        let n = (cfg.encoder_counts_per_rev * cfg.gear_ratio) as i32;
        let est = e.update(&SensorSample {
            encoder_counts: [n, n],
            ..up
        });
        assert!((est.state[0] - 2.0 * PI * 0.08).abs() < 1e-12);
    }

    #[test]
    fn vibration_does_not_rectify_into_a_lean_bias() {
        // a body at rest at 0.15 rad, shaken at 500 Hz by +-3 m/s^2 along a world direction
        // 45 degrees from the vertical: the angle of the specific force swings asymmetrically
        let th: f64 = 0.15;
        let g = 9.81;
        let run = |cutoff: f64| {
            let cfg = EstimatorConfig {
                accel_cutoff_hz: cutoff,
                ..EstimatorConfig::default()
            };
            let mut e = Estimator::new(cfg, 0.001);
            let mut last = 0.0;
            for k in 0..20_000 {
                let a = if k % 2 == 0 { 3.0 } else { -3.0 } * core::f64::consts::FRAC_1_SQRT_2;
                let (ax, az) = (a, g + a);
                let est = e.update(&SensorSample {
                    accel_mps2: [
                        ax * th.cos() - az * th.sin(),
                        0.0,
                        ax * th.sin() + az * th.cos(),
                    ],
                    ..Default::default()
                });
                last = est.state[2];
            }
            last - th
        };
        assert!(
            run(0.0).abs() > 5e-3,
            "the unfiltered estimate should show the bias"
        );
        assert!(run(5.0).abs() < 2e-4, "bias {}", run(5.0));
    }

    #[test]
    fn accel_pitch_offset_is_subtracted() {
        // an IMU mounted pitched by `off` on a body leaning `th` reads gravity at `th + off`
        let (th, off, g): (f64, f64, f64) = (0.05, 0.03, 9.81);
        let cfg = EstimatorConfig {
            accel_pitch_offset_rad: off,
            ..EstimatorConfig::default()
        };
        let mut e = Estimator::new(cfg, 0.001);
        let s = SensorSample {
            accel_mps2: [-g * (th + off).sin(), 0.0, g * (th + off).cos()],
            ..Default::default()
        };
        let est = e.update(&s);
        assert!((est.state[2] - th).abs() < 1e-12, "{}", est.state[2]);
        // held there, the filtered estimate stays at the body's lean, not the IMU's
        let mut last = est;
        for _ in 0..2000 {
            last = e.update(&s);
        }
        assert!((last.state[2] - th).abs() < 1e-9, "{}", last.state[2]);
        // without the offset the same readings give the IMU's pitch
        let mut e0 = Estimator::new(EstimatorConfig::default(), 0.001);
        assert!((e0.update(&s).state[2] - (th + off)).abs() < 1e-12);
    }

    #[test]
    fn calibrator_mean() {
        let mut c = GyroCalibrator::default();
        assert!(c.bias().is_none());
        c.add(0.01);
        c.add(0.03);
        assert!((c.bias().unwrap() - 0.02).abs() < 1e-15);
    }
}
