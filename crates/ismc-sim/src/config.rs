//! The scenario: everything one SIL run needs, in SI units. Python resolves
//! a TOML scenario (design-time quantities such as LQR gains included) into
//! this structure and hands it over as JSON; unknown keys are refused.

use ismc_core::{
    ControllerConfig, DriveConfig, EstimatorConfig, InvalidParam, LoopConfig, LoopConfigError,
    MotorParams, PhysicalParams, ReferenceConfig, SafetyConfig, YawConfig,
};
use serde::{Deserialize, Serialize};

/// Friction of the true plant (docs/MODEL.md section 2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Friction {
    /// Viscous joint friction `tau_f` coefficient on `thetadot` [N m s/rad].
    pub joint_viscous_nms_per_rad: f64,
    /// Coulomb joint friction torque [N m].
    pub joint_coulomb_nm: f64,
    /// Viscous ground friction coefficient on `xdot` [N s/m].
    pub ground_viscous_ns_per_m: f64,
    /// Coulomb ground friction force [N].
    pub ground_coulomb_n: f64,
    /// Velocity band inside which a Coulomb element may stick [m/s or rad/s].
    pub stick_band: f64,
    /// Time constant with which a stuck velocity is driven to zero [s].
    pub stick_relax_s: f64,
}

impl Default for Friction {
    fn default() -> Self {
        Self {
            joint_viscous_nms_per_rad: 0.0,
            joint_coulomb_nm: 0.0,
            ground_viscous_ns_per_m: 0.0,
            ground_coulomb_n: 0.0,
            stick_band: 1e-3,
            stick_relax_s: 0.005,
        }
    }
}

/// Drivetrain backlash between motor and wheel (optional).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Backlash {
    /// Total free play at the wheel [rad]; 0 disables the model.
    pub width_rad: f64,
    /// Contact stiffness once the play is taken up [N m/rad].
    pub stiffness_nm_per_rad: f64,
    /// Contact damping [N m s/rad].
    pub damping_nms_per_rad: f64,
    /// Motor-side inertia reflected to the wheels, both motors [kg m^2].
    pub motor_inertia_kgm2: f64,
}

impl Default for Backlash {
    fn default() -> Self {
        Self {
            width_rad: 0.0,
            stiffness_nm_per_rad: 200.0,
            damping_nms_per_rad: 0.5,
            // 2 rotors x 3e-6 kg m^2 (37 mm motor class) x 30^2
            motor_inertia_kgm2: 2.0 * 3.0e-6 * 900.0,
        }
    }
}

/// An external disturbance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Push {
    /// A horizontal force at the body's centre of mass held for a while.
    Force {
        /// Start [s].
        time_s: f64,
        /// Force, positive towards +x [N].
        force_n: f64,
        /// Duration [s].
        duration_s: f64,
    },
    /// An instantaneous change of the wheel speed `xdot`.
    Impulse {
        /// When [s].
        time_s: f64,
        /// Change of `xdot` [m/s].
        delta_xdot_mps: f64,
    },
}

/// The true robot the SIL simulates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// True physical parameters.
    pub params: PhysicalParams,
    /// Ground slope [rad]; `x` runs up the slope.
    pub slope_rad: f64,
    /// Friction.
    pub friction: Friction,
    /// Backlash.
    pub backlash: Backlash,
    /// Initial state `[x, xdot, theta, thetadot]`.
    pub initial_state: [f64; 4],
    /// Disturbances.
    pub pushes: Vec<Push>,
    /// |theta| at which the body lies on the ground and the run stops [rad].
    pub fall_angle_rad: f64,
    /// Encoders wired backwards `[left, right]`: a reversed encoder counts down when its wheel
    /// turns forward (a fault for `twmr calibrate` to find).
    pub encoder_reversed: [bool; 2],
    /// The IMU is mounted so that its pitch rate reads reversed: the gyro's body-y reading is
    /// `-thetadot` (bias and noise included). A robot file says so with
    /// `imu.gyro_pitch_sign = -1`, which the estimator applies.
    pub gyro_pitch_reversed: bool,
    /// Motors wired backwards `[left, right]`: a reversed motor turns its wheel backwards for
    /// a positive duty.
    pub motor_reversed: [bool; 2],
    /// Distance between the wheels' contact points `W` [m].
    pub wheel_base_m: f64,
    /// Yaw inertia about the vertical axis through the axle centre, wheels included, `J`
    /// [kg m^2].
    pub yaw_inertia_kgm2: f64,
    /// Viscous yaw friction `c_psi` (tyre scrub) [N m s/rad].
    pub yaw_friction_nms_per_rad: f64,
    /// Each wheel's radius as a multiple of `params.wheel_radius_m` `[left, right]` (the
    /// designer assumes 1).
    pub wheel_radius_scale: [f64; 2],
    /// Each motor's constant (`K_t` and `K_e` together) as a multiple of the motor's
    /// `[left, right]`; with the ideal torque actuator, each wheel's torque as a multiple of
    /// the commanded one (the designer assumes 1).
    pub motor_constant_scale: [f64; 2],
    /// Initial heading `psi` [rad].
    pub initial_heading_rad: f64,
    /// Initial yaw rate `psidot` [rad/s].
    pub initial_yaw_rate_radps: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            params: PhysicalParams::default(),
            slope_rad: 0.0,
            friction: Friction::default(),
            backlash: Backlash::default(),
            initial_state: [0.0; 4],
            pushes: Vec::new(),
            fall_angle_rad: 1.4,
            encoder_reversed: [false; 2],
            gyro_pitch_reversed: false,
            motor_reversed: [false; 2],
            wheel_base_m: 0.2,
            yaw_inertia_kgm2: 0.03,
            yaw_friction_nms_per_rad: 0.02,
            wheel_radius_scale: [1.0; 2],
            motor_constant_scale: [1.0; 2],
            initial_heading_rad: 0.0,
            initial_yaw_rate_radps: 0.0,
        }
    }
}

/// How the commanded torque reaches the wheels.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Actuator {
    /// The torque `u` is applied exactly (the paper's simulations).
    #[default]
    IdealTorque,
    /// PWM duty into an H-bridge and a DC gear-motor per wheel, with
    /// back-EMF, from a battery.
    DcMotor {
        /// The true motors.
        motor: MotorParams,
        /// Driver/motor deadband: |duty| below this gives no voltage.
        deadband_duty: f64,
        /// Open-circuit battery voltage [V].
        battery_v: f64,
        /// PWM counts at full duty on the true timer.
        pwm_resolution_counts: u32,
    },
}

/// What the controller gets to see.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Sensors {
    /// The true state (the paper's simulations).
    #[default]
    Ideal,
    /// Encoders, IMU and battery monitor, through the core's estimator.
    Modelled {
        /// Encoder counts per motor revolution (after quadrature).
        encoder_counts_per_rev: f64,
        /// Gyro bias on the pitch channel [rad/s].
        gyro_bias_rad_s: f64,
        /// Gyro bias on the vertical (yaw) channel [rad/s].
        #[serde(default)]
        gyro_z_bias_rad_s: f64,
        /// Gyro white-noise standard deviation per sample [rad/s].
        gyro_noise_rad_s: f64,
        /// Accelerometer noise standard deviation per sample [m/s^2].
        accel_noise_mps2: f64,
        /// IMU height above the axle [m] (it sees the motion).
        imu_height_m: f64,
        /// Battery measurement noise [V].
        battery_noise_v: f64,
        /// Time the robot is held still at start-up for gyro calibration [s].
        calibration_s: f64,
        /// Pitch of the IMU's mounting on the body [rad]: the accelerometer reads the body's
        /// lean plus this.
        #[serde(default)]
        accel_pitch_offset_rad: f64,
    },
}

/// One SIL run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// Simulated time [s].
    pub duration_s: f64,
    /// Control period `T` [s].
    pub period_s: f64,
    /// RK4 substeps per control period.
    pub substeps: u32,
    /// Noise seed.
    pub seed: u64,
    /// Sensor-to-actuator delay in whole ticks.
    pub delay_ticks: u32,
    /// The designer's model (used by the controller).
    pub model: PhysicalParams,
    /// The true robot.
    pub plant: PlantConfig,
    /// Controller.
    pub controller: ControllerConfig,
    /// Reference.
    pub reference: ReferenceConfig,
    /// Torque to duty mapping on the controller side.
    pub drive: DriveConfig,
    /// Actuator model.
    pub actuator: Actuator,
    /// Sensor model.
    pub sensors: Sensors,
    /// Estimator (used with modelled sensors).
    pub estimator: EstimatorConfig,
    /// Safety limits.
    pub safety: SafetyConfig,
    /// The heading (yaw) loop of the controller (off by default).
    pub yaw: YawConfig,
    /// A script of live velocity setpoints, in time order ([`Setpoint`]).
    pub setpoints: Vec<Setpoint>,
}

/// One row of a setpoint script: from `time_s` until the next row's time the runner gives the
/// loop this setpoint every tick ([`ismc_core::BalanceLoop::set_velocity`]); the last row is
/// given once, at its time, and ends the script (the deadman then acts `deadman_s` later).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Setpoint {
    /// When the setpoint starts [s].
    pub t_s: f64,
    /// Speed [m/s].
    pub v_mps: f64,
    /// Yaw rate [rad/s], counter-clockwise positive.
    pub omega_radps: f64,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: String::from("unnamed"),
            duration_s: 10.0,
            period_s: 0.001,
            substeps: 1,
            seed: 0,
            delay_ticks: 0,
            model: PhysicalParams::default(),
            plant: PlantConfig::default(),
            controller: ControllerConfig::default(),
            reference: ReferenceConfig::default(),
            drive: DriveConfig::default(),
            actuator: Actuator::default(),
            sensors: Sensors::default(),
            estimator: EstimatorConfig::default(),
            safety: SafetyConfig::default(),
            yaw: YawConfig::default(),
            setpoints: Vec::new(),
        }
    }
}

/// A scenario that could not be used: where, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    /// Dotted path of the offending key (e.g. `plant.friction.stick_band`).
    pub key: String,
    /// What was wrong and what is allowed.
    pub message: String,
}

impl core::fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}", self.message)
        } else {
            write!(f, "{}: {}", self.key, self.message)
        }
    }
}

impl std::error::Error for ScenarioError {}

fn err(key: &str, message: impl Into<String>) -> ScenarioError {
    ScenarioError {
        key: key.into(),
        message: message.into(),
    }
}

fn positive(key: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(err(key, format!("must be a finite number > 0, got {v}")))
    }
}

fn non_negative(key: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(err(key, format!("must be a finite number >= 0, got {v}")))
    }
}

fn finite(key: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(err(key, format!("must be a finite number, got {v}")))
    }
}

/// Largest accelerometer mounting offset accepted [rad] (the core's rule).
pub use ismc_core::validate::MAX_PITCH_OFFSET_RAD;

/// A core field refusal as a scenario error under `prefix` (e.g. `plant.params`).
pub fn map_field(prefix: &str, e: &InvalidParam) -> ScenarioError {
    err(
        &if prefix.is_empty() {
            e.field.to_string()
        } else {
            format!("{prefix}.{}", e.field)
        },
        e.message().to_string(),
    )
}

/// A refused loop configuration as a scenario error naming the scenario key.
pub fn map_loop(e: LoopConfigError) -> ScenarioError {
    match e {
        LoopConfigError::Controller(c) => map_core("controller", c),
        LoopConfigError::Loop(f)
        | LoopConfigError::Model(f)
        | LoopConfigError::Drive(f)
        | LoopConfigError::Estimator(f)
        | LoopConfigError::Safety(f)
        | LoopConfigError::Reference(f)
        | LoopConfigError::Yaw(f) => map_field(e.section(), &f),
    }
}

impl Scenario {
    /// The controller side of the scenario as one loop configuration.
    pub fn loop_config(&self) -> LoopConfig {
        LoopConfig {
            period_s: self.period_s,
            model: self.model,
            controller: self.controller,
            reference: self.reference,
            drive: self.drive,
            estimator: self.estimator,
            safety: self.safety,
            yaw: self.yaw,
        }
    }

    /// Ticks of start-up gyro calibration (0 with ideal sensors).
    pub fn calibration_ticks(&self) -> u32 {
        match self.sensors {
            Sensors::Ideal => 0,
            Sensors::Modelled { calibration_s, .. } => {
                (calibration_s / self.period_s).round() as u32
            }
        }
    }

    /// Parse a scenario from JSON, naming the key of the first error.
    pub fn from_json(text: &str) -> Result<Self, ScenarioError> {
        // The plain parse is about twice as fast as one that tracks the path; only a text
        // it refuses is parsed again, with the path, to name the key.
        let sc: Scenario = match serde_json::from_str(text) {
            Ok(sc) => sc,
            Err(_) => {
                let de = &mut serde_json::Deserializer::from_str(text);
                serde_path_to_error::deserialize(de).map_err(|e| {
                    let path = e.path().to_string();
                    err(if path == "." { "" } else { &path }, e.inner().to_string())
                })?
            }
        };
        sc.validate()?;
        Ok(sc)
    }

    /// Serialise to JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Number of control ticks in the run.
    pub fn n_ticks(&self) -> usize {
        (self.duration_s / self.period_s).round() as usize
    }

    /// Whether the run can turn or has a heading reference: the yaw loop, a setpoint script,
    /// a heading profile, wheels or motors that differ, or an initial heading or yaw rate.
    pub fn turns(&self) -> bool {
        let p = &self.plant;
        self.yaw.enabled
            || !self.setpoints.is_empty()
            || self.reference.heading != ismc_core::HeadingProfile::Hold
            || p.wheel_radius_scale != [1.0; 2]
            || p.motor_constant_scale != [1.0; 2]
            || p.initial_heading_rad != 0.0
            || p.initial_yaw_rate_radps != 0.0
    }

    /// Check the setpoint script: finite numbers, times `>= 0` and strictly increasing, speeds
    /// and yaw rates within `reference.limits`, and no yaw rate while the yaw loop is off.
    pub fn validate_setpoints(&self) -> Result<(), ScenarioError> {
        let l = &self.reference.limits;
        let mut last = f64::NEG_INFINITY;
        for (i, sp) in self.setpoints.iter().enumerate() {
            let key = |f: &str| format!("setpoints[{i}].{f}");
            non_negative(&key("t_s"), sp.t_s)?;
            finite(&key("v_mps"), sp.v_mps)?;
            finite(&key("omega_radps"), sp.omega_radps)?;
            if sp.t_s <= last {
                return Err(err(
                    &key("t_s"),
                    format!("times must increase strictly, got {} after {last}", sp.t_s),
                ));
            }
            last = sp.t_s;
            if sp.v_mps.abs() > l.max_speed_mps {
                return Err(err(
                    &key("v_mps"),
                    format!(
                        "must be within +-{} m/s (reference.limits.max_speed_mps, the robot \
                         file's drive_limits), got {}",
                        l.max_speed_mps, sp.v_mps
                    ),
                ));
            }
            if sp.omega_radps.abs() > l.max_yaw_rate_radps {
                return Err(err(
                    &key("omega_radps"),
                    format!(
                        "must be within +-{} rad/s (reference.limits.max_yaw_rate_radps, the \
                         robot file's drive_limits), got {}",
                        l.max_yaw_rate_radps, sp.omega_radps
                    ),
                ));
            }
            if !self.yaw.enabled && sp.omega_radps != 0.0 {
                return Err(err(
                    &key("omega_radps"),
                    format!(
                        "must be 0 while the yaw loop is off (yaw.enabled = false), got {}",
                        sp.omega_radps
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Check ranges; errors name the key and what is allowed.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        positive("duration_s", self.duration_s)?;
        positive("period_s", self.period_s)?;
        if self.period_s > 0.1 {
            return Err(err(
                "period_s",
                format!("must be <= 0.1 s, got {}", self.period_s),
            ));
        }
        if self.substeps == 0 || self.substeps > 1000 {
            return Err(err(
                "substeps",
                format!("must be in 1..=1000, got {}", self.substeps),
            ));
        }
        if self.n_ticks() > 50_000_000 {
            return Err(err(
                "duration_s",
                "duration_s / period_s must be at most 5e7 ticks",
            ));
        }
        if self.delay_ticks > 1000 {
            return Err(err("delay_ticks", "must be in 0..=1000"));
        }
        self.loop_config().validate().map_err(map_loop)?;
        self.plant
            .params
            .validate()
            .map_err(|e| map_field("plant.params", &e))?;
        let p = &self.plant;
        finite("plant.slope_rad", p.slope_rad)?;
        if p.slope_rad.abs() >= 0.5 * core::f64::consts::PI {
            return Err(err("plant.slope_rad", "must be in (-pi/2, pi/2)"));
        }
        let f = &p.friction;
        non_negative(
            "plant.friction.joint_viscous_nms_per_rad",
            f.joint_viscous_nms_per_rad,
        )?;
        non_negative("plant.friction.joint_coulomb_nm", f.joint_coulomb_nm)?;
        non_negative(
            "plant.friction.ground_viscous_ns_per_m",
            f.ground_viscous_ns_per_m,
        )?;
        non_negative("plant.friction.ground_coulomb_n", f.ground_coulomb_n)?;
        positive("plant.friction.stick_band", f.stick_band)?;
        positive("plant.friction.stick_relax_s", f.stick_relax_s)?;
        let b = &p.backlash;
        non_negative("plant.backlash.width_rad", b.width_rad)?;
        if b.width_rad > 0.0 {
            positive(
                "plant.backlash.stiffness_nm_per_rad",
                b.stiffness_nm_per_rad,
            )?;
            non_negative("plant.backlash.damping_nms_per_rad", b.damping_nms_per_rad)?;
            positive("plant.backlash.motor_inertia_kgm2", b.motor_inertia_kgm2)?;
        }
        for (i, v) in p.initial_state.iter().enumerate() {
            finite(&format!("plant.initial_state[{i}]"), *v)?;
        }
        for (i, push) in p.pushes.iter().enumerate() {
            let key = format!("plant.pushes[{i}]");
            match *push {
                Push::Force {
                    time_s,
                    force_n,
                    duration_s,
                } => {
                    non_negative(&format!("{key}.time_s"), time_s)?;
                    finite(&format!("{key}.force_n"), force_n)?;
                    positive(&format!("{key}.duration_s"), duration_s)?;
                }
                Push::Impulse {
                    time_s,
                    delta_xdot_mps,
                } => {
                    non_negative(&format!("{key}.time_s"), time_s)?;
                    finite(&format!("{key}.delta_xdot_mps"), delta_xdot_mps)?;
                }
            }
        }
        positive("plant.fall_angle_rad", p.fall_angle_rad)?;
        positive("plant.wheel_base_m", p.wheel_base_m)?;
        positive("plant.yaw_inertia_kgm2", p.yaw_inertia_kgm2)?;
        non_negative("plant.yaw_friction_nms_per_rad", p.yaw_friction_nms_per_rad)?;
        for i in 0..2 {
            for (name, v) in [
                ("wheel_radius_scale", p.wheel_radius_scale[i]),
                ("motor_constant_scale", p.motor_constant_scale[i]),
            ] {
                if !(v.is_finite() && (0.5..=2.0).contains(&v)) {
                    return Err(err(
                        &format!("plant.{name}[{i}]"),
                        format!("must be in [0.5, 2] (a multiple of the nominal), got {v}"),
                    ));
                }
            }
        }
        finite("plant.initial_heading_rad", p.initial_heading_rad)?;
        finite("plant.initial_yaw_rate_radps", p.initial_yaw_rate_radps)?;
        self.validate_setpoints()?;
        if let Actuator::DcMotor {
            motor: m,
            deadband_duty,
            battery_v,
            pwm_resolution_counts,
        } = &self.actuator
        {
            m.validate().map_err(|e| map_field("actuator", &e))?;
            if !(*deadband_duty >= 0.0 && *deadband_duty < 1.0) {
                return Err(err(
                    "actuator.deadband_duty",
                    format!("must be in [0, 1), got {deadband_duty}"),
                ));
            }
            positive("actuator.battery_v", *battery_v)?;
            if *pwm_resolution_counts == 0 {
                return Err(err("actuator.pwm_resolution_counts", "must be >= 1"));
            }
        }
        if let Sensors::Modelled {
            encoder_counts_per_rev,
            gyro_bias_rad_s,
            gyro_z_bias_rad_s,
            gyro_noise_rad_s,
            accel_noise_mps2,
            imu_height_m,
            battery_noise_v,
            calibration_s,
            accel_pitch_offset_rad,
        } = self.sensors
        {
            positive("sensors.encoder_counts_per_rev", encoder_counts_per_rev)?;
            finite("sensors.gyro_bias_rad_s", gyro_bias_rad_s)?;
            finite("sensors.gyro_z_bias_rad_s", gyro_z_bias_rad_s)?;
            non_negative("sensors.gyro_noise_rad_s", gyro_noise_rad_s)?;
            non_negative("sensors.accel_noise_mps2", accel_noise_mps2)?;
            finite("sensors.imu_height_m", imu_height_m)?;
            non_negative("sensors.battery_noise_v", battery_noise_v)?;
            non_negative("sensors.calibration_s", calibration_s)?;
            if !(accel_pitch_offset_rad.is_finite()
                && accel_pitch_offset_rad.abs() <= MAX_PITCH_OFFSET_RAD)
            {
                return Err(err(
                    "sensors.accel_pitch_offset_rad",
                    format!(
                        "must be in [-{MAX_PITCH_OFFSET_RAD}, {MAX_PITCH_OFFSET_RAD}] rad, got \
                         {accel_pitch_offset_rad}"
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Name the controller key behind a core configuration error.
pub fn map_core(prefix: &str, e: ismc_core::ConfigError) -> ScenarioError {
    let field = match e {
        ismc_core::ConfigError::NonFinite(f) | ismc_core::ConfigError::NegativeGain(f) => f,
        ismc_core::ConfigError::NonPositiveEps => "eps",
        ismc_core::ConfigError::ProjectionBlind => "s",
        ismc_core::ConfigError::BadPeriod => "period_s",
        ismc_core::ConfigError::SurfaceBlind => "smc.surface",
        ismc_core::ConfigError::OutOfRange {
            field,
            allowed,
            value,
        } => {
            return ScenarioError {
                key: format!("{prefix}.{field}"),
                message: format!("must be {allowed}, got {value}"),
            }
        }
    };
    ScenarioError {
        key: format!("{prefix}.{field}"),
        message: e.message().into(),
    }
}
