//! The conventional distortion polynomial of seed 000 (Sun, Xiao, Geng, eq. 1-7): radial
//! `k1 k2 (k3)`, decentering ("centrifugal") `p1 p2` and thin prism `s1 s2`.
//!
//! The model maps an *ideal* (undistorted) offset `e = (u, v)` from the principal point to the
//! observed offset `d = e + δ(e)` (eq. 1), with
//!
//! ```text
//! R     = k1 r² + k2 r⁴ + k3 r⁶,          r² = u² + v²
//! δu(u,v) = u R + p1 (3u² + v²) + 2 p2 u v + s1 r²
//! δv(u,v) = v R + p2 (u² + 3v²) + 2 p1 u v + s2 r²
//! ```
//!
//! which is eq. 2 + 3 + 4 summed, the standard form of Weng, Cohen & Herniou (IEEE PAMI 14(10),
//! 1992) and of seed 000's ref. 7 (Wang et al. 2008), plus the optional `k3 r⁶` term.
//!
//! **Departures from the printed text.** Seed 000 eq. 5 sums eq. 2-4 wrongly in its `δv` row:
//! it prints `p1 (3v² + u²) + 2 p2 u v + s1 (u² + v²)` where eq. 3 and 4 give
//! `p2 (u² + 3v²) + 2 p1 u v + s2 (u² + v²)`. Eq. 7 repeats the error and also has `k2 v` for
//! `k2 v_d`. We follow eq. 2-4. Eq. 6-7 then propose the "reversed" polynomial with the same form
//! evaluated at the distorted point as the inverse; that is only a first-order approximation
//! of the inverse of eq. 1. Here the inverse ([`undistort`]) is exact: Newton's method on
//! `e + δ(e) = d` with the analytic Jacobian, to 1e-12 px.
//! Units are pixels (`k1` px⁻², `p1`, `s1` px⁻¹, ...).

use crate::{Error, Vec2};
use nalgebra::{Matrix2, SMatrix};

/// Coefficients in the order `k1, k2, k3, p1, p2, s1, s2`.
pub type Coeffs = [f64; 7];

/// Observed offset `d = e + δ(e)` (eq. 1) with `∂d/∂e` and `∂d/∂(k1,k2,k3,p1,p2,s1,s2)`.
pub fn distort(e: Vec2, c: &Coeffs) -> (Vec2, Matrix2<f64>, SMatrix<f64, 2, 7>) {
    let [k1, k2, k3, p1, p2, s1, s2] = *c;
    let (u, v) = (e.x, e.y);
    let r2 = u * u + v * v;
    let r4 = r2 * r2;
    let r6 = r4 * r2;
    let rr = k1 * r2 + k2 * r4 + k3 * r6;
    let drr = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4; // dR/d(r²)
    let du = u * rr + p1 * (3.0 * u * u + v * v) + 2.0 * p2 * u * v + s1 * r2;
    let dv = v * rr + p2 * (u * u + 3.0 * v * v) + 2.0 * p1 * u * v + s2 * r2;
    let j = Matrix2::new(
        1.0 + rr + 2.0 * u * u * drr + 6.0 * p1 * u + 2.0 * p2 * v + 2.0 * s1 * u,
        2.0 * u * v * drr + 2.0 * p1 * v + 2.0 * p2 * u + 2.0 * s1 * v,
        2.0 * u * v * drr + 2.0 * p2 * u + 2.0 * p1 * v + 2.0 * s2 * u,
        1.0 + rr + 2.0 * v * v * drr + 6.0 * p2 * v + 2.0 * p1 * u + 2.0 * s2 * v,
    );
    let dc = SMatrix::<f64, 2, 7>::from_row_slice(&[
        u * r2,
        u * r4,
        u * r6,
        3.0 * u * u + v * v,
        2.0 * u * v,
        r2,
        0.0,
        v * r2,
        v * r4,
        v * r6,
        2.0 * u * v,
        u * u + 3.0 * v * v,
        0.0,
        r2,
    ]);
    (Vec2::new(u + du, v + dv), j, dc)
}

/// Ideal offset `e` with `e + δ(e) = d`, by Newton's method from `e = d`.
pub fn undistort(d: Vec2, c: &Coeffs) -> Result<Vec2, Error> {
    let mut e = d;
    let tol = 1e-13 * (1.0 + d.norm());
    for _ in 0..50 {
        let (de, j, _) = distort(e, c);
        let step = j
            .try_inverse()
            .ok_or(Error::Degenerate("distortion Jacobian is singular"))?
            * (de - d);
        e -= step;
        if !e.x.is_finite() || !e.y.is_finite() {
            return Err(Error::NonFinite("brown inverse"));
        }
        if step.norm() <= tol {
            return Ok(e);
        }
    }
    Err(Error::NoConvergence {
        what: "brown inverse",
        iterations: 50,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const C: Coeffs = [2e-8, 1e-14, 1e-21, 3e-7, -2e-7, 1e-7, -1.5e-7];

    #[test]
    fn undistort_inverts_distort() {
        for &(x, y) in &[(0.0, 0.0), (400.0, -300.0), (-500.0, 500.0)] {
            let e = Vec2::new(x, y);
            let d = distort(e, &C).0;
            let back = undistort(d, &C).unwrap_or_else(|_| Vec2::new(f64::NAN, 0.0));
            assert!((back - e).norm() < 1e-9, "{e:?} {back:?}");
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let e = Vec2::new(-250.0, 410.0);
        let (_, j, jc) = distort(e, &C);
        let h = 1e-4;
        for i in 0..2 {
            let mut ep = e;
            let mut em = e;
            ep[i] += h;
            em[i] -= h;
            let fd = (distort(ep, &C).0 - distort(em, &C).0) / (2.0 * h);
            assert_relative_eq!(fd, j.column(i).into_owned(), epsilon = 1e-8);
        }
        for i in 0..7 {
            let h = 1e-3 * C[i].abs();
            let mut cp = C;
            let mut cm = C;
            cp[i] += h;
            cm[i] -= h;
            let fd = (distort(e, &cp).0 - distort(e, &cm).0) / (2.0 * h);
            assert_relative_eq!(
                fd,
                jc.column(i).into_owned(),
                max_relative = 1e-6,
                epsilon = 1e-9
            );
        }
    }
}
