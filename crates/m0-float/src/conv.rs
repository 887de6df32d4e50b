//! Conversions: integers and binary32 to binary64 (exact), binary64 to binary32 (rounded to
//! nearest, ties to even).

use crate::bits::{clz32, exp_field, join, shr_jam64, split, FRAC_HI, IMPLICIT_HI, SIGN};

/// The binary64 of `sign * m`, exact (`m` has at most 32 bits); `sign` is 0 or [`SIGN`].
#[inline(always)]
fn from_u32_signed(sign: u32, m: u32) -> u64 {
    if m == 0 {
        return join(sign, 0);
    }
    let s = clz32(m);
    // leading one to bit 31: m = 1.f * 2^(31 - s), the exponent field 1023 + 31 - s
    let m = m << s;
    // the implicit one (bit 20 after the shift) adds the last 1 to the exponent field
    join(sign + ((1023 + 30 - s) << 20) + (m >> 11), m << 21)
}

/// `x as f64` for an `i32`, on binary64 bits.
#[inline]
pub fn from_i32(x: i32) -> u64 {
    let sign = if x < 0 { SIGN } else { 0 };
    from_u32_signed(sign, x.unsigned_abs())
}

/// `x as f64` for a `u32`, on binary64 bits.
#[inline]
pub fn from_u32(x: u32) -> u64 {
    from_u32_signed(0, x)
}

/// `x as f64` for the binary32 bits `x`, on binary64 bits: exact; a NaN is made quiet, its
/// payload kept (as an FPU's conversion does).
#[inline]
pub fn from_f32(x: u32) -> u64 {
    let sign = x & SIGN;
    let e = (x >> 23) & 0xff;
    let frac = x & 0x7f_ffff;
    if e.wrapping_sub(1) < 254 {
        // normal: rebias 127 -> 1023
        return join(sign | ((e + 896) << 20) | (frac >> 3), frac << 29);
    }
    if e == 0xff {
        let quiet = if frac != 0 { 0x0008_0000 } else { 0 };
        return join(sign | 0x7ff0_0000 | quiet | (frac >> 3), frac << 29);
    }
    if frac == 0 {
        return join(sign, 0);
    }
    // subnormal: frac * 2^-149, normal in binary64
    let s = clz32(frac) - 8; // leading one to bit 23
    let m = (frac << s) & 0x7f_ffff;
    join(sign | ((897 - s) << 20) | (m >> 3), m << 29)
}

/// `x as f32` for the binary64 bits `x`, on binary32 bits: rounded to nearest, ties to even,
/// into the binary32 subnormals and to infinity; a NaN is made quiet, the top of its payload
/// kept.
#[inline]
pub fn to_f32(x: u64) -> u32 {
    let (hi, lo) = split(x);
    let sign = hi & SIGN;
    let e = exp_field(hi);
    let ef = e as i32 - 896; // the binary32 exponent field
    if (ef as u32).wrapping_sub(1) < 254 {
        // a normal binary32: 29 bits dropped, rounded at bit 29 of the low word
        let frac = ((hi & FRAC_HI) << 3) | (lo >> 29);
        let guard = lo & 0x1fff_ffff;
        let inc = (guard + (frac & 1) + 0x0fff_ffff) >> 29;
        // a carry out of the fraction increments the exponent (the next binade, or infinity)
        return (sign | ((ef as u32) << 23)) + frac + inc;
    }
    to_f32_edge(sign, e, ef, hi, lo)
}

/// [`to_f32`] outside the normal binary32 range: infinity or NaN, overflow, a binary32
/// subnormal or zero.
#[cold]
#[inline(never)]
fn to_f32_edge(sign: u32, e: u32, ef: i32, hi: u32, lo: u32) -> u32 {
    if e == 0x7ff {
        let payload = ((hi & FRAC_HI) << 3) | (lo >> 29);
        let is_nan = (hi & FRAC_HI) | lo != 0;
        return if is_nan {
            sign | 0x7fc0_0000 | payload
        } else {
            sign | 0x7f80_0000
        };
    }
    if e == 0 {
        // zero or a binary64 subnormal: under half the least binary32 subnormal
        return sign;
    }
    if ef >= 255 {
        return sign | 0x7f80_0000;
    }
    // a binary32 subnormal: the 53-bit significand to fewer than 24 bits; 2 extra bits kept,
    // the rest jammed
    let drop = 29 + (1 - ef) as u32;
    let (_, v) = shr_jam64((hi & FRAC_HI) | IMPLICIT_HI, lo, drop - 2);
    let guard = v & 3;
    let v = v >> 2;
    let inc = (guard + (v & 1) + 1) >> 2;
    // a carry into bit 23 makes it the least normal, exactly right
    sign + v + inc
}
