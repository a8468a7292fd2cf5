//! On-orbit EKF of seed 000 sec. 4.2 (eq. 20-29): estimates the angle-model coefficients
//! `a1..a7` of [`Model::AngleThermal`](crate::Model) from the equality of interstar angles.
//!
//! # Model
//!
//! ```text
//! state      x = (a1, ..., a7)                 (seed 000 writes ξ = Δa, the error of the estimate;
//!                                               an EKF on x with its estimate re-centred is the same filter)
//! transition x(k+1) = x(k) + w,  F = I, E[w wᵀ] = Q^w                        (eq. 21, 24, 27)
//! measurement for each star pair i < j of a frame:
//!            z_ij = V_iᵀ V_j  (catalog),   h_ij(x) = W_i(x)ᵀ W_j(x)   (camera)  (eq. 20, 23)
//! ```
//!
//! with `W` of eq. 13 (corrected, see [`crate::camera::angle`]). Writing `cos φ_ij` for the cosine
//! of the angle between the two image points' azimuths,
//! `W_iᵀ W_j = cos φ_ij sin α_i sin α_j + cos α_i cos α_j`, and
//!
//! ```text
//! ∂h_ij/∂a = (cos φ_ij cos α_i sin α_j - sin α_i cos α_j) ∂α_i/∂a
//!          + (cos φ_ij sin α_i cos α_j - cos α_i sin α_j) ∂α_j/∂a,   ∂α/∂a = (β³, β², β, t³, t², t, 1)
//! ```
//!
//! which is eq. 29 (re-derived here and checked against finite differences in the tests).
//!
//! The measurement noise is diagonal: a pair of stars of angular centroid noise `σ` (rad, each
//! star, each axis) separated by `θ_ij` has `var(h_ij) ≈ 2 σ² sin² θ_ij` (+ a floor). Pairs
//! sharing a star are correlated in truth; the paper neglects it. starcal keeps `R` diagonal but,
//! by default, inflates it by `M / (2n - 3)` for frames of `n > 3` stars
//! ([`EkfConfig::inflate_dense`]), so a dense frame carries the information of its `2n - 3`
//! independent angles and the filter stays consistent (NEES near 7).
//!
//! # Update
//!
//! All pairs of a frame are linearised at the predicted state. Two algebraically equivalent forms
//! ([`UpdateForm`]):
//! - [`UpdateForm::SequentialJoseph`]: one scalar update per pair, innovations corrected for the
//!   state change of the previous pairs (`ν_k = z_k - h_k(x̄) - H_k (x - x̄)`), covariance in
//!   Joseph form `P = (I - K H) P (I - K H)ᵀ + K R Kᵀ`;
//! - [`UpdateForm::Information`]: `P⁺⁻¹ = P̄⁻¹ + Σ Hᵀ R⁻¹ H`, `x⁺ = x̄ + P⁺ Σ Hᵀ R⁻¹ ν`.
//!   In one frame (one temperature `t`) `∂α/∂a = (β³, β², β, t³, t², t, 1)` has the same last
//!   four entries for every star, so every row is `H = E q` with a 4-vector
//!   `q = g_i B_i + g_j B_j`, `B = (β³, β², β, 1)`, and a fixed sparse 7x4 map `E`: the pairs add
//!   to 4x4 sums (`Σ q qᵀ / r`) and `S = r + qᵀ (Eᵀ P̄ E) q` costs a 4-dot with per-star
//!   `P₄ B`. The pass over the pairs is elementwise per row (vectorised) and then summed in
//!   pair order; the information matrix is kept beside its Cholesky factor.
//!
//! Both work in coordinates scaled by the initial standard deviations, because the
//! coefficients span twelve orders of magnitude (`a3 ≈ 1`, `a4 ≈ 1e-12 rad/°C³`).
//!
//! **Gating.** A pair whose normalised innovation squared `ν² / S` exceeds [`EkfConfig::gate`] is
//! not used (a misidentified star); `S` is the predicted one in the information form and the
//! current one (after the frame's earlier pairs) in the sequential form. The frame's NIS over the
//! accepted pairs is returned for consistency checks (its mean is the number of pairs).
//!
//! The sequential form writes the Joseph update expanded into rank-one terms,
//! `P - K (P Hᵀ)ᵀ - (P Hᵀ) Kᵀ + S K Kᵀ`, which is the Joseph form term for term (valid for any gain)
//! at `O(n²)` instead of two `n³` products; `P` is symmetrised after each frame.
//!
//! # Initial values (Fig. 4)
//!
//! The flow chart of Fig. 4 is not reproduced in the text; starcal starts, as an EKF on `ξ = Δa`
//! does, from `ξ(0) = 0`, i.e. `x(0)` = the nominal coefficients (the ground calibration), with
//! `P(0) = diag(σ_k²)` the expected size of their on-orbit change ([`EkfConfig::p0_sigma`]).
//!
//! # Memory
//!
//! `Ekf<N>` holds only static nalgebra matrices and per-star scratch arrays of length `N`, the
//! compile-time number of stars of one update (a frame of more is updated in interleaved groups,
//! see [`Ekf::update`]): no heap, `no_std`, and the same input gives
//! bit-identical output (all arithmetic is deterministic, transcendental functions from `libm`).

mod batch;

pub use batch::{FrameError, FrameEstimate, FrameSpan};

use crate::camera::angle;
use crate::{math, Camera, Error, Param, Vec2, Vec3};
use nalgebra::{SMatrix, SVector};

/// Number of states (`a1..a7`).
pub const NX: usize = 7;
type Mx = SMatrix<f64, NX, NX>;
type Vx = SVector<f64, NX>;

/// Covariance update form (both give the same filter; see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum UpdateForm {
    /// Scalar sequential updates with the Joseph-form covariance.
    #[default]
    SequentialJoseph,
    /// Information form, one 7x7 Cholesky per frame.
    Information,
}

/// Filter settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfConfig {
    /// Initial standard deviation of each coefficient (also the internal scaling).
    pub p0_sigma: [f64; NX],
    /// Process noise standard deviation per frame for each coefficient (`Q^w = diag(σ²)`).
    pub q_sigma: [f64; NX],
    /// Centroid noise of one star, radians (each axis).
    pub centroid_sigma_rad: f64,
    /// Gate on the normalised innovation squared of one pair (e.g. 16 = 4 sigma).
    pub gate: f64,
    /// Covariance update form.
    pub form: UpdateForm,
    /// Inflate each pair's variance by `M / (2n - 3)` for a frame of `n` stars and `M = n(n-1)/2`
    /// pairs: the pairs share stars, and only `2n - 3` interstar angles of a frame are independent.
    /// With the paper's plain diagonal `R` (false) a dense frame is counted as `M / (2n - 3)`
    /// times more informative than it is (NEES 19 instead of 7 with 10 stars); for 3 stars the
    /// factor is 1.
    pub inflate_dense: bool,
    /// Screen each frame of four or more stars for wrong identifications before the update
    /// ([`crate::attitude::screen`] on the pairs' innovations normalised by the measurement
    /// noise): a star whose median pair is more than `max(√gate, 5 × the frame's median)` off is
    /// left out with all its pairs. The per-pair gate alone lets a wrong star through while the
    /// covariance is large and then spends the pairs it shares with good stars.
    pub screen_stars: bool,
    /// Divergence threshold on the running mean NIS per pair ([`Health`]); 0 disables.
    pub divergence_nis: f64,
    /// Frames in a row with more than half of the pairs gated that count as divergence (the
    /// filter has locked itself out); 0 disables.
    pub divergence_locked_frames: usize,
    /// On divergence, reset the covariance to `diag(p0_sigma²)` (keeping the estimate) so the
    /// filter can re-acquire. Off by default: on data the angle model cannot represent exactly
    /// (the ray-traced lens without noise) the NIS is high without the filter having diverged,
    /// and resetting trades the attitude accuracy against the interstar fit.
    pub auto_reset: bool,
    /// Each reset sets the standard deviations to `p0_sigma × reset_inflation^k` at the `k`-th
    /// reset, so a filter started overconfident escalates until it covers its real error.
    pub reset_inflation: f64,
}

impl Default for EkfConfig {
    fn default() -> Self {
        Self {
            p0_sigma: [5e-2, 1e-2, 1e-3, 1e-12, 1e-9, 1e-6, 1e-4],
            q_sigma: [0.0; NX],
            centroid_sigma_rad: 1e-5,
            gate: 25.0,
            form: UpdateForm::SequentialJoseph,
            inflate_dense: true,
            screen_stars: true,
            divergence_nis: 4.0,
            divergence_locked_frames: 10,
            auto_reset: false,
            reset_inflation: 10.0,
        }
    }
}

/// A star of a frame: observed pixel and catalog unit vector.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EkfStar {
    /// Observed pixel.
    pub px: Vec2,
    /// Catalog unit vector.
    pub inertial: Vec3,
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateReport {
    /// Star pairs used.
    pub pairs_used: usize,
    /// Pairs rejected by the gate.
    pub pairs_rejected: usize,
    /// Sum of `ν² / S` over the used pairs (χ² with `pairs_used` degrees of freedom).
    pub nis: f64,
    /// RMS of the interstar-angle error before the update, rad (to first order,
    /// `(V_iᵀV_j - W_iᵀW_j) / sin θ_ij`).
    pub rms_before: f64,
    /// Stars left out as wrong identifications by the screening.
    pub stars_rejected: usize,
    /// Bit `i` set: star `i` (of the first 64) was left out.
    pub rejected_mask: u64,
    /// The health check found the filter diverging at this frame.
    pub diverged: bool,
    /// The covariance was reset (see [`EkfConfig::auto_reset`]).
    pub reset: bool,
}

/// Filter health: the exponentially weighted mean of the frames' NIS per used pair (weight
/// [`HEALTH_WEIGHT`], a memory of about 20 frames) and the run of frames that gated more than
/// half of their pairs. A consistent filter keeps the mean near 1 (each pair's NIS is `χ²(1)`);
/// a filter whose covariance has collapsed below its real error sees it grow, and one that
/// gates everything has lost lock. Either is a divergence ([`EkfConfig::divergence_nis`],
/// [`EkfConfig::divergence_locked_frames`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Health {
    /// Running mean NIS per pair.
    pub nis_mean: f64,
    /// Frames in a row with most pairs gated.
    pub locked_frames: usize,
    /// Divergences detected so far.
    pub divergences: usize,
    /// Covariance resets so far.
    pub resets: usize,
}

/// Weight of the newest frame in [`Health::nis_mean`].
pub const HEALTH_WEIGHT: f64 = 0.05;

/// The state of an [`Ekf`] that its updates change ([`Ekf::state`], [`Ekf::restore`]). The
/// matrices are the filter's internal ones, scaled by `p0_sigma` (rows of `[row][column]`):
/// the covariance of the sequential form, the information factor and matrix of the
/// information form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfState {
    /// Estimate `a1..a7`.
    pub x: [f64; NX],
    /// Scaled covariance.
    pub p: [[f64; NX]; NX],
    /// Lower Cholesky factor of the scaled information matrix.
    pub l_info: [[f64; NX]; NX],
    /// Scaled information matrix.
    pub y_info: [[f64; NX]; NX],
    /// Frames processed.
    pub frames: usize,
    /// Health statistics.
    pub health: Health,
}

/// The EKF of seed 000 with at most `N` stars per frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Ekf<const N: usize> {
    /// Current estimate `a1..a7`.
    pub x: [f64; NX],
    /// Covariance (scaled): the state of the sequential form, by rows (`p[a][b] = P_ab`), as
    /// its pass works on it, so that an update copies it in and out whole.
    p: [[f64; NX]; NX],
    /// Lower Cholesky factor of the information matrix `P⁻¹` (scaled): the state of the
    /// information form, which so needs no inverse per frame.
    l_info: Mx,
    /// The information matrix itself, `L Lᵀ`, kept beside its factor so that a frame adds its
    /// information without forming the product.
    y_info: Mx,
    scale: Vx,
    inv_scale: Vx,
    config: EkfConfig,
    /// Frames processed.
    pub frames: usize,
    /// Health of the filter.
    pub health: Health,
}

/// `camera` with the angle model's coefficients `a1..a7` set to `a` (an estimate of the
/// filter, [`Ekf::camera`], or one written by [`Ekf::filter_inplace`]).
pub fn angle_camera(camera: &Camera, a: &[f64; NX]) -> Camera {
    let mut c = *camera;
    for (k, p) in Param::ANGLE.iter().enumerate() {
        c.set(*p, a[k]);
    }
    c
}

/// The rows of `m` (`[i][j] = m_ij`).
fn rows(m: &Mx) -> [[f64; NX]; NX] {
    core::array::from_fn(|i| core::array::from_fn(|j| m[(i, j)]))
}

/// The matrix of rows `m` ([`rows`]' inverse).
fn matrix(m: &[[f64; NX]; NX]) -> Mx {
    Mx::from_fn(|i, j| m[i][j])
}

/// Most frames a restored filter may have counted (`2^53`: any real count; a wrapped or negative
/// one is far above).
pub const MAX_FRAMES: usize = 1 << 53;

/// Per-star quantities at the linearisation point.
#[derive(Clone, Copy, Default)]
struct StarLin {
    u: Vec2,
    basis: [f64; NX],
    sin_a: f64,
    cos_a: f64,
    inertial: Vec3,
}

impl<const N: usize> Ekf<N> {
    /// A filter started at `x0` with covariance `diag(config.p0_sigma²)`.
    pub fn new(x0: [f64; NX], config: EkfConfig) -> Result<Self, Error> {
        if N < 2 {
            return Err(Error::InvalidParameter {
                name: "N",
                reason: "an EKF frame needs at least 2 stars",
            });
        }
        let mut scale = Vx::zeros();
        for k in 0..NX {
            let s = config.p0_sigma[k];
            if !(s > 0.0 && s.is_finite() && x0[k].is_finite() && config.q_sigma[k] >= 0.0) {
                return Err(Error::InvalidParameter {
                    name: "p0_sigma",
                    reason:
                        "initial sigmas must be positive and finite, process sigmas non-negative",
                });
            }
            scale[k] = s;
        }
        if !(config.centroid_sigma_rad > 0.0
            && config.centroid_sigma_rad.is_finite()
            && config.gate > 0.0
            && config.gate.is_finite()
            && config.q_sigma.iter().all(|q| q.is_finite()))
        {
            return Err(Error::InvalidParameter {
                name: "centroid_sigma_rad",
                reason:
                    "measurement noise and gate must be positive and finite, process sigmas finite",
            });
        }
        Ok(Self {
            x: x0,
            p: rows(&Mx::identity()),
            l_info: Mx::identity(),
            y_info: Mx::identity(),
            inv_scale: scale.map(|s| 1.0 / s),
            scale,
            config,
            frames: 0,
            health: Health {
                nis_mean: 1.0,
                ..Health::default()
            },
        })
    }

    /// Resets the covariance, keeping the estimate (the re-acquisition path after a
    /// divergence): standard deviations `p0_sigma × reset_inflation^k` at the `k`-th reset
    /// (`k` from 1), and restarts the health statistics.
    pub fn reset_covariance(&mut self) {
        self.health.resets += 1;
        let g = libm::pow(
            self.config.reset_inflation.max(1.0),
            self.health.resets.min(64) as f64,
        );
        self.p = rows(&(Mx::identity() * (g * g)));
        self.l_info = Mx::identity() * (1.0 / g);
        self.y_info = Mx::identity() * (1.0 / (g * g));
        self.health.nis_mean = 1.0;
        self.health.locked_frames = 0;
    }

    /// Scaled covariance by rows, whichever form holds the state.
    fn p_scaled(&self) -> [[f64; NX]; NX] {
        match self.config.form {
            UpdateForm::SequentialJoseph => self.p,
            UpdateForm::Information => rows(&info_to_cov(&self.l_info)),
        }
    }

    /// Covariance of the estimate (unscaled).
    pub fn covariance(&self) -> [[f64; NX]; NX] {
        self.unscaled_covariance(&self.p_scaled())
    }

    /// 1-sigma of each coefficient.
    pub fn sigma(&self) -> [f64; NX] {
        self.sigma_of(&self.p_scaled())
    }

    /// The covariance of scaled covariance `p`, unscaled.
    fn unscaled_covariance(&self, p: &[[f64; NX]; NX]) -> [[f64; NX]; NX] {
        let mut c = [[0.0; NX]; NX];
        for i in 0..NX {
            for j in 0..NX {
                c[i][j] = p[i][j] * self.scale[i] * self.scale[j];
            }
        }
        c
    }

    /// The 1-sigma of scaled covariance `p`, unscaled.
    fn sigma_of(&self, p: &[[f64; NX]; NX]) -> [f64; NX] {
        core::array::from_fn(|i| math::sqrt(p[i][i].max(0.0)) * self.scale[i])
    }

    /// The filter's settings.
    pub fn config(&self) -> &EkfConfig {
        &self.config
    }

    /// What the updates have changed: with [`Ekf::restore`] on a filter made with the same
    /// settings, the filter continues bit for bit as the original would (saving a filter,
    /// pickling it in Python).
    pub fn state(&self) -> EkfState {
        EkfState {
            x: self.x,
            p: self.p,
            l_info: rows(&self.l_info),
            y_info: rows(&self.y_info),
            frames: self.frames,
            health: self.health,
        }
    }

    /// Puts back a [`Ekf::state`].
    ///
    /// # Errors
    /// [`Error::NonFinite`] if any number of `state` is NaN or infinite (the filter is left
    /// unchanged).
    pub fn restore(&mut self, state: &EkfState) -> Result<(), Error> {
        let finite = |m: &[[f64; NX]; NX]| m.iter().flatten().all(|v| v.is_finite());
        if !(state.x.iter().all(|v| v.is_finite())
            && finite(&state.p)
            && finite(&state.l_info)
            && finite(&state.y_info)
            && state.health.nis_mean.is_finite())
        {
            return Err(Error::NonFinite("EKF state"));
        }
        // the form's state must be a covariance (information) matrix: symmetric, positive
        // definite; the information factor lower triangular with a positive diagonal
        let spd = |m: &Mx| {
            let symmetric = (0..NX).all(|i| {
                (0..i).all(|j| {
                    let (a, b) = (m[(i, j)], m[(j, i)]);
                    math::abs(a - b) <= 1e-9 * (math::abs(a) + math::abs(b)) + 1e-300
                })
            });
            symmetric && m.cholesky().is_some()
        };
        let ok = match self.config.form {
            UpdateForm::SequentialJoseph => spd(&matrix(&state.p)),
            UpdateForm::Information => {
                let l = matrix(&state.l_info);
                spd(&matrix(&state.y_info))
                    && (0..NX).all(|i| l[(i, i)] > 0.0 && (i + 1..NX).all(|j| l[(i, j)] == 0.0))
            }
        };
        if !ok {
            return Err(Error::NotPositiveDefinite("restored EKF covariance"));
        }
        if state.frames > MAX_FRAMES {
            return Err(Error::InvalidParameter {
                name: "frames",
                reason: "not a count of frames (wrapped or negative)",
            });
        }
        self.x = state.x;
        self.p = state.p;
        self.l_info = matrix(&state.l_info);
        self.y_info = matrix(&state.y_info);
        self.frames = state.frames;
        self.health = state.health;
        Ok(())
    }

    /// The camera with the current coefficients (other parameters from `camera`).
    pub fn camera(&self, camera: &Camera) -> Camera {
        angle_camera(camera, &self.x)
    }

    /// Time update (`F = I`, `P += Q^w`) and measurement update with one frame of at most `N`
    /// stars at temperature `temp_c`. `camera` supplies the principal point and focal length (its
    /// `a1..a7` are ignored). [`Ekf::update_many`] takes a frame of any number of stars.
    ///
    /// The steps, each its own function: `linearise` (each star at the current estimate),
    /// `predict` (the time update, into copies of the filter's matrices), `screened_pass` (one
    /// pass over the pairs, and a second without the stars the screen flags), the information
    /// form's solve (`InfoMap::solve`) and `commit` (the last checks, then the filter's state):
    /// nothing of the filter changes until the frame has passed every check. The steps are
    /// inlined into `update` and `info_pass` is not, as chosen by instruction count: a call at
    /// the other boundaries costs the update 5-50 % (the matrices then go through memory), and
    /// `info_pass` inlined costs the information form 8 % at 45 stars (`scripts/icount`).
    pub fn update(
        &mut self,
        camera: &Camera,
        stars: &[EkfStar],
        temp_c: f64,
    ) -> Result<UpdateReport, Error> {
        if stars.len() < 2 {
            return Err(Error::TooFewStars {
                needed: 2,
                got: stars.len(),
            });
        }
        if stars.len() > N {
            return Err(Error::InvalidParameter {
                name: "stars",
                reason: "more stars in the frame than the filter's compile-time N (update_many takes any number)",
            });
        }
        if !temp_c.is_finite() {
            return Err(Error::NonFinite("temperature"));
        }
        let lin = self.linearise(camera, stars, temp_c)?;
        let mut prior = self.predict()?;
        let n = stars.len();
        let x_bar = self.x_scaled();
        let mut sig2 = self.config.centroid_sigma_rad * self.config.centroid_sigma_rad;
        if self.config.inflate_dense && n > 3 {
            sig2 *= (n * (n - 1) / 2) as f64 / (2 * n - 3) as f64;
        }
        let mut rep = UpdateReport::default();
        // the sequential form's pass restarts at `pm_bar` after a screen (the information
        // form's pass does not read it)
        let (pm_bar, map) = match &prior {
            Prior::Covariance(p) => (*p, None),
            Prior::Information { l, .. } => {
                ([[0.0; NX]; NX], Some(InfoMap::new(l, &self.scale, temp_c)))
            }
        };
        // the information form's pass works on per-star arrays (see `info_pass`)
        let soa = map.as_ref().map(|m| StarSoa::new(&lin, n, &m.p4));
        let frame = Frame {
            lin: &lin,
            n,
            sig2,
            soa: soa.as_ref(),
            x_bar,
        };
        let (mut x, mut pm) = (x_bar, pm_bar);
        let ps = self.screened_pass(&frame, &pm_bar, &mut x, &mut pm, &mut rep);
        rep.pairs_used = ps.pairs_used;
        rep.pairs_rejected = ps.pairs_rejected;
        rep.nis = ps.nis;
        rep.rms_before = math::sqrt(ps.sum_e2 / (n * (n - 1) / 2) as f64);
        match (&mut prior, &map) {
            (Prior::Covariance(p), _) => *p = pm,
            (Prior::Information { l, y }, Some(map)) if rep.pairs_used > 0 => {
                x = map.solve(&ps, l, y, &x_bar)?;
            }
            (Prior::Information { .. }, _) => {}
        }
        self.commit(&x, &prior, rep)
    }

    /// The pass over the frame's pairs ([`Ekf::pass`]), screened for wrong identifications on
    /// the predicted innovations only when some pair is beyond the gate (with every pair within
    /// it no star can be flagged, and the common case costs one pass); then the pass is redone
    /// without the flagged stars, which `rep` names. The sequential form's state ends in `x`,
    /// `pm`, which start at the prediction `frame.x_bar`, `pm_bar` (and restart there for the
    /// second pass). One call site of `pass`, in a loop of at most two rounds, so that it is
    /// inlined.
    #[inline]
    fn screened_pass(
        &self,
        frame: &Frame<'_, N>,
        pm_bar: &[[f64; NX]; NX],
        x: &mut Vx,
        pm: &mut [[f64; NX]; NX],
        rep: &mut UpdateReport,
    ) -> Pass {
        let mut wrong = [false; N];
        let mut screened = false;
        loop {
            let ps = self.pass(frame, &wrong, x, pm);
            if screened || !(self.config.screen_stars && frame.n >= 4 && ps.beyond) {
                break ps;
            }
            screened = true;
            // squared normalised innovations (the median commutes with the square, so the
            // screen runs on squares: floor = gate, factor squared); NaN pairs go to the screen
            let err = |i: usize, j: usize| {
                let p = pair_pred(&frame.lin[i], &frame.lin[j], frame.sig2);
                p.nu * p.nu / p.r
            };
            let mut scratch = [0.0; N];
            let mut scores = [0.0; N];
            rep.stars_rejected = crate::attitude::screen::screen(
                frame.n,
                err,
                self.config.gate,
                crate::attitude::SCREEN_FACTOR * crate::attitude::SCREEN_FACTOR,
                &mut scratch,
                &mut scores,
                &mut wrong,
            );
            for (i, w) in wrong.iter().enumerate().take(frame.n.min(64)) {
                if *w {
                    rep.rejected_mask |= 1 << i;
                }
            }
            if rep.stars_rejected == 0 {
                break ps;
            }
            (*x, *pm) = (frame.x_bar, *pm_bar);
        }
    }

    /// The last checks of an update and then the filter's new state (`x` scaled, the
    /// prediction's matrices as the pass left them), its frame count and health.
    #[inline]
    fn commit(
        &mut self,
        x: &Vx,
        prior: &Prior,
        mut rep: UpdateReport,
    ) -> Result<UpdateReport, Error> {
        let x_new: [f64; NX] = core::array::from_fn(|k| x[k] * self.scale[k]);
        if !x_new.iter().all(|v| v.is_finite()) {
            return Err(Error::NonFinite("EKF state"));
        }
        // every check passed: the frame is committed
        self.x = x_new;
        match prior {
            Prior::Covariance(p) => self.p = *p,
            Prior::Information { l, y } => {
                self.l_info = *l;
                self.y_info = *y;
            }
        }
        self.frames += 1;
        self.check_health(&mut rep);
        Ok(rep)
    }

    /// One pass over the pairs of a frame, leaving out the pairs of `wrong` stars: the
    /// sequential form's scalar updates of the state (in `x`, `pm`, which start at the
    /// prediction), or the information form's sums ([`info_pass`]), with the counts and the
    /// interstar error.
    #[inline]
    fn pass(
        &self,
        frame: &Frame<'_, N>,
        wrong: &[bool; N],
        x: &mut Vx,
        pm: &mut [[f64; NX]; NX],
    ) -> Pass {
        let (lin, n, sig2, x_bar) = (frame.lin, frame.n, frame.sig2, &frame.x_bar);
        if let Some(soa) = frame.soa {
            return info_pass(soa, n, wrong, sig2, self.config.gate);
        }
        let mut ps = Pass::default();
        for i in 0..n {
            for j in i + 1..n {
                if wrong[i] || wrong[j] {
                    ps.pairs_rejected += 1;
                    continue;
                }
                let (li, lj) = (&lin[i], &lin[j]);
                let PairPred {
                    cphi,
                    nu: nu0,
                    sin2,
                    r,
                } = pair_pred(li, lj, sig2);
                // beyond the gate on the predicted noise alone: the frame is screened
                ps.beyond |= nu0 * nu0 > self.config.gate * r;
                let gi = cphi * li.cos_a * lj.sin_a - li.sin_a * lj.cos_a;
                let gj = cphi * li.sin_a * lj.cos_a - li.cos_a * lj.sin_a;
                // interstar-angle error, linearised: Δθ = -Δcos θ / sin θ (no acos in the loop)
                ps.sum_e2 += nu0 * nu0 / sin2.max(1e-30);
                // the sequential form (the information form has its own pass, `info_pass`)
                let hrow: [f64; NX] =
                    core::array::from_fn(|k| (gi * li.basis[k] + gj * lj.basis[k]) * self.scale[k]);
                let mut nu = nu0;
                let mut pht = [0.0; NX];
                for a in 0..NX {
                    nu -= hrow[a] * (x[a] - x_bar[a]);
                    // row a of the symmetric P from its upper triangle (the pass updates only
                    // that, and mirrors it once at its end), the terms in the order of the row
                    let mut acc = 0.0;
                    for b in 0..a {
                        acc += pm[b][a] * hrow[b];
                    }
                    for b in a..NX {
                        acc += pm[a][b] * hrow[b];
                    }
                    pht[a] = acc;
                }
                let mut s = r;
                for a in 0..NX {
                    s += hrow[a] * pht[a];
                }
                // gate on this pair's NIS against the current covariance
                if nu * nu > self.config.gate * s {
                    ps.pairs_rejected += 1;
                    continue;
                }
                let inv_s = 1.0 / s;
                ps.pairs_used += 1;
                ps.nis += nu * nu * inv_s;
                let k: [f64; NX] = core::array::from_fn(|a| pht[a] * inv_s);
                for a in 0..NX {
                    x[a] += k[a] * nu;
                }
                // Joseph form expanded to O(n²), on the upper triangle, mirrored at the pass's
                // end so that P stays exactly symmetric (two entries at a time):
                // (I - K H) P (I - K H)ᵀ + K R Kᵀ = P - K (P Hᵀ)ᵀ - (P Hᵀ) Kᵀ + S K Kᵀ
                for a in 0..NX {
                    let (ka, pa, ska) = (k[a], pht[a], s * k[a]);
                    let term = |b: usize| -ka * pht[b] - pa * k[b] + ska * k[b];
                    let row = &mut pm[a];
                    let mut b = a;
                    while b + 1 < NX {
                        row[b] += term(b);
                        row[b + 1] += term(b + 1);
                        b += 2;
                    }
                    if b < NX {
                        row[b] += term(b);
                    }
                }
            }
        }
        for a in 1..NX {
            for b in 0..a {
                pm[a][b] = pm[b][a];
            }
        }
        ps
    }

    /// The linearisation point of each star of a frame: its azimuth, `sin α, cos α` of the
    /// predicted angle model at its emergent angle, the model's basis there and its unit catalog
    /// vector (entries past the frame's stars are zero). Fails on a star that is not finite, off
    /// the detector by more than its size, or on the optical axis.
    #[allow(
        clippy::inline_always,
        reason = "a step of Ekf::update, kept in it (see its doc)"
    )]
    #[inline(always)]
    fn linearise(
        &self,
        camera: &Camera,
        stars: &[EkfStar],
        temp_c: f64,
    ) -> Result<[StarLin; N], Error> {
        let (inv_fx, inv_fy) = (1.0 / camera.fx(), 1.0 / camera.fy());
        let c = camera.principal_point();
        let mut failed = None;
        let lin = core::array::from_fn(|k| {
            let Some(s) = stars.get(k).filter(|_| failed.is_none()) else {
                return StarLin::default();
            };
            match self.star_lin(s, camera, c, inv_fx, inv_fy, temp_c) {
                Ok(l) => l,
                Err(e) => {
                    failed = Some(e);
                    StarLin::default()
                }
            }
        });
        failed.map_or(Ok(lin), Err)
    }

    /// One star's linearisation point ([`Ekf::linearise`]).
    #[allow(
        clippy::inline_always,
        reason = "a step of Ekf::update, once per star (see its doc)"
    )]
    #[inline(always)]
    fn star_lin(
        &self,
        s: &EkfStar,
        camera: &Camera,
        c: Vec2,
        inv_fx: f64,
        inv_fy: f64,
        temp_c: f64,
    ) -> Result<StarLin, Error> {
        if !(s.px.x.is_finite() && s.px.y.is_finite() && s.inertial.iter().all(|v| v.is_finite())) {
            return Err(Error::NonFinite("EKF star"));
        }
        // a centroid far off the detector is not a measurement (a unit or sign error)
        if !(s.px.x > -camera.width
            && s.px.x < 2.0 * camera.width
            && s.px.y > -camera.height
            && s.px.y < 2.0 * camera.height)
        {
            return Err(Error::InvalidParameter {
                name: "EKF star",
                reason: "a pixel more than a detector's size off the detector",
            });
        }
        let m = Vec2::new((s.px.x - c.x) * inv_fx, (s.px.y - c.y) * inv_fy);
        let rho = m.norm();
        if rho < 1e-12 {
            return Err(Error::Degenerate(
                "a star on the optical axis has no azimuth",
            ));
        }
        let beta = math::atan(rho);
        let a = angle::alpha(&self.x, beta, temp_c);
        let (sa, ca) = math::sin_cos(a);
        let n2 = s.inertial.dot(&s.inertial);
        Ok(StarLin {
            u: m * (1.0 / rho),
            basis: angle::basis(beta, temp_c),
            sin_a: sa,
            cos_a: ca,
            inertial: if math::abs(n2 - 1.0) < 1e-12 {
                s.inertial
            } else {
                s.inertial / math::sqrt(n2)
            },
        })
    }

    /// The time update (`F = I`): `P̄ = P + Q` of the filter's form, on copies of the filter's
    /// matrices of that form only (the information form through its covariance:
    /// `Ȳ = (Y⁻¹ + Q)⁻¹` and its factor).
    #[allow(
        clippy::inline_always,
        reason = "a step of Ekf::update, kept in it (see its doc)"
    )]
    #[inline(always)]
    fn predict(&self) -> Result<Prior, Error> {
        let has_q = self.config.q_sigma.iter().any(|q| *q > 0.0);
        match self.config.form {
            UpdateForm::SequentialJoseph => {
                let mut p = self.p;
                if has_q {
                    for (k, row) in p.iter_mut().enumerate() {
                        row[k] += self.q_var(k);
                    }
                }
                Ok(Prior::Covariance(p))
            }
            UpdateForm::Information if has_q => {
                let mut p = info_to_cov(&self.l_info);
                for k in 0..NX {
                    p[(k, k)] += self.q_var(k);
                }
                let y = p
                    .cholesky()
                    .ok_or(Error::NotPositiveDefinite("EKF covariance"))?
                    .inverse();
                let l = y
                    .cholesky()
                    .ok_or(Error::NotPositiveDefinite("EKF information matrix"))?
                    .l();
                Ok(Prior::Information { l, y })
            }
            // no process noise: nothing to add
            UpdateForm::Information => Ok(Prior::Information {
                l: self.l_info,
                y: self.y_info,
            }),
        }
    }

    /// The process noise variance of coefficient `k` per frame, scaled.
    #[inline]
    fn q_var(&self, k: usize) -> f64 {
        let q = self.config.q_sigma[k] / self.scale[k];
        q * q
    }

    /// [`Ekf::update`] with a frame of any number of stars, with no heap: up to `N` stars in one update of
    /// all their pairs; more are dealt into `⌈n/N⌉` interleaved groups (star `s` to group
    /// `s mod k`, so each group spans the field like the frame) updated one after the other,
    /// each with its own screen and gate and the pairs within it, after one time update. The
    /// groups' pairs carry `k(2n/k - 3) = 2n - 3k` of the frame's `2n - 3` independent interstar
    /// angles: what is lost is the `3(k - 1)` angles that tie the groups' orientations together,
    /// which do not constrain the radial law `a1..a7` (a 90-star frame in a `N = 32` filter: 6
    /// of 177). Counts in the report are summed over the groups; the first 64 stars' rejection
    /// bits and `rms_before` are those of the whole frame; the health check runs once, on them.
    pub fn update_many(
        &mut self,
        camera: &Camera,
        stars: &[EkfStar],
        temp_c: f64,
    ) -> Result<UpdateReport, Error> {
        if stars.len() > N && N >= 2 {
            return self.update_groups(camera, stars, temp_c);
        }
        self.update(camera, stars, temp_c)
    }

    /// [`Ekf::update_many`] of a frame of more than `N` stars, in interleaved groups; off the common
    /// path. The groups after the first skip the time update (no process noise), and the health
    /// check waits for the whole frame (divergence checks off for the groups).
    #[inline(never)]
    fn update_groups(
        &mut self,
        camera: &Camera,
        stars: &[EkfStar],
        temp_c: f64,
    ) -> Result<UpdateReport, Error> {
        let n = stars.len();
        let saved = self.state();
        let config = self.config;
        let k = n.div_ceil(N);
        let mut total = UpdateReport::default();
        let (mut sum_e2, mut pairs) = (0.0, 0usize);
        let mut block = [EkfStar::default(); N];
        self.config.divergence_nis = 0.0;
        self.config.divergence_locked_frames = 0;
        let mut first = true;
        for b in 0..k {
            let mut m = 0;
            for s in (b..n).step_by(k) {
                block[m] = stars[s];
                m += 1;
            }
            if m < 2 {
                continue;
            }
            if !first {
                self.config.q_sigma = [0.0; NX];
            }
            first = false;
            let r = match self.update(camera, &block[..m], temp_c) {
                Ok(r) => r,
                Err(e) => {
                    // a failed group must not leave the frame half applied
                    self.config = config;
                    self.restore(&saved)?;
                    return Err(e);
                }
            };
            total.pairs_used += r.pairs_used;
            total.pairs_rejected += r.pairs_rejected;
            total.nis += r.nis;
            total.stars_rejected += r.stars_rejected;
            for j in 0..m.min(64) {
                let orig = b + j * k;
                if r.rejected_mask & (1 << j) != 0 && orig < 64 {
                    total.rejected_mask |= 1 << orig;
                }
            }
            let mp = m * (m - 1) / 2;
            sum_e2 += r.rms_before * r.rms_before * mp as f64;
            pairs += mp;
        }
        self.config = config;
        total.rms_before = math::sqrt(sum_e2 / pairs.max(1) as f64);
        // one frame: one count and one health check, on the whole frame's report
        self.frames = saved.frames + 1;
        self.health = saved.health;
        self.check_health(&mut total);
        Ok(total)
    }

    fn check_health(&mut self, rep: &mut UpdateReport) {
        let h = &mut self.health;
        if rep.pairs_used > 0 {
            let m = rep.nis / rep.pairs_used as f64;
            h.nis_mean += HEALTH_WEIGHT * (m - h.nis_mean);
        }
        let total = rep.pairs_used + rep.pairs_rejected;
        if total > 0 && 2 * rep.pairs_rejected > total {
            h.locked_frames += 1;
        } else {
            h.locked_frames = 0;
        }
        let c = &self.config;
        rep.diverged = (c.divergence_nis > 0.0 && h.nis_mean > c.divergence_nis)
            || (c.divergence_locked_frames > 0 && h.locked_frames >= c.divergence_locked_frames);
        if rep.diverged {
            h.divergences += 1;
            if c.auto_reset {
                self.reset_covariance();
                rep.reset = true;
            }
        }
    }

    fn x_scaled(&self) -> Vx {
        Vx::from_fn(|k, _| self.x[k] * self.inv_scale[k])
    }
}

/// `k` of a frame's stars, bright and well spread over the detector, for a filter that should
/// not take them all (`--max-stars`): among the `3k` brightest (all when `mag` is `None`, in
/// input order), the brightest first, then repeatedly the one farthest from those chosen
/// (farthest-point sampling; ties to the brighter). Returns the chosen indices in input order.
#[cfg(feature = "alloc")]
pub fn spread_selection(px: &[Vec2], mag: Option<&[f64]>, k: usize) -> alloc::vec::Vec<usize> {
    use alloc::vec::Vec;
    let n = px.len();
    if k >= n {
        return (0..n).collect();
    }
    let mut order: Vec<usize> = (0..n).collect();
    if let Some(m) = mag {
        // stable: equal magnitudes keep the input order; unknown (NaN) last
        order.sort_by(|&a, &b| {
            let (x, y) = (m.get(a).copied(), m.get(b).copied());
            let key = |v: Option<f64>| v.filter(|v| v.is_finite()).unwrap_or(f64::INFINITY);
            key(x).total_cmp(&key(y))
        });
    }
    let pool: Vec<usize> = order.into_iter().take((3 * k).max(k).min(n)).collect();
    let mut chosen = Vec::with_capacity(k);
    let mut taken = alloc::vec![false; pool.len()];
    let mut d2 = alloc::vec![f64::INFINITY; pool.len()];
    let mut next = 0;
    while chosen.len() < k {
        taken[next] = true;
        chosen.push(pool[next]);
        let c = px[pool[next]];
        let mut best: Option<(f64, usize)> = None;
        for (j, &i) in pool.iter().enumerate() {
            if taken[j] {
                continue;
            }
            let d = (px[i] - c).norm_squared();
            if d < d2[j] {
                d2[j] = d;
            }
            if best.is_none_or(|(bd, _)| d2[j] > bd) {
                best = Some((d2[j], j));
            }
        }
        match best {
            Some((_, j)) => next = j,
            None => break,
        }
    }
    chosen.sort_unstable();
    chosen
}

/// The prediction of one update ([`Ekf::update`]), the matrices of the filter's form after the
/// time update, copies of the filter's own (which change only when the frame has passed every
/// check), then after the measurement update: the sequential form's scaled covariance as rows
/// (as its pass works on it), or the information form's factor and matrix. (Only the form's
/// own: copying the other form's matrices cost the 3-star update 8 % of its instructions.)
#[allow(
    clippy::large_enum_variant,
    reason = "a value on the stack of one update (the EKF has no heap); the smaller variant's spare bytes are never written"
)]
enum Prior {
    Covariance([[f64; NX]; NX]),
    Information { l: Mx, y: Mx },
}

/// A frame at its linearisation point, for the passes over its pairs ([`Ekf::update`]): the
/// stars, their number, the variance `σ²` of a pair's measurement (inflated for a dense frame),
/// the stars as arrays for the information form, and the predicted (scaled) estimate.
struct Frame<'a, const N: usize> {
    lin: &'a [StarLin; N],
    n: usize,
    sig2: f64,
    soa: Option<&'a StarSoa<N>>,
    x_bar: Vx,
}

/// The information form's map of a frame's four combinations onto the state. Within a frame
/// (one temperature t) the measurement depends on the state through four combinations only.
/// `∂α/∂a = (β³, β², β, τ)` with `τ = (t³, t², t, 1)` the same for every star, so a pair's
/// (scaled) row is `H = E q` with
///   `q = (g_i β_i³ + g_j β_j³, g_i β_i² + g_j β_j², g_i β_i + g_j β_j, g_i + g_j)`
/// and `E` the sparse 7x4 map (row `k` has the single entry `e_val[k]` in column
/// `E_COL[k]`). Then `S = r + qᵀ P₄ q` with `P₄ = Eᵀ P̄ E`, and the frame's information
/// `Σ Hᵀ R⁻¹ H = E (Σ q qᵀ / r) Eᵀ`: 4x4 sums per pair instead of 7x7.
struct InfoMap {
    e_val: [f64; NX],
    p4: [[f64; 4]; 4],
}

/// The column of `E`'s single entry in each row ([`InfoMap`]).
const E_COL: [usize; NX] = [0, 1, 2, 3, 3, 3, 3];

impl InfoMap {
    /// `E` at temperature `temp_c` for the state's `scale`, and `P₄ = Eᵀ P̄ E` from the
    /// predicted information factor `l_bar` (`Ȳ = L Lᵀ`).
    #[allow(
        clippy::inline_always,
        reason = "a step of Ekf::update, kept in it (see its doc)"
    )]
    #[inline(always)]
    fn new(l_bar: &Mx, scale: &Vx, temp_c: f64) -> Self {
        let tau = [temp_c * temp_c * temp_c, temp_c * temp_c, temp_c, 1.0];
        let e_val: [f64; NX] =
            core::array::from_fn(|k| scale[k] * if k < 3 { 1.0 } else { tau[k - 3] });
        let inv_diag: [f64; NX] = core::array::from_fn(|k| 1.0 / l_bar[(k, k)]);
        // V = L⁻¹ E by forward substitution (P̄ = Ȳ⁻¹), P₄ = Vᵀ V
        let mut v = [[0.0; 4]; NX];
        for m in 0..4 {
            for c in 0..NX {
                let mut acc = if E_COL[c] == m { e_val[c] } else { 0.0 };
                for a in 0..c {
                    acc -= l_bar[(c, a)] * v[a][m];
                }
                v[c][m] = acc * inv_diag[c];
            }
        }
        let mut p4 = [[0.0; 4]; 4];
        for m in 0..4 {
            for k in m..4 {
                let mut acc = 0.0;
                for row in &v {
                    acc += row[m] * row[k];
                }
                p4[m][k] = acc;
                p4[k][m] = acc;
            }
        }
        InfoMap { e_val, p4 }
    }

    /// The information form's measurement update from a pass's sums: `Y⁺ = Ȳ + Σ Hᵀ R⁻¹ H`
    /// (one Cholesky, no inverse) into the prediction's `l_bar`, `y_bar`, and
    /// `x⁺ = x̄ + Y⁺⁻¹ Σ Hᵀ R⁻¹ ν`.
    #[allow(
        clippy::inline_always,
        reason = "a step of Ekf::update, kept in it (see its doc)"
    )]
    #[inline(always)]
    fn solve(&self, ps: &Pass, l_bar: &mut Mx, y_bar: &mut Mx, x_bar: &Vx) -> Result<Vx, Error> {
        let (info, info_b) = self.expand(&ps.m4, &ps.b4);
        let y_post = *y_bar + info;
        let mut l = y_post;
        if !math::cholesky_leading(&mut l, NX) {
            return Err(Error::NotPositiveDefinite("EKF information matrix"));
        }
        for a in 0..NX {
            for b in a + 1..NX {
                l[(a, b)] = 0.0;
            }
        }
        let mut dx = info_b;
        math::cholesky_solve_leading(&l, NX, &mut dx);
        *l_bar = l;
        *y_bar = y_post;
        Ok(x_bar + dx)
    }

    /// The frame's information `E M₄ Eᵀ` and `E b₄` from the pass's 4x4 sums (`m4` packed).
    #[allow(
        clippy::inline_always,
        reason = "a step of Ekf::update, kept in it (see its doc)"
    )]
    #[inline(always)]
    fn expand(&self, m4: &[f64; 10], b4: &[f64; 4]) -> (Mx, Vx) {
        let (mut info, mut info_b) = (Mx::zeros(), Vx::zeros());
        let e = &self.e_val;
        for a in 0..NX {
            for b in a..NX {
                // E_COL is non-decreasing, so (E_COL[a], E_COL[b]) is in m4's upper triangle
                let v = e[a] * e[b] * m4[PACKED4[E_COL[a]][E_COL[b]]];
                info[(a, b)] = v;
                info[(b, a)] = v;
            }
            info_b[a] = e[a] * b4[E_COL[a]];
        }
        (info, info_b)
    }
}

/// The per-star quantities of a frame as arrays (one entry per star), for the information
/// form's pass over the pairs: `u` (azimuth unit vector), `sin α, cos α`, the catalog vector
/// `v`, `B = (β³, β², β, 1)` and, with `P₄`, `P₄ B` and `Bᵀ P₄ B`.
struct StarSoa<const N: usize> {
    ux: [f64; N],
    uy: [f64; N],
    sa: [f64; N],
    ca: [f64; N],
    vx: [f64; N],
    vy: [f64; N],
    vz: [f64; N],
    b: [[f64; N]; 3],
    pb: [[f64; N]; 4],
    bpb: [f64; N],
}

impl<const N: usize> Default for StarSoa<N> {
    fn default() -> Self {
        StarSoa {
            ux: [0.0; N],
            uy: [0.0; N],
            sa: [0.0; N],
            ca: [0.0; N],
            vx: [0.0; N],
            vy: [0.0; N],
            vz: [0.0; N],
            b: [[0.0; N]; 3],
            pb: [[0.0; N]; 4],
            bpb: [0.0; N],
        }
    }
}

impl<const N: usize> StarSoa<N> {
    /// From the linearisation of the frame's `n` stars.
    fn new(lin: &[StarLin; N], n: usize, p4: &[[f64; 4]; 4]) -> Self {
        let mut s = Self::default();
        for (k, l) in lin.iter().enumerate().take(n) {
            s.ux[k] = l.u.x;
            s.uy[k] = l.u.y;
            s.sa[k] = l.sin_a;
            s.ca[k] = l.cos_a;
            s.vx[k] = l.inertial.x;
            s.vy[k] = l.inertial.y;
            s.vz[k] = l.inertial.z;
            let bv = [l.basis[0], l.basis[1], l.basis[2], 1.0];
            let mut bpb = 0.0;
            for m in 0..4 {
                let v = p4[m][0] * bv[0] + p4[m][1] * bv[1] + p4[m][2] * bv[2] + p4[m][3];
                s.pb[m][k] = v;
                bpb += bv[m] * v;
            }
            for m in 0..3 {
                s.b[m][k] = bv[m];
            }
            s.bpb[k] = bpb;
        }
        s
    }
}

/// The information form's pass over a frame's pairs: the gate, the NIS and the 4x4 sums
/// `Σ q qᵀ / r` (packed) and `Σ q ν / r` of the used pairs. Row by row, the pairs `(i, j > i)` are computed elementwise
/// into arrays (a loop the compiler vectorises) and then summed in order. With `q = g_i B_i +
/// g_j B_j`, `S = r + g_i² B_iᵀP₄B_i + 2 g_i g_j B_iᵀP₄B_j + g_j² B_jᵀP₄B_j`.
#[allow(
    clippy::similar_names,
    reason = "g_i/g_j, b_i/b_j: the pair's two stars, named as in the equations"
)]
// a call: inlined, the update's other code changes how its loop is compiled (Ekf::update's doc)
#[inline(never)]
fn info_pass<const N: usize>(
    st: &StarSoa<N>,
    n: usize,
    wrong: &[bool; N],
    sig2: f64,
    gate: f64,
) -> Pass {
    let mut ps = Pass::default();
    let ok: [f64; N] = core::array::from_fn(|k| if wrong[k] { 0.0 } else { 1.0 });
    let mut q = [[0.0_f64; N]; 4];
    let mut wq = [[0.0_f64; N]; 4];
    let mut wnu = [0.0_f64; N];
    let mut e2 = [0.0_f64; N];
    let mut nis = [0.0_f64; N];
    for i in 0..n {
        let lo = i + 1;
        if lo >= n {
            break;
        }
        if wrong[i] {
            ps.pairs_rejected += n - lo;
            continue;
        }
        let (uxi, uyi, sai, cai) = (st.ux[i], st.uy[i], st.sa[i], st.ca[i]);
        let (vxi, vyi, vzi) = (st.vx[i], st.vy[i], st.vz[i]);
        let (b0i, b1i, b2i, bpbi) = (st.b[0][i], st.b[1][i], st.b[2][i], st.bpb[i]);
        let ux = &st.ux[lo..n];
        let m = ux.len();
        let (uy, sa, ca) = (&st.uy[lo..lo + m], &st.sa[lo..lo + m], &st.ca[lo..lo + m]);
        let (vx, vy, vz) = (&st.vx[lo..lo + m], &st.vy[lo..lo + m], &st.vz[lo..lo + m]);
        let (b0, b1, b2) = (
            &st.b[0][lo..lo + m],
            &st.b[1][lo..lo + m],
            &st.b[2][lo..lo + m],
        );
        let (p0, p1, p2, p3) = (
            &st.pb[0][lo..lo + m],
            &st.pb[1][lo..lo + m],
            &st.pb[2][lo..lo + m],
            &st.pb[3][lo..lo + m],
        );
        let (bpb, okj) = (&st.bpb[lo..lo + m], &ok[lo..lo + m]);
        let [q0, q1, q2, q3] = &mut q;
        let (q0, q1, q2, q3) = (&mut q0[..m], &mut q1[..m], &mut q2[..m], &mut q3[..m]);
        let [w0, w1, w2, w3] = &mut wq;
        let (w0, w1, w2, w3) = (&mut w0[..m], &mut w1[..m], &mut w2[..m], &mut w3[..m]);
        let (wnu, e2, nis) = (&mut wnu[..m], &mut e2[..m], &mut nis[..m]);
        // elementwise: no branches, so the loop vectorises (the counts are integer sums)
        let (mut used, mut beyond) = (0_usize, 0_usize);
        for k in 0..m {
            let cphi = uxi * ux[k] + uyi * uy[k];
            let h = cphi * (sai * sa[k]) + cai * ca[k];
            let z = vxi * vx[k] + vyi * vy[k] + vzi * vz[k];
            let sin2 = (1.0 - z * z).max(0.0);
            let r = 2.0 * sig2 * sin2 + 1e-24;
            let nu = z - h;
            let gi = cphi * (cai * sa[k]) - sai * ca[k];
            let gj = cphi * (sai * ca[k]) - cai * sa[k];
            let cross = b0i * p0[k] + b1i * p1[k] + b2i * p2[k] + p3[k];
            let s = r + gi * gi * bpbi + 2.0 * gi * gj * cross + gj * gj * bpb[k];
            let nu2 = nu * nu;
            let good = okj[k] > 0.0;
            let accept = good && !(nu2 > gate * s);
            let w = if accept { 1.0 / r } else { 0.0 };
            let qk = [
                gi * b0i + gj * b0[k],
                gi * b1i + gj * b1[k],
                gi * b2i + gj * b2[k],
                gi + gj,
            ];
            q0[k] = qk[0];
            q1[k] = qk[1];
            q2[k] = qk[2];
            q3[k] = qk[3];
            w0[k] = qk[0] * w;
            w1[k] = qk[1] * w;
            w2[k] = qk[2] * w;
            w3[k] = qk[3] * w;
            wnu[k] = nu;
            // interstar-angle error, linearised: Δθ = -Δcos θ / sin θ
            e2[k] = if good { nu2 / sin2.max(1e-30) } else { 0.0 };
            nis[k] = if accept { nu2 / s } else { 0.0 };
            used += usize::from(accept);
            beyond += usize::from(good && nu2 > gate * r);
        }
        // the sums, in pair order
        for k in 0..m {
            let m4 = &mut ps.m4;
            m4[0] += w0[k] * q0[k];
            m4[1] += w0[k] * q1[k];
            m4[2] += w0[k] * q2[k];
            m4[3] += w0[k] * q3[k];
            m4[4] += w1[k] * q1[k];
            m4[5] += w1[k] * q2[k];
            m4[6] += w1[k] * q3[k];
            m4[7] += w2[k] * q2[k];
            m4[8] += w2[k] * q3[k];
            m4[9] += w3[k] * q3[k];
            ps.b4[0] += w0[k] * wnu[k];
            ps.b4[1] += w1[k] * wnu[k];
            ps.b4[2] += w2[k] * wnu[k];
            ps.b4[3] += w3[k] * wnu[k];
            ps.sum_e2 += e2[k];
            ps.nis += nis[k];
        }
        ps.pairs_used += used;
        ps.pairs_rejected += m - used;
        ps.beyond |= beyond > 0;
    }
    ps
}

/// A pair's measurement at the predicted state: `cos φ` of the azimuths, the innovation
/// `ν = z - h`, `sin² θ` of the catalog angle and the variance `r = 2 σ² sin² θ` (+ a floor).
struct PairPred {
    cphi: f64,
    nu: f64,
    sin2: f64,
    r: f64,
}

#[allow(
    clippy::inline_always,
    reason = "called once per pair in the update's inner loop: 15 % of the update's instructions when it is a call (scripts/icount)"
)]
#[inline(always)]
fn pair_pred(li: &StarLin, lj: &StarLin, sig2: f64) -> PairPred {
    let cphi = li.u.dot(&lj.u);
    let h = cphi * li.sin_a * lj.sin_a + li.cos_a * lj.cos_a;
    let z = li.inertial.dot(&lj.inertial);
    let sin2 = (1.0 - z * z).max(0.0);
    PairPred {
        cphi,
        nu: z - h,
        sin2,
        r: 2.0 * sig2 * sin2 + 1e-24,
    }
}

/// The result of one pass over a frame's pairs ([`Ekf::update`]).
#[derive(Default)]
struct Pass {
    m4: [f64; 10],
    b4: [f64; 4],
    pairs_used: usize,
    pairs_rejected: usize,
    nis: f64,
    sum_e2: f64,
    beyond: bool,
}

/// Index of entry `(m, k)`, `m <= k`, of a symmetric 4x4 matrix packed row by row (upper
/// triangle).
const PACKED4: [[usize; 4]; 4] = [[0, 1, 2, 3], [1, 4, 5, 6], [2, 5, 7, 8], [3, 6, 8, 9]];

/// Covariance `(L Lᵀ)⁻¹` from the Cholesky factor `L` of an information matrix.
fn info_to_cov(l: &Mx) -> Mx {
    // L⁻¹ by forward substitution, then P = L⁻ᵀ L⁻¹
    let mut li = Mx::zeros();
    for j in 0..NX {
        for i in j..NX {
            let mut acc = if i == j { 1.0 } else { 0.0 };
            for k in j..i {
                acc -= l[(i, k)] * li[(k, j)];
            }
            li[(i, j)] = acc / l[(i, i)];
        }
    }
    li.transpose() * li
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Rng;
    use crate::Model;

    fn truth_a() -> [f64; NX] {
        [0.49, -0.023, 1.0017, -5.7e-13, 2.3e-10, -2.06e-6, -6.5e-5]
    }

    fn camera(a: &[f64; NX]) -> Camera {
        let mut c = Camera::new(1024.0, 1024.0, 3000.0, 512.0, 512.0, Model::AngleThermal);
        for (k, p) in Param::ANGLE.iter().enumerate() {
            c.set(*p, a[k]);
        }
        c
    }

    /// RMS field-angle error of the coefficients `a` against the truth, over three field
    /// angles and three temperatures, rad.
    fn field_error(a: &[f64; NX]) -> f64 {
        let mut e2 = 0.0;
        for t in [-50.0, -25.0, 0.0] {
            for r in [0.05, 0.1, 0.15] {
                let w = Vec3::new(r, 0.0, 1.0).normalize();
                let px = camera(&truth_a())
                    .at_temperature(t)
                    .vector_to_pixel(&w)
                    .unwrap();
                let v = camera(a).at_temperature(t).pixel_to_vector(&px).unwrap();
                e2 += crate::angle_between(&v, &w).powi(2);
            }
        }
        math::sqrt(e2 / 9.0)
    }

    /// Stars in a ring around the boresight imaged through the true angle model.
    fn frame(rng: &mut Rng, n: usize, t: f64, noise_px: f64) -> ([EkfStar; 10], usize) {
        let mut out = [EkfStar {
            px: Vec2::zeros(),
            inertial: Vec3::z(),
        }; 10];
        ring(rng, &mut out[..n], t, noise_px, 0.05);
        (out, n)
    }

    /// Stars at radii `r_min..0.16` around the boresight through the true model, into `out`.
    fn ring(rng: &mut Rng, out: &mut [EkfStar], t: f64, noise_px: f64, r_min: f64) {
        let cam = camera(&truth_a()).at_temperature(t);
        let q = rng.attitude();
        for s in out.iter_mut() {
            let r = rng.uniform_in(r_min, 0.16);
            let ph = rng.uniform_in(0.0, core::f64::consts::TAU);
            let w = Vec3::new(r * ph.cos(), r * ph.sin(), 1.0).normalize();
            let px =
                cam.vector_to_pixel(&w).unwrap() + Vec2::new(rng.normal(), rng.normal()) * noise_px;
            *s = EkfStar {
                px,
                inertial: q.conjugate().rotate(&w),
            };
        }
    }

    /// A failed update leaves the filter exactly as it was (both forms, with process noise),
    /// and the next good frame gives what it gives a filter that never saw the bad one.
    #[test]
    fn a_failed_update_leaves_the_filter_as_it_was() {
        for form in [UpdateForm::SequentialJoseph, UpdateForm::Information] {
            let cfg = EkfConfig {
                centroid_sigma_rad: 0.05 / 3000.0,
                form,
                q_sigma: [1e-6; NX],
                ..EkfConfig::default()
            };
            let mut x0 = truth_a();
            x0[0] += 0.01;
            let cam = camera(&x0);
            let mut rng = Rng::new(12);
            let mut good = [EkfStar::default(); 8];
            ring(&mut rng, &mut good, -10.0, 0.02, 0.02);
            let mut f = Ekf::<8>::new(x0, cfg).unwrap();
            f.update(&cam, &good, -10.0).unwrap();
            let before = f.state();
            let mut bad_frames: alloc::vec::Vec<(alloc::vec::Vec<EkfStar>, f64)> =
                alloc::vec::Vec::new();
            let mut nan = good.to_vec();
            nan[3].px.x = f64::NAN;
            bad_frames.push((nan, -10.0));
            let mut huge = good.to_vec();
            huge[5].px.y = 1e120;
            bad_frames.push((huge, -10.0));
            let mut axis = good.to_vec();
            axis[2].px = cam.principal_point();
            bad_frames.push((axis, -10.0));
            let mut inf_dir = good.to_vec();
            inf_dir[1].inertial.x = f64::INFINITY;
            bad_frames.push((inf_dir, -10.0));
            bad_frames.push((good.to_vec(), f64::NAN));
            bad_frames.push((good[..1].to_vec(), -10.0));
            for (k, (stars, t)) in bad_frames.iter().enumerate() {
                assert!(f.update(&cam, stars, *t).is_err(), "{form:?} case {k}");
                assert_eq!(f.state(), before, "{form:?} case {k}");
                assert!(f.update_many(&cam, stars, *t).is_err(), "{form:?} case {k}");
                assert_eq!(f.state(), before, "{form:?} case {k}");
            }
            let mut g = Ekf::<8>::new(x0, cfg).unwrap();
            g.update(&cam, &good, -10.0).unwrap();
            ring(&mut rng, &mut good, 5.0, 0.02, 0.02);
            f.update(&cam, &good, 5.0).unwrap();
            g.update(&cam, &good, 5.0).unwrap();
            assert_eq!(f.state(), g.state());
        }
    }

    #[test]
    fn a_restored_state_must_be_a_filter_state() {
        for form in [UpdateForm::SequentialJoseph, UpdateForm::Information] {
            let cfg = EkfConfig {
                form,
                ..EkfConfig::default()
            };
            let mut f = Ekf::<8>::new(truth_a(), cfg).unwrap();
            let good = f.state();
            let mut bad = good;
            bad.p[0][0] = -1.0;
            bad.y_info[0][0] = -1.0;
            bad.l_info[0][0] = -1.0;
            assert!(matches!(
                f.restore(&bad),
                Err(Error::NotPositiveDefinite(_))
            ));
            let mut wrapped = good;
            wrapped.frames = usize::MAX;
            assert!(f.restore(&wrapped).is_err());
            assert_eq!(f.state(), good);
            f.restore(&good).unwrap();
            let bad_cfg = EkfConfig {
                centroid_sigma_rad: f64::INFINITY,
                ..cfg
            };
            assert!(Ekf::<8>::new(truth_a(), bad_cfg).is_err());
        }
    }

    #[test]
    fn frames_of_more_stars_than_the_filter_holds_are_updated_in_groups() {
        // 90 stars a frame (a 25-degree tracker) in a filter of 32: three interleaved groups of
        // 30, against a filter of 128 that takes every pair at once; both forms
        for form in [UpdateForm::SequentialJoseph, UpdateForm::Information] {
            let cfg = EkfConfig {
                centroid_sigma_rad: 0.05 / 3000.0,
                form,
                ..EkfConfig::default()
            };
            let mut x0 = truth_a();
            x0[0] += 0.02;
            x0[2] -= 3e-4;
            let cam = camera(&x0);
            let mut small = Ekf::<32>::new(x0, cfg).unwrap();
            let mut all = Ekf::<128>::new(x0, cfg).unwrap();
            let mut rng = Rng::new(23);
            let mut stars = [EkfStar::default(); 90];
            let mut last = UpdateReport::default();
            for k in 0..30 {
                let t = -50.0 + 50.0 * f64::from(k % 6) / 5.0;
                ring(&mut rng, &mut stars, t, 0.05, 0.02);
                last = small.update_many(&cam, &stars, t).unwrap();
                all.update_many(&cam, &stars, t).unwrap();
            }
            // the groups' pairs: 3 x C(30, 2)
            assert_eq!(last.pairs_used + last.pairs_rejected, 3 * 435);
            assert_eq!(small.frames, 30);
            let (es, ea) = (field_error(&small.x), field_error(&all.x));
            let e0 = field_error(&x0);
            assert!(es < 0.05 * e0 && ea < 0.05 * e0, "{es} {ea} of {e0}");
            // the groups keep nearly all the information: the same accuracy within a factor 1.5
            assert!(es < 1.5 * ea + 1e-7, "{es} vs {ea}");
            // and their covariance says so
            let (ss, sa) = (small.sigma(), all.sigma());
            assert!(ss[0] < 1.3 * sa[0] && ss[0] > 0.9 * sa[0], "{ss:?} {sa:?}");
        }
        // a frame that fits is one update, unchanged
        let cfg = EkfConfig {
            centroid_sigma_rad: 0.05 / 3000.0,
            ..EkfConfig::default()
        };
        let mut rng = Rng::new(3);
        let mut stars = [EkfStar::default(); 20];
        ring(&mut rng, &mut stars, -10.0, 0.05, 0.02);
        let mut a = Ekf::<20>::new(truth_a(), cfg).unwrap();
        let mut b = Ekf::<64>::new(truth_a(), cfg).unwrap();
        assert_eq!(
            a.update(&camera(&truth_a()), &stars, -10.0).unwrap(),
            b.update(&camera(&truth_a()), &stars, -10.0).unwrap()
        );
        assert_eq!(a.x, b.x);
    }

    #[test]
    fn a_spread_selection_covers_the_field_with_bright_stars() {
        // a 10 x 10 grid of stars, magnitude growing along x
        let px: Vec<Vec2> = (0..100)
            .map(|i| Vec2::new(f64::from(i % 10) * 100.0, f64::from(i / 10) * 100.0))
            .collect();
        let mag: Vec<f64> = (0..100).map(|i| f64::from(i % 10)).collect();
        let s = spread_selection(&px, Some(&mag), 9);
        assert_eq!(s.len(), 9);
        // all from the 27 brightest (the three brightest columns), spread over every row band
        assert!(s.iter().all(|&i| mag[i] <= 2.0), "{s:?}");
        let rows: std::collections::BTreeSet<usize> = s.iter().map(|&i| i / 10 / 4).collect();
        assert_eq!(rows.len(), 3, "{s:?}");
        assert_eq!(spread_selection(&px, None, 200).len(), 100);
        assert_eq!(s, spread_selection(&px, Some(&mag), 9), "deterministic");
    }

    #[test]
    fn a_restored_state_continues_bit_for_bit() {
        for form in [UpdateForm::SequentialJoseph, UpdateForm::Information] {
            let cfg = EkfConfig {
                centroid_sigma_rad: 0.05 / 3000.0,
                form,
                ..EkfConfig::default()
            };
            let mut x0 = truth_a();
            x0[0] += 0.02;
            let cam = camera(&x0);
            let mut rng = Rng::new(5);
            let mut a = Ekf::<10>::new(x0, cfg).unwrap();
            let mut frames = Vec::new();
            for k in 0..40usize {
                let t = -(k as f64);
                frames.push((frame(&mut rng, 4 + k % 7, t, 0.05), t));
            }
            for ((fr, n), t) in &frames[..20] {
                a.update(&cam, &fr[..*n], *t).unwrap();
            }
            let mut b = Ekf::<10>::new(x0, cfg).unwrap();
            b.restore(&a.state()).unwrap();
            assert_eq!(a, b);
            for ((fr, n), t) in &frames[20..] {
                assert_eq!(
                    a.update(&cam, &fr[..*n], *t).unwrap(),
                    b.update(&cam, &fr[..*n], *t).unwrap()
                );
            }
            assert_eq!(a, b);
            let mut bad = a.state();
            bad.p[2][3] = f64::NAN;
            assert_eq!(b.restore(&bad), Err(Error::NonFinite("EKF state")));
            assert_eq!(a, b, "a refused state leaves the filter as it was");
        }
    }

    #[test]
    fn wrong_identifications_are_screened_and_the_estimate_is_that_of_clean_data() {
        let mut x0 = truth_a();
        x0[0] += 0.03;
        x0[2] -= 5e-4;
        x0[6] += 5e-5;
        let cfg = EkfConfig {
            centroid_sigma_rad: 0.05 / 3000.0,
            ..EkfConfig::default()
        };
        fn run(x0: [f64; NX], cfg: EkfConfig, wrong: bool, screen: bool) -> (f64, usize, usize) {
            let mut rng = Rng::new(11);
            let mut f = Ekf::<10>::new(
                x0,
                EkfConfig {
                    screen_stars: screen,
                    ..cfg
                },
            )
            .unwrap();
            let (mut found, mut planted) = (0usize, 0usize);
            for k in 0..300usize {
                let t = -50.0 * k as f64 / 300.0;
                let (mut fr, n) = frame(&mut rng, 10, t, 0.05);
                // one star in ten is a neighbour 0.3 deg away
                let bad = k % 10;
                let v = fr[bad].inertial;
                let moved = (v + v.cross(&Vec3::z()).normalize() * 0.005).normalize();
                if wrong {
                    fr[bad].inertial = moved;
                    planted += 1;
                }
                let rep = f.update(&camera(&x0), &fr[..n], t).unwrap();
                if rep.rejected_mask == 1 << bad {
                    found += 1;
                }
            }
            (field_error(&f.x), found, planted)
        }
        let (clean, found_clean, _) = run(x0, cfg, false, true);
        let (robust, found, planted) = run(x0, cfg, true, true);
        let (plain, found_plain, _) = run(x0, cfg, true, false);
        assert_eq!(found_clean, 0);
        assert_eq!(found, planted, "every wrong star found, by index");
        assert!(robust < 1.5 * clean, "{robust} vs clean {clean}");
        // the per-pair gate alone also keeps a 0.3 deg error out once P is small, but cannot
        // say which star was wrong
        assert!(plain < 2.0 * clean, "{plain} vs clean {clean}");
        assert_eq!(found_plain, 0);
    }

    #[test]
    fn an_overconfident_filter_is_detected_and_reset_to_reacquire() {
        // start 2e-3 off in a3 (about 20 px at the edge) while claiming 1e-4 of the usual
        // uncertainty on every coefficient
        let mut x0 = truth_a();
        x0[2] += 2e-3;
        let p0: [f64; NX] = core::array::from_fn(|k| EkfConfig::default().p0_sigma[k] * 1e-4);
        let cfg = EkfConfig {
            centroid_sigma_rad: 0.05 / 3000.0,
            p0_sigma: p0,
            ..EkfConfig::default()
        };
        fn run(x0: [f64; NX], cfg: EkfConfig) -> (Ekf<10>, usize) {
            let mut rng = Rng::new(21);
            let mut f = Ekf::<10>::new(x0, cfg).unwrap();
            let mut first = usize::MAX;
            for k in 0..400usize {
                let t = -50.0 * k as f64 / 400.0;
                let (fr, n) = frame(&mut rng, 6, t, 0.05);
                let rep = f.update(&camera(&x0), &fr[..n], t).unwrap();
                if rep.diverged && first == usize::MAX {
                    first = k;
                }
            }
            (f, first)
        }
        let (stuck, first) = run(x0, cfg);
        assert!(first < 20, "divergence seen at frame {first}");
        assert!(stuck.health.divergences > 0 && stuck.health.resets == 0);
        let (fixed, _) = run(
            x0,
            EkfConfig {
                auto_reset: true,
                ..cfg
            },
        );
        // a filter started with honest sigmas, for reference
        let (honest, _) = run(
            x0,
            EkfConfig {
                p0_sigma: EkfConfig::default().p0_sigma,
                ..cfg
            },
        );
        let (e_stuck, e_fixed, e_honest) = (
            field_error(&stuck.x),
            field_error(&fixed.x),
            field_error(&honest.x),
        );
        assert!(fixed.health.resets >= 1);
        // measured: stuck 2.1e-4 rad, reset 3.9e-6 (three resets, still 10x overconfident so
        // slower to converge), honest start 1.0e-6
        assert!(e_fixed < 5.0 * e_honest, "{e_fixed} vs honest {e_honest}");
        assert!(e_stuck > 20.0 * e_fixed, "{e_stuck} vs {e_fixed}");
        // healthy again at the end
        assert!(fixed.health.nis_mean < 2.0, "{}", fixed.health.nis_mean);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(6))]
        /// Long random sequences (star counts, temperatures, noise, wrong stars, process
        /// noise): the covariance stays exactly symmetric and positive definite in both forms.
        #[test]
        fn covariance_stays_symmetric_positive_definite(seed in 0u64..1_000_000) {
            let mut rng = Rng::new(seed);
            let q: [f64; NX] = core::array::from_fn(|k| EkfConfig::default().p0_sigma[k] * 1e-3);
            for form in [UpdateForm::SequentialJoseph, UpdateForm::Information] {
                let cfg = EkfConfig {
                    centroid_sigma_rad: 0.05 / 3000.0,
                    q_sigma: q,
                    form,
                    ..EkfConfig::default()
                };
                let x0 = truth_a();
                let mut f = Ekf::<10>::new(x0, cfg).unwrap();
                for k in 0..1500usize {
                    let t = rng.uniform_in(-50.0, 10.0);
                    let n = 2 + (rng.uniform() * 8.99) as usize;
                    let noise = rng.uniform_in(0.0, 0.2);
                    let (mut fr, n) = frame(&mut rng, n, t, noise);
                    if k % 7 == 0 {
                        let v = fr[0].inertial;
                        fr[0].inertial = (v + v.cross(&Vec3::z()).normalize() * 0.01).normalize();
                    }
                    f.update(&camera(&x0), &fr[..n], t).unwrap();
                    // the filter's own (scaled) covariance
                    let pm = matrix(&f.p_scaled());
                    for i in 0..NX {
                        for j in 0..NX {
                            proptest::prop_assert_eq!(pm[(i, j)].to_bits(), pm[(j, i)].to_bits());
                        }
                    }
                    proptest::prop_assert!(pm.cholesky().is_some(), "not SPD at frame {}", k);
                }
            }
        }
    }

    #[test]
    fn jacobian_of_eq29_matches_finite_differences() {
        let a = truth_a();
        let cam = camera(&a).at_temperature(-20.0);
        let (p1, p2) = (Vec2::new(700.0, 300.0), Vec2::new(200.0, 650.0));
        let h = |a: &[f64; NX]| {
            let c = camera(a).at_temperature(-20.0);
            c.pixel_to_vector(&p1)
                .unwrap()
                .dot(&c.pixel_to_vector(&p2).unwrap())
        };
        // analytic, as in the filter
        let lin = |p: &Vec2| {
            let m = (p - cam.principal_point()) / 3000.0;
            let beta = m.norm().atan();
            let al = angle::alpha(&a, beta, -20.0);
            (m / m.norm(), angle::basis(beta, -20.0), al.sin(), al.cos())
        };
        let (u1, b1, s1, c1) = lin(&p1);
        let (u2, b2, s2, c2) = lin(&p2);
        let cphi = u1.dot(&u2);
        let gi = cphi * c1 * s2 - s1 * c2;
        let gj = cphi * s1 * c2 - c1 * s2;
        for k in 0..NX {
            let an = gi * b1[k] + gj * b2[k];
            let step = EkfConfig::default().p0_sigma[k] * 1e-3;
            let (mut ap, mut am) = (a, a);
            ap[k] += step;
            am[k] -= step;
            let fd = (h(&ap) - h(&am)) / (2.0 * step);
            // central differences carry a rounding noise of about ε / step
            assert!(
                (fd - an).abs() <= 1e-6 * an.abs() + 1e-15 / step,
                "a{}: {fd} vs {an}",
                k + 1
            );
        }
    }

    #[test]
    fn converges_and_both_forms_agree() {
        let truth = truth_a();
        let mut x0 = truth;
        // start off by a few sigma of the default P(0)
        x0[0] += 0.03;
        x0[2] -= 5e-4;
        x0[6] += 5e-5;
        x0[5] += 1e-6;
        let mut rng = Rng::new(4);
        let cfg = EkfConfig {
            centroid_sigma_rad: 0.05 / 3000.0,
            ..EkfConfig::default()
        };
        let mut a = Ekf::<10>::new(x0, cfg).unwrap();
        let mut b = Ekf::<10>::new(
            x0,
            EkfConfig {
                form: UpdateForm::Information,
                ..cfg
            },
        )
        .unwrap();
        let mut nis = 0.0;
        let mut dof = 0.0;
        for k in 0..400 {
            let t = -50.0 * f64::from(k) / 400.0;
            let (fr, n) = frame(&mut rng, 6, t, 0.05);
            let ra = a.update(&camera(&x0), &fr[..n], t).unwrap();
            let _ = b.update(&camera(&x0), &fr[..n], t).unwrap();
            nis += ra.nis;
            dof += ra.pairs_used as f64;
        }
        let sa = a.sigma();
        for k in 0..NX {
            // the two forms are the same filter
            assert!(
                (a.x[k] - b.x[k]).abs() < 1e-6 * sa[k],
                "a{}: {} vs {}",
                k + 1,
                a.x[k],
                b.x[k]
            );
            // within 4 sigma of the truth
            assert!(
                (a.x[k] - truth[k]).abs() < 4.0 * sa[k],
                "a{}: {} vs {} (sigma {})",
                k + 1,
                a.x[k],
                truth[k],
                sa[k]
            );
        }
        // NIS: pairs of a frame share stars, so the diagonal R is approximate; the mean NIS stays O(1)
        let m = nis / dof;
        assert!(m > 0.3 && m < 3.0, "{m}");
    }

    #[test]
    fn deterministic_and_errors() {
        let x0 = truth_a();
        let run = || {
            let mut rng = Rng::new(9);
            let mut f = Ekf::<10>::new(x0, EkfConfig::default()).unwrap();
            for k in 0..20u32 {
                let (fr, n) = frame(&mut rng, 3 + (k % 7) as usize, -f64::from(k), 0.1);
                f.update(&camera(&x0), &fr[..n], -f64::from(k)).unwrap();
            }
            f.x.map(f64::to_bits)
        };
        assert_eq!(run(), run());
        let mut f = Ekf::<3>::new(x0, EkfConfig::default()).unwrap();
        let mut rng = Rng::new(1);
        let (fr, _) = frame(&mut rng, 4, 0.0, 0.0);
        // more stars than the filter holds: two groups of two, a pair each
        let r = f.update_many(&camera(&x0), &fr[..4], 0.0).unwrap();
        assert!(f.update(&camera(&x0), &fr[..4], 0.0).is_err());
        assert_eq!(r.pairs_used + r.pairs_rejected, 2);
        assert!(matches!(
            f.update(&camera(&x0), &fr[..1], 0.0),
            Err(Error::TooFewStars { .. })
        ));
        assert!(Ekf::<1>::new(x0, EkfConfig::default()).is_err());
    }
}
