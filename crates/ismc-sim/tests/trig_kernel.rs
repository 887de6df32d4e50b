//! `ismc_sim::trig` held to its module docs: `sin_cos` within 2 ulp of the true value for
//! `|x| < 1e5` (the oracle is std's `f64::sin` / `f64::cos`, correctly rounded or within an
//! ulp), in every quadrant, across the quadrant boundaries at odd multiples of pi/4, for
//! negative, large, tiny and subnormal arguments and signed zeros; NaN for NaN and infinities.
//! (`sin_cos_near_zero` equal to `sin_cos` bit for bit is `trig.rs`'s own unit test.)
//!
//! Near a zero of sine or cosine other than `x = 0` (a multiple of pi/2) the result is a small
//! difference and the range reduction's own error is what is left: the docs bound it
//! absolutely there (below 1e-21), and so do the checks (see
//! `near_a_zero_other_than_zero_the_error_is_the_reductions_absolute_one`).

use core::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
use ismc_sim::trig::{sin_cos, sin_cos_near_zero};

/// The unit in the last place of `v` (of the binade `v` lies in; the subnormal spacing for
/// subnormals and 0).
fn ulp(v: f64) -> f64 {
    let exp = v.abs().to_bits() & 0x7ff0_0000_0000_0000;
    if exp <= 52 << 52 {
        return f64::from_bits(1);
    }
    f64::from_bits(exp - (52 << 52))
}

/// `|got - want|` in ulps of `want`.
fn ulps(got: f64, want: f64) -> f64 {
    (got - want).abs() / ulp(want)
}

/// The reduction's documented absolute accuracy: near a zero of the result (a multiple of
/// pi/2) it is the error that is left.
const REDUCTION_ABS: f64 = 1e-20;

/// Whether `got` is within `max_ulps` of `want`, or (near a zero, where the reduction's
/// error is larger than an ulp of the tiny result) within [`REDUCTION_ABS`].
fn close(got: f64, want: f64, max_ulps: f64) -> bool {
    ulps(got, want) <= max_ulps || (got - want).abs() <= REDUCTION_ABS
}

#[track_caller]
fn check(x: f64, max_ulps: f64) {
    let (s, c) = sin_cos(x);
    let (es, ec) = (x.sin(), x.cos());
    assert!(
        close(s, es, max_ulps),
        "sin({x:e}) = {s:e}, std {es:e}: {} ulp",
        ulps(s, es)
    );
    assert!(
        close(c, ec, max_ulps),
        "cos({x:e}) = {c:e}, std {ec:e}: {} ulp",
        ulps(c, ec)
    );
}

/// A fixed pseudo-random sequence in [0, 1) (splitmix64), for sweeps that are the same on
/// every run.
fn uniform(n: usize, seed: u64) -> impl Iterator<Item = f64> {
    let mut z = seed;
    (0..n).map(move |_| {
        z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut v = z;
        v = (v ^ (v >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        v = (v ^ (v >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        v ^= v >> 31;
        (v >> 11) as f64 / (1u64 << 53) as f64
    })
}

/// `x` moved by `k` representable numbers (towards +inf for k > 0).
fn nudge(x: f64, k: i64) -> f64 {
    let mut v = x;
    for _ in 0..k.unsigned_abs() {
        v = if k > 0 { v.next_up() } else { v.next_down() };
    }
    v
}

#[test]
fn every_quadrant_positive_and_negative_within_two_ulp() {
    // quadrants -8..8 (two turns either way), densely within each
    for q in -8i32..8 {
        let lo = q as f64 * FRAC_PI_2;
        for u in uniform(2000, (q + 100) as u64) {
            check(lo + u * FRAC_PI_2, 2.0);
        }
    }
    // the sign of each quadrant, as a closed form: sin > 0 in quadrants 0, 1; cos > 0 in 3, 0
    for q in -8i32..8 {
        let x = (q as f64 + 0.5) * FRAC_PI_2;
        let (s, c) = sin_cos(x);
        let m = q.rem_euclid(4);
        assert_eq!(s > 0.0, m < 2, "sin at quadrant {q}");
        assert_eq!(c > 0.0, m == 0 || m == 3, "cos at quadrant {q}");
        assert!((s.abs() - core::f64::consts::FRAC_1_SQRT_2).abs() < 1e-15);
        assert!((c.abs() - core::f64::consts::FRAC_1_SQRT_2).abs() < 1e-15);
    }
}

#[test]
fn the_reduced_argument_near_plus_and_minus_pi_over_four_within_two_ulp() {
    // The polynomials are used on |r| <= pi/4: r = +-pi/4 (the largest terms of the series,
    // the boundaries where the rounded quadrant changes) at every odd multiple of pi/4 up to
    // 200 turns out, each with its neighbours, and a dense band around the first few.
    for k in -400i64..400 {
        let x = (2 * k + 1) as f64 * FRAC_PI_4;
        for d in -40..=40 {
            check(nudge(x, d), 2.0);
        }
    }
    for k in -4i64..4 {
        let x = (2 * k + 1) as f64 * FRAC_PI_4;
        for u in uniform(4000, (k + 77) as u64) {
            check(x + (u - 0.5) * 0.02, 2.0);
        }
    }
}

#[test]
fn the_polynomials_are_unbiased_at_the_edge_of_their_range() {
    // The docs: Taylor polynomials whose truncation is below 1e-19 on |r| <= pi/4. The error
    // left is rounding, which falls on either side of the true value: over many arguments its
    // mean is a small fraction of an ulp. A term of the series with the wrong sign or size
    // (at |r| near pi/4 the last term of sin's series, r^17 / 17!, is 0.4 ulp) would show as
    // a bias of that size. std's sin and cos (within an ulp, unbiased) are the reference.
    // (Arguments the reduction leaves as they are, |x| < pi/4: further out the rounding of
    // the reduced argument, the same offset for every x of a binade, is a bias of its own.)
    for (lo, hi) in [(0.70, 0.785), (-0.785, -0.70), (0.5, 0.785)] {
        let (mut bias_s, mut bias_c, mut n) = (0.0, 0.0, 0.0);
        for u in uniform(20_000, 5) {
            let x: f64 = lo + u * (hi - lo);
            let (s, c) = sin_cos(x);
            let (es, ec) = (x.sin(), x.cos());
            bias_s += (s - es) / ulp(es) * es.signum();
            bias_c += (c - ec) / ulp(ec) * ec.signum();
            n += 1.0;
        }
        let (bs, bc) = (bias_s / n, bias_c / n);
        println!("[{lo}, {hi}]: sin {bs} cos {bc}");
        assert!(bs.abs() < 0.1, "sin's mean error on [{lo}, {hi}]: {bs} ulp");
        assert!(bc.abs() < 0.1, "cos's mean error on [{lo}, {hi}]: {bc} ulp");
    }
}

#[test]
fn large_arguments_up_to_1e5_within_two_ulp() {
    for u in uniform(40_000, 9) {
        let x = (u - 0.5) * 2e5;
        check(x, 2.0);
    }
    // the far end of the documented range, and integers (which are far from multiples of
    // pi/2 as well as close to them)
    for x in [
        99_999.999,
        -99_999.999,
        1e5 - 1.0,
        65_536.0,
        -65_536.0,
        12_345.678,
    ] {
        for d in -5..=5 {
            check(nudge(x, d), 2.0);
        }
    }
    for i in (-100_000i64..100_000).step_by(37) {
        check(i as f64, 2.0);
    }
}

#[test]
fn near_multiples_of_pi_over_two_within_the_reductions_accuracy() {
    // the results that are small (or 1) at n pi/2, n up to 63 000 (x near 1e5), each
    // multiple's nearest doubles
    for n in (-63_000i64..63_000).step_by(7) {
        let x = n as f64 * FRAC_PI_2;
        for d in -2..=2 {
            check(nudge(x, d), 2.0);
        }
    }
}

#[test]
fn near_a_zero_other_than_zero_the_error_is_the_reductions_absolute_one() {
    // the documented exception to the 2-ulp bound: at n pi/2 (n != 0) a result near 0 is
    // off by the reduction's absolute error, below 1e-21, and not within 2 ulp of so small
    // a value (sin(pi): about 285 000 ulp). A two-part pi/2 leaves about 1e-21 in r, so a
    // reduction that lost more (a part dropped, a part rounded) breaks the absolute bound.
    let mut worst_abs: f64 = 0.0;
    let mut beyond_two_ulp = 0;
    for n in (1i64..63_000).step_by(13).chain(1..=20) {
        for sign in [1.0, -1.0] {
            let x = sign * n as f64 * FRAC_PI_2;
            let (s, c) = sin_cos(x);
            let (es, ec) = (x.sin(), x.cos());
            let (small, want) = if n % 2 == 0 { (s, es) } else { (c, ec) };
            worst_abs = worst_abs.max((small - want).abs());
            if ulps(small, want) > 2.0 {
                beyond_two_ulp += 1;
            }
        }
    }
    assert!(worst_abs < 1e-21, "worst absolute error {worst_abs:e}");
    // the exception is real, as the docs' example says (they would mislead otherwise)
    assert!(ulps(sin_cos(PI).0, PI.sin()) > 1e5);
    assert!(beyond_two_ulp > 0);
}

#[test]
fn tiny_and_subnormal_arguments_give_x_and_one() {
    // below 2^-27 sin x rounds to x and cos x to 1 (x^2/6 and x^2/2 are below half an ulp)
    let mut xs = vec![
        f64::from_bits(1),
        f64::MIN_POSITIVE,
        f64::MIN_POSITIVE / 3.0,
        1e-300,
        1e-200,
        1e-100,
        1e-20,
        1e-10,
        3.7e-9,
    ];
    xs.extend(xs.clone().iter().map(|x| -x));
    for x in xs {
        let (s, c) = sin_cos(x);
        assert_eq!(s.to_bits(), x.to_bits(), "sin({x:e})");
        assert_eq!(c, 1.0, "cos({x:e})");
        assert_eq!(x.sin().to_bits(), x.to_bits()); // the oracle agrees
        let (s, c) = sin_cos_near_zero(x);
        assert_eq!((s.to_bits(), c), (x.to_bits(), 1.0), "near zero: {x:e}");
    }
    // small but not negligible: the first terms of the series matter
    for x in [1e-6, -1e-6, 1e-4, 3e-3, -0.01, 0.1, -0.3, 0.5] {
        check(x, 2.0);
    }
}

#[test]
fn signed_zeros_nan_and_infinities() {
    for z in [0.0, -0.0] {
        let (s, c) = sin_cos(z);
        assert_eq!((s, c), (0.0, 1.0), "{z:?}"); // -0.0 == 0.0: the sign is not kept
        assert_eq!(c.to_bits(), 1.0f64.to_bits());
        assert_eq!(sin_cos_near_zero(z), (0.0, 1.0));
    }
    for x in [f64::NAN, -f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let (s, c) = sin_cos(x);
        assert!(s.is_nan() && c.is_nan(), "sin_cos({x})");
        let (s, c) = sin_cos_near_zero(x);
        assert!(s.is_nan() && c.is_nan(), "sin_cos_near_zero({x})");
    }
}

#[test]
fn sine_is_odd_and_cosine_even_and_the_squares_sum_to_one() {
    for u in uniform(20_000, 3) {
        let x = (u - 0.5) * 200.0;
        let (s, c) = sin_cos(x);
        let (sn, cn) = sin_cos(-x);
        assert!(close(-sn, s, 2.0) && close(cn, c, 2.0), "{x}");
        let one = s * s + c * c;
        assert!((one - 1.0).abs() <= 4.0 * f64::EPSILON, "{x}: {one}");
    }
}
