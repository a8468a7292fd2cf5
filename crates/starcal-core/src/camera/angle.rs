//! The angle-temperature lens model of seed 000 (Sun, Xiao, Geng), eq. 8-13.
//!
//! The model relates the field angle `α` of the incident light to the emergent angle `β` of the
//! image point and the temperature `t` (°C):
//!
//! ```text
//! β = arccos(f / sqrt(x² + y² + f²)) = atan(ρ / f)                          (eq. 12)
//! α = a1 β³ + a2 β² + a3 β + a4 t³ + a5 t² + a6 t + a7                      (eq. 11)
//! W = (-x sin α / ρ, -y sin α / ρ, cos α)                                    (eq. 13, corrected)
//! ```
//!
//! with `(x, y)` the image point relative to the principal point and `ρ = sqrt(x² + y²)`. In
//! pixels, `x / f = (x_px - x0) / fx` and likewise for `y`, so only `fx = f / pitch` (and `fy`)
//! enter. Angles in radians, `t` in °C (the paper's design temperature is 0 °C).
//!
//! **Departure from the printed text.** Eq. 13 prints the third component as `-cos α`: that is the
//! mirror image of the body frame used everywhere in starcal (boresight `+Z`, seed 001 eq. 2), and
//! would make attitude matrices improper (det = -1). We use `+cos α`.
//!
//! Forward (pixel → vector) is closed form. The inverse solves the cubic
//! `a1 β³ + a2 β² + a3 β = α - (a4 t³ + a5 t² + a6 t + a7)` for `β` by Newton's method from
//! `β = α`, which converges wherever `dα/dβ = 3 a1 β² + 2 a2 β + a3 > 0` (a monotonic lens);
//! elsewhere it is an error.

use super::{Param, PixelJacobian, VectorPartials};
use crate::{math, Error, Vec2, Vec3};
use nalgebra::{Matrix2, Matrix2x3, Matrix3x2, SMatrix};

/// `(∂α/∂a1, ..., ∂α/∂a7) = (β³, β², β, t³, t², t, 1)`.
#[inline]
pub fn basis(beta: f64, t: f64) -> [f64; 7] {
    [
        beta * beta * beta,
        beta * beta,
        beta,
        t * t * t,
        t * t,
        t,
        1.0,
    ]
}

/// `α(β, t)` of eq. 11.
#[inline]
pub fn alpha(a: &[f64; 7], beta: f64, t: f64) -> f64 {
    let b = basis(beta, t);
    let mut s = 0.0;
    for k in 0..7 {
        s += a[k] * b[k];
    }
    s
}

/// `∂α/∂β` at `β`.
#[inline]
pub fn dalpha_dbeta(a: &[f64; 7], beta: f64) -> f64 {
    3.0 * a[0] * beta * beta + 2.0 * a[1] * beta + a[2]
}

/// `β` with `α(β, t) = alpha` (inverse of eq. 11 in `β`).
pub fn beta_of(a: &[f64; 7], alpha_rad: f64, t: f64) -> Result<f64, Error> {
    let thermal = a[3] * t * t * t + a[4] * t * t + a[5] * t + a[6];
    let target = alpha_rad - thermal;
    let mut b = alpha_rad;
    for _ in 0..50 {
        let g = a[0] * b * b * b + a[1] * b * b + a[2] * b - target;
        let dg = dalpha_dbeta(a, b);
        if !(dg > 0.0) {
            return Err(Error::Degenerate(
                "angle model is not monotonic at this field angle",
            ));
        }
        let step = g / dg;
        b -= step;
        if math::abs(step) < 1e-15 {
            return Ok(b);
        }
    }
    Err(Error::NoConvergence {
        what: "angle model inverse",
        iterations: 50,
    })
}

/// Linear least-squares fit of eq. 11 to `(α, β, t)` samples ("fitting method" of seed 000):
/// returns `a1..a7` and the RMS of the fit residual `α - α̂` (rad). The columns are scaled before
/// the normal equations are solved by Cholesky. Parameters whose column has no variation (e.g. the
/// temperature terms when all samples share one temperature) are set to zero when `fit_thermal`
/// is false.
pub fn fit(
    alpha: &[f64],
    beta: &[f64],
    temp: &[f64],
    fit_thermal: bool,
) -> Result<([f64; 7], f64), Error> {
    use nalgebra::{SMatrix, SVector};
    let n = alpha.len();
    if beta.len() != n || temp.len() != n {
        return Err(Error::LengthMismatch {
            expected: n,
            got: beta.len().min(temp.len()),
        });
    }
    let active: &[usize] = if fit_thermal {
        &[0, 1, 2, 3, 4, 5, 6]
    } else {
        &[0, 1, 2, 6]
    };
    if n <= active.len() {
        return Err(Error::TooFewStars {
            needed: active.len() + 1,
            got: n,
        });
    }
    // column scales: RMS of each basis function
    let mut scale = [0.0f64; 7];
    for i in 0..n {
        let b = basis(beta[i], temp[i]);
        for k in 0..7 {
            scale[k] += b[k] * b[k];
        }
    }
    for s in &mut scale {
        *s = math::sqrt(*s / n as f64);
        if *s == 0.0 {
            *s = 1.0;
        }
    }
    let mut ata = SMatrix::<f64, 7, 7>::identity();
    let mut atb = SVector::<f64, 7>::zeros();
    for &r in active {
        ata[(r, r)] = 0.0;
    }
    for i in 0..n {
        if !(alpha[i].is_finite() && beta[i].is_finite() && temp[i].is_finite()) {
            return Err(Error::NonFinite("angle model samples"));
        }
        let b = basis(beta[i], temp[i]);
        for &r in active {
            for &c in active {
                ata[(r, c)] += b[r] / scale[r] * b[c] / scale[c];
            }
            atb[r] += b[r] / scale[r] * alpha[i];
        }
    }
    let chol = ata.cholesky().ok_or(Error::NotPositiveDefinite(
        "angle model normal equations (samples do not span the terms)",
    ))?;
    let x = chol.solve(&atb);
    let mut a = [0.0; 7];
    for &k in active {
        a[k] = x[k] / scale[k];
    }
    let mut ss = 0.0;
    for i in 0..n {
        let r = alpha[i] - self::alpha(&a, beta[i], temp[i]);
        ss += r * r;
    }
    Ok((a, math::sqrt(ss / n as f64)))
}

/// The angle model's projection (eq. 11-13) as the camera's: pixel to body direction and back,
/// with the Jacobians the calibration and the EKF use.
impl super::Camera {
    /// Seed 000 eq. 11-13: pixel → body vector of the angle model (with derivatives if `jac`).
    pub(super) fn angle_pixel_to_vector(&self, px: &Vec2, jac: bool) -> VectorPartials {
        let (fx, fy) = (self.fx(), self.fy());
        let a = self.angle_a();
        let t = self.temp_c;
        let d = px - self.principal_point();
        let m = Vec2::new(d.x / fx, d.y / fy);
        let rho = m.norm();
        let mut out = VectorPartials {
            s: Vec3::z(),
            ds_dpx: Matrix3x2::zeros(),
            dfx: Vec3::zeros(),
            dfy: Vec3::zeros(),
            square: self.square_pixels,
            g: Matrix3x2::zeros(),
            h: SMatrix::zeros(),
            coeff0: Param::A1.index(),
        };
        if rho < 1e-15 {
            // on the axis the azimuth is undefined; the model maps the centre to the boresight
            return out;
        }
        let beta = math::atan(rho);
        let al = alpha(&a, beta, t);
        let (sa, ca) = math::sin_cos(al);
        let u = m / rho;
        out.s = Vec3::new(-u.x * sa, -u.y * sa, ca);
        if !jac {
            return out;
        }
        let dw_dalpha = Vec3::new(-u.x * ca, -u.y * ca, -sa);
        let dalpha_drho = dalpha_dbeta(&a, beta) / (1.0 + rho * rho);
        // ∂W/∂m = ∂W/∂u (I - u uᵀ)/ρ + ∂W/∂α α'(ρ) uᵀ
        let du_dm = (Matrix2::identity() - u * u.transpose()) / rho;
        let dw_du = Matrix3x2::new(-sa, 0.0, 0.0, -sa, 0.0, 0.0);
        let dw_dm = dw_du * du_dm + dw_dalpha * (u.transpose() * dalpha_drho);
        let dm_dpx = Matrix2::new(1.0 / fx, 0.0, 0.0, 1.0 / fy);
        out.ds_dpx = dw_dm * dm_dpx;
        out.dfx = dw_dm.column(0) * (-m.x / fx);
        out.dfy = dw_dm.column(1) * (-m.y / fy);
        // ∂S/∂a_k = ∂W/∂α · basis_k: G = (∂W/∂α, 0), H = (basis; 0)
        out.g.set_column(0, &dw_dalpha);
        let b = basis(beta, t);
        for k in 0..7 {
            out.h[(0, k)] = b[k];
        }
        out
    }

    /// Inverse of [`Camera::angle_pixel_to_vector`]: body direction → pixel.
    pub(super) fn angle_vector_to_pixel(
        &self,
        s: &Vec3,
        jac: bool,
        out: &mut PixelJacobian,
    ) -> Result<(), Error> {
        let (fx, fy) = (self.fx(), self.fy());
        let a = self.angle_a();
        let t = self.temp_c;
        let n2 = s.dot(s);
        let r = math::sqrt(s.x * s.x + s.y * s.y);
        let al = math::atan2(r, s.z);
        *out = PixelJacobian {
            px: self.principal_point(),
            dpx_ds: Matrix2x3::zeros(),
            dpx_dp: SMatrix::zeros(),
        };
        out.dpx_dp[(0, Param::X0.index())] = 1.0;
        out.dpx_dp[(1, Param::Y0.index())] = 1.0;
        if r < 1e-15 * math::sqrt(n2) {
            return Ok(());
        }
        let beta = beta_of(&a, al, t)?;
        if !(beta < 1.5) {
            return Err(Error::BehindCamera);
        }
        let rho = math::tan(beta);
        let u = Vec2::new(-s.x / r, -s.y / r);
        let m = u * rho;
        out.px = self.principal_point() + Vec2::new(fx * m.x, fy * m.y);
        if !jac {
            return Ok(());
        }
        let dab = dalpha_dbeta(&a, beta);
        let drho_dalpha = (1.0 + rho * rho) / dab;
        // ∂α/∂s and ∂u/∂s
        let dalpha_ds =
            nalgebra::RowVector3::new(s.x * s.z / (r * n2), s.y * s.z / (r * n2), -r / n2);
        let proj = (Matrix2::identity() - u * u.transpose()) / r;
        let mut du_ds = Matrix2x3::zeros();
        du_ds.fixed_view_mut::<2, 2>(0, 0).copy_from(&(-proj));
        let dm_ds = u * (dalpha_ds * drho_dalpha) + du_ds * rho;
        let f = Matrix2::new(fx, 0.0, 0.0, fy);
        out.dpx_ds = f * dm_ds;
        if self.square_pixels {
            out.dpx_dp
                .set_column(Param::F.index(), &Vec2::new(m.x, m.y));
        } else {
            out.dpx_dp
                .set_column(Param::F.index(), &Vec2::new(m.x, 0.0));
            out.dpx_dp
                .set_column(Param::Fy.index(), &Vec2::new(0.0, m.y));
        }
        let b = basis(beta, t);
        let dpx_drho = f * u;
        for k in 0..7 {
            // α fixed: ∂β/∂a_k = -b_k / α'(β)
            let drho = (1.0 + rho * rho) * (-b[k] / dab);
            out.dpx_dp
                .set_column(Param::A1.index() + k, &(dpx_drho * drho));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: [f64; 7] = [-0.05, 0.01, 1.002, 2e-10, -3e-8, 4e-6, 1e-5];

    #[test]
    fn inverse_and_fit_recover_the_model() {
        let mut al = alloc::vec::Vec::new();
        let mut be = alloc::vec::Vec::new();
        let mut te = alloc::vec::Vec::new();
        for i in 0..40 {
            for t in [0.0, -10.0, -25.0, -50.0] {
                let b = 0.004 * f64::from(i);
                let a = alpha(&A, b, t);
                assert!((beta_of(&A, a, t).unwrap() - b).abs() < 1e-14);
                al.push(a);
                be.push(b);
                te.push(t);
            }
        }
        let (fit, rms) = fit(&al, &be, &te, true).unwrap();
        assert!(rms < 1e-14, "{rms}");
        for k in 0..7 {
            assert!(
                (fit[k] - A[k]).abs() < 1e-9 * (1.0 + A[k].abs()),
                "{k}: {} vs {}",
                fit[k],
                A[k]
            );
        }
    }
}
