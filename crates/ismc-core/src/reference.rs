//! Reference generation: the planned position/velocity profile and the lean
//! feedforward `theta_r`, `gamma_c` (docs/MODEL.md sections 7-8), the planned heading, and the
//! live velocity setpoint `(v, omega)` shaped by acceleration and jerk limits and integrated
//! into the position and heading references (`docs/ALGORITHMS.md` section 7).

use crate::linalg::sgn;
use crate::model::PhysicalParams;
use crate::validate::{check_limit, positive, InvalidParam};

/// `x` limited to `[-m, m]`: `x.clamp(-m, m)` for a limit `m >= 0`, without its panic on a NaN
/// or negative `m` (a limit set through an unchecked public call passes `x` through).
#[inline]
fn within(x: f64, m: f64) -> f64 {
    if x > m {
        m
    } else if x < -m {
        -m
    } else {
        x
    }
}

/// The planned position profile.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(
    feature = "serde",
    serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)
)]
pub enum Profile {
    /// Stay at the start position.
    Hold,
    /// The paper's profile: constant speed from `start_s` to `end_s`, then hold.
    RampHold {
        /// Start of travel [s].
        start_s: f64,
        /// End of travel [s].
        end_s: f64,
        /// Travel speed [m/s] (negative travels backwards).
        speed_mps: f64,
    },
    /// Trapezoidal velocity profile (triangular when the distance is short).
    Trapezoid {
        /// Start of travel [s].
        start_s: f64,
        /// Signed distance to travel [m].
        distance_m: f64,
        /// Cruise speed limit [m/s], > 0.
        max_speed_mps: f64,
        /// Acceleration limit [m/s^2], > 0.
        max_accel_mps2: f64,
    },
}

/// Lean feedforward: the reference lean `theta_r` and compensation `gamma_c`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(
    feature = "serde",
    serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)
)]
pub enum Feedforward {
    /// `theta_r = 0`, `gamma_c = 0` (the designer does not know the friction).
    None,
    /// Lean into the ground friction while travelling (section 7):
    /// `theta_r = asin(r f_r(v_d) / (m_p g l))`, `gamma_c = -(A43/B4) theta_r`.
    Travel {
        /// Viscous ground-friction coefficient the designer assumes [N s/m].
        ground_viscous_ns_per_m: f64,
        /// Coulomb ground-friction force the designer assumes [N].
        ground_coulomb_n: f64,
    },
    /// A constant `theta_r` [rad] and `gamma_c` [N m], e.g. from a measured
    /// equilibrium lean on a slope: `gamma_c = (k3 - A43/B4) theta_e`.
    Constant {
        /// Reference lean [rad].
        theta_r_rad: f64,
        /// Compensation torque [N m].
        gamma_c_nm: f64,
    },
}

/// The planned heading (the yaw loop's reference before any live yaw-rate setpoint).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(
    feature = "serde",
    serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)
)]
pub enum HeadingProfile {
    /// Keep the heading the robot started with (0 rad).
    Hold,
    /// Step the heading reference to `heading_rad` at `time_s` (a step-response test).
    Step {
        /// When the step happens [s].
        time_s: f64,
        /// The heading reference from then on [rad], counter-clockwise (left) positive.
        heading_rad: f64,
    },
}

/// Limits of the live velocity setpoint (`BalanceLoop::set_velocity`) and its deadman: the
/// robot file's `[drive_limits]`. SI units; every limit is `> 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct SetpointLimits {
    /// Largest |v| of a setpoint [m/s]; a larger live setpoint is clamped to it.
    pub max_speed_mps: f64,
    /// Largest |dv/dt| of the shaped speed [m/s^2].
    pub max_accel_mps2: f64,
    /// Largest |d^2v/dt^2| of the shaped speed [m/s^3].
    pub max_jerk_mps3: f64,
    /// Largest |omega| of a setpoint [rad/s]; a larger live setpoint is clamped to it.
    pub max_yaw_rate_radps: f64,
    /// Largest |d omega/dt| of the shaped yaw rate [rad/s^2].
    pub max_yaw_accel_radps2: f64,
    /// Largest |d^2 omega/dt^2| of the shaped yaw rate [rad/s^3].
    pub max_yaw_jerk_radps3: f64,
    /// Time without a new setpoint after which the setpoint becomes `(0, 0)` [s] (the shaped
    /// speeds then ramp to zero within the limits above).
    pub deadman_s: f64,
}

impl Default for SetpointLimits {
    /// The default robot's `[drive_limits]` (`python/twmr/robots/default.toml`): 0.5 m/s,
    /// 0.5 m/s^2, 2 m/s^3, 2 rad/s, 4 rad/s^2, 20 rad/s^3, deadman 0.5 s [assumed].
    fn default() -> Self {
        Self {
            max_speed_mps: 0.5,
            max_accel_mps2: 0.5,
            max_jerk_mps3: 2.0,
            max_yaw_rate_radps: 2.0,
            max_yaw_accel_radps2: 4.0,
            max_yaw_jerk_radps3: 20.0,
            deadman_s: 0.5,
        }
    }
}

impl SetpointLimits {
    /// Check the ranges; the error names the field (`limits.<field>`) and what is allowed.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        positive("limits.max_speed_mps", self.max_speed_mps)?;
        positive("limits.max_accel_mps2", self.max_accel_mps2)?;
        positive("limits.max_jerk_mps3", self.max_jerk_mps3)?;
        positive("limits.max_yaw_rate_radps", self.max_yaw_rate_radps)?;
        positive("limits.max_yaw_accel_radps2", self.max_yaw_accel_radps2)?;
        positive("limits.max_yaw_jerk_radps3", self.max_yaw_jerk_radps3)?;
        positive("limits.deadman_s", self.deadman_s)
    }
}

/// Reference generator configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct ReferenceConfig {
    /// Position at which the profile starts [m].
    pub start_position_m: f64,
    /// Planned profile.
    pub profile: Profile,
    /// Forward-only travel: while the plan moves, the position reference is
    /// never behind the measured position, so the position error never asks
    /// the wheels to reverse against the direction of travel.
    pub forward_only: bool,
    /// Lean feedforward.
    pub feedforward: Feedforward,
    /// Planned heading.
    pub heading: HeadingProfile,
    /// Limits of the live velocity setpoint and its deadman.
    pub limits: SetpointLimits,
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        Self {
            start_position_m: 0.0,
            profile: Profile::Hold,
            forward_only: false,
            feedforward: Feedforward::None,
            heading: HeadingProfile::Hold,
            limits: SetpointLimits::default(),
        }
    }
}

impl ReferenceConfig {
    /// Check the setpoint limits and the heading profile; the error names the field.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        self.limits.validate()?;
        if let HeadingProfile::Step {
            time_s,
            heading_rad,
        } = self.heading
        {
            check_limit(
                "heading.time_s",
                "must be a finite number",
                time_s,
                time_s.is_finite(),
            )?;
            check_limit(
                "heading.heading_rad",
                "must be a finite number",
                heading_rad,
                heading_rad.is_finite(),
            )?;
        }
        Ok(())
    }
}

/// One sample of the reference.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefSample {
    /// Reference state `[x_d, xdot_d, theta_r, 0]` (planned profile plus the live setpoint).
    pub x_ref: [f64; 4],
    /// Compensation torque `gamma_c` [N m].
    pub gamma_c: f64,
    /// Heading reference `psi_d` [rad] (planned heading plus the integrated live yaw rate).
    pub heading_rad: f64,
    /// Yaw-rate reference `omega_d` [rad/s] (the shaped live yaw rate).
    pub yaw_rate_radps: f64,
    /// Yaw acceleration of the reference `domega_d/dt` [rad/s^2] (for the yaw feedforward).
    pub yaw_accel_radps2: f64,
    /// Acceleration of the live speed reference [m/s^2] (0 without a live setpoint).
    pub accel_mps2: f64,
}

/// One channel of the live setpoint: the shaped value and its rate, shaped toward a target
/// within a rate (acceleration) and a jerk limit (`docs/ALGORITHMS.md` section 7.1).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Shaper {
    /// Shaped value (speed [m/s] or yaw rate [rad/s]).
    pub value: f64,
    /// Its rate of change (acceleration [m/s^2] or yaw acceleration [rad/s^2]).
    pub rate: f64,
    /// Integral of `value` since the generator started (position [m] or heading [rad]).
    pub integral: f64,
}

impl Shaper {
    /// One tick of length `dt` toward `target`, with `|rate| <= rate_max` and
    /// `|d rate/dt| <= jerk_max`:
    ///
    /// ```text
    /// e = target - value
    /// if |e| <= jerk_max dt^2 and |e - rate dt| <= jerk_max dt^2 and |rate| <= jerk_max dt:
    ///     rate = e / dt, value = target          (arrived; the tick after, rate = 0)
    /// else:
    ///     rate_want = sgn(e) min(rate_max, sqrt(2 jerk_max |e|))   (can still stop on target)
    ///     rate += clamp(rate_want - rate, -jerk_max dt, jerk_max dt)
    ///     value += rate dt
    /// integral += value dt
    /// ```
    #[inline]
    pub fn step(&mut self, target: f64, rate_max: f64, jerk_max: f64, dt: f64) {
        let e = target - self.value;
        let dj = jerk_max * dt;
        let djt = dj * dt;
        // arrive when the last step to the target keeps the jerk: the step's rate e/dt within
        // dj of the rate before it and of the 0 after it
        if libm::fabs(e) <= djt
            && libm::fabs(e - self.rate * dt) <= djt
            && libm::fabs(self.rate) <= dj
        {
            // the rate is the step actually taken (0 once it stands on the target)
            self.rate = e / dt;
            self.value = target;
        } else {
            let want = libm::sqrt(2.0 * jerk_max * libm::fabs(e));
            let want = sgn(e) * if want < rate_max { want } else { rate_max };
            self.rate += within(want - self.rate, dj);
            self.value += self.rate * dt;
        }
        self.integral += self.value * dt;
    }

    /// True when the channel is at rest at zero (nothing left to shape).
    #[inline]
    pub fn at_rest(&self) -> bool {
        self.value == 0.0 && self.rate == 0.0
    }
}

/// The live velocity setpoint and its shaped speed and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LiveSetpoint {
    /// The setpoint asked for, after clamping `(v [m/s], omega [rad/s])`.
    pub target: (f64, f64),
    /// Loop time of the last setpoint [s].
    pub last_s: f64,
    /// True once any setpoint has arrived.
    pub active: bool,
    /// True while the deadman holds the target at `(0, 0)`.
    pub deadman: bool,
    /// The shaped speed, with its acceleration and integral (the live position offset).
    pub speed: Shaper,
    /// The shaped yaw rate, with its acceleration and integral (the live heading offset).
    pub yaw: Shaper,
}

/// Travel lean for a speed (section 7): `asin(r f_r(v) / (m_p g l))` [rad],
/// clamped to the physically meaningful range of `asin`.
pub fn theta_r_travel(
    model: &PhysicalParams,
    speed_mps: f64,
    ground_viscous_ns_per_m: f64,
    ground_coulomb_n: f64,
) -> f64 {
    let f_r = ground_viscous_ns_per_m * speed_mps + ground_coulomb_n * sgn(speed_mps);
    let arg =
        model.wheel_radius_m * f_r / (model.body_mass_kg * model.gravity_mps2 * model.com_height_m);
    libm::asin(arg.clamp(-1.0, 1.0))
}

/// Travel lean for a speed and an acceleration: the steady lean of equations (1), (2) with
/// `thetadd = 0`, `asin((r f_r(v) + (a r + b) a_d) / (b g))` [rad], clamped to the range of
/// `asin`. With `a_d = 0` it is [`theta_r_travel`]'s closed form.
pub fn theta_r_drive(
    model: &PhysicalParams,
    speed_mps: f64,
    accel_mps2: f64,
    ground_viscous_ns_per_m: f64,
    ground_coulomb_n: f64,
) -> f64 {
    let f_r = ground_viscous_ns_per_m * speed_mps + ground_coulomb_n * sgn(speed_mps);
    let r = model.wheel_radius_m;
    let arg =
        (r * f_r + (model.a() * r + model.b()) * accel_mps2) / (model.b() * model.gravity_mps2);
    libm::asin(arg.clamp(-1.0, 1.0))
}

/// Evaluates the reference each tick. No allocation.
#[derive(Debug, Clone)]
pub struct ReferenceGenerator {
    cfg: ReferenceConfig,
    model: PhysicalParams,
    a43_over_b4: f64,
    period_s: f64,
    live: LiveSetpoint,
}

impl ReferenceGenerator {
    /// Build a generator for the designer's model. The live setpoint is shaped with a period of
    /// 1 ms until [`ReferenceGenerator::set_period`] says otherwise.
    pub fn new(cfg: ReferenceConfig, model: PhysicalParams) -> Self {
        Self {
            cfg,
            a43_over_b4: model.a43_over_b4(),
            model,
            period_s: 0.001,
            live: LiveSetpoint::default(),
        }
    }

    /// The loop period the live setpoint is shaped and integrated at [s].
    pub fn set_period(&mut self, period_s: f64) {
        self.period_s = period_s;
    }

    /// The configuration in use.
    pub fn config(&self) -> &ReferenceConfig {
        &self.cfg
    }

    /// A live velocity setpoint `(v_mps [m/s], omega_radps [rad/s])` arriving at loop time
    /// `t_s` [s]. Non-finite values are refused (nothing changes); values beyond
    /// [`SetpointLimits::max_speed_mps`] / [`SetpointLimits::max_yaw_rate_radps`] are clamped
    /// to them. Each call refreshes the deadman.
    pub fn set_velocity(
        &mut self,
        v_mps: f64,
        omega_radps: f64,
        t_s: f64,
    ) -> Result<(), InvalidParam> {
        check_limit(
            "v_mps",
            "must be a finite number [m/s]",
            v_mps,
            v_mps.is_finite(),
        )?;
        check_limit(
            "omega_radps",
            "must be a finite number [rad/s]",
            omega_radps,
            omega_radps.is_finite(),
        )?;
        check_limit("t_s", "must be a finite number [s]", t_s, t_s.is_finite())?;
        let l = &self.cfg.limits;
        self.live.target = (
            within(v_mps, l.max_speed_mps),
            within(omega_radps, l.max_yaw_rate_radps),
        );
        self.live.last_s = t_s;
        self.live.active = true;
        self.live.deadman = false;
        Ok(())
    }

    /// The live setpoint and its shaped state.
    pub fn live(&self) -> &LiveSetpoint {
        &self.live
    }

    /// Advance the live setpoint by one period at loop time `t_s` [s]: the deadman check
    /// (`t_s - last >= deadman_s` sets the target to `(0, 0)`), then one [`Shaper::step`] per
    /// channel. Nothing happens before the first setpoint.
    #[inline]
    pub fn advance_live(&mut self, t_s: f64) {
        if !self.live.active {
            return;
        }
        let l = self.cfg.limits;
        if t_s - self.live.last_s >= l.deadman_s {
            self.live.deadman = true;
            self.live.target = (0.0, 0.0);
        }
        let dt = self.period_s;
        self.live
            .speed
            .step(self.live.target.0, l.max_accel_mps2, l.max_jerk_mps3, dt);
        self.live.yaw.step(
            self.live.target.1,
            l.max_yaw_accel_radps2,
            l.max_yaw_jerk_radps3,
            dt,
        );
    }

    /// Planned heading [rad] at time `t_s`.
    #[inline]
    pub fn plan_heading(&self, t_s: f64) -> f64 {
        match self.cfg.heading {
            HeadingProfile::Hold => 0.0,
            HeadingProfile::Step {
                time_s,
                heading_rad,
            } => {
                if t_s >= time_s {
                    heading_rad
                } else {
                    0.0
                }
            }
        }
    }

    /// Follow `cfg` from now on, for the same model: what `ReferenceGenerator::new(cfg,
    /// model)` would be, without computing the model's constants again (a soft-float MCU
    /// pays thousands of cycles for them when its balance failsafe starts a hold).
    pub fn set_config(&mut self, cfg: ReferenceConfig) {
        self.cfg = cfg;
    }

    /// Forget the live setpoint (no setpoint, nothing shaped: the references are the plan's).
    pub fn clear_live(&mut self) {
        self.live = LiveSetpoint::default();
    }

    /// Planned position [m] and velocity [m/s] at time `t_s`.
    pub fn plan(&self, t_s: f64) -> (f64, f64) {
        let x0 = self.cfg.start_position_m;
        match self.cfg.profile {
            Profile::Hold => (x0, 0.0),
            Profile::RampHold {
                start_s,
                end_s,
                speed_mps,
            } => {
                if t_s <= start_s {
                    (x0, 0.0)
                } else if t_s < end_s {
                    (x0 + speed_mps * (t_s - start_s), speed_mps)
                } else {
                    (x0 + speed_mps * (end_s - start_s), 0.0)
                }
            }
            Profile::Trapezoid {
                start_s,
                distance_m,
                max_speed_mps,
                max_accel_mps2,
            } => {
                let dir = sgn(distance_m);
                let dist = libm::fabs(distance_m);
                let mut t_acc = max_speed_mps / max_accel_mps2;
                let mut v_peak = max_speed_mps;
                if max_accel_mps2 * t_acc * t_acc > dist {
                    v_peak = libm::sqrt(dist * max_accel_mps2);
                    t_acc = v_peak / max_accel_mps2;
                }
                let d_acc = 0.5 * max_accel_mps2 * t_acc * t_acc;
                let t_cruise = if v_peak > 0.0 {
                    (dist - 2.0 * d_acc) / v_peak
                } else {
                    0.0
                };
                let t = t_s - start_s;
                let (pos, vel) = if t <= 0.0 {
                    (0.0, 0.0)
                } else if t < t_acc {
                    (0.5 * max_accel_mps2 * t * t, max_accel_mps2 * t)
                } else if t < t_acc + t_cruise {
                    (d_acc + v_peak * (t - t_acc), v_peak)
                } else if t < 2.0 * t_acc + t_cruise {
                    let td = 2.0 * t_acc + t_cruise - t;
                    (dist - 0.5 * max_accel_mps2 * td * td, max_accel_mps2 * td)
                } else {
                    (dist, 0.0)
                };
                (x0 + dir * pos, dir * vel)
            }
        }
    }

    /// The reference at time `t_s` given the measured state `x_meas` (used by
    /// the forward-only mode): the plan plus the live setpoint's shaped state as it stands
    /// (advance it first with [`ReferenceGenerator::advance_live`]).
    // always inlined: a caller compiled for other instructions (ismc-sim's AVX2 run) compiles
    // only what it inlines for them (benches/README.md, "18 Dec")
    #[inline(always)]
    pub fn sample(&self, t_s: f64, x_meas: &[f64; 4]) -> RefSample {
        if self.live.active {
            return self.sample_live(t_s, x_meas);
        }
        let (mut x_d, v_d) = self.plan(t_s);
        if self.cfg.forward_only {
            let ahead = (v_d > 0.0 && x_meas[0] > x_d) || (v_d < 0.0 && x_meas[0] < x_d);
            if ahead {
                x_d = x_meas[0];
            }
        }
        let (theta_r, gamma_c) = match self.cfg.feedforward {
            Feedforward::None => (0.0, 0.0),
            Feedforward::Travel {
                ground_viscous_ns_per_m,
                ground_coulomb_n,
            } => {
                let th =
                    theta_r_travel(&self.model, v_d, ground_viscous_ns_per_m, ground_coulomb_n);
                (th, -self.a43_over_b4 * th)
            }
            Feedforward::Constant {
                theta_r_rad,
                gamma_c_nm,
            } => (theta_r_rad, gamma_c_nm),
        };
        RefSample {
            x_ref: [x_d, v_d, theta_r, 0.0],
            gamma_c,
            heading_rad: self.plan_heading(t_s),
            ..RefSample::default()
        }
    }

    /// [`ReferenceGenerator::sample`] with a live setpoint: the plan plus the shaped speed and
    /// yaw rate and their integrals, the travel lean with the shaped acceleration. Out of line,
    /// so that the planned-only sample (the batch lanes, the MCU's failsafe hold) stays as small
    /// as it was.
    #[inline(never)]
    fn sample_live(&self, t_s: f64, x_meas: &[f64; 4]) -> RefSample {
        let (mut x_d, mut v_d) = self.plan(t_s);
        x_d += self.live.speed.integral;
        v_d += self.live.speed.value;
        if self.cfg.forward_only {
            let ahead = (v_d > 0.0 && x_meas[0] > x_d) || (v_d < 0.0 && x_meas[0] < x_d);
            if ahead {
                x_d = x_meas[0];
            }
        }
        let (theta_r, gamma_c) = match self.cfg.feedforward {
            Feedforward::None => (0.0, 0.0),
            Feedforward::Travel {
                ground_viscous_ns_per_m,
                ground_coulomb_n,
            } => {
                let th = theta_r_drive(
                    &self.model,
                    v_d,
                    self.live.speed.rate,
                    ground_viscous_ns_per_m,
                    ground_coulomb_n,
                );
                (th, -self.a43_over_b4 * th)
            }
            Feedforward::Constant {
                theta_r_rad,
                gamma_c_nm,
            } => (theta_r_rad, gamma_c_nm),
        };
        RefSample {
            x_ref: [x_d, v_d, theta_r, 0.0],
            gamma_c,
            heading_rad: self.plan_heading(t_s) + self.live.yaw.integral,
            yaw_rate_radps: self.live.yaw.value,
            yaw_accel_radps2: self.live.yaw.rate,
            accel_mps2: self.live.speed.rate,
        }
    }
}

impl ReferenceGenerator {
    /// Whether the planned position profile is a [`Profile::Hold`]. With no live setpoint,
    /// [`ReferenceGenerator::sample`] then gives the same `x_ref` and `gamma_c` at every time
    /// and for every measured state: the planned velocity is 0, so the forward-only rule never
    /// moves the position and the travel feedforward is that of standing still. The batch
    /// (`ismc_sim::batch`, which gives no live setpoint) samples such a generator once.
    pub fn is_hold(&self) -> bool {
        matches!(self.cfg.profile, Profile::Hold)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn unchecked_limits_never_panic_the_shaper() {
        // `f64::clamp` panics on a NaN or inverted bound; the control step must not
        for (rate, jerk) in [(0.5, f64::NAN), (f64::NAN, 2.0), (-1.0, -3.0)] {
            let mut sh = super::Shaper::default();
            for _ in 0..10 {
                sh.step(1.0, rate, jerk, 0.001);
            }
        }
        // and within a valid limit it is the clamp, bit for bit
        for x in [-3.0, -0.7, 0.0, 0.3, 2.5] {
            assert_eq!(
                super::within(x, 1.5).to_bits(),
                x.clamp(-1.5, 1.5).to_bits()
            );
        }
    }

    use super::*;

    #[test]
    fn paper_ramp_reaches_1_2_m() {
        let cfg = ReferenceConfig {
            profile: Profile::RampHold {
                start_s: 3.0,
                end_s: 15.0,
                speed_mps: 0.1,
            },
            ..Default::default()
        };
        let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
        assert_eq!(g.plan(2.0), (0.0, 0.0));
        let (x, v) = g.plan(9.0);
        assert!((x - 0.6).abs() < 1e-12 && v == 0.1);
        let (x, v) = g.plan(20.0);
        assert!((x - 1.2).abs() < 1e-12 && v == 0.0);
    }

    #[test]
    fn trapezoid_closed_form() {
        let cfg = ReferenceConfig {
            profile: Profile::Trapezoid {
                start_s: 1.0,
                distance_m: 1.0,
                max_speed_mps: 0.5,
                max_accel_mps2: 0.25,
            },
            ..Default::default()
        };
        let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
        // t_acc = 2 s, d_acc = 0.5 m, so no cruise: triangular at v_peak = 0.5
        assert!((g.plan(3.0).0 - 0.5).abs() < 1e-12);
        assert!((g.plan(3.0).1 - 0.5).abs() < 1e-12);
        assert!((g.plan(5.0).0 - 1.0).abs() < 1e-12);
        assert!((g.plan(9.0).0 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn travel_lean_is_paper_value() {
        let m = PhysicalParams::default();
        let th = theta_r_travel(&m, 0.1, 0.5, 1.0);
        assert!((th - 0.0412).abs() < 5e-5);
    }

    #[test]
    fn forward_only_never_behind_measured() {
        let cfg = ReferenceConfig {
            profile: Profile::RampHold {
                start_s: 0.0,
                end_s: 10.0,
                speed_mps: 0.1,
            },
            forward_only: true,
            ..Default::default()
        };
        let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
        let s = g.sample(1.0, &[0.3, 0.0, 0.0, 0.0]);
        assert_eq!(s.x_ref[0], 0.3);
        let s = g.sample(1.0, &[0.05, 0.0, 0.0, 0.0]);
        assert!((s.x_ref[0] - 0.1).abs() < 1e-12);
    }

    #[test]
    fn a_hold_samples_the_same_at_every_time_and_state() {
        // the property the batch relies on to sample a Hold once: the oracle is the sample
        // at t = 0 from the upright state, against other times and states, for every
        // feedforward and both forward_only settings (x_ref and gamma_c, bit for bit)
        let feedforwards = [
            Feedforward::None,
            Feedforward::Travel {
                ground_viscous_ns_per_m: 0.7,
                ground_coulomb_n: 0.3,
            },
            Feedforward::Constant {
                theta_r_rad: 0.01,
                gamma_c_nm: -0.02,
            },
        ];
        for ff in feedforwards {
            for forward_only in [false, true] {
                let cfg = ReferenceConfig {
                    profile: Profile::Hold,
                    forward_only,
                    feedforward: ff,
                    ..Default::default()
                };
                let cfg = ReferenceConfig {
                    start_position_m: 0.25,
                    ..cfg
                };
                let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
                assert!(g.is_hold());
                let first = g.sample(0.0, &[0.0; 4]);
                for (t, x) in [(0.5, 1.0), (3.0, -2.0), (1e4, 0.25), (7.0, f64::NAN)] {
                    let s = g.sample(t, &[x, 0.3, -0.1, 2.0]);
                    for j in 0..4 {
                        assert_eq!(s.x_ref[j].to_bits(), first.x_ref[j].to_bits(), "{ff:?}");
                    }
                    assert_eq!(s.gamma_c.to_bits(), first.gamma_c.to_bits());
                }
            }
        }
        let moving = ReferenceConfig {
            profile: Profile::RampHold {
                start_s: 1.0,
                end_s: 2.0,
                speed_mps: 0.1,
            },
            ..Default::default()
        };
        let g = ReferenceGenerator::new(moving, PhysicalParams::default());
        assert!(!g.is_hold());
        assert_ne!(
            g.sample(0.0, &[0.0; 4]).x_ref,
            g.sample(1.5, &[0.0; 4]).x_ref
        );
    }
}
