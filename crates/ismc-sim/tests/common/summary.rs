//! The batch tests' oracle: a robot's summary from `ismc_sim::run` alone, and a summary's
//! fields as text, floats by their bits (so NaN and -0 count). Included by the batch tests
//! only (`#[path]`), so the other test binaries do not carry it unused.

use ismc_sim::{run, Scenario, Summary};

/// The summary of `sc` run alone through the single-robot runner.
pub fn alone(sc: &Scenario) -> Summary {
    let mut s = Summary::default();
    run(sc, &mut s).expect("scenario runs");
    s
}

/// Every public field of `s`, floats by their bits (the private ones, the last `u` and the
/// sign of `u1` that a summary continues from, count only in `Summary`'s `==`).
pub fn bits(s: &Summary) -> String {
    let f = |v: f64| format!("{:016x}", v.to_bits());
    let mut out = String::new();
    for v in s.final_state.iter().chain(&s.final_x_ref) {
        out += &f(*v);
    }
    for v in [
        s.first_time_s,
        s.last_time_s,
        s.u_total_variation,
        s.max_abs_theta,
        s.max_abs_u,
        s.mse_position,
        s.switching_frequency_hz(),
    ] {
        out += &f(v);
    }
    out += &format!(
        "|{}|{:?}|{}|{}|{}",
        s.u1_sign_changes,
        s.fallen_at_s.map(f64::to_bits),
        s.faults,
        s.fallen,
        s.ticks
    );
    out
}
