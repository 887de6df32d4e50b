//! # ismc-sim
//!
//! The software-in-the-loop plant for twmr: the nonlinear wheeled inverted
//! pendulum of the paper model (equations (1), (2)) with stick-slip Coulomb
//! friction, slope, pushes, optional backlash, DC motors behind an H-bridge,
//! encoders and an IMU, closed around the `ismc-core` controller; and the robot on a
//! stand (body fixed, wheels free) for calibration.
//!
//! Deterministic: the same scenario and seed give the same run, bit for bit.

#![warn(missing_docs)]

pub mod actuator;
pub mod batch;
pub mod config;
pub mod plant;
pub mod rng;
pub mod runner;
pub mod sensors;
pub mod stand;
pub mod trig;
pub mod warm;

pub use batch::{
    scalar_reason, simulate_many, simulate_many_json, simulate_many_overrides, BatchOptions,
    BatchOutput, OverrideKey, LANES,
};
pub use config::{
    Actuator, Backlash, Friction, PlantConfig, Push, Scenario, ScenarioError, Sensors, Setpoint,
};
pub use plant::{Plant, PlantInput};
pub use runner::{
    ideal_input, ideal_wheel_speeds, run, run_baseline, run_uses_avx2, simulate, simulate_batch,
    simulate_every, simulate_into, Every, Recorder, SetpointPlayer, Summary, TickRecord, Trace,
    YawRecord,
};
