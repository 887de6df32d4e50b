//! Recorders beside the trace: decimation, the exact summary, stopping early.

use ismc_sim::{run, simulate, simulate_every, simulate_into, Recorder, Scenario, TickRecord};

fn tilted(duration_s: f64) -> Scenario {
    let mut sc = Scenario {
        duration_s,
        ..Default::default()
    };
    sc.plant.initial_state = [0.0, 0.0, 0.1, 0.0];
    sc
}

#[test]
fn every_nth_tick_is_the_full_run_at_those_ticks() {
    let sc = tilted(2.0);
    let full = simulate(&sc).unwrap();
    let (kept, _) = simulate_every(&sc, 7).unwrap();
    // ticks 0, 7, ..., 1995: ceil(2000 / 7)
    assert_eq!(kept.time.len(), 286);
    for (i, k) in (0..full.time.len()).step_by(7).enumerate() {
        assert_eq!(kept.time[i].to_bits(), full.time[k].to_bits());
        assert_eq!(kept.states[i], full.states[k]);
        assert_eq!(kept.u[i].to_bits(), full.u[k].to_bits());
        assert_eq!(kept.sigma[i].to_bits(), full.sigma[k].to_bits());
    }
}

#[test]
fn the_summary_covers_every_tick_whatever_is_kept() {
    let sc = tilted(2.0);
    let full = simulate(&sc).unwrap();
    let (_, s) = simulate_every(&sc, 50).unwrap();
    let n = full.time.len();
    // oracle: the same numbers computed from the full trace
    let tv: f64 = full.u.windows(2).map(|w| (w[1] - w[0]).abs()).sum();
    let signs: Vec<f64> = full
        .u1
        .iter()
        .filter(|v| **v != 0.0)
        .map(|v| v.signum())
        .collect();
    let flips = signs.windows(2).filter(|w| w[0] != w[1]).count() as u64;
    let max_u = full.u.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let max_theta = full.states.iter().fold(0.0_f64, |m, x| m.max(x[2].abs()));
    assert_eq!(s.ticks, n as u64);
    assert_eq!(s.final_state, full.states[n - 1]);
    assert_eq!(s.final_x_ref, full.x_ref[n - 1]);
    assert_eq!(s.max_abs_u, max_u);
    assert_eq!(s.max_abs_theta, max_theta);
    assert!((s.u_total_variation - tv).abs() <= 1e-12 * tv.max(1.0));
    assert!(flips > 10, "the default ISMC switches: {flips}");
    assert_eq!(s.u1_sign_changes, flips);
    let duration = full.time[n - 1] - full.time[0];
    assert_eq!(s.switching_frequency_hz(), flips as f64 / duration);
    assert_eq!(s.fallen_at_s, None);
}

#[test]
fn the_fall_time_is_exact_under_decimation() {
    // wrong-sign gains cannot balance: the body falls at some tick between the kept ones
    let mut sc = tilted(3.0);
    sc.controller.gains = [10.0, 0.5, 35.0, 3.0];
    let full = simulate(&sc).unwrap();
    let fell = full.fallen_at_s.expect("it falls");
    let (_, s) = simulate_every(&sc, 1000).unwrap();
    assert_eq!(s.fallen_at_s, Some(fell));
}

struct StopAt {
    at: usize,
    seen: usize,
}

impl Recorder for StopAt {
    fn record(&mut self, _: &TickRecord) {
        self.seen += 1;
    }
    fn keep_going(&mut self, tick: usize) -> bool {
        tick < self.at
    }
}

#[test]
fn a_recorder_can_stop_the_run_early() {
    let sc = tilted(2.0);
    let mut r = StopAt { at: 99, seen: 0 };
    run(&sc, &mut r).unwrap();
    assert_eq!(r.seen, 100);
}

#[test]
fn a_reused_trace_holds_exactly_the_new_run() {
    // a trace left by a longer run that fell and turned (more ticks, a fall time, yaw
    // records) is reset and refilled by a planar run, and back: column for column the trace a
    // new `simulate` gives (Debug prints every float exactly, and `keep_yaw`)
    let mut fell = tilted(1.5);
    fell.plant.initial_state[2] = 1.2;
    fell.plant.initial_yaw_rate_radps = 0.3;
    assert!(fell.turns());
    let mut trace = simulate(&fell).unwrap();
    assert!(trace.fallen_at_s.is_some() && !trace.yaw.is_empty());
    let sc = tilted(0.5);
    assert!(!sc.turns());
    let cap = trace.u.capacity();
    simulate_into(&sc, &mut trace).unwrap();
    assert_eq!(
        format!("{trace:?}"),
        format!("{:?}", simulate(&sc).unwrap())
    );
    assert_eq!(trace.time.len(), 500);
    assert_eq!(trace.fallen_at_s, None);
    assert!(trace.yaw.is_empty() && !trace.keep_yaw);
    // the columns kept their memory
    assert_eq!(trace.u.capacity(), cap);
    let mut turning = tilted(0.3);
    turning.plant.initial_yaw_rate_radps = -0.2;
    simulate_into(&turning, &mut trace).unwrap();
    assert_eq!(
        format!("{trace:?}"),
        format!("{:?}", simulate(&turning).unwrap())
    );
    assert_eq!(trace.yaw.len(), 300);
}
