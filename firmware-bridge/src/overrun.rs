//! The LoopOverrun check, in integers where that decides it: on a soft-float MCU the f64
//! comparison it stands for costs two conversions, two multiplies and a compare every tick
//! (benches/README.md, "PIL benchmark").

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

#[cfg(test)]
mod tests {
    use super::overran;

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
