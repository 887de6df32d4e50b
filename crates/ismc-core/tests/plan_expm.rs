//! The planned travel profiles with a cruise and without one (triangular), and the matrix
//! exponential of a matrix far beyond the Taylor polynomial's range, against closed forms:
//! terms `cargo mutants` found no Rust test holding (the in-module trapezoid test sits exactly
//! on the boundary between the two shapes).

use ismc_core::linalg::expm;
use ismc_core::reference::{Profile, ReferenceGenerator};
use ismc_core::{PhysicalParams, ReferenceConfig};

fn generator(profile: Profile, start_position_m: f64) -> ReferenceGenerator {
    let cfg = ReferenceConfig {
        profile,
        start_position_m,
        ..ReferenceConfig::default()
    };
    ReferenceGenerator::new(cfg, PhysicalParams::default())
}

fn close(got: (f64, f64), want: (f64, f64), what: &str) {
    assert!(
        (got.0 - want.0).abs() < 1e-12 && (got.1 - want.1).abs() < 1e-12,
        "{what}: {got:?} vs {want:?}"
    );
}

#[test]
fn a_long_trapezoid_accelerates_cruises_and_brakes_by_the_closed_form() {
    // D = 3 m at 0.6 m/s and 0.2 m/s^2: t_acc = v / a = 3 s over d_acc = v^2 / (2 a) = 0.9 m,
    // then (D - 2 d_acc) / v = 2 s of cruise, then 3 s of braking, from t = 1 s (times chosen
    // so that no two phase lengths add up to what they multiply to)
    for sign in [1.0, -1.0] {
        let g = generator(
            Profile::Trapezoid {
                start_s: 1.0,
                distance_m: sign * 3.0,
                max_speed_mps: 0.6,
                max_accel_mps2: 0.2,
            },
            0.3,
        );
        let at = |t: f64, pos: f64, vel: f64, what: &str| {
            close(g.plan(t), (0.3 + sign * pos, sign * vel), what)
        };
        at(0.5, 0.0, 0.0, "before the start");
        at(
            2.5,
            0.5 * 0.2 * 1.5 * 1.5,
            0.2 * 1.5,
            "accelerating, 1.5 s in",
        );
        at(4.5, 0.9 + 0.6 * 0.5, 0.6, "cruising, 0.5 s in");
        at(
            6.5,
            3.0 - 0.5 * 0.2 * 2.5 * 2.5,
            0.2 * 2.5,
            "braking, 0.5 s in",
        );
        at(
            8.5,
            3.0 - 0.5 * 0.2 * 0.5 * 0.5,
            0.2 * 0.5,
            "braking, 0.5 s before the end",
        );
        at(9.5, 3.0, 0.0, "arrived");
    }
}

#[test]
fn a_short_trapezoid_is_a_triangle_that_peaks_below_the_speed_limit() {
    // D = 0.5 m at 1 m/s and 0.5 m/s^2: v^2 / a = 2 m > D, so the peak is sqrt(D a) = 0.5 m/s
    // after t = sqrt(D / a) = 1 s, and braking starts at once
    let g = generator(
        Profile::Trapezoid {
            start_s: 0.0,
            distance_m: 0.5,
            max_speed_mps: 1.0,
            max_accel_mps2: 0.5,
        },
        0.0,
    );
    close(g.plan(0.5), (0.5 * 0.5 * 0.25, 0.25), "accelerating");
    close(g.plan(1.5), (0.5 - 0.5 * 0.5 * 0.25, 0.25), "braking");
    close(g.plan(3.0), (0.5, 0.0), "arrived");
}

#[test]
fn expm_of_a_fast_rotation_is_the_rotation() {
    // exp([[0, w], [-w, 0]] t) = [[cos wt, sin wt], [-sin wt, cos wt]]; at |w t| = 20 the
    // degree-18 Taylor polynomial alone is off by far more than its terms: only the scaling
    // and squaring makes it right
    for wt in [0.3, 20.0, -37.5] {
        let e = expm(&[[0.0, wt], [-wt, 0.0]]);
        let want = [[wt.cos(), wt.sin()], [-wt.sin(), wt.cos()]];
        for i in 0..2 {
            for j in 0..2 {
                assert!(
                    (e[i][j] - want[i][j]).abs() < 1e-12,
                    "wt {wt}: [{i}][{j}] {} vs {}",
                    e[i][j],
                    want[i][j]
                );
            }
        }
    }
    // and of a diagonal, the exponentials of the diagonal
    let e = expm(&[[3.0, 0.0, 0.0], [0.0, -12.0, 0.0], [0.0, 0.0, 0.0]]);
    for (i, want) in [3f64.exp(), (-12f64).exp(), 1.0].into_iter().enumerate() {
        assert!(
            (e[i][i] - want).abs() <= 1e-13 * want,
            "[{i}][{i}] {} vs {want}",
            e[i][i]
        );
    }
}

#[test]
fn forward_only_travel_backwards_never_asks_the_wheels_to_go_forwards() {
    // ReferenceConfig::forward_only: while the plan moves, the position reference is never
    // behind the measured position in the direction of travel. Travelling backwards at 0.1 m/s,
    // at t = 5 s the plan is at -0.5 m: a robot already at -0.7 m (ahead) is its own reference,
    // one at -0.3 m (behind) is pulled on to the plan.
    for (speed, ahead, behind) in [(-0.1, -0.7, -0.3), (0.1, 0.7, 0.3)] {
        let cfg = ReferenceConfig {
            profile: Profile::RampHold {
                start_s: 0.0,
                end_s: 10.0,
                speed_mps: speed,
            },
            forward_only: true,
            ..ReferenceConfig::default()
        };
        let g = ReferenceGenerator::new(cfg, PhysicalParams::default());
        let plan = g.plan(5.0).0;
        assert!((plan - 10.0 * speed / 2.0).abs() < 1e-12);
        let x_ref = |x: f64| g.sample(5.0, &[x, speed, 0.0, 0.0]).x_ref[0];
        assert_eq!(x_ref(ahead), ahead, "speed {speed}: ahead");
        assert_eq!(x_ref(behind), plan, "speed {speed}: behind");
        // and once the plan holds, the reference is the plan wherever the robot is
        let held = g.plan(12.0).0;
        assert_eq!(g.sample(12.0, &[ahead, 0.0, 0.0, 0.0]).x_ref[0], held);
    }
}
