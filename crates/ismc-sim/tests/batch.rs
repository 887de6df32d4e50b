//! The batch runner against the single-robot runner: every summary bit for bit, on both paths
//! (vectorised lanes and robots run alone), for several control laws and plants, any number
//! of threads.

mod common;
#[path = "common/summary.rs"]
mod summary;

use common::{base, spread};
use ismc_core::{Mode, Switching};
use ismc_sim::{
    scalar_reason, simulate_many, simulate_many_overrides, Actuator, BatchOptions, OverrideKey,
    Scenario, Summary, LANES,
};
use summary::{alone, bits};

#[test]
fn every_summary_equals_the_single_runner_bit_for_bit() {
    let scs = spread();
    let want: Vec<String> = scs.iter().map(|s| bits(&alone(s))).collect();
    for (threads, avx2) in [(1, true), (2, true), (1, false)] {
        let got = simulate_many(
            &scs,
            &BatchOptions {
                threads,
                vectorise: true,
                avx2,
            },
        )
        .expect("batch runs");
        assert_eq!(got.summaries.len(), scs.len());
        for (i, s) in got.summaries.iter().enumerate() {
            assert_eq!(bits(s), want[i], "robot {i} ({threads} threads)");
            assert_eq!(*s, alone(&scs[i]), "robot {i}");
        }
        // 55 lane robots, 3 alone
        assert_eq!(got.vectorised.iter().filter(|v| **v).count(), 55);
        assert!(!got.vectorised[55] && !got.vectorised[56] && !got.vectorised[57]);
    }
    // the spread means something: some fall, some saturate, laws differ
    let sums: Vec<Summary> = scs.iter().map(alone).collect();
    assert!(sums.iter().any(|s| s.fallen));
    assert!(sums
        .iter()
        .any(|s| s.faults & ismc_core::safety::fault::SATURATION != 0));
    assert!(sums.iter().filter(|s| !s.fallen).count() > 30);
}

#[test]
fn the_scalar_path_alone_gives_the_same() {
    let scs: Vec<Scenario> = spread().into_iter().take(LANES + 3).collect();
    let opts = BatchOptions {
        threads: 2,
        vectorise: false,
        avx2: true,
    };
    let got = simulate_many(&scs, &opts).expect("batch runs");
    assert!(got.vectorised.iter().all(|v| !v));
    for (i, s) in got.summaries.iter().enumerate() {
        assert_eq!(bits(s), bits(&alone(&scs[i])), "robot {i}");
    }
}

#[test]
fn reasons_name_the_key() {
    let mut sc = base(1.0);
    assert_eq!(scalar_reason(&sc), None);
    sc.actuator = Actuator::DcMotor {
        motor: Default::default(),
        deadband_duty: 0.0,
        battery_v: 12.0,
        pwm_resolution_counts: 1000,
    };
    assert!(scalar_reason(&sc).unwrap().starts_with("actuator"));
    let mut sc = base(1.0);
    sc.plant.backlash.width_rad = 0.01;
    assert!(scalar_reason(&sc).unwrap().starts_with("plant.backlash"));
}

#[test]
fn a_bad_scenario_is_refused_with_its_index() {
    let mut scs = vec![base(0.5), base(0.5), base(0.5)];
    scs[2].plant.friction.stick_band = -1.0;
    let (i, e) = simulate_many(&scs, &BatchOptions::default()).unwrap_err();
    assert_eq!(i, 2);
    assert_eq!(e.key, "plant.friction.stick_band");
}

#[test]
fn from_json_the_same_and_the_first_bad_index() {
    let scs: Vec<Scenario> = spread().into_iter().skip(20).take(12).collect();
    let jsons: Vec<String> = scs.iter().map(Scenario::to_json).collect();
    let opts = BatchOptions {
        threads: 2,
        ..Default::default()
    };
    let a = ismc_sim::simulate_many_json(&jsons, &opts).expect("batch runs");
    for (i, s) in a.summaries.iter().enumerate() {
        assert_eq!(bits(s), bits(&alone(&scs[i])), "robot {i}");
    }
    let mut bad = jsons.clone();
    bad[9] = bad[9].replace("\"period_s\":0.001", "\"period_s\":-1.0");
    bad[4] = bad[4].replace("\"substeps\":1", "\"substeps\":0");
    let (i, e) = ismc_sim::simulate_many_json(&bad, &opts).unwrap_err();
    assert_eq!((i, e.key.as_str()), (4, "substeps"));
}

/// The JSON value a dotted key with `[i]` indices names (`plant.initial_state[2]`), found
/// by the key's text alone (the oracle for `OverrideKey`'s own table).
fn at<'a>(v: &'a mut serde_json::Value, key: &str) -> &'a mut serde_json::Value {
    let mut v = v;
    for part in key.split('.') {
        let (name, index) = match part.split_once('[') {
            Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
            None => (part, None),
        };
        v = v
            .get_mut(name)
            .unwrap_or_else(|| panic!("{key}: no {name}"));
        if let Some(i) = index {
            v = v.get_mut(i).unwrap_or_else(|| panic!("{key}: no [{i}]"));
        }
    }
    v
}

/// `base` with `keys` set to `row`, through its JSON text.
fn through_json(base: &Scenario, keys: &[&str], row: &[f64]) -> Scenario {
    let mut v: serde_json::Value = serde_json::from_str(&base.to_json()).unwrap();
    for (k, x) in keys.iter().zip(row) {
        *at(&mut v, k) = serde_json::json!(x);
    }
    Scenario::from_json(&v.to_string()).expect("valid")
}

#[test]
fn every_override_key_sets_the_number_its_name_says() {
    let names: Vec<&str> = OverrideKey::names().collect();
    assert!(names.len() > 30);
    let base = Scenario::default();
    let plain: serde_json::Value = serde_json::from_str(&base.to_json()).unwrap();
    for name in names {
        let key = OverrideKey::parse(name).expect("listed keys parse");
        assert_eq!(key.name(), name);
        let mut sc = base.clone();
        key.set(&mut sc, 12.375);
        let mut got: serde_json::Value = serde_json::from_str(&sc.to_json()).unwrap();
        assert_eq!(*at(&mut got, name), serde_json::json!(12.375), "{name}");
        // and nothing else changed
        *at(&mut got, name) = at(&mut plain.clone(), name).clone();
        assert_eq!(got, plain, "{name} changed another number");
    }
}

#[test]
fn overrides_equal_the_json_texts_and_the_single_runner_bit_for_bit() {
    let mut base = base(0.6);
    base.controller.mode = Mode::Ismc;
    base.controller.switching = Switching::Sat;
    base.controller.rho.rho0 = 0.05;
    base.plant.initial_state = [0.02, 0.0, 0.1, 0.0];
    let keys = [
        "plant.initial_state[2]",
        "controller.gains[0]",
        "plant.params.body_mass_kg",
        "duration_s",
        "plant.friction.joint_coulomb_nm",
    ];
    let robots = 2 * LANES + 5;
    let mut values = Vec::new();
    for i in 0..robots {
        let f = i as f64;
        values.extend([
            -0.3 + 0.6 * f / robots as f64,
            base.controller.gains[0] * (1.0 + 0.01 * f),
            1.6 * (1.0 + 0.02 * (i % 7) as f64),
            if i % 3 == 0 { 0.4 } else { 0.6 },
            // one robot in nine with Coulomb friction: it runs alone
            if i % 9 == 4 { 0.01 } else { 0.0 },
        ]);
    }
    let parsed: Vec<OverrideKey> = keys
        .iter()
        .map(|k| OverrideKey::parse(k).unwrap())
        .collect();
    let want: Vec<Scenario> = (0..robots)
        .map(|i| through_json(&base, &keys, &values[i * keys.len()..(i + 1) * keys.len()]))
        .collect();
    let json = ismc_sim::simulate_many(&want, &BatchOptions::default()).expect("batch runs");
    for threads in [1, 2] {
        let opts = BatchOptions {
            threads,
            ..Default::default()
        };
        let got = simulate_many_overrides(&base, &parsed, &values, robots, &opts).unwrap();
        assert_eq!(got.summaries.len(), robots);
        assert_eq!(got.vectorised, json.vectorised);
        assert_eq!(got.vectorised.iter().filter(|v| !**v).count(), 4);
        for i in 0..robots {
            assert_eq!(bits(&got.summaries[i]), bits(&alone(&want[i])), "robot {i}");
            assert_eq!(got.summaries[i], json.summaries[i], "robot {i}");
        }
    }
    // the values took effect: two tick counts, tilts that differ
    let got = simulate_many_overrides(&base, &parsed, &values, robots, &Default::default());
    let got = got.unwrap();
    assert_eq!(got.summaries[0].ticks, 400);
    assert_eq!(got.summaries[1].ticks, 600);
    assert!(got.summaries[1].max_abs_theta != got.summaries[2].max_abs_theta);
    // no keys: copies of the base
    let plain = simulate_many_overrides(&base, &[], &[], 3, &Default::default()).unwrap();
    assert_eq!(plain.summaries.len(), 3);
    assert_eq!(bits(&plain.summaries[2]), bits(&alone(&base)));
}

#[test]
fn overrides_refuse_bad_keys_and_values_naming_them() {
    let e = OverrideKey::parse("plant.initial_state[4]").unwrap_err();
    assert_eq!(e.key, "plant.initial_state[4]");
    assert!(
        e.message.contains("plant.initial_state[3]"),
        "{}",
        e.message
    );
    assert!(OverrideKey::parse("controller.mode").is_err());
    let sc = base(0.1);
    let keys = [
        OverrideKey::parse("plant.initial_state[2]").unwrap(),
        OverrideKey::parse("plant.fall_angle_rad").unwrap(),
    ];
    let opts = BatchOptions::default();
    let mut values = vec![0.1, 1.4, 0.0, 1.4, 0.2, 1.4, 0.0, 1.4];
    let ok = simulate_many_overrides(&sc, &keys, &values, 4, &opts).unwrap();
    assert_eq!(ok.summaries.len(), 4);
    values[5] = -1.0;
    let (i, e) = simulate_many_overrides(&sc, &keys, &values, 4, &opts).unwrap_err();
    assert_eq!((i, e.key.as_str()), (2, "plant.fall_angle_rad"));
    values[5] = 1.4;
    values[6] = f64::NAN;
    let (i, e) = simulate_many_overrides(&sc, &keys, &values, 4, &opts).unwrap_err();
    assert_eq!((i, e.key.as_str()), (3, "plant.initial_state[2]"));
    assert!(e.message.contains("finite"));
    let (_, e) = simulate_many_overrides(&sc, &keys, &values[..7], 4, &opts).unwrap_err();
    assert_eq!(e.key, "values");
}
