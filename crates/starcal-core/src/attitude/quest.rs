//! QUEST: Shuster's QUaternion ESTimator (Shuster & Oh, J. Guidance Control 4(1), 1981),
//! seed 000 eq. 15-17.
//!
//! The optimal quaternion is the eigenvector of Davenport's `K` (seed 000 eq. 15-16) for its
//! largest eigenvalue `λ_max`. QUEST finds `λ_max` as the largest root of `K`'s characteristic
//! polynomial by Newton's method from `λ₀ = Σ a_i` (weights normalised to sum 1), then the
//! eigenvector in closed form:
//!
//! ```text
//! S = B + Bᵀ, σ = tr B, κ = tr adj S, Δ = det S, Z = Σ a_i W_i × V_i
//! a = σ² - κ,  b = σ² + ZᵀZ,  c = Δ + ZᵀSZ,  d = ZᵀS²Z
//! λ⁴ - (a + b) λ² - c λ + (a b + c σ - d) = 0
//! α = λ² - σ² + κ,  β = λ - σ,  γ = (λ + σ) α - Δ
//! X = (α I + β S + S²) Z,        q = (γ, X) / sqrt(γ² + |X|²)   (scalar first)
//! ```
//!
//! Near a 180° rotation `γ` and `X` both vanish. The *method of sequential rotations* then solves
//! the problem in a reference frame turned by 180° about one of the three axes (which flips the
//! signs of two columns of `B`), choosing the axis that makes the rotation smallest, and turns
//! the answer back. `λ_max` does not change under that rotation.

use super::profile;
use crate::{math, Error, Mat3, Quaternion, Vec3};

/// Result of [`quest`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuestSolution {
    /// Optimal attitude `q_body_from_inertial`, scalar first, `q0 >= 0`.
    pub quaternion: Quaternion,
    /// Largest eigenvalue of `K` (weights normalised to sum 1).
    pub lambda_max: f64,
    /// Wahba loss `1 - λ_max` (weights normalised to sum 1); about `½ Σ a_i |δθ_i|²`.
    pub loss: f64,
    /// Newton iterations spent on the characteristic equation.
    pub newton_iterations: usize,
    /// Axis (0, 1, 2) of the 180° sequential rotation used, if any.
    pub sequential_rotation: Option<usize>,
}

/// Optimal `q_body_from_inertial` from body vectors `W_i` and inertial vectors `V_i`
/// (`weights` default to equal; any positive scale).
///
/// Errors: fewer than 2 stars, all vectors parallel, non-finite input, or negative weights.
pub fn quest(
    body: &[Vec3],
    inertial: &[Vec3],
    weights: Option<&[f64]>,
) -> Result<QuestSolution, Error> {
    let b = profile(body, inertial, weights)?;
    // without weights the profile is a mean of products of unit vectors: finite
    solve(&b, weights.is_some())
}

struct Invariants {
    s: Mat3,
    sigma: f64,
    kappa: f64,
    delta: f64,
    z: Vec3,
}

fn invariants(b: &Mat3) -> Invariants {
    let s = b + b.transpose();
    let sigma = b.trace();
    let z = Vec3::new(
        b[(1, 2)] - b[(2, 1)],
        b[(2, 0)] - b[(0, 2)],
        b[(0, 1)] - b[(1, 0)],
    );
    // trace of the adjugate of a symmetric 3x3: sum of principal 2x2 minors
    let kappa = s[(0, 0)] * s[(1, 1)] - s[(0, 1)] * s[(0, 1)] + s[(0, 0)] * s[(2, 2)]
        - s[(0, 2)] * s[(0, 2)]
        + s[(1, 1)] * s[(2, 2)]
        - s[(1, 2)] * s[(1, 2)];
    let delta = s.determinant();
    Invariants {
        s,
        sigma,
        kappa,
        delta,
        z,
    }
}

/// `(γ, X)` of the closed-form eigenvector for a given `λ`; `sz = S Z`.
fn eigvec(inv: &Invariants, sz: &Vec3, lambda: f64) -> (f64, Vec3) {
    let alpha = lambda * lambda - inv.sigma * inv.sigma + inv.kappa;
    let beta = lambda - inv.sigma;
    let gamma = (lambda + inv.sigma) * alpha - inv.delta;
    let x = inv.z * alpha + sz * beta + inv.s * sz;
    (gamma, x)
}

/// Shuster's method of sequential rotations: solves in the reference frame turned by 180° about
/// the axis that makes the rotation smallest. Returns `(γ, X, axis)`. Off the common path (kept
/// out of line so that the common path keeps its values in registers).
#[cold]
#[inline(never)]
fn sequential_rotation(b: &Mat3, lambda: f64) -> (f64, Vec3, Option<usize>) {
    // The unrotated (γ, X) is no candidate: this path is taken because γ / P says q0² < 1e-4,
    // so a large γ² / (γ² + |X|²) there is rounding noise. One of the three rotated frames has
    // q0'² >= 1/3.
    let mut best = (0.0, Vec3::zeros(), None::<usize>, -1.0);
    for axis in 0..3 {
        let mut br = *b;
        for j in 0..3 {
            if j != axis {
                for i in 0..3 {
                    br[(i, j)] = -br[(i, j)];
                }
            }
        }
        let invr = invariants(&br);
        let szr = invr.s * invr.z;
        let (g, x) = eigvec(&invr, &szr, lambda);
        let n2 = g * g + x.dot(&x);
        let score = if n2 > 0.0 { g * g / n2 } else { 0.0 };
        if score > best.3 {
            best = (g, x, Some(axis), score);
        }
    }
    (best.0, best.1, best.2)
}

/// QUEST on a given attitude profile matrix `B = Σ a_i W_i V_iᵀ` (weights summing to 1).
pub fn quest_from_profile(b: &Mat3) -> Result<QuestSolution, Error> {
    solve(b, true)
}

/// [`quest_from_profile`], checking that `b` is finite only when `check` is set.
#[inline]
fn solve(b: &Mat3, check: bool) -> Result<QuestSolution, Error> {
    if check && !b.iter().all(|x| x.is_finite()) {
        return Err(Error::NonFinite("attitude profile matrix"));
    }
    let inv = invariants(b);
    let (sigma, kappa, delta) = (inv.sigma, inv.kappa, inv.delta);
    let z2 = inv.z.dot(&inv.z);
    let sz = inv.s * inv.z;
    let ca = sigma * sigma - kappa;
    let cb = sigma * sigma + z2;
    let cc = delta + inv.z.dot(&sz);
    let cd = sz.dot(&sz);
    let c0 = ca * cb + cc * sigma - cd;
    let mut lambda = 1.0;
    let mut iterations = 0;
    for _ in 0..50 {
        iterations += 1;
        let l2 = lambda * lambda;
        let f = (l2 - (ca + cb)) * l2 - cc * lambda + c0;
        let fp = 4.0 * l2 * lambda - 2.0 * (ca + cb) * lambda - cc;
        if fp == 0.0 {
            break;
        }
        let step = f / fp;
        lambda -= step;
        // Newton converges quadratically from λ₀ = 1: after a step h the error is about
        // h² / (λ_max - λ₂). A step below 1e-7 leaves an error of order 1e-14, which moves the
        // quaternion by less than 1e-8 arc-seconds, so no confirming iteration is spent.
        if math::abs(step) < 1e-7 {
            break;
        }
    }
    if !lambda.is_finite() {
        return Err(Error::NoConvergence {
            what: "QUEST characteristic equation",
            iterations,
        });
    }
    let (g, x) = eigvec(&inv, &sz, lambda);
    let norm2 = g * g + x.dot(&x);
    // (X, γ) is a column of adj(λ_max I - K) = P q qᵀ with P = Π_{i≠max} (λ_max - λ_i), the
    // derivative of the characteristic polynomial at λ_max, so γ = P q0² exactly. Near 180° both
    // γ and X vanish and rounding takes over (the closed form loses about 1.5e-12 / (π - θ) rad,
    // measured in the tests); a relative test such as γ² / (γ² + |X|²) cannot see that, the
    // absolute q0² = γ / P can. Sequential rotations when q0² < 1e-4 (within 1.1° of 180°).
    let l2 = lambda * lambda;
    let p_gap = 4.0 * l2 * lambda - 2.0 * (ca + cb) * lambda - cc;
    let (g, x, axis) = if g >= 1e-4 * p_gap && p_gap > 0.0 && norm2 > 0.0 {
        (g, x, None)
    } else {
        sequential_rotation(b, lambda)
    };
    let mut q = Quaternion::try_new(g, x.x, x.y, x.z)
        .map_err(|_| Error::Degenerate("star vectors do not determine the attitude"))?;
    if let Some(axis) = axis {
        // A = A' R_axis, R_axis = A(q_axis) with q_axis = (0, e_axis)
        let mut e = [0.0; 3];
        e[axis] = 1.0;
        let qa = Quaternion {
            w: 0.0,
            x: e[0],
            y: e[1],
            z: e[2],
        };
        q = q.compose(qa);
    }
    Ok(QuestSolution {
        quaternion: q,
        lambda_max: lambda,
        loss: 1.0 - lambda,
        newton_iterations: iterations,
        sequential_rotation: axis,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attitude::{covariance, qmethod};
    use crate::radec_to_vec;
    use proptest::prelude::*;

    fn stars() -> [Vec3; 5] {
        [
            radec_to_vec(0.1, 0.2),
            radec_to_vec(0.15, 0.25),
            radec_to_vec(0.05, 0.22),
            radec_to_vec(0.12, 0.12),
            radec_to_vec(0.2, 0.18),
        ]
    }

    #[test]
    fn exact_data_recovers_attitude() {
        let q = Quaternion::new(0.3, -0.2, 0.9, 0.1);
        let v = stars();
        let w: [Vec3; 5] = core::array::from_fn(|i| q.rotate(&v[i]));
        let sol = quest(&w, &v, None).unwrap_or_else(|_| unreachable_solution());
        assert!(sol.quaternion.angle_to(q) < 1e-12);
        assert!(sol.loss.abs() < 1e-12);
    }

    fn unreachable_solution() -> QuestSolution {
        QuestSolution {
            quaternion: Quaternion::new(0.0, 1.0, 1.0, 1.0),
            lambda_max: f64::NAN,
            loss: f64::NAN,
            newton_iterations: 0,
            sequential_rotation: None,
        }
    }

    #[test]
    fn near_180_degrees_uses_sequential_rotation() {
        for axis in [
            Vec3::x(),
            Vec3::y(),
            Vec3::z(),
            Vec3::new(1.0, 1.0, 1.0).normalize(),
        ] {
            let t = core::f64::consts::PI - 1e-9;
            let (s, c) = libm::sincos(t / 2.0);
            let q = Quaternion::new(c, axis.x * s, axis.y * s, axis.z * s);
            let v = stars();
            let w: [Vec3; 5] = core::array::from_fn(|i| q.rotate(&v[i]));
            let sol = quest(&w, &v, None).unwrap_or_else(|_| unreachable_solution());
            assert!(sol.quaternion.angle_to(q) < 1e-10, "{axis:?}: {sol:?}");
        }
    }

    #[test]
    fn accurate_everywhere_near_180_degrees() {
        // from 90° to 180° - 1e-12, across the switch to sequential rotations at |q0| = 0.01
        for d in [1.5, 0.5, 0.1, 0.03, 0.021, 0.019, 0.01, 1e-3, 1e-6, 1e-12] {
            for axis in [
                Vec3::x(),
                Vec3::y(),
                Vec3::z(),
                Vec3::new(1.0, -2.0, 0.5).normalize(),
            ] {
                let (s, c) = libm::sincos((core::f64::consts::PI - d) / 2.0);
                let q = Quaternion::new(c, axis.x * s, axis.y * s, axis.z * s);
                let v = stars();
                let w: [Vec3; 5] = core::array::from_fn(|i| q.rotate(&v[i]));
                let sol = quest(&w, &v, None).unwrap_or_else(|_| unreachable_solution());
                assert!(
                    sol.quaternion.angle_to(q) < 1e-10,
                    "d {d}: {:e}",
                    sol.quaternion.angle_to(q)
                );
            }
        }
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let v = stars();
        assert!(matches!(
            quest(&v[..1], &v[..1], None),
            Err(Error::TooFewStars { .. })
        ));
        let par = [v[0], v[0] * 2.0, v[0]];
        assert!(matches!(quest(&par, &par, None), Err(Error::Degenerate(_))));
        let mut bad = v;
        bad[2].x = f64::NAN;
        assert!(matches!(quest(&bad, &v, None), Err(Error::NonFinite(_))));
        assert!(matches!(
            quest(&v, &v[..4], None),
            Err(Error::LengthMismatch { .. })
        ));
    }

    #[test]
    fn covariance_matches_monte_carlo_scale() {
        // Equal noise σ: covariance about the boresight is larger than across it for a small field.
        let v = stars();
        let p = covariance(&v, &[1e-5; 5]).unwrap_or_else(|_| Mat3::identity());
        let eig = p.symmetric_eigenvalues();
        assert!(eig.iter().all(|&e| e > 0.0));
        let bore = (v[0] + v[1] + v[2] + v[3] + v[4]).normalize();
        let along = (bore.transpose() * p * bore)[0];
        let across = eig.min();
        assert!(along > 10.0 * across);
        assert!(covariance(&[v[0], v[0]], &[1e-5, 1e-5]).is_err());
    }

    #[test]
    fn covariance_matches_monte_carlo() {
        use crate::sim::Rng;
        let q = Quaternion::new(0.4, 0.1, -0.8, 0.3);
        let v: [Vec3; 6] = [
            radec_to_vec(0.10, 0.20),
            radec_to_vec(0.22, 0.25),
            radec_to_vec(0.05, 0.30),
            radec_to_vec(0.12, 0.10),
            radec_to_vec(0.20, 0.16),
            radec_to_vec(0.16, 0.33),
        ];
        let w: [Vec3; 6] = core::array::from_fn(|i| q.rotate(&v[i]));
        let sigma = 1e-4;
        let p = covariance(&w, &[sigma; 6]).unwrap();
        let mut rng = Rng::new(21);
        let n = 4000;
        let mut acc = Mat3::zeros();
        for _ in 0..n {
            let wn: [Vec3; 6] = core::array::from_fn(|i| {
                let e1 = w[i].cross(&Vec3::x()).normalize();
                let e2 = w[i].cross(&e1);
                (w[i] + (e1 * rng.normal() + e2 * rng.normal()) * sigma).normalize()
            });
            let est = quest(&wn, &v, None).unwrap().quaternion;
            let e = est.error_angles(q);
            acc += e * e.transpose();
        }
        let emp = acc / f64::from(n);
        for i in 0..3 {
            for j in 0..3 {
                let scale = (p[(i, i)] * p[(j, j)]).sqrt();
                assert!(
                    (emp[(i, j)] - p[(i, j)]).abs() < 0.1 * scale,
                    "({i},{j}): {} vs {}",
                    emp[(i, j)],
                    p[(i, j)]
                );
            }
        }
    }

    proptest! {
        #[test]
        fn quest_equals_qmethod_with_noise(
            w4 in -1.0..1.0f64, x4 in -1.0..1.0f64, y4 in -1.0..1.0f64, z4 in -1.0..1.0f64,
            noise in proptest::collection::vec(-1e-4..1e-4f64, 15),
            wts in proptest::collection::vec(0.1..2.0f64, 5),
        ) {
            prop_assume!(w4 * w4 + x4 * x4 + y4 * y4 + z4 * z4 > 1e-3);
            let q = Quaternion::new(w4, x4, y4, z4);
            let v = stars();
            let w: [Vec3; 5] = core::array::from_fn(|i| {
                (q.rotate(&v[i]) + Vec3::new(noise[3 * i], noise[3 * i + 1], noise[3 * i + 2])).normalize()
            });
            let a = quest(&w, &v, Some(&wts)).map_err(|e| TestCaseError::fail(format!("{e}")))?;
            let b = qmethod(&w, &v, Some(&wts)).map_err(|e| TestCaseError::fail(format!("{e}")))?;
            prop_assert!(a.quaternion.angle_to(b) < 1e-9, "{:?} {:?}", a, b);
            prop_assert!(a.quaternion.angle_to(q) < 1e-2);
        }
    }
}
