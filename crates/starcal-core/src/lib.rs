//! # starcal-core
//!
//! The numerical core of starcal, a star-sensor calibration toolkit: camera and lens-distortion
//! models, attitude determination (QUEST and the Davenport q-method), batch least-squares
//! calibration in the form of Yuan & Zhang (2017), a seeded star-field simulator and a bright-star
//! catalog derived from Hipparcos-2.
//!
//! The papers the crate implements are referred to as
//! - **seed 000**: Sun, Xiao, Geng, *On-orbit Calibration of Star Sensor Based on a New Lens
//!   Distortion Model* (conventional distortion polynomial, QUEST, angle model, EKF);
//! - **seed 001**: Yuan, Zhang, *An on-orbit calibration model for wide field of view star sensor
//!   based on the vector observations*, Opto-Elec Eng 44(5), 2017 (Rodrigues batch calibration).
//!
//! Equation numbers in the docs refer to these papers.
//!
//! # Conventions
//!
//! These are stated once here and used by every module.
//!
//! **Pixel coordinates.** `x` to the right, `y` down, origin at the *top-left corner* of the
//! image, so the centre of pixel `(i, j)` is at `(i + 0.5, j + 0.5)` and the centre of a
//! `W x H` detector is at `(W/2, H/2)`. Units are pixels.
//!
//! **Body (sensor) frame.** The frame of seed 001 eq. 2: `+Z` is the boresight, pointing out of
//! the sensor at the sky; an ideal (distortion-free) image point `(x_u, y_u)` of a star with body
//! direction `S = (X, Y, Z)` is
//!
//! ```text
//! x_u = x0 - fx X / Z,     y_u = y0 - fy Y / Z,
//! ```
//!
//! with `fx = f` and `fy = f` for square pixels. The lens inverts the image, so `+X` is the
//! direction of *decreasing* pixel `x` and `+Y` of decreasing pixel `y`. Conversely
//! `S ∝ ((x0 - x_u)/fx, (y0 - y_u)/fy, 1)`.
//!
//! **Inertial frame.** The equatorial frame of the catalog (ICRS). A star at right ascension `ra`
//! and declination `dec` has the unit vector `V = (cos ra cos dec, sin ra cos dec, sin dec)`
//! (seed 001 eq. 1, seed 000 eq. 14).
//!
//! **Quaternions.** Scalar first, `q = (q0, q1, q2, q3)` with `q0 = cos(θ/2)`. A quaternion named
//! `q_body_from_inertial` maps inertial vectors into the body frame through the attitude matrix of
//! seed 000 eq. 18-19,
//!
//! ```text
//! A(q) = (q0² - |q|²) I + 2 q qᵀ - 2 q0 [q×],      S = A(q) V,
//! ```
//!
//! which is Shuster's attitude matrix (the transpose of the active Hamilton rotation matrix).
//! Composition follows the matrices: [`Quaternion::compose`]`(q_c_b, q_b_a)` is `q_c_a` with
//! `A(q_c_a) = A(q_c_b) A(q_b_a)`. See [`quat`] for the algebra.
//!
//! **Angles.** Radians inside the library; the file formats and CLI use degrees (`ra_deg`) and
//! arc-seconds (`_arcsec`) where their names say so. Yaw, pitch and roll follow seed 000 eq. 31.
//!
//! # Features
//!
//! - `std` (default): file IO ([`io`]: OBS.csv and CAMERA.toml readers with file/line/field
//!   errors) and `std::error::Error` for [`Error`]. Implies `alloc`.
//! - `alloc`: batch calibration ([`calib`]), the bundled star catalog ([`catalog`]), the
//!   simulator ([`sim`]) and the thermal lens ray tracer ([`optics`]).
//! - with neither: camera models, QUEST, the q-method, quaternion algebra and the fixed-size
//!   on-orbit EKF ([`ekf`]), with no heap.
//!
//! All transcendental functions go through [`math`] (the pure-Rust `libm`), so results are
//! bit-identical on every machine.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
// Library code returns errors; tests may unwrap and panic.
#![cfg_attr(
    test,
    allow(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        reason = "a test fails by panicking"
    )
)]

#[cfg(feature = "alloc")]
extern crate alloc;

pub mod attitude;
pub mod camera;
pub mod ekf;
pub mod error;
pub mod math;
pub mod quat;
pub mod ranges;

#[cfg(feature = "alloc")]
pub mod calib;
#[cfg(feature = "alloc")]
pub mod catalog;
#[cfg(feature = "alloc")]
pub mod diagnose;
#[cfg(feature = "alloc")]
pub mod optics;
#[cfg(feature = "alloc")]
mod par;
#[cfg(feature = "alloc")]
pub mod sim;

#[cfg(feature = "std")]
pub mod io;

pub use camera::{Camera, Model, Param};
pub use error::Error;
#[cfg(feature = "alloc")]
use math::{atan_poly, atan_poly_serves};
pub use nalgebra;
pub use quat::Quaternion;

/// Arc-seconds per radian.
pub const ARCSEC_PER_RAD: f64 = 180.0 * 3600.0 / core::f64::consts::PI;

/// 3-vector used throughout (nalgebra, column vector).
pub type Vec3 = nalgebra::Vector3<f64>;
/// 2-vector (pixel coordinates or offsets).
pub type Vec2 = nalgebra::Vector2<f64>;
/// 3x3 matrix (attitude matrices, covariances).
pub type Mat3 = nalgebra::Matrix3<f64>;

/// Inertial unit vector of a star from right ascension and declination in radians
/// (seed 001 eq. 1).
pub fn radec_to_vec(ra: f64, dec: f64) -> Vec3 {
    let (sr, cr) = math::sin_cos(ra);
    let (sd, cd) = math::sin_cos(dec);
    Vec3::new(cr * cd, sr * cd, sd)
}

/// Right ascension in `[0, 2π)` and declination of a (not necessarily unit) vector, radians.
pub fn vec_to_radec(v: &Vec3) -> (f64, f64) {
    let n = math::sqrt(v.x * v.x + v.y * v.y + v.z * v.z);
    let mut ra = math::atan2(v.y, v.x);
    if ra < 0.0 {
        ra += 2.0 * core::f64::consts::PI;
    }
    (ra, math::asin((v.z / n).clamp(-1.0, 1.0)))
}

/// Angle between two unit vectors, radians, accurate for small and large angles
/// (`atan2(|a×b|, a·b)` rather than `acos`).
///
/// Up to 45° (`0 <= |a×b| <= a·b`) it is `atan(|a×b| / a·b)`, which is what `atan2` computes
/// there (fdlibm's, as the `libm` crate has it: for `x > 0` and `0 <= y/x <= 1` it returns
/// `atan(|y/x|)`), without its tests of the special cases, which cost as many instructions as
/// the arc tangent itself in the interstar statistics' millions of pairs; the same bits
/// (test `angle_between_is_atan2`).
#[inline]
pub fn angle_between(a: &Vec3, b: &Vec3) -> f64 {
    let c = a.cross(b);
    let (y, x) = (math::sqrt(c.dot(&c)), a.dot(b));
    if x > 0.0 && y <= x {
        math::atan(y / x)
    } else {
        math::atan2(y, x)
    }
}

/// Unit directions by component (`x`, `y`, `z` each in one array), for the pair angles of runs
/// of consecutive directions: [`angle_between`]'s bits, two pairs at a time. A batch takes the
/// quotients `|a×b| / a·b` (the cross and dot products in the order `nalgebra`'s `cross` and
/// `dot` take them, each component's run loaded as consecutive numbers, and a square root the
/// compiler can take on a vector of two, [`vector_sqrt`]), then fdlibm's arc tangent
/// polynomial over the batch without branches ([`atan_poly`], libm's `atan` on
/// `[2^-27, 7/16)`, so the same bits), and [`angle_between`] itself for the few quotients
/// outside that range (angles over 23.6°, pairs under 1.5e-8 rad or degenerate). For the
/// interstar statistics' and the screen's millions of pairs (`cargo bench -p starcal-benches
/// --bench core -- pair_angles`).
#[cfg(feature = "alloc")]
pub(crate) struct Components {
    x: alloc::vec::Vec<f64>,
    y: alloc::vec::Vec<f64>,
    z: alloc::vec::Vec<f64>,
}

#[cfg(feature = "alloc")]
impl Components {
    /// The components of `d`.
    pub(crate) fn of(d: &[Vec3]) -> Self {
        Self {
            x: d.iter().map(|v| v.x).collect(),
            y: d.iter().map(|v| v.y).collect(),
            z: d.iter().map(|v| v.z).collect(),
        }
    }

    fn len(&self) -> usize {
        self.x.len()
    }

    fn at(&self, i: usize) -> Vec3 {
        Vec3::new(self.x[i], self.y[i], self.z[i])
    }

    /// Directions `start..start + len`, by component.
    fn run(&self, start: usize, len: usize) -> [&[f64]; 3] {
        let r = start..start + len;
        [&self.x[r.clone()], &self.y[r.clone()], &self.z[r]]
    }

    /// The angles of the pairs `(i0 + r, (i0 + r + off) mod n)`, `r < out.len()`, into `out`
    /// (`i0 + out.len() <= n`, `off < n`): the partners run to the end of the directions, then
    /// on from the start.
    pub(crate) fn angles_offset(&self, out: &mut [f64], i0: usize, off: usize) {
        let (n, m) = (self.len(), out.len());
        let j0 = i0 + off;
        let first = if j0 < n { m.min(n - j0) } else { 0 };
        let (head, tail) = out.split_at_mut(first);
        for (o, (a, b)) in [
            (head, (i0, j0)),
            (tail, (i0 + first, (j0 + first).wrapping_sub(n))),
        ] {
            for (c, chunk) in o.chunks_mut(BATCH).enumerate() {
                let (a, b) = (a + c * BATCH, b + c * BATCH);
                let len = chunk.len();
                Self::batch(chunk, self.run(a, len), self.run(b, len), |r| {
                    (self.at(a + r), self.at(b + r))
                });
            }
        }
    }

    /// The angles of the pairs `(a, j0 + r)`, `r < out.len()`, into `out`.
    pub(crate) fn angles_from(&self, out: &mut [f64], a: &Vec3, j0: usize) {
        let same = [[a.x; BATCH], [a.y; BATCH], [a.z; BATCH]];
        for (c, chunk) in out.chunks_mut(BATCH).enumerate() {
            let (b, len) = (j0 + c * BATCH, chunk.len());
            let a_run = [&same[0][..len], &same[1][..len], &same[2][..len]];
            Self::batch(chunk, a_run, self.run(b, len), |r| (*a, self.at(b + r)));
        }
    }

    /// The angles of a batch of at most [`BATCH`] pairs `(a_r, b_r)` into `out`: the quotients
    /// `|a×b| / a·b`, then the arc tangent's polynomial over all of them without branches, then
    /// [`angle_between`] itself (on `pair(r)`) where the polynomial does not serve.
    #[inline]
    fn batch(
        out: &mut [f64],
        [ax, ay, az]: [&[f64]; 3],
        [bx, by, bz]: [&[f64]; 3],
        pair: impl Fn(usize) -> (Vec3, Vec3),
    ) {
        let mut q = [0.0; BATCH];
        let n = out.len().min(BATCH);
        let (q, out) = (&mut q[..n], &mut out[..n]);
        let (ax, ay, az, bx, by, bz) = (&ax[..n], &ay[..n], &az[..n], &bx[..n], &by[..n], &bz[..n]);
        for r in 0..n {
            let (cx, cy, cz) = (
                ay[r] * bz[r] - az[r] * by[r],
                az[r] * bx[r] - ax[r] * bz[r],
                ax[r] * by[r] - ay[r] * bx[r],
            );
            q[r] = vector_sqrt(cx * cx + cy * cy + cz * cz)
                / (ax[r] * bx[r] + ay[r] * by[r] + az[r] * bz[r]);
        }
        for (o, &t) in out.iter_mut().zip(q.iter()) {
            *o = atan_poly(t);
        }
        for (r, (o, &t)) in out.iter_mut().zip(q.iter()).enumerate() {
            if !atan_poly_serves(t) {
                let (a, b) = pair(r);
                *o = angle_between(&a, &b);
            }
        }
    }
}

/// Square root, correctly rounded (IEEE 754) as [`math::sqrt`] is, so the same bits; with `std`
/// the compiler's own (`f64::sqrt`), which it takes on a vector of two in [`Components`]'s
/// batches, where `libm`'s (an opaque `sqrtsd` on x86-64) keeps the loop scalar.
#[cfg(feature = "alloc")]
#[inline]
fn vector_sqrt(x: f64) -> f64 {
    #[cfg(feature = "std")]
    {
        x.sqrt()
    }
    #[cfg(not(feature = "std"))]
    {
        math::sqrt(x)
    }
}

/// Pairs whose angles [`Components`] computes together.
#[cfg(feature = "alloc")]
const BATCH: usize = 32;

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn unit(ra: f64, dec: f64) -> Vec3 {
        Vec3::new(
            math::cos(dec) * math::cos(ra),
            math::cos(dec) * math::sin(ra),
            math::sin(dec),
        )
    }

    fn by_atan2(a: &Vec3, b: &Vec3) -> f64 {
        let c = a.cross(b);
        math::atan2(math::sqrt(c.dot(&c)), a.dot(b))
    }

    proptest! {
        /// The shortcut below 45° gives atan2's bits, for separations from 0 to 180°.
        #[test]
        fn angle_between_is_atan2(
            ra in 0.0..6.3f64, dec in -1.5..1.5f64,
            sep in prop_oneof![0.0..1e-9f64, 0.0..0.8f64, 0.78..0.79f64, 0.0..3.15f64],
            turn in 0.0..6.3f64,
        ) {
            let a = unit(ra, dec);
            let b = unit(ra + sep * math::cos(turn) / math::cos(dec).max(0.1), dec + sep * math::sin(turn));
            prop_assert_eq!(angle_between(&a, &b).to_bits(), by_atan2(&a, &b).to_bits());
        }
    }

    proptest! {
        /// The batches by component give each pair's [`angle_between`], across the
        /// polynomial's range and outside it, in runs that wrap around the directions or not,
        /// from one direction or from a run.
        #[test]
        fn components_give_angle_between(
            pts in proptest::collection::vec(
                (0.0..6.3f64, -1.5..1.5f64,
                 prop_oneof![0.0..1e-8f64, 0.0..0.5f64, 0.3..0.5f64, 0.0..3.15f64], 0.0..6.3f64),
                1..80,
            ),
        ) {
            // pair r is (d[r], d[m + r])
            let m = pts.len();
            let mut d: Vec<Vec3> = pts.iter().map(|&(ra, dec, _, _)| unit(ra, dec)).collect();
            d.extend(pts.iter().map(|&(ra, dec, sep, turn)| {
                unit(
                    ra + sep * math::cos(turn) / math::cos(dec).max(0.1),
                    dec + sep * math::sin(turn),
                )
            }));
            let n = 2 * m;
            let c = Components::of(&d);
            for (i0, off, len) in [(0, m, m), (m, m, m), (m / 2, m, m), (1, n - 1, n - 1), (0, 1, n - 1)] {
                let mut out = vec![f64::NAN; len];
                c.angles_offset(&mut out, i0, off);
                for (r, o) in out.iter().enumerate() {
                    let (i, j) = (i0 + r, (i0 + r + off) % n);
                    prop_assert_eq!(o.to_bits(), angle_between(&d[i], &d[j]).to_bits(), "{} {} {}", i0, off, r);
                }
            }
            for (i, a) in d.iter().enumerate().take(m) {
                let mut out = vec![f64::NAN; n - i - 1];
                c.angles_from(&mut out, a, i + 1);
                for (r, o) in out.iter().enumerate() {
                    prop_assert_eq!(o.to_bits(), angle_between(a, &d[i + 1 + r]).to_bits());
                }
            }
        }
    }

    #[test]
    fn angle_between_at_the_edges() {
        let x = Vec3::x();
        for b in [x, -x, Vec3::y(), Vec3::new(1.0, 1.0, 0.0) / math::sqrt(2.0)] {
            assert_eq!(angle_between(&x, &b).to_bits(), by_atan2(&x, &b).to_bits());
        }
    }
}
