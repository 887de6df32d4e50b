//! Scenario parsing and whole runs of the SIL.

use ismc_sim::{simulate, Scenario};

#[test]
fn unknown_key_is_named_with_its_path() {
    let e = Scenario::from_json(r#"{"plant": {"friction": {"stick_bnd": 1.0}}}"#).unwrap_err();
    assert_eq!(e.key, "plant.friction.stick_bnd");
    assert!(e.message.contains("stick_bnd"), "{}", e.message);
    assert!(e.message.contains("stick_band"), "{}", e.message);
}

#[test]
fn out_of_range_is_named() {
    let e = Scenario::from_json(r#"{"period_s": -1.0}"#).unwrap_err();
    assert_eq!(e.key, "period_s");
    let e = Scenario::from_json(r#"{"controller": {"mode": "ismc", "gains": [1,2,3,4], "s": [0,0,1,0], "rho": {"rho0": 0, "rho_x2": 0, "rho_x4": 0}, "switching": "sign", "eps": 0.1}}"#).unwrap_err();
    assert_eq!(e.key, "controller.s");
}

#[test]
fn default_scenario_round_trips_through_json() {
    let sc = Scenario::default();
    let back = Scenario::from_json(&sc.to_json()).unwrap();
    assert_eq!(sc, back);
}

#[test]
fn runs_are_bit_identical() {
    let mut sc = Scenario {
        duration_s: 2.0,
        ..Default::default()
    };
    sc.plant.initial_state = [0.0, 0.0, 0.1, 0.0];
    let a = simulate(&sc).unwrap();
    let b = simulate(&sc).unwrap();
    assert_eq!(a.states.len(), 2000);
    assert!(a
        .states
        .iter()
        .flatten()
        .zip(b.states.iter().flatten())
        .all(|(x, y)| x.to_bits() == y.to_bits()));
}

#[test]
fn default_ismc_balances_from_a_tilt() {
    let mut sc = Scenario {
        duration_s: 8.0,
        ..Default::default()
    };
    sc.plant.initial_state = [0.0, 0.0, 0.1, 0.0];
    let t = simulate(&sc).unwrap();
    let n = t.time.len();
    assert!(t.fallen_at_s.is_none());
    assert!(t.states[n - 1][2].abs() < 1e-3);
    assert!(t.states[n - 1][0].abs() < 1e-2);
}
