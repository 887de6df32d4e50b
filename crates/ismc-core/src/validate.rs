//! Range checks shared by the configuration types. Each type owns its defaults (`Default`) and
//! its `validate()`, here in the core, so that the SIL scenario, the host and the firmware's
//! constructor refuse the same values with the same sentence.

/// A configuration value that was refused: which field, what is allowed, what was given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InvalidParam {
    /// The offending field, as named in the config (nested fields dotted, e.g.
    /// `motor.resistance_ohm`).
    pub field: &'static str,
    /// What is allowed, e.g. `"must be a finite number > 0"`.
    pub allowed: &'static str,
    /// The refused value (signs and booleans as numbers).
    pub value: f64,
}

/// `"<field> <allowed>, got <value>"`.
impl core::fmt::Display for InvalidParam {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{} {}, got {}", self.field, self.allowed, self.value)
    }
}

impl core::error::Error for InvalidParam {}

impl InvalidParam {
    /// `allowed` and the value, without the field: `"must be ..., got <value>"` (for callers
    /// that print the field as a dotted key of their own).
    pub fn message(&self) -> InvalidParamMessage<'_> {
        InvalidParamMessage(self)
    }
}

/// [`InvalidParam`] without its field; see [`InvalidParam::message`].
#[derive(Debug, Clone, Copy)]
pub struct InvalidParamMessage<'a>(&'a InvalidParam);

impl core::fmt::Display for InvalidParamMessage<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}, got {}", self.0.allowed, self.0.value)
    }
}

fn check(
    field: &'static str,
    allowed: &'static str,
    value: f64,
    ok: bool,
) -> Result<(), InvalidParam> {
    if ok {
        Ok(())
    } else {
        Err(InvalidParam {
            field,
            allowed,
            value,
        })
    }
}

/// `Ok` when `ok`, else the refusal of `value` for `field` with the sentence `allowed`.
pub(crate) fn check_limit(
    field: &'static str,
    allowed: &'static str,
    value: f64,
    ok: bool,
) -> Result<(), InvalidParam> {
    check(field, allowed, value, ok)
}

/// Finite and `> 0`.
pub(crate) fn positive(field: &'static str, v: f64) -> Result<(), InvalidParam> {
    check(
        field,
        "must be a finite number > 0",
        v,
        v.is_finite() && v > 0.0,
    )
}

/// Finite and `>= 0`.
pub(crate) fn non_negative(field: &'static str, v: f64) -> Result<(), InvalidParam> {
    check(
        field,
        "must be a finite number >= 0",
        v,
        v.is_finite() && v >= 0.0,
    )
}

/// Finite.
pub(crate) fn finite(field: &'static str, v: f64) -> Result<(), InvalidParam> {
    check(field, "must be a finite number", v, v.is_finite())
}

/// Exactly `1` or `-1`.
pub(crate) fn unit_sign(field: &'static str, v: f64) -> Result<(), InvalidParam> {
    check(field, "must be 1 or -1", v, v == 1.0 || v == -1.0)
}

/// In `(0, 1]`.
pub(crate) fn fraction(field: &'static str, v: f64) -> Result<(), InvalidParam> {
    check(field, "must be in (0, 1]", v, v > 0.0 && v <= 1.0)
}

/// In `[0, 1)`.
pub(crate) fn fraction_below_one(field: &'static str, v: f64) -> Result<(), InvalidParam> {
    check(field, "must be in [0, 1)", v, (0.0..1.0).contains(&v))
}

/// A count `>= 1`.
pub(crate) fn at_least_one(field: &'static str, v: u32) -> Result<(), InvalidParam> {
    check(field, "must be >= 1", f64::from(v), v >= 1)
}

/// Largest accelerometer mounting offset accepted [rad].
pub const MAX_PITCH_OFFSET_RAD: f64 = 0.5;

/// A mounting pitch offset in `[-MAX_PITCH_OFFSET_RAD, MAX_PITCH_OFFSET_RAD]`.
pub(crate) fn pitch_offset(field: &'static str, v: f64) -> Result<(), InvalidParam> {
    check(
        field,
        "must be in [-0.5, 0.5] rad",
        v,
        v.is_finite() && v.abs() <= MAX_PITCH_OFFSET_RAD,
    )
}
