//! Plain Rust written for the same jobs as starcal's hot paths, as a floor to measure them
//! against (`cargo bench -p starcal-benches --bench plain`, `scripts/icount`): the textbook
//! algorithm on the same inputs with `f64` arrays and `std` maths, and none of starcal's input
//! checks, screening, gating or health statistics. They solve the same problems to the same
//! answers (the tests below compare them with starcal's), so a ratio of the two is the price of
//! starcal's features and of its code's shape.
//!
//! - [`quest`]: QUEST (Shuster & Oh 1981) with equal weights on unit vectors, Newton on the
//!   characteristic polynomial from `λ = 1`, the closed-form eigenvector;
//! - [`Ekf`]: the EKF of seed 000 eq. 20-29 on the angle model, one scalar update per star pair
//!   with innovations corrected for the earlier pairs' steps, covariance `P - K (P Hᵀ)ᵀ`, in
//!   coordinates scaled by the initial standard deviations;
//! - [`calibrate`]: seed 001's calibration of one frame (Rodrigues attitude relative to QUEST,
//!   `f, x0, y0, k1, k2, k3`), five Gauss-Newton iterations on dense 9x9 normal equations,
//!   equilibrated and solved by Cholesky.

/// A unit vector.
pub type V3 = [f64; 3];

fn dot(a: &V3, b: &V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Attitude `q_body_from_inertial` (scalar first) of unit body vectors `w` and unit inertial
/// vectors `v`, equal weights.
pub fn quest(w: &[V3], v: &[V3]) -> [f64; 4] {
    let mut b = [[0.0; 3]; 3];
    for (wi, vi) in w.iter().zip(v) {
        for r in 0..3 {
            for c in 0..3 {
                b[r][c] += wi[r] * vi[c];
            }
        }
    }
    let n = 1.0 / w.len() as f64;
    for row in &mut b {
        for x in row {
            *x *= n;
        }
    }
    let s = [
        [2.0 * b[0][0], b[0][1] + b[1][0], b[0][2] + b[2][0]],
        [b[0][1] + b[1][0], 2.0 * b[1][1], b[1][2] + b[2][1]],
        [b[0][2] + b[2][0], b[1][2] + b[2][1], 2.0 * b[2][2]],
    ];
    let sigma = b[0][0] + b[1][1] + b[2][2];
    let z = [b[1][2] - b[2][1], b[2][0] - b[0][2], b[0][1] - b[1][0]];
    let kappa = s[0][0] * s[1][1] - s[0][1] * s[0][1] + s[0][0] * s[2][2] - s[0][2] * s[0][2]
        + s[1][1] * s[2][2]
        - s[1][2] * s[1][2];
    let delta = s[0][0] * (s[1][1] * s[2][2] - s[1][2] * s[2][1])
        - s[0][1] * (s[1][0] * s[2][2] - s[1][2] * s[2][0])
        + s[0][2] * (s[1][0] * s[2][1] - s[1][1] * s[2][0]);
    let mv = |m: &[[f64; 3]; 3], x: &V3| [dot(&m[0], x), dot(&m[1], x), dot(&m[2], x)];
    let sz = mv(&s, &z);
    let ca = sigma * sigma - kappa;
    let cb = sigma * sigma + dot(&z, &z);
    let cc = delta + dot(&z, &sz);
    let c0 = ca * cb + cc * sigma - dot(&sz, &sz);
    let mut l = 1.0;
    for _ in 0..50 {
        let l2 = l * l;
        let step =
            ((l2 - (ca + cb)) * l2 - cc * l + c0) / (4.0 * l2 * l - 2.0 * (ca + cb) * l - cc);
        l -= step;
        if step.abs() < 1e-7 {
            break;
        }
    }
    let alpha = l * l - sigma * sigma + kappa;
    let beta = l - sigma;
    let gamma = (l + sigma) * alpha - delta;
    let ssz = mv(&s, &sz);
    let x: V3 = core::array::from_fn(|k| alpha * z[k] + beta * sz[k] + ssz[k]);
    let norm = (gamma * gamma + dot(&x, &x)).sqrt();
    let sign = if gamma < 0.0 { -1.0 } else { 1.0 } / norm;
    [gamma * sign, x[0] * sign, x[1] * sign, x[2] * sign]
}

/// A star of an EKF frame: observed pixel and unit catalog vector.
#[derive(Clone, Copy)]
pub struct Star {
    /// Observed pixel.
    pub px: [f64; 2],
    /// Unit catalog vector.
    pub inertial: V3,
}

/// The EKF of seed 000 on the angle model's seven coefficients.
#[derive(Clone)]
pub struct Ekf {
    /// Estimate `a1..a7`.
    pub x: [f64; 7],
    /// Covariance in coordinates scaled by `scale`.
    pub p: [[f64; 7]; 7],
    /// Initial standard deviations (the scaling).
    pub scale: [f64; 7],
    /// Centroid noise, radians.
    pub sigma: f64,
}

impl Ekf {
    /// A filter at `x0` with standard deviations `p0`.
    pub fn new(x0: [f64; 7], p0: [f64; 7], sigma: f64) -> Self {
        let mut p = [[0.0; 7]; 7];
        for (k, row) in p.iter_mut().enumerate() {
            row[k] = 1.0;
        }
        Self {
            x: x0,
            p,
            scale: p0,
            sigma,
        }
    }

    /// One frame of stars at temperature `t` through a camera of focal lengths `f` (pixels)
    /// and principal point `c`: every pair, one scalar update each. Returns the summed
    /// normalised innovation squared.
    /// Frames of at most `N` stars (the arrays of one star each are sized by it).
    pub fn update<const N: usize>(
        &mut self,
        f: [f64; 2],
        c: [f64; 2],
        stars: &[Star],
        t: f64,
    ) -> f64 {
        let n = stars.len().min(N);
        let tb = [t * t * t, t * t, t, 1.0];
        let mut u = [[0.0; 2]; N];
        let mut sa = [0.0; N];
        let mut cs = [0.0; N];
        let mut bs = [[0.0; 7]; N];
        for (k, s) in stars.iter().take(n).enumerate() {
            let m = [(s.px[0] - c[0]) / f[0], (s.px[1] - c[1]) / f[1]];
            let rho = m[0].hypot(m[1]);
            let b = rho.atan();
            let basis = [b * b * b, b * b, b, tb[0], tb[1], tb[2], tb[3]];
            let a: f64 = (0..7).map(|i| self.x[i] * basis[i]).sum();
            (sa[k], cs[k]) = a.sin_cos();
            u[k] = [m[0] / rho, m[1] / rho];
            bs[k] = basis;
        }
        let x_bar: [f64; 7] = core::array::from_fn(|i| self.x[i] / self.scale[i]);
        let mut x = x_bar;
        let mut nis = 0.0;
        let sig2 = self.sigma * self.sigma;
        for i in 0..n {
            for j in i + 1..n {
                let cphi = u[i][0] * u[j][0] + u[i][1] * u[j][1];
                let h = cphi * sa[i] * sa[j] + cs[i] * cs[j];
                let z = dot(&stars[i].inertial, &stars[j].inertial);
                let r = 2.0 * sig2 * (1.0 - z * z);
                let gi = cphi * cs[i] * sa[j] - sa[i] * cs[j];
                let gj = cphi * sa[i] * cs[j] - cs[i] * sa[j];
                let hr: [f64; 7] =
                    core::array::from_fn(|k| (gi * bs[i][k] + gj * bs[j][k]) * self.scale[k]);
                let mut nu = z - h;
                let mut ph = [0.0; 7];
                let mut s = r;
                for a in 0..7 {
                    nu -= hr[a] * (x[a] - x_bar[a]);
                    ph[a] = (0..7).map(|b| self.p[a][b] * hr[b]).sum();
                    s += hr[a] * ph[a];
                }
                nis += nu * nu / s;
                for a in 0..7 {
                    x[a] += ph[a] / s * nu;
                    for b in 0..7 {
                        self.p[a][b] -= ph[a] * ph[b] / s;
                    }
                }
            }
        }
        for k in 0..7 {
            self.x[k] = x[k] * self.scale[k];
        }
        nis
    }
}

/// One star of a calibration frame: observed pixel and unit catalog vector.
pub type CalStar = ([f64; 2], V3);

/// The calibrated intrinsics `[f, x0, y0, k1, k2, k3]` of one frame's stars, from the nominal
/// ones `cam0`: QUEST with the nominal camera, then five Gauss-Newton iterations.
pub fn calibrate(cam0: [f64; 6], stars: &[CalStar]) -> [f64; 6] {
    let mut cam = cam0;
    let w: Vec<V3> = stars.iter().map(|s| vector(&cam, s.0).0).collect();
    let v: Vec<V3> = stars.iter().map(|s| s.1).collect();
    let q = quest(&w, &v);
    let mut att = dcm(q);
    for _ in 0..5 {
        // unknowns: f, x0, y0, k1, k2, k3 and the Rodrigues (a, b, c) relative to `att`
        let mut nm = [[0.0; 9]; 9];
        let mut g = [0.0; 9];
        for s in stars {
            let (sv, js) = vector(&cam, s.0);
            let u: V3 = core::array::from_fn(|r| dot(&att[r], &s.1));
            let sg: V3 = core::array::from_fn(|k| sv[k] + u[k]);
            let res: V3 = core::array::from_fn(|k| sv[k] - u[k]);
            let mut j = [[0.0; 3]; 9];
            j[..6].copy_from_slice(&js);
            j[6] = [0.0, sg[2], -sg[1]];
            j[7] = [sg[2], 0.0, -sg[0]];
            j[8] = [sg[1], -sg[0], 0.0];
            for a in 0..9 {
                for b in 0..=a {
                    nm[a][b] += dot(&j[a], &j[b]);
                }
                g[a] -= dot(&j[a], &res);
            }
        }
        let d: [f64; 9] = core::array::from_fn(|a| 1.0 / nm[a][a].sqrt());
        for a in 0..9 {
            for b in 0..=a {
                nm[a][b] *= d[a] * d[b];
            }
            g[a] *= d[a];
        }
        let dx = cholesky_solve(&mut nm, g);
        for k in 0..6 {
            cam[k] += dx[k] * d[k];
        }
        let (a, b, c) = (dx[6] * d[6], dx[7] * d[7], dx[8] * d[8]);
        // C(a, b, c) = (I + Q)(I - Q)⁻¹, Q = [g×] with g = (a, -b, c): the rotation of the
        // Gibbs vector -g, folded into the attitude
        let rot = dcm([1.0, -a, b, -c]);
        att = core::array::from_fn(|r| {
            core::array::from_fn(|k| (0..3).map(|m| rot[r][m] * att[m][k]).sum())
        });
    }
    cam
}

/// Attitude matrix of a quaternion (scalar first, any norm).
fn dcm(q: [f64; 4]) -> [[f64; 3]; 3] {
    let n = 1.0 / (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    let [w, x, y, z] = q;
    [
        [
            (w * w + x * x - y * y - z * z) * n,
            2.0 * (x * y + w * z) * n,
            2.0 * (x * z - w * y) * n,
        ],
        [
            2.0 * (x * y - w * z) * n,
            (w * w - x * x + y * y - z * z) * n,
            2.0 * (y * z + w * x) * n,
        ],
        [
            2.0 * (x * z + w * y) * n,
            2.0 * (y * z - w * x) * n,
            (w * w - x * x - y * y + z * z) * n,
        ],
    ]
}

/// Body unit vector of a pixel through seed 001's camera (eq. 3-6) and its partials in
/// `f, x0, y0, k1, k2, k3`.
fn vector(cam: &[f64; 6], px: [f64; 2]) -> (V3, [V3; 6]) {
    let [f, x0, y0, k1, k2, k3] = *cam;
    let d = [px[0] - x0, px[1] - y0];
    let r2 = d[0] * d[0] + d[1] * d[1];
    let dd = r2 * (k1 + r2 * (k2 + r2 * k3));
    let ddr = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3);
    let e = [d[0] * (1.0 - dd), d[1] * (1.0 - dd)];
    let wv = [-e[0] / f, -e[1] / f, 1.0];
    let n = dot(&wv, &wv).sqrt();
    let s = [wv[0] / n, wv[1] / n, wv[2] / n];
    // ∂S/∂W columns 0 and 1, times ∂W/∂e = -1/f
    let c0: V3 = core::array::from_fn(|k| (f64::from(u8::from(k == 0)) - s[k] * s[0]) / n);
    let c1: V3 = core::array::from_fn(|k| (f64::from(u8::from(k == 1)) - s[k] * s[1]) / n);
    let ds_de = |a: f64, b: f64| -> V3 { core::array::from_fn(|k| -(c0[k] * a + c1[k] * b) / f) };
    let df: V3 = core::array::from_fn(|k| (c0[k] * e[0] + c1[k] * e[1]) / (f * f));
    // e = d (1 - D(r²)): ∂e/∂x0 = -∂e/∂d
    let m = 1.0 - dd;
    let dx0 = ds_de(-(m - 2.0 * ddr * d[0] * d[0]), 2.0 * ddr * d[0] * d[1]);
    let dy0 = ds_de(2.0 * ddr * d[0] * d[1], -(m - 2.0 * ddr * d[1] * d[1]));
    let r4 = r2 * r2;
    let dk1 = ds_de(-d[0] * r2, -d[1] * r2);
    let dk2 = ds_de(-d[0] * r4, -d[1] * r4);
    let dk3 = ds_de(-d[0] * r4 * r2, -d[1] * r4 * r2);
    (s, [df, dx0, dy0, dk1, dk2, dk3])
}

/// Solves `A x = b` for symmetric positive definite `A` (lower triangle given, overwritten by
/// its Cholesky factor).
fn cholesky_solve(a: &mut [[f64; 9]; 9], mut b: [f64; 9]) -> [f64; 9] {
    for j in 0..9 {
        let mut s = a[j][j];
        for k in 0..j {
            s -= a[j][k] * a[j][k];
        }
        let l = s.sqrt();
        a[j][j] = l;
        for i in j + 1..9 {
            let mut s = a[i][j];
            for k in 0..j {
                s -= a[i][k] * a[j][k];
            }
            a[i][j] = s / l;
        }
    }
    for i in 0..9 {
        for k in 0..i {
            b[i] -= a[i][k] * b[k];
        }
        b[i] /= a[i][i];
    }
    for i in (0..9).rev() {
        for k in i + 1..9 {
            b[i] -= a[k][i] * b[k];
        }
        b[i] /= a[i][i];
    }
    b
}

/// The plain filter of the EKF benchmark for a frame of `n` stars, as starcal's `Ekf` is set
/// up there (`EkfConfig::default()`, whose pair variance is inflated by `M / (2n - 3)` for
/// `n > 3`), with the frame's first `n` stars, the focal lengths and the principal point.
pub fn ekf_case(n: usize) -> (Ekf, Vec<Star>, [f64; 2], [f64; 2]) {
    let (cam, stars) = crate::ekf_input();
    let cfg = starcal_core::ekf::EkfConfig::default();
    let m = (n * (n - 1) / 2) as f64 / (2 * n - 3) as f64;
    let sigma = cfg.centroid_sigma_rad * if n > 3 { m.sqrt() } else { 1.0 };
    let stars = stars[..n]
        .iter()
        .map(|s| Star {
            px: [s.px.x, s.px.y],
            inertial: [s.inertial.x, s.inertial.y, s.inertial.z],
        })
        .collect();
    let x0 = starcal_core::Param::X0.index();
    (
        Ekf::new(crate::ekf_x0(), cfg.p0_sigma, sigma),
        stars,
        [cam.fx(), cam.fy()],
        [cam.params[x0], cam.params[x0 + 1]],
    )
}

/// The stars of one frame of the calibration benchmark (`calib_frames(1, 18, 3)`) as plain
/// arrays, and the nominal intrinsics it starts from.
pub fn calib_case() -> (Vec<CalStar>, [f64; 6]) {
    let one = crate::calib_frames(1, 18, 3);
    let stars = one
        .first()
        .map(|f| {
            f.stars
                .iter()
                .map(|s| ([s.px.x, s.px.y], [s.inertial.x, s.inertial.y, s.inertial.z]))
                .collect()
        })
        .unwrap_or_default();
    (stars, [2886.5, 512.0, 512.0, 0.0, 0.0, 0.0])
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, reason = "a test fails by panicking")]
    use super::*;
    use crate::{calib_frames, ekf_input, ekf_x0, quest_input};
    use starcal_core::calib::CalibOptions;
    use starcal_core::ekf::{EkfConfig, UpdateForm};
    use starcal_core::{Camera, Model, Param};

    #[test]
    fn plain_quest_is_starcals() {
        for n in [3, 10, 50] {
            let (b, v) = quest_input(n, 7);
            let q = starcal_core::attitude::quest(&b, &v, None)
                .unwrap()
                .quaternion;
            let w: Vec<V3> = b.iter().map(|x| [x.x, x.y, x.z]).collect();
            let v: Vec<V3> = v.iter().map(|x| [x.x, x.y, x.z]).collect();
            let p = quest(&w, &v);
            let d = [p[0] - q.w, p[1] - q.x, p[2] - q.y, p[3] - q.z];
            assert!(
                d.iter().all(|x| x.abs() < 1e-12),
                "{n} stars: {p:?} vs {q:?}"
            );
        }
    }

    #[test]
    fn plain_ekf_is_starcals() {
        let (cam, stars) = ekf_input();
        for n in [3usize, 10] {
            let cfg = EkfConfig {
                form: UpdateForm::SequentialJoseph,
                ..EkfConfig::default()
            };
            let mut e = starcal_core::ekf::Ekf::<10>::new(ekf_x0(), cfg).unwrap();
            let rep = e.update(&cam, &stars[..n], -10.0).unwrap();
            assert_eq!(rep.pairs_used, n * (n - 1) / 2, "every pair is used");
            let (mut p, s, f, c) = ekf_case(n);
            let nis = p.update::<10>(f, c, &s, -10.0);
            assert!(
                (nis - rep.nis).abs() < 1e-9 * rep.nis.max(1.0),
                "{nis} vs {}",
                rep.nis
            );
            for k in 0..7 {
                let tol = 1e-9 * cfg.p0_sigma[k];
                assert!(
                    (p.x[k] - e.x[k]).abs() < tol,
                    "a{}: {} vs {}",
                    k + 1,
                    p.x[k],
                    e.x[k]
                );
            }
        }
    }

    #[test]
    fn plain_calibration_is_starcals() {
        let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
        let one = calib_frames(1, 18, 3);
        let r = starcal_core::calib::calibrate(&nominal, &one, &CalibOptions::all_free(&nominal))
            .unwrap();
        let (stars, cam0) = calib_case();
        let p = calibrate(cam0, &stars);
        let ps = [
            Param::F,
            Param::X0,
            Param::Y0,
            Param::K1,
            Param::K2,
            Param::K3,
        ];
        for (k, q) in ps.iter().enumerate() {
            let sigma = r.sigma_of(*q).unwrap();
            let v = r.camera.params[q.index()];
            assert!(
                (p[k] - v).abs() < 1e-3 * sigma,
                "{q:?}: {} vs {v} (σ {sigma})",
                p[k]
            );
        }
    }
}
