//! The whole per-tick pipeline of the balance loop, in one place so that the SIL runner
//! (`ismc-sim`), the field host (`ismc-host`, through `twmr run`) and the MCU's balance failsafe
//! (`firmware-bridge`) run the same code: estimate -> reference -> control law ->
//! torque-to-duty -> safety, with the start-up gyro calibration in front of it. Beside the pitch
//! loop runs the heading (yaw) loop when [`YawConfig::enabled`] says so: the heading estimate,
//! the yaw law and the saturation priority that lets the yaw torque yield to the pitch torque
//! (`docs/ALGORITHMS.md` section 6); and the reference takes live velocity setpoints
//! ([`BalanceLoop::set_velocity`], section 7).

use crate::control::{ConfigError, Controller, ControllerConfig, Mode, StepOutput};
use crate::drive::{DriveConfig, DutyCommand};
use crate::estimator::{Estimate, Estimator, EstimatorConfig, GyroCalibrator, SensorSample};
use crate::linalg::signed;
use crate::model::PhysicalParams;
use crate::reference::{Feedforward, Profile, RefSample, ReferenceConfig, ReferenceGenerator};
use crate::safety::{SafetyConfig, SafetyMonitor};
use crate::validate::{check_limit, positive, InvalidParam};
use crate::yaw::{HeadingEstimator, YawConfig, YawController};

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
    /// The heading (yaw) loop; off by default.
    pub yaw: YawConfig,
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
    /// A field of `reference` (its setpoint limits or heading profile).
    Reference(InvalidParam),
    /// A field of `yaw` (the field is named `yaw.<field>`).
    Yaw(InvalidParam),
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
            LoopConfigError::Reference(_) => "reference",
            LoopConfigError::Yaw(_) => "",
        }
    }
}

/// `"<section>.<field> <what is allowed>, got <value>"`.
impl core::fmt::Display for LoopConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LoopConfigError::Loop(e) | LoopConfigError::Yaw(e) => write!(f, "{e}"),
            LoopConfigError::Controller(e) => write!(f, "controller: {e}"),
            LoopConfigError::Model(e)
            | LoopConfigError::Drive(e)
            | LoopConfigError::Estimator(e)
            | LoopConfigError::Safety(e)
            | LoopConfigError::Reference(e) => write!(f, "{}.{e}", self.section()),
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
        self.reference
            .validate()
            .map_err(LoopConfigError::Reference)?;
        self.yaw.validate().map_err(LoopConfigError::Yaw)?;
        Controller::check(&self.controller, &self.model.linearize(), self.period_s)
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
    /// Yaw torque applied (right minus left) after the saturation priority [N m]: the demand,
    /// or less when the pitch torque needed the duty (0 with the yaw loop off).
    pub yaw_nm: f64,
    /// Yaw torque the yaw law asked for [N m] (0 with the yaw loop off).
    pub yaw_demand_nm: f64,
    /// True when the yaw torque yielded to the pitch torque this tick (`|yaw_nm| <
    /// |yaw_demand_nm|`).
    pub yaw_limited: bool,
    /// Heading estimate [rad], counter-clockwise positive, 0 at the start (0 with the yaw loop
    /// off).
    pub heading_rad: f64,
    /// Yaw-rate estimate [rad/s] (0 with the yaw loop off).
    pub yaw_rate_radps: f64,
    /// Heading reference [rad].
    pub heading_ref_rad: f64,
    /// Speed reference [m/s] (`reference.x_ref[1]`: the plan's plus the live setpoint's).
    pub v_ref_mps: f64,
    /// Yaw-rate reference [rad/s] (the shaped live setpoint's).
    pub omega_ref_radps: f64,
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
    heading: HeadingEstimator,
    yaw_law: YawController,
    yaw_calibrator: GyroCalibrator,
}

impl BalanceLoop {
    /// Build the loop; fails when [`LoopConfig::validate`] refuses the configuration.
    pub fn new(cfg: &LoopConfig) -> Result<Self, LoopConfigError> {
        cfg.validate()?;
        let mut refgen = ReferenceGenerator::new(cfg.reference, cfg.model);
        refgen.set_period(cfg.period_s);
        Ok(Self {
            ctrl: Controller::new(cfg.controller, &cfg.model.linearize(), cfg.period_s)
                .map_err(LoopConfigError::Controller)?,
            refgen,
            estimator: Estimator::new(cfg.estimator, cfg.period_s),
            heading: HeadingEstimator::new(&cfg.yaw, cfg.estimator.wheel_radius_m, cfg.period_s),
            yaw_law: YawController::new(&cfg.yaw, cfg.model.wheel_radius_m),
            yaw_calibrator: GyroCalibrator::default(),
            cfg: *cfg,
            calibrator: GyroCalibrator::default(),
            drive: cfg.drive,
            volts_per_wheel_nm: cfg.drive.volts_per_wheel_nm(),
            safety: SafetyMonitor::new(cfg.safety),
        })
    }

    /// The configuration in use (with the calibrated gyro biases and the current period).
    pub fn config(&self) -> &LoopConfig {
        &self.cfg
    }

    /// Add one still sample to the gyro-bias calibration (the robot is held still; the pitch
    /// channel, with the estimator's gyro sign applied).
    pub fn calibration_sample(&mut self, sample: &SensorSample) {
        self.calibrator
            .add(signed(self.cfg.estimator.gyro_sign, sample.gyro_rad_s[1]));
        if self.cfg.yaw.enabled {
            self.yaw_calibrator
                .add(signed(self.cfg.yaw.gyro_sign, sample.gyro_rad_s[2]));
        }
    }

    /// End the calibration: the estimator subtracts the mean of its samples from now on (and,
    /// with the yaw loop on, the heading estimator the mean of the z channel's).
    /// Returns the pitch bias [rad/s], or `None` (biases unchanged) without samples.
    pub fn finish_calibration(&mut self) -> Option<f64> {
        let b = self.calibrator.bias()?;
        self.set_gyro_bias(b);
        if let Some(bz) = self.yaw_calibrator.bias() {
            self.set_yaw_gyro_bias(bz);
        }
        Some(b)
    }

    /// Subtract `bias_rad_s` [rad/s] from the gyro z (yaw) channel from now on.
    pub fn set_yaw_gyro_bias(&mut self, bias_rad_s: f64) {
        self.cfg.yaw.gyro_bias_rad_s = bias_rad_s;
        self.heading.set_gyro_bias(bias_rad_s);
    }

    /// The gyro z-channel bias subtracted now [rad/s].
    pub fn yaw_gyro_bias_rad_s(&self) -> f64 {
        self.cfg.yaw.gyro_bias_rad_s
    }

    /// A live velocity setpoint: speed `v_mps` [m/s] and yaw rate `omega_radps` [rad/s]
    /// (counter-clockwise positive), arriving at loop time `t_s` [s] (the clock of the `t_s`
    /// given to the step functions). The reference generator shapes it within the
    /// acceleration and jerk limits of [`crate::SetpointLimits`] and integrates it into the
    /// position and heading references, on top of the planned profile. Values beyond
    /// `max_speed_mps` / `max_yaw_rate_radps` are clamped to them. Each call refreshes the
    /// deadman: `deadman_s` after the last call the setpoint becomes `(0, 0)` and the robot
    /// ramps to rest within the limits.
    ///
    /// Refused, with nothing changed: a non-finite number, and a non-zero `omega_radps` while
    /// the yaw loop is off (nothing would turn the robot).
    pub fn set_velocity(
        &mut self,
        v_mps: f64,
        omega_radps: f64,
        t_s: f64,
    ) -> Result<(), InvalidParam> {
        if !self.cfg.yaw.enabled && omega_radps.is_finite() {
            check_limit(
                "omega_radps",
                "must be 0 while the yaw loop is off (turn it on with controller.yaw.enabled = \
                 true)",
                omega_radps,
                omega_radps == 0.0,
            )?;
        }
        self.refgen.set_velocity(v_mps, omega_radps, t_s)
    }

    /// The live setpoint and its shaped state (`target`, the shaped speed and yaw rate).
    pub fn live_setpoint(&self) -> &crate::reference::LiveSetpoint {
        self.refgen.live()
    }

    /// Forget the live setpoint: the references are the plan's again from the next tick.
    pub fn clear_velocity(&mut self) {
        self.refgen.clear_live();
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
        self.heading = HeadingEstimator::new(&cfg.yaw, cfg.estimator.wheel_radius_m, period_s);
        self.heading.set_gyro_bias(cfg.yaw.gyro_bias_rad_s);
        self.refgen.set_period(period_s);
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
            ..self.cfg.reference
        };
        self.refgen.set_config(self.cfg.reference);
        self.refgen.clear_live();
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

    /// Start again: new sliding integral and estimator origin (the heading's too), no live
    /// setpoint. Latched faults stay.
    pub fn reset(&mut self) {
        self.ctrl.reset();
        self.estimator.reset();
        self.heading.reset();
        self.refgen.clear_live();
    }

    /// Clear latched faults (an explicit operator action).
    pub fn clear_faults(&mut self) {
        self.safety.clear();
    }

    /// Estimate only: update the estimator with one sample and return its estimate (a loop
    /// that does not command the motors this tick, but keeps its estimate current). Follow it
    /// with [`BalanceLoop::step_estimated`] for the same sample to close the loop.
    /// With the yaw loop on it also updates the heading estimate from the wheel angles and the
    /// gyro z channel.
    #[inline]
    pub fn observe(&mut self, sample: &SensorSample) -> Estimate {
        let e = self.estimator.update(sample);
        if self.cfg.yaw.enabled {
            self.heading
                .update(self.estimator.wheel_angles_rad(), sample.gyro_rad_s[2]);
        }
        e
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
        let (heading, rate) = self.heading.estimate();
        self.finish::<SIGMA>(
            t_s,
            &e.state,
            heading,
            rate,
            e.wheel_speed_rad_s,
            sample.battery_v,
            &checks,
        )
    }

    /// The yaw side of [`BalanceLoop::finish`] with the loop on: the law, the saturation
    /// priority, the duty of both torques and the safety check with the heading's numbers. Kept
    /// out of line, so that the pitch-only tick (the MCU's failsafe) compiles as it did before
    /// the yaw loop existed: the duty map inlined with its yaw torque the constant 0.
    #[allow(clippy::too_many_arguments)]
    #[inline(never)]
    fn finish_yaw(
        &mut self,
        est: &[f64; 4],
        reference: RefSample,
        control: StepOutput,
        heading: f64,
        yaw_rate: f64,
        wheel_speed: [f64; 2],
        battery_v: f64,
        checks: &[f64; 4],
    ) -> LoopOutput {
        let u = control.u;
        let demand = self.yaw_law.demand(heading, yaw_rate, &reference);
        let applied =
            self.drive
                .yaw_that_fits(self.volts_per_wheel_nm, u, demand, wheel_speed, battery_v);
        let command = self.drive.torque_to_duty_with(
            self.volts_per_wheel_nm,
            u,
            applied,
            wheel_speed,
            battery_v,
        );
        // a non-finite heading or yaw torque is a fault like a non-finite pitch torque
        let values = [
            u, checks[0], checks[1], checks[2], checks[3], demand, heading, yaw_rate,
        ];
        let faults = self.safety.check(est, &values, command.saturated);
        LoopOutput {
            estimate: *est,
            reference,
            control,
            command,
            faults,
            duty: if faults != 0 { [0.0; 2] } else { command.duty },
            yaw_nm: applied,
            yaw_demand_nm: demand,
            yaw_limited: applied != demand,
            heading_rad: heading,
            yaw_rate_radps: yaw_rate,
            heading_ref_rad: reference.heading_rad,
            v_ref_mps: reference.x_ref[1],
            omega_ref_radps: reference.yaw_rate_radps,
        }
    }

    /// One tick from a known state (ideal sensors) at time `t_s` [s];
    /// `wheel_speed_rad_s` relative to the body, `battery_v` [V]. The heading is taken as 0
    /// and the yaw rate as 0: with the yaw loop on, use [`BalanceLoop::step_state_heading`].
    // always inlined: a caller compiled for other instructions (ismc-sim's AVX2 run) compiles
    // only what it inlines for them (benches/README.md, "18 Dec")
    #[inline(always)]
    pub fn step_state(
        &mut self,
        t_s: f64,
        state: &[f64; 4],
        wheel_speed_rad_s: [f64; 2],
        battery_v: f64,
    ) -> LoopOutput {
        self.step_state_heading(t_s, state, 0.0, 0.0, wheel_speed_rad_s, battery_v)
    }

    /// [`BalanceLoop::step_state`] with the known heading `heading_rad` [rad] and yaw rate
    /// `yaw_rate_radps` [rad/s] (ideal sensors with the yaw loop).
    #[inline]
    pub fn step_state_heading(
        &mut self,
        t_s: f64,
        state: &[f64; 4],
        heading_rad: f64,
        yaw_rate_radps: f64,
        wheel_speed_rad_s: [f64; 2],
        battery_v: f64,
    ) -> LoopOutput {
        self.finish::<true>(
            t_s,
            state,
            heading_rad,
            yaw_rate_radps,
            wheel_speed_rad_s,
            battery_v,
            &[battery_v, 0.0, 0.0, 0.0],
        )
    }

    #[allow(clippy::too_many_arguments)]
    // always inlined: a caller compiled for other instructions (ismc-sim's AVX2 run) compiles
    // only what it inlines for them (benches/README.md, "18 Dec")
    #[inline(always)]
    fn finish<const SIGMA: bool>(
        &mut self,
        t_s: f64,
        est: &[f64; 4],
        heading: f64,
        yaw_rate: f64,
        wheel_speed: [f64; 2],
        battery_v: f64,
        checks: &[f64; 4],
    ) -> LoopOutput {
        self.refgen.advance_live(t_s);
        let reference = self.refgen.sample(t_s, est);
        let control = if SIGMA || self.ctrl.config().mode != Mode::Lqr {
            self.ctrl.step(est, &reference.x_ref, reference.gamma_c)
        } else {
            self.ctrl.step_lqr(est, &reference.x_ref, reference.gamma_c)
        };
        if self.cfg.yaw.enabled {
            return self.finish_yaw(
                est,
                reference,
                control,
                heading,
                yaw_rate,
                wheel_speed,
                battery_v,
                checks,
            );
        }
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
            yaw_nm: 0.0,
            yaw_demand_nm: 0.0,
            yaw_limited: false,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
            heading_ref_rad: reference.heading_rad,
            v_ref_mps: reference.x_ref[1],
            omega_ref_radps: reference.yaw_rate_radps,
        }
    }
}
