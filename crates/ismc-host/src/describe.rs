//! The start check of the MCU's self-description (PROTOCOL.md section 3, "Describe"): the
//! numbers the host converts the MCU's readings with, from its robot file, against the ones
//! the MCU reports. A mismatch makes the host scale the encoders or the pitch rate wrongly (on
//! a real robot a runaway), so the host refuses to arm.

use ismc_proto::Describe;
use ismc_sim::Scenario;
use serde_json::{json, Value};

/// Relative tolerance of the count and gear-ratio comparisons: the MCU sends `f32`, and a
/// non-integer gear ratio (e.g. 29.86) times the counts rounds in its last bits.
pub const DESCRIBE_REL_TOL: f64 = 1e-4;

/// What the host's robot file (through its scenario) says of the numbers a [`Describe`]
/// carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotFileDescription {
    /// `encoder.counts_per_rev`: counts per motor turn, after quadrature [counts/rev].
    pub counts_per_rev: f64,
    /// `motor.gear_ratio`: motor turns per wheel turn [1].
    pub gear_ratio: f64,
    /// `encoder.sign_left`, `encoder.sign_right` [1].
    pub encoder_sign: [f64; 2],
    /// `imu.gyro_pitch_sign`: the sign the host applies to `gyro[1]` [1].
    pub gyro_pitch_sign: f64,
}

impl RobotFileDescription {
    /// The values of `sc`'s estimator, which its robot file filled in.
    pub fn of(sc: &Scenario) -> Self {
        let e = &sc.estimator;
        Self {
            counts_per_rev: e.encoder_counts_per_rev,
            gear_ratio: e.gear_ratio,
            encoder_sign: e.encoder_sign,
            gyro_pitch_sign: e.gyro_sign,
        }
    }

    /// Encoder counts per wheel turn: `counts_per_rev * gear_ratio`.
    pub fn counts_per_wheel_rev(&self) -> f64 {
        self.counts_per_rev * self.gear_ratio
    }
}

fn differ(a: f64, b: f64) -> bool {
    (a - b).abs() > DESCRIBE_REL_TOL * a.abs().max(b.abs())
}

fn sign_of(x: f64) -> i8 {
    if x < 0.0 {
        -1
    } else {
        1
    }
}

/// One sentence per field where the robot file `rf` and the MCU's description `d` disagree:
/// the field, the robot file's value, the MCU's value and the fix. Empty when they agree.
pub fn describe_mismatches(rf: &RobotFileDescription, d: &Describe) -> Vec<String> {
    let mut out = Vec::new();
    let want = rf.counts_per_wheel_rev();
    let sides: Vec<usize> = (0..2)
        .filter(|&i| differ(want, f64::from(d.counts_per_wheel_rev[i])))
        .collect();
    let name = ["left", "right"];
    let mut groups: Vec<(String, f64)> = Vec::new();
    if sides.len() == 2 && d.counts_per_wheel_rev[0] == d.counts_per_wheel_rev[1] {
        groups.push((
            "left and right".into(),
            f64::from(d.counts_per_wheel_rev[0]),
        ));
    } else {
        for &i in &sides {
            groups.push((name[i].into(), f64::from(d.counts_per_wheel_rev[i])));
        }
    }
    for (which, mcu) in groups {
        out.push(format!(
            "encoder counts per wheel turn ({which}): the robot file gives {want} \
             (encoder.counts_per_rev {} x motor.gear_ratio {}), the MCU {mcu}; fix: set the \
             robot file's encoder.counts_per_rev to {} (the MCU's counts / the MCU's gear \
             ratio {}), or pass this robot's own file with --robot FILE",
            rf.counts_per_rev,
            rf.gear_ratio,
            mcu / f64::from(d.gear_ratio),
            d.gear_ratio
        ));
    }
    if differ(rf.gear_ratio, f64::from(d.gear_ratio)) {
        out.push(format!(
            "gear ratio (motor turns per wheel turn): the robot file's motor.gear_ratio is {}, \
             the MCU's {}; fix: set the robot file's motor.gear_ratio to {} and \
             encoder.counts_per_rev to {} (the MCU's {} counts a wheel turn / {}), or pass \
             this robot's own file with --robot FILE",
            rf.gear_ratio,
            d.gear_ratio,
            d.gear_ratio,
            f64::from(d.counts_per_wheel_rev[0]) / f64::from(d.gear_ratio),
            d.counts_per_wheel_rev[0],
            d.gear_ratio
        ));
    }
    for i in 0..2 {
        let host = sign_of(rf.encoder_sign[i]);
        if host != d.encoder_sign[i] {
            out.push(format!(
                "{} encoder sign: the robot file's encoder.sign_{} is {host:+}, the MCU's \
                 {:+}; fix: set the robot file's encoder.sign_{} = {}, or pass this robot's \
                 own file with --robot FILE",
                name[i], name[i], d.encoder_sign[i], name[i], d.encoder_sign[i]
            ));
        }
    }
    if d.pitch_axis != 1 {
        out.push(format!(
            "IMU pitch axis: the host reads the pitch rate from gyro[1] (body y), the MCU \
             reports it on gyro[{}]; fix: the board's axis map (firmware_bridge::AxisMap) must \
             put the pitch axis at body y",
            d.pitch_axis
        ));
    }
    let host = sign_of(rf.gyro_pitch_sign);
    if host != d.pitch_sign {
        out.push(format!(
            "IMU pitch-rate sign: the robot file's imu.gyro_pitch_sign is {host:+}, the MCU's \
             {:+}; fix: set the robot file's imu.gyro_pitch_sign = {}, or pass this robot's \
             own file with --robot FILE",
            d.pitch_sign, d.pitch_sign
        ));
    }
    out
}

/// The start check's warning for an MCU that leaves the `DESCRIBE` capability clear (it has
/// nothing to compare against): `twmr run` and `twmr calibrate` say this once and go on.
pub const DESCRIBE_UNCHECKED: &str = "the MCU's encoder counts, gear ratio, encoder signs and \
    IMU mounting could not be checked against the robot file: it does not announce the \
    DESCRIBE capability (a board with nothing to describe); make sure they match";

/// The start check's refusal when an MCU announces `DESCRIBE` but its `Describe` did not
/// arrive within [`crate::DESCRIBE_TIMEOUT_S`] (without a leading "refused: ").
pub fn describe_unanswered() -> String {
    format!(
        "the MCU announces DESCRIBE but did not answer the DescribeGet within {} s; fix: check \
         the link, or flash firmware that answers it",
        crate::DESCRIBE_TIMEOUT_S
    )
}

/// The start check's refusal when the MCU's Describe arrived intact (its CRC held) but carried
/// a value the protocol forbids (without a leading "refused: "). Not "did not answer": it
/// did, and what it said is what needs fixing.
pub fn describe_forbidden() -> String {
    "the MCU's Describe carries a value the protocol forbids (allowed: counts per wheel \
     revolution and gear ratio finite and > 0, encoder signs and pitch sign +1 or -1, pitch \
     axis 0, 1 or 2; PROTOCOL.md, \"Describe\"); fix: correct the robot configuration the \
     firmware was built or flashed with"
        .to_string()
}

/// The start check's refusal when the robot file `rf` and the MCU's description `d` disagree
/// (every sentence of [`describe_mismatches`] in one line, without a leading "refused: "),
/// or `None` when they agree. `twmr run` and `twmr calibrate` refuse with it (exit 4).
pub fn describe_refusal(rf: &RobotFileDescription, d: &Describe) -> Option<String> {
    let bad = describe_mismatches(rf, d);
    if bad.is_empty() {
        return None;
    }
    Some(format!(
        "the robot file disagrees with the MCU's description of itself: {}",
        bad.join("; ")
    ))
}

/// The JSON form of a [`Describe`] (the `/messages` record and the bindings' dicts).
pub fn describe_json(d: &Describe) -> Value {
    json!({"type": "describe", "counts_per_wheel_rev": d.counts_per_wheel_rev,
        "gear_ratio": d.gear_ratio, "encoder_sign": d.encoder_sign,
        "pitch_axis": d.pitch_axis, "pitch_sign": d.pitch_sign})
}

/// A one-line summary of a [`Describe`] for the events and the console.
pub fn describe_text(d: &Describe) -> String {
    format!(
        "the MCU describes itself: {} / {} encoder counts per wheel turn (left / right), gear \
         ratio {}, encoder signs {:+} / {:+}, pitch rate on gyro[{}] with sign {:+}",
        d.counts_per_wheel_rev[0],
        d.counts_per_wheel_rev[1],
        d.gear_ratio,
        d.encoder_sign[0],
        d.encoder_sign[1],
        d.pitch_axis,
        d.pitch_sign
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rf() -> RobotFileDescription {
        RobotFileDescription {
            counts_per_rev: 64.0,
            gear_ratio: 30.0,
            encoder_sign: [1.0, 1.0],
            gyro_pitch_sign: 1.0,
        }
    }

    fn matching() -> Describe {
        Describe {
            counts_per_wheel_rev: [1920.0, 1920.0],
            gear_ratio: 30.0,
            encoder_sign: [1, 1],
            pitch_axis: 1,
            pitch_sign: 1,
        }
    }

    #[test]
    fn agreeing_numbers_give_no_sentence() {
        assert!(describe_mismatches(&rf(), &matching()).is_empty());
        // within the f32 tolerance: a 29.86 gear in f32 against its f64
        let r = RobotFileDescription {
            gear_ratio: 29.86,
            ..rf()
        };
        let d = Describe {
            counts_per_wheel_rev: [(64.0 * 29.86f64) as f32; 2],
            gear_ratio: 29.86,
            ..matching()
        };
        assert!(describe_mismatches(&r, &d).is_empty());
    }

    /// The number a sentence's fix gives after `key to `.
    fn fix_value(sentences: &[String], key: &str) -> Option<f64> {
        let pat = format!("{key} to ");
        sentences.iter().find_map(|t| {
            let rest = &t[t.find(&pat)? + pat.len()..];
            rest.split([' ', ',', ')']).next()?.parse().ok()
        })
    }

    #[test]
    fn following_the_fixes_makes_the_robot_file_agree() {
        // the gear alone differs (the same counts per wheel turn), the counts alone, and both
        for (counts, gear) in [
            (1920.0, 15.0),
            (3840.0, 30.0),
            (3840.0, 15.0),
            (1000.0, 20.0),
        ] {
            let d = Describe {
                counts_per_wheel_rev: [counts; 2],
                gear_ratio: gear,
                ..matching()
            };
            let said = describe_mismatches(&rf(), &d);
            assert!(!said.is_empty(), "{counts} x {gear}");
            let mut fixed = rf();
            if let Some(g) = fix_value(&said, "motor.gear_ratio") {
                fixed.gear_ratio = g;
            }
            if let Some(c) = fix_value(&said, "encoder.counts_per_rev") {
                fixed.counts_per_rev = c;
            }
            let again = describe_mismatches(&fixed, &d);
            assert!(
                again.is_empty(),
                "{counts} x {gear}: {said:?} then {again:?}"
            );
        }
    }

    #[test]
    fn a_real_difference_beyond_the_tolerance_is_named() {
        let d = Describe {
            counts_per_wheel_rev: [(1920.0 * (1.0 + 1e-3)) as f32; 2],
            ..matching()
        };
        assert_eq!(describe_mismatches(&rf(), &d).len(), 1);
    }

    #[test]
    fn each_field_is_named_with_both_values_and_the_fix() {
        let d = Describe {
            counts_per_wheel_rev: [3840.0, 3840.0],
            ..matching()
        };
        let m = describe_mismatches(&rf(), &d);
        assert_eq!(m.len(), 1, "{m:?}");
        assert!(m[0].contains("left and right") && m[0].contains("1920") && m[0].contains("3840"));
        assert!(m[0].contains("encoder.counts_per_rev to 128"), "{}", m[0]);
        let d = Describe {
            counts_per_wheel_rev: [1920.0, 1000.0],
            gear_ratio: 15.0,
            encoder_sign: [1, -1],
            pitch_axis: 0,
            pitch_sign: -1,
        };
        let m = describe_mismatches(&rf(), &d);
        assert_eq!(m.len(), 5, "{m:?}");
        assert!(m[0].contains("(right)") && m[0].contains("1000"));
        assert!(m[1].contains("motor.gear_ratio to 15"));
        assert!(m[2].contains("encoder.sign_right = -1"));
        assert!(m[3].contains("gyro[0]"));
        assert!(m[4].contains("imu.gyro_pitch_sign = -1"));
    }
}
