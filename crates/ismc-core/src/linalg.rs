//! Small fixed-size linear algebra: enough for the 4-state model and its
//! zero-order-hold discretisation. No allocation.

/// An `N x N` matrix stored row-major.
pub type Mat<const N: usize> = [[f64; N]; N];

/// The identity matrix.
pub fn identity<const N: usize>() -> Mat<N> {
    let mut m = [[0.0; N]; N];
    for (i, row) in m.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    m
}

/// Matrix product `a * b`.
pub fn matmul<const N: usize>(a: &Mat<N>, b: &Mat<N>) -> Mat<N> {
    let mut out = [[0.0; N]; N];
    for i in 0..N {
        for j in 0..N {
            let mut acc = 0.0;
            for k in 0..N {
                acc += a[i][k] * b[k][j];
            }
            out[i][j] = acc;
        }
    }
    out
}

fn norm_inf<const N: usize>(a: &Mat<N>) -> f64 {
    let mut best = 0.0;
    for row in a {
        let s: f64 = row.iter().map(|v| libm::fabs(*v)).sum();
        if s > best {
            best = s;
        }
    }
    best
}

/// Matrix exponential by scaling and squaring with a degree-18 Taylor
/// polynomial on the scaled matrix (norm <= 0.5), accurate to about machine
/// precision for the small, well-conditioned matrices used here.
pub fn expm<const N: usize>(a: &Mat<N>) -> Mat<N> {
    let norm = norm_inf(a);
    let mut squarings = 0u32;
    let mut scale = 1.0;
    while norm * scale > 0.5 && squarings < 64 {
        scale *= 0.5;
        squarings += 1;
    }
    let mut scaled = *a;
    for row in scaled.iter_mut() {
        for v in row.iter_mut() {
            *v *= scale;
        }
    }
    // Horner form of sum_{k=0}^{18} A^k / k!
    let mut result = identity::<N>();
    for k in (1..=18).rev() {
        let mut t = matmul(&scaled, &result);
        let inv = 1.0 / k as f64;
        for row in t.iter_mut() {
            for v in row.iter_mut() {
                *v *= inv;
            }
        }
        for (i, row) in t.iter_mut().enumerate() {
            row[i] += 1.0;
        }
        result = t;
    }
    for _ in 0..squarings {
        result = matmul(&result, &result);
    }
    result
}

/// Dot product of two 4-vectors, summed left to right.
#[inline(always)]
pub fn dot4(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

/// Sign with `sgn(0) = 0` (unlike `f64::signum`, which gives 1 for +0).
#[inline(always)]
pub fn sgn(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// `0.5 * v`, bit for bit: where the half is a normal number it is `v` with its exponent
/// decremented (exact), and otherwise (zero, subnormal results, infinities, NaN) the multiply
/// itself. On a soft-float MCU (the firmware's balance failsafe on a Cortex-M0+) this is a few
/// integer instructions instead of a whole `__aeabi_dmul`.
#[inline(always)]
pub fn half(v: f64) -> f64 {
    let b = v.to_bits();
    let exp = (b >> 52) & 0x7ff;
    if exp > 1 && exp < 0x7ff {
        f64::from_bits(b - (1u64 << 52))
    } else {
        0.5 * v
    }
}

/// `s * v` for a sign `s`, bit for bit: a sign flip where `s` is exactly -1, `v` itself where
/// it is exactly 1 (for any `v` but a NaN, whose payload the multiply may change), and
/// otherwise the multiply.
/// The configurations' `*_sign` fields are validated to be 1 or -1, so on a soft-float MCU
/// this saves a `__aeabi_dmul`; the comparisons are on the bits, not float compares.
#[inline(always)]
pub fn signed(s: f64, v: f64) -> f64 {
    const ONE: u64 = 0x3ff0_0000_0000_0000;
    const MINUS_ONE: u64 = 0xbff0_0000_0000_0000;
    const ABS: u64 = 0x7fff_ffff_ffff_ffff;
    const INF: u64 = 0x7ff0_0000_0000_0000;
    let (sb, vb) = (s.to_bits(), v.to_bits());
    if vb & ABS > INF {
        s * v
    } else if sb == ONE {
        v
    } else if sb == MINUS_ONE {
        -v
    } else {
        s * v
    }
}

const NAN_ABOVE: u64 = 0x7ff0_0000_0000_0000;
const ABS_MASK: u64 = 0x7fff_ffff_ffff_ffff;

/// `a - b`, bit for bit, without the subtraction when `b` is `+0.0` and `a` is not NaN (then
/// `a - b` is `a`): a held reference's zero speed, lean and rate cost a soft-float MCU nothing.
#[inline(always)]
pub fn minus(a: f64, b: f64) -> f64 {
    if b.to_bits() == 0 && a.to_bits() & ABS_MASK <= NAN_ABOVE {
        a
    } else {
        a - b
    }
}

/// `a + b`, bit for bit, without the addition when `b` is `+0.0` and `a` is not NaN (then
/// `a + b` is `a`, except `-0.0 + 0.0`, which is `+0.0`).
#[inline(always)]
pub fn plus(a: f64, b: f64) -> f64 {
    if b.to_bits() == 0 && a.to_bits() & ABS_MASK <= NAN_ABOVE {
        if a.to_bits() == 1 << 63 {
            0.0
        } else {
            a
        }
    } else {
        a + b
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Values at the edges of the formats: zeros, the subnormal/normal boundary, the largest
    /// finite, infinities, NaNs of both signs and payloads.
    fn edge_values() -> [f64; 16] {
        [
            0.0,
            -0.0,
            f64::from_bits(1),
            -f64::from_bits(3),
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            2.0 * f64::MIN_POSITIVE,
            f64::MIN_POSITIVE * 1.5,
            f64::from_bits(0x001f_ffff_ffff_ffff),
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::from_bits(0xfff8_0000_0000_1234),
            1.0,
        ]
    }

    fn same(a: f64, b: f64) -> bool {
        // NaN payloads are the platform's; a NaN is all that is asked for
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    #[test]
    fn half_is_the_multiply_at_the_edges() {
        for v in edge_values() {
            assert!(same(half(v), 0.5 * v), "{v:e}");
        }
    }

    #[test]
    fn signed_is_the_multiply_at_the_edges() {
        for s in [1.0, -1.0, 0.5, 0.0, -0.0, f64::NAN, 2.0] {
            for v in edge_values() {
                let got = signed(s, v);
                let want = s * v;
                if v.is_nan() || s.is_nan() {
                    assert!(got.is_nan(), "{s} * {v:e}");
                } else {
                    assert_eq!(got.to_bits(), want.to_bits(), "{s} * {v:e}");
                }
            }
        }
    }

    #[test]
    fn minus_and_plus_are_the_operations_at_the_edges() {
        for a in edge_values() {
            for b in edge_values().into_iter().chain([0.5, -2.0]) {
                assert!(same(minus(a, b), a - b), "{a:e} - {b:e}");
                assert!(same(plus(a, b), a + b), "{a:e} + {b:e}");
            }
        }
    }

    proptest! {
        #[test]
        fn minus_and_plus_are_the_operations_for_any_bits(
            a in any::<u64>(),
            b in prop_oneof![Just(0u64), Just(1u64 << 63), any::<u64>()],
        ) {
            let (a, b) = (f64::from_bits(a), f64::from_bits(b));
            prop_assert!(same(minus(a, b), a - b));
            prop_assert!(same(plus(a, b), a + b));
        }

        #[test]
        fn half_is_the_multiply_for_any_bits(bits in any::<u64>()) {
            let v = f64::from_bits(bits);
            prop_assert!(same(half(v), 0.5 * v));
        }

        #[test]
        fn signed_is_the_multiply_for_any_bits(bits in any::<u64>(), neg in any::<bool>()) {
            let v = f64::from_bits(bits);
            let s = if neg { -1.0 } else { 1.0 };
            if v.is_nan() {
                prop_assert!(signed(s, v).is_nan());
            } else {
                prop_assert_eq!(signed(s, v).to_bits(), (s * v).to_bits());
            }
        }
    }

    #[test]
    fn expm_of_rotation_generator_is_rotation() {
        let w = 1.3;
        let a: Mat<2> = [[0.0, -w], [w, 0.0]];
        let e = expm(&a);
        assert!((e[0][0] - libm::cos(w)).abs() < 1e-14);
        assert!((e[1][0] - libm::sin(w)).abs() < 1e-14);
    }

    #[test]
    fn expm_of_nilpotent_is_polynomial() {
        let a: Mat<3> = [[0.0, 2.0, 0.0], [0.0, 0.0, 3.0], [0.0, 0.0, 0.0]];
        let e = expm(&a);
        // I + A + A^2/2 exactly: A^2 = [[0,0,6],...]
        assert!((e[0][1] - 2.0).abs() < 1e-14);
        assert!((e[0][2] - 3.0).abs() < 1e-14);
        assert!((e[1][2] - 3.0).abs() < 1e-14);
    }

    #[test]
    fn sgn_of_zero_is_zero() {
        assert_eq!(sgn(0.0), 0.0);
        assert_eq!(sgn(-0.0), 0.0);
        assert_eq!(sgn(2.0), 1.0);
        assert_eq!(sgn(-1e-300), -1.0);
    }
}
