//! Live gains: a change of the running controller's `k`, `s`, `rho` or `eps`, checked in full
//! before the tick boundary and put in force, all fields together, between two ticks
//! (`docs/CONTROL_SOCKET.md`, `docs/ALGORITHMS.md` section 3.4).
//!
//! The session ([`crate::HostSession::stage_gains`]) checks what needs only the configuration
//! and the robot file: finite values, their ranges, the drive's torque limit, the projection
//! that must see the input. The stability of the nominal loop under a new `k` is checked by
//! the caller before it stages the update (Python, `twmr.tune.StabilityCheck`: the same math as
//! `twmr.design`), which logs a refusal through [`crate::HostSession::refuse_gains`].

use ismc_core::{ControllerConfig, Mode};
use serde::{Deserialize, Serialize};

/// The fields of a live update; those given replace the running configuration's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GainUpdate {
    /// State-feedback row `k` [N m/m, N m s/m, N m/rad, N m s/rad].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k: Option<[f64; 4]>,
    /// Sliding projection `s` (changing it restarts the sliding integral).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub s: Option<[f64; 4]>,
    /// Constant switching gain [N m].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rho0: Option<f64>,
    /// Switching gain on `|xdot|` [N s].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rho_x2: Option<f64>,
    /// Switching gain on `|thetadot|` [N m s/rad].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rho_x4: Option<f64>,
    /// Boundary-layer width of `sat`/`tanh` [sigma units].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eps: Option<f64>,
}

impl GainUpdate {
    /// No field given.
    pub fn is_empty(&self) -> bool {
        *self == GainUpdate::default()
    }

    /// `cfg` with the given fields replaced.
    pub fn applied_to(&self, cfg: &ControllerConfig) -> ControllerConfig {
        let mut c = *cfg;
        if let Some(k) = self.k {
            c.gains = k;
        }
        if let Some(s) = self.s {
            c.s = s;
        }
        if let Some(v) = self.rho0 {
            c.rho.rho0 = v;
        }
        if let Some(v) = self.rho_x2 {
            c.rho.rho_x2 = v;
        }
        if let Some(v) = self.rho_x4 {
            c.rho.rho_x4 = v;
        }
        if let Some(v) = self.eps {
            c.eps = v;
        }
        c
    }

    /// The names of the fields given, in a fixed order.
    pub fn fields(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        for (name, given) in [
            ("k", self.k.is_some()),
            ("s", self.s.is_some()),
            ("rho0", self.rho0.is_some()),
            ("rho_x2", self.rho_x2.is_some()),
            ("rho_x4", self.rho_x4.is_some()),
            ("eps", self.eps.is_some()),
        ] {
            if given {
                v.push(name);
            }
        }
        v
    }

    /// Check the values against the law that runs and the limits, without the model: the
    /// first refusal as a sentence naming the field, the value and what is allowed.
    /// `rho0_max_nm` is the drive's stall torque ([`ismc_core::DriveConfig::stall_torque_nm`]).
    pub fn check(&self, mode: Mode, rho0_max_nm: f64) -> Result<(), String> {
        if self.is_empty() {
            return Err("nothing to change: give k, s, rho0, rho_x2, rho_x4 or eps".into());
        }
        match mode {
            Mode::Lqr => {
                let other: Vec<&str> = self.fields().into_iter().filter(|f| *f != "k").collect();
                if !other.is_empty() {
                    return Err(format!(
                        "the running law is lqr, which uses only k; {} belong to ismc \
                         (run with controller.mode = \"ismc\" to tune them)",
                        other.join(", ")
                    ));
                }
            }
            Mode::Ismc => {}
            Mode::Smc | Mode::Fuzzy => {
                return Err(format!(
                    "live gains change the lqr and ismc laws; the running law is {}",
                    mode.name()
                ));
            }
        }
        for (name, row) in [("k", self.k), ("s", self.s)] {
            if let Some(r) = row {
                for (i, v) in r.iter().enumerate() {
                    if !v.is_finite() {
                        return Err(format!("{name}[{i}] must be a finite number, got {v}"));
                    }
                }
            }
        }
        let units = [("rho0", "N m"), ("rho_x2", "N s"), ("rho_x4", "N m s/rad")];
        for ((name, unit), v) in units.iter().zip([self.rho0, self.rho_x2, self.rho_x4]) {
            if let Some(v) = v {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(format!(
                        "{name} must be a finite number >= 0 [{unit}], got {v}"
                    ));
                }
            }
        }
        if let Some(v) = self.rho0 {
            if v >= rho0_max_nm {
                return Err(format!(
                    "rho0 = {v} N m is not below the drive's stall torque {rho0_max_nm:.4} N m \
                     (the robot file's motor, driver duty_max and deadband_duty, and battery \
                     voltage_v): the switching term alone would saturate the motors"
                ));
            }
        }
        if let Some(v) = self.eps {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!(
                    "eps must be a finite number > 0 [sigma units], got {v}"
                ));
            }
        }
        Ok(())
    }
}

/// The live-tunable values of a controller configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gains {
    /// `k` [N m/m, N m s/m, N m/rad, N m s/rad].
    pub k: [f64; 4],
    /// `s`.
    pub s: [f64; 4],
    /// [N m].
    pub rho0: f64,
    /// [N s].
    pub rho_x2: f64,
    /// [N m s/rad].
    pub rho_x4: f64,
    /// [sigma units].
    pub eps: f64,
}

impl From<&ControllerConfig> for Gains {
    fn from(c: &ControllerConfig) -> Self {
        Self {
            k: c.gains,
            s: c.s,
            rho0: c.rho.rho0,
            rho_x2: c.rho.rho_x2,
            rho_x4: c.rho.rho_x4,
            eps: c.eps,
        }
    }
}

impl Gains {
    /// `"k [a, b, c, d] -> [e, f, g, h]; rho0 0.4 -> 0.5"` over the fields that differ.
    pub fn describe_change(&self, new: &Gains) -> String {
        let row = |r: &[f64; 4]| {
            let v: Vec<String> = r.iter().map(|x| format!("{x}")).collect();
            format!("[{}]", v.join(", "))
        };
        let mut parts = Vec::new();
        if self.k != new.k {
            parts.push(format!("k {} -> {}", row(&self.k), row(&new.k)));
        }
        if self.s != new.s {
            parts.push(format!("s {} -> {}", row(&self.s), row(&new.s)));
        }
        for (name, a, b) in [
            ("rho0", self.rho0, new.rho0),
            ("rho_x2", self.rho_x2, new.rho_x2),
            ("rho_x4", self.rho_x4, new.rho_x4),
            ("eps", self.eps, new.eps),
        ] {
            if a.to_bits() != b.to_bits() {
                parts.push(format!("{name} {a} -> {b}"));
            }
        }
        if parts.is_empty() {
            "no value changed".into()
        } else {
            parts.join("; ")
        }
    }
}

/// One `/gains` record (`docs/LOG_FORMAT.md`): an update applied or refused.
#[derive(Debug, Clone, Serialize)]
pub struct GainsRow {
    /// The update's number in this run (1, 2, ...).
    pub id: u64,
    /// `"applied"` or `"refused"`.
    pub status: &'static str,
    /// The first MCU tick computed with the new gains (applied only).
    pub tick: Option<u32>,
    /// The newest sensor tick the host had seen when it accepted (staged) or refused the
    /// request.
    pub staged_tick: Option<u32>,
    /// Who asked (the control socket's peer, e.g. `"pid 1234"`).
    pub client: String,
    /// The client's request as it arrived (a JSON line).
    pub request: String,
    /// The fields the update set (applied only): what `twmr replay` applies again.
    pub set: Option<GainUpdate>,
    /// The values in force before.
    pub old: Gains,
    /// The values in force from `tick` on (applied only).
    pub new: Option<Gains>,
    /// Why it was refused (`""` when applied).
    pub reason: String,
}

/// What became of a staged or refused update, for the caller ([`crate::HostSession::take_gain_results`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GainResult {
    /// The update's number.
    pub id: u64,
    /// Applied (true) or refused.
    pub applied: bool,
    /// The first tick computed with the new gains.
    pub tick: Option<u32>,
    /// The newest sensor tick seen when it was staged.
    pub staged_tick: Option<u32>,
    /// Why it was refused.
    pub reason: String,
    /// The values in force afterwards.
    pub gains: Gains,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checks_name_the_field_and_what_is_allowed() {
        let ok = GainUpdate {
            k: Some([-7.0, -9.0, -27.0, -2.8]),
            rho0: Some(0.5),
            eps: Some(0.02),
            ..Default::default()
        };
        assert_eq!(ok.check(Mode::Ismc, 2.0), Ok(()));
        assert!(GainUpdate::default()
            .check(Mode::Ismc, 2.0)
            .unwrap_err()
            .contains("nothing to change"));
        let nan = GainUpdate {
            k: Some([-7.0, f64::NAN, -27.0, -2.8]),
            ..Default::default()
        };
        assert_eq!(
            nan.check(Mode::Ismc, 2.0).unwrap_err(),
            "k[1] must be a finite number, got NaN"
        );
        let high = GainUpdate {
            rho0: Some(2.0),
            ..Default::default()
        };
        assert!(high
            .check(Mode::Ismc, 2.0)
            .unwrap_err()
            .starts_with("rho0 = 2 N m is not below the drive's stall torque 2.0000 N m"));
        let neg = GainUpdate {
            rho_x4: Some(-0.1),
            ..Default::default()
        };
        assert!(neg
            .check(Mode::Ismc, 2.0)
            .unwrap_err()
            .starts_with("rho_x4 must be"));
        let eps = GainUpdate {
            eps: Some(0.0),
            ..Default::default()
        };
        assert!(eps
            .check(Mode::Ismc, 2.0)
            .unwrap_err()
            .starts_with("eps must be"));
        // the law that runs decides what may change
        assert!(ok
            .check(Mode::Lqr, 2.0)
            .unwrap_err()
            .contains("rho0, eps belong to ismc"));
        let k_only = GainUpdate {
            k: ok.k,
            ..Default::default()
        };
        assert_eq!(k_only.check(Mode::Lqr, 2.0), Ok(()));
        assert!(k_only
            .check(Mode::Smc, 2.0)
            .unwrap_err()
            .contains("running law is smc"));
    }

    #[test]
    fn an_update_replaces_only_its_fields() {
        let cfg = ControllerConfig::default();
        let u = GainUpdate {
            s: Some([0.0, 0.0, 0.0, 2.0]),
            rho_x2: Some(0.3),
            ..Default::default()
        };
        let c = u.applied_to(&cfg);
        assert_eq!(c.s, [0.0, 0.0, 0.0, 2.0]);
        assert_eq!(c.rho.rho_x2, 0.3);
        assert_eq!(
            (c.gains, c.rho.rho0, c.eps),
            (cfg.gains, cfg.rho.rho0, cfg.eps)
        );
        assert_eq!(u.fields(), ["s", "rho_x2"]);
        let text = Gains::from(&cfg).describe_change(&Gains::from(&c));
        assert_eq!(text, "s [0, 0, 0, 1] -> [0, 0, 0, 2]; rho_x2 0 -> 0.3");
        let json = serde_json::to_string(&u).unwrap();
        assert_eq!(json, r#"{"s":[0.0,0.0,0.0,2.0],"rho_x2":0.3}"#);
        assert!(serde_json::from_str::<GainUpdate>(r#"{"rho": 1.0}"#).is_err());
    }
}
