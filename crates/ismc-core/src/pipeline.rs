//! The whole per-tick pipeline of the balance loop, in one place so that the SIL runner
//! (`ismc-sim`), the field host (`ismc-host`, through `twmr run`) and the MCU's balance failsafe
//! (`firmware-bridge`) run the same code: estimate -> reference -> control law ->
//! torque-to-duty -> safety, with the start-up gyro calibration in front of it.

use crate::control::{ConfigError, Controller, ControllerConfig, Mode, StepOutput};
use crate::drive::{DriveConfig, DutyCommand};
use crate::estimator::{Estimate, Estimator, EstimatorConfig, GyroCalibrator, SensorSample};
use crate::linalg::signed;
use crate::model::PhysicalParams;
use crate::reference::{Feedforward, Profile, RefSample, ReferenceConfig, ReferenceGenerator};
use crate::safety::{SafetyConfig, SafetyMonitor};
use crate::validate::{positive, InvalidParam};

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

/// Why a [`LoopConfig`] was refused: the section, and the field with what is allowed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopConfigError {
    /// `period_s` (a field of the loop itself).
    Loop(InvalidParam),
    /// A field of `model`.
    Model(InvalidParam),
    /// The controller refused its configuration.
    Controller(ConfigError),
    /// A field of `drive`.
    Drive(InvalidParam),
    /// A field of `estimator`.
    Estimator(InvalidParam),
    /// A field of `safety`.
    Safety(InvalidParam),
}

impl LoopConfigError {
    /// The config section the field is in (`""` for the loop's own `period_s`).
    pub fn section(&self) -> &'static str {
        match self {
            LoopConfigError::Loop(_) => "",
            LoopConfigError::Model(_) => "model",
            LoopConfigError::Controller(_) => "controller",
            LoopConfigError::Drive(_) => "drive",
            LoopConfigError::Estimator(_) => "estimator",
            LoopConfigError::Safety(_) => "safety",
        }
    }
}

/// `"<section>.<field> <what is allowed>, got <value>"`.
impl core::fmt::Display for LoopConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LoopConfigError::Loop(e) => write!(f, "{e}"),
            LoopConfigError::Controller(e) => write!(f, "controller: {e}"),
            LoopConfigError::Model(e)
            | LoopConfigError::Drive(e)
            | LoopConfigError::Estimator(e)
            | LoopConfigError::Safety(e) => write!(f, "{}.{e}", self.section()),
        }
    }
}

impl core::error::Error for LoopConfigError {}

impl LoopConfig {
    /// Check every section with its own `validate()`; the first refusal wins. The controller
    /// is also checked against the model (e.g. a projection blind to the input).
    pub fn validate(&self) -> Result<(), LoopConfigError> {
        positive("period_s", self.period_s).map_err(LoopConfigError::Loop)?;
        self.model.validate().map_err(LoopConfigError::Model)?;
        self.drive.validate().map_err(LoopConfigError::Drive)?;
        self.estimator
            .validate()
            .map_err(LoopConfigError::Estimator)?;
        self.safety.validate().map_err(LoopConfigError::Safety)?;
        Controller::new(self.controller, &self.model.linearize(), self.period_s)
            .map(|_| ())
            .map_err(LoopConfigError::Controller)
    }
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
    cfg: LoopConfig,
    ctrl: Controller,
    refgen: ReferenceGenerator,
    estimator: Estimator,
    calibrator: GyroCalibrator,
    drive: DriveConfig,
    /// `drive.volts_per_wheel_nm()`, once.
    volts_per_wheel_nm: f64,
    safety: SafetyMonitor,
}

impl BalanceLoop {
    /// Build the loop; fails when [`LoopConfig::validate`] refuses the configuration.
    pub fn new(cfg: &LoopConfig) -> Result<Self, LoopConfigError> {
        cfg.validate()?;
        Ok(Self {
            ctrl: Controller::new(cfg.controller, &cfg.model.linearize(), cfg.period_s)
                .map_err(LoopConfigError::Controller)?,
            refgen: ReferenceGenerator::new(cfg.reference, cfg.model),
            estimator: Estimator::new(cfg.estimator, cfg.period_s),
            cfg: *cfg,
            calibrator: GyroCalibrator::default(),
            drive: cfg.drive,
            volts_per_wheel_nm: cfg.drive.volts_per_wheel_nm(),
            safety: SafetyMonitor::new(cfg.safety),
        })
    }

    /// Add one still sample to the gyro-bias calibration (the robot is held still; the pitch
    /// channel, with the estimator's gyro sign applied).
    pub fn calibration_sample(&mut self, sample: &SensorSample) {
        self.calibrator
            .add(signed(self.cfg.estimator.gyro_sign, sample.gyro_rad_s[1]));
    }

    /// End the calibration: the estimator subtracts the mean of its samples from now on.
    /// Returns that bias [rad/s], or `None` (bias unchanged) without samples.
    pub fn finish_calibration(&mut self) -> Option<f64> {
        let b = self.calibrator.bias()?;
        self.set_gyro_bias(b);
        Some(b)
    }

    /// Subtract `bias_rad_s` [rad/s] from the gyro pitch channel from now on (a bias measured
    /// elsewhere, e.g. by the field host's own calibration checks).
    pub fn set_gyro_bias(&mut self, bias_rad_s: f64) {
        self.cfg.estimator.gyro_bias_rad_s = bias_rad_s;
        self.estimator.set_gyro_bias(bias_rad_s);
    }

    /// The gyro pitch-channel bias subtracted now [rad/s] (calibrated, set, or the
    /// configuration's).
    pub fn gyro_bias_rad_s(&self) -> f64 {
        self.cfg.estimator.gyro_bias_rad_s
    }

    /// Run at a new period `period_s` [s] (a tick-rate change): the controller is
    /// re-discretised and the estimator starts again with its filters at the new period; the
    /// gyro bias, the reference and any latched faults stay. Refused (nothing changed) when
    /// the configuration at that period is.
    pub fn set_period(&mut self, period_s: f64) -> Result<(), LoopConfigError> {
        let cfg = LoopConfig {
            period_s,
            ..self.cfg
        };
        cfg.validate()?;
        self.ctrl = Controller::new(cfg.controller, &cfg.model.linearize(), period_s)
            .map_err(LoopConfigError::Controller)?;
        self.estimator = Estimator::new(cfg.estimator, period_s);
        self.cfg = cfg;
        Ok(())
    }

    /// Drop the calibration samples so far (a new window starts); the bias in use stays.
    pub fn restart_calibration(&mut self) {
        self.calibrator = GyroCalibrator::default();
    }

    /// Hold the robot at `x_m` [m] from now on: the reference becomes [`Profile::Hold`] at
    /// that position with no lean feedforward (the MCU's balance failsafe).
    pub fn hold_at(&mut self, x_m: f64) {
        self.cfg.reference = ReferenceConfig {
            start_position_m: x_m,
            profile: Profile::Hold,
            forward_only: false,
            feedforward: Feedforward::None,
        };
        self.refgen.set_config(self.cfg.reference);
    }

    /// The controller (e.g. for live gain changes).
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.ctrl
    }

    /// The controller in force.
    pub fn controller(&self) -> &Controller {
        &self.ctrl
    }

    /// Build, and fully check, a controller for `cfg` on this loop's model and period, to
    /// install later with [`BalanceLoop::install_controller`] (a live gain change: the work
    /// and every refusal happen here, before the tick boundary; the loop is not touched).
    pub fn prepare_controller(&self, cfg: ControllerConfig) -> Result<Controller, ConfigError> {
        Controller::new(cfg, &self.cfg.model.linearize(), self.cfg.period_s)
    }

    /// Put a controller made by [`BalanceLoop::prepare_controller`] in force from the next
    /// step on, between two ticks: it takes over the running controller's sliding state where
    /// that stays meaningful ([`Controller::continue_from`]). A swap of one value: no
    /// allocation, no failure. A later [`BalanceLoop::set_period`] keeps the new
    /// configuration.
    pub fn install_controller(&mut self, mut next: Controller) {
        next.continue_from(&self.ctrl);
        self.cfg.controller = *next.config();
        self.ctrl = next;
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

    /// Estimate only: update the estimator with one sample and return its estimate (a loop
    /// that does not command the motors this tick, but keeps its estimate current). Follow it
    /// with [`BalanceLoop::step_estimated`] for the same sample to close the loop.
    #[inline]
    pub fn observe(&mut self, sample: &SensorSample) -> Estimate {
        self.estimator.update(sample)
    }

    /// One tick from raw sensors at time `t_s` [s]: [`BalanceLoop::observe`] then
    /// [`BalanceLoop::step_estimated`].
    #[inline]
    pub fn step_measured(&mut self, t_s: f64, sample: &SensorSample) -> LoopOutput {
        let e = self.observe(sample);
        self.step_estimated(t_s, &e, sample)
    }

    /// The rest of a tick after [`BalanceLoop::observe`]: reference, control law, duty and
    /// safety for the estimate `e` of `sample` at time `t_s` [s].
    #[inline]
    pub fn step_estimated(&mut self, t_s: f64, e: &Estimate, sample: &SensorSample) -> LoopOutput {
        self.step_estimated_as::<true>(t_s, e, sample)
    }

    /// [`BalanceLoop::step_estimated`] for a caller that uses only the duty, the command, the
    /// faults and `control.u`/`u0` (the MCU's balance failsafe): the same values bit for bit,
    /// but in [`crate::Mode::Lqr`] the controller skips the sliding variable and its integral
    /// ([`Controller::step_lqr`]), so `control.sigma` is 0. In [`crate::Mode::Ismc`] it is
    /// [`BalanceLoop::step_estimated`].
    #[inline]
    pub fn step_estimated_duty(
        &mut self,
        t_s: f64,
        e: &Estimate,
        sample: &SensorSample,
    ) -> LoopOutput {
        self.step_estimated_as::<false>(t_s, e, sample)
    }

    #[inline]
    fn step_estimated_as<const SIGMA: bool>(
        &mut self,
        t_s: f64,
        e: &Estimate,
        sample: &SensorSample,
    ) -> LoopOutput {
        let checks = [
            sample.battery_v,
            sample.gyro_rad_s[1],
            sample.accel_mps2[0],
            sample.accel_mps2[2],
        ];
        self.finish::<SIGMA>(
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
        self.finish::<true>(
            t_s,
            state,
            wheel_speed_rad_s,
            battery_v,
            &[battery_v, 0.0, 0.0, 0.0],
        )
    }

    #[inline]
    fn finish<const SIGMA: bool>(
        &mut self,
        t_s: f64,
        est: &[f64; 4],
        wheel_speed: [f64; 2],
        battery_v: f64,
        checks: &[f64; 4],
    ) -> LoopOutput {
        let reference = self.refgen.sample(t_s, est);
        let control = if SIGMA || self.ctrl.config().mode != Mode::Lqr {
            self.ctrl.step(est, &reference.x_ref, reference.gamma_c)
        } else {
            self.ctrl.step_lqr(est, &reference.x_ref, reference.gamma_c)
        };
        let command = self.drive.torque_to_duty_with(
            self.volts_per_wheel_nm,
            control.u,
            0.0,
            wheel_speed,
            battery_v,
        );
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
