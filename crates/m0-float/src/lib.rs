//! # m0-float
//!
//! IEEE-754 binary64 arithmetic in 32-bit integer code, written for ARMv6-M (the Cortex-M0 and
//! M0+ of the RP2040), where every `f64` operation is a call into the runtime's soft float.
//! compiler-builtins' generic routines work on `u64` and call the runtime again for each
//! 64-bit multiply, shift and leading-zero count, which ARMv6-M does not have; these work on
//! pairs of 32-bit words, multiply by 16-bit halves with `MULS`, divide by a reciprocal, and
//! take a short path for normal operands.
//!
//! Every result is the correctly rounded one (round to nearest, ties to even), subnormals,
//! signed zeros and infinities included: bit for bit what an FPU returns. A NaN operand
//! comes back made quiet with its payload, the first NaN operand when both are; an invalid
//! operation (`inf - inf`, `0 * inf`, `0 / 0`, `inf / inf`) returns the default NaN
//! `0x7ff8_0000_0000_0000`, as an ARM FPU does. There are no exception flags and one rounding
//! mode, as in Rust.
//!
//! On `thumbv6m`/`thumbv7m`-class bare-metal ARM targets (`target_arch = "arm"`,
//! `target_os = "none"`) the crate also defines the runtime's symbols (`__aeabi_dadd`,
//! `__aeabi_drsub`, `__aeabi_dsub`, `__aeabi_dmul`, `__aeabi_ddiv`, `__aeabi_i2d`,
//! `__aeabi_ui2d`, `__aeabi_f2d`, `__aeabi_d2f` and the `__aeabi_dcmp*` comparisons):
//! compiler-builtins defines them weak there (seen on `thumbv6m-none-eabi` with Rust 1.96), so
//! a firmware that links this crate (`use m0_float as _;`) gets
//! these routines for every `f64` operation it does, with no change to its code. Elsewhere the
//! functions below are ordinary functions, tested against the host's own `f64`.
//!
//! ```
//! assert_eq!(m0_float::mul(0.1, 3.0), 0.1 * 3.0);
//! assert_eq!(m0_float::add(1.0, f64::EPSILON / 2.0), 1.0); // a tie, to even
//! assert_eq!(m0_float::div(1.0, 3.0).to_bits(), (1.0f64 / 3.0).to_bits());
//! ```
#![no_std]

mod add;
mod bits;
mod cmp;
mod conv;
mod div;
mod mul;

#[cfg(all(target_arch = "arm", target_os = "none"))]
mod abi;

/// `a + b`, correctly rounded.
#[inline]
pub fn add(a: f64, b: f64) -> f64 {
    f64::from_bits(add::add(a.to_bits(), b.to_bits()))
}

/// `a - b`, correctly rounded.
#[inline]
pub fn sub(a: f64, b: f64) -> f64 {
    f64::from_bits(add::sub(a.to_bits(), b.to_bits()))
}

/// `a * b`, correctly rounded.
#[inline]
pub fn mul(a: f64, b: f64) -> f64 {
    f64::from_bits(mul::mul(a.to_bits(), b.to_bits()))
}

/// `a / b`, correctly rounded.
#[inline]
pub fn div(a: f64, b: f64) -> f64 {
    f64::from_bits(div::div(a.to_bits(), b.to_bits()))
}

/// `x as f64`, exact.
#[inline]
pub fn from_i32(x: i32) -> f64 {
    f64::from_bits(conv::from_i32(x))
}

/// `x as f64`, exact.
#[inline]
pub fn from_u32(x: u32) -> f64 {
    f64::from_bits(conv::from_u32(x))
}

/// `x as f64`, exact (a NaN made quiet).
#[inline]
pub fn from_f32(x: f32) -> f64 {
    f64::from_bits(conv::from_f32(x.to_bits()))
}

/// `x as f32`, rounded to nearest, ties to even (a NaN made quiet).
#[inline]
pub fn to_f32(x: f64) -> f32 {
    f32::from_bits(conv::to_f32(x.to_bits()))
}

/// `a < b` (false when either is NaN).
#[inline]
pub fn lt(a: f64, b: f64) -> bool {
    cmp::lt(a.to_bits(), b.to_bits())
}

/// `a <= b` (false when either is NaN).
#[inline]
pub fn le(a: f64, b: f64) -> bool {
    cmp::le(a.to_bits(), b.to_bits())
}

/// `a > b` (false when either is NaN).
#[inline]
pub fn gt(a: f64, b: f64) -> bool {
    cmp::lt(b.to_bits(), a.to_bits())
}

/// `a >= b` (false when either is NaN).
#[inline]
pub fn ge(a: f64, b: f64) -> bool {
    cmp::le(b.to_bits(), a.to_bits())
}

/// `a == b` (false when either is NaN; true for `-0.0 == 0.0`).
#[inline]
pub fn eq(a: f64, b: f64) -> bool {
    cmp::eq(a.to_bits(), b.to_bits())
}

/// Whether `a` or `b` is NaN.
#[inline]
pub fn unordered(a: f64, b: f64) -> bool {
    cmp::unordered(a.to_bits(), b.to_bits())
}
