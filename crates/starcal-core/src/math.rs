//! Deterministic scalar math.
//!
//! Every transcendental function in starcal goes through this module, which forwards to the
//! pure-Rust `libm` crate. The platform C library may differ in the last bit between machines;
//! `libm` does not, so the same input gives bit-identical output everywhere (the idea of parry's
//! `enhanced-determinism`). `sqrt` is correctly rounded in IEEE 754 and is the same either way.
//! [`sin_cos`] and [`atan`] evaluate `libm`'s own fdlibm kernels inline on the ranges the
//! per-star loops use (the same operations in the same order, so `libm`'s bits; tests against
//! `libm` itself): the call into `libm` and its range tests cost the EKF about 30 instructions
//! a star (`scripts/icount`: `ekf_update/3` 3 337 -> 3 247).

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
/// Sine and cosine together: `libm::sincos`'s bits. On its primary range, `|x|` from about
/// `2⁻²⁷ √2` to about `π/4` as `libm` tells it by the high word of `x` (a field angle, a half
/// rotation angle of up to 90°), the two fdlibm kernels it takes there are evaluated here,
/// inline (`sin_kernel`, `cos_kernel`); elsewhere (argument reduction, tiny or non-finite `x`)
/// `libm::sincos` itself.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if (0x3e46_a09e..=0x3fe9_21fb).contains(&(high_word(x) & 0x7fff_ffff)) {
        (sin_kernel(x), cos_kernel(x))
    } else {
        libm::sincos(x)
    }
}

/// The high 32 bits of `x`'s representation (sign, exponent and the top of the mantissa), by
/// which fdlibm chooses its ranges.
#[inline]
fn high_word(x: f64) -> u32 {
    (x.to_bits() >> 32) as u32
}

/// fdlibm's `__kernel_sin(x, 0, 0)` (FreeBSD `k_sin.c`, the `libm` crate's `k_sin`): `sin x` on
/// `|x| ≲ π/4`, the same operations in the same order, so the same bits.
#[inline]
fn sin_kernel(x: f64) -> f64 {
    const S: [f64; 6] = [
        f64::from_bits(0xBFC5_5555_5555_5549),
        f64::from_bits(0x3F81_1111_1110_F8A6),
        f64::from_bits(0xBF2A_01A0_19C1_61D5),
        f64::from_bits(0x3EC7_1DE3_57B1_FE7D),
        f64::from_bits(0xBE5A_E5E6_8A2B_9CEB),
        f64::from_bits(0x3DE5_D93A_5ACF_D57C),
    ];
    let z = x * x;
    let w = z * z;
    let r = S[1] + z * (S[2] + z * S[3]) + z * w * (S[4] + z * S[5]);
    let v = z * x;
    x + v * (S[0] + z * r)
}

/// fdlibm's `__kernel_cos(x, 0)` (FreeBSD `k_cos.c`, the `libm` crate's `k_cos`): `cos x` on
/// `|x| ≲ π/4`, the same operations in the same order, so the same bits. The kernel's last
/// term is `z r - x y` with the tail `y = 0` here: `x · 0` is a zero and `z r` is positive on
/// this range (`z = x² > 0`, `r ≈ z/24`), so the difference is `z r` exactly, which is taken.
#[inline]
fn cos_kernel(x: f64) -> f64 {
    const C: [f64; 6] = [
        f64::from_bits(0x3FA5_5555_5555_554C),
        f64::from_bits(0xBF56_C16C_16C1_5177),
        f64::from_bits(0x3EFA_01A0_19CB_1590),
        f64::from_bits(0xBE92_7E4F_809C_52AD),
        f64::from_bits(0x3E21_EE9E_BDB4_B1C4),
        f64::from_bits(0xBDA8_FAE9_BE88_38D4),
    ];
    let z = x * x;
    let w = z * z;
    let r = z * (C[0] + z * (C[1] + z * C[2])) + w * w * (C[3] + z * (C[4] + z * C[5]));
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    w + (((1.0 - w) - hz) + z * r)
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
/// Arc tangent: `libm::atan`'s bits, with its polynomial inline on `[2⁻²⁷, 7/16)`
/// (`atan_poly`; a field angle's tangent, an interstar angle's quotient), elsewhere
/// `libm::atan` itself.
#[inline]
pub fn atan(x: f64) -> f64 {
    if atan_poly_serves(x) {
        atan_poly(x)
    } else {
        libm::atan(x)
    }
}

/// fdlibm's coefficients of `atan t = t - t³ (a₁ + t² (a₂ + ... + t² a₁₁))` on `[0, 7/16]`, by
/// their bits (FreeBSD `s_atan.c`, as the `libm` crate's `atan` has them; `a₁ ≈ 1/3`,
/// `a₂ ≈ -1/5`, ...).
const ATAN_COEFFS: [f64; 11] = [
    f64::from_bits(0x3FD5_5555_5555_550D),
    f64::from_bits(0xBFC9_9999_9998_EBC4),
    f64::from_bits(0x3FC2_4924_9200_83FF),
    f64::from_bits(0xBFBC_71C6_FE23_1671),
    f64::from_bits(0x3FB7_45CD_C54C_206E),
    f64::from_bits(0xBFB3_B0F2_AF74_9A6D),
    f64::from_bits(0x3FB1_0D66_A0D0_3D51),
    f64::from_bits(0xBFAD_DE2D_52DE_FD9A),
    f64::from_bits(0x3FA9_7B4B_2476_0DEB),
    f64::from_bits(0xBFA2_B444_2C6A_6C2F),
    f64::from_bits(0x3F90_AD3A_E322_DA11),
];

/// `libm::atan(t)` for `t` in `[2⁻²⁷, 7/16)` (the range [`atan_poly_serves`] tests): fdlibm's
/// polynomial, the operations libm's `atan` performs there in the same order, so the same bits.
#[inline]
pub(crate) fn atan_poly(t: f64) -> f64 {
    let c = &ATAN_COEFFS;
    let z = t * t;
    let w = z * z;
    let s1 = z * (c[0] + w * (c[2] + w * (c[4] + w * (c[6] + w * (c[8] + w * c[10])))));
    let s2 = w * (c[1] + w * (c[3] + w * (c[5] + w * (c[7] + w * c[9]))));
    t - t * (s1 + s2)
}

/// Whether `t` is in `[2⁻²⁷, 7/16)`, by the high word of its bits as libm's `atan` tests it
/// (a negative or non-finite `t` is not).
#[inline]
pub(crate) fn atan_poly_serves(t: f64) -> bool {
    (0x3e40_0000..0x3fdc_0000).contains(&high_word(t))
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
    use proptest::prelude::*;

    /// The next number above a positive finite `x` (`f64::next_up`, which needs Rust 1.86).
    fn up(x: f64) -> f64 {
        f64::from_bits(x.to_bits() + 1)
    }

    /// The next number below a positive finite `x` (`f64::next_down`).
    fn down(x: f64) -> f64 {
        f64::from_bits(x.to_bits() - 1)
    }

    proptest! {
        /// The inline kernels give `libm::sincos`'s bits, on their range and off it (both
        /// signs, the edges of the range, argument reduction).
        #[test]
        fn sin_cos_is_libms(x in prop_oneof![
            -0.8..0.8f64, 1e-9..2e-8f64, -2e-8..-1e-9f64, 0.785..0.786f64, -0.786..-0.785f64,
            -1e3..1e3f64, 1e-300..1e-6f64,
        ]) {
            let (s, c) = sin_cos(x);
            let (ls, lc) = libm::sincos(x);
            prop_assert_eq!((s.to_bits(), c.to_bits()), (ls.to_bits(), lc.to_bits()));
        }

        /// fdlibm's polynomial is libm's arc tangent wherever it is taken, and `atan` is libm's
        /// everywhere.
        #[test]
        fn atan_poly_is_atan(t in prop_oneof![
            7.4e-9..7.5e-9f64, 0.0..1e-6f64, 0.0..0.4375f64, 0.4374..0.4376f64, -1.0..3.0f64,
            -1e6..1e6f64,
        ]) {
            if atan_poly_serves(t) {
                prop_assert_eq!(atan_poly(t).to_bits(), libm::atan(t).to_bits());
            }
            prop_assert_eq!(atan(t).to_bits(), libm::atan(t).to_bits());
        }
    }

    /// Every 97th high word (sign, exponent and the mantissa's top 20 bits) from 2^-27 to 2, at
    /// four low words each and both signs (2.4e6 arguments), and the range's edges with their
    /// neighbours (`up`, `down`).
    #[test]
    fn sin_cos_is_libms_across_its_range_and_at_its_edges() {
        let mut xs = alloc::vec::Vec::new();
        for hi in (0x3e40_0000u32..0x4000_0000).step_by(97) {
            for lo in [0u32, 1, 0x1234_5678, 0xffff_ffff] {
                let x = f64::from_bits((u64::from(hi) << 32) | u64::from(lo));
                xs.extend([x, -x]);
            }
        }
        for hi in [0x3e46_a09eu64, 0x3fe9_21fb, 0x3fe9_21fc] {
            for x in [
                f64::from_bits(hi << 32),
                f64::from_bits((hi << 32) | 0xffff_ffff),
            ] {
                xs.extend([x, up(x), down(x), -x]);
            }
        }
        xs.extend([
            core::f64::consts::FRAC_PI_4,
            0.0,
            -0.0,
            f64::NAN,
            f64::INFINITY,
        ]);
        for x in xs {
            let (s, c) = sin_cos(x);
            let (ls, lc) = libm::sincos(x);
            assert_eq!(
                (s.to_bits(), c.to_bits()),
                (ls.to_bits(), lc.to_bits()),
                "{x:e}"
            );
        }
    }

    #[test]
    fn the_polynomial_range_is_libms() {
        // libm's atan takes the polynomial from 2^-27 up to 7/16, exclusive
        let lo = f64::from_bits(0x3e40_0000_0000_0000);
        let hi = f64::from_bits(0x3fdc_0000_0000_0000);
        assert_eq!((lo, hi), (2f64.powi(-27), 0.4375));
        assert!(atan_poly_serves(lo) && !atan_poly_serves(hi) && atan_poly_serves(down(hi)));
        assert!(!atan_poly_serves(down(lo)) && !atan_poly_serves(-0.1));
        for t in [f64::NAN, f64::INFINITY, 0.0, -0.0] {
            assert!(!atan_poly_serves(t));
        }
        assert_eq!(
            atan_poly(down(hi)).to_bits(),
            libm::atan(down(hi)).to_bits()
        );
        assert_eq!(atan_poly(lo).to_bits(), libm::atan(lo).to_bits());
    }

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
