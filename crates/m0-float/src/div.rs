//! Division by a reciprocal: ARMv6-M has no divide instruction, so the divisor's reciprocal
//! comes from a 128-entry table and two Newton-Raphson steps (about 30 bits), the 55-bit
//! quotient from it in two digits, and an exact remainder fixes the last units. The
//! reciprocal's accuracy decides only how many fix-up steps run, never the result: the
//! remainder is exact, so the quotient is `floor(a * 2^54 / b)` and the sticky bit
//! "remainder != 0", whatever the estimate was.

use crate::bits::{
    clz64, exp_field, is_nan, join, quiet, round_pack, shl64, split, DEFAULT_NAN, FRAC_HI,
    IMPLICIT_HI, INF_HI, SIGN,
};
use crate::mul::{mul32, mul32_high_approx};

/// `a / b`, correctly rounded, on binary64 bits.
#[inline]
pub fn div(a: u64, b: u64) -> u64 {
    let (ahi, alo) = split(a);
    let (bhi, blo) = split(b);
    let ea = exp_field(ahi);
    let eb = exp_field(bhi);
    if ea.wrapping_sub(1) >= 2046 || eb.wrapping_sub(1) >= 2046 {
        return div_special(a, b);
    }
    div_core(
        (ahi ^ bhi) & SIGN,
        ea as i32 - eb as i32,
        (ahi & FRAC_HI) | IMPLICIT_HI,
        alo,
        (bhi & FRAC_HI) | IMPLICIT_HI,
        blo,
    )
}

/// Seeds of the reciprocal: `SEED[i]` is `2^10 / d` rounded at the midpoint
/// `d = 1 + (i + 1/2) / 128` of the divisor interval `[1 + i/128, 1 + (i+1)/128)`, so that it is
/// within `1/257` of `1/d` relatively over the interval.
const SEED: [u16; 128] = {
    let mut t = [0u16; 128];
    let mut i = 0;
    while i < 128 {
        // 2^10 * 256 / (257 + 2i), rounded
        let den = 257 + 2 * i as u32;
        t[i] = ((2 * (1u32 << 18) + den) / (2 * den)) as u16;
        i += 1;
    }
    t
};

/// `2^62 / dh` to about 30 bits, for a divisor's top word `dh` in `[2^31, 2^32)`: the result is
/// in `(2^30, 2^31]` give or take its error.
#[inline(always)]
pub(crate) fn reciprocal(dh: u32) -> u32 {
    // d = dh / 2^31 in [1, 2), y = 1/d; y0 to 8 bits from the table (y0 * 2^10)
    let y0 = u32::from(SEED[((dh >> 24) & 0x7f) as usize]);
    // Newton: y1 = y0 + y0 * (1 - d * y0), on d's top 22 bits: (d * 2^21) * (y0 * 2^10)
    let e0 = ((1u32 << 31).wrapping_sub((dh >> 10) * y0)) as i32; // e0 * 2^31, |e0| < 2^-7.9
    let y1 = (y0 << 21).wrapping_add((((y0 as i32) * (e0 >> 3)) >> 7) as u32); // y1 * 2^31
                                                                               // again on all of d: e1 = 1 - d * y1 from the 64-bit product (d * 2^31) * (y1 * 2^31)
    let (ph, pl) = mul32(dh, y1);
    // e1 * 2^62 = 2^62 - ph:pl, |e1| < 2^-15, as e1 * 2^46 in an i32 (sign and magnitude)
    let (eh, el) = {
        let (l, borrow) = 0u32.overflowing_sub(pl);
        (
            (1u32 << 30)
                .wrapping_sub(ph)
                .wrapping_sub(u32::from(borrow)),
            l,
        )
    };
    let negative = eh & SIGN != 0;
    let (mh, ml) = if negative {
        // two's complement of eh:el
        let (l, c) = (!el).overflowing_add(1);
        (!eh + u32::from(c), l)
    } else {
        (eh, el)
    };
    // |e1| * 2^46; then y1 * e1 * 2^31 = (y1 * 2^31) * (|e1| * 2^46) / 2^46
    let mag = (mh << 16) | (ml >> 16);
    let corr = mul32_high_approx(y1, mag) >> 14;
    if negative {
        y1 - corr
    } else {
        y1 + corr
    }
}

/// The rounded quotient of the significands `am`, `bm` (53 bits in two words, leading one at
/// bit 52), `de` the difference of the biased exponents.
#[inline(always)]
fn div_core(sign: u32, de: i32, amh: u32, aml: u32, bmh: u32, bml: u32) -> u64 {
    // a / b in [1, 2): A = a's significand, doubled when it is smaller than b's
    let (ahi, alo, e) = if amh < bmh || (amh == bmh && aml < bml) {
        ((amh << 1) | (aml >> 31), aml << 1, de + 1022)
    } else {
        (amh, aml, de + 1023)
    };
    let y = reciprocal((bmh << 11) | (bml >> 21));
    // first digit: q0 ~ A/D * 2^29 from A's top 32 bits, taken 8 low so that the remainder is
    // never negative (the estimate is within the reciprocal's error + 1 over, + 4 under)
    let q0 = mul32_high_approx((ahi << 10) | (alo >> 22), y) - 8;
    // r0 = A * 2^29 - q0 * D, exact in 64 bits (it is in [0, 16 D) < 2^57)
    let (ph, pl) = mul_53(q0, bmh, bml);
    let (r0l, borrow) = (alo << 29).overflowing_sub(pl);
    let r0h = ((ahi << 29) | (alo >> 3))
        .wrapping_sub(ph)
        .wrapping_sub(u32::from(borrow));
    debug_assert!(r0h < 1 << 25, "r0 out of range: {r0h:#x}");
    // second digit: q1 ~ r0 * 2^25 / D, from r0's top bits (r0 / 2^25 < 2^32)
    let q1 = mul32_high_approx((r0h << 7) | (r0l >> 25), y) >> 1;
    // R = r0 * 2^25 - q1 * D, exact in 64 bits (small: within a few D of [0, D))
    let (ph, pl) = mul_53(q1, bmh, bml);
    let (mut rl, borrow) = (r0l << 25).overflowing_sub(pl);
    let mut rh = ((r0h << 25) | (r0l >> 7))
        .wrapping_sub(ph)
        .wrapping_sub(u32::from(borrow));
    // Q = q0 * 2^25 + q1, then fixed so that R is in [0, D)
    let (mut ql, c) = (q0 << 25).overflowing_add(q1);
    let mut qh = (q0 >> 7) + u32::from(c);
    while rh & SIGN != 0 {
        // R < 0: Q one too large
        let (l, c) = rl.overflowing_add(bml);
        rh = rh.wrapping_add(bmh).wrapping_add(u32::from(c));
        rl = l;
        let (l, b) = ql.overflowing_sub(1);
        qh -= u32::from(b);
        ql = l;
    }
    while rh > bmh || (rh == bmh && rl >= bml) {
        // R >= D: Q one too small
        let (l, b) = rl.overflowing_sub(bml);
        rh = rh - bmh - u32::from(b);
        rl = l;
        let (l, c) = ql.overflowing_add(1);
        qh += u32::from(c);
        ql = l;
    }
    // Q in [2^54, 2^55): to bit 62, the remainder's sign as the sticky bit
    let sticky = u32::from((rh | rl) != 0);
    round_pack(sign, e, (qh << 8) | (ql >> 24), (ql << 8) | sticky)
}

/// `q * D mod 2^64` for a 32-bit `q` and a 53-bit `D` in two words.
#[inline(always)]
fn mul_53(q: u32, dh: u32, dl: u32) -> (u32, u32) {
    let (h, l) = mul32(q, dl);
    (h.wrapping_add(q.wrapping_mul(dh)), l)
}

/// [`div`] when an operand is zero, subnormal, infinite or NaN.
#[cold]
#[inline(never)]
fn div_special(a: u64, b: u64) -> u64 {
    let (ahi, alo) = split(a);
    let (bhi, blo) = split(b);
    let sign = (ahi ^ bhi) & SIGN;
    if is_nan(ahi, alo) {
        return quiet(a);
    }
    if is_nan(bhi, blo) {
        return quiet(b);
    }
    let a_zero = (ahi & !SIGN) | alo == 0;
    let b_zero = (bhi & !SIGN) | blo == 0;
    let a_inf = exp_field(ahi) == 0x7ff;
    let b_inf = exp_field(bhi) == 0x7ff;
    if (a_inf && b_inf) || (a_zero && b_zero) {
        return DEFAULT_NAN;
    }
    if a_inf || b_zero {
        return join(sign | INF_HI, 0);
    }
    if b_inf || a_zero {
        return join(sign, 0);
    }
    let (ea, amh, aml) = right_align(ahi, alo);
    let (eb, bmh, bml) = right_align(bhi, blo);
    div_core(sign, ea - eb, amh, aml, bmh, bml)
}

/// A nonzero finite binary64's 53-bit significand, leading one at bit 52, and the biased
/// exponent that goes with it (below 1 for a subnormal): the value is
/// `(h:l) * 2^(e - 1023 - 52)`.
#[inline(always)]
pub(crate) fn right_align(hi: u32, lo: u32) -> (i32, u32, u32) {
    let e = exp_field(hi);
    if e != 0 {
        return (e as i32, (hi & FRAC_HI) | IMPLICIT_HI, lo);
    }
    let fh = hi & FRAC_HI;
    let s = clz64(fh, lo) - 11;
    let (h, l) = shl64(fh, lo, s);
    (1 - s as i32, h, l)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reciprocal against `2^62 / dh` in exact integer arithmetic, across the divisor
    /// range: every seed interval's ends and middle, and steps through all of it.
    #[test]
    fn reciprocal_is_within_its_stated_accuracy() {
        let mut worst = 0u64;
        let mut check = |dh: u32| {
            let truth = (1u128 << 62) / u128::from(dh);
            let y = u128::from(reciprocal(dh));
            let err = truth.abs_diff(y) as u64;
            worst = worst.max(err);
            // within 3 units of 2^-31: the quotient's first digit, taken 8 low, then leaves a
            // remainder in [0, 16 D) (see div_core)
            assert!(err <= 3, "dh {dh:#x}: reciprocal {y:#x}, truth {truth:#x}");
        };
        for i in 0..128u32 {
            let base = (1u32 << 31) | (i << 24);
            for off in [0u32, 1, 2, 1 << 23, (1 << 24) - 2, (1 << 24) - 1] {
                check(base | off);
            }
        }
        let mut dh = 1u32 << 31;
        while dh >= 1 << 31 {
            check(dh);
            dh = dh.wrapping_add(0x1337);
        }
        assert!(
            worst >= 1,
            "the reciprocal is exact? then the test is not testing it"
        );
    }
}
