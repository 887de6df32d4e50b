//! Multiplication from 16 x 16 -> 32-bit products (ARMv6-M's `MULS` keeps only the low 32 bits
//! of a product; a `u64` multiply would call the runtime's `__aeabi_lmul` for each 32 x 32 one).
//!
//! The short path takes ten of them: the top 64 bits of the 128-bit product of the two
//! left-aligned significands, less the low halves that reach them only through carries, which
//! leaves it at most 6 units under the truth. That is the correctly rounded result unless the
//! guard bits sit within 6 of a rounding boundary (a tie, or a carry into the kept bits), or
//! the result is subnormal: then (13 guard values in 1,024, about one product in 80 of random
//! operands) the full product, sixteen multiplies, decides.

use crate::bits::{
    clz64, exp_field, is_nan, join, quiet, round_pack, shl64, split, DEFAULT_NAN, FRAC_HI, INF_HI,
    SIGN,
};

/// `a * b`, correctly rounded: the binary64 bits of the product of the binary64 bits `a`, `b`.
#[inline]
pub fn mul(a: u64, b: u64) -> u64 {
    let (ahi, alo) = split(a);
    let (bhi, blo) = split(b);
    let ea = exp_field(ahi);
    let eb = exp_field(bhi);
    if ea.wrapping_sub(1) >= 2046 || eb.wrapping_sub(1) >= 2046 {
        return mul_special(a, b);
    }
    // significands left-aligned, the leading one at bit 63: 1.f * 2^63
    let ah = (ahi << 11) | (alo >> 21) | SIGN;
    let bh = (bhi << 11) | (blo >> 21) | SIGN;
    let sign = (ahi ^ bhi) & SIGN;
    let e = ea as i32 + eb as i32 - 1023;
    match mul_short(sign, e, ah, alo << 11, bh, blo << 11) {
        Some(r) => r,
        None => mul_exact_normal(a, b),
    }
}

/// The full 64-bit product of two 32-bit words, `(high, low)`, from four 16 x 16-bit products.
#[inline(always)]
pub(crate) fn mul32(a: u32, b: u32) -> (u32, u32) {
    let (a0, a1) = (a & 0xffff, a >> 16);
    let (b0, b1) = (b & 0xffff, b >> 16);
    let low = a0 * b0;
    let high = a1 * b1;
    let (mid, mid_carry) = (a0 * b1).overflowing_add(a1 * b0);
    let (low, low_carry) = low.overflowing_add(mid << 16);
    let high = high + (mid >> 16) + (u32::from(mid_carry) << 16) + u32::from(low_carry);
    (high, low)
}

/// The high word of `a * b`, less 0, 1 or 2 (the low partial product and the carries of the
/// middle ones dropped): three 16 x 16-bit products.
#[inline(always)]
pub(crate) fn mul32_high_approx(a: u32, b: u32) -> u32 {
    let (a0, a1) = (a & 0xffff, a >> 16);
    let (b0, b1) = (b & 0xffff, b >> 16);
    a1 * b1 + ((a1 * b0) >> 16) + ((a0 * b1) >> 16)
}

/// The rounded product of the left-aligned significands `ah:al`, `bh:bl` (leading ones at
/// bit 63), `e` the biased exponent of a product in [1, 2), from ten partial products; `None`
/// when that cannot decide it (then [`mul_exact`] does).
#[inline(always)]
fn mul_short(sign: u32, e: i32, ah: u32, al: u32, bh: u32, bl: u32) -> Option<u64> {
    // m = the top 64 bits of the product, at most 6 under: ah * bh in full, the high words of
    // the cross products ah * bl and al * bh each at most 2 under, al * bl's carry (at most 2
    // with the cross products' low words) dropped
    let (hh_h, hh_l) = mul32(ah, bh);
    let cross = u64::from(mul32_high_approx(ah, bl)) + u64::from(mul32_high_approx(al, bh));
    let (mut ml, carry) = hh_l.overflowing_add(cross as u32);
    let mut mh = hh_h + (cross >> 32) as u32 + u32::from(carry);
    let mut e_m = e;
    // a product in [2, 4): leading one at bit 63, one place down
    if mh & SIGN != 0 {
        ml = (ml >> 1) | (mh << 31);
        mh >>= 1;
        e_m += 1;
    }
    // the guard bits decide the rounding alone unless adding up to 6 (the truth) could reach
    // a tie (0x200) or carry out of them (0x400), or unless the result is not normal (a
    // subnormal rounds at another bit); then the exact product does
    let guard = ml & 0x3ff;
    if guard.wrapping_sub(0x200 - 6) <= 6
        || guard >= 0x400 - 6
        || (e_m as u32).wrapping_sub(1) >= 2046
    {
        return None;
    }
    Some(round_pack(sign, e_m, mh, ml))
}

/// [`mul`]'s result from the full product, for normal operands whose short-path result could
/// round differently: everything recomputed from the operands, so that the short path keeps
/// none of it.
#[cold]
#[inline(never)]
fn mul_exact_normal(a: u64, b: u64) -> u64 {
    let (ahi, alo) = split(a);
    let (bhi, blo) = split(b);
    let (ea, ah, al) = left_align(ahi, alo);
    let (eb, bh, bl) = left_align(bhi, blo);
    mul_exact((ahi ^ bhi) & SIGN, ea + eb - 1023, ah, al, bh, bl)
}

/// The rounded product from the full 128-bit product: for the rare guard bits at which the
/// short path's approximation could round differently.
#[inline(never)]
fn mul_exact(sign: u32, e: i32, ah: u32, al: u32, bh: u32, bl: u32) -> u64 {
    let (ll_h, ll_l) = mul32(al, bl);
    let (lh_h, lh_l) = mul32(al, bh);
    let (hl_h, hl_l) = mul32(ah, bl);
    let (hh_h, hh_l) = mul32(ah, bh);
    // the 128-bit product p3:p2:p1:p0; p0 = ll_l
    let t1 = u64::from(ll_h) + u64::from(lh_l) + u64::from(hl_l);
    let p1 = t1 as u32;
    let t2 = u64::from(lh_h) + u64::from(hl_h) + u64::from(hh_l) + (t1 >> 32);
    let p2 = t2 as u32;
    let p3 = hh_h + (t2 >> 32) as u32;
    let sticky = u32::from((p1 | ll_l) != 0);
    // the product of two numbers in [1, 2) is in [1, 4): leading one at bit 126 or 127
    if p3 & SIGN != 0 {
        round_pack(
            sign,
            e + 1,
            p3 >> 1,
            (p2 >> 1) | (p3 << 31) | (p2 & 1) | sticky,
        )
    } else {
        round_pack(sign, e, p3, p2 | sticky)
    }
}

/// [`mul`] when an operand is zero, subnormal, infinite or NaN.
#[cold]
#[inline(never)]
fn mul_special(a: u64, b: u64) -> u64 {
    let (ahi, alo) = split(a);
    let (bhi, blo) = split(b);
    let sign = (ahi ^ bhi) & SIGN;
    let a_zero = (ahi & !SIGN) | alo == 0;
    let b_zero = (bhi & !SIGN) | blo == 0;
    let (ea, eb) = (exp_field(ahi), exp_field(bhi));
    if ea == 0x7ff || eb == 0x7ff {
        if is_nan(ahi, alo) {
            return quiet(a);
        }
        if is_nan(bhi, blo) {
            return quiet(b);
        }
        // an infinity: times zero is invalid
        return if a_zero || b_zero {
            DEFAULT_NAN
        } else {
            join(sign | INF_HI, 0)
        };
    }
    // both finite: a zero (the common case here) or a subnormal
    if a_zero || b_zero {
        return join(sign, 0);
    }
    let (ea, ah, al) = left_align(ahi, alo);
    let (eb, bh, bl) = left_align(bhi, blo);
    mul_exact(sign, ea + eb - 1023, ah, al, bh, bl)
}

/// A nonzero finite binary64's significand with its leading one at bit 63 and the biased
/// exponent that goes with it (below 1 for a subnormal): the value is
/// `(h:l) * 2^(e - 1023 - 63)`.
#[inline(always)]
pub(crate) fn left_align(hi: u32, lo: u32) -> (i32, u32, u32) {
    let e = exp_field(hi);
    if e != 0 {
        return (e as i32, (hi << 11) | (lo >> 21) | SIGN, lo << 11);
    }
    let fh = hi & FRAC_HI;
    let s = clz64(fh, lo);
    let (h, l) = shl64(fh, lo, s);
    // a fraction with its top bit (bit 51) set, s = 12, is 2^-1023: exponent 0
    (12 - s as i32, h, l)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The short path's top 64 bits against the exact 128-bit product (u128 on the host): never
    /// over, at most 6 under, which is what its rounding window allows for.
    #[test]
    fn short_product_is_at_most_six_under() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut worst = 0;
        for k in 0..1_000_000u32 {
            // left-aligned significands (leading one at bit 63); every 8th pair all ones or
            // nearly, where the dropped carries are largest
            let (a, b) = if k % 8 == 0 {
                (u64::MAX - (next() & 0xff), u64::MAX - (next() & 0xff_ffff))
            } else {
                (next() | 1 << 63, next() | 1 << 63)
            };
            let exact = ((u128::from(a) * u128::from(b)) >> 64) as u64;
            let (ah, al, bh, bl) = ((a >> 32) as u32, a as u32, (b >> 32) as u32, b as u32);
            let (hh_h, hh_l) = mul32(ah, bh);
            let cross = u64::from(mul32_high_approx(ah, bl)) + u64::from(mul32_high_approx(al, bh));
            let approx = (u64::from(hh_h) << 32 | u64::from(hh_l)) + cross;
            assert!(approx <= exact && exact - approx <= 6, "{a:#x} * {b:#x}");
            worst = worst.max(exact - approx);
        }
        // the bound is not slack: the all-ones corner reaches 5 here
        assert!(worst >= 4, "worst {worst}");
    }

    /// `mul32` against the host's 64-bit product.
    #[test]
    fn mul32_is_the_full_product() {
        for (a, b) in [
            (0, 0),
            (u32::MAX, u32::MAX),
            (0xffff, 0x1_0000),
            (0x8000_0001, 3),
        ]
        .into_iter()
        .chain((0..100_000u64).map(|k| {
            let x = k.wrapping_mul(0x9e37_79b9_7f4a_7c15);
            ((x >> 32) as u32, x as u32)
        })) {
            let (h, l) = mul32(a, b);
            assert_eq!(
                u64::from(h) << 32 | u64::from(l),
                u64::from(a) * u64::from(b)
            );
        }
    }
}
