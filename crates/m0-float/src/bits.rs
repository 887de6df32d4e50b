//! The pieces every operation shares: the binary64 layout in two 32-bit words, shifts of a
//! 64-bit value held as two words (ARMv6-M has no 64-bit shift; a variable `u64` shift would
//! call the runtime's `__aeabi_llsl`/`__aeabi_llsr`), a leading-zero count (the runtime's
//! `__clzsi2` otherwise), and the final rounding to nearest, ties to even.
//!
//! Conventions: `hi` is bits 63..32 of a binary64 (sign, 11-bit biased exponent, the top 20
//! fraction bits), `lo` bits 31..0. A working significand `(mhi, mlo)` holds its leading one
//! at bit 62 (bit 30 of `mhi`); the 10 bits under the 53 that are kept are the guard bits, and
//! a "sticky" bit 0 stands for any nonzero bits already shifted out ("jamming": a value that
//! lies strictly between two representable ones is represented by an odd one, which rounds the
//! same way at every guard-bit boundary).

/// The sign bit of the high word.
pub(crate) const SIGN: u32 = 0x8000_0000;
/// The 20 fraction bits of the high word.
pub(crate) const FRAC_HI: u32 = 0x000f_ffff;
/// The implicit leading one of a normal number, in the high word.
pub(crate) const IMPLICIT_HI: u32 = 0x0010_0000;
/// The quiet bit of a NaN, in the high word.
pub(crate) const QUIET_HI: u32 = 0x0008_0000;
/// The high word of +infinity.
pub(crate) const INF_HI: u32 = 0x7ff0_0000;
/// The default NaN (an invalid operation: inf - inf, 0 * inf, 0 / 0, inf / inf): positive,
/// quiet, no payload, as an ARM FPU's default NaN and compiler-builtins'.
pub(crate) const DEFAULT_NAN: u64 = 0x7ff8_0000_0000_0000;

/// The high and the low word of `x`.
#[inline(always)]
pub(crate) fn split(x: u64) -> (u32, u32) {
    ((x >> 32) as u32, x as u32)
}

/// The 64-bit value of the words `hi`, `lo`.
#[inline(always)]
pub(crate) fn join(hi: u32, lo: u32) -> u64 {
    (u64::from(hi) << 32) | u64::from(lo)
}

/// The biased exponent field of a high word.
#[inline(always)]
pub(crate) fn exp_field(hi: u32) -> u32 {
    (hi >> 20) & 0x7ff
}

/// Whether the binary64 with the words `hi`, `lo` is a NaN.
#[inline(always)]
pub(crate) fn is_nan(hi: u32, lo: u32) -> bool {
    let mag = hi & !SIGN;
    mag > INF_HI || (mag == INF_HI && lo != 0)
}

/// `x` (a NaN) made quiet, its sign and payload kept.
#[inline(always)]
pub(crate) fn quiet(x: u64) -> u64 {
    x | (u64::from(QUIET_HI) << 32)
}

/// Leading zeros of a nonzero `x`, by halving (ARMv6-M has no CLZ; `u32::leading_zeros`
/// would call the runtime's `__clzsi2`).
#[inline(always)]
pub(crate) fn clz32(mut x: u32) -> u32 {
    debug_assert!(x != 0);
    let mut n = 0;
    if x < 1 << 16 {
        n += 16;
        x <<= 16;
    }
    if x < 1 << 24 {
        n += 8;
        x <<= 8;
    }
    if x < 1 << 28 {
        n += 4;
        x <<= 4;
    }
    if x < 1 << 30 {
        n += 2;
        x <<= 2;
    }
    if x < 1 << 31 {
        n += 1;
    }
    n
}

/// Leading zeros of the nonzero 64-bit value `hi:lo`.
#[inline(always)]
pub(crate) fn clz64(hi: u32, lo: u32) -> u32 {
    if hi != 0 {
        clz32(hi)
    } else {
        32 + clz32(lo)
    }
}

/// `hi:lo << s` for `s < 64` (the bits shifted out are the caller's to know are zero).
#[inline(always)]
pub(crate) fn shl64(hi: u32, lo: u32, s: u32) -> (u32, u32) {
    debug_assert!(s < 64);
    if s < 32 {
        // (lo >> 1) >> (31 - s): lo >> (32 - s), and 0 for s = 0 (a shift by 32 is not one)
        ((hi << s) | ((lo >> 1) >> (31 - s)), lo << s)
    } else {
        (lo << (s - 32), 0)
    }
}

/// `hi:lo >> s` for any `s`, the bits shifted out ORed into bit 0 (jamming).
#[inline(always)]
pub(crate) fn shr_jam64(hi: u32, lo: u32, s: u32) -> (u32, u32) {
    if s < 32 {
        // `(x << 1) << (31 - s)` is `x << (32 - s)`, and 0 for s = 0
        let out = (lo << 1) << (31 - s);
        (
            hi >> s,
            (lo >> s) | ((hi << 1) << (31 - s)) | u32::from(out != 0),
        )
    } else if s < 64 {
        let t = s - 32;
        let out = ((hi << 1) << (31 - t)) | lo;
        (0, (hi >> t) | u32::from(out != 0))
    } else {
        (0, u32::from((hi | lo) != 0))
    }
}

/// The binary64 nearest (ties to even) to `m * 2^(e - 1023 - 62)`: `sign` is 0 or [`SIGN`],
/// `e` the biased exponent the result would have with `m`'s leading one at bit 62, which it
/// must be (`mhi` in `[2^30, 2^31)`), the bits below the 53 kept ones guard bits with bit 0
/// sticky. Rounds into the subnormals (a single rounding, after the shift) and overflows to
/// infinity.
#[inline(always)]
pub(crate) fn round_pack(sign: u32, e: i32, mhi: u32, mlo: u32) -> u64 {
    debug_assert!((1 << 30..1 << 31).contains(&mhi));
    if (e as u32).wrapping_sub(1) < 2046 {
        // the implicit one (bit 20 of the shifted high word) adds 1 to the exponent field
        round_bits(sign | ((e as u32 - 1) << 20), mhi, mlo)
    } else {
        round_pack_edge(sign, e, mhi, mlo)
    }
}

/// [`round_pack`] outside the normal exponents: infinity, or a subnormal (or zero, or the
/// smallest normal when the rounding carries into it).
#[cold]
#[inline(never)]
fn round_pack_edge(sign: u32, e: i32, mhi: u32, mlo: u32) -> u64 {
    if e > 0 {
        return join(sign | INF_HI, 0);
    }
    // shift to exponent 1; the leading one falls below bit 62, so the exponent field stays 0
    // unless the rounding carries into it (the smallest normal, exactly right)
    let (h, l) = shr_jam64(mhi, mlo, (1 - e) as u32);
    round_bits(sign, h, l)
}

/// Round `mhi:mlo` (at most 63 bits) at bit 10, ties to even, and add the result, shifted to
/// the fraction's place, to `sign_exp` (the sign and the exponent field, less the implicit
/// one's contribution). A carry out of the fraction increments the exponent: a round up to
/// the next binade, or to infinity from the largest finite exponent, is what IEEE-754 asks.
#[inline(always)]
pub(crate) fn round_bits(sign_exp: u32, mhi: u32, mlo: u32) -> u64 {
    let guard = mlo & 0x3ff;
    let lo = (mlo >> 10) | (mhi << 22);
    let hi = (mhi >> 10) + sign_exp;
    // 1 when the guard bits are over half, or exactly half with an odd result
    let inc = (guard + (lo & 1) + 0x1ff) >> 10;
    let (lo, carry) = lo.overflowing_add(inc);
    join(hi + u32::from(carry), lo)
}
