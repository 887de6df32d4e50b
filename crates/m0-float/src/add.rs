//! Addition and subtraction: align the smaller operand to the larger one's exponent (the bits
//! it loses jammed into a sticky bit), add or subtract the significands in two words,
//! normalise, round once.

use crate::bits::{
    clz64, exp_field, is_nan, join, quiet, round_bits, round_pack, shl64, shr_jam64, split,
    DEFAULT_NAN, FRAC_HI, IMPLICIT_HI, INF_HI, SIGN,
};

/// `a + b`, correctly rounded, on binary64 bits.
#[inline(always)]
pub fn add(a: u64, b: u64) -> u64 {
    add_flipped(a, b, 0)
}

/// `a - b`, correctly rounded, on binary64 bits: `a + (-b)`, but a NaN `b` comes back with
/// its own sign, as an FPU's subtraction returns it.
#[inline(always)]
pub fn sub(a: u64, b: u64) -> u64 {
    let flip = u64::from(SIGN) << 32;
    add_flipped(a, b ^ flip, flip)
}

/// `a + b` where `b` is the caller's operand with its sign bit XORed by `flip` (0 for an
/// addition, the sign bit for a subtraction): `flip` only restores a NaN `b`'s own sign.
#[inline(always)]
fn add_flipped(a: u64, b: u64, flip: u64) -> u64 {
    let (ahi, alo) = split(a);
    let (bhi, blo) = split(b);
    // x: the operand of the larger magnitude, y the other
    let (amag, bmag) = (ahi & !SIGN, bhi & !SIGN);
    let (xhi, xlo, yhi, ylo) = if amag > bmag || (amag == bmag && alo >= blo) {
        (ahi, alo, bhi, blo)
    } else {
        (bhi, blo, ahi, alo)
    };
    let ex = exp_field(xhi);
    let ey = exp_field(yhi);
    // x infinite or NaN, or y zero or subnormal (then x may be subnormal too, never otherwise)
    if ex.wrapping_sub(1) >= 2046 || ey == 0 {
        if ex.wrapping_sub(1) < 2046 && (yhi << 1) | ylo == 0 {
            // x + 0 with x normal: common enough to answer without the call
            return join(xhi, xlo);
        }
        return add_special(a, b, flip);
    }
    add_normal(xhi, xlo, ex, yhi, ylo, ey)
}

/// The rounded sum of the normal numbers `x` and `y`, `|x| >= |y|`, `ex >= ey` their
/// exponents: [`add_core`] with the exponent kept beside the sign, in place, and checked only
/// where it can leave the normal range (a carry out of the largest binade, a cancellation).
#[inline(always)]
fn add_normal(xhi: u32, xlo: u32, ex: u32, yhi: u32, ylo: u32, ey: u32) -> u64 {
    // leading ones at bit 62: 10 guard bits below the 53
    let (mut mh, mut ml) = (
        (((xhi & FRAC_HI) | IMPLICIT_HI) << 10) | (xlo >> 22),
        xlo << 10,
    );
    let (yh, yl) = shr_jam64(
        (((yhi & FRAC_HI) | IMPLICIT_HI) << 10) | (ylo >> 22),
        ylo << 10,
        ex - ey,
    );
    // x's sign and exponent field less one (the implicit one adds it back in round_bits)
    let sign_exp = (xhi & 0xfff0_0000) - IMPLICIT_HI;
    if (xhi ^ yhi) & SIGN == 0 {
        let (l, carry) = ml.overflowing_add(yl);
        mh = mh + yh + u32::from(carry);
        ml = l;
        if mh & SIGN == 0 {
            return round_bits(sign_exp, mh, ml);
        }
        // a carry into bit 63: one place down, the exponent one up
        if ex == 2046 {
            return join((xhi & SIGN) | INF_HI, 0);
        }
        let l = (ml >> 1) | (mh << 31) | (ml & 1);
        return round_bits(sign_exp + IMPLICIT_HI, mh >> 1, l);
    }
    let (l, borrow) = ml.overflowing_sub(yl);
    mh = mh - yh - u32::from(borrow);
    ml = l;
    if mh >= 1 << 30 {
        return round_bits(sign_exp, mh, ml);
    }
    // cancellation: one place when the exponents differ by 2 or more (the guard and sticky
    // bits then round right one place up), any number when they differ by 0 or 1 (and the
    // difference is exact)
    let s = if mh >= 1 << 29 {
        1
    } else if mh | ml == 0 {
        // x - x is +0 when rounding to nearest
        return 0;
    } else {
        clz64(mh, ml) - 1
    };
    let (mh, ml) = shl64(mh, ml, s);
    if ex > s {
        round_bits(sign_exp - (s << 20), mh, ml)
    } else {
        round_pack(xhi & SIGN, ex as i32 - s as i32, mh, ml)
    }
}

/// The rounded sum of `x` and `y` with `|x| >= |y|`, both finite and nonzero: `xhi`, `yhi` their
/// high words (for the signs), `ex >= ey >= 1` their exponents (1 for a subnormal), `xm`, `ym`
/// their 53-bit significands in two words (the implicit one included for a normal number).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn add_core(xhi: u32, ex: u32, xmh: u32, xml: u32, yhi: u32, ey: u32, ymh: u32, yml: u32) -> u64 {
    let mut e = ex as i32;
    // leading one (of a normal x) at bit 62: 10 guard bits below the 53
    let (mut mh, mut ml) = ((xmh << 10) | (xml >> 22), xml << 10);
    let (yh, yl) = shr_jam64((ymh << 10) | (yml >> 22), yml << 10, ex - ey);
    if (xhi ^ yhi) & SIGN == 0 {
        let (l, carry) = ml.overflowing_add(yl);
        mh = mh + yh + u32::from(carry);
        ml = l;
        if mh & SIGN != 0 {
            ml = (ml >> 1) | (mh << 31) | (ml & 1);
            mh >>= 1;
            e += 1;
        }
    } else {
        let (l, borrow) = ml.overflowing_sub(yl);
        mh = mh - yh - u32::from(borrow);
        ml = l;
    }
    if mh < 1 << 30 {
        // cancellation (exact when it is more than one bit: the exponents differ by at most
        // one then, and the guard bits hold all of y), or subnormal operands
        if mh | ml == 0 {
            // x - x is +0 when rounding to nearest
            return 0;
        }
        let s = clz64(mh, ml) - 1;
        (mh, ml) = shl64(mh, ml, s);
        e -= s as i32;
    }
    round_pack(xhi & SIGN, e, mh, ml)
}

/// [`add_flipped`] when an operand is zero, subnormal, infinite or NaN.
#[cold]
#[inline(never)]
fn add_special(a: u64, b: u64, flip: u64) -> u64 {
    let (ahi, alo) = split(a);
    let (bhi, blo) = split(b);
    let (ea, eb) = (exp_field(ahi), exp_field(bhi));
    if ea == 0x7ff || eb == 0x7ff {
        if is_nan(ahi, alo) {
            return quiet(a);
        }
        if is_nan(bhi, blo) {
            return quiet(b ^ flip);
        }
        // inf + (-inf) is invalid; inf + anything else is that infinity
        if ea != 0x7ff {
            return b;
        }
        return if eb == 0x7ff && (ahi ^ bhi) & SIGN != 0 {
            DEFAULT_NAN
        } else {
            a
        };
    }
    // both finite (a zero operand, the common case here, first)
    let a_zero = (ahi & !SIGN) | alo == 0;
    let b_zero = (bhi & !SIGN) | blo == 0;
    if b_zero {
        // (-0) + (-0) is -0, (+0) + (-0) is +0 when rounding to nearest
        return if a_zero { join(ahi & bhi & SIGN, 0) } else { a };
    }
    if a_zero {
        return b;
    }
    // both finite and nonzero, at least one subnormal
    let (amag, bmag) = (ahi & !SIGN, bhi & !SIGN);
    let (xhi, xlo, yhi, ylo) = if amag > bmag || (amag == bmag && alo >= blo) {
        (ahi, alo, bhi, blo)
    } else {
        (bhi, blo, ahi, alo)
    };
    let (ex, ey) = (exp_field(xhi), exp_field(yhi));
    let implicit = |e: u32| if e != 0 { IMPLICIT_HI } else { 0 };
    add_core(
        xhi,
        ex.max(1),
        (xhi & FRAC_HI) | implicit(ex),
        xlo,
        yhi,
        ey.max(1),
        (yhi & FRAC_HI) | implicit(ey),
        ylo,
    )
}
