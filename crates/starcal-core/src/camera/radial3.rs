//! The radial distortion model of seed 001 (Yuan & Zhang 2017, eq. 3-6).
//!
//! The model is written on the *observed* (distorted) pixel offsets `d = (x - x0, y - y0)`:
//!
//! ```text
//! Δr = k1 r³ + k2 r⁵ + k3 r⁷                                   (eq. 3)
//! Δx = (x - x0)(k1 r² + k2 r⁴ + k3 r⁶), Δy likewise            (eq. 4)
//! x' = x - Δx,  y' = y - Δy                                    (eq. 5)
//! r² = (x - x0)² + (y - y0)²   (observed coordinates, pixels)
//! ```
//!
//! so the ideal offset is `e = d (1 - D(r²))` with `D = k1 r² + k2 r⁴ + k3 r⁶` and the body
//! vector follows eq. 6 (`K = 1 - D`). Pixel → ideal is closed form ([`undistort`]); ideal → pixel
//! ([`distort`]) solves the radial equation `ρ (1 - D(ρ²)) = |e|` by Newton's method, which
//! converges quadratically wherever the mapping is monotonic; outside that range it is an error.
//! Coefficients are in pixel units (`k1` in px⁻², `k2` in px⁻⁴, `k3` in px⁻⁶).

use crate::{math, Error, Vec2};
use nalgebra::{Matrix2, SMatrix};

/// `D(r²)` and `dD/d(r²)`.
#[inline]
fn poly(k: &[f64; 3], r2: f64) -> (f64, f64) {
    let d = r2 * (k[0] + r2 * (k[1] + r2 * k[2]));
    let dd = k[0] + r2 * (2.0 * k[1] + 3.0 * r2 * k[2]);
    (d, dd)
}

/// Checks that the observed offset `d` lies inside the fold of the model: the radial map
/// `ρ ↦ ρ (1 - D(ρ²))` must be increasing on the whole of `[0, |d|]` (it starts at 0 with slope
/// 1, so it is then positive too). Beyond a fold a pixel is the image of no direction of this
/// model on the branch through the centre (its ideal radius is reached from a smaller observed
/// radius too), and the inverse would silently answer for the other branch. The slope is
/// `1 - 3 k1 s - 5 k2 s² - 7 k3 s³` in `s = ρ²`, so its minimum on `[0, |d|²]` is at an end or
/// at a root of `3 k1 + 10 k2 s + 21 k3 s² = 0`. (Found by fuzzing the model inverses: first a
/// pixel beyond the fold, then one on a third, increasing branch past it.)
#[inline]
pub fn check_fold(d: &Vec2, k: &[f64; 3]) -> Result<(), Error> {
    let r2 = d.x * d.x + d.y * d.y;
    let slope = |s: f64| 1.0 - s * (3.0 * k[0] + s * (5.0 * k[1] + s * 7.0 * k[2]));
    let (a, b, c) = (21.0 * k[2], 10.0 * k[1], 3.0 * k[0]);
    let mut ok = slope(r2) > 0.0;
    let mut check = |s: f64| {
        if s > 0.0 && s < r2 {
            ok &= slope(s) > 0.0;
        }
    };
    if a == 0.0 {
        if b != 0.0 {
            check(-c / b);
        }
    } else {
        let disc = b * b - 4.0 * a * c;
        if disc >= 0.0 {
            let q = math::sqrt(disc);
            check((-b + q) / (2.0 * a));
            check((-b - q) / (2.0 * a));
        }
    }
    if ok {
        Ok(())
    } else {
        Err(Error::Degenerate(
            "the pixel lies beyond the fold of the radial distortion",
        ))
    }
}

/// Ideal offset `e` from observed offset `d` (eq. 4-5), with `∂e/∂d` and `∂e/∂(k1,k2,k3)`.
#[inline]
pub fn undistort(d: Vec2, k: &[f64; 3]) -> (Vec2, Matrix2<f64>, SMatrix<f64, 2, 3>) {
    let r2 = d.x * d.x + d.y * d.y;
    let (dr, ddr) = poly(k, r2);
    let s = 1.0 - dr;
    let e = d * s;
    let de_dd = Matrix2::identity() * s - (d * d.transpose()) * (2.0 * ddr);
    let r4 = r2 * r2;
    let de_dk = SMatrix::<f64, 2, 3>::new(
        -d.x * r2,
        -d.x * r4,
        -d.x * r4 * r2,
        -d.y * r2,
        -d.y * r4,
        -d.y * r4 * r2,
    );
    (e, de_dd, de_dk)
}

/// Observed offset `d` whose ideal offset is `e` (inverse of [`undistort`]).
pub fn distort(e: Vec2, k: &[f64; 3]) -> Result<Vec2, Error> {
    let rho_u = math::sqrt(e.x * e.x + e.y * e.y);
    if rho_u == 0.0 {
        return Ok(Vec2::zeros());
    }
    let mut rho = rho_u;
    let tol = 1e-14 * rho_u.max(1.0);
    for _ in 0..60 {
        let r2 = rho * rho;
        let (dr, ddr) = poly(k, r2);
        let g = rho * (1.0 - dr) - rho_u;
        let dg = 1.0 - dr - 2.0 * r2 * ddr;
        if dg <= 0.0 || !dg.is_finite() {
            return Err(Error::Degenerate(
                "radial distortion is not invertible at this field angle",
            ));
        }
        let step = g / dg;
        rho -= step;
        if math::abs(step) <= tol {
            return Ok(e * (rho / rho_u));
        }
    }
    Err(Error::NoConvergence {
        what: "radial3 inverse",
        iterations: 60,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const K: [f64; 3] = [3e-8, 1e-13, 1e-20];

    #[test]
    fn distort_inverts_undistort() {
        for &(x, y) in &[(0.0, 0.0), (300.0, -200.0), (-511.0, 511.0), (1.0, 0.0)] {
            let d = Vec2::new(x, y);
            let (e, _, _) = undistort(d, &K);
            let back = distort(e, &K).unwrap_or_else(|_| Vec2::new(f64::NAN, f64::NAN));
            assert!((back - d).norm() < 1e-10, "{d:?} -> {back:?}");
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let d = Vec2::new(321.0, -150.0);
        let (_, jd, jk) = undistort(d, &K);
        let h = 1e-4;
        for i in 0..2 {
            let mut dp = d;
            let mut dm = d;
            dp[i] += h;
            dm[i] -= h;
            let fd = (undistort(dp, &K).0 - undistort(dm, &K).0) / (2.0 * h);
            assert_relative_eq!(fd, jd.column(i).into_owned(), epsilon = 1e-8);
        }
        let scale = [1e-9, 1e-15, 1e-21];
        for i in 0..3 {
            let mut kp = K;
            let mut km = K;
            kp[i] += scale[i];
            km[i] -= scale[i];
            let fd = (undistort(d, &kp).0 - undistort(d, &km).0) / (2.0 * scale[i]);
            assert_relative_eq!(fd, jk.column(i).into_owned(), max_relative = 1e-6);
        }
    }

    #[test]
    fn non_monotonic_is_an_error() {
        // Strong barrel distortion folds the image over at large radii.
        let k = [1e-6, 0.0, 0.0];
        assert!(distort(Vec2::new(2000.0, 0.0), &k).is_err());
    }
}

#[cfg(test)]
mod fold_tests {
    use super::*;
    use crate::{Camera, Model, Param};

    #[test]
    fn a_pixel_past_the_fold_on_a_rising_branch_is_an_error() {
        // k2 < 0: the map rises, folds, and rises again; at this pixel the slope is positive
        // (0.03) but the map has folded on the way (found by the proptest of io::fuzz)
        let k = [9.491_631_543_168_632e-8, -3.906_837_516_289_07e-15, 0.0];
        let d = Vec2::new(
            2_293.651_265_039_177 - 512.0,
            -1_925.042_208_047_926_1 - 512.0,
        );
        assert!(check_fold(&d, &k).is_err());
        assert!(check_fold(&Vec2::new(300.0, 0.0), &k).is_ok());
    }

    /// The fuzzer's find: a pixel beyond the fold of `k2` gave a direction that maps back to
    /// another pixel; it is now an error, and inside the fold the round trip holds.
    #[test]
    fn beyond_the_fold_is_an_error() {
        let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3)
            .with(Param::K2, 2.688_135_230_832_713e-14);
        assert!(matches!(
            cam.pixel_to_vector(&Vec2::new(0.0, -1_349.138_938_947_348_4)),
            Err(Error::Degenerate(_))
        ));
        assert!(cam
            .pixel_to_vector_jac(&Vec2::new(0.0, -1_349.138_938_947_348_4))
            .is_err());
        let px = Vec2::new(900.0, 100.0);
        let back = cam
            .vector_to_pixel(&cam.pixel_to_vector(&px).unwrap())
            .unwrap();
        assert!((back - px).norm() < 1e-9);
    }
}
