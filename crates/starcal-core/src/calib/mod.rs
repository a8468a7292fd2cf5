//! Batch least-squares calibration of a star sensor from identified stars (seed 001, Yuan &
//! Zhang 2017, eq. 7-18), over one frame or many frames with shared intrinsics.
//!
//! # Model
//!
//! For star `i` of frame `f`, with observed pixel `p_i`, catalog direction `V_i` and the camera's
//! body vector `S_i = S(p_i; θ)` (seed 001 eq. 6 for [`crate::Model::Radial3`], and likewise for the other
//! models), the attitude `C_f` should satisfy `S_i = C_f V_i` (eq. 7).
//!
//! **Rodrigues formulation** ([`Formulation::Rodrigues`], the paper's model). `C = (I + Q)(I - Q)⁻¹`
//! with `Q(a, b, c)` of eq. 9, so `(I - Q) S = (I + Q) V` (eq. 11), and the error equation per star
//! (3 components) is
//!
//! ```text
//! v_i = (I - Q) S_i - (I + Q) U_i = (S_i - U_i) - Q (S_i + U_i),        (eq. 11-13)
//! ```
//!
//! linear in `(a, b, c)`. Departures from the printed text:
//! - eq. 12-13 print the right-hand side as `(X₁ - X_s, ...)`; expanding eq. 11 with eq. 9 gives
//!   `Q (S + V) = S - V`, i.e. `(X_s - X₁, ...)`. We use the expansion.
//! - Each frame's rotation is parameterised *relative to its QUEST attitude*: `U_i = C_f⁰ V_i`
//!   and `C_f = C(a, b, c) C_f⁰`, with `(a, b, c)` folded into `C_f⁰` after every accepted step.
//!   The fit so starts from a good attitude without initial values from the user, and never
//!   meets the 180° singularity of the Rodrigues parameters.
//!
//! **Euler formulation** ([`Formulation::Euler`], the paper's "traditional model" comparator):
//! `v_i = S_i - P(ψ, θ, φ) V_i` with yaw, pitch, roll as in seed 000 eq. 31, started from QUEST and
//! updated additively (so it keeps the gimbal-lock singularity at roll = ±90°).
//!
//! # Solution
//!
//! Gauss-Newton (eq. 14-17) or Levenberg-Marquardt ([`Solver`]) on the stacked error equations
//! with analytic Jacobians. The normal equations have one 3x3 block per frame and a dense block for
//! the shared intrinsics; the frame blocks are eliminated (Schur complement), so the cost is linear
//! in the number of frames. The columns of the reduced system are equilibrated before its Cholesky
//! factorisation, since `f` and `k3` differ by twenty orders of magnitude. Any parameter can be
//! held fixed ([`CalibOptions::free`]). Iteration stops when the unit-weight error of eq. 18,
//! `μ = sqrt(vᵀv / (3n - u))` (`u` unknowns), changes by less than a relative `1e-5` between
//! iterations (the paper's rule, [`CalibOptions::tolerance`]).
//!
//! # Uncertainty
//!
//! The three components of `v_i` carry only two degrees of freedom (the third is along the line
//! of sight and is second order), so the paper's `3n - u` redundancy understates the noise by
//! about `sqrt(2/3)`. [`CalibResult::sigma0_eq18`] reports the paper's `μ`; the parameter
//! covariance uses `σ̂² = vᵀv / (2n - u)`, which is unbiased for isotropic centroid noise.

mod columns;
pub mod cross;
mod metrics;
pub mod robust;

pub use columns::{Columns, Grouped};

// the OBS reader's checks (`std`) share these with `Grouped`'s
#[cfg(feature = "std")]
pub(crate) use columns::off_detector;
pub use cross::{cross_validate, CrossValidation, HoldOut};
pub(crate) use metrics::scale_mismatch;
#[cfg(feature = "std")]
pub(crate) use metrics::SCALE_BAND;
pub use metrics::{
    imaged_residuals, interstar_errors, metrics, pair_angles, pairs, residuals, scale_ratio,
    Metrics, Residual, ALL_PAIRS_MAX_STARS, SAMPLED_PARTNERS,
};
pub use robust::{calibrate_robust, calibrate_robust_screened, RobustOptions, RobustResult};

use crate::attitude::quest;
use crate::camera::N_PARAMS;
use crate::quat::{ypr_matrix, ypr_matrix_partials};
use crate::{math, Camera, Error, Mat3, Param, Quaternion, Vec2, Vec3};
use alloc::vec::Vec;
use nalgebra::{Matrix3, SMatrix, SVector};

/// One identified star: its observed (distorted) pixel and its catalog unit vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StarObs {
    /// Observed pixel position (see the crate's pixel convention).
    pub px: Vec2,
    /// Catalog (apparent place) unit vector, inertial frame.
    pub inertial: Vec3,
}

/// The stars of one image.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    /// Identified stars.
    pub stars: Vec<StarObs>,
    /// Sensor temperature of the frame, °C (`None`: the camera's [`Camera::temp_c`]). Used by
    /// temperature-dependent models.
    pub temp_c: Option<f64>,
}

impl Frame {
    /// The camera as it is for this frame (at the frame's temperature, if given).
    pub fn camera(&self, camera: &Camera) -> Camera {
        match self.temp_c {
            Some(t) => camera.at_temperature(t),
            None => *camera,
        }
    }
}

/// How each frame's attitude is parameterised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Formulation {
    /// Three Rodrigues parameters relative to the QUEST attitude (seed 001).
    #[default]
    Rodrigues,
    /// Yaw, pitch, roll (seed 000 eq. 31), the traditional comparator.
    Euler,
}

/// Non-linear least-squares method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Solver {
    /// Plain Gauss-Newton, as in the paper (eq. 16-17).
    GaussNewton,
    /// Levenberg-Marquardt with Marquardt's diagonal scaling.
    #[default]
    LevenbergMarquardt,
}

impl Formulation {
    /// `rodrigues` or `euler`.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Rodrigues => "rodrigues",
            Self::Euler => "euler",
        }
    }

    /// The formulation of a name.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "rodrigues" => Some(Self::Rodrigues),
            "euler" => Some(Self::Euler),
            _ => None,
        }
    }
}

impl Solver {
    /// `lm` (Levenberg-Marquardt) or `gn` (Gauss-Newton).
    pub const fn name(self) -> &'static str {
        match self {
            Self::LevenbergMarquardt => "lm",
            Self::GaussNewton => "gn",
        }
    }

    /// The solver of a name.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "lm" => Some(Self::LevenbergMarquardt),
            "gn" => Some(Self::GaussNewton),
            _ => None,
        }
    }
}

/// Options of [`calibrate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibOptions {
    /// Attitude parameterisation.
    pub formulation: Formulation,
    /// Least-squares method.
    pub solver: Solver,
    /// Which camera parameters are estimated (indexed by [`Param`]); parameters the camera does
    /// not have are ignored.
    pub free: [bool; N_PARAMS],
    /// Maximum number of iterations.
    pub max_iterations: usize,
    /// Relative change of the unit-weight error that ends the iteration (paper: 1e-5).
    pub tolerance: f64,
}

impl CalibOptions {
    /// Estimate every parameter the camera has. For [`Model::AngleThermal`](crate::Model) that
    /// is `x0, y0, a1, a2, a3, a7`: `f` is fixed (the angle model's `a3` carries the scale) and the
    /// thermal terms `a4..a6` are only observable from frames at several temperatures, so they
    /// are freed explicitly (`free[Param::A4.index()] = true`, CLI `--free a4,a5,a6`).
    pub fn all_free(camera: &Camera) -> Self {
        let mut free = [false; N_PARAMS];
        for p in Param::ALL {
            free[p.index()] = camera.has_param(p);
        }
        if camera.model == crate::Model::AngleThermal {
            for p in [Param::F, Param::Fy, Param::A4, Param::A5, Param::A6] {
                free[p.index()] = false;
            }
        }
        Self {
            formulation: Formulation::Rodrigues,
            solver: Solver::LevenbergMarquardt,
            free,
            max_iterations: 100,
            tolerance: 1e-5,
        }
    }

    /// Hold every camera parameter fixed (fit attitudes only).
    pub fn attitude_only() -> Self {
        Self {
            formulation: Formulation::Rodrigues,
            solver: Solver::LevenbergMarquardt,
            free: [false; N_PARAMS],
            max_iterations: 100,
            tolerance: 1e-5,
        }
    }

    /// Hold parameter `p` fixed.
    #[must_use]
    pub fn fix(mut self, p: Param) -> Self {
        self.free[p.index()] = false;
        self
    }

    /// The parameters estimated for `camera`, in [`Param`] order: those set free that the camera
    /// has ([`Camera::has_param`]).
    pub fn free_params(&self, camera: &Camera) -> Vec<Param> {
        Param::ALL
            .into_iter()
            .filter(|p| self.free[p.index()] && camera.has_param(*p))
            .collect()
    }
}

/// Result of [`calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct CalibResult {
    /// Calibrated camera.
    pub camera: Camera,
    /// Estimated parameters, in [`Param`] order.
    pub free: Vec<Param>,
    /// 1-sigma of each estimated parameter (same order as `free`).
    pub sigma: Vec<f64>,
    /// Correlation matrix of the estimated parameters, row-major `free.len()²`.
    pub correlation: Vec<f64>,
    /// Covariance matrix of the estimated parameters, row-major `free.len()²`.
    pub covariance: Vec<f64>,
    /// Per-frame attitude `q_body_from_inertial`.
    pub attitudes: Vec<Quaternion>,
    /// Per-frame 1-sigma of the attitude about the body x, y, z axes, arc-seconds.
    pub attitude_sigma_arcsec: Vec<Vec3>,
    /// Unit-weight error of eq. 18, `sqrt(vᵀv / (3n - u))`, in the units of the vector residual
    /// (radians of arc, approximately).
    pub sigma0_eq18: f64,
    /// `sqrt(vᵀv / (2n - u))`, the noise estimate used for the covariance (radians).
    pub sigma0: f64,
    /// Degrees of freedom `2n - u`.
    pub dof: usize,
    /// Iterations performed.
    pub iterations: usize,
    /// Whether the stopping rule was met.
    pub converged: bool,
    /// `μ` (eq. 18) after each iteration, starting with the initial value.
    pub history: Vec<f64>,
}

impl CalibResult {
    /// The 1-sigma of parameter `p`, if it was estimated (`None`: held fixed).
    pub fn sigma_of(&self, p: Param) -> Option<f64> {
        self.free
            .iter()
            .position(|q| *q == p)
            .map(|i| self.sigma[i])
    }

    /// The centroid noise, pixels per axis, that the residuals' angular `sigma0` means: with
    /// square pixels `sigma0 f`; with non-square pixels the per-axis pixel noise `s` isotropic
    /// in pixels whose angular mean square is `sigma0²`, `s = sigma0 / sqrt((1/fx² + 1/fy²)/2)`
    /// (`sigma0 fx` would take the y axis's pixels for x's).
    pub fn noise_px_estimate(&self) -> f64 {
        let c = &self.camera;
        if c.square_pixels {
            self.sigma0 * c.fx()
        } else {
            let (ix, iy) = (1.0 / c.fx(), 1.0 / c.fy());
            self.sigma0 / crate::math::sqrt(0.5 * (ix * ix + iy * iy))
        }
    }
}

/// Initial attitude of each frame by QUEST with the given camera.
pub fn initial_attitudes(camera: &Camera, frames: &[Frame]) -> Result<Vec<Quaternion>, Error> {
    let mut out = Vec::with_capacity(frames.len());
    let most = frames.iter().map(|f| f.stars.len()).max().unwrap_or(0);
    let mut w = Vec::with_capacity(most);
    let mut v = Vec::with_capacity(most);
    for fr in frames {
        w.clear();
        v.clear();
        let cam = fr.camera(camera);
        for s in &fr.stars {
            w.push(cam.pixel_to_vector(&s.px)?);
            v.push(s.inertial);
        }
        out.push(quest(&w, &v, None)?.quaternion);
    }
    Ok(out)
}

/// Per-frame attitude state during the fit.
#[derive(Clone, Copy)]
enum AttState {
    Rod(Quaternion),
    Euler([f64; 3]),
}

impl AttState {
    fn matrix(&self) -> Mat3 {
        match self {
            AttState::Rod(q) => q.to_dcm(),
            AttState::Euler(a) => ypr_matrix(a[0], a[1], a[2]),
        }
    }
    fn quaternion(&self) -> Quaternion {
        match self {
            AttState::Rod(q) => *q,
            AttState::Euler(a) => Quaternion::from_ypr(a[0], a[1], a[2]),
        }
    }
    fn apply(&self, d: &[f64; 3]) -> AttState {
        match self {
            AttState::Rod(q) => {
                AttState::Rod(Quaternion::from_rodrigues(d[0], d[1], d[2]).compose(*q))
            }
            AttState::Euler(a) => AttState::Euler([a[0] + d[0], a[1] + d[1], a[2] + d[2]]),
        }
    }
    /// Map from this frame's 3 parameters to the body-frame rotation vector (radians).
    fn to_rotation_vector(self) -> Mat3 {
        match self {
            // C(a,b,c) ≈ I + 2Q = I + 2[g×], g = (a,-b,c)  =>  δθ = -2g
            AttState::Rod(_) => Mat3::from_diagonal(&Vec3::new(-2.0, 2.0, -2.0)),
            AttState::Euler(a) => {
                let p = ypr_matrix(a[0], a[1], a[2]);
                let d = ypr_matrix_partials(a[0], a[1], a[2]);
                let mut t = Mat3::zeros();
                for k in 0..3 {
                    // dP P^T = -[t×]
                    let m = d[k] * p.transpose();
                    t.set_column(k, &Vec3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)]).scale(-1.0));
                }
                t
            }
        }
    }
}

/// The attitude columns of a star's residual `S - A V` in Rodrigues parameters at
/// `(a, b, c) = 0` (seed 001 eq. 12-13): `[0, s_z, -s_y]`, `[s_z, 0, -s_x]`, `[s_y, -s_x, 0]`
/// with `s = S + A V`. Their dot products with a vector and with each other leave out the terms
/// with a zero factor: the products `x * 0` are `±0` (finite `x`), and adding `±0` to a nonzero
/// sum leaves it, so each dot differs from the full three-term `dot` (nalgebra's `(a + b) + c`)
/// at most in the sign of an exact zero, which the normal equations' sums (started at `+0`, and
/// a sum of two numbers is `-0` only when both are) never show: the same bits, at about half
/// the operations.
struct RodriguesColumns(Vec3);

impl RodriguesColumns {
    /// `x · column_c` for the three columns.
    #[inline]
    fn dots(&self, x: &Vec3) -> [f64; 3] {
        let s = &self.0;
        [
            x.y * s.z - x.z * s.y,
            x.x * s.z - x.z * s.x,
            x.x * s.y - x.y * s.x,
        ]
    }

    /// `column_c · column_k`, the lower triangle (`k <= c`) filled.
    #[inline]
    fn gram(&self) -> [[f64; 3]; 3] {
        let s = &self.0;
        [
            [s.z * s.z + s.y * s.y, 0.0, 0.0],
            [s.x * s.y, s.z * s.z + s.x * s.x, 0.0],
            [-(s.x * s.z), s.y * s.z, s.y * s.y + s.x * s.x],
        ]
    }
}

/// Most parameters one model can free at once (brown: f x0 y0 fy k1 k2 k3 p1 p2 s1 s2; the
/// angle model: f x0 y0 fy a1..a7). The normal equations are sized by it, not by [`N_PARAMS`].
const NFREE_MAX: usize = 11;
type MatP = SMatrix<f64, NFREE_MAX, NFREE_MAX>;
type VecP = SVector<f64, NFREE_MAX>;
type MatP3 = SMatrix<f64, NFREE_MAX, 3>;

/// Normal equations in block form. The per-frame blocks are buffers reused from one
/// evaluation to the next.
struct Normal {
    u: MatP,
    gt: VecP,
    v: Vec<Matrix3<f64>>,
    w: Vec<MatP3>,
    ga: Vec<Vec3>,
    cost: f64,
}

impl Normal {
    fn with_capacity(frames: usize) -> Self {
        Normal {
            u: MatP::zeros(),
            gt: VecP::zeros(),
            v: Vec::with_capacity(frames),
            w: Vec::with_capacity(frames),
            ga: Vec::with_capacity(frames),
            cost: 0.0,
        }
    }
}

/// Buffers of [`Problem::solve`]: the inverted frame blocks and the attitude steps.
struct Steps {
    vinv: Vec<Matrix3<f64>>,
    da: Vec<[f64; 3]>,
}

struct Problem<'a> {
    frames: &'a [Frame],
    free: Vec<Param>,
    formulation: Formulation,
}

impl Problem<'_> {
    /// Builds the normal equations into `n` at the current point (for Rodrigues, at
    /// `(a,b,c) = 0`).
    fn normal(&self, cam: &Camera, att: &[AttState], n: &mut Normal) -> Result<(), Error> {
        // One instance per number of free parameters, so that the per-star accumulation has
        // fixed trip counts (unrolled, no bounds checks); this loop is most of a calibration.
        match self.free.len() {
            0 => self.normal_n::<0>(cam, att, n),
            1 => self.normal_n::<1>(cam, att, n),
            2 => self.normal_n::<2>(cam, att, n),
            3 => self.normal_n::<3>(cam, att, n),
            4 => self.normal_n::<4>(cam, att, n),
            5 => self.normal_n::<5>(cam, att, n),
            6 => self.normal_n::<6>(cam, att, n),
            7 => self.normal_n::<7>(cam, att, n),
            8 => self.normal_n::<8>(cam, att, n),
            9 => self.normal_n::<9>(cam, att, n),
            10 => self.normal_n::<10>(cam, att, n),
            _ => self.normal_n::<NFREE_MAX>(cam, att, n),
        }
    }

    /// [`Problem::normal`] with `NP = self.free.len()` free parameters.
    fn normal_n<const NP: usize>(
        &self,
        cam: &Camera,
        att: &[AttState],
        n: &mut Normal,
    ) -> Result<(), Error> {
        n.u.fill(0.0);
        n.gt.fill(0.0);
        n.v.clear();
        n.w.clear();
        n.ga.clear();
        n.cost = 0.0;
        let mut free = [Param::F; NP];
        for (slot, p) in free.iter_mut().zip(&self.free) {
            *slot = *p;
        }
        // Per star, the Jacobian of its 3 residual components as columns: the free intrinsics
        // `jt`, then the frame's 3 attitude parameters `ja`. Their Gram matrix (lower triangle)
        // and gradient are summed over the frame's stars into the blocks of `Normal`.
        for (fr, a) in self.frames.iter().zip(att) {
            let cam = &fr.camera(cam);
            let m = a.matrix();
            let partials = match a {
                AttState::Euler(e) => Some(ypr_matrix_partials(e[0], e[1], e[2])),
                AttState::Rod(_) => None,
            };
            let mut hu = [[0.0_f64; NP]; NP];
            let mut hw = [[0.0_f64; 3]; NP];
            let mut hv = [[0.0_f64; 3]; 3];
            let mut gt = [0.0_f64; NP];
            let mut ga = [0.0_f64; 3];
            for s in &fr.stars {
                // only the free columns of ∂S/∂params
                let jac = cam.pixel_to_vector_partials(&s.px)?;
                let u = m * s.inertial;
                let r = jac.s - u;
                n.cost += r.dot(&r);
                let mut jt = [Vec3::zeros(); NP];
                for (slot, p) in jt.iter_mut().zip(&free) {
                    *slot = jac.column(*p);
                }
                // the attitude columns: Euler's partials, or Rodrigues' at (a, b, c) = 0, whose
                // columns have a zero each ([`RodriguesColumns`])
                let euler = match (&self.formulation, partials) {
                    (Formulation::Euler, Some(d)) => Some([
                        -(d[0] * s.inertial),
                        -(d[1] * s.inertial),
                        -(d[2] * s.inertial),
                    ]),
                    _ => None,
                };
                let rod = RodriguesColumns(jac.s + u);
                let dots = |x: &Vec3| match &euler {
                    Some(ja) => [x.dot(&ja[0]), x.dot(&ja[1]), x.dot(&ja[2])],
                    None => rod.dots(x),
                };
                for i in 0..NP {
                    for j in 0..=i {
                        hu[i][j] += jt[i].dot(&jt[j]);
                    }
                    let w = dots(&jt[i]);
                    for c in 0..3 {
                        hw[i][c] += w[c];
                    }
                    gt[i] += jt[i].dot(&r);
                }
                let gram = match &euler {
                    // the lower triangle, as `RodriguesColumns::gram` fills it
                    Some(ja) => core::array::from_fn(|c| {
                        core::array::from_fn(|k| if k <= c { ja[c].dot(&ja[k]) } else { 0.0 })
                    }),
                    None => rod.gram(),
                };
                let g = dots(&r);
                for c in 0..3 {
                    for k in 0..=c {
                        hv[c][k] += gram[c][k];
                    }
                    ga[c] += g[c];
                }
            }
            let mut wf = MatP3::zeros();
            for i in 0..NP {
                for j in 0..=i {
                    n.u[(i, j)] += hu[i][j];
                }
                n.gt[i] += gt[i];
                for c in 0..3 {
                    wf[(i, c)] = hw[i][c];
                }
            }
            let mut vf = Matrix3::zeros();
            for c in 0..3 {
                for k in 0..=c {
                    vf[(c, k)] = hv[c][k];
                    vf[(k, c)] = hv[c][k];
                }
            }
            n.v.push(vf);
            n.w.push(wf);
            n.ga.push(Vec3::from(ga));
        }
        for i in 0..NP {
            for j in 0..i {
                n.u[(j, i)] = n.u[(i, j)];
            }
        }
        if !n.cost.is_finite() {
            return Err(Error::NonFinite("calibration residuals"));
        }
        Ok(())
    }

    /// Solves the damped normal equations; returns the intrinsic step (in `free` order) and
    /// leaves one attitude step per frame in `steps.da`. With `want_inverse`, also returns the
    /// reduced matrix inverse (zero otherwise).
    fn solve(
        &self,
        n: &Normal,
        lambda: f64,
        want_inverse: bool,
        steps: &mut Steps,
    ) -> Result<(VecP, MatP), Error> {
        // fixed sizes per number of free parameters, as in `normal`
        match self.free.len() {
            0 => solve_n::<0>(n, lambda, want_inverse, steps),
            1 => solve_n::<1>(n, lambda, want_inverse, steps),
            2 => solve_n::<2>(n, lambda, want_inverse, steps),
            3 => solve_n::<3>(n, lambda, want_inverse, steps),
            4 => solve_n::<4>(n, lambda, want_inverse, steps),
            5 => solve_n::<5>(n, lambda, want_inverse, steps),
            6 => solve_n::<6>(n, lambda, want_inverse, steps),
            7 => solve_n::<7>(n, lambda, want_inverse, steps),
            8 => solve_n::<8>(n, lambda, want_inverse, steps),
            9 => solve_n::<9>(n, lambda, want_inverse, steps),
            10 => solve_n::<10>(n, lambda, want_inverse, steps),
            _ => solve_n::<NFREE_MAX>(n, lambda, want_inverse, steps),
        }
    }

    /// The camera after the intrinsic step `dt`; the attitudes after the steps `da` go to `out`.
    fn apply(
        &self,
        cam: &Camera,
        att: &[AttState],
        dt: &VecP,
        da: &[[f64; 3]],
        out: &mut Vec<AttState>,
    ) -> Camera {
        let mut c = *cam;
        for (k, p) in self.free.iter().enumerate() {
            c.params[p.index()] += dt[k];
        }
        out.clear();
        out.extend(att.iter().zip(da).map(|(s, d)| s.apply(d)));
        c
    }
}

/// [`Problem::solve`] with `NP` free parameters: the frame blocks are eliminated (Schur
/// complement), the reduced `NP x NP` system is equilibrated (its columns differ by twenty
/// orders of magnitude, `f` against `k3`) and solved by Cholesky, then the attitude steps are
/// recovered by back-substitution.
fn solve_n<const NP: usize>(
    n: &Normal,
    lambda: f64,
    want_inverse: bool,
    steps: &mut Steps,
) -> Result<(VecP, MatP), Error> {
    let mut s: SMatrix<f64, NP, NP> = n.u.fixed_view::<NP, NP>(0, 0).into_owned();
    let mut b: SVector<f64, NP> = -n.gt.fixed_rows::<NP>(0).into_owned();
    for i in 0..NP {
        s[(i, i)] *= 1.0 + lambda;
    }
    steps.vinv.clear();
    for f in 0..n.v.len() {
        let mut vf = n.v[f];
        for i in 0..3 {
            vf[(i, i)] *= 1.0 + lambda;
        }
        let vi = vf.try_inverse().ok_or(Error::Degenerate(
            "frame attitude is not determined by its stars",
        ))?;
        let w: SMatrix<f64, NP, 3> = n.w[f].fixed_rows::<NP>(0).into_owned();
        let wv = w * vi;
        s -= wv * w.transpose();
        b += wv * n.ga[f];
        steps.vinv.push(vi);
    }
    // Equilibrate and factor.
    let mut d = SVector::<f64, NP>::repeat(1.0);
    for i in 0..NP {
        if !(s[(i, i)] > 0.0) {
            return Err(Error::NotPositiveDefinite(
                "the normal equations: a free parameter has no influence on the residuals (stars on a line, or too few for the model? hold it fixed with --fix)",
            ));
        }
        d[i] = 1.0 / math::sqrt(s[(i, i)]);
    }
    let mut l = SMatrix::<f64, NP, NP>::zeros();
    for i in 0..NP {
        for j in 0..=i {
            l[(i, j)] = s[(i, j)] * d[i] * d[j];
        }
    }
    if !math::cholesky_leading(&mut l, NP) {
        return Err(Error::NotPositiveDefinite(
            "the normal equations: the stars cannot separate the free parameters (stars on a line, or too few for the model? hold some fixed with --fix)",
        ));
    }
    let mut x = b.component_mul(&d);
    math::cholesky_solve_leading(&l, NP, &mut x);
    let x = x.component_mul(&d);
    let mut dt = VecP::zeros();
    dt.fixed_rows_mut::<NP>(0).copy_from(&x);
    let mut sinv = MatP::zeros();
    if want_inverse {
        for k in 0..NP {
            let mut e = SVector::<f64, NP>::zeros();
            e[k] = 1.0;
            math::cholesky_solve_leading(&l, NP, &mut e);
            for i in 0..NP {
                sinv[(i, k)] = e[i] * d[i] * d[k];
            }
        }
    }
    steps.da.clear();
    for f in 0..n.v.len() {
        let w: SMatrix<f64, NP, 3> = n.w[f].fixed_rows::<NP>(0).into_owned();
        let y = steps.vinv[f] * (-n.ga[f] - w.transpose() * x);
        steps.da.push([y.x, y.y, y.z]);
    }
    Ok((dt, sinv))
}

/// Calibrates `camera` (its parameters are the starting point and hold the fixed values) on the
/// identified stars of `frames`. Each frame gets its own attitude, started from QUEST.
pub fn calibrate(
    camera: &Camera,
    frames: &[Frame],
    options: &CalibOptions,
) -> Result<CalibResult, Error> {
    calibrate_from(camera, frames, options, None)
}

/// [`calibrate`] with given starting attitudes (one per frame) instead of QUEST's; used to study
/// how each formulation copes with poor initial values (seed 001 sec. 4.2).
pub fn calibrate_from(
    camera: &Camera,
    frames: &[Frame],
    options: &CalibOptions,
    initial: Option<&[Quaternion]>,
) -> Result<CalibResult, Error> {
    camera.validate()?;
    if frames.is_empty() {
        return Err(Error::TooFewStars { needed: 2, got: 0 });
    }
    let free = options.free_params(camera);
    if free.len() > NFREE_MAX {
        return Err(Error::InvalidParameter {
            name: "free",
            reason: "too many free parameters for one model",
        });
    }
    let n_stars: usize = frames.iter().map(|f| f.stars.len()).sum();
    for fr in frames {
        if fr.stars.len() < 2 {
            return Err(Error::TooFewStars {
                needed: 2,
                got: fr.stars.len(),
            });
        }
        for s in &fr.stars {
            if !(s.px.iter().all(|x| x.is_finite()) && s.inertial.iter().all(|x| x.is_finite())) {
                return Err(Error::NonFinite("observations"));
            }
        }
    }
    let unknowns = free.len() + 3 * frames.len();
    if 2 * n_stars <= unknowns {
        return Err(Error::TooFewStars {
            needed: unknowns / 2 + 1,
            got: n_stars,
        });
    }
    let problem = Problem {
        frames,
        free,
        formulation: options.formulation,
    };
    let q0 = match initial {
        Some(q) if q.len() == frames.len() => q.to_vec(),
        Some(q) => {
            return Err(Error::LengthMismatch {
                expected: frames.len(),
                got: q.len(),
            })
        }
        None => initial_attitudes(camera, frames)?,
    };
    let mut att: Vec<AttState> = q0
        .iter()
        .map(|q| match options.formulation {
            Formulation::Rodrigues => AttState::Rod(*q),
            Formulation::Euler => {
                let (y, p, r) = q.to_ypr();
                AttState::Euler([y, p, r])
            }
        })
        .collect();
    let mut cam = *camera;
    let dof_eq18 = (3 * n_stars).saturating_sub(unknowns).max(1);
    let mu = |cost: f64| math::sqrt(cost / dof_eq18 as f64);
    // Every evaluation builds the normal equations with the cost, so an accepted trial point's
    // equations serve the next iteration and, at the end, the covariance. The trial point's
    // equations, attitudes and steps live in buffers swapped with the current ones on acceptance.
    let mut n = Normal::with_capacity(frames.len());
    problem.normal(&cam, &att, &mut n)?;
    let mut n2 = Normal::with_capacity(frames.len());
    let mut a2 = Vec::with_capacity(frames.len());
    let mut steps = Steps {
        vinv: Vec::with_capacity(frames.len()),
        da: Vec::with_capacity(frames.len()),
    };
    let mut history = alloc::vec![mu(n.cost)];
    let mut lambda = match options.solver {
        Solver::GaussNewton => 0.0,
        Solver::LevenbergMarquardt => 1e-6,
    };
    let mut converged = false;
    let mut iterations = 0;
    while iterations < options.max_iterations {
        iterations += 1;
        let prev_mu = mu(n.cost);
        loop {
            let (dt, _) = problem.solve(&n, lambda, false, &mut steps)?;
            let c2 = problem.apply(&cam, &att, &dt, &steps.da, &mut a2);
            let trial = c2
                .validate()
                .and_then(|()| problem.normal(&c2, &a2, &mut n2));
            match (options.solver, trial) {
                (Solver::GaussNewton, Ok(())) => {
                    cam = c2;
                    core::mem::swap(&mut att, &mut a2);
                    core::mem::swap(&mut n, &mut n2);
                    break;
                }
                (Solver::LevenbergMarquardt, Ok(())) if n2.cost <= n.cost => {
                    cam = c2;
                    core::mem::swap(&mut att, &mut a2);
                    core::mem::swap(&mut n, &mut n2);
                    lambda = (lambda * 0.1).max(1e-12);
                    break;
                }
                (Solver::GaussNewton, Err(e)) => return Err(e),
                _ => {
                    lambda *= 10.0;
                    if lambda > 1e12 {
                        // No downhill step exists: we are at the minimum to machine precision.
                        converged = true;
                        break;
                    }
                }
            }
        }
        let m = mu(n.cost);
        history.push(m);
        // The paper's rule, plus a floor for exact data (μ at the rounding level of unit vectors).
        if converged || math::abs(prev_mu - m) <= options.tolerance * m || m < 1e-13 {
            converged = true;
            break;
        }
    }
    let cost = n.cost;
    // Covariance at the solution (undamped).
    let (_, sinv) = problem.solve(&n, 0.0, true, &mut steps)?;
    let dof = 2 * n_stars - unknowns;
    let s2 = cost / dof as f64;
    let np = problem.free.len();
    let mut sigma = Vec::with_capacity(np);
    let mut cov = Vec::with_capacity(np * np);
    let mut corr = Vec::with_capacity(np * np);
    for i in 0..np {
        sigma.push(math::sqrt(sinv[(i, i)] * s2));
    }
    for i in 0..np {
        for j in 0..np {
            cov.push(sinv[(i, j)] * s2);
            corr.push(sinv[(i, j)] / math::sqrt(sinv[(i, i)] * sinv[(j, j)]));
        }
    }
    // Attitude covariance per frame: V⁻¹ + V⁻¹ Wᵀ S⁻¹ W V⁻¹.
    let mut att_sigma = Vec::with_capacity(att.len());
    for (f, a) in att.iter().enumerate() {
        let vi = n.v[f].try_inverse().ok_or(Error::Degenerate(
            "frame attitude is not determined by its stars",
        ))?;
        let wv = n.w[f] * vi;
        let p = (vi + wv.transpose() * sinv * wv) * s2;
        let t = a.to_rotation_vector();
        let pr = t * p * t.transpose();
        att_sigma.push(Vec3::new(
            math::sqrt(pr[(0, 0)]) * crate::ARCSEC_PER_RAD,
            math::sqrt(pr[(1, 1)]) * crate::ARCSEC_PER_RAD,
            math::sqrt(pr[(2, 2)]) * crate::ARCSEC_PER_RAD,
        ));
    }
    if cam.square_pixels {
        cam.params[Param::Fy.index()] = cam.params[Param::F.index()];
    }
    Ok(CalibResult {
        camera: cam,
        free: problem.free.clone(),
        sigma,
        correlation: corr,
        covariance: cov,
        attitudes: att.iter().map(AttState::quaternion).collect(),
        attitude_sigma_arcsec: att_sigma,
        sigma0_eq18: mu(cost),
        sigma0: math::sqrt(s2),
        dof,
        iterations,
        converged,
        history,
    })
}

/// A calibration with the accuracy of the nominal camera ("before", attitudes fitted with every
/// camera parameter held) and of the calibrated one ("after"), on the same frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// Best attitudes with the nominal camera.
    pub before_attitudes: Vec<Quaternion>,
    /// Metrics of the nominal camera.
    pub before: Metrics,
    /// The calibration.
    pub result: CalibResult,
    /// Metrics of the calibrated camera.
    pub after: Metrics,
}

/// [`calibrate`] plus before/after [`metrics`] against the observed pixels.
pub fn calibrate_report(
    nominal: &Camera,
    frames: &[Frame],
    options: &CalibOptions,
) -> Result<Report, Error> {
    report_from(nominal, frames, calibrate(nominal, frames, options)?)
}

/// The report of a calibration `result` already made on `frames` (e.g. by
/// [`calibrate_robust`] on its accepted stars): the nominal camera's metrics with its best
/// attitudes, and the result's.
pub fn report_from(
    nominal: &Camera,
    frames: &[Frame],
    result: CalibResult,
) -> Result<Report, Error> {
    let before_fit = calibrate(nominal, frames, &CalibOptions::attitude_only())?;
    let before = metrics(nominal, frames, &before_fit.attitudes, None)?;
    let after = metrics(&result.camera, frames, &result.attitudes, None)?;
    Ok(Report {
        before_attitudes: before_fit.attitudes,
        before,
        result,
        after,
    })
}

/// Largest plausible centroid noise of any star tracker, pixels per axis: a calibration whose
/// residuals are larger (without a `noise_px` to compare with) does not fit its frames.
pub const PLAUSIBLE_NOISE_PX: f64 = 3.0;

/// How many times the camera file's `noise_px` the fit's residual RMS per axis may be before
/// the fit is reported as not fitting its frames.
pub const NOISE_FACTOR_WARNING: f64 = 5.0;

/// Warnings about a calibration `r` with the metrics `after` of its camera that may read well
/// but is not (`noise_px`: the camera file's
/// centroid noise, if it gives one): it did not converge; its camera cannot image some of its
/// own stars; its residual RMS per axis is more than [`NOISE_FACTOR_WARNING`] times `noise_px`
/// (or above [`PLAUSIBLE_NOISE_PX`] without one). Each says what to try.
pub fn fit_warnings(
    r: &CalibResult,
    after: &Metrics,
    noise_px: Option<f64>,
) -> Vec<alloc::string::String> {
    use alloc::format;
    let mut out = Vec::new();
    if !r.converged {
        out.push(format!(
            "the calibration did not converge in {} iterations: its parameters are not a minimum",
            r.iterations
        ));
    }
    let a = after;
    if a.n_unimaged > 0 {
        out.push(format!(
            "the calibrated camera cannot image {} of {} stars (its distortion folds inside the field): the model does not fit these frames; starcal diagnose tells which effect is missing (non-square pixels: give fy_px)",
            a.n_unimaged,
            a.n_unimaged + a.n_stars
        ));
    }
    let per_axis = a.rms_px / math::sqrt(2.0);
    match noise_px {
        Some(s) if s > 0.0 && per_axis > NOISE_FACTOR_WARNING * s => out.push(format!(
            "the residual RMS, {per_axis:.4} px per axis, is {:.0} times the camera file's noise_px ({s} px): the model does not fit these frames; starcal diagnose tells which effect is missing",
            per_axis / s
        )),
        None if per_axis > PLAUSIBLE_NOISE_PX => out.push(format!(
            "the residual RMS, {per_axis:.4} px per axis, is above any plausible centroid noise ({PLAUSIBLE_NOISE_PX} px): the model does not fit these frames; starcal diagnose tells which effect is missing"
        )),
        _ => {}
    }
    out
}

#[cfg(test)]
mod tests;
