//! The runtime's soft-float symbols (the ARM run-time ABI, "RTABI", section 4.1.2), which
//! compiler-builtins defines weak on this target: these strong definitions replace them in
//! any image that links this crate, so every `f64` operation the compiler lowers to a call
//! lands here.
//!
//! Each is the AAPCS base (soft-float) calling convention the compiler uses for them: a
//! double in r0:r1 (and r2:r3), a result in r0 (r0:r1 for a double), an `int` 0 or 1 for
//! the comparisons.
// `no_mangle` is what the `unsafe_code` lint flags here: a symbol name that must not clash.
// Sound: each of these names is one the ABI reserves for exactly this function with exactly
// this signature, and each implements its contract (the IEEE-754 operation on its operands),
// so a caller that the compiler emitted, expecting the runtime's routine, gets the same
// result it would have from it (or the correctly rounded one where the two would differ).
#![allow(unsafe_code)]

use crate::{add, cmp, conv, div, mul};

/// `__aeabi_dadd`: `a + b`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_dadd(a: f64, b: f64) -> f64 {
    f64::from_bits(add::add(a.to_bits(), b.to_bits()))
}

/// `__aeabi_dsub`: `a - b`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_dsub(a: f64, b: f64) -> f64 {
    f64::from_bits(add::sub(a.to_bits(), b.to_bits()))
}

/// `__aeabi_drsub`: `b - a`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_drsub(a: f64, b: f64) -> f64 {
    f64::from_bits(add::sub(b.to_bits(), a.to_bits()))
}

/// `__aeabi_dmul`: `a * b`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_dmul(a: f64, b: f64) -> f64 {
    f64::from_bits(mul::mul(a.to_bits(), b.to_bits()))
}

/// `__aeabi_ddiv`: `a / b`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_ddiv(a: f64, b: f64) -> f64 {
    f64::from_bits(div::div(a.to_bits(), b.to_bits()))
}

/// `__aeabi_i2d`: `x as f64`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_i2d(x: i32) -> f64 {
    f64::from_bits(conv::from_i32(x))
}

/// `__aeabi_ui2d`: `x as f64`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_ui2d(x: u32) -> f64 {
    f64::from_bits(conv::from_u32(x))
}

/// `__aeabi_f2d`: `x as f64`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_f2d(x: f32) -> f64 {
    f64::from_bits(conv::from_f32(x.to_bits()))
}

/// `__aeabi_d2f`: `x as f32`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_d2f(x: f64) -> f32 {
    f32::from_bits(conv::to_f32(x.to_bits()))
}

/// `__aeabi_dcmpeq`: `a == b`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_dcmpeq(a: f64, b: f64) -> i32 {
    i32::from(cmp::eq(a.to_bits(), b.to_bits()))
}

/// `__aeabi_dcmplt`: `a < b`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_dcmplt(a: f64, b: f64) -> i32 {
    i32::from(cmp::lt(a.to_bits(), b.to_bits()))
}

/// `__aeabi_dcmple`: `a <= b`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_dcmple(a: f64, b: f64) -> i32 {
    i32::from(cmp::le(a.to_bits(), b.to_bits()))
}

/// `__aeabi_dcmpgt`: `a > b`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_dcmpgt(a: f64, b: f64) -> i32 {
    i32::from(cmp::lt(b.to_bits(), a.to_bits()))
}

/// `__aeabi_dcmpge`: `a >= b`.
#[no_mangle]
pub extern "aapcs" fn __aeabi_dcmpge(a: f64, b: f64) -> i32 {
    i32::from(cmp::le(b.to_bits(), a.to_bits()))
}

/// `__aeabi_dcmpun`: whether `a` or `b` is NaN.
#[no_mangle]
pub extern "aapcs" fn __aeabi_dcmpun(a: f64, b: f64) -> i32 {
    i32::from(cmp::unordered(a.to_bits(), b.to_bits()))
}
