//! Attitude quaternions, attitude matrices, Rodrigues parameters and yaw/pitch/roll.
//!
//! # Algebra
//!
//! A [`Quaternion`] is stored **scalar first**, `q = (q0, q1, q2, q3) = (cos θ/2, e sin θ/2)`.
//! Its attitude matrix is Shuster's (seed 000 eq. 18-19)
//!
//! ```text
//! A(q) = q qᵀ + (q0 I - [q×])² = (q0² - |q|²) I + 2 q qᵀ - 2 q0 [q×],
//! [q×] = [[0, -q3, q2], [q3, 0, -q1], [-q2, q1, 0]],
//! ```
//!
//! a *passive* transformation: a quaternion named `q_b_from_a` maps a vector's components in
//! frame `a` to its components in frame `b`, `v_b = A(q_b_from_a) v_a`. In starcal the attitude
//! is always `q_body_from_inertial`. `A(q)` is the transpose of the active Hamilton rotation
//! matrix of `q`.
//!
//! Composition follows the matrices: `compose(q_c_b, q_b_a) = q_c_a` with
//! `A(q_c_a) = A(q_c_b) A(q_b_a)`. In Hamilton's product this is `q_b_a ⊗ q_c_b`.
//!
//! `q` and `-q` are the same attitude; functions that return a quaternion return the one with
//! `q0 >= 0`.
//!
//! Small attitude errors are expressed as a rotation vector `δθ` in the *body* frame,
//! `A_est ≈ (I - [δθ×]) A_true` (see [`Quaternion::error_angles`]).

use crate::math;
use crate::{Mat3, Vec3};

/// A unit quaternion, scalar first (see the [module docs](self) for the conventions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    /// Scalar part `q0 = cos(θ/2)`.
    pub w: f64,
    /// First vector component `q1`.
    pub x: f64,
    /// Second vector component `q2`.
    pub y: f64,
    /// Third vector component `q3`.
    pub z: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Quaternion {
    /// The identity attitude.
    pub const IDENTITY: Quaternion = Quaternion {
        w: 1.0,
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    /// Builds a quaternion from scalar-first components and normalises it to unit length with
    /// `q0 >= 0`. A zero or non-finite input gives the identity, use [`Quaternion::try_new`] to
    /// be told.
    pub fn new(w: f64, x: f64, y: f64, z: f64) -> Self {
        Self::try_new(w, x, y, z).unwrap_or(Self::IDENTITY)
    }

    /// Like [`Quaternion::new`] but a zero-length or non-finite input is an error.
    pub fn try_new(w: f64, x: f64, y: f64, z: f64) -> Result<Self, crate::Error> {
        let n = math::sqrt(w * w + x * x + y * y + z * z);
        if !n.is_finite() {
            return Err(crate::Error::NonFinite("quaternion"));
        }
        if n < 1e-300 {
            return Err(crate::Error::Degenerate("zero-length quaternion"));
        }
        let s = if w < 0.0 { -1.0 / n } else { 1.0 / n };
        Ok(Self {
            w: w * s,
            x: x * s,
            y: y * s,
            z: z * s,
        })
    }

    /// Components as `[q0, q1, q2, q3]`.
    pub fn to_array(self) -> [f64; 4] {
        [self.w, self.x, self.y, self.z]
    }

    /// Vector part `(q1, q2, q3)`.
    pub fn vector(self) -> Vec3 {
        Vec3::new(self.x, self.y, self.z)
    }

    /// The inverse attitude (`q_a_from_b` from `q_b_from_a`).
    #[must_use]
    pub fn conjugate(self) -> Self {
        Self {
            w: self.w,
            x: -self.x,
            y: -self.y,
            z: -self.z,
        }
    }

    /// Hamilton product `self ⊗ rhs` (internal building block of [`Quaternion::compose`]).
    fn hamilton(self, r: Self) -> Self {
        Self {
            w: self.w * r.w - self.x * r.x - self.y * r.y - self.z * r.z,
            x: self.w * r.x + self.x * r.w + self.y * r.z - self.z * r.y,
            y: self.w * r.y - self.x * r.z + self.y * r.w + self.z * r.x,
            z: self.w * r.z + self.x * r.y - self.y * r.x + self.z * r.w,
        }
    }

    /// `q_c_from_a` from `q_c_from_b` (self) and `q_b_from_a`: `A(result) = A(self) A(q_b_a)`.
    #[must_use]
    pub fn compose(self, q_b_from_a: Self) -> Self {
        let p = q_b_from_a.hamilton(self);
        Self::new(p.w, p.x, p.y, p.z)
    }

    /// The attitude matrix `A(q)` of seed 000 eq. 18 (`v_body = A v_inertial`).
    pub fn to_dcm(self) -> Mat3 {
        let Self { w, x, y, z } = self;
        let (ww, xx, yy, zz) = (w * w, x * x, y * y, z * z);
        let (xy, xz, yz) = (x * y, x * z, y * z);
        let (wx, wy, wz) = (w * x, w * y, w * z);
        Mat3::new(
            ww + xx - yy - zz,
            2.0 * (xy + wz),
            2.0 * (xz - wy),
            2.0 * (xy - wz),
            ww - xx + yy - zz,
            2.0 * (yz + wx),
            2.0 * (xz + wy),
            2.0 * (yz - wx),
            ww - xx - yy + zz,
        )
    }

    /// Quaternion of an attitude matrix by Shepperd's method (largest of the four squared
    /// components first, so it is accurate for every rotation angle). The input must be a
    /// proper rotation; it is not re-orthogonalised.
    pub fn from_dcm(a: &Mat3) -> Self {
        let tr = a[(0, 0)] + a[(1, 1)] + a[(2, 2)];
        let cands = [tr, a[(0, 0)], a[(1, 1)], a[(2, 2)]];
        let mut k = 0;
        for i in 1..4 {
            if cands[i] > cands[k] {
                k = i;
            }
        }
        let (w, x, y, z);
        match k {
            0 => {
                let s = 2.0 * math::sqrt(1.0 + tr);
                w = 0.25 * s;
                x = (a[(1, 2)] - a[(2, 1)]) / s;
                y = (a[(2, 0)] - a[(0, 2)]) / s;
                z = (a[(0, 1)] - a[(1, 0)]) / s;
            }
            1 => {
                let s = 2.0 * math::sqrt(1.0 + 2.0 * a[(0, 0)] - tr);
                w = (a[(1, 2)] - a[(2, 1)]) / s;
                x = 0.25 * s;
                y = (a[(0, 1)] + a[(1, 0)]) / s;
                z = (a[(0, 2)] + a[(2, 0)]) / s;
            }
            2 => {
                let s = 2.0 * math::sqrt(1.0 + 2.0 * a[(1, 1)] - tr);
                w = (a[(2, 0)] - a[(0, 2)]) / s;
                x = (a[(0, 1)] + a[(1, 0)]) / s;
                y = 0.25 * s;
                z = (a[(1, 2)] + a[(2, 1)]) / s;
            }
            _ => {
                let s = 2.0 * math::sqrt(1.0 + 2.0 * a[(2, 2)] - tr);
                w = (a[(0, 1)] - a[(1, 0)]) / s;
                x = (a[(0, 2)] + a[(2, 0)]) / s;
                y = (a[(1, 2)] + a[(2, 1)]) / s;
                z = 0.25 * s;
            }
        }
        Self::new(w, x, y, z)
    }

    /// `A(q) v`: an inertial vector expressed in the body frame.
    pub fn rotate(self, v: &Vec3) -> Vec3 {
        self.to_dcm() * v
    }

    /// Rotation angle between two attitudes, radians, in `[0, π]`.
    pub fn angle_to(self, other: Self) -> f64 {
        let d = self.compose(other.conjugate());
        2.0 * math::atan2(
            math::sqrt(d.x * d.x + d.y * d.y + d.z * d.z),
            math::abs(d.w),
        )
    }

    /// Body-frame rotation vector `δθ` (radians) of the error of `self` (an estimate) relative to
    /// `truth`: `A(self) ≈ (I - [δθ×]) A(truth)`. Exact rotation vector, valid for any size.
    pub fn error_angles(self, truth: Self) -> Vec3 {
        let d = self.compose(truth.conjugate());
        let v = d.vector();
        let s = v.norm();
        if s < 1e-300 {
            return Vec3::zeros();
        }
        let angle = 2.0 * math::atan2(s, d.w);
        v * (angle / s)
    }

    /// Attitude of a body rotated from `self` by the small body-frame rotation vector `dtheta`:
    /// `A(result) = R(dtheta) A(self)` where `R(θ)` is the attitude matrix of rotation vector
    /// `θ` (`≈ I - [θ×]`).
    #[must_use]
    pub fn perturb(self, dtheta: &Vec3) -> Self {
        let a = dtheta.norm();
        let d = if a < 1e-300 {
            Self::IDENTITY
        } else {
            let (s, c) = math::sin_cos(0.5 * a);
            let k = s / a;
            Self::new(c, dtheta.x * k, dtheta.y * k, dtheta.z * k)
        };
        d.compose(self)
    }

    /// Yaw ψ, pitch θ, roll φ (radians) of seed 000 eq. 31 from the attitude matrix `P = A(q)`:
    /// `ψ = -atan(p21/p22)`, `θ = -atan(p13/p33)`, `φ = asin(p23)`, taken with `atan2` so the
    /// quadrant is kept. Equivalent to the 3-1-2 sequence `P = R2(θ) R1(φ) R3(ψ)`.
    pub fn to_ypr(self) -> (f64, f64, f64) {
        let p = self.to_dcm();
        let yaw = math::atan2(-p[(1, 0)], p[(1, 1)]);
        let pitch = math::atan2(-p[(0, 2)], p[(2, 2)]);
        let roll = math::asin(p[(1, 2)].clamp(-1.0, 1.0));
        (yaw, pitch, roll)
    }

    /// Inverse of [`Quaternion::to_ypr`]: `P = R2(pitch) R1(roll) R3(yaw)`.
    pub fn from_ypr(yaw: f64, pitch: f64, roll: f64) -> Self {
        Self::from_dcm(&ypr_matrix(yaw, pitch, roll))
    }

    /// Attitude from the three Rodrigues parameters `(a, b, c)` of seed 001 eq. 8-9,
    /// `C = (I + Q)(I - Q)⁻¹` with `Q = [[0, -c, -b], [c, 0, -a], [b, a, 0]]`.
    ///
    /// `Q = [g×]` with `g = (a, -b, c)`, and `(I + [g×])(I - [g×])⁻¹` is the attitude matrix of
    /// the Gibbs vector `-g`, so the quaternion is `(1, -a, b, -c) / sqrt(1 + a² + b² + c²)`.
    pub fn from_rodrigues(a: f64, b: f64, c: f64) -> Self {
        Self::new(1.0, -a, b, -c)
    }
}

/// Elementary frame rotation about axis 1 (x).
fn r1(a: f64) -> Mat3 {
    let (s, c) = math::sin_cos(a);
    Mat3::new(1.0, 0.0, 0.0, 0.0, c, s, 0.0, -s, c)
}
/// Elementary frame rotation about axis 2 (y).
fn r2(a: f64) -> Mat3 {
    let (s, c) = math::sin_cos(a);
    Mat3::new(c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c)
}
/// Elementary frame rotation about axis 3 (z).
fn r3(a: f64) -> Mat3 {
    let (s, c) = math::sin_cos(a);
    Mat3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Attitude matrix of yaw, pitch, roll (seed 000 eq. 31): `R2(pitch) R1(roll) R3(yaw)`.
pub fn ypr_matrix(yaw: f64, pitch: f64, roll: f64) -> Mat3 {
    r2(pitch) * r1(roll) * r3(yaw)
}

/// Partial derivatives of [`ypr_matrix`] with respect to yaw, pitch and roll.
pub fn ypr_matrix_partials(yaw: f64, pitch: f64, roll: f64) -> [Mat3; 3] {
    let (a, b, c) = (r3(yaw), r2(pitch), r1(roll));
    // d/dα R_k(α) = -[e_k×] R_k(α) for a frame rotation.
    let ez = skew(&Vec3::z());
    let ey = skew(&Vec3::y());
    let ex = skew(&Vec3::x());
    [b * c * (-ez * a), -ey * b * c * a, b * (-ex * c) * a]
}

/// The matrix `Q` of seed 001 eq. 9 for Rodrigues parameters `(a, b, c)`.
pub fn rodrigues_q(a: f64, b: f64, c: f64) -> Mat3 {
    Mat3::new(0.0, -c, -b, c, 0.0, -a, b, a, 0.0)
}

/// Cross-product matrix `[v×]`, `[v×] u = v × u`.
pub fn skew(v: &Vec3) -> Mat3 {
    Mat3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn q(w: f64, x: f64, y: f64, z: f64) -> Quaternion {
        Quaternion::new(w, x, y, z)
    }

    #[test]
    fn dcm_matches_eq18() {
        let qq = q(0.3, -0.5, 0.7, 0.2);
        let v = qq.vector();
        let p = v * v.transpose() + (Mat3::identity() * qq.w - skew(&v)).pow(2);
        assert_relative_eq!(qq.to_dcm(), p, epsilon = 1e-14);
        assert_relative_eq!(
            qq.to_dcm() * qq.to_dcm().transpose(),
            Mat3::identity(),
            epsilon = 1e-14
        );
        assert_relative_eq!(qq.to_dcm().determinant(), 1.0, epsilon = 1e-14);
    }

    #[test]
    fn dcm_round_trip_all_branches() {
        for qq in [
            q(0.9, 0.1, -0.3, 0.2),
            q(0.01, 0.99, 0.05, -0.1),
            q(0.0, 0.1, 0.95, 0.2),
            q(0.02, -0.1, 0.1, 0.98),
        ] {
            let back = Quaternion::from_dcm(&qq.to_dcm());
            assert!(back.angle_to(qq) < 1e-12, "{qq:?} -> {back:?}");
        }
    }

    #[test]
    fn compose_follows_matrices() {
        let a = q(0.9, 0.1, -0.3, 0.2);
        let b = q(0.2, -0.7, 0.3, 0.5);
        assert_relative_eq!(
            a.compose(b).to_dcm(),
            a.to_dcm() * b.to_dcm(),
            epsilon = 1e-14
        );
    }

    #[test]
    fn small_rotation_about_z_is_passive() {
        // A frame rotated by +θ about z sees the inertial x axis at -θ.
        let t = 0.1;
        let qq = q(libm::cos(t / 2.0), 0.0, 0.0, libm::sin(t / 2.0));
        let v = qq.rotate(&Vec3::x());
        assert_relative_eq!(
            v,
            Vec3::new(libm::cos(t), -libm::sin(t), 0.0),
            epsilon = 1e-15
        );
    }

    #[test]
    fn ypr_round_trip_and_eq31() {
        let (y, p, r) = (0.17, -0.4, 0.3);
        let qq = Quaternion::from_ypr(y, p, r);
        let (y2, p2, r2) = qq.to_ypr();
        assert_relative_eq!(y, y2, epsilon = 1e-14);
        assert_relative_eq!(p, p2, epsilon = 1e-14);
        assert_relative_eq!(r, r2, epsilon = 1e-14);
        let m = qq.to_dcm();
        assert_relative_eq!(libm::tan(-y), m[(1, 0)] / m[(1, 1)], epsilon = 1e-12);
        assert_relative_eq!(libm::tan(-p), m[(0, 2)] / m[(2, 2)], epsilon = 1e-12);
        assert_relative_eq!(libm::sin(r), m[(1, 2)], epsilon = 1e-14);
    }

    #[test]
    fn ypr_partials_match_finite_differences() {
        let (y, p, r) = (0.2, 0.3, -0.1);
        let d = ypr_matrix_partials(y, p, r);
        let h = 1e-6;
        let fd = [
            (ypr_matrix(y + h, p, r) - ypr_matrix(y - h, p, r)) / (2.0 * h),
            (ypr_matrix(y, p + h, r) - ypr_matrix(y, p - h, r)) / (2.0 * h),
            (ypr_matrix(y, p, r + h) - ypr_matrix(y, p, r - h)) / (2.0 * h),
        ];
        for k in 0..3 {
            assert_relative_eq!(d[k], fd[k], epsilon = 1e-9);
        }
    }

    #[test]
    fn rodrigues_matches_eq8() {
        let (a, b, c) = (0.1, -0.25, 0.4);
        let qm = rodrigues_q(a, b, c);
        let i = Mat3::identity();
        let inv = (i - qm).try_inverse().unwrap_or_else(Mat3::zeros);
        let c8 = (i + qm) * inv;
        assert_relative_eq!(
            Quaternion::from_rodrigues(a, b, c).to_dcm(),
            c8,
            epsilon = 1e-14
        );
    }

    #[test]
    fn error_angles_of_perturbation() {
        let base = q(0.5, 0.5, -0.5, 0.5);
        let d = Vec3::new(1e-5, -2e-5, 3e-5);
        let est = base.perturb(&d);
        assert_relative_eq!(est.error_angles(base), d, epsilon = 1e-15);
        // first order: A_est ≈ (I - [dθ×]) A_true
        assert_relative_eq!(
            est.to_dcm(),
            (Mat3::identity() - skew(&d)) * base.to_dcm(),
            epsilon = 1e-9
        );
    }
}
