//! # firmware-bridge
//!
//! The microcontroller side of twmr: the `ismc-proto` wire protocol endpoint, the link
//! watchdog and its failsafe (coast, brake, or a local fallback balance loop built from
//! `ismc-core`), tilt and duty limits, parameters, and embedded-hal drivers for a TB6612FNG
//! H-bridge and an MPU-6050 IMU.
//!
//! `#![no_std]`, no allocation. The firmware is generic over a [`Board`], so the same
//! [`Firmware`] runs on an RP2040 (`boards/rp-pico`) and against a simulated robot.
//!
//! ```
//! use firmware_bridge::{Board, Firmware, FirmwareConfig, ImuReading, MotorOutput};
//! struct Still;
//! impl Board for Still {
//!     fn encoders(&mut self) -> [i32; 2] { [0, 0] }
//!     fn imu(&mut self) -> Option<ImuReading> {
//!         Some(ImuReading { gyro_rad_s: [0.0; 3], accel_mps2: [0.0, 0.0, 9.81] })
//!     }
//!     fn battery_volts(&mut self) -> f32 { 12.0 }
//!     fn drive(&mut self, _l: MotorOutput, _r: MotorOutput) -> bool { true }
//! }
//! let mut fw = Firmware::new(Still, FirmwareConfig::default()).unwrap();
//! let mut sent = 0;
//! fw.tick(0, &[], &mut |frame: &[u8]| sent += frame.len());
//! assert!(sent > 0); // a Sensor frame (and the tick-0 Heartbeat)
//! assert_eq!(fw.output(), [MotorOutput::Coast; 2]); // nothing arms before the handshake
//! ```
#![no_std]
#![warn(missing_docs)]

pub mod board;
pub mod config;
pub mod firmware;
pub mod imu;
pub mod motor;
pub mod pil;
mod tick_checks;

pub use board::{AxisMap, BatteryMonitor, Board, HalBoard, QuadratureCounter};
pub use config::{FallbackConfig, FirmwareConfig, Params};
pub use firmware::{FailsafePhase, Firmware, FirmwareError, State};
pub use imu::{Imu, ImuReading, Mpu6050, MPU6050_ADDR};
pub use motor::{Motor, MotorDriver, MotorError, MotorOutput};
