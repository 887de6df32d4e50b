//! The hardware the firmware needs, as one trait ([`Board`]), and [`HalBoard`], which builds a
//! board from embedded-hal drivers.

use crate::imu::{Imu, ImuReading};
use crate::motor::{Motor, MotorOutput};

/// A wheel encoder read through a hardware or PIO quadrature counter.
pub trait QuadratureCounter {
    /// Cumulative count (wrapping `i32`). Forward sign is fixed by
    /// `EstimatorConfig::encoder_sign`.
    fn count(&mut self) -> i32;
}

/// Battery voltage measurement (ADC behind a divider).
pub trait BatteryMonitor {
    /// Battery voltage [V]; return 0 if not measured.
    fn volts(&mut self) -> f32;
}

/// Everything [`crate::Firmware`] touches, sampled once per tick in this order:
/// [`Board::encoders`], [`Board::imu`], [`Board::battery_volts`]; then [`Board::drive`] once.
///
/// The IMU reading must be in **body axes**: x forward, y the pitch axis (positive pitch rate
/// = leaning further forward, after `EstimatorConfig::gyro_sign`), z up the body.
/// A simulated robot implements this trait directly.
pub trait Board {
    /// Encoder counts `[left, right]`.
    fn encoders(&mut self) -> [i32; 2];
    /// One IMU sample in body axes, `None` on a read error.
    fn imu(&mut self) -> Option<ImuReading>;
    /// Battery voltage [V] (0 = not measured).
    fn battery_volts(&mut self) -> f32;
    /// Apply the motor outputs `[left, right]`. Returns `false` on a hardware error.
    fn drive(&mut self, left: MotorOutput, right: MotorOutput) -> bool;
}

/// Maps sensor axes to body axes: body axis `i` = `sign[i] * sensor[index[i]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisMap {
    /// Sensor axis for each body axis.
    pub index: [usize; 3],
    /// Sign for each body axis (+1 or -1).
    pub sign: [f32; 3],
}

impl Default for AxisMap {
    /// Identity: sensor x forward, y pitch axis, z up.
    fn default() -> Self {
        Self {
            index: [0, 1, 2],
            sign: [1.0; 3],
        }
    }
}

impl AxisMap {
    /// Apply the map to one vector. Indices above 2 read 0.
    pub fn apply(&self, v: &[f32; 3]) -> [f32; 3] {
        let mut o = [0.0; 3];
        for (i, out) in o.iter_mut().enumerate() {
            *out = self.sign[i] * v.get(self.index[i]).copied().unwrap_or(0.0);
        }
        o
    }
}

/// A [`Board`] made of two [`Motor`]s, two [`QuadratureCounter`]s, an [`Imu`] and a
/// [`BatteryMonitor`].
#[derive(Debug)]
pub struct HalBoard<ML, MR, EL, ER, I, B> {
    /// Left motor channel.
    pub motor_left: ML,
    /// Right motor channel.
    pub motor_right: MR,
    /// Left encoder.
    pub enc_left: EL,
    /// Right encoder.
    pub enc_right: ER,
    /// IMU.
    pub imu: I,
    /// Battery monitor.
    pub battery: B,
    /// Sensor-to-body axis map applied to both IMU vectors.
    pub axes: AxisMap,
}

impl<ML, MR, EL, ER, I, B> Board for HalBoard<ML, MR, EL, ER, I, B>
where
    ML: Motor,
    MR: Motor,
    EL: QuadratureCounter,
    ER: QuadratureCounter,
    I: Imu,
    B: BatteryMonitor,
{
    fn encoders(&mut self) -> [i32; 2] {
        [self.enc_left.count(), self.enc_right.count()]
    }

    fn imu(&mut self) -> Option<ImuReading> {
        self.imu.sample().map(|r| ImuReading {
            gyro_rad_s: self.axes.apply(&r.gyro_rad_s),
            accel_mps2: self.axes.apply(&r.accel_mps2),
        })
    }

    fn battery_volts(&mut self) -> f32 {
        self.battery.volts()
    }

    fn drive(&mut self, left: MotorOutput, right: MotorOutput) -> bool {
        let a = self.motor_left.apply(left);
        let b = self.motor_right.apply(right);
        a && b
    }
}
