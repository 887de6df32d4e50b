//! InvenSense MPU-6050 over I2C: wake, set ranges and filter, burst-read the measurements.

use embedded_hal::i2c::I2c;

/// One IMU sample in SI units, in the sensor's own axes (see [`crate::AxisMap`] for the body).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuReading {
    /// Angular rate about x, y, z [rad/s].
    pub gyro_rad_s: [f32; 3],
    /// Specific force along x, y, z [m/s^2] (reads +g on the axis pointing up at rest).
    pub accel_mps2: [f32; 3],
}

impl ImuReading {
    /// True when all six values are finite.
    pub fn is_finite(&self) -> bool {
        self.gyro_rad_s
            .iter()
            .chain(self.accel_mps2.iter())
            .all(|v| v.is_finite())
    }
}

/// Anything that yields IMU samples (the MPU-6050 driver, or a simulated IMU).
pub trait Imu {
    /// One sample, or `None` if the sensor did not answer or returned garbage.
    fn sample(&mut self) -> Option<ImuReading>;
}

/// MPU-6050 register addresses and values used by [`Mpu6050`] (datasheet RM-MPU-6000A-00).
pub mod reg {
    /// Sample rate divider: rate = gyro output rate / (1 + SMPLRT_DIV).
    pub const SMPLRT_DIV: u8 = 0x19;
    /// CONFIG: DLPF_CFG in bits 2..0.
    pub const CONFIG: u8 = 0x1A;
    /// GYRO_CONFIG: FS_SEL in bits 4..3.
    pub const GYRO_CONFIG: u8 = 0x1B;
    /// ACCEL_CONFIG: AFS_SEL in bits 4..3.
    pub const ACCEL_CONFIG: u8 = 0x1C;
    /// First of the 14 measurement registers (ACCEL_XOUT_H .. GYRO_ZOUT_L).
    pub const ACCEL_XOUT_H: u8 = 0x3B;
    /// PWR_MGMT_1: bit 6 SLEEP (set at power-on).
    pub const PWR_MGMT_1: u8 = 0x6B;
    /// WHO_AM_I: reads 0x68 on a genuine part.
    pub const WHO_AM_I: u8 = 0x75;
    /// DLPF_CFG = 1: accel 184 Hz / gyro 188 Hz bandwidth, 1 kHz gyro output rate.
    pub const DLPF_188HZ: u8 = 0x01;
    /// FS_SEL = 1: +-500 deg/s.
    pub const GYRO_FS_500DPS: u8 = 1 << 3;
    /// AFS_SEL = 1: +-4 g.
    pub const ACCEL_FS_4G: u8 = 1 << 3;
}

/// Gyro sensitivity at +-500 deg/s [LSB per deg/s] (datasheet table 6.1).
pub const GYRO_LSB_PER_DPS: f32 = 65.5;
/// Accelerometer sensitivity at +-4 g [LSB per g] (datasheet table 6.2).
pub const ACCEL_LSB_PER_G: f32 = 8192.0;
/// Standard gravity used to convert g to m/s^2.
pub const STANDARD_GRAVITY: f32 = 9.80665;
/// Default 7-bit I2C address (AD0 low); 0x69 with AD0 high.
pub const MPU6050_ADDR: u8 = 0x68;

/// MPU-6050 driver.
#[derive(Debug)]
pub struct Mpu6050<I2C> {
    i2c: I2C,
    addr: u8,
}

impl<I2C: I2c> Mpu6050<I2C> {
    /// A driver for the part at 7-bit address `addr` ([`MPU6050_ADDR`] normally).
    pub fn new(i2c: I2C, addr: u8) -> Self {
        Self { i2c, addr }
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    /// Wake from sleep (PWR_MGMT_1 = 0, internal 8 MHz clock), sample divider 0, DLPF 188 Hz,
    /// gyro +-500 deg/s, accel +-4 g.
    pub fn init(&mut self) -> Result<(), I2C::Error> {
        for (r, v) in [
            (reg::PWR_MGMT_1, 0x00),
            (reg::SMPLRT_DIV, 0x00),
            (reg::CONFIG, reg::DLPF_188HZ),
            (reg::GYRO_CONFIG, reg::GYRO_FS_500DPS),
            (reg::ACCEL_CONFIG, reg::ACCEL_FS_4G),
        ] {
            self.i2c.write(self.addr, &[r, v])?;
        }
        Ok(())
    }

    /// Reads WHO_AM_I (0x68 on a genuine part; clones differ, so it is not enforced).
    pub fn who_am_i(&mut self) -> Result<u8, I2C::Error> {
        let mut b = [0u8; 1];
        self.i2c.write_read(self.addr, &[reg::WHO_AM_I], &mut b)?;
        Ok(b[0])
    }

    /// Burst-reads the 14 measurement bytes from ACCEL_XOUT_H and converts them.
    pub fn read(&mut self) -> Result<ImuReading, I2C::Error> {
        let mut b = [0u8; 14];
        self.i2c
            .write_read(self.addr, &[reg::ACCEL_XOUT_H], &mut b)?;
        Ok(Self::convert(&b))
    }

    /// Converts the 14 raw bytes (big-endian accel x,y,z, temperature, gyro x,y,z).
    pub fn convert(b: &[u8; 14]) -> ImuReading {
        let raw = |i: usize| f32::from(i16::from_be_bytes([b[2 * i], b[2 * i + 1]]));
        let a = STANDARD_GRAVITY / ACCEL_LSB_PER_G;
        let g = core::f32::consts::PI / (180.0 * GYRO_LSB_PER_DPS);
        ImuReading {
            accel_mps2: [raw(0) * a, raw(1) * a, raw(2) * a],
            gyro_rad_s: [raw(4) * g, raw(5) * g, raw(6) * g],
        }
    }
}

impl<I2C: I2c> Imu for Mpu6050<I2C> {
    fn sample(&mut self) -> Option<ImuReading> {
        self.read().ok().filter(ImuReading::is_finite)
    }
}
