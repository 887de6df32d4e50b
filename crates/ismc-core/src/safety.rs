//! Safety checks: non-finite inputs, tilt beyond a limit, and duty saturation
//! held too long. Faults latch until [`SafetyMonitor::clear`]; while any fault
//! is latched the commanded duty is zero.

/// Fault bits.
pub mod fault {
    /// A sensor value, state estimate or command was NaN or infinite.
    pub const NON_FINITE: u16 = 1 << 0;
    /// The body tilt exceeded the configured limit.
    pub const TILT: u16 = 1 << 1;
    /// The duty stayed saturated longer than the configured limit.
    pub const SATURATION: u16 = 1 << 2;
    /// All bits defined by the core.
    pub const ALL: u16 = NON_FINITE | TILT | SATURATION;
    /// Each bit with its name (as the run log and `twmr log info` print it).
    pub const NAMES: [(&str, u16); 3] = [
        ("NON_FINITE", NON_FINITE),
        ("TILT", TILT),
        ("SATURATION", SATURATION),
    ];
}

/// A human sentence for each fault bit.
pub fn describe(bit: u16) -> &'static str {
    match bit {
        fault::NON_FINITE => "a sensor value, state estimate or command was not a finite number",
        fault::TILT => "the body tilted beyond tilt_limit_rad; the motors were stopped",
        fault::SATURATION => {
            "the motor duty stayed at duty_max longer than saturation_limit_ticks; the robot cannot hold itself"
        }
        _ => "unknown fault bit",
    }
}

/// Limits.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct SafetyConfig {
    /// Largest |theta| allowed [rad] (ArduPilot 45 deg, Balboa 70 deg,
    /// rc_balance 0.85 rad); default 0.8 rad.
    pub tilt_limit_rad: f64,
    /// Consecutive saturated ticks that raise a fault; 0 disables the check.
    pub saturation_limit_ticks: u32,
}

impl SafetyConfig {
    /// Check the ranges; the error names the field and what is allowed.
    pub fn validate(&self) -> Result<(), crate::validate::InvalidParam> {
        crate::validate::positive("tilt_limit_rad", self.tilt_limit_rad)
    }
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            tilt_limit_rad: 0.8,
            saturation_limit_ticks: 500,
        }
    }
}

/// Latching safety monitor.
#[derive(Debug, Clone)]
pub struct SafetyMonitor {
    cfg: SafetyConfig,
    faults: u16,
    saturated_ticks: u32,
}

impl SafetyMonitor {
    /// A monitor with no faults.
    pub fn new(cfg: SafetyConfig) -> Self {
        Self {
            cfg,
            faults: 0,
            saturated_ticks: 0,
        }
    }

    /// Check one tick. `state` is the estimated state, `values` any further
    /// numbers that must be finite (sensor readings, the torque command),
    /// `saturated` whether the duty was clamped this tick. Returns the latched
    /// fault bits (0 = healthy).
    // always inlined: a caller compiled for other instructions (ismc-sim's AVX2 run) compiles
    // only what it inlines for them (benches/README.md, "18 Dec")
    #[inline(always)]
    pub fn check(&mut self, state: &[f64; 4], values: &[f64], saturated: bool) -> u16 {
        if state.iter().chain(values.iter()).any(|v| !v.is_finite()) {
            self.faults |= fault::NON_FINITE;
        } else if libm::fabs(state[2]) > self.cfg.tilt_limit_rad {
            self.faults |= fault::TILT;
        }
        if saturated {
            self.saturated_ticks = self.saturated_ticks.saturating_add(1);
        } else {
            self.saturated_ticks = 0;
        }
        if self.cfg.saturation_limit_ticks > 0
            && self.saturated_ticks >= self.cfg.saturation_limit_ticks
        {
            self.faults |= fault::SATURATION;
        }
        self.faults
    }

    /// The latched fault bits.
    pub fn faults(&self) -> u16 {
        self.faults
    }

    /// Clear latched faults (an explicit operator action).
    pub fn clear(&mut self) {
        self.faults = 0;
        self.saturated_ticks = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tilt_latches_until_clear() {
        let mut m = SafetyMonitor::new(SafetyConfig::default());
        assert_eq!(m.check(&[0.0, 0.0, 0.1, 0.0], &[], false), 0);
        assert_eq!(m.check(&[0.0, 0.0, 0.9, 0.0], &[], false), fault::TILT);
        assert_eq!(m.check(&[0.0, 0.0, 0.0, 0.0], &[], false), fault::TILT);
        m.clear();
        assert_eq!(m.check(&[0.0; 4], &[], false), 0);
    }

    #[test]
    fn saturation_after_exactly_n_ticks() {
        let mut m = SafetyMonitor::new(SafetyConfig {
            saturation_limit_ticks: 3,
            ..Default::default()
        });
        assert_eq!(m.check(&[0.0; 4], &[], true), 0);
        assert_eq!(m.check(&[0.0; 4], &[], true), 0);
        assert_eq!(m.check(&[0.0; 4], &[], true), fault::SATURATION);
    }

    #[test]
    fn nan_is_a_fault() {
        let mut m = SafetyMonitor::new(SafetyConfig::default());
        assert_eq!(m.check(&[0.0; 4], &[f64::NAN], false), fault::NON_FINITE);
    }
}
