//! Deterministic scalar math.
//!
//! Every transcendental function in starcal goes through this module, which forwards to the
//! pure-Rust `libm` crate. The platform C library may differ in the last bit between machines;
//! `libm` does not, so the same input gives bit-identical output everywhere (the idea of parry's
//! `enhanced-determinism`). `sqrt` is correctly rounded in IEEE 754 and is the same either way.

/// Square root.
#[inline]
pub fn sqrt(x: f64) -> f64 {
    libm::sqrt(x)
}
/// Sine.
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}
/// Cosine.
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}
/// Sine and cosine together.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}
/// Tangent.
#[inline]
pub fn tan(x: f64) -> f64 {
    libm::tan(x)
}
/// Four-quadrant arc tangent of `y / x`.
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}
/// Arc tangent.
#[inline]
pub fn atan(x: f64) -> f64 {
    libm::atan(x)
}
/// Arc sine.
#[inline]
pub fn asin(x: f64) -> f64 {
    libm::asin(x)
}
/// Arc cosine.
#[inline]
pub fn acos(x: f64) -> f64 {
    libm::acos(x)
}
/// Natural logarithm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}
/// Exponential.
#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}
/// Absolute value.
#[inline]
pub fn abs(x: f64) -> f64 {
    libm::fabs(x)
}
/// `x` raised to the power `y`.
#[inline]
pub fn powf(x: f64, y: f64) -> f64 {
    libm::pow(x, y)
}
/// Degrees to radians.
#[inline]
pub fn deg2rad(x: f64) -> f64 {
    x * (core::f64::consts::PI / 180.0)
}
/// Radians to degrees.
#[inline]
pub fn rad2deg(x: f64) -> f64 {
    x * (180.0 / core::f64::consts::PI)
}

/// Cholesky factorisation `A = L Lᵀ` of the leading `n x n` block of `a`, in place (`L` in the
/// lower triangle; the rest of the block is left as it was). Returns `false` if the block is not
/// positive definite. For the small fixed-size systems of the fits, where the number of unknowns
/// is only known at run time and padding the matrix to its full size would factor rows that are
/// not there.
pub fn cholesky_leading<const N: usize>(a: &mut nalgebra::SMatrix<f64, N, N>, n: usize) -> bool {
    for j in 0..n.min(N) {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if !(d > 0.0) {
            return false;
        }
        let d = sqrt(d);
        let inv = 1.0 / d;
        a[(j, j)] = d;
        for i in j + 1..n {
            let mut v = a[(i, j)];
            for k in 0..j {
                v -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = v * inv;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` in place on the first `n` entries of `b`, with `L` from
/// [`cholesky_leading`].
pub fn cholesky_solve_leading<const N: usize>(
    l: &nalgebra::SMatrix<f64, N, N>,
    n: usize,
    b: &mut nalgebra::SVector<f64, N>,
) {
    let n = n.min(N);
    // the reciprocals first (independent divisions), so the substitutions are chains of
    // multiplications only
    let mut inv = [0.0; N];
    for i in 0..n {
        inv[i] = 1.0 / l[(i, i)];
    }
    for i in 0..n {
        let mut v = b[i];
        for k in 0..i {
            v -= l[(i, k)] * b[k];
        }
        b[i] = v * inv[i];
    }
    for i in (0..n).rev() {
        let mut v = b[i];
        for k in i + 1..n {
            v -= l[(k, i)] * b[k];
        }
        b[i] = v * inv[i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{SMatrix, SVector};

    #[test]
    fn leading_cholesky_solves_the_leading_block() {
        // a 3x3 SPD block inside a 5x5 matrix whose other entries are garbage
        let mut a = SMatrix::<f64, 5, 5>::repeat(7.0);
        let m = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        for i in 0..3 {
            for j in 0..3 {
                a[(i, j)] = m[i][j];
            }
        }
        let orig = a;
        assert!(cholesky_leading(&mut a, 3));
        let mut b = SVector::<f64, 5>::new(1.0, 2.0, 3.0, 9.0, 9.0);
        cholesky_solve_leading(&a, 3, &mut b);
        for i in 0..3 {
            let r: f64 = (0..3).map(|j| orig[(i, j)] * b[j]).sum();
            approx::assert_relative_eq!(r, [1.0, 2.0, 3.0][i], epsilon = 1e-14);
        }
        assert_eq!((b[3], b[4]), (9.0, 9.0));
        let mut bad = orig;
        bad[(2, 2)] = -1.0;
        assert!(!cholesky_leading(&mut bad, 3));
    }
}
