//! The safety monitor's fault bits, their sentences, the tilt limit's edge and the latched
//! faults, against its documented contract (`ismc_core::safety`): terms `cargo mutants` found no
//! Rust test holding.

use ismc_core::safety::{describe, fault};
use ismc_core::{SafetyConfig, SafetyMonitor};

#[test]
fn each_fault_is_its_own_bit_and_all_is_their_union() {
    // the run log and the wire carry the bits as one u16: each must be a single bit of its own
    let mut union = 0u16;
    for (name, bit) in fault::NAMES {
        assert_eq!(bit.count_ones(), 1, "{name} = {bit:#x} is not a single bit");
        assert_eq!(union & bit, 0, "{name} shares its bit with another fault");
        union |= bit;
    }
    assert_eq!(fault::ALL, union);
    let named: Vec<u16> = fault::NAMES.iter().map(|(_, b)| *b).collect();
    assert_eq!(named, [fault::NON_FINITE, fault::TILT, fault::SATURATION]);
}

#[test]
fn each_fault_has_its_own_sentence_naming_what_to_look_at() {
    let unknown = describe(1 << 15);
    assert_eq!(unknown, "unknown fault bit");
    let mut seen = Vec::new();
    for (name, bit) in fault::NAMES {
        let s = describe(bit);
        assert!(s.len() > 20, "{name}: {s:?}");
        assert_ne!(s, unknown, "{name} has no sentence");
        assert!(
            !seen.contains(&s),
            "{name} repeats another fault's sentence"
        );
        seen.push(s);
    }
    // the two limits are named by their configuration keys, so that the user knows what to change
    assert!(describe(fault::TILT).contains("tilt_limit_rad"));
    assert!(describe(fault::SATURATION).contains("saturation_limit_ticks"));
    assert!(describe(fault::NON_FINITE).contains("finite"));
}

#[test]
fn a_tilt_of_exactly_the_limit_is_allowed_and_the_next_float_is_not() {
    // SafetyConfig::tilt_limit_rad is the largest |theta| allowed
    let cfg = SafetyConfig {
        tilt_limit_rad: 0.5,
        saturation_limit_ticks: 0,
    };
    for sign in [1.0, -1.0] {
        let mut m = SafetyMonitor::new(cfg);
        assert_eq!(m.check(&[0.0, 0.0, sign * 0.5, 0.0], &[], false), 0);
        let beyond = sign * f64::from_bits(0.5f64.to_bits() + 1);
        assert_eq!(m.check(&[0.0, 0.0, beyond, 0.0], &[], false), fault::TILT);
    }
}

#[test]
fn faults_reads_the_latched_bits_without_checking() {
    let mut m = SafetyMonitor::new(SafetyConfig {
        tilt_limit_rad: 0.5,
        saturation_limit_ticks: 2,
    });
    assert_eq!(m.faults(), 0);
    m.check(&[0.0, 0.0, 0.6, 0.0], &[], true);
    assert_eq!(m.faults(), fault::TILT);
    m.check(&[0.0; 4], &[f64::NAN], true);
    assert_eq!(m.faults(), fault::ALL);
    // reading does not clear, and the bits stay latched on a healthy tick
    assert_eq!(m.faults(), fault::ALL);
    m.check(&[0.0; 4], &[], false);
    assert_eq!(m.faults(), fault::ALL);
    m.clear();
    assert_eq!(m.faults(), 0);
}
