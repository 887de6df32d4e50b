//! Comparisons, as IEEE-754's: a NaN is unordered with everything, `-0 == +0`.
//!
//! Each comparison orders the bits first and checks for NaNs only when that says yes.

use crate::bits::{join, split, SIGN};

/// Whether the binary64 bits `x` are a NaN: the magnitude, shifted left past the sign, is
/// above infinity's.
#[inline(always)]
pub(crate) fn is_nan(x: u64) -> bool {
    (x << 1) > 0xffe0_0000_0000_0000
}

/// Whether the high word `hi` has the exponent field of an infinity or a NaN (all ones): the
/// field, shifted to the top and back down with its sign, is -1.
#[inline(always)]
fn inf_or_nan(hi: u32) -> bool {
    ((hi << 1) as i32 >> 21) == -1
}

/// `a < b` for binary64 bits that are not NaN (anything for a NaN): with the same signs, the
/// bits compare as the numbers do, reversed for negative numbers (XOR with the sign, spread
/// over both words, reverses them); with different signs the negative one is the smaller,
/// unless both are zeros.
#[inline(always)]
fn less_ordered(a: u64, b: u64) -> bool {
    let (ahi, alo) = split(a);
    let (bhi, blo) = split(b);
    if (ahi ^ bhi) & SIGN == 0 {
        let s = ((ahi as i32) >> 31) as u32;
        join(ahi ^ s, alo ^ s) < join(bhi ^ s, blo ^ s)
    } else {
        ahi & SIGN != 0 && (((ahi | bhi) << 1) | alo | blo) != 0
    }
}

/// `a < b`, false when either is NaN.
#[inline(always)]
pub(crate) fn lt(a: u64, b: u64) -> bool {
    if inf_or_nan((a >> 32) as u32) || inf_or_nan((b >> 32) as u32) {
        return lt_special(a, b);
    }
    less_ordered(a, b)
}

/// [`lt`] when an operand is infinite or NaN.
#[cold]
#[inline(never)]
fn lt_special(a: u64, b: u64) -> bool {
    !is_nan(a) && !is_nan(b) && less_ordered(a, b)
}

/// `a <= b`, false when either is NaN.
#[inline(always)]
pub(crate) fn le(a: u64, b: u64) -> bool {
    if inf_or_nan((a >> 32) as u32) || inf_or_nan((b >> 32) as u32) {
        return le_special(a, b);
    }
    !less_ordered(b, a)
}

/// [`le`] when an operand is infinite or NaN.
#[cold]
#[inline(never)]
fn le_special(a: u64, b: u64) -> bool {
    !is_nan(a) && !is_nan(b) && !less_ordered(b, a)
}

/// `a == b`, false when either is NaN; `-0 == +0`.
#[inline(always)]
pub(crate) fn eq(a: u64, b: u64) -> bool {
    if a == b {
        return !inf_or_nan((a >> 32) as u32) || !is_nan(a);
    }
    ((a | b) << 1) == 0
}

/// Whether `a` or `b` is NaN.
#[inline(always)]
pub(crate) fn unordered(a: u64, b: u64) -> bool {
    (inf_or_nan((a >> 32) as u32) && is_nan(a)) || (inf_or_nan((b >> 32) as u32) && is_nan(b))
}
