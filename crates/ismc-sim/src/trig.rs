//! `sin` and `cos` for the plant, written so that a loop over an array of angles vectorises:
//! no branches, no calls, only `+ - * ` and bit casts. The single-robot plant and the batched
//! one ([`crate::batch`]) both use it, so they agree bit for bit, and the result is the same
//! on every platform (it does not depend on the C library's `sin`).
//!
//! Method: `n = round(x 2/pi)` by the add-and-subtract trick, `r = x - n pi/2` with pi/2 split
//! in two (Cody-Waite; exact to ~1e-20 for `|x| < 1e5`), then Taylor polynomials of `sin r` and
//! `cos r` on `|r| <= pi/4` (truncation below 1e-19), evaluated by Estrin's scheme, and the
//! quadrant `n mod 4` from the low bits of the rounded sum. Error, for `|x| < 1e5`: within
//! 2 ulp of the true value (tested against `f64::sin`/`cos` below and in
//! `tests/trig_kernel.rs`), except where the result is itself near 0, close to a nonzero
//! multiple of pi/2: there what is left is the reduction's absolute error, below 1e-21, which
//! can be many ulps of so small a result (`sin(PI)` gives 1.224646799076922e-16 for
//! 1.2246467991473532e-16). For the plant that is an absolute error of 1e-21 in a term such
//! as `xdot cos psi` at a heading of 90 degrees; its pitch angles go through
//! `sin_cos_near_zero`, where `n = 0` and the reduction is exact. Non-finite `x` gives NaN.

/// `2 / pi`.
const FRAC_2_PI: f64 = core::f64::consts::FRAC_2_PI;
/// pi/2 rounded to its first 33 bits (1.5707963267341256) (so that `n * PIO2_HI` is exact for `|n| < 2^20`).
const PIO2_HI: f64 = f64::from_bits(0x3FF9_21FB_5440_0000);
/// `pi/2 - PIO2_HI` (6.077100506506192e-11).
const PIO2_LO: f64 = f64::from_bits(0x3DD0_B461_1A62_6331);
/// `1.5 * 2^52`: adding and subtracting it rounds to the nearest integer (ties to even) for
/// `|v| < 2^51`, and leaves that integer in the low mantissa bits.
const ROUNDER: f64 = 6_755_399_441_055_744.0;

/// Coefficients of `sin r = r + r r^2 P(r^2)`, lowest first: `(-1)^k / (2k+1)!` for
/// k = 1..8 (the next term, `r^19 / 19!`, is below 1e-19 on `|r| <= pi/4`).
const SIN_COEFFS: [f64; 8] = [
    -1.0 / 6.0,
    1.0 / 120.0,
    -1.0 / 5_040.0,
    1.0 / 362_880.0,
    -1.0 / 39_916_800.0,
    1.0 / 6_227_020_800.0,
    -1.0 / 1_307_674_368_000.0,
    1.0 / 355_687_428_096_000.0,
];

/// Coefficients of `cos r = 1 - r^2/2 + r^4 Q(r^2)`, lowest first: `(-1)^k / (2k)!` for
/// k = 2..9 (the next term, `r^20 / 20!`, is below 1e-20 on `|r| <= pi/4`).
const COS_COEFFS: [f64; 8] = [
    1.0 / 24.0,
    -1.0 / 720.0,
    1.0 / 40_320.0,
    -1.0 / 3_628_800.0,
    1.0 / 479_001_600.0,
    -1.0 / 87_178_291_200.0,
    1.0 / 20_922_789_888_000.0,
    -1.0 / 6_402_373_705_728_000.0,
];

/// `c[0] + c[1] z + ... + c[7] z^7` by Estrin's scheme, given `z^2` and `z^4`: three
/// multiply-add levels deep instead of Horner's seven, so a single robot's tick (one chain
/// through `sin_cos`) waits less for it.
#[inline(always)]
fn estrin8(c: &[f64; 8], z: f64, z2: f64, z4: f64) -> f64 {
    let p01 = c[0] + c[1] * z;
    let p23 = c[2] + c[3] * z;
    let p45 = c[4] + c[5] * z;
    let p67 = c[6] + c[7] * z;
    (p01 + z2 * p23) + z4 * (p45 + z2 * p67)
}

/// `sin x` and `cos x` [x in rad]. See the module docs for the method and the accuracy.
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    let big = x * FRAC_2_PI + ROUNDER;
    let n = big - ROUNDER;
    let quadrant = big.to_bits();
    // NaN or infinite x makes r NaN, and so both results
    let r = (x - n * PIO2_HI) - n * PIO2_LO;
    let (s, c) = kernel(r);
    // quadrant n mod 4: odd swaps sin and cos; the sign bits follow from bits 1 of n and n + 1
    let (a, b) = if quadrant & 1 != 0 { (c, s) } else { (s, c) };
    let sn = f64::from_bits(a.to_bits() ^ ((quadrant & 2) << 62));
    let cs = f64::from_bits(b.to_bits() ^ ((quadrant.wrapping_add(1) & 2) << 62));
    (sn, cs)
}

/// Below this `|x|` [rad] the range reduction of [`sin_cos`] is the identity: `x 2/pi` rounds
/// to `n = 0` (it does for `|x 2/pi| <= 0.5`, that is `|x| <= pi/4 = 0.78539...`), so
/// `r = x` exactly and the quadrant is 0.
const NO_REDUCTION: f64 = 0.785;

/// [`sin_cos`], bit for bit, with a branch: for `|x| < 0.785` rad (an upright robot's pitch)
/// it skips the range reduction, which a single robot's tick would otherwise wait on; other
/// `x` (and NaN) go through [`sin_cos`]. Not for loops meant to vectorise.
#[inline(always)]
pub fn sin_cos_near_zero(x: f64) -> (f64, f64) {
    if x.abs() < NO_REDUCTION {
        kernel(x)
    } else {
        sin_cos(x)
    }
}

/// `(sin r, cos r)` for `|r| <= pi/4` by the polynomials of the module docs.
#[inline(always)]
fn kernel(r: f64) -> (f64, f64) {
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let ps = estrin8(&SIN_COEFFS, r2, r4, r8);
    let s = r + r * (r2 * ps);
    let pc = estrin8(&COS_COEFFS, r2, r4, r8);
    let half = 0.5 * r2;
    let w = 1.0 - half;
    // 1 - r^2/2 with the rounding error of the subtraction put back
    let c = w + (((1.0 - w) - half) + r4 * pc);
    (s, c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> f64 {
        (a - b).abs() / (f64::EPSILON * b.abs().max(f64::MIN_POSITIVE))
    }

    #[test]
    fn within_two_ulp_of_std() {
        // a dense sweep over the plant's range and a sparse one far out; std's sin/cos (the C
        // library's) are correctly rounded or within 1 ulp: our error is within 2 ulp of them
        let mut worst: f64 = 0.0;
        let mut x = -4.0;
        while x < 4.0 {
            let (s, c) = sin_cos(x);
            let (es, ec) = x.sin_cos();
            // near a zero the relative error is meaningless: compare absolutely there
            for (got, want) in [(s, es), (c, ec)] {
                let e = if want.abs() > 1e-3 {
                    ulps(got, want)
                } else {
                    (got - want).abs() / f64::EPSILON
                };
                worst = worst.max(e);
            }
            x += 1.2345e-4;
        }
        for k in 0..2000 {
            let x = -1e4 + k as f64 * 10.0001;
            let (s, c) = sin_cos(x);
            assert!(
                (s - x.sin()).abs() < 1e-12 && (c - x.cos()).abs() < 1e-12,
                "{x}"
            );
        }
        assert!(worst <= 2.0, "worst error {worst} ulp");
    }

    #[test]
    fn near_zero_is_sin_cos_bit_for_bit() {
        // densely over the fast branch, both sides of its edge at 0.785 and of pi/4, beyond
        // them, and the special values
        let mut xs: Vec<f64> = (-20_000..=20_000).map(|k| k as f64 * 5e-5).collect();
        for edge in [
            NO_REDUCTION,
            core::f64::consts::FRAC_PI_4,
            1.0,
            core::f64::consts::PI,
        ] {
            let (mut below, mut above) = (edge, edge);
            for _ in 0..1000 {
                xs.extend([below, -below, above, -above]);
                below = f64::from_bits(below.to_bits() - 1);
                above = f64::from_bits(above.to_bits() + 1);
            }
        }
        xs.extend([0.0, -0.0, f64::NAN, f64::INFINITY, 3.0, -1e4]);
        xs.extend([5e-324, 1e-300, 2.0, -2.5, 10.0, 1e4, -99_999.0]);
        for x in xs {
            let (a, b) = (sin_cos(x), sin_cos_near_zero(x));
            assert_eq!(
                (a.0.to_bits(), a.1.to_bits()),
                (b.0.to_bits(), b.1.to_bits()),
                "{x:e}"
            );
        }
        // the threshold is below the last x whose reduction is the identity
        assert!((NO_REDUCTION * FRAC_2_PI).abs() < 0.5);
    }

    #[test]
    fn special_values() {
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        assert_eq!(sin_cos(-0.0), (0.0, 1.0)); // the sign of a zero sine is not kept
        let (s, c) = sin_cos(f64::NAN);
        assert!(s.is_nan() && c.is_nan());
        let (s, c) = sin_cos(f64::INFINITY);
        assert!(s.is_nan() && c.is_nan());
        let (s, c) = sin_cos(core::f64::consts::FRAC_PI_2);
        assert!((s - 1.0).abs() < 2.3e-16 && c.abs() < 1e-16);
    }
}
