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

#[cfg(test)]
mod tests {
    use super::*;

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
