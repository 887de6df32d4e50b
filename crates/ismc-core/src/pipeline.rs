//! The whole per-tick pipeline of the balance loop, in one place so that the
//! SIL runner, the host runtime and the firmware's fallback run the same code:
//! estimate -> reference -> control law -> torque-to-duty -> safety.

use crate::control::{ConfigError, Controller, ControllerConfig, StepOutput};
use crate::drive::{DriveConfig, DutyCommand};
use crate::estimator::{Estimator, EstimatorConfig, SensorSample};
use crate::model::PhysicalParams;
use crate::reference::{RefSample, ReferenceConfig, ReferenceGenerator};
use crate::safety::{SafetyConfig, SafetyMonitor};

/// Everything the loop needs (SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    /// Control period [s].
    pub period_s: f64,
    /// The designer's model.
    pub model: PhysicalParams,
    /// Control law.
    pub controller: ControllerConfig,
    /// Reference and lean feedforward.
    pub reference: ReferenceConfig,
    /// Torque to duty.
    pub drive: DriveConfig,
    /// State estimator (used by [`BalanceLoop::step_measured`]).
    pub estimator: EstimatorConfig,
    /// Limits.
    pub safety: SafetyConfig,
}

/// What one tick of the loop produced.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopOutput {
    /// State used by the controller `[x, xdot, theta, thetadot]`.
    pub estimate: [f64; 4],
    /// Reference and compensation.
    pub reference: RefSample,
    /// Control law outputs `u, u0, u1, sigma`.
    pub control: StepOutput,
    /// Duty mapping of `u` (before the fault gate).
    pub command: DutyCommand,
    /// Latched fault bits (0 = healthy).
    pub faults: u16,
    /// Duty to apply `[left, right]`: `command.duty`, or zero while faulted.
    pub duty: [f64; 2],
}

/// The balance loop. No allocation, no I/O.
#[derive(Debug, Clone)]
pub struct BalanceLoop {
    ctrl: Controller,
    refgen: ReferenceGenerator,
    estimator: Estimator,
    drive: DriveConfig,
    safety: SafetyMonitor,
}

impl BalanceLoop {
    /// Build the loop; fails when the controller configuration is refused.
    pub fn new(cfg: &LoopConfig) -> Result<Self, ConfigError> {
        Ok(Self {
            ctrl: Controller::new(cfg.controller, &cfg.model.linearize(), cfg.period_s)?,
            refgen: ReferenceGenerator::new(cfg.reference, cfg.model),
            estimator: Estimator::new(cfg.estimator, cfg.period_s),
            drive: cfg.drive,
            safety: SafetyMonitor::new(cfg.safety),
        })
    }

    /// The estimator (e.g. to set the calibrated gyro bias).
    pub fn estimator_mut(&mut self) -> &mut Estimator {
        &mut self.estimator
    }

    /// The controller (e.g. for live gain changes).
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.ctrl
    }

    /// Start again: new sliding integral and estimator origin. Latched faults stay.
    pub fn reset(&mut self) {
        self.ctrl.reset();
        self.estimator.reset();
    }

    /// Clear latched faults (an explicit operator action).
    pub fn clear_faults(&mut self) {
        self.safety.clear();
    }

    /// One tick from raw sensors at time `t_s` [s].
    #[inline]
    pub fn step_measured(&mut self, t_s: f64, sample: &SensorSample) -> LoopOutput {
        let e = self.estimator.update(sample);
        let checks = [
            sample.battery_v,
            sample.gyro_rad_s[1],
            sample.accel_mps2[0],
            sample.accel_mps2[2],
        ];
        self.finish(
            t_s,
            &e.state,
            e.wheel_speed_rad_s,
            sample.battery_v,
            &checks,
        )
    }

    /// One tick from a known state (ideal sensors) at time `t_s` [s];
    /// `wheel_speed_rad_s` relative to the body, `battery_v` [V].
    #[inline]
    pub fn step_state(
        &mut self,
        t_s: f64,
        state: &[f64; 4],
        wheel_speed_rad_s: [f64; 2],
        battery_v: f64,
    ) -> LoopOutput {
        self.finish(
            t_s,
            state,
            wheel_speed_rad_s,
            battery_v,
            &[battery_v, 0.0, 0.0, 0.0],
        )
    }

    #[inline]
    fn finish(
        &mut self,
        t_s: f64,
        est: &[f64; 4],
        wheel_speed: [f64; 2],
        battery_v: f64,
        checks: &[f64; 4],
    ) -> LoopOutput {
        let reference = self.refgen.sample(t_s, est);
        let control = self.ctrl.step(est, &reference.x_ref, reference.gamma_c);
        let command = self
            .drive
            .torque_to_duty(control.u, 0.0, wheel_speed, battery_v);
        let values = [control.u, checks[0], checks[1], checks[2], checks[3]];
        let faults = self.safety.check(est, &values, command.saturated);
        LoopOutput {
            estimate: *est,
            reference,
            control,
            command,
            faults,
            duty: if faults != 0 { [0.0; 2] } else { command.duty },
        }
    }
}
