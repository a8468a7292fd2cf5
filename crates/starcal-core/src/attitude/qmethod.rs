//! Davenport's q-method: the optimal quaternion is the eigenvector of the largest eigenvalue of
//! the 4x4 matrix `K` (seed 000 eq. 15-17, scalar part last in `K`).
//!
//! It solves the same problem as [`crate::attitude::quest()`] by a symmetric eigendecomposition,
//! without QUEST's characteristic-polynomial shortcut, and is the reference QUEST is tested
//! against.

use super::profile;
use crate::{Error, Quaternion, Vec3};
use nalgebra::{Matrix4, SymmetricEigen};

/// Davenport's `K` matrix of seed 000 eq. 15-16 for profile matrix `B`:
/// `K = [[S - σI, Z], [Zᵀ, σ]]`, `S = B + Bᵀ`, `σ = tr B`, `Z = Σ a_i W_i × V_i`.
pub(crate) fn davenport_k(b: &crate::Mat3) -> Matrix4<f64> {
    let s = b + b.transpose();
    let sigma = b.trace();
    let z = crate::Vec3::new(
        b[(1, 2)] - b[(2, 1)],
        b[(2, 0)] - b[(0, 2)],
        b[(0, 1)] - b[(1, 0)],
    );
    let mut k = Matrix4::zeros();
    for i in 0..3 {
        for j in 0..3 {
            k[(i, j)] = s[(i, j)] - if i == j { sigma } else { 0.0 };
        }
        k[(i, 3)] = z[i];
        k[(3, i)] = z[i];
    }
    k[(3, 3)] = sigma;
    k
}

/// Optimal `q_body_from_inertial` by Davenport's q-method. `weights` default to equal.
pub fn qmethod(
    body: &[Vec3],
    inertial: &[Vec3],
    weights: Option<&[f64]>,
) -> Result<Quaternion, Error> {
    let b = profile(body, inertial, weights)?;
    let k = davenport_k(&b);
    let eig = SymmetricEigen::new(k);
    let mut imax = 0;
    for i in 1..4 {
        if eig.eigenvalues[i] > eig.eigenvalues[imax] {
            imax = i;
        }
    }
    let v = eig.eigenvectors.column(imax);
    // K is written for the scalar-last quaternion (q_vec, q4).
    Quaternion::try_new(v[3], v[0], v[1], v[2])
}
