//! Attitude determination from star vector pairs: QUEST ([`quest()`]) and the Davenport
//! q-method ([`qmethod()`]), Wahba's problem
//!
//! ```text
//! minimise L(A) = ½ Σ a_i |W_i - A V_i|²,     W_i body, V_i inertial unit vectors,
//! ```
//!
//! plus the attitude covariance of QUEST's measurement model ([`covariance`]).
//! The quaternion returned is `q_body_from_inertial` (see [`crate::quat`]).

pub mod qmethod;
pub mod quest;
pub mod screen;

pub use qmethod::qmethod;
pub use quest::{quest, QuestSolution};

/// Default floor of the interstar-angle screening, radians (4"): pair errors below it are noise
/// however they compare with the frame's median.
pub const SCREEN_FLOOR_RAD: f64 = 2e-5;
/// Default factor of the screening: a star whose median pair error exceeds five times the
/// frame's median is a wrong identification.
pub const SCREEN_FACTOR: f64 = 5.0;

/// Interstar-angle screening of wrong identifications ([`screen`]) with the absolute error
/// `e_ij = |∠(W_i, W_j) - ∠(V_i, V_j)|`, radians; `out[i]` is set for the stars flagged.
/// Returns the number flagged.
#[cfg(feature = "alloc")]
pub fn screen_pairs(body: &[Vec3], inertial: &[Vec3], out: &mut [bool]) -> Result<usize, Error> {
    screen_pairs_threads(body, inertial, out, 1)
}

/// [`screen_pairs`] with the scores of a large frame on up to `threads` threads (0: one a
/// core; [`screen::screen_columns`]): the same flags.
#[cfg(feature = "alloc")]
pub(crate) fn screen_pairs_threads(
    body: &[Vec3],
    inertial: &[Vec3],
    out: &mut [bool],
    threads: usize,
) -> Result<usize, Error> {
    if body.len() != inertial.len() || out.len() < body.len() {
        return Err(Error::LengthMismatch {
            expected: body.len(),
            got: inertial.len().min(out.len()),
        });
    }
    let n = body.len();
    let (w, v): (alloc::vec::Vec<Vec3>, alloc::vec::Vec<Vec3>) = body
        .iter()
        .zip(inertial)
        .map(|(b, i)| Ok((unit(b)?, unit(i)?)))
        .collect::<Result<alloc::vec::Vec<_>, Error>>()?
        .into_iter()
        .unzip();
    // a column's angles together (`Components`: the bits of `angle_between`), the screen's
    // millions of pairs in a frame of 10^5 stars
    let (w, v) = (crate::Components::of(&w), crate::Components::of(&v));
    screen::screen_columns(
        n,
        || pair_errors(&w, &v),
        SCREEN_FLOOR_RAD,
        SCREEN_FACTOR,
        out,
        threads,
    )
}

/// The pair errors of [`screen_pairs`], `|∠(w_i, w_j) - ∠(v_i, v_j)|`, a [`screen::Column`] at
/// a time.
#[cfg(feature = "alloc")]
fn pair_errors<'a>(
    w: &'a crate::Components,
    v: &'a crate::Components,
) -> impl FnMut(screen::Column, &mut [f64]) + 'a {
    let mut av = [0.0; screen::PARTNER_BLOCK];
    move |col: screen::Column, out: &mut [f64]| {
        let (i0, k) = col.start();
        w.angles_offset(out, i0, k);
        let av = &mut av[..out.len()];
        v.angles_offset(av, i0, k);
        for (o, y) in out.iter_mut().zip(av.iter()) {
            *o = crate::math::abs(*o - y);
        }
    }
}

/// QUEST that survives wrong identifications: the stars flagged by [`screen_pairs`] are left
/// out (`outliers[i]` set for them) and QUEST runs on the rest.
#[cfg(feature = "alloc")]
pub fn quest_robust(
    body: &[Vec3],
    inertial: &[Vec3],
    weights: Option<&[f64]>,
    outliers: &mut [bool],
) -> Result<QuestSolution, Error> {
    quest_robust_threads(body, inertial, weights, outliers, 1)
}

/// [`quest_robust`] with the screen of a large frame on up to `threads` threads
/// ([`screen_pairs_threads`]): the same result.
#[cfg(feature = "alloc")]
pub(crate) fn quest_robust_threads(
    body: &[Vec3],
    inertial: &[Vec3],
    weights: Option<&[f64]>,
    outliers: &mut [bool],
    threads: usize,
) -> Result<QuestSolution, Error> {
    if let Some(w) = weights {
        if w.len() != body.len() {
            return Err(Error::LengthMismatch {
                expected: body.len(),
                got: w.len(),
            });
        }
    }
    let k = screen_pairs_threads(body, inertial, outliers, threads)?;
    if k == 0 {
        return quest(body, inertial, weights);
    }
    let keep: alloc::vec::Vec<usize> = (0..body.len()).filter(|&i| !outliers[i]).collect();
    let b: alloc::vec::Vec<Vec3> = keep.iter().map(|&i| body[i]).collect();
    let v: alloc::vec::Vec<Vec3> = keep.iter().map(|&i| inertial[i]).collect();
    let w: Option<alloc::vec::Vec<f64>> = weights.map(|w| keep.iter().map(|&i| w[i]).collect());
    quest(&b, &v, w.as_deref())
}

use crate::{Error, Mat3, Vec3};

/// `v` as a unit vector; inputs already of unit length (the common case) pass untouched.
#[inline]
fn unit(v: &Vec3) -> Result<Vec3, Error> {
    let n2 = v.dot(v);
    if !n2.is_finite() {
        return Err(Error::NonFinite("star vectors"));
    }
    if crate::math::abs(n2 - 1.0) < 1e-12 {
        return Ok(*v);
    }
    if !(n2 > 1e-24) {
        return Err(Error::Degenerate("zero-length star vector"));
    }
    Ok(v / crate::math::sqrt(n2))
}

/// Whether some vector of `vs` is not parallel (or anti-parallel) to the first one.
fn spans_two_directions(vs: &[Vec3]) -> bool {
    let u0 = vs[0];
    let n0 = u0.dot(&u0);
    vs.iter().skip(1).any(|v| {
        let c = u0.cross(v);
        c.dot(&c) > 1e-20 * n0 * v.dot(v)
    })
}

/// Checks the inputs of an attitude solver and returns the attitude profile matrix
/// `B = Σ a_i W_i V_iᵀ` with the weights normalised to sum 1.
///
/// Errors: length mismatch, fewer than 2 stars, non-finite vectors or weights, negative weights,
/// zero-length vectors, all vectors parallel.
#[allow(
    clippy::inline_always,
    reason = "QUEST's first half: inlined, the profile stays in registers for the solve (-28 instructions of 810 at 10 stars)"
)]
#[inline(always)]
pub(crate) fn profile(
    body: &[Vec3],
    inertial: &[Vec3],
    weights: Option<&[f64]>,
) -> Result<Mat3, Error> {
    if body.len() != inertial.len() {
        return Err(Error::LengthMismatch {
            expected: body.len(),
            got: inertial.len(),
        });
    }
    if body.len() < 2 {
        return Err(Error::TooFewStars {
            needed: 2,
            got: body.len(),
        });
    }
    if let Some(w) = weights {
        if w.len() != body.len() {
            return Err(Error::LengthMismatch {
                expected: body.len(),
                got: w.len(),
            });
        }
    }
    // The common case, equal weights and unit vectors, in one branch-free pass: the nine sums
    // and the summed departures of the body and of the inertial vectors from unit length. With
    // both sums below 1e-12 every vector is within 1e-12 of unit length (a non-finite one makes
    // its sum NaN or infinite), the input the checked pass below takes untouched with `a = 1`,
    // so the sums are the same to the bit; anything else takes the checked pass, which names
    // what is wrong. (The checks per vector cost QUEST a third of its instructions at 10 stars.)
    let (mut m, mut total) = ([0.0f64; 9], 0.0);
    let fast = weights.is_none() && {
        let (mut dev_w, mut dev_v) = (0.0, 0.0);
        for (w, v) in body.iter().zip(inertial) {
            dev_w += crate::math::abs(w.x * w.x + w.y * w.y + w.z * w.z - 1.0);
            dev_v += crate::math::abs(v.x * v.x + v.y * v.y + v.z * v.z - 1.0);
            accumulate(&mut m, w, v);
        }
        total = body.len() as f64;
        dev_w < 1e-12 && dev_v < 1e-12
    };
    if !fast {
        m = [0.0; 9];
        total = 0.0;
        for i in 0..body.len() {
            let a = weights.map_or(1.0, |w| w[i]);
            if !(a >= 0.0 && a.is_finite()) {
                return Err(Error::InvalidParameter {
                    name: "weights",
                    reason: "must be finite and non-negative",
                });
            }
            accumulate(&mut m, &(unit(&body[i])? * a), &unit(&inertial[i])?);
            total += a;
        }
    }
    let b = Mat3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
    if !(total > 0.0) {
        return Err(Error::InvalidParameter {
            name: "weights",
            reason: "sum must be positive",
        });
    }
    let b = b * (1.0 / total);
    if !minor_shows_two_directions(&b, body.len())
        && (!spans_two_directions(body) || !spans_two_directions(inertial))
    {
        return Err(Error::Degenerate("all star vectors are parallel"));
    }
    Ok(b)
}

/// Whether the leading 2x2 minor of the profile `B = Σ a_i W_i V_iᵀ` (unit vectors, weights
/// summing to 1) proves that neither the body nor the inertial vectors are all parallel, as
/// [`spans_two_directions`] decides it. Then that test (two passes over the vectors, a tenth of
/// QUEST's instructions at 10 stars) is not needed; when the minor is small it decides.
///
/// If every `W_i` is within `sin θ <= 1e-10` of `±u` (what [`spans_two_directions`] calls
/// parallel), `W_i = s_i u + δ_i` with `|s_i| <= 1`, `|δ_i| <= 1e-10`, so
/// `B = u cᵀ + D` with `|c| <= 1` and `|D| <= Σ a_i |δ_i| <= 1e-10`; a 2x2 minor of a
/// rank-one matrix vanishes, so a minor of `B` is at most `4 · 1e-10 + 1e-20` in size (each of its
/// two products has one factor from `D` or both). The same holds with the roles of `W` and `V`
/// exchanged. Rounding moves each entry of the computed `B`, a sum of `n` terms of size at most
/// `a_i` normalised by their total, by at most about `n · 1.2e-16`, and so the minor by at most
/// `4 n · 1.2e-16`; a computed minor beyond `1e-9 + n · 1e-15` therefore rules both out, for any
/// number of stars `n`. For a star field the minor is of the order of the square of the
/// field's angular spread (a median of 1e-4 for ten stars within 2° of the boresight, at random
/// attitudes), so the explicit test is seldom run.
fn minor_shows_two_directions(b: &Mat3, n: usize) -> bool {
    crate::math::abs(b[(0, 0)] * b[(1, 1)] - b[(0, 1)] * b[(1, 0)]) > 1e-9 + n as f64 * 1e-15
}

/// Adds `w vᵀ` to the nine sums `m` (row by row). Plain scalars: the compiler keeps them in
/// registers.
#[allow(
    clippy::inline_always,
    reason = "the per-star step of the attitude profile, in both of its loops"
)]
#[inline(always)]
fn accumulate(m: &mut [f64; 9], w: &Vec3, v: &Vec3) {
    m[0] += w.x * v.x;
    m[1] += w.x * v.y;
    m[2] += w.x * v.z;
    m[3] += w.y * v.x;
    m[4] += w.y * v.y;
    m[5] += w.y * v.z;
    m[6] += w.z * v.x;
    m[7] += w.z * v.y;
    m[8] += w.z * v.z;
}

/// Attitude error covariance of QUEST's measurement model (Shuster & Oh 1981):
///
/// ```text
/// P_θθ = [ Σ_i σ_i⁻² (I - W_i W_iᵀ) ]⁻¹
/// ```
///
/// for body vectors `W_i` with isotropic angular noise `σ_i` (radians). The result is the
/// covariance of the body-frame error rotation vector (see [`crate::quat`]), rad².
/// Singular (all vectors parallel) is an error.
pub fn covariance(body: &[Vec3], sigma_rad: &[f64]) -> Result<Mat3, Error> {
    if body.len() != sigma_rad.len() {
        return Err(Error::LengthMismatch {
            expected: body.len(),
            got: sigma_rad.len(),
        });
    }
    if body.len() < 2 {
        return Err(Error::TooFewStars {
            needed: 2,
            got: body.len(),
        });
    }
    let mut f = Mat3::zeros();
    for (w, &s) in body.iter().zip(sigma_rad) {
        if !(s > 0.0 && s.is_finite() && w.iter().all(|x| x.is_finite())) {
            return Err(Error::InvalidParameter {
                name: "sigma",
                reason: "must be positive and finite",
            });
        }
        let u = w.normalize();
        f += (Mat3::identity() - u * u.transpose()) / (s * s);
    }
    let chol = f
        .cholesky()
        .ok_or(Error::NotPositiveDefinite("attitude information matrix"))?;
    // Guard against near-singular geometry (parallel vectors): relative pivot test.
    let l = chol.l();
    let (dmax, dmin) = (0..3).fold((0.0f64, f64::INFINITY), |(a, b), i| {
        (a.max(l[(i, i)]), b.min(l[(i, i)]))
    });
    if dmin < 1e-7 * dmax {
        return Err(Error::Degenerate(
            "star vectors do not determine the attitude",
        ));
    }
    Ok(chol.inverse())
}

#[cfg(all(test, feature = "alloc"))]
mod robust_tests {
    use super::*;
    use crate::sim::Rng;
    use crate::Quaternion;
    use alloc::vec::Vec;

    #[test]
    fn quest_robust_survives_ten_percent_wrong_stars() {
        let mut rng = Rng::new(3);
        let mut worst_plain: f64 = 0.0;
        let mut worst_robust: f64 = 0.0;
        let mut worst_clean: f64 = 0.0;
        for _ in 0..50 {
            let q = rng.attitude();
            let a = q.to_dcm();
            let (mut body, mut inertial, mut bad) = (Vec::new(), Vec::new(), Vec::new());
            for k in 0..20 {
                // stars within 8 deg of the boresight, 5 arcsec noise
                let b = Vec3::new(
                    rng.uniform_in(-0.14, 0.14),
                    rng.uniform_in(-0.14, 0.14),
                    1.0,
                )
                .normalize();
                let v = a.transpose() * b;
                let noisy = (b + Vec3::new(rng.normal(), rng.normal(), 0.0) * 2.4e-5).normalize();
                body.push(noisy);
                if k % 10 == 3 {
                    // a neighbour 0.3 deg away
                    inertial.push((v + v.cross(&Vec3::z()).normalize() * 0.005).normalize());
                    bad.push(true);
                } else {
                    inertial.push(v);
                    bad.push(false);
                }
            }
            let mut out = alloc::vec![false; 20];
            let r = quest_robust(&body, &inertial, None, &mut out).unwrap();
            assert_eq!(out, bad);
            let p = quest(&body, &inertial, None).unwrap();
            let keep: Vec<usize> = (0..20).filter(|&i| !bad[i]).collect();
            let c = quest(
                &keep.iter().map(|&i| body[i]).collect::<Vec<_>>(),
                &keep.iter().map(|&i| inertial[i]).collect::<Vec<_>>(),
                None,
            )
            .unwrap();
            let ang = |s: Quaternion| s.angle_to(q);
            worst_plain = worst_plain.max(ang(p.quaternion));
            worst_robust = worst_robust.max(ang(r.quaternion));
            worst_clean = worst_clean.max(ang(c.quaternion));
        }
        assert!(
            worst_robust <= worst_clean * 1.0 + 1e-15,
            "{worst_robust} {worst_clean}"
        );
        assert!(
            worst_plain > 10.0 * worst_clean,
            "{worst_plain} {worst_clean}"
        );
    }

    #[test]
    fn the_screens_batched_angles_give_the_scores_of_angle_between() {
        // frames below and above the sampling of partners, with short last blocks; stars over
        // 40 degrees (angles beyond the polynomial's range), repeated stars (zero angles) and
        // every fifth star wrong
        let mut rng = Rng::new(11);
        for n in [4, 5, 33, 64, 65, 200, 32 * 40 + 7] {
            let q = rng.attitude();
            let a = q.to_dcm();
            let (mut w, mut v) = (Vec::new(), Vec::new());
            for i in 0..n {
                let b = if i % 9 == 8 {
                    w[i - 1]
                } else {
                    Vec3::new(rng.uniform_in(-0.4, 0.4), rng.uniform_in(-0.4, 0.4), 1.0).normalize()
                };
                let mut c = a.transpose() * b;
                if i % 5 == 2 {
                    c = (c + Vec3::new(0.01, -0.02, 0.005)).normalize();
                }
                w.push((b + Vec3::new(rng.normal(), rng.normal(), 0.0) * 1e-5).normalize());
                v.push(c);
            }
            let err = |i: usize, j: usize| {
                crate::math::abs(
                    crate::angle_between(&w[i], &w[j]) - crate::angle_between(&v[i], &v[j]),
                )
            };
            let m = (n - 1).min(screen::MAX_PARTNERS);
            let (mut one, mut batched) = (alloc::vec![0.0; n], alloc::vec![0.0; n]);
            screen::partner_scores(
                n,
                &mut screen::by_pair(&err),
                &mut alloc::vec![0.0; m],
                &mut one,
            );
            let mut block = alloc::vec![0.0; n.min(screen::PARTNER_BLOCK) * m];
            let (cw, cv) = (crate::Components::of(&w), crate::Components::of(&v));
            screen::partner_scores(n, &mut pair_errors(&cw, &cv), &mut block, &mut batched);
            let bits = |s: &[f64]| s.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&one), bits(&batched), "n = {n}");
            let mut out = alloc::vec![false; n];
            screen_pairs(&w, &v, &mut out).unwrap();
            if n >= 33 {
                assert!((0..n).all(|i| out[i] == (i % 5 == 2)), "n = {n}: {out:?}");
            }
        }
    }
}

#[cfg(test)]
mod parallel_tests {
    use super::*;
    use crate::sim::Rng;

    /// `n` unit vectors within about `eps` rad of `±u` (signs mixed).
    fn near(rng: &mut Rng, u: &Vec3, eps: f64, n: usize) -> [Vec3; 6] {
        let e1 = u.cross(&Vec3::new(0.3, -0.5, 0.8)).normalize();
        let e2 = u.cross(&e1);
        core::array::from_fn(|i| {
            let s = if i < n && rng.uniform() < 0.3 {
                -1.0
            } else {
                1.0
            };
            (u * s + (e1 * rng.normal() + e2 * rng.normal()) * eps).normalize()
        })
    }

    #[test]
    fn the_minor_decides_parallel_vectors_as_the_explicit_test() {
        // Star sets from exactly parallel to spread, around the explicit test's threshold
        // (sin θ = 1e-10), with equal and unequal weights: whenever the minor of the profile
        // says "two directions", the explicit test agrees for both sets, so `profile` decides
        // as it did with the explicit test alone.
        let mut rng = Rng::new(11);
        let (mut by_minor, mut degenerate) = (0, 0);
        for case in 0..20_000 {
            let n = 2 + case % 5;
            let eps_w = 10f64.powf(rng.uniform_in(-13.0, -0.5));
            let eps_v = 10f64.powf(rng.uniform_in(-13.0, -0.5));
            let q = rng.attitude();
            let u = q.rotate(&Vec3::new(0.1, 0.2, 1.0).normalize());
            let w = near(&mut rng, &u, eps_w, n);
            let v: [Vec3; 6] = if case % 3 == 0 {
                // inertial = a rotation of body (a star field)
                core::array::from_fn(|i| q.conjugate().rotate(&w[i]))
            } else {
                near(&mut rng, &Vec3::new(-0.4, 0.1, 0.6).normalize(), eps_v, n)
            };
            let a: [f64; 6] = core::array::from_fn(|_| rng.uniform_in(0.0, 2.0));
            let weights = (case % 2 == 0).then_some(&a[..n]);
            let explicit = spans_two_directions(&w[..n]) && spans_two_directions(&v[..n]);
            match profile(&w[..n], &v[..n], weights) {
                Ok(b) => {
                    assert!(explicit, "case {case}: the explicit test says parallel");
                    by_minor += usize::from(minor_shows_two_directions(&b, n));
                }
                Err(Error::Degenerate(_)) => {
                    assert!(!explicit, "case {case}: the explicit test says spread");
                    degenerate += 1;
                }
                Err(e) => panic!("case {case}: {e}"),
            }
        }
        // both outcomes and both ways of deciding are exercised
        assert!(
            degenerate > 1000 && by_minor > 1000,
            "{degenerate} {by_minor}"
        );
    }
}
