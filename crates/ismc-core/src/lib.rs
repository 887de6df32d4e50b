//! # ismc-core
//!
//! The fixed-step balance loop of a two-wheeled self-balancing robot: the
//! integral sliding-mode controller (ISMC) with an LQR nominal law of Xu, Guo
//! & Lee (IEEE Trans. Ind. Electron. 61(7), 2014), state estimation from the
//! encoders and the IMU, reference generation, the torque-to-PWM mapping and
//! safety checks.
//!
//! `#![no_std]`, no allocation, no I/O and no clock: the same code runs on a
//! host, inside the SIL plant and on a microcontroller. Every function is a
//! pure function of its inputs and the object's state, so a recorded run
//! replays bit for bit.
//!
//! ```
//! use ismc_core::{Controller, ControllerConfig, PhysicalParams};
//! let model = PhysicalParams::default();
//! let mut ctrl = Controller::new(ControllerConfig::default(), &model.linearize(), 0.001).unwrap();
//! let out = ctrl.step(&[0.0, 0.0, 0.1, 0.0], &[0.0; 4], 0.0);
//! assert!(out.u > 0.0); // a forward lean is answered by a forward torque
//! assert_eq!(out.sigma, 0.0); // no reaching phase
//! ```
#![no_std]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod control;
pub mod drive;
pub mod estimator;
pub mod linalg;
pub mod model;
pub mod pipeline;
pub mod reference;
pub mod safety;
pub mod validate;
pub mod yaw;

pub use control::{
    ConfigError, Controller, ControllerConfig, FuzzyGains, Mode, SmcGains, StepOutput,
    SuperTwistingGains, Switching, SwitchingGain,
};
pub use drive::{DriveConfig, DutyCommand, MotorParams};
pub use estimator::{Estimate, Estimator, EstimatorConfig, GyroCalibrator, SensorSample};
pub use model::{Discretization, Linearization, PhysicalParams};
pub use pipeline::{BalanceLoop, LoopConfig, LoopConfigError, LoopOutput};
pub use reference::{
    Feedforward, HeadingProfile, LiveSetpoint, Profile, RefSample, ReferenceConfig,
    ReferenceGenerator, SetpointLimits, Shaper,
};
pub use safety::{SafetyConfig, SafetyMonitor};
pub use validate::InvalidParam;
pub use yaw::{HeadingEstimator, YawConfig, YawController};
