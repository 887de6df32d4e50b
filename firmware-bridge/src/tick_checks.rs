//! Per-tick checks of the firmware in integers where that decides them: on a soft-float MCU
//! the f64 comparisons they stand for cost conversions, multiplies, a rounding and compares
//! every tick (benches/README.md, "PIL benchmark").

/// Whether a tick `dt_us` [us] after the previous one overran the period: exactly
/// `factor > 0.0 && f64::from(dt_us) * f64::from(rate_hz) > f64::from(factor) * 1e6` (a
/// factor of 0, or not a number, turns the check off).
///
/// The common case, a tick no longer than one period (`dt_us * rate_hz <= 1e6`, exact in
/// `u64`) under a factor of at least 1, is `false` without a float operation: there the f64
/// product is that exact integer, at most 1e6, and `f64::from(factor) * 1e6` is at least 1e6
/// (rounding is monotonic), so the comparison is false. Anything else takes the f64 comparison
/// itself.
#[inline]
pub(crate) fn overran(dt_us: u32, rate_hz: u32, factor: f32) -> bool {
    // factor in [1, +inf] by its bits: positive, exponent at least 0, not NaN
    let at_least_one = (0x3f80_0000..=0x7f80_0000).contains(&factor.to_bits());
    if at_least_one && u64::from(dt_us) * u64::from(rate_hz) <= 1_000_000 {
        return false;
    }
    factor > 0.0 && f64::from(dt_us) * f64::from(rate_hz) > f64::from(factor) * 1e6
}

/// True when `elapsed` is certainly below `ticks_for(f64::from(seconds), rate_hz)` (the
/// firmware's seconds-to-ticks rounding: `round(seconds * rate_hz)` in f64 when that is finite
/// and at least 1, else 1), decided in integers; false when it may not be, for the caller to
/// compute the limit itself. So `!below_tick_limit(..) && elapsed >= ticks_for(..)` is
/// `elapsed >= ticks_for(..)` exactly.
///
/// For a finite `seconds >= 1`, `B = min(floor(seconds) * rate_hz, u32::MAX)` is an integer at
/// most the real product; the f64 product rounds monotonically, so it is at least `B` (exact
/// as an f64 below 2^53, and above it far beyond any `u32`), its rounding too, and the
/// saturating `as u32` at least `B` as well. When `B >= 1`, that limit is at least `B`, and
/// `elapsed < B` is below it.
#[inline]
pub(crate) fn below_tick_limit(elapsed: u32, seconds: f32, rate_hz: u32) -> bool {
    // seconds in [1, +inf) by its bits: positive, exponent at least 0, finite
    if !(0x3f80_0000..0x7f80_0000).contains(&seconds.to_bits()) {
        return false;
    }
    // `as u32` truncates a finite value >= 1 (saturating at u32::MAX)
    let bound = (u64::from(seconds as u32) * u64::from(rate_hz)).min(u64::from(u32::MAX));
    bound >= 1 && u64::from(elapsed) < bound
}

#[cfg(test)]
mod tests {
    use super::{below_tick_limit, overran};

    /// The firmware's `ticks_for` (firmware.rs), the oracle for `below_tick_limit`.
    fn ticks_for(seconds: f64, rate_hz: u32) -> u32 {
        let t = seconds * rate_hz as f64;
        if t.is_finite() && t >= 1.0 {
            libm::round(t) as u32
        } else {
            1
        }
    }

    #[test]
    fn below_tick_limit_never_hides_a_reached_limit() {
        let seconds = [
            0.0,
            -1.0,
            f32::NAN,
            f32::INFINITY,
            f32::from_bits(1),
            0.4,
            0.9999999,
            1.0,
            1.0000001,
            1.5,
            2.4999998,
            29.99,
            30.0,
            1e6,
            4.3e9,
            f32::MAX,
        ];
        let rates = [0, 1, 3, 999, 1000, 4000, 65_535, u32::MAX];
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut shortcut = 0;
        for &s in &seconds {
            for &r in &rates {
                let limit = ticks_for(f64::from(s), r);
                for e in [
                    0,
                    1,
                    limit.saturating_sub(1),
                    limit,
                    limit.saturating_add(1),
                    u32::MAX,
                ] {
                    let below = below_tick_limit(e, s, r);
                    assert!(!below || e < limit, "{e} {s} {r}: limit {limit}");
                    shortcut += u32::from(below);
                }
            }
        }
        for _ in 0..200_000 {
            let s = match next() % 3 {
                0 => f32::from_bits(next() as u32),
                _ => (next() % 100_000) as f32 / 1000.0,
            };
            let r = (next() % 10_000) as u32;
            let limit = ticks_for(f64::from(s), r);
            let e = if next() % 2 == 0 {
                (next() % 100_000) as u32
            } else {
                limit.wrapping_add((next() % 5) as u32).wrapping_sub(2)
            };
            let below = below_tick_limit(e, s, r);
            assert!(!below || e < limit, "{e} {s} {r}: limit {limit}");
            shortcut += u32::from(below);
        }
        // and it does decide the common case (a hold well inside its limit)
        assert!(below_tick_limit(100, 30.0, 1000));
        assert!(shortcut > 50_000, "{shortcut}");
    }

    /// The comparison as the firmware wrote it before (the oracle).
    fn reference(dt_us: u32, rate_hz: u32, factor: f32) -> bool {
        factor > 0.0 && f64::from(dt_us) * f64::from(rate_hz) > f64::from(factor) * 1e6
    }

    #[test]
    fn it_is_the_f64_comparison_at_the_edges_and_at_random() {
        let factors = [
            0.0,
            -0.0,
            -1.0,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::from_bits(1),
            0.999_999_94,
            1.0,
            1.000_000_1,
            1.5,
            2.0,
            1e9,
            f32::MAX,
        ];
        let rates = [1, 100, 999, 1000, 1001, 4000, 10_000, u32::MAX];
        let fixed: [u32; 13] = [
            0,
            1,
            249,
            250,
            251,
            999,
            1000,
            1001,
            1499,
            1500,
            1501,
            2000,
            u32::MAX,
        ];
        // 1e6 / rate, and one either side of it, for every rate
        let around = rates.map(|r| 1_000_000 / r);
        let dts = fixed.into_iter().chain(
            around
                .into_iter()
                .flat_map(|p| [p.saturating_sub(1), p, p + 1]),
        );
        let dts: [u32; 13 + 3 * 8] = core::array::from_fn({
            let mut it = dts;
            move |_| it.next().unwrap()
        });
        for &f in &factors {
            for &r in &rates {
                for &dt in &dts {
                    assert_eq!(overran(dt, r, f), reference(dt, r, f), "{dt} {r} {f}");
                }
            }
        }
        // xorshift: random ticks, rates and factors (factors from their bits, NaNs included)
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for _ in 0..200_000 {
            let dt = (next() % 5000) as u32;
            let r = (next() % 5000) as u32;
            let f = match next() % 3 {
                0 => f32::from_bits(next() as u32),
                1 => (next() % 4000) as f32 / 1000.0,
                _ => 1.0,
            };
            assert_eq!(overran(dt, r, f), reference(dt, r, f), "{dt} {r} {f}");
        }
    }
}
