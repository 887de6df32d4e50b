//! Torque to PWM duty for the two DC motors: torque split, motor model with
//! back-EMF, battery-voltage compensation, deadband compensation, clamping
//! and quantisation to PWM counts.

use crate::linalg::half;
use crate::validate::{
    at_least_one, fraction, fraction_below_one, non_negative, positive, unit_sign, InvalidParam,
};

/// A DC gear-motor, one per wheel (datasheet-style numbers, SI).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct MotorParams {
    /// Winding resistance `R` [ohm].
    pub resistance_ohm: f64,
    /// Torque constant `K_t` at the motor shaft [N m / A].
    pub torque_constant_nm_per_a: f64,
    /// Back-EMF constant `K_e` at the motor shaft [V s / rad].
    pub back_emf_v_s_per_rad: f64,
    /// Gear ratio `N` (motor turns per wheel turn).
    pub gear_ratio: f64,
    /// Gearbox efficiency in (0, 1].
    pub gear_efficiency: f64,
}

impl Default for MotorParams {
    /// The default robot's motor (`python/twmr/robots/default.toml`, `[motor]`): a 12 V 30:1
    /// 37 mm brushed gear-motor (Pololu 37D class: stall 5.5 A, 1.37 N m at the output,
    /// 330 rpm free), `R = 12/5.5`, `K_t = 1.37/(30 * 5.5)`, `K_e = 12/(330 * 30 * 2 pi / 60)`,
    /// to the five significant figures the robot file prints (a test holds the two equal).
    fn default() -> Self {
        Self {
            resistance_ohm: 2.1818,
            torque_constant_nm_per_a: 0.0083030,
            back_emf_v_s_per_rad: 0.011575,
            gear_ratio: 30.0,
            gear_efficiency: 1.0,
        }
    }
}

impl MotorParams {
    /// A motor from its datasheet: supply `voltage_v` [V], `stall_current_a` [A],
    /// `stall_torque_out_nm` at the gearbox output [N m], `free_speed_out_rpm` at the output
    /// [rpm] and `gear_ratio`. `R = V / I_stall`, `K_t = tau_stall / (N I_stall)` (the
    /// gearbox efficiency folded into `K_t`, so `gear_efficiency` is 1),
    /// `K_e = V / (omega_free N)`.
    pub fn from_datasheet(
        voltage_v: f64,
        stall_current_a: f64,
        stall_torque_out_nm: f64,
        free_speed_out_rpm: f64,
        gear_ratio: f64,
    ) -> Self {
        let free_rad_s = free_speed_out_rpm * core::f64::consts::PI / 30.0;
        Self {
            resistance_ohm: voltage_v / stall_current_a,
            torque_constant_nm_per_a: stall_torque_out_nm / (gear_ratio * stall_current_a),
            back_emf_v_s_per_rad: voltage_v / (free_rad_s * gear_ratio),
            gear_ratio,
            gear_efficiency: 1.0,
        }
    }

    /// Check the ranges; the error names the field (`motor.<field>`) and what is allowed.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        positive("motor.resistance_ohm", self.resistance_ohm)?;
        positive(
            "motor.torque_constant_nm_per_a",
            self.torque_constant_nm_per_a,
        )?;
        non_negative("motor.back_emf_v_s_per_rad", self.back_emf_v_s_per_rad)?;
        positive("motor.gear_ratio", self.gear_ratio)?;
        fraction("motor.gear_efficiency", self.gear_efficiency)
    }
}

/// How torque commands become PWM duty.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct DriveConfig {
    /// The motor model used for the inversion.
    pub motor: MotorParams,
    /// Largest |duty| commanded, in (0, 1].
    pub duty_max: f64,
    /// Duty added in the direction of motion to cross the driver/motor
    /// deadband (calibrated), in [0, 1).
    pub deadband_duty: f64,
    /// PWM counts at full duty (timer top), >= 1.
    pub pwm_resolution_counts: u32,
    /// Divide by the measured battery voltage (true) or by `nominal_battery_v`.
    pub battery_compensation: bool,
    /// Battery voltage assumed without compensation [V].
    pub nominal_battery_v: f64,
    /// Include the back-EMF term `K_e omega_m` in the voltage.
    pub back_emf_compensation: bool,
    /// Sign of each motor channel `[left, right]`: +1 when a positive duty turns the wheel
    /// forward, -1 when the motor is wired reversed (from `twmr calibrate`). Applied last, to
    /// the duty and the counts.
    pub motor_sign: [f64; 2],
}

impl Default for DriveConfig {
    /// The default robot's drive (`python/twmr/robots/default.toml`, `[driver]` and
    /// `[battery]`): TB6612FNG, 1000 PWM counts, duty_max 0.95, deadband 0.03, 3S LiPo 11.1 V.
    fn default() -> Self {
        Self {
            motor: MotorParams::default(),
            duty_max: 0.95,
            deadband_duty: 0.03,
            pwm_resolution_counts: 1000,
            battery_compensation: true,
            nominal_battery_v: 11.1,
            back_emf_compensation: true,
            motor_sign: [1.0, 1.0],
        }
    }
}

impl DriveConfig {
    /// Check the ranges; the error names the field and what is allowed.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        self.motor.validate()?;
        fraction("duty_max", self.duty_max)?;
        fraction_below_one("deadband_duty", self.deadband_duty)?;
        if self.deadband_duty >= self.duty_max {
            return Err(InvalidParam {
                field: "deadband_duty",
                allowed: "must be below duty_max",
                value: self.deadband_duty,
            });
        }
        at_least_one("pwm_resolution_counts", self.pwm_resolution_counts)?;
        positive("nominal_battery_v", self.nominal_battery_v)?;
        unit_sign("motor_sign[0]", self.motor_sign[0])?;
        unit_sign("motor_sign[1]", self.motor_sign[1])
    }
}

/// The drive command for both wheels.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DutyCommand {
    /// Per-wheel torque `[left, right]` [N m], positive forward.
    pub wheel_torque_nm: [f64; 2],
    /// Per-motor voltage asked for `[left, right]` [V], positive forward (before the motor
    /// sign).
    pub voltage_v: [f64; 2],
    /// Duty after deadband compensation and clamping, in [-duty_max, duty_max], as the
    /// channel sees it (with [`DriveConfig::motor_sign`] applied).
    pub duty: [f64; 2],
    /// Duty as integer PWM counts (sign gives the channel's direction).
    pub counts: [i32; 2],
    /// True when either side was clamped at `duty_max`.
    pub saturated: bool,
}

impl DriveConfig {
    /// Map a total torque `u_nm` [N m] and a yaw differential `yaw_nm` [N m]
    /// (right minus left, default 0) to duty. `wheel_speed_rad_s` is each
    /// wheel's speed relative to the body [rad/s] (for back-EMF),
    /// `battery_v` the measured battery voltage [V].
    #[inline]
    pub fn torque_to_duty(
        &self,
        u_nm: f64,
        yaw_nm: f64,
        wheel_speed_rad_s: [f64; 2],
        battery_v: f64,
    ) -> DutyCommand {
        self.torque_to_duty_with(
            self.volts_per_wheel_nm(),
            u_nm,
            yaw_nm,
            wheel_speed_rad_s,
            battery_v,
        )
    }

    /// The winding voltage per newton metre of wheel torque, `R / (k_t N eta)` [V/(N m)]: a
    /// constant of the configuration, which [`crate::BalanceLoop`] computes once (a soft-float
    /// MCU pays three multiplies and a division for it otherwise).
    #[inline]
    pub fn volts_per_wheel_nm(&self) -> f64 {
        let m = &self.motor;
        m.resistance_ohm / (m.torque_constant_nm_per_a * m.gear_ratio * m.gear_efficiency)
    }

    /// The largest total torque the drive can command at rest [N m]: both wheels at
    /// `duty_max` less the dead-band compensation, on the nominal battery, with no back-EMF
    /// (the stall torque the robot file's motor, driver and battery allow):
    /// `2 (duty_max - deadband_duty) nominal_battery_v / volts_per_wheel_nm`.
    pub fn stall_torque_nm(&self) -> f64 {
        2.0 * (self.duty_max - self.deadband_duty) * self.nominal_battery_v
            / self.volts_per_wheel_nm()
    }

    /// The yaw torque that fits beside the pitch torque (balance priority): `yaw_nm` itself
    /// when both wheels' duties stay within `duty_max` with it, else the `y` of the same sign
    /// and the largest `|y| <= |yaw_nm|` for which they do, and 0 when the pitch torque `u_nm`
    /// alone saturates a wheel (the pitch torque is never reduced for the yaw). Inputs as
    /// [`DriveConfig::torque_to_duty_with`]. With the duty before the deadband
    /// `p_L = c_L - g y`, `p_R = c_R + g y`, `c_i = (V/Nm u/2 + K_e N omega_i) / V_batt`,
    /// `g = V/Nm / (2 V_batt)`, each wheel fits when `|p_i| <= duty_max - deadband - 1e-9`:
    /// `g y` within `[max(c_L - m, -m - c_R), min(c_L + m, m - c_R)]`, a division only when it
    /// yields. A non-finite input gives 0 (never a panic).
    #[inline]
    pub fn yaw_that_fits(
        &self,
        volts_per_wheel_nm: f64,
        u_nm: f64,
        yaw_nm: f64,
        wheel_speed_rad_s: [f64; 2],
        battery_v: f64,
    ) -> f64 {
        let supply = self.supply_v(battery_v);
        let inv_supply = 1.0 / supply;
        let base = volts_per_wheel_nm * half(u_nm);
        let mut c = [0.0; 2];
        for (i, ci) in c.iter_mut().enumerate() {
            *ci = (base + self.emf_compensation_v(wheel_speed_rad_s[i])) * inv_supply;
        }
        let g = half(volts_per_wheel_nm * inv_supply);
        let room = self.duty_max - self.deadband_duty - 1e-9;
        // feasible g y (in duty): |c_L - g y| <= room and |c_R + g y| <= room
        let (lo_l, hi_l) = (c[0] - room, c[0] + room);
        let (lo_r, hi_r) = (-room - c[1], room - c[1]);
        let lo = if lo_l > lo_r { lo_l } else { lo_r };
        let hi = if hi_l < hi_r { hi_l } else { hi_r };
        let want = g * yaw_nm;
        // NaN anywhere fails these comparisons: no yaw
        if !(lo <= 0.0 && hi >= 0.0 && want.is_finite()) {
            0.0
        } else if want < lo {
            lo / g
        } else if want > hi {
            hi / g
        } else {
            yaw_nm
        }
    }

    /// The back-EMF the duty adds for a wheel turning at `wheel_speed_rad_s` [V]: `K_e N omega`
    /// with back-EMF compensation on, else 0.
    #[inline]
    fn emf_compensation_v(&self, wheel_speed_rad_s: f64) -> f64 {
        if self.back_emf_compensation {
            self.motor.back_emf_v_s_per_rad * (self.motor.gear_ratio * wheel_speed_rad_s)
        } else {
            0.0
        }
    }

    /// The supply voltage the duty is computed for [V]: the measured `battery_v` with battery
    /// compensation on and a reading that is a positive number, else the nominal battery.
    #[inline]
    fn supply_v(&self, battery_v: f64) -> f64 {
        if self.battery_compensation && battery_v.is_finite() && battery_v > 0.0 {
            battery_v
        } else {
            self.nominal_battery_v
        }
    }

    /// One wheel of [`DriveConfig::torque_to_duty_with`]: its torque `wheel_nm` [N m] at
    /// `wheel_speed_rad_s` [rad/s] relative to the body, motor `i`, with `1 / supply` [1/V]
    /// and the PWM top count. Returns `(voltage [V], duty, counts, saturated)`.
    // always inlined: a caller compiled for other instructions (ismc-sim's AVX2 run) compiles
    // only what it inlines for them (benches/README.md, "18 Dec")
    #[inline(always)]
    fn wheel_duty(
        &self,
        volts_per_wheel_nm: f64,
        wheel_nm: f64,
        wheel_speed_rad_s: f64,
        i: usize,
        inv_supply: f64,
        top: f64,
    ) -> (f64, f64, i32, bool) {
        let v = volts_per_wheel_nm * wheel_nm + self.emf_compensation_v(wheel_speed_rad_s);
        let mut saturated = false;
        let mut d = v * inv_supply;
        if d != 0.0 {
            // `sgn(d) * deadband_duty` without the multiply: the deadband with d's sign
            // (a NaN d adds a NaN or nothing: it is zeroed below either way)
            d += if d > 0.0 {
                self.deadband_duty
            } else if d < 0.0 {
                -self.deadband_duty
            } else {
                0.0
            };
        }
        if !d.is_finite() {
            d = 0.0;
        }
        if d > self.duty_max {
            d = self.duty_max;
            saturated = true;
        } else if d < -self.duty_max {
            d = -self.duty_max;
            saturated = true;
        }
        if self.motor_sign[i] < 0.0 {
            d = -d;
        }
        // round half away from zero (|d * top| <= 2^31 since |d| <= 1); `0.5 * sgn(c)`
        // without the multiply
        let c = d * top;
        let half_away = if c > 0.0 {
            0.5
        } else if c < 0.0 {
            -0.5
        } else {
            0.0
        };
        (v, d, (c + half_away) as i32, saturated)
    }

    /// [`DriveConfig::torque_to_duty`] with its [`DriveConfig::volts_per_wheel_nm`] given:
    /// the same result bit for bit when `volts_per_wheel_nm` is that value.
    // always inlined: a caller compiled for other instructions (ismc-sim's AVX2 run) compiles
    // only what it inlines for them (benches/README.md, "18 Dec")
    #[inline(always)]
    pub fn torque_to_duty_with(
        &self,
        volts_per_wheel_nm: f64,
        u_nm: f64,
        yaw_nm: f64,
        wheel_speed_rad_s: [f64; 2],
        battery_v: f64,
    ) -> DutyCommand {
        let supply = self.supply_v(battery_v);
        // `half(v)` is `0.5 * v` bit for bit, without a soft-float multiply
        let wheel = [half(u_nm - yaw_nm), half(u_nm + yaw_nm)];
        let mut out = DutyCommand {
            wheel_torque_nm: wheel,
            ..Default::default()
        };
        let top = self.pwm_resolution_counts.max(1) as f64;
        let inv_supply = 1.0 / supply;
        let map = |i: usize| {
            self.wheel_duty(
                volts_per_wheel_nm,
                wheel[i],
                wheel_speed_rad_s[i],
                i,
                inv_supply,
                top,
            )
        };
        let (v, d, c, sat) = map(0);
        out.voltage_v[0] = v;
        out.duty[0] = d;
        out.counts[0] = c;
        // the two wheels' inputs the same, bit for bit (no yaw torque, equal speeds and signs:
        // every planar tick): the right wheel's result is the left's, without a second pass
        let same = wheel[0].to_bits() == wheel[1].to_bits()
            && wheel_speed_rad_s[0].to_bits() == wheel_speed_rad_s[1].to_bits()
            && self.motor_sign[0].to_bits() == self.motor_sign[1].to_bits();
        let (v, d, c, sat_r) = if same { (v, d, c, sat) } else { map(1) };
        out.voltage_v[1] = v;
        out.duty[1] = d;
        out.counts[1] = c;
        out.saturated = sat || sat_r;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::sgn;
    use proptest::prelude::*;

    #[test]
    fn the_stall_torque_is_the_duty_left_after_the_deadband_on_the_nominal_battery() {
        // the default robot: 2 (0.95 - 0.03) 11.1 V * K_t N eta / R, worked by hand
        let want = 2.0 * 0.92 * 11.1 * 0.0083030 * 30.0 / 2.1818;
        let got = DriveConfig::default().stall_torque_nm();
        assert!((got - want).abs() < 1e-12, "{got} {want}");
        // and at exactly that torque, at rest, the mapping sits at duty_max
        let cfg = DriveConfig::default();
        let d = cfg.torque_to_duty(got, 0.0, [0.0; 2], cfg.nominal_battery_v);
        assert!((d.duty[0] - cfg.duty_max).abs() < 1e-12);
    }

    /// The mapping as it was written before the multiplies by 0.5 and by signs were taken out
    /// and `volts_per_wheel_nm` hoisted (the oracle for bit-for-bit equality).
    fn reference_torque_to_duty(
        cfg: &DriveConfig,
        u_nm: f64,
        yaw_nm: f64,
        wheel_speed_rad_s: [f64; 2],
        battery_v: f64,
    ) -> DutyCommand {
        let m = &cfg.motor;
        let supply = if cfg.battery_compensation && battery_v.is_finite() && battery_v > 0.0 {
            battery_v
        } else {
            cfg.nominal_battery_v
        };
        let wheel = [0.5 * (u_nm - yaw_nm), 0.5 * (u_nm + yaw_nm)];
        let mut out = DutyCommand {
            wheel_torque_nm: wheel,
            ..Default::default()
        };
        let top = cfg.pwm_resolution_counts.max(1) as f64;
        let volts_per_wheel_nm =
            m.resistance_ohm / (m.torque_constant_nm_per_a * m.gear_ratio * m.gear_efficiency);
        let inv_supply = 1.0 / supply;
        for i in 0..2 {
            let omega_m = m.gear_ratio * wheel_speed_rad_s[i];
            let emf = if cfg.back_emf_compensation {
                m.back_emf_v_s_per_rad * omega_m
            } else {
                0.0
            };
            let v = volts_per_wheel_nm * wheel[i] + emf;
            out.voltage_v[i] = v;
            let mut d = v * inv_supply;
            if d != 0.0 {
                d += sgn(d) * cfg.deadband_duty;
            }
            if !d.is_finite() {
                d = 0.0;
            }
            if d > cfg.duty_max {
                d = cfg.duty_max;
                out.saturated = true;
            } else if d < -cfg.duty_max {
                d = -cfg.duty_max;
                out.saturated = true;
            }
            if cfg.motor_sign[i] < 0.0 {
                d = -d;
            }
            out.duty[i] = d;
            let c = d * top;
            out.counts[i] = (c + 0.5 * sgn(c)) as i32;
        }
        out
    }

    fn same_bits(a: &DutyCommand, b: &DutyCommand) -> bool {
        let bits = |v: &[f64; 2]| [v[0].to_bits(), v[1].to_bits()];
        // NaN torques and voltages pass through as NaN (payloads are the platform's)
        let nan_or_bits = |x: &[f64; 2], y: &[f64; 2]| {
            (0..2).all(|i| x[i].to_bits() == y[i].to_bits() || (x[i].is_nan() && y[i].is_nan()))
        };
        nan_or_bits(&a.wheel_torque_nm, &b.wheel_torque_nm)
            && nan_or_bits(&a.voltage_v, &b.voltage_v)
            && bits(&a.duty) == bits(&b.duty)
            && a.counts == b.counts
            && a.saturated == b.saturated
    }

    proptest! {
        #[test]
        fn the_mapping_is_the_reference_bit_for_bit(
            u in prop_oneof![-5.0..5.0f64, Just(0.0), Just(-0.0), Just(1e-310), Just(f64::NAN)],
            yaw in prop_oneof![-1.0..1.0f64, Just(0.0), Just(-0.0)],
            ws in prop::array::uniform2(prop_oneof![-80.0..80.0f64, Just(0.0), Just(f64::INFINITY)]),
            battery in prop_oneof![6.0..13.0f64, Just(0.0), Just(f64::NAN)],
            deadband in prop_oneof![0.0..0.2f64, Just(0.0)],
            compensate in any::<bool>(),
            emf in any::<bool>(),
            sign in prop::array::uniform2(prop_oneof![Just(1.0), Just(-1.0)]),
            counts in 1u32..5000,
            efficiency in 0.5..1.0f64,
        ) {
            let cfg = DriveConfig {
                motor: MotorParams { gear_efficiency: efficiency, ..MotorParams::default() },
                deadband_duty: deadband,
                battery_compensation: compensate,
                back_emf_compensation: emf,
                motor_sign: sign,
                pwm_resolution_counts: counts,
                ..DriveConfig::default()
            };
            let got = cfg.torque_to_duty(u, yaw, ws, battery);
            let want = reference_torque_to_duty(&cfg, u, yaw, ws, battery);
            prop_assert!(same_bits(&got, &want), "{:?} vs {:?}", got, want);
        }
    }

    proptest! {
        /// Both wheels given the same inputs (no yaw torque, equal speeds and motor signs):
        /// the mapping copies the left wheel's result to the right, and that is still the
        /// reference's two passes, bit for bit.
        #[test]
        fn equal_wheels_are_the_reference_bit_for_bit(
            u in prop_oneof![-5.0..5.0f64, Just(0.0), Just(-0.0), Just(1e-310), Just(f64::NAN)],
            yaw in prop_oneof![Just(0.0), Just(-0.0)],
            ws in prop_oneof![-80.0..80.0f64, Just(0.0), Just(-0.0), Just(f64::INFINITY)],
            battery in prop_oneof![6.0..13.0f64, Just(f64::NAN)],
            deadband in prop_oneof![0.0..0.2f64, Just(0.0)],
            emf in any::<bool>(),
            sign in prop_oneof![Just(1.0), Just(-1.0)],
            counts in 1u32..5000,
        ) {
            let cfg = DriveConfig {
                deadband_duty: deadband,
                back_emf_compensation: emf,
                motor_sign: [sign, sign],
                pwm_resolution_counts: counts,
                ..DriveConfig::default()
            };
            let got = cfg.torque_to_duty(u, yaw, [ws, ws], battery);
            let want = reference_torque_to_duty(&cfg, u, yaw, [ws, ws], battery);
            prop_assert!(same_bits(&got, &want), "{:?} vs {:?}", got, want);
        }
    }

    /// The datasheet motor (Pololu 37D 30:1 at 12 V), unrounded.
    fn datasheet() -> DriveConfig {
        DriveConfig {
            motor: MotorParams::from_datasheet(12.0, 5.5, 1.37, 330.0, 30.0),
            deadband_duty: 0.0,
            ..Default::default()
        }
    }

    #[test]
    fn datasheet_constants_are_the_closed_forms() {
        let m = MotorParams::from_datasheet(12.0, 5.5, 1.37, 330.0, 30.0);
        assert_eq!(m.resistance_ohm, 12.0 / 5.5);
        assert_eq!(m.torque_constant_nm_per_a, 1.37 / (30.0 * 5.5));
        // 330 rpm = 34.5575 rad/s at the output, 1036.73 rad/s at the motor
        assert!((m.back_emf_v_s_per_rad - 12.0 / 1036.725575).abs() < 1e-9);
        // the default robot's motor is this one to five significant figures
        let d = MotorParams::default();
        for (a, b) in [
            (d.resistance_ohm, m.resistance_ohm),
            (d.torque_constant_nm_per_a, m.torque_constant_nm_per_a),
            (d.back_emf_v_s_per_rad, m.back_emf_v_s_per_rad),
        ] {
            assert!((a / b - 1.0).abs() < 5e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn stall_inversion_closed_form() {
        let cfg = DriveConfig {
            duty_max: 1.0,
            ..datasheet()
        };
        // total 1.37 N m -> 0.685 N m per wheel -> half stall -> 6 V of 12 V
        let d = cfg.torque_to_duty(1.37, 0.0, [0.0, 0.0], 12.0);
        assert!((d.duty[0] - 0.5).abs() < 1e-12);
        assert!((d.duty[1] - 0.5).abs() < 1e-12);
        assert_eq!(d.counts, [500, 500]);
        // free speed at full voltage -> duty 1 with zero torque
        let free = 330.0 * core::f64::consts::PI / 30.0;
        let d = cfg.torque_to_duty(0.0, 0.0, [free, free], 12.0);
        assert!((d.duty[0] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn battery_compensation_and_clamp() {
        let cfg = datasheet();
        let a = cfg.torque_to_duty(1.0, 0.0, [0.0; 2], 12.0);
        let b = cfg.torque_to_duty(1.0, 0.0, [0.0; 2], 10.0);
        assert!((b.duty[0] / a.duty[0] - 1.2).abs() < 1e-12);
        let c = cfg.torque_to_duty(100.0, 0.0, [0.0; 2], 12.0);
        assert!(c.saturated && c.duty[0] == 0.95);
        let y = cfg.torque_to_duty(0.0, 0.2, [0.0; 2], 12.0);
        assert!(y.wheel_torque_nm[0] == -0.1 && y.wheel_torque_nm[1] == 0.1);
    }

    #[test]
    fn motor_sign_flips_the_reversed_channel_only() {
        let plain = DriveConfig {
            deadband_duty: 0.05,
            ..datasheet()
        };
        let flipped = DriveConfig {
            motor_sign: [1.0, -1.0],
            ..plain
        };
        for (u, ws) in [(0.3, [0.0, 0.0]), (-0.2, [1.0, 1.5]), (5.0, [0.0, 0.0])] {
            let a = plain.torque_to_duty(u, 0.0, ws, 11.0);
            let b = flipped.torque_to_duty(u, 0.0, ws, 11.0);
            assert_eq!(b.duty[0], a.duty[0]);
            assert_eq!(b.duty[1], -a.duty[1]);
            assert_eq!(b.counts, [a.counts[0], -a.counts[1]]);
            // the torque asked for and the saturation flag are the wheel's, not the channel's
            assert_eq!(b.wheel_torque_nm, a.wheel_torque_nm);
            assert_eq!(b.saturated, a.saturated);
        }
    }

    #[test]
    fn deadband_adds_in_direction_of_motion() {
        let cfg = DriveConfig {
            deadband_duty: 0.05,
            ..datasheet()
        };
        let z = cfg.torque_to_duty(0.0, 0.0, [0.0; 2], 12.0);
        assert_eq!(z.duty, [0.0, 0.0]);
        let n = cfg.torque_to_duty(-0.137, 0.0, [0.0; 2], 12.0);
        assert!((n.duty[0] - (-0.05 - 0.05)).abs() < 1e-12);
    }
}
