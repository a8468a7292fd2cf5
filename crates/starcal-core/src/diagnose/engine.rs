//! The extended-model least-squares engine of the diagnosis.
//!
//! Unknowns: each frame's attitude (a small body-frame rotation about its current estimate,
//! `A ← (I - [δθ×]) A`, see [`Quaternion::perturb`]), each frame's own parameters (the plate
//! scale of `frame_scale_variation`) and the global vector `g` = the trusted model's free camera
//! parameters followed by the parameters of each added effect. The residual of star `i` of frame
//! `k` is measured in pixels,
//!
//! ```text
//! r_i = x_i - [ h_i + Σ_e G_e(x_i) θ_e + s_k (h_i - c) ],   h_i = h(A_k v_i'; camera)
//! ```
//!
//! with `h` the trusted camera model (its analytic Jacobians), `v_i'` the catalog direction
//! (refracted when `atmospheric_refraction` is in the model), `G_e` the effects' bases
//! ([`Effect::basis`]), `s_k` the frame's scale and `c` the nominal principal point. The scale
//! multiplies the predicted image offset, not the observed one: with one scale per frame and the
//! focal length free, `s_k = 1`, `f → 0` would otherwise "predict" every star by its own
//! observation.
//!
//! **Noise.** Star `i` has per-axis 1-sigma `σx,i = sx e^{β Δm_i}`, `σy,i = sy e^{β Δm_i}`
//! ([`Noise`]; `Δm` the magnitude minus the dataset mean, 0 when unknown): the trusted model has
//! `sx = sy = σ0`, `β = 0`; the noise effects estimate the level (`centroid_noise`), the two axes
//! (`anisotropic_noise`) and the slope `β` (`noise_vs_magnitude`) by maximum likelihood with the
//! degrees-of-freedom correction `ν = 2n - u` (`u` unknowns, per axis `ν/2`), alternating with the
//! weighted least squares (iteratively reweighted least squares) until the noise stops changing.
//!
//! **Minimiser.** Levenberg-Marquardt with Marquardt's diagonal scaling on the weighted normal
//! equations (`Σ JᵀWJ`, `W = diag(σx⁻², σy⁻²)`), reduced to the globals by the Schur complement
//! over the 4×4 frame blocks (attitude and scale; the scale row is inert when the frame has none),
//! so a step costs `O(n G²)` for `n` stars and `G` globals. With the focal length free and a scale
//! per frame, the first frame of the fit is the reference (its scale held at 0), since a common
//! scale is the focal length. The covariance of the globals is `S⁻¹` of the weighted reduced
//! system at `λ = 0` (a frame's scale: its block of the full inverse). The `misidentified_stars`
//! mixture is fitted by classification EM: a star whose posterior probability of being a wrong
//! identification exceeds ½ gets zero weight, the fit is repeated and `ε` re-estimated, until the
//! classification is stable.

use super::effects::{self, At, Context, Effect, Kind};
use super::Dataset;
use crate::camera::PixelJacobian;
use crate::{math, Camera, Error, Param, Quaternion, Vec2, Vec3};
use alloc::vec;
use alloc::vec::Vec;
use core::f64::consts::PI;
use nalgebra::{DMatrix, DVector, Matrix2x4, Matrix3, Matrix4, Vector3, Vector4};

/// The trusted model plus a set of effects.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    /// Effects added to the trusted model, in order.
    pub effects: Vec<Effect>,
}

impl Spec {
    /// The trusted model alone.
    pub fn trusted() -> Self {
        Self {
            effects: Vec::new(),
        }
    }

    /// This spec with `e` added.
    #[must_use]
    pub fn with(&self, e: Effect) -> Self {
        let mut s = self.clone();
        s.effects.push(e);
        s
    }

    /// Whether `self` predicts every star as `other` does: the same effects that shape a
    /// prediction ([`Effect::shapes_prediction`]), in the same order (so the same parameters in
    /// the same places); the noise and the outlier mixture may differ.
    pub fn predicts_as(&self, other: &Spec) -> bool {
        let shaping = |e: &&Effect| e.shapes_prediction();
        self.effects
            .iter()
            .filter(shaping)
            .eq(other.effects.iter().filter(shaping))
    }

    /// This spec without its noise effects.
    #[must_use]
    pub fn structured(&self) -> Self {
        Self {
            effects: self
                .effects
                .iter()
                .copied()
                .filter(|e| e.is_structured())
                .collect(),
        }
    }

    /// Whether an effect of `kind` is in the model.
    pub fn has(&self, kind: Kind) -> bool {
        self.effects.iter().any(|e| e.kind() == kind)
    }
}

/// The noise model: star `i` has per-axis 1-sigma `(sx, sy) e^{β Δm_i}`, pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// 1-sigma along x at the mean magnitude, pixels.
    pub sx: f64,
    /// 1-sigma along y at the mean magnitude, pixels.
    pub sy: f64,
    /// Slope of `ln σ` against magnitude, per magnitude.
    pub beta: f64,
}

impl Noise {
    /// The same noise `s` on both axes for every star.
    pub const fn isotropic(s: f64) -> Self {
        Self {
            sx: s,
            sy: s,
            beta: 0.0,
        }
    }

    /// Per-axis 1-sigma of a star `dm` magnitudes fainter than the mean.
    pub fn sigma(&self, dm: f64) -> Vec2 {
        let g = if self.beta == 0.0 || dm == 0.0 {
            1.0
        } else {
            math::exp(self.beta * dm)
        };
        Vec2::new(self.sx * g, self.sy * g)
    }

    /// RMS of the two axes' 1-sigma at the mean magnitude, pixels.
    pub fn level(&self) -> f64 {
        math::sqrt(0.5 * (self.sx * self.sx + self.sy * self.sy))
    }

    /// The same shape (anisotropy and slope) at the level `level`.
    #[must_use]
    pub fn at_level(&self, level: f64) -> Self {
        let k = level / self.level().max(1e-300);
        Self {
            sx: self.sx * k,
            sy: self.sy * k,
            beta: self.beta,
        }
    }

    /// Whether every star has the same isotropic noise.
    pub fn is_isotropic(&self) -> bool {
        self.sx == self.sy && self.beta == 0.0
    }
}

/// The fixed part of a diagnosis problem.
#[derive(Debug, Clone)]
pub struct Problem<'a> {
    /// The observations.
    pub data: &'a Dataset,
    /// Nominal (trusted) camera.
    pub nominal: Camera,
    /// The trusted model's free camera parameters.
    pub free: Vec<Param>,
    /// The trusted centroid noise, pixels.
    pub sigma0: f64,
    /// The noise of models without a noise effect (the trusted `σ0` on both axes, or a shape
    /// found by the noise effects at the level `σ0`).
    pub noise0: Noise,
    /// Dataset constants of the effects.
    pub ctx: Context,
    /// Per frame, per star: the weight of the star's likelihood (a Bayesian-bootstrap
    /// resample, [`select`](super::select)); `None`: every star 1.
    pub weights: Option<Vec<Vec<f64>>>,
    /// Threads of the held-out folds of one model ([`select`](super::select); 0: one a core).
    pub threads: usize,
    /// The interstar-angle screen of `data` through a camera, when the diagnosis has it (from
    /// its check for gross wrong identifications): the first step of the trusted model's robust
    /// calibration from that camera, which then need not screen the frames again.
    pub(crate) screened: Option<Screened<'a>>,
}

/// The flags of [`crate::attitude::screen_pairs`] on every frame of `data` through `camera`
/// ([`Problem::screened`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Screened<'a> {
    /// The frames screened.
    pub(crate) data: &'a Dataset,
    /// The camera they were screened through.
    pub(crate) camera: Camera,
    /// Per frame, per star: flagged.
    pub(crate) flags: &'a [Vec<bool>],
}

impl Screened<'_> {
    /// The flags, if they are those of the frames of `p` through `camera`.
    pub(crate) fn of(&self, p: &Problem, camera: &Camera) -> Option<&[Vec<bool>]> {
        (core::ptr::eq(self.data, p.data) && self.camera == *camera).then_some(self.flags)
    }
}

impl<'a> Problem<'a> {
    /// The problem of `data` against the trusted `nominal` camera with `free` parameters and
    /// centroid noise `sigma0` (pixels).
    pub fn new(
        data: &'a Dataset,
        nominal: Camera,
        free: Vec<Param>,
        sigma0: f64,
        site: Option<effects::Site>,
    ) -> Self {
        let ctx = data.context(&nominal, &free, site);
        Self {
            data,
            nominal,
            free,
            sigma0,
            noise0: Noise::isotropic(sigma0),
            ctx,
            weights: None,
            threads: 1,
            screened: None,
        }
    }

    /// Weight of star `i` of frame `k` (1 without weights).
    pub fn weight(&self, k: usize, i: usize) -> f64 {
        self.weights.as_ref().map_or(1.0, |w| w[k][i])
    }

    /// Magnitude of star `i` of frame `k` minus the dataset mean (0 when unknown).
    pub fn dmag(&self, k: usize, i: usize) -> f64 {
        self.data.frames[k].stars[i]
            .mag
            .map_or(0.0, |m| m - self.ctx.m_mean)
    }
}

/// Current estimate of every unknown.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// Per-frame attitudes.
    pub att: Vec<Quaternion>,
    /// Camera (the free parameters are estimated).
    pub camera: Camera,
    /// Effect parameters, concatenated in the spec's order (least-squares parameters only).
    pub theta: Vec<f64>,
    /// Per-frame plate scale `s_k` (0 without `frame_scale_variation`).
    pub local: Vec<f64>,
    /// Noise of the model (the problem's `noise0` unless a noise effect is in the model).
    pub noise: Noise,
    /// Mixture fraction of wrong identifications (0 without `misidentified_stars`).
    pub eps: f64,
    /// Per frame, per star: classified as a wrong identification.
    pub outlier: Vec<Vec<bool>>,
    /// The refraction zenith still has to be searched for (set when the effect is added).
    pub search_zenith: bool,
}

/// Which stars a fit uses.
#[derive(Debug, Clone, Copy)]
pub enum Subset<'a> {
    /// Every star of every frame.
    All,
    /// Whole frames (`true`: used).
    Frames(&'a [bool]),
    /// Single stars (`[frame][star]`, `true`: used).
    Stars(&'a [Vec<bool>]),
}

impl Subset<'_> {
    fn frame(&self, k: usize) -> bool {
        match self {
            Subset::All | Subset::Stars(_) => true,
            Subset::Frames(m) => m.get(k).copied().unwrap_or(false),
        }
    }
    fn star(&self, k: usize, i: usize) -> bool {
        match self {
            Subset::All | Subset::Frames(_) => true,
            Subset::Stars(m) => m.get(k).and_then(|f| f.get(i)).copied().unwrap_or(false),
        }
    }
}

/// Result of a fit.
#[derive(Debug, Clone)]
pub struct Fit {
    /// The estimate.
    pub state: State,
    /// 1-sigma of the globals (camera free parameters then effect parameters).
    pub sigma_globals: Vec<f64>,
    /// 1-sigma of each frame's scale (0 where it has none).
    pub sigma_local: Vec<f64>,
    /// `χ² = Σ (rx/σx)² + (ry/σy)²` over the used inlier stars under the model's noise.
    pub chi2: f64,
    /// Unweighted `Σ |r|²` over the used inlier stars, px².
    pub sum_sq: f64,
    /// Used stars.
    pub n_used: usize,
    /// Used stars classified inliers.
    pub n_inliers: usize,
    /// Their summed weight (`n_inliers` without weights).
    pub w_inliers: f64,
    /// Unknowns estimated (attitudes, frame scales and globals).
    pub n_unknowns: usize,
    /// Frame scales estimated.
    pub n_local: usize,
    /// Iterations.
    pub iterations: usize,
}

impl Fit {
    /// Degrees of freedom `2 n_inliers - unknowns` (at least 1; with weights, `2 Σw - u`).
    pub fn dof(&self) -> f64 {
        (2.0 * self.w_inliers - self.n_unknowns as f64).max(1.0)
    }

    /// The dispersion `χ²/ν`: the noise excess squared of what the model leaves.
    pub fn dispersion(&self) -> f64 {
        self.chi2 / self.dof()
    }

    /// RMS of the inlier residuals per axis, pixels.
    pub fn rms_px(&self) -> f64 {
        math::sqrt(self.sum_sq / (2.0 * self.w_inliers.max(1e-300)))
    }
}

/// Residual of one star with its Jacobians (attitude in columns 0-2, the frame's scale in 3).
struct Row {
    r: Vec2,
    /// The predicted pixel (`r` is the observed one minus it).
    px: Vec2,
    ja: Matrix2x4<f64>,
    jg: [Vec2; MAX_GLOBALS],
    /// The camera's pixel and Jacobians (a buffer).
    pj: PixelJacobian,
}

/// Smallest noise the noise effects estimate, pixels.
pub const SIGMA_FLOOR_PX: f64 = 1e-4;

/// Most globals a model may have.
pub const MAX_GLOBALS: usize = 32;

/// Largest magnitude slope `|β|` of the noise model (`σ` x20 per magnitude).
const BETA_MAX: f64 = 3.0;

/// The reweighting ends when the noise changes by less than this (relative; absolute for `β`):
/// far below its own uncertainty `1/√(2ν)`.
const IRLS_TOL: f64 = 1e-4;

/// The least squares end when the next step would gain less than this in `χ²` (`-2 ln L`
/// units), as the linearised model predicts it for the damped step and, when that is short,
/// for the undamped one ([`lm_tol`]): the statistics built on the fits are differences of order
/// 1, and Gauss-Newton converges only linearly on residuals this large (the neglected
/// second-order term), so chasing `1e-10` costs ten more iterations for nothing.
const LM_GAIN_TOL: f64 = 1e-5;

/// Marquardt's damping `λ` (relative to the diagonal) of a fit's first step: Gauss-Newton in
/// effect. The fits start near their minimum (the trusted fit's state, a model with one effect
/// more at zero, a held-out fold from the fit to all stars), where damping only slows the
/// ill-determined directions (the radial terms against the focal length, a detector tilt): at
/// the classic `1e-3` a fit needed two or three extra steps, and one with a detector tilt
/// stopped after a first step that gained less than the tolerance because it was damped,
/// reporting no improvement where the converged fit gains 0.9 in `χ²`.
const LM_LAMBDA_START: f64 = 1e-9;

/// The damping after a step that raised `χ²`: at least Marquardt's usual start, then x10.
const LM_LAMBDA_RETRY: f64 = 1e-3;

/// The smallest damping, also the "undamped" step of the convergence test (a positive floor
/// keeps a direction the stars do not determine from a singular solve).
const LM_LAMBDA_MIN: f64 = 1e-12;

/// The same, in the reweighting rounds before the noise has converged.
const IRLS_LM_GAIN_TOL: f64 = 1e-2;

/// Most reweighting rounds.
const MAX_IRLS: usize = 12;

fn n_globals(p: &Problem, spec: &Spec) -> usize {
    p.free.len()
        + spec
            .effects
            .iter()
            .map(|e| e.n_ls_params(&p.ctx))
            .sum::<usize>()
}

impl State {
    /// Initial state for `spec` from a state of a smaller spec (`from`, whose effects are a prefix
    /// of `spec`'s): the new effects start at zero, refraction at its nominal constant.
    pub fn extend(from: &State, from_spec: &Spec, spec: &Spec, p: &Problem) -> State {
        let mut s = from.clone();
        for e in &spec.effects[from_spec.effects.len()..] {
            match e {
                Effect::AtmosphericRefraction => {
                    // 58" (sea level, 10 C), zenith at the mean boresight until the search runs
                    s.theta.push(58.0 / crate::ARCSEC_PER_RAD);
                    s.search_zenith = p.ctx.site.is_none();
                    if p.ctx.site.is_none() {
                        let (ra, dec) = crate::vec_to_radec(&mean_boresight(&s.att));
                        s.theta.push(dec);
                        s.theta.push(ra);
                    }
                }
                Effect::MisidentifiedStars => s.eps = 0.01,
                Effect::FrameScaleVariation => s.local.iter_mut().for_each(|x| *x = 0.0),
                _ => {
                    for _ in 0..e.n_ls_params(&p.ctx) {
                        s.theta.push(0.0);
                    }
                }
            }
        }
        s
    }

    /// Offset of effect number `j` of `spec` in [`State::theta`].
    pub fn theta_offset(spec: &Spec, p: &Problem, j: usize) -> usize {
        spec.effects[..j]
            .iter()
            .map(|e| e.n_ls_params(&p.ctx))
            .sum()
    }
}

fn mean_boresight(att: &[Quaternion]) -> Vec3 {
    let mut b = Vec3::zeros();
    for q in att {
        b += q.to_dcm().transpose() * Vec3::z();
    }
    if b.norm() > 0.0 {
        b / b.norm()
    } else {
        Vec3::z()
    }
}

/// The zenith of frame `k` for the refraction parameters `th` (`[A]` or `[A, lat, lst0]`).
fn zenith(p: &Problem, th: &[f64], k: usize) -> Vec3 {
    let t = p.data.frames[k].time_s;
    match p.ctx.site {
        Some(site) => site.zenith(t.unwrap_or(0.0)),
        None => effects::fitted_zenith(th[1], th[2], t.map_or(0.0, |t| t - p.ctx.t0)),
    }
}

/// What the stars of frame `k` share in [`predict_into`]: the camera at the frame's
/// temperature, the attitude matrix and, with refraction, the zeniths its stars are refracted
/// toward, made once per frame.
struct FrameView {
    cam: Camera,
    a: Matrix3<f64>,
    refraction: Option<FrameRefraction>,
}

/// The refraction of a frame's stars ([`FrameView`]): the offset and number of the effect's
/// parameters `θ`, the zenith at `θ`, and (for a view of predictions with the Jacobians) at
/// `θ ± h e_c` for the central differences of each parameter's column (`h` =
/// [`refraction_step`]). The zenith depends on the frame's time and the parameters only, not on
/// the star: its sines and cosines, seven pairs a star with the Jacobians, are taken once a
/// frame.
struct FrameRefraction {
    off: usize,
    n: usize,
    z: Vec3,
    dz: Option<[(Vec3, Vec3); 3]>,
}

/// The step of the central difference of the refracted direction in parameter `c`.
fn refraction_step(c: usize) -> f64 {
    if c == 0 {
        1e-6
    } else {
        1e-5
    }
}

/// The zeniths of frame `k` at the refraction parameters `th` moved by `± h` in each
/// ([`FrameRefraction`]).
fn refraction_zeniths(p: &Problem, th: &[f64], k: usize) -> [(Vec3, Vec3); 3] {
    let mut t0 = [0.0; 3];
    t0[..th.len()].copy_from_slice(th);
    let mut dz = [(Vec3::zeros(), Vec3::zeros()); 3];
    for (c, d) in dz.iter_mut().enumerate().take(th.len()) {
        let h = refraction_step(c);
        let (mut tp, mut tm) = (t0, t0);
        tp[c] += h;
        tm[c] -= h;
        *d = (zenith(p, &tp, k), zenith(p, &tm, k));
    }
    dz
}

impl FrameView {
    /// The view of frame `k` under `spec` at `st`, for predictions with the Jacobians when `jac`
    /// (a view without serves them too, taking the refraction's zeniths star by star).
    fn new(p: &Problem, spec: &Spec, st: &State, k: usize, jac: bool) -> Self {
        let cam = match p.data.frames[k].temp_c {
            Some(t) => st.camera.at_temperature(t),
            None => st.camera,
        };
        let refraction = spec
            .effects
            .iter()
            .position(|e| *e == Effect::AtmosphericRefraction)
            .map(|j| {
                let off = State::theta_offset(spec, p, j);
                let n = Effect::AtmosphericRefraction.n_ls_params(&p.ctx);
                let th = &st.theta[off..off + n];
                FrameRefraction {
                    off,
                    n,
                    z: zenith(p, th, k),
                    dz: jac.then(|| refraction_zeniths(p, th, k)),
                }
            });
        FrameView {
            cam,
            a: st.att[k].to_dcm(),
            refraction,
        }
    }
}

impl Row {
    const ZERO: Row = Row {
        r: Vec2::new(0.0, 0.0),
        px: Vec2::new(0.0, 0.0),
        ja: Matrix2x4::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        jg: [Vec2::new(0.0, 0.0); MAX_GLOBALS],
        pj: PixelJacobian::ZERO,
    };
}

/// Predicted pixel of star `i` of frame `k`, and optionally its Jacobians (of the residual).
fn predict(
    p: &Problem,
    spec: &Spec,
    st: &State,
    k: usize,
    i: usize,
    jac: bool,
) -> Result<Row, Error> {
    let mut row = Row::ZERO;
    predict_into(
        p,
        spec,
        st,
        &FrameView::new(p, spec, st, k, jac),
        k,
        i,
        jac,
        &mut row,
    )?;
    Ok(row)
}

/// [`predict`] into `row`, with what the frame's stars share in `view`: the loops over many
/// stars call it with one `row` (a return by value copies the 600 bytes of its Jacobians, which
/// cost a quarter of a diagnosis). `row.ja` and the first [`n_globals`] columns of `row.jg`
/// must be zero on entry; `row.r` is written.
#[allow(
    clippy::too_many_arguments,
    reason = "the loop's state, passed to the inlined body"
)]
#[inline]
fn predict_into(
    p: &Problem,
    spec: &Spec,
    st: &State,
    view: &FrameView,
    k: usize,
    i: usize,
    jac: bool,
    row: &mut Row,
) -> Result<(), Error> {
    let fr = &p.data.frames[k];
    let star = &fr.stars[i];
    let mut v = star.inertial;
    if let Some(rf) = &view.refraction {
        v = effects::refract(&v, st.theta[rf.off], &rf.z).ok_or(Error::BehindCamera)?;
    }
    let a = view.a;
    let s = a * v;
    // the pixel alone when no Jacobian is wanted (the same operations give the same pixel)
    if jac {
        view.cam.vector_to_pixel_jac_into(&s, &mut row.pj)?;
    } else {
        row.pj.px = view.cam.vector_to_pixel(&s)?;
    }
    let pj = &row.pj;
    let mut px = pj.px;
    let nf = p.free.len();
    let at = At {
        temp_c: fr.temp_c,
        time_s: fr.time_s,
        mag: star.mag,
    };
    // effects' corrections (the model of `carried`): the observed pixel `x` of a star whose
    // camera pixel is `h` satisfies x = g + c(x), g = h + P(h) + s (h - c0), with c the linear
    // effects' correction at the pixel itself and P the sub-pixel phase of the camera pixel. The
    // prediction solves for x (Newton); the Jacobians are those of the implicit x:
    // ∂x = (I - ∂c/∂x)⁻¹ (∂g + ∂c|x), the chain factor of g being I + D + s I (D = ∂P/∂h). The
    // bases are never taken at the observed pixel: a correction c(x_obs) makes the residual
    // (I - C) n of the noise n, which a fit shrinks by choosing C, without the likelihood's
    // Jacobian |I - C| to pay for it (radial_high_order at 5-7 sigma on noise-only frames of
    // 3e4-1e5 stars, where a linear fit of the same residuals gives LRT 0.9).
    let mut off = nf;
    let mut basis = [Vec2::zeros(); 4];
    let mut dphase = Vec2::zeros(); // diagonal of D
    let mut local = false;
    let mut implicit = false;
    for e in &spec.effects {
        let n = e.n_ls_params(&p.ctx);
        match e.kind() {
            Kind::Linear if *e == Effect::PixelPhaseBias => {
                let m = e.basis(&p.ctx, &pj.px, &at, &mut basis);
                let th = &st.theta[off - nf..off - nf + m];
                for c in 0..m {
                    px += basis[c] * th[c];
                    if jac {
                        row.jg[off + c] = -basis[c];
                    }
                }
                dphase = effects::phase_gradient(&pj.px, th);
            }
            Kind::Linear => implicit = true,
            Kind::Local => local = true,
            _ => {}
        }
        off += n;
    }
    // the frame's plate scale multiplies the camera's image offset: c + (1 + s)(h - c); it moves
    // with the attitude and camera, chain factor (1 + s)
    let mut scale = 0.0;
    if local {
        let d = Vec2::new(pj.px.x - p.ctx.x0, pj.px.y - p.ctx.y0);
        scale = st.local[k];
        px += d * scale;
        if jac {
            row.ja[(0, 3)] = -d.x;
            row.ja[(1, 3)] = -d.y;
        }
    }
    // x = g + c(x) by Newton from g + c(g), as `carried` applies the effects
    let mut inv = nalgebra::Matrix2::identity();
    if implicit {
        let mut jg = if jac { Some(&mut row.jg) } else { None };
        let (x, i) = effects::solve_observed(px, NEWTON_TOL_PX, SOLVE_WHAT, |x, d| {
            correction(p, spec, st, &at, x, d, jg.as_deref_mut())
        })?;
        inv = i;
        px = x;
    }
    if jac {
        let chain =
            nalgebra::Matrix2::new(1.0 + dphase.x + scale, 0.0, 0.0, 1.0 + dphase.y + scale);
        let dpx_ds = chain * pj.dpx_ds;
        let jatt = -(dpx_ds * crate::quat::skew(&s));
        row.ja.fixed_columns_mut::<3>(0).copy_from(&jatt);
        for (c, q) in p.free.iter().enumerate() {
            row.jg[c] = -(chain * pj.dpx_dp.column(q.index()));
        }
        if let Some(rf) = &view.refraction {
            // numerical derivative of the refracted direction (central differences)
            let a0 = st.theta[rf.off];
            let dz = rf
                .dz
                .unwrap_or_else(|| refraction_zeniths(p, &st.theta[rf.off..rf.off + rf.n], k));
            for (c, (zp, zm)) in dz.iter().enumerate().take(rf.n) {
                let h = refraction_step(c);
                let (ap, am) = if c == 0 { (a0 + h, a0 - h) } else { (a0, a0) };
                let vp = effects::refract(&star.inertial, ap, zp).ok_or(Error::BehindCamera)?;
                let vm = effects::refract(&star.inertial, am, zm).ok_or(Error::BehindCamera)?;
                let dv = (vp - vm) / (2.0 * h);
                row.jg[nf + rf.off + c] = -(dpx_ds * (a * dv));
            }
        }
        if implicit {
            // every column through the implicit function: (I - C)⁻¹
            let ja = row.ja;
            row.ja = inv * ja;
            for g in row.jg.iter_mut().take(n_globals(p, spec).min(MAX_GLOBALS)) {
                *g = inv * *g;
            }
        }
    }
    row.px = px;
    row.r = star.px - px;
    Ok(())
}

/// Every star's predicted pixel and Jacobians (before the whitening) at one state of one model,
/// for the first build of the normal equations of fits that start there: the held-out folds
/// start from the fit to all stars, the gap's replicas from the trusted fit. A prediction does
/// not depend on the observed pixels, the noise or the weights
/// (`the_prediction_does_not_depend_on_the_observation`), so the rows serve any problem with the
/// same stars (the replicas move only the observed pixels), and a build from them gives the
/// same sums as one that predicts: the residual is taken against the problem's own pixel, the
/// whitening and the sums are the build's. They are used only at the state they were made for,
/// under a model that predicts as theirs (the same but for the noise and the outlier mixture,
/// [`Spec::predicts_as`]: a noise effect's first build starts from the rows of the model it
/// joins) and the same free camera parameters (`Rows::serves`); a star that could not be
/// predicted there is predicted again (and gives its error in the build).
#[derive(Debug)]
pub struct Rows {
    spec: Spec,
    free: Vec<Param>,
    att: Vec<Quaternion>,
    camera: Camera,
    theta: Vec<f64>,
    local: Vec<f64>,
    /// Columns of the globals kept a star.
    nglob: usize,
    /// Index of each frame's first star.
    start: Vec<usize>,
    /// Per star: predicted pixel and attitude/scale columns (`None`: not predicted).
    stars: Vec<Option<(Vec2, Matrix2x4<f64>)>>,
    /// Per star, `nglob` columns of the globals.
    jg: Vec<Vec2>,
}

impl Rows {
    /// The rows of every star of `p` under `spec` at `st`.
    pub fn at(p: &Problem, spec: &Spec, st: &State) -> Rows {
        let mut out = Rows::recording(p, spec, st, None);
        for fr in &p.data.frames {
            out.start.push(out.stars.len());
            (0..fr.stars.len()).for_each(|_| out.push_none());
        }
        out.complete(p, spec, st);
        out
    }

    /// Rows of `spec` at `st` without stars yet, for [`Rows::at`] or a build of the normal
    /// equations to fill star by star ([`normal_equations`]); the vectors of `reuse` (rows no
    /// longer wanted) are kept for it, not their contents.
    fn recording(p: &Problem, spec: &Spec, st: &State, reuse: Option<Rows>) -> Rows {
        let nglob = n_globals(p, spec).min(MAX_GLOBALS);
        if let Some(mut r) = reuse {
            r.spec.clone_from(spec);
            r.free.clone_from(&p.free);
            r.att.clone_from(&st.att);
            r.camera = st.camera;
            r.theta.clone_from(&st.theta);
            r.local.clone_from(&st.local);
            r.nglob = nglob;
            r.start.clear();
            r.stars.clear();
            r.jg.clear();
            return r;
        }
        let n = p.data.n_stars();
        Rows {
            spec: spec.clone(),
            free: p.free.clone(),
            att: st.att.clone(),
            camera: st.camera,
            theta: st.theta.clone(),
            local: st.local.clone(),
            nglob,
            start: Vec::with_capacity(p.data.frames.len()),
            stars: Vec::with_capacity(n),
            jg: Vec::with_capacity(n * nglob),
        }
    }

    /// The next star: its pixel and columns from `row` as [`predict_into`] left them.
    #[inline]
    fn push(&mut self, row: &Row) {
        self.stars.push(Some((row.px, row.ja)));
        self.jg.extend_from_slice(&row.jg[..self.nglob]);
    }

    /// The next star, not predicted.
    #[inline]
    fn push_none(&mut self) {
        self.stars.push(None);
        self.jg
            .extend(core::iter::repeat_n(Vec2::zeros(), self.nglob));
    }

    /// Predicts the stars the rows do not hold (those a build skipped: outliers, stars outside
    /// its subset), so that they are [`Rows::at`] of the state they serve, `st`. A star that
    /// cannot be predicted stays without its rows, as in [`Rows::at`].
    fn complete(&mut self, p: &Problem, spec: &Spec, st: &State) {
        let mut row = Row::ZERO;
        for (k, fr) in p.data.frames.iter().enumerate() {
            let Some(&s) = self.start.get(k) else {
                return;
            };
            let mut view = None;
            for i in 0..fr.stars.len() {
                if !matches!(self.stars.get(s + i), Some(None)) {
                    continue;
                }
                let view = view.get_or_insert_with(|| FrameView::new(p, spec, st, k, true));
                row.ja = Matrix2x4::zeros();
                row.jg[..self.nglob].fill(Vec2::zeros());
                if predict_into(p, spec, st, view, k, i, true, &mut row).is_ok() {
                    self.stars[s + i] = Some((row.px, row.ja));
                    let j = (s + i) * self.nglob;
                    self.jg[j..j + self.nglob].copy_from_slice(&row.jg[..self.nglob]);
                }
            }
        }
    }

    /// Whether the rows serve `p` under `spec` at `st` (a build of its normal equations, its
    /// residuals): made at `st` under a model that predicts as `spec` ([`Spec::predicts_as`]),
    /// with `p`'s free camera parameters, for as many frames.
    pub(crate) fn serves(&self, p: &Problem, spec: &Spec, st: &State) -> bool {
        self.made_for(p, st) && self.spec.predicts_as(spec) && self.theta == st.theta
    }

    /// Whether the rows were made for `p`'s frames and free camera parameters at `st`'s
    /// attitudes, camera and frame-local parameters (what [`Rows::serves`] and [`Rows::joins`]
    /// both ask; the effects' parameters each compare in its own way).
    fn made_for(&self, p: &Problem, st: &State) -> bool {
        self.start.len() == p.data.frames.len()
            && self.free == p.free
            && self.att == st.att
            && self.camera == st.camera
            && self.local == st.local
    }

    /// The effect `e` when the rows serve the first build of a model that joins `e` to theirs at
    /// `e`'s start (a candidate's fit from the model it is added to): `spec` predicts as the
    /// rows' model followed by `e`, a linear effect taken at the observed pixel
    /// ([`correction`]), and `st` is the rows' state with `e`'s parameters after theirs, all
    /// zero. Each star's prediction is then the rows' but for `e`'s columns and, when the rows'
    /// model has no such effect, the effects' implicit solve, which [`Source::fill`] makes
    /// as [`predict_into`] does.
    fn joins(&self, p: &Problem, spec: &Spec, st: &State) -> Option<Effect> {
        let shaping = |e: &&Effect| e.shapes_prediction();
        let mut before = spec.effects.iter().filter(shaping);
        let e = *before.next_back()?;
        let same = before.eq(self.spec.effects.iter().filter(shaping));
        let pos = spec.effects.iter().position(|x| *x == e)?;
        let nt = self.theta.len();
        (e.implicit()
            && same
            && self.made_for(p, st)
            && self.nglob == n_globals(p, &self.spec)
            && n_globals(p, spec) <= MAX_GLOBALS
            && State::theta_offset(spec, p, pos) == nt
            && st.theta.len() == nt + e.n_ls_params(&p.ctx)
            && st.theta[..nt] == self.theta[..]
            && st.theta[nt..].iter().all(|&t| t == 0.0))
        .then_some(e)
    }

    /// Every star's residual (observed minus predicted pixel, [`residuals`]'s values) for the
    /// problem `p` they were made for, by frame; `None` when some star could not be predicted
    /// (for [`residuals`] to name the error).
    pub fn residuals(&self, p: &Problem) -> Option<Vec<Vec<Vec2>>> {
        if self.start.len() != p.data.frames.len() {
            return None;
        }
        let mut out = Vec::with_capacity(p.data.frames.len());
        for (fr, &s) in p.data.frames.iter().zip(&self.start) {
            let rows = self.stars.get(s..s + fr.stars.len())?;
            let f: Option<Vec<Vec2>> = fr
                .stars
                .iter()
                .zip(rows)
                .map(|(star, row)| row.as_ref().map(|(px, _)| star.px - px))
                .collect();
            out.push(f?);
        }
        Some(out)
    }

    /// Star `i` of frame `k` into `row` (its residual against `observed`); `false` when the rows
    /// do not hold it.
    fn fill(&self, k: usize, i: usize, observed: &Vec2, row: &mut Row) -> bool {
        let Some(&s) = self.start.get(k) else {
            return false;
        };
        let end = self.start.get(k + 1).copied().unwrap_or(self.stars.len());
        if s + i >= end {
            return false;
        }
        let j = (s + i) * self.nglob;
        let (Some(&Some((px, ja))), Some(jg)) =
            (self.stars.get(s + i), self.jg.get(j..j + self.nglob))
        else {
            return false;
        };
        row.px = px;
        row.r = observed - px;
        row.ja = ja;
        row.jg[..self.nglob].copy_from_slice(jg);
        true
    }
}

/// Newton's tolerance on the predicted pixel, pixels ([`effects::solve_observed`]).
const NEWTON_TOL_PX: f64 = 1e-10;

/// What the effects' Newton solve is named in its error of no convergence.
const SOLVE_WHAT: &str = "the effects' correction, camera to observed pixel";

/// The linear effects' correction `c(x) = Σ B(x) θ` at pixel `x` (all but the sub-pixel phase,
/// which is taken at the camera pixel) with `∂c/∂x` ([`Effect::add_to`]; zero without
/// `dc_dx`); with `jg`, also writes each parameter's column `-B(x)` of
/// the residual's Jacobian.
fn correction(
    p: &Problem,
    spec: &Spec,
    st: &State,
    at: &At,
    x: &Vec2,
    dc_dx: bool,
    mut jg: Option<&mut [Vec2; MAX_GLOBALS]>,
) -> (Vec2, nalgebra::Matrix2<f64>) {
    let nf = p.free.len();
    let mut off = nf;
    let mut c = Vec2::zeros();
    let mut jc = nalgebra::Matrix2::zeros();
    let mut b = [Vec2::zeros(); 4];
    for e in &spec.effects {
        let n = e.n_ls_params(&p.ctx);
        if e.implicit() {
            let th = &st.theta[off - nf..off - nf + n];
            let m = e.add_to(&p.ctx, x, at, th, &mut c, dc_dx.then_some(&mut jc), &mut b);
            if let Some(g) = jg.as_deref_mut() {
                for k in 0..m {
                    g[off + k] = -b[k];
                }
            }
        }
        off += n;
    }
    (c, jc)
}

/// Pixel residuals of every star of every frame under `st`.
pub fn residuals(p: &Problem, spec: &Spec, st: &State) -> Result<Vec<Vec<Vec2>>, Error> {
    let mut out: Vec<Vec<Vec2>> = p
        .data
        .frames
        .iter()
        .map(|fr| Vec::with_capacity(fr.stars.len()))
        .collect();
    each_residual(p, spec, st, Subset::All, |k, _, r| out[k].push(r))?;
    Ok(out)
}

/// Pixel residual of star `i` of frame `k` under `st` (a leave-one-out fold's held-out star).
pub fn residual(p: &Problem, spec: &Spec, st: &State, k: usize, i: usize) -> Result<Vec2, Error> {
    if p.data.frames.get(k).is_none_or(|f| i >= f.stars.len()) {
        return Err(Error::InvalidParameter {
            name: "star",
            reason: "no such star in the data",
        });
    }
    Ok(predict(p, spec, st, k, i, false)?.r)
}

/// Pixel residuals under `st` of the stars in `subset` (`None` for the others, which are not
/// predicted): what a held-out evaluation needs of a fold, without predicting the stars the
/// fold trained on. A star of the subset that cannot be predicted is the error.
pub fn residuals_in(
    p: &Problem,
    spec: &Spec,
    st: &State,
    subset: Subset,
) -> Result<Vec<Vec<Option<Vec2>>>, Error> {
    let mut out: Vec<Vec<Option<Vec2>>> = p
        .data
        .frames
        .iter()
        .map(|fr| vec![None; fr.stars.len()])
        .collect();
    each_residual(p, spec, st, subset, |k, i, r| out[k][i] = Some(r))?;
    Ok(out)
}

/// Predicts the stars of `subset` under `st` without Jacobians, frame by frame and star by star,
/// handing each residual to `f(k, i, r)`: the loop of [`residuals`] and [`residuals_in`]. One
/// row for all stars and one view a frame (`predict` makes both for its star); without
/// Jacobians `predict_into` writes only the row's pixels.
fn each_residual(
    p: &Problem,
    spec: &Spec,
    st: &State,
    subset: Subset,
    mut f: impl FnMut(usize, usize, Vec2),
) -> Result<(), Error> {
    let mut row = Row::ZERO;
    for (k, fr) in p.data.frames.iter().enumerate() {
        if !subset.frame(k) {
            continue;
        }
        let view = FrameView::new(p, spec, st, k, false);
        for i in 0..fr.stars.len() {
            if subset.star(k, i) {
                predict_into(p, spec, st, &view, k, i, false, &mut row)?;
                f(k, i, row.r);
            }
        }
    }
    Ok(())
}

/// Per-axis 1-sigma of star `i` of frame `k` under the state's noise, pixels.
pub fn star_sigma(p: &Problem, st: &State, k: usize, i: usize) -> Vec2 {
    st.noise.sigma(p.dmag(k, i))
}

/// `-2 ln` of the likelihood of one star's residual `r` with per-axis 1-sigma `sig` under the
/// mixture fraction `eps` of wrong identifications (uniform over `area`).
pub fn nll_star(r: &Vec2, sig: &Vec2, eps: f64, area: f64) -> f64 {
    let chi2 = (r.x / sig.x) * (r.x / sig.x) + (r.y / sig.y) * (r.y / sig.y);
    let ln_norm = math::ln(2.0 * PI * sig.x * sig.y);
    if eps > 0.0 {
        // log-sum-exp of the two components; the Gaussian density is
        // exp(-chi2/2) / (2 pi sx sy)
        let lg = math::ln(1.0 - eps) - 0.5 * chi2 - ln_norm;
        let lo = math::ln(eps / area);
        let m = lg.max(lo);
        -2.0 * (m + math::ln(math::exp(lg - m) + math::exp(lo - m)))
    } else {
        chi2 + 2.0 * ln_norm
    }
}

/// Whether a residual is more likely a wrong identification than a good star under the noise
/// `sig` and the mixture fraction `eps` (never without the mixture).
pub fn is_outlier(r: &Vec2, sig: &Vec2, eps: f64, area: f64) -> bool {
    if eps <= 0.0 {
        return false;
    }
    let chi2 = (r.x / sig.x) * (r.x / sig.x) + (r.y / sig.y) * (r.y / sig.y);
    let lg = math::ln(1.0 - eps) - 0.5 * chi2 - math::ln(2.0 * PI * sig.x * sig.y);
    let lo = math::ln(eps / area);
    lo > lg
}

/// Options of [`fit`].
#[derive(Debug, Clone, Copy)]
pub struct FitOptions {
    /// Estimate the globals (`false`: attitudes and frame scales only).
    pub globals: bool,
    /// Maximum iterations.
    pub max_iterations: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            globals: true,
            max_iterations: 40,
        }
    }
}

/// Fits `spec` to the stars of `subset`, starting from `init`.
pub fn fit(
    p: &Problem,
    spec: &Spec,
    subset: Subset,
    init: &State,
    opts: &FitOptions,
) -> Result<Fit, Error> {
    fit_from(p, spec, subset, init, opts, None)
}

/// [`fit`], its first normal equations built from `rows` where they serve ([`Rows`]): the same
/// fit.
pub fn fit_from(
    p: &Problem,
    spec: &Spec,
    subset: Subset,
    init: &State,
    opts: &FitOptions,
    rows: Option<&Rows>,
) -> Result<Fit, Error> {
    fit_kept(p, spec, subset, init, opts, rows, false).map(|(fit, _)| fit)
}

/// [`fit_from`], with `keep` also the rows of every star at the fit's end state ([`Rows::at`]
/// there: from its last build that predicted, the stars it skipped predicted), or `None` when
/// no build predicted there (`rows` served the end). The rounds of a fit (the classification of
/// the outliers, the reweighting for the noise) start from the rows of the round before and take
/// their residuals from them, where each predicted every star at the same state once more.
pub(crate) fn fit_kept(
    p: &Problem,
    spec: &Spec,
    subset: Subset,
    init: &State,
    opts: &FitOptions,
    rows: Option<&Rows>,
    keep: bool,
) -> Result<(Fit, Option<Rows>), Error> {
    let mut st = init.clone();
    let mixture = spec.has(Kind::Mixture);
    // the builds keep their rows when the caller wants them or later rounds start from them
    let record = keep || mixture || (spec.has(Kind::Noise) && opts.globals);
    let area = p.ctx.width * p.ctx.height;
    if spec.has(Kind::Noise) {
        // start from the current noise, restricted to what the effects free
        let (_, aniso, mag) = effects::noise_flags(&spec.effects);
        if !aniso {
            let l = st.noise.level();
            st.noise.sx = l;
            st.noise.sy = l;
        }
        if !mag {
            st.noise.beta = 0.0;
        }
    } else {
        st.noise = p.noise0;
    }
    if !spec.has(Kind::Local) {
        st.local.iter_mut().for_each(|x| *x = 0.0);
    }
    if st.search_zenith && opts.globals {
        search_zenith(p, spec, subset, &mut st)?;
        st.search_zenith = false;
    }
    if !mixture {
        st.eps = 0.0;
        for f in &mut st.outlier {
            f.fill(false);
        }
    }
    let (mut fit, mut own) = lm_tol(p, spec, subset, &st, opts, LM_GAIN_TOL, rows, record)?;
    if mixture {
        // classification EM; start by flagging gross outliers (10x the median residual, and
        // 5 sigma) so that a few wrong stars do not drag the attitudes of their frames
        st = fit.state.clone();
        let res = residuals_at(p, spec, &st, &mut own, rows)?;
        let mut norms: Vec<f64> = Vec::new();
        for (k, f) in res.iter().enumerate() {
            for (i, r) in f.iter().enumerate() {
                if subset.frame(k) && subset.star(k, i) {
                    norms.push(r.norm());
                }
            }
        }
        norms.sort_by(f64::total_cmp);
        let med = norms.get(norms.len() / 2).copied().unwrap_or(0.0);
        let gross = (10.0 * med).max(5.0 * st.noise.level());
        for (k, f) in res.iter().enumerate() {
            for (i, r) in f.iter().enumerate() {
                st.outlier[k][i] = r.norm() > gross;
            }
        }
        for _ in 0..10 {
            let from = start_rows(p, own.as_ref(), rows, spec, &st);
            let (f, o) = lm_tol(p, spec, subset, &st, opts, LM_GAIN_TOL, from, record)?;
            fit = f;
            latest(p, &mut own, o, spec, &fit.state);
            st = fit.state.clone();
            let res = residuals_at(p, spec, &st, &mut own, rows)?;
            let mut n_out = 0.0;
            let mut n = 0.0;
            let mut changed = false;
            for (k, f) in res.iter().enumerate() {
                for (i, r) in f.iter().enumerate() {
                    let o = is_outlier(r, &star_sigma(p, &st, k, i), st.eps, area);
                    if subset.frame(k) && subset.star(k, i) {
                        let w = p.weight(k, i);
                        n += w;
                        n_out += if o { w } else { 0.0 };
                    }
                    changed |= o != st.outlier[k][i];
                    st.outlier[k][i] = o;
                }
            }
            if opts.globals {
                st.eps = ((n_out + 0.5) / (n + 1.0)).clamp(1e-6, 0.5);
            }
            if !changed {
                break;
            }
        }
        let from = start_rows(p, own.as_ref(), rows, spec, &st);
        let (f, o) = lm_tol(p, spec, subset, &st, opts, LM_GAIN_TOL, from, record)?;
        fit = f;
        latest(p, &mut own, o, spec, &fit.state);
    }
    if spec.has(Kind::Noise) && opts.globals {
        // iteratively reweighted least squares: the noise from the residuals, the fit with
        // the noise's weights, until the noise no longer changes
        let (_, aniso, mag_free) = effects::noise_flags(&spec.effects);
        let reweight = aniso || mag_free;
        // the last estimates (ln sx, ln sy, beta) since an extrapolation: the reweighting
        // converges linearly, at rates up to 0.9 when the fit trades residuals between groups of
        // stars, so every third estimate is extrapolated by Aitken's delta-squared process
        let mut hist: Vec<[f64; 3]> = Vec::new();
        for round in 0..MAX_IRLS {
            let old = fit.state.noise;
            let res = residuals_at(p, spec, &fit.state, &mut own, rows)?;
            let mut new = noise_of(p, spec, subset, &fit, &res);
            if reweight {
                hist.push([math::ln(new.sx), math::ln(new.sy), new.beta]);
                if hist.len() == 3 {
                    let mut x = hist[2];
                    for c in 0..3 {
                        let d1 = hist[1][c] - hist[0][c];
                        let d2 = hist[2][c] - hist[1][c];
                        let r = if d1 == 0.0 { 0.0 } else { d2 / d1 };
                        if r > 0.0 && r < 0.95 {
                            x[c] = hist[2][c] + d2 * r / (1.0 - r);
                        }
                    }
                    new = Noise {
                        sx: math::exp(x[0]).max(SIGMA_FLOOR_PX),
                        sy: math::exp(x[1]).max(SIGMA_FLOOR_PX),
                        beta: if mag_free {
                            x[2].clamp(-BETA_MAX, BETA_MAX)
                        } else {
                            0.0
                        },
                    };
                    hist.clear();
                }
            }
            let change = (new.sx / old.sx - 1.0)
                .abs()
                .max((new.sy / old.sy - 1.0).abs())
                .max((new.beta - old.beta).abs());
            if !reweight {
                // equal weights: the least squares do not depend on the level; rescale
                let k2 = (old.sx / new.sx) * (old.sx / new.sx);
                fit.chi2 *= k2;
                let k = new.sx / old.sx;
                fit.sigma_globals.iter_mut().for_each(|s| *s *= k);
                fit.sigma_local.iter_mut().for_each(|s| *s *= k);
                fit.state.noise = new;
                break;
            }
            let mut s2 = fit.state.clone();
            s2.noise = new;
            // the weights move again after this fit unless the noise has converged: a rough fit
            // until then
            let last = change < IRLS_TOL || round + 1 == MAX_IRLS;
            let tol = if last { LM_GAIN_TOL } else { IRLS_LM_GAIN_TOL };
            let from = start_rows(p, own.as_ref(), rows, spec, &s2);
            let (f, o) = lm_tol(p, spec, subset, &s2, opts, tol, from, record)?;
            fit = f;
            latest(p, &mut own, o, spec, &fit.state);
            if change < IRLS_TOL {
                break;
            }
        }
    }
    if !keep {
        return Ok((fit, None));
    }
    let mut own = own.filter(|r| r.serves(p, spec, &fit.state));
    if let Some(r) = own.as_mut() {
        r.complete(p, spec, &fit.state);
    }
    Ok((fit, own))
}

/// After a round of [`fit_kept`] that ended at `st`: its rows `new` where it recorded them, else
/// the rows of the round before where they still serve (the round took no step from them).
fn latest(p: &Problem, own: &mut Option<Rows>, new: Option<Rows>, spec: &Spec, st: &State) {
    if new.is_some() || !own.as_ref().is_some_and(|r| r.serves(p, spec, st)) {
        *own = new;
    }
}

/// The rows a round of [`fit_kept`] starts from at `st`: those of the round before (`own`) or
/// the fit's own `rows`, whichever serve.
fn start_rows<'a>(
    p: &Problem,
    own: Option<&'a Rows>,
    rows: Option<&'a Rows>,
    spec: &Spec,
    st: &State,
) -> Option<&'a Rows> {
    own.filter(|r| r.serves(p, spec, st))
        .or_else(|| rows.filter(|r| r.serves(p, spec, st)))
}

/// Every star's residual at `st` ([`residuals`]), from the rows that serve it (`own`, completed
/// for the stars its builds skipped, or `rows`) when they hold every star.
fn residuals_at(
    p: &Problem,
    spec: &Spec,
    st: &State,
    own: &mut Option<Rows>,
    rows: Option<&Rows>,
) -> Result<Vec<Vec<Vec2>>, Error> {
    match own.as_mut().filter(|r| r.serves(p, spec, st)) {
        Some(r) => {
            r.complete(p, spec, st);
            residuals_from(p, spec, st, Some(r))
        }
        None => residuals_from(p, spec, st, rows),
    }
}

/// Every star's residual at `st` ([`residuals`]'s values), from `rows` when they serve `st`
/// and hold every star ([`Rows::residuals`]), else predicted.
pub(crate) fn residuals_from(
    p: &Problem,
    spec: &Spec,
    st: &State,
    rows: Option<&Rows>,
) -> Result<Vec<Vec<Vec2>>, Error> {
    match rows
        .filter(|r| r.serves(p, spec, st))
        .and_then(|r| r.residuals(p))
    {
        Some(res) => Ok(res),
        None => residuals(p, spec, st),
    }
}

/// Maximum-likelihood noise of the model's noise effects from the residuals of `fit` (inliers
/// of `subset`), with the degrees-of-freedom correction: `σ² = Σ r²/g² / ν` (`ν = 2n - u` for
/// one level, `ν/2` per axis for two), `g = e^{β Δm}`; `β` by Newton's method on the convex
/// profile likelihood `ν_x ln σx²(β) + ν_y ln σy²(β) + 4 β Σ Δm` on `|β| <= 3`. Parameters the
/// effects do not free are those of the trusted noise (`σ0` on both axes, `β = 0`).
pub fn estimate_noise(p: &Problem, spec: &Spec, subset: Subset, fit: &Fit) -> Result<Noise, Error> {
    Ok(noise_of(
        p,
        spec,
        subset,
        fit,
        &residuals(p, spec, &fit.state)?,
    ))
}

/// [`estimate_noise`] from every star's residual at the fit, `res`.
fn noise_of(p: &Problem, spec: &Spec, subset: Subset, fit: &Fit, res: &[Vec<Vec2>]) -> Noise {
    let (level, aniso, mag) = effects::noise_flags(&spec.effects);
    let st = &fit.state;
    // (w rx², w ry², Δm, w) of the inliers used
    let mut items: Vec<(f64, f64, f64, f64)> = Vec::new();
    for (k, f) in res.iter().enumerate() {
        if !subset.frame(k) {
            continue;
        }
        for (i, r) in f.iter().enumerate() {
            if subset.star(k, i) && !st.outlier[k][i] {
                let w = p.weight(k, i);
                items.push((w * r.x * r.x, w * r.y * r.y, p.dmag(k, i), w));
            }
        }
    }
    let nu = fit.dof();
    let sums = |beta: f64| {
        let mut ax = 0.0;
        let mut ay = 0.0;
        for &(x2, y2, dm, _) in &items {
            let w = if beta == 0.0 {
                1.0
            } else {
                math::exp(-2.0 * beta * dm)
            };
            ax += x2 * w;
            ay += y2 * w;
        }
        (ax, ay)
    };
    let sum_dm: f64 = items.iter().map(|t| t.2 * t.3).sum();
    let beta = if mag {
        profile_slope(&items, aniso, sum_dm, st.noise.beta)
    } else {
        0.0
    };
    let (ax, ay) = sums(beta);
    let floor = SIGMA_FLOOR_PX;
    let (sx, sy) = if aniso {
        (
            math::sqrt(ax / (0.5 * nu)).max(floor),
            math::sqrt(ay / (0.5 * nu)).max(floor),
        )
    } else if level {
        let s = math::sqrt((ax + ay) / nu).max(floor);
        (s, s)
    } else {
        (p.sigma0, p.sigma0)
    };
    Noise { sx, sy, beta }
}

/// The noise parameters a model's noise effects estimate, with their 1-sigma: `(name, value,
/// sigma)` for `e` (`sigma_px` at the mean magnitude for `centroid_noise`; `sigma_x_px`,
/// `sigma_y_px` for `anisotropic_noise`; `sigma_px` and `beta_per_mag` for
/// `noise_vs_magnitude`). Levels: `σ/√(2ν)` (`σ/√ν` per axis); slope: `1/√(4 Σ Δm²)` (the
/// Fisher information of `ln σ`, 2 per coordinate).
pub fn noise_params(p: &Problem, fit: &Fit, e: Effect) -> Vec<(&'static str, f64, f64)> {
    let nz = fit.state.noise;
    let nu = fit.dof();
    match e {
        Effect::CentroidNoise => {
            let s = nz.level();
            alloc::vec![("sigma_px", s, s / math::sqrt(2.0 * nu))]
        }
        Effect::AnisotropicNoise => alloc::vec![
            ("sigma_x_px", nz.sx, nz.sx / math::sqrt(nu)),
            ("sigma_y_px", nz.sy, nz.sy / math::sqrt(nu)),
        ],
        Effect::NoiseVsMagnitude => {
            let mut s_dm2 = 0.0;
            for (k, f) in p.data.frames.iter().enumerate() {
                for i in 0..f.stars.len() {
                    if !fit.state.outlier[k][i] {
                        let d = p.dmag(k, i);
                        s_dm2 += p.weight(k, i) * d * d;
                    }
                }
            }
            let s = nz.level();
            alloc::vec![
                ("sigma_px", s, s / math::sqrt(2.0 * nu)),
                (
                    "beta_per_mag",
                    nz.beta,
                    1.0 / math::sqrt((4.0 * s_dm2).max(1e-300))
                ),
            ]
        }
        _ => Vec::new(),
    }
}

/// The magnitude slope `β` that minimises the profile `-2 ln L` (ML plug-in of the levels)
/// `f(β) = Σ_j w_j ln A_j(β) + 4 β Σ Δm`, `A_j = Σ_i r_ij² e^{-2β Δm_i}` over the groups `j`
/// (the two axes with `w = n` each, or both together with `w = 2n`). Each `ln A_j` is convex in
/// `β` (Cauchy-Schwarz: `A'' A >= A'²`), so Newton's method with a backtracking line search
/// (Armijo; Nocedal & Wright, *Numerical Optimization*, 2006, §3.1) from `start` converges to
/// the minimum; `β` is kept to `|β| <= 3`.
fn profile_slope(items: &[(f64, f64, f64, f64)], aniso: bool, sum_dm: f64, start: f64) -> f64 {
    let n: f64 = items.iter().map(|t| t.3).sum();
    // f, f', f'' at b
    let eval = |b: f64| -> (f64, f64, f64) {
        let mut g = [[0.0f64; 3]; 2];
        for &(x2, y2, dm, _) in items {
            let e = math::exp(-2.0 * b * dm);
            for (j, q) in [x2, y2].into_iter().enumerate() {
                let j = if aniso { j } else { 0 };
                g[j][0] += q * e;
                g[j][1] += -2.0 * q * dm * e;
                g[j][2] += 4.0 * q * dm * dm * e;
            }
        }
        let groups: &[([f64; 3], f64)] = if aniso {
            &[(g[0], n), (g[1], n)]
        } else {
            &[(g[0], 2.0 * n)]
        };
        let (mut f, mut d1, mut d2) = (4.0 * b * sum_dm, 4.0 * sum_dm, 0.0);
        for (a, w) in groups {
            if !(a[0] > 0.0) {
                return (f64::INFINITY, 0.0, 0.0);
            }
            f += w * math::ln(a[0]);
            d1 += w * a[1] / a[0];
            d2 += w * (a[2] * a[0] - a[1] * a[1]) / (a[0] * a[0]);
        }
        (f, d1, d2)
    };
    let mut b = start.clamp(-BETA_MAX, BETA_MAX);
    let (mut f, mut d1, mut d2) = eval(b);
    for _ in 0..100 {
        if !(d2 > 0.0) || !f.is_finite() {
            break;
        }
        let step = -d1 / d2;
        let mut t = 1.0;
        let mut moved = false;
        for _ in 0..60 {
            let nb = (b + t * step).clamp(-BETA_MAX, BETA_MAX);
            let (nf, n1, n2) = eval(nb);
            if nf <= f + 1e-4 * (nb - b) * d1 {
                moved = (nb - b).abs() > 1e-13;
                b = nb;
                (f, d1, d2) = (nf, n1, n2);
                break;
            }
            t *= 0.5;
        }
        if !moved {
            break;
        }
    }
    b
}

/// Coarse search for the zenith of the refraction effect: for each direction of a 10° x 15°
/// grid, the refraction constant that best explains the residuals of the current model once each
/// frame's attitude has absorbed what it can (the displacement field projected out of the span
/// of the frame's three attitude columns); the best direction starts the least squares.
fn search_zenith(p: &Problem, spec: &Spec, subset: Subset, st: &mut State) -> Result<(), Error> {
    if p.ctx.site.is_some() {
        return Ok(());
    }
    let Some(j) = spec
        .effects
        .iter()
        .position(|e| *e == Effect::AtmosphericRefraction)
    else {
        return Ok(());
    };
    let off = State::theta_offset(spec, p, j);
    // residuals without refraction
    let mut st0 = st.clone();
    st0.theta[off] = 0.0;
    let a_test = 60.0 / crate::ARCSEC_PER_RAD;
    let mut best = (f64::NEG_INFINITY, st.theta[off + 1], st.theta[off + 2]);
    // per used frame: (frame, [(residual, attitude Jacobian, catalog direction)])
    type Item = (Vec2, nalgebra::Matrix2x3<f64>, Vec3);
    let mut rows: Vec<(usize, Vec<Item>)> = Vec::new();
    for (k, fr) in p.data.frames.iter().enumerate() {
        if !subset.frame(k) {
            continue;
        }
        let mut f = Vec::new();
        let view = FrameView::new(p, spec, &st0, k, true);
        for i in 0..fr.stars.len() {
            if !subset.star(k, i) || st.outlier[k][i] {
                continue;
            }
            let mut row = Row::ZERO;
            if predict_into(p, spec, &st0, &view, k, i, true, &mut row).is_ok() {
                let ja: nalgebra::Matrix2x3<f64> = row.ja.fixed_columns::<3>(0).into_owned();
                f.push((row.r, ja, fr.stars[i].inertial));
            }
        }
        rows.push((k, f));
    }
    for ilat in 0..17 {
        let lat = math::deg2rad(-80.0 + 10.0 * f64::from(ilat));
        for ilst in 0..24 {
            let lst = math::deg2rad(15.0 * f64::from(ilst));
            let mut num = 0.0;
            let mut den = 0.0;
            let mut ok = true;
            for (k, f) in &rows {
                let t = p.data.frames[*k].time_s;
                let z = effects::fitted_zenith(lat, lst, t.map_or(0.0, |t| t - p.ctx.t0));
                let a = st0.att[*k].to_dcm();
                let cam = match p.data.frames[*k].temp_c {
                    Some(t) => st0.camera.at_temperature(t),
                    None => st0.camera,
                };
                // basis b_i (pixel displacement per unit A) and the attitude columns
                let mut ata = Matrix3::zeros();
                let mut atb = Vector3::zeros();
                let mut atr = Vector3::zeros();
                let mut bb = 0.0;
                let mut br = 0.0;
                let mut bs: Vec<Vec2> = Vec::with_capacity(f.len());
                for (r, ja, v) in f {
                    let Some(w) = effects::refract(v, a_test, &z) else {
                        ok = false;
                        break;
                    };
                    // the other effects' corrections cancel in the difference
                    let p1 = cam.vector_to_pixel(&(a * w))?;
                    let p0 = cam.vector_to_pixel(&(a * v))?;
                    let b = (p1 - p0) / a_test;
                    ata += ja.transpose() * ja;
                    atb += ja.transpose() * b;
                    atr += ja.transpose() * r;
                    bb += b.dot(&b);
                    br += b.dot(r);
                    bs.push(b);
                }
                if !ok {
                    break;
                }
                let Some(inv) = ata.try_inverse() else {
                    continue;
                };
                // b⊥ = b - J (JᵀJ)⁻¹ Jᵀ b;  b⊥·r = b·r - atbᵀ inv atr; b⊥·b⊥ = b·b - atbᵀ inv atb
                num += br - (atb.transpose() * inv * atr)[0];
                den += bb - (atb.transpose() * inv * atb)[0];
            }
            if !ok || den <= 0.0 {
                continue;
            }
            // residual r = obs - pred, so the fitted displacement A b matches r
            let gain = num * num / den;
            if gain > best.0 && num > 0.0 {
                best = (gain, lat, lst);
            }
        }
    }
    if !best.0.is_finite() {
        return Err(Error::Degenerate(
            "not ground-test data: no zenith puts every star above the horizon",
        ));
    }
    st.theta[off + 1] = best.1;
    st.theta[off + 2] = best.2;
    Ok(())
}

/// The frame whose scale is held at 0 in a fit of the globals with the focal length free (a
/// common scale is the focal length): the first frame the subset uses.
fn reference_frame(p: &Problem, spec: &Spec, subset: Subset, opts: &FitOptions) -> Option<usize> {
    if !spec.has(Kind::Local) || !opts.globals || p.ctx.static_f {
        return None;
    }
    (0..p.data.frames.len()).find(|&k| subset.frame(k))
}

/// Levenberg-Marquardt with the current outlier classification and noise, ending when the next
/// step would gain less than `tol` in `χ²` ([`LM_GAIN_TOL`] once the noise is settled); the
/// first normal equations from `rows` where they serve, alone or joined by the effect the fit
/// adds to their model ([`Source`]). With `record`, the builds that predict keep their rows
/// (before the whitening, as [`Rows::at`] makes them) and the fit returns those of its end
/// state, when a build there predicted or filled them from joined rows (not when the end is the
/// start and `rows` served it alone): what [`fit_from`]'s next rounds and [`fit_kept`]'s caller
/// start from, instead of predicting every star once more at the same state.
#[allow(
    clippy::too_many_arguments,
    reason = "the fit's settings, passed down from fit_from"
)]
fn lm_tol(
    p: &Problem,
    spec: &Spec,
    subset: Subset,
    init: &State,
    opts: &FitOptions,
    tol: f64,
    rows: Option<&Rows>,
    record: bool,
) -> Result<(Fit, Option<Rows>), Error> {
    let ng = if opts.globals { n_globals(p, spec) } else { 0 };
    let nk = p.data.frames.len();
    let reference = reference_frame(p, spec, subset, opts);
    let local_on = spec.has(Kind::Local);
    let mut st = init.clone();
    let mut lambda = LM_LAMBDA_START;
    let mut iterations = 0;
    // the rows of `st` (recorded by its build) and a buffer for the next build's
    let rows = rows.and_then(|r| Source::of(r, p, spec, &st));
    let served = rows.is_some_and(|r| r.joined.is_none());
    let mut kept = (record && !served).then(|| Rows::recording(p, spec, &st, None));
    let mut spare: Option<Rows> = None;
    let mut sys = normal_equations(
        p,
        spec,
        subset,
        &st,
        ng,
        local_on,
        reference,
        rows,
        kept.as_mut(),
    )?;
    let mut cost = sys.cost;
    // an undamped step taken because the damped one was short raised the cost
    let mut undamped_failed = false;
    for it in 0..opts.max_iterations {
        iterations = it + 1;
        let mut step = damped_step(&sys, lambda, ng)?;
        let mut undamped = false;
        let enough = tol.max(1e-10 * cost);
        if step.gain < enough {
            // the damped step would gain nothing: at the minimum if the undamped one would not
            // either (a damped step is short along the ill-determined directions, which is no
            // sign of convergence); otherwise take the Gauss-Newton step
            if undamped_failed {
                // the linear model does not hold as far as the undamped step goes (a direction
                // the stars barely determine, as a detector tilt against the attitude and the
                // principal point): no better step than the damped one
                break;
            }
            let gn = damped_step(&sys, LM_LAMBDA_MIN, ng)?;
            if gn.gain < enough {
                break;
            }
            lambda = LM_LAMBDA_MIN;
            step = gn;
            undamped = true;
        }
        let cand = step.apply(p, &st, &sys.local);
        let mut buf = record.then(|| Rows::recording(p, spec, &cand, spare.take()));
        // the build gives up once the step can only be refused (`bound`): its system is
        // not used then, and a refused step is where Marquardt's damping is worked out
        let bound = Bound { cost };
        let built = normal_equations_from(
            p,
            spec,
            subset,
            &cand,
            ng,
            local_on,
            reference,
            None,
            buf.as_mut(),
            Some(bound),
        );
        match built {
            Ok(Some(nsys)) if nsys.cost <= cost => {
                st = cand;
                cost = nsys.cost;
                sys = nsys;
                lambda = (lambda * 0.1).max(LM_LAMBDA_MIN);
                if let Some(b) = buf {
                    spare = kept.replace(b);
                }
            }
            Ok(Some(nsys)) if bound.rounding_only(nsys.cost) => {
                // a step that changes the cost by rounding only: at the minimum
                break;
            }
            _ => {
                // the linear model is poor this far out (the cost rose beyond rounding, or the
                // stars could not be predicted there): from Marquardt's usual start up
                spare = buf;
                undamped_failed |= undamped;
                lambda = (lambda * 10.0).max(LM_LAMBDA_RETRY);
                if lambda > 1e12 {
                    break;
                }
            }
        }
    }
    // covariance: the reduced system's inverse at λ = 0 (globals), and each frame's scale from
    // its block of the full inverse, H⁻¹_kk = h⁻¹ + h⁻¹ Hag S⁻¹ Hagᵀ h⁻¹
    let mut sigma_globals = vec![0.0; ng];
    let mut sigma_local = vec![0.0; nk];
    let mut blocks: Vec<Option<Matrix4<f64>>> = vec![None; nk];
    for k in 0..nk {
        if sys.active[k] {
            blocks[k] = sys.haa[k].try_inverse();
        }
    }
    let mut s_inv: Option<DMatrix<f64>> = None;
    if ng > 0 {
        let mut s = sys.hgg.clone();
        for k in 0..nk {
            if let Some(hi) = blocks[k] {
                let hag = &sys.hag[k];
                s -= hag.transpose() * (hi * hag);
            }
        }
        s_inv = invert_scaled(&s);
        if let Some(inv) = &s_inv {
            for (c, sg) in sigma_globals.iter_mut().enumerate() {
                *sg = math::sqrt(inv[(c, c)].max(0.0));
            }
        }
    }
    for k in 0..nk {
        if !sys.local[k] {
            continue;
        }
        if let Some(hi) = blocks[k] {
            let mut v = hi[(3, 3)];
            if let (Some(inv), true) = (&s_inv, ng > 0) {
                let t = hi * &sys.hag[k]; // 4 x ng
                let row = t.row(3);
                v += (row * inv * row.transpose())[(0, 0)];
            }
            sigma_local[k] = math::sqrt(v.max(0.0));
        }
    }
    let n_active_frames = sys.active.iter().filter(|&&a| a).count();
    let n_local = sys
        .local
        .iter()
        .zip(&sys.active)
        .filter(|(l, a)| **l && **a)
        .count();
    let fit = Fit {
        n_unknowns: 3 * n_active_frames + n_local + ng,
        n_local,
        state: st,
        sigma_globals,
        sigma_local,
        chi2: cost,
        sum_sq: sys.sum_sq,
        n_used: sys.n_used,
        n_inliers: sys.n_inliers,
        w_inliers: sys.w_inliers,
        iterations,
    };
    Ok((fit, kept))
}

/// A damped Gauss-Newton step of [`lm_tol`]: per frame its `Δa` (`None`: the frame is not
/// estimated), the globals' `Δg`, and the decrease of `χ²` the linearised model predicts.
struct Step {
    da: Vec<Option<Vector4<f64>>>,
    dg: DVector<f64>,
    /// `2 bᵀΔx - ΔxᵀHΔx = bᵀΔx + λ ΔxᵀDΔx` for `(H + λD) Δx = b`, `D = diag H`.
    gain: f64,
}

impl Step {
    /// `st` moved by the step: attitudes, the scales of the frames where `local`, and the
    /// globals (the camera's free parameters, then the effects').
    fn apply(&self, p: &Problem, st: &State, local: &[bool]) -> State {
        let mut cand = st.clone();
        for (k, da) in self.da.iter().enumerate() {
            if let Some(da) = da {
                cand.att[k] = cand.att[k].perturb(&Vec3::new(da[0], da[1], da[2]));
                if local[k] {
                    cand.local[k] += da[3];
                }
            }
        }
        let nf = p.free.len();
        if !self.dg.is_empty() {
            for (c, q) in p.free.iter().enumerate() {
                let v = cand.camera.get(*q) + self.dg[c];
                cand.camera.set(*q, v);
            }
            for c in nf..self.dg.len() {
                cand.theta[c - nf] += self.dg[c];
            }
        }
        cand
    }
}

/// The step of Marquardt's damped normal equations `(H + λ diag H) Δx = b`, the frame blocks
/// eliminated (Schur complement on the globals).
fn damped_step(sys: &System, lambda: f64, ng: usize) -> Result<Step, Error> {
    let nk = sys.haa.len();
    let mut s = sys.hgg.clone();
    let mut rhs = sys.bg.clone();
    for d in 0..ng {
        s[(d, d)] += lambda * sys.hgg[(d, d)].max(1e-30);
    }
    let mut inv_blocks: Vec<Option<Matrix4<f64>>> = vec![None; nk];
    for k in 0..nk {
        if !sys.active[k] {
            continue;
        }
        let mut h = sys.haa[k];
        for d in 0..4 {
            h[(d, d)] += lambda * sys.haa[k][(d, d)].max(1e-30);
        }
        let Some(hi) = h.try_inverse() else { continue };
        if ng > 0 {
            let hag = &sys.hag[k]; // 4 x ng
            let t = hi * hag;
            s -= hag.transpose() * &t;
            rhs -= hag.transpose() * (hi * sys.ba[k]);
        }
        inv_blocks[k] = Some(hi);
    }
    let dg = if ng > 0 {
        solve_scaled(&s, &rhs).ok_or(Error::NotPositiveDefinite("diagnosis normal equations"))?
    } else {
        DVector::zeros(0)
    };
    let mut gain = 0.0;
    for d in 0..ng {
        gain += sys.bg[d] * dg[d] + lambda * sys.hgg[(d, d)].max(1e-30) * dg[d] * dg[d];
    }
    let da = (0..nk)
        .map(|k| {
            let hi = inv_blocks[k]?;
            let mut b = sys.ba[k];
            if ng > 0 {
                let v = &sys.hag[k] * &dg;
                b -= Vector4::new(v[0], v[1], v[2], v[3]);
            }
            let da = hi * b;
            for d in 0..4 {
                gain +=
                    sys.ba[k][d] * da[d] + lambda * sys.haa[k][(d, d)].max(1e-30) * da[d] * da[d];
            }
            Some(da)
        })
        .collect();
    Ok(Step { da, dg, gain })
}

struct System {
    haa: Vec<Matrix4<f64>>,
    hag: Vec<DMatrix<f64>>,
    ba: Vec<Vector4<f64>>,
    hgg: DMatrix<f64>,
    bg: DVector<f64>,
    /// Weighted cost `χ²`.
    cost: f64,
    /// Unweighted `Σ |r|²`.
    sum_sq: f64,
    active: Vec<bool>,
    /// The frame's scale is estimated.
    local: Vec<bool>,
    n_used: usize,
    n_inliers: usize,
    w_inliers: f64,
}

/// The cost `χ²` of a fit's state, against which [`lm_tol`] tests the cost of a step's build.
#[derive(Debug, Clone, Copy)]
struct Bound {
    cost: f64,
}

impl Bound {
    /// The step changes the cost by rounding only (or lowers it): the fit is at its minimum if
    /// it does not take the step.
    fn rounding_only(self, c: f64) -> bool {
        (c - self.cost) <= 1e-12 * self.cost.max(1e-300)
    }

    /// The cost `c` is beyond rounding above the bound (`false` for a NaN, which the whole
    /// build then gives).
    fn exceeded(self, c: f64) -> bool {
        (c - self.cost) > 1e-12 * self.cost.max(1e-300)
    }
}

/// Rows a build takes its stars' predictions from: rows that serve its state
/// ([`Rows::serves`]), or that serve it joined by one effect ([`Rows::joins`]).
#[derive(Clone, Copy)]
struct Source<'a> {
    rows: &'a Rows,
    joined: Option<Joined>,
}

/// What a build from joined rows completes of each star, the same for every star of the build.
#[derive(Clone, Copy)]
struct Joined {
    /// The rows' model has no linear effect at the observed pixel: the effects' implicit solve
    /// is made from the rows' pixel (else it is the rows' own).
    solve: bool,
    /// Columns of the globals of the joined model.
    nglob: usize,
}

impl<'a> Source<'a> {
    /// `rows` as the source of the first build of `spec` at `st`, if they serve it.
    fn of(rows: &'a Rows, p: &Problem, spec: &Spec, st: &State) -> Option<Self> {
        if rows.serves(p, spec, st) {
            return Some(Self { rows, joined: None });
        }
        rows.joins(p, spec, st).map(|_| Self {
            rows,
            joined: Some(Joined {
                solve: !rows.spec.effects.iter().any(|e| e.implicit()),
                nglob: n_globals(p, spec).min(MAX_GLOBALS),
            }),
        })
    }

    /// Star `i` of frame `k` into `row` under `spec` at `st` ([`Rows::fill`]); from rows that
    /// serve it joined by an effect ([`Rows::joins`]), [`Rows::fill`] then what that effect
    /// changes, by the operations of [`predict_into`] (whose camera pixel, attitude, camera and
    /// other effects' columns are the rows', as the joined effect's zero parameters leave them),
    /// so the same bits (`joined_rows_fill_as_a_prediction`); `false` when the rows do not hold
    /// the star.
    ///
    /// When the rows' model has no linear effect at the observed pixel, `spec`'s prediction adds
    /// the implicit solve from the rows' pixel and its `(I - ∂c/∂x)⁻¹` on every column: both made
    /// here. When it has one, the solve is the rows' own: the joined effect adds `b θ = ±0` to
    /// the correction and `(∂b/∂x) θ = ±0` to its derivative, sums that start at `+0` and so are
    /// never `-0`, which leaves them unchanged to the bit, and with them every Newton step, the
    /// observed pixel and `(I - ∂c/∂x)⁻¹` at it. Only the joined effect's columns are made then,
    /// `(I - ∂c/∂x)⁻¹ (-b(x))`, `∂c/∂x` taken at the rows' pixel as the solve's last call takes
    /// it (a non-finite basis, which would not leave the sums unchanged, is predicted).
    fn fill(
        self,
        p: &Problem,
        spec: &Spec,
        st: &State,
        k: usize,
        i: usize,
        row: &mut Row,
    ) -> Result<bool, Error> {
        let fr = &p.data.frames[k];
        let star = &fr.stars[i];
        let filled = self.rows.fill(k, i, &star.px, row);
        let Some(Joined { solve, nglob: n }) = self.joined else {
            return Ok(filled);
        };
        if !filled {
            return Ok(false);
        }
        let n0 = self.rows.nglob;
        row.jg[n0..n].fill(Vec2::zeros());
        let at = At {
            temp_c: fr.temp_c,
            time_s: fr.time_s,
            mag: star.mag,
        };
        if !solve {
            let mut b = [Vec2::zeros(); MAX_GLOBALS];
            let (c, jc) = correction(p, spec, st, &at, &row.px, true, Some(&mut b));
            let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
            let cols = &b[n0..n];
            if !(finite(c.as_slice())
                && finite(jc.as_slice())
                && cols.iter().all(|g| finite(g.as_slice())))
            {
                return Ok(false);
            }
            let Some(inv) = (nalgebra::Matrix2::identity() - jc).try_inverse() else {
                return Ok(false);
            };
            for (g, new) in row.jg[n0..n].iter_mut().zip(cols) {
                *g = inv * *new;
            }
            return Ok(true);
        }
        let jg = &mut row.jg;
        let (x, inv) = effects::solve_observed(row.px, NEWTON_TOL_PX, SOLVE_WHAT, |x, d| {
            correction(p, spec, st, &at, x, d, Some(&mut *jg))
        })?;
        let ja = row.ja;
        row.ja = inv * ja;
        for g in row.jg.iter_mut().take(n) {
            *g = inv * *g;
        }
        row.px = x;
        row.r = star.px - x;
        Ok(true)
    }
}

/// Weighted normal equations `JᵀWJ`, `-JᵀWr` of the residual (frame blocks and globals), the
/// stars' predictions from `rows` where they hold them.
fn normal_equations(
    p: &Problem,
    spec: &Spec,
    subset: Subset,
    st: &State,
    ng: usize,
    local_on: bool,
    reference: Option<usize>,
    rows: Option<Source<'_>>,
    rec: Option<&mut Rows>,
) -> Result<System, Error> {
    // without a bound the build never gives up
    normal_equations_from(
        p, spec, subset, st, ng, local_on, reference, rows, rec, None,
    )?
    .ok_or(Error::Degenerate("a build without a bound gave up"))
}

/// The build of [`normal_equations`] (`rows`: those that serve `st`, [`Source`]), or `None` as
/// soon as its cost exceeds `bound` ([`Bound::exceeded`]), for a step's candidate state: the
/// cost is a sum of non-negative terms, so the partial sum of the stars built so far bounds the
/// whole from below (a floating-point sum of non-negative terms never decreases), and the whole
/// cost exceeds the bound too; the fit refuses such a step whatever its system, so the build
/// stops there. A step the fit takes is built whole; a rejected step of a fit that wanders (a
/// detector tilt against the attitude and the principal point) costs the stars up to where its
/// cost passes the fit's.
fn normal_equations_from(
    p: &Problem,
    spec: &Spec,
    subset: Subset,
    st: &State,
    ng: usize,
    local_on: bool,
    reference: Option<usize>,
    rows: Option<Source<'_>>,
    mut rec: Option<&mut Rows>,
    bound: Option<Bound>,
) -> Result<Option<System>, Error> {
    let nk = p.data.frames.len();
    let mut sys = System {
        haa: vec![Matrix4::zeros(); nk],
        hag: (0..nk).map(|_| DMatrix::zeros(4, ng)).collect(),
        ba: vec![Vector4::zeros(); nk],
        hgg: DMatrix::zeros(ng, ng),
        bg: DVector::zeros(ng),
        cost: 0.0,
        sum_sq: 0.0,
        active: vec![false; nk],
        local: vec![false; nk],
        n_used: 0,
        n_inliers: 0,
        w_inliers: 0.0,
    };
    if ng > MAX_GLOBALS {
        return Err(Error::InvalidParameter {
            name: "effects",
            reason: "too many parameters in one model",
        });
    }
    // the sums in arrays of fixed size (the same additions in the same order as into the
    // matrices, without their bounds checks), copied into the system at the end
    let mut hgg = [[0.0; MAX_GLOBALS]; MAX_GLOBALS];
    let mut bg = [0.0; MAX_GLOBALS];
    let nglob = n_globals(p, spec).min(MAX_GLOBALS);
    let mut row = Row::ZERO;
    let mut gx = [0.0; MAX_GLOBALS];
    let mut gy = [0.0; MAX_GLOBALS];
    for (k, fr) in p.data.frames.iter().enumerate() {
        if let Some(r) = rec.as_deref_mut() {
            r.start.push(r.stars.len());
        }
        if !subset.frame(k) {
            if let Some(r) = rec.as_deref_mut() {
                (0..fr.stars.len()).for_each(|_| r.push_none());
            }
            continue;
        }
        let local = local_on && reference != Some(k);
        sys.local[k] = local;
        let mut n_in = 0;
        let view = FrameView::new(p, spec, st, k, true);
        let mut hag = [[0.0; MAX_GLOBALS]; 4];
        for i in 0..fr.stars.len() {
            if !subset.star(k, i) || st.outlier[k][i] {
                if let Some(r) = rec.as_deref_mut() {
                    r.push_none();
                }
                sys.n_used += usize::from(subset.star(k, i));
                continue;
            }
            sys.n_used += 1;
            n_in += 1;
            let wt = p.weight(k, i);
            sys.w_inliers += wt;
            let filled = match rows {
                Some(r) => r.fill(p, spec, st, k, i, &mut row)?,
                None => false,
            };
            if !filled {
                row.ja = Matrix2x4::zeros();
                row.jg[..nglob].fill(Vec2::zeros());
                predict_into(p, spec, st, &view, k, i, true, &mut row)?;
            }
            if let Some(r) = rec.as_deref_mut() {
                r.push(&row);
            }
            sys.sum_sq += wt * row.r.dot(&row.r);
            // whiten: divide each axis by its 1-sigma (and weight the star)
            let sig = star_sigma(p, st, k, i);
            let sw = math::sqrt(wt);
            let w = Vec2::new(sw / sig.x, sw / sig.y);
            row.r.component_mul_assign(&w);
            for c in 0..4 {
                row.ja[(0, c)] *= w.x;
                row.ja[(1, c)] *= w.y;
            }
            if !local {
                row.ja[(0, 3)] = 0.0;
                row.ja[(1, 3)] = 0.0;
            }
            // the globals' columns by component (x and y apart), so that the sums over them
            // run on whole rows: each entry gets the same `a x + b y` as before, in the same
            // order over the stars, and the compiler works on two entries at a time
            for (c, g) in row.jg.iter().enumerate().take(ng) {
                gx[c] = g.x * w.x;
                gy[c] = g.y * w.y;
            }
            sys.cost += row.r.dot(&row.r);
            if bound.is_some_and(|b| b.exceeded(sys.cost)) {
                return Ok(None);
            }
            sys.haa[k] += row.ja.transpose() * row.ja;
            sys.ba[k] -= row.ja.transpose() * row.r;
            let sums = GlobalSums {
                hag: &mut hag,
                bg: &mut bg,
                hgg: &mut hgg,
            };
            sums.add(ng, &gx, &gy, &row.ja, &row.r);
        }
        for (d, h) in hag.iter().enumerate() {
            for (c, v) in h.iter().enumerate().take(ng) {
                sys.hag[k][(d, c)] = *v;
            }
        }
        sys.n_inliers += n_in;
        sys.active[k] = n_in >= 2;
        if !local {
            // the scale row is inert: unit diagonal, zero right-hand side, no coupling
            sys.haa[k][(3, 3)] = 1.0;
        }
    }
    for c in 0..ng {
        sys.bg[c] = bg[c];
        for c2 in 0..ng {
            sys.hgg[(c, c2)] = if c2 >= c { hgg[c][c2] } else { hgg[c2][c] };
        }
    }
    Ok(Some(sys))
}

/// The sums of the normal equations over the globals' columns, in the fixed-size arrays of
/// [`normal_equations`]: `hag[d][c]`, `bg[c]` and the upper triangle of `hgg` (`c2 >= c`).
struct GlobalSums<'a> {
    hag: &'a mut [[f64; MAX_GLOBALS]; 4],
    bg: &'a mut [f64; MAX_GLOBALS],
    hgg: &'a mut [[f64; MAX_GLOBALS]; MAX_GLOBALS],
}

impl GlobalSums<'_> {
    /// Adds one whitened star (the globals' columns `gx`, `gy` by component, zero from `ng`
    /// on; attitude columns `ja`; residual `r`) to the sums of its first `ng` globals. Each entry
    /// gets `a x + b y` as a loop to `ng` would give it, but the loops run to a constant: the
    /// compiler unrolls them, where the loops to `ng` spent their time on bounds, counters and
    /// the scalar ends of the triangle's rows. Above 12 globals the loops run to 16, 24 or 32
    /// over the zero columns, whose sums are never read.
    #[inline]
    fn add(
        self,
        ng: usize,
        gx: &[f64; MAX_GLOBALS],
        gy: &[f64; MAX_GLOBALS],
        ja: &Matrix2x4<f64>,
        r: &Vec2,
    ) {
        match ng {
            0 => {}
            1 => self.add_n::<1>(gx, gy, ja, r),
            2 => self.add_n::<2>(gx, gy, ja, r),
            3 => self.add_n::<3>(gx, gy, ja, r),
            4 => self.add_n::<4>(gx, gy, ja, r),
            5 => self.add_n::<5>(gx, gy, ja, r),
            6 => self.add_n::<6>(gx, gy, ja, r),
            7 => self.add_n::<7>(gx, gy, ja, r),
            8 => self.add_n::<8>(gx, gy, ja, r),
            9 => self.add_n::<9>(gx, gy, ja, r),
            10 => self.add_n::<10>(gx, gy, ja, r),
            11 => self.add_n::<11>(gx, gy, ja, r),
            12 => self.add_n::<12>(gx, gy, ja, r),
            13..=16 => self.add_n::<16>(gx, gy, ja, r),
            17..=24 => self.add_n::<24>(gx, gy, ja, r),
            _ => self.add_n::<MAX_GLOBALS>(gx, gy, ja, r),
        }
    }

    #[inline]
    fn add_n<const N: usize>(
        self,
        gx: &[f64; MAX_GLOBALS],
        gy: &[f64; MAX_GLOBALS],
        ja: &Matrix2x4<f64>,
        r: &Vec2,
    ) {
        let (gx, gy) = (&gx[..N], &gy[..N]);
        for (d, h) in self.hag.iter_mut().enumerate() {
            let (a, b) = (ja[(0, d)], ja[(1, d)]);
            for ((h, x), y) in h[..N].iter_mut().zip(gx).zip(gy) {
                *h += a * x + b * y;
            }
        }
        for ((b, x), y) in self.bg[..N].iter_mut().zip(gx).zip(gy) {
            *b -= x * r.x + y * r.y;
        }
        for (c, h) in self.hgg[..N].iter_mut().enumerate() {
            let (a, b) = (gx[c], gy[c]);
            for ((h, x), y) in h[c..N].iter_mut().zip(&gx[c..]).zip(&gy[c..]) {
                *h += a * x + b * y;
            }
        }
    }
}

fn scale_of(s: &DMatrix<f64>) -> DVector<f64> {
    DVector::from_fn(s.nrows(), |i, _| {
        let d = s[(i, i)];
        if d > 0.0 {
            1.0 / math::sqrt(d)
        } else {
            1.0
        }
    })
}

/// Solves `S x = b` for symmetric positive definite `S` with Jacobi scaling.
fn solve_scaled(s: &DMatrix<f64>, b: &DVector<f64>) -> Option<DVector<f64>> {
    let d = scale_of(s);
    let ss = DMatrix::from_fn(s.nrows(), s.ncols(), |i, j| s[(i, j)] * d[i] * d[j]);
    let bs = b.component_mul(&d);
    let ch = ss.cholesky()?;
    Some(ch.solve(&bs).component_mul(&d))
}

fn invert_scaled(s: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let d = scale_of(s);
    let ss = DMatrix::from_fn(s.nrows(), s.ncols(), |i, j| s[(i, j)] * d[i] * d[j]);
    let inv = ss.cholesky()?.inverse();
    Some(DMatrix::from_fn(s.nrows(), s.ncols(), |i, j| {
        inv[(i, j)] * d[i] * d[j]
    }))
}

/// The starting state: QUEST attitudes through the nominal camera, no effects.
pub fn initial_state(p: &Problem) -> Result<State, Error> {
    let frames: Vec<crate::calib::Frame> = p.data.calib_frames();
    let att = crate::calib::initial_attitudes(&p.nominal, &frames)?;
    Ok(State {
        att,
        camera: p.nominal,
        theta: Vec::new(),
        local: vec![0.0; p.data.frames.len()],
        noise: p.noise0,
        eps: 0.0,
        outlier: p
            .data
            .frames
            .iter()
            .map(|f| vec![false; f.stars.len()])
            .collect(),
        search_zenith: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::Catalog;
    use crate::diagnose::inject::{self, Scenario};

    fn data(effects: Vec<(Effect, f64)>, n_frames: usize, seed: u64) -> Dataset {
        let cat = Catalog::bundled().unwrap();
        inject::generate(&Scenario::new("t", effects, n_frames, 40, 0.05, seed), &cat).unwrap()
    }

    fn problem(d: &Dataset) -> Problem<'_> {
        Problem::new(
            d,
            inject::suite_camera(),
            inject::SUITE_FREE.to_vec(),
            0.05,
            None,
        )
    }

    /// A subset's residuals are those of all stars at its stars, and absent elsewhere; one
    /// star's is its entry; a star the data do not have is an error.
    #[test]
    fn residuals_of_a_subset_are_the_residuals_of_its_stars() {
        let d = data(vec![(Effect::DetectorTilt, 2e-3)], 3, 5);
        let p = problem(&d);
        let spec = Spec::trusted().with(Effect::DetectorTilt);
        let mut st = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
        st.theta.iter_mut().for_each(|t| *t = 1e-3);
        let all = residuals(&p, &spec, &st).unwrap();
        let frames = [false, true, false];
        let stars: Vec<Vec<bool>> = all
            .iter()
            .map(|f| (0..f.len()).map(|i| i % 3 == 1).collect())
            .collect();
        type Keep<'a> = &'a dyn Fn(usize, usize) -> bool;
        let cases: [(Subset, Keep); 3] = [
            (Subset::All, &|_, _| true),
            (Subset::Frames(&frames), &|k, _| k == 1),
            (Subset::Stars(&stars), &|_, i| i % 3 == 1),
        ];
        for (subset, keep) in cases {
            let got = residuals_in(&p, &spec, &st, subset).unwrap();
            for (k, f) in all.iter().enumerate() {
                for (i, r) in f.iter().enumerate() {
                    assert_eq!(got[k][i], keep(k, i).then_some(*r), "frame {k}, star {i}");
                }
            }
        }
        assert_eq!(residual(&p, &spec, &st, 2, 4).unwrap(), all[2][4]);
        assert!(residual(&p, &spec, &st, 2, all[2].len()).is_err());
        assert!(residual(&p, &spec, &st, 3, 0).is_err());
    }

    /// The unrolled sums of the globals are the loops to `ng`, bit for bit, for every number of
    /// globals (the exact ones and those run over zero columns to 16, 24 or 32), over many stars.
    #[test]
    fn the_globals_sums_are_the_loops_to_ng() {
        let mut x = 0.123_f64;
        let mut next = move || {
            // a small deterministic sequence of values of mixed sign and size
            x = (x * 3.7 + 0.31).fract();
            (x - 0.5) * 10f64.powi((x * 7.0) as i32 - 3)
        };
        for ng in 0..=MAX_GLOBALS {
            let (mut hag, mut bg, mut hgg) = (
                [[0.0; MAX_GLOBALS]; 4],
                [0.0; MAX_GLOBALS],
                [[0.0; MAX_GLOBALS]; MAX_GLOBALS],
            );
            let (mut hag0, mut bg0, mut hgg0) = (hag, bg, hgg);
            for _ in 0..5 {
                let (mut gx, mut gy) = ([0.0; MAX_GLOBALS], [0.0; MAX_GLOBALS]);
                for c in 0..ng {
                    gx[c] = next();
                    gy[c] = next();
                }
                let ja = Matrix2x4::from_fn(|_, _| next());
                let r = Vec2::new(next(), next());
                GlobalSums {
                    hag: &mut hag,
                    bg: &mut bg,
                    hgg: &mut hgg,
                }
                .add(ng, &gx, &gy, &ja, &r);
                for d in 0..4 {
                    for c in 0..ng {
                        hag0[d][c] += ja[(0, d)] * gx[c] + ja[(1, d)] * gy[c];
                    }
                }
                for c in 0..ng {
                    bg0[c] -= gx[c] * r.x + gy[c] * r.y;
                    for c2 in c..ng {
                        hgg0[c][c2] += gx[c] * gx[c2] + gy[c] * gy[c2];
                    }
                }
            }
            for c in 0..ng {
                assert_eq!(bg[c].to_bits(), bg0[c].to_bits(), "ng {ng}, bg[{c}]");
                for d in 0..4 {
                    assert_eq!(hag[d][c].to_bits(), hag0[d][c].to_bits(), "ng {ng}");
                }
                for c2 in c..ng {
                    assert_eq!(hgg[c][c2].to_bits(), hgg0[c][c2].to_bits(), "ng {ng}");
                }
            }
        }
    }

    /// The prediction does not look at the observed pixel: moving an observation by `δ` moves its
    /// residual by exactly `δ`, whatever the effects. (With the bases at the observed pixel it
    /// moved by `(I - C) δ`, so a fit could shrink the noise through `C`: radial_high_order at
    /// 5-7 sigma on noise-only frames of 3e4-1e5 stars.)
    #[test]
    fn the_prediction_does_not_depend_on_the_observation() {
        let mut d = data(Vec::new(), 2, 8);
        let spec = Spec::trusted()
            .with(Effect::RadialHighOrder)
            .with(Effect::DetectorTilt)
            .with(Effect::CentroidMagnitudeBias)
            .with(Effect::PixelPhaseBias);
        let (r0, r1) = {
            let p = problem(&d);
            let mut st = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
            let n = st.theta.len();
            st.theta.copy_from_slice(
                &[
                    1e-24, 2e-3, -1e-3, 0.01, -0.02, 0.005, 0.01, -0.01, 0.004, 0.002,
                ][..n],
            );
            let r0 = predict(&p, &spec, &st, 1, 5, true).unwrap();
            (r0.r, st)
        };
        let delta = Vec2::new(0.37, -0.21);
        d.frames[1].stars[5].px += delta;
        let p = problem(&d);
        let moved = predict(&p, &spec, &r1, 1, 5, true).unwrap().r;
        assert!(
            (moved - r0 - delta).norm() < 1e-12,
            "{moved} vs {r0} + {delta}"
        );
    }

    /// A fit that keeps its rows is the fit, bit for bit, and the rows it keeps are
    /// [`Rows::at`] its end state: with a structured effect, with the outlier mixture (whose
    /// builds skip the outliers, which the rows then predict), with a noise effect (whose
    /// reweighting rounds start from the rows), on all stars and on a fold.
    #[test]
    fn a_fit_keeps_the_rows_of_its_end_state() {
        let d = data(
            vec![
                (Effect::MisidentifiedStars, 0.05),
                (Effect::AnisotropicNoise, 1.6),
                (Effect::ThinPrism, 2.5e-7),
            ],
            4,
            9,
        );
        let p = problem(&d);
        let train: Vec<Vec<bool>> = d
            .frames
            .iter()
            .map(|f| (0..f.stars.len()).map(|i| i % 5 != 2).collect())
            .collect();
        let bits = |r: &Rows| -> (Vec<usize>, Vec<Option<Vec<u64>>>, Vec<u64>) {
            let stars = r
                .stars
                .iter()
                .map(|s| {
                    s.map(|(px, ja)| px.iter().chain(ja.iter()).map(|v| v.to_bits()).collect())
                })
                .collect();
            let jg =
                r.jg.iter()
                    .flat_map(|v| [v.x.to_bits(), v.y.to_bits()])
                    .collect();
            (r.start.clone(), stars, jg)
        };
        let o = FitOptions::default();
        for e in [
            Effect::ThinPrism,
            Effect::MisidentifiedStars,
            Effect::AnisotropicNoise,
        ] {
            let spec = Spec::trusted().with(e);
            let init = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
            for subset in [Subset::All, Subset::Stars(&train)] {
                let plain = fit(&p, &spec, subset, &init, &o).unwrap();
                let (kept, rows) = fit_kept(&p, &spec, subset, &init, &o, None, true).unwrap();
                assert_eq!(kept.state, plain.state, "{e:?}");
                assert_eq!(kept.chi2.to_bits(), plain.chi2.to_bits(), "{e:?}");
                assert_eq!(kept.sigma_globals, plain.sigma_globals, "{e:?}");
                assert_eq!(kept.iterations, plain.iterations, "{e:?}");
                let rows = rows.unwrap();
                assert!(rows.serves(&p, &spec, &kept.state));
                assert_eq!(
                    bits(&rows),
                    bits(&Rows::at(&p, &spec, &kept.state)),
                    "{e:?}"
                );
            }
            if e == Effect::MisidentifiedStars {
                let f = fit(&p, &spec, Subset::All, &init, &o).unwrap();
                assert!(
                    f.state.outlier.iter().flatten().any(|&x| x),
                    "outliers flagged"
                );
            }
        }
    }

    /// The rows' residuals (the pixels predicted with the Jacobians) are those `residuals`
    /// predicts without them, to the bit, with implicit and phase effects and a frame scale.
    #[test]
    fn the_rows_residuals_are_the_residuals() {
        let d = data(Vec::new(), 3, 8);
        let p = problem(&d);
        let spec = Spec::trusted()
            .with(Effect::Decentering)
            .with(Effect::DetectorTilt)
            .with(Effect::PixelPhaseBias)
            .with(Effect::FrameScaleVariation);
        let mut st = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
        for (k, t) in st.theta.iter_mut().enumerate() {
            *t = [3e-7, -2e-7, 2e-3, -1e-3, 0.01, -0.02, 0.005, 0.01][k % 8];
        }
        st.local = vec![1e-4, -2e-4, 3e-4];
        let want = residuals(&p, &spec, &st).unwrap();
        let got = Rows::at(&p, &spec, &st).residuals(&p).unwrap();
        let bits = |r: &Vec<Vec<Vec2>>| -> Vec<u64> {
            r.iter()
                .flatten()
                .flat_map(|v| [v.x.to_bits(), v.y.to_bits()])
                .collect()
        };
        assert_eq!(bits(&got), bits(&want));
        assert!(
            want.iter().flatten().any(|r| r.norm() > 1e-3),
            "effects move the pixels"
        );
    }

    /// The step's predicted gain is the decrease of `χ²` the linearised model gives: for the
    /// undamped step from the trusted start on data with a tilt and a prism it is the decrease
    /// the step makes (the model is nearly linear there), and a damped step predicts less.
    #[test]
    fn the_predicted_gain_is_the_decrease_of_the_step() {
        let d = data(
            vec![(Effect::DetectorTilt, 2e-3), (Effect::ThinPrism, 2.5e-7)],
            6,
            3,
        );
        let p = problem(&d);
        let spec = Spec::trusted()
            .with(Effect::DetectorTilt)
            .with(Effect::ThinPrism);
        let init = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
        let ng = n_globals(&p, &spec);
        let sys =
            normal_equations(&p, &spec, Subset::All, &init, ng, false, None, None, None).unwrap();
        let step = damped_step(&sys, LM_LAMBDA_MIN, ng).unwrap();
        assert!(step.da.iter().all(Option::is_some));
        let cand = step.apply(&p, &init, &sys.local);
        let after =
            normal_equations(&p, &spec, Subset::All, &cand, ng, false, None, None, None).unwrap();
        let gain = sys.cost - after.cost;
        assert!(gain > 10.0, "the step gains {gain}");
        assert!(
            (step.gain - gain).abs() < 1e-2 * gain,
            "predicted {} vs {gain}",
            step.gain
        );
        let damped = damped_step(&sys, 1e-1, ng).unwrap();
        assert!(damped.gain > 0.0 && damped.gain < step.gain);
    }

    /// A step's build gives up only where the fit refuses the step: with its cost beyond the
    /// bound it is `None`; within the bound it is the whole build, bit for bit.
    #[test]
    fn a_build_gives_up_only_beyond_its_bound() {
        let d = data(vec![(Effect::DetectorTilt, 2e-3)], 6, 5);
        let p = problem(&d);
        let spec = Spec::trusted().with(Effect::DetectorTilt);
        let st = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
        let ng = n_globals(&p, &spec);
        let whole =
            normal_equations(&p, &spec, Subset::All, &st, ng, false, None, None, None).unwrap();
        assert!(whole.cost > 0.0);
        let within = |cost: f64| {
            normal_equations_from(
                &p,
                &spec,
                Subset::All,
                &st,
                ng,
                false,
                None,
                None,
                None,
                Some(Bound { cost }),
            )
            .unwrap()
        };
        // the fit would refuse the step: the build stops
        assert!(within(0.5 * whole.cost).is_none());
        assert!(Bound {
            cost: 0.5 * whole.cost
        }
        .exceeded(whole.cost));
        // the cost itself, or above: the whole system
        for c in [whole.cost, 2.0 * whole.cost] {
            let sys = within(c).unwrap();
            assert_eq!(sys.cost.to_bits(), whole.cost.to_bits());
            assert_eq!(sys.hgg, whole.hgg);
            assert_eq!(sys.bg, whole.bg);
            assert_eq!(sys.haa, whole.haa);
            assert_eq!(sys.n_inliers, whole.n_inliers);
        }
        // a NaN cost is never beyond the bound (the whole build gives it)
        assert!(!Bound { cost: 1.0 }.exceeded(f64::NAN));
    }

    /// A fit ends at the minimum, not where a damped step gains little: from its result the
    /// undamped step predicts less than the tolerance.
    #[test]
    fn a_fit_ends_where_the_undamped_step_gains_nothing() {
        let d = data(vec![(Effect::Decentering, 1.5e-7)], 6, 4);
        let p = problem(&d);
        let init = initial_state(&p).unwrap();
        for spec in [
            Spec::trusted(),
            Spec::trusted().with(Effect::Decentering),
            Spec::trusted().with(Effect::RadialHighOrder),
            Spec::trusted().with(Effect::DetectorTilt),
            Spec::trusted().with(Effect::PixelScaleAsymmetry),
        ] {
            let st = State::extend(&init, &Spec::trusted(), &spec, &p);
            let f = fit(&p, &spec, Subset::All, &st, &FitOptions::default()).unwrap();
            let ng = n_globals(&p, &spec);
            let sys = normal_equations(
                &p,
                &spec,
                Subset::All,
                &f.state,
                ng,
                false,
                None,
                None,
                None,
            )
            .unwrap();
            let gn = damped_step(&sys, LM_LAMBDA_MIN, ng).unwrap();
            assert!(
                gn.gain < LM_GAIN_TOL.max(1e-10 * sys.cost),
                "{:?}: the undamped step still gains {} after {} iterations",
                spec.effects,
                gn.gain,
                f.iterations
            );
        }
    }

    /// A fit whose first normal equations come from [`Rows`] is the fit that predicts them, bit
    /// for bit: on a subset of the stars (a held-out fold), on data whose observed pixels moved
    /// (a replica), and with rows of another state, which are not used.
    #[test]
    fn a_fit_from_rows_is_the_fit() {
        let mut d = data(vec![(Effect::ThinPrism, 2.5e-7)], 5, 6);
        let spec = Spec::trusted().with(Effect::ThinPrism);
        let (full, rows, other) = {
            let p = problem(&d);
            let init = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
            let full = fit(&p, &spec, Subset::All, &init, &FitOptions::default()).unwrap();
            let rows = Rows::at(&p, &spec, &full.state);
            (full.state, rows, Rows::at(&p, &spec, &init))
        };
        let same = |a: &Fit, b: &Fit| {
            assert_eq!(a.state, b.state);
            assert_eq!(a.chi2.to_bits(), b.chi2.to_bits());
            assert_eq!(a.sigma_globals, b.sigma_globals);
            assert_eq!(a.iterations, b.iterations);
        };
        let train: Vec<Vec<bool>> = d
            .frames
            .iter()
            .map(|f| (0..f.stars.len()).map(|i| i % 3 != 1).collect())
            .collect();
        {
            let p = problem(&d);
            let o = FitOptions::default();
            assert!(rows.serves(&p, &spec, &full) && !other.serves(&p, &spec, &full));
            let plain = fit(&p, &spec, Subset::Stars(&train), &full, &o).unwrap();
            let from = fit_from(&p, &spec, Subset::Stars(&train), &full, &o, Some(&rows)).unwrap();
            same(&plain, &from);
            let wrong =
                fit_from(&p, &spec, Subset::Stars(&train), &full, &o, Some(&other)).unwrap();
            same(&plain, &wrong);
        }
        for (k, f) in d.frames.iter_mut().enumerate() {
            for (i, s) in f.stars.iter_mut().enumerate() {
                s.px += Vec2::new(0.03 * ((k + i) % 5) as f64, -0.02 * (i % 3) as f64);
            }
        }
        let p = problem(&d);
        let o = FitOptions::default();
        let plain = fit(&p, &spec, Subset::All, &full, &o).unwrap();
        let from = fit_from(&p, &spec, Subset::All, &full, &o, Some(&rows)).unwrap();
        same(&plain, &from);
    }

    /// The noise and the outlier mixture move no prediction: the rows of a model serve it with
    /// a noise effect more or the mixture (the same bits as its own rows, and the same fit from
    /// them), not with a structured effect more, nor for other free camera parameters.
    #[test]
    fn rows_serve_the_models_that_predict_alike() {
        let d = data(vec![(Effect::ThinPrism, 2.5e-7)], 4, 7);
        let p = problem(&d);
        let spec = Spec::trusted().with(Effect::ThinPrism);
        let init = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
        let st = fit(&p, &spec, Subset::All, &init, &FitOptions::default())
            .unwrap()
            .state;
        let rows = Rows::at(&p, &spec, &st);
        let bits = |r: &Rows| -> Vec<u64> {
            r.stars
                .iter()
                .flatten()
                .flat_map(|(px, ja)| {
                    px.iter()
                        .chain(ja.iter())
                        .map(|v| v.to_bits())
                        .collect::<Vec<_>>()
                })
                .chain(r.jg.iter().flat_map(|g| [g.x.to_bits(), g.y.to_bits()]))
                .collect()
        };
        for e in [
            Effect::CentroidNoise,
            Effect::AnisotropicNoise,
            Effect::NoiseVsMagnitude,
            Effect::MisidentifiedStars,
        ] {
            let noisy = spec.with(e);
            assert!(
                noisy.predicts_as(&spec) && spec.predicts_as(&noisy),
                "{e:?}"
            );
            assert!(rows.serves(&p, &noisy, &st), "{e:?}");
            assert_eq!(bits(&Rows::at(&p, &noisy, &st)), bits(&rows), "{e:?}");
            let o = FitOptions::default();
            let plain = fit(&p, &noisy, Subset::All, &st, &o).unwrap();
            let from = fit_from(&p, &noisy, Subset::All, &st, &o, Some(&rows)).unwrap();
            assert_eq!(plain.state, from.state, "{e:?}");
            assert_eq!(plain.chi2.to_bits(), from.chi2.to_bits(), "{e:?}");
            assert_eq!(plain.iterations, from.iterations, "{e:?}");
        }
        let more = spec.with(Effect::Decentering);
        assert!(!more.predicts_as(&spec));
        let st_more = State::extend(&st, &spec, &more, &p);
        assert!(!rows.serves(&p, &more, &st_more));
        let fewer = Problem::new(
            &d,
            p.nominal,
            p.free[..p.free.len() - 1].to_vec(),
            p.sigma0,
            None,
        );
        assert!(!rows.serves(&fewer, &spec, &st));
    }

    /// The rows of a model serve the first build of the model that adds a linear effect at its
    /// zero start ([`Rows::joins`]): each star's row is the one a prediction makes, to the bit,
    /// on top of the trusted model, of a model with a sub-pixel phase, of one with frame scales,
    /// of one with a fitted linear effect and of one with both that and the phase, and the fit
    /// from them is the fit. Not for the sub-pixel phase itself, nor for two effects more, nor
    /// from a start off zero.
    #[test]
    fn joined_rows_fill_as_a_prediction() {
        let d = data(vec![(Effect::Decentering, 2e-7)], 4, 9);
        let p = problem(&d);
        let o = FitOptions::default();
        let trusted = Spec::trusted();
        let st0 = fit(&p, &trusted, Subset::All, &initial_state(&p).unwrap(), &o)
            .unwrap()
            .state;
        let phase = trusted.with(Effect::PixelPhaseBias);
        let mut st_phase = State::extend(&st0, &trusted, &phase, &p);
        st_phase.theta.copy_from_slice(&[0.01, -0.02, 0.005, 0.003]);
        let scales = trusted.with(Effect::FrameScaleVariation);
        let mut st_scales = State::extend(&st0, &trusted, &scales, &p);
        for (k, s) in st_scales.local.iter_mut().enumerate() {
            *s = 1e-4 * (k as f64 - 1.5);
        }
        let bits = |r: &Row, n: usize| -> Vec<u64> {
            r.px.iter()
                .chain(r.r.iter())
                .chain(r.ja.iter())
                .chain(r.jg[..n].iter().flat_map(|g| g.iter()))
                .map(|v| v.to_bits())
                .collect()
        };
        let dec = trusted.with(Effect::Decentering);
        let st_dec = fit(
            &p,
            &dec,
            Subset::All,
            &State::extend(&st0, &trusted, &dec, &p),
            &o,
        )
        .unwrap()
        .state;
        assert!(st_dec.theta.iter().all(|&t| t != 0.0));
        let dec_phase = dec.with(Effect::PixelPhaseBias);
        let mut st_dec_phase = State::extend(&st_dec, &dec, &dec_phase, &p);
        st_dec_phase.theta[2..].copy_from_slice(&[0.01, -0.02, 0.005, 0.003]);
        for (base, st) in [
            (&trusted, &st0),
            (&phase, &st_phase),
            (&scales, &st_scales),
            (&dec, &st_dec),
            (&dec_phase, &st_dec_phase),
        ] {
            let rows = Rows::at(&p, base, st);
            for e in [
                Effect::Decentering,
                Effect::ThinPrism,
                Effect::RadialHighOrder,
                Effect::DetectorTilt,
                Effect::PixelScaleAsymmetry,
                Effect::CentroidMagnitudeBias,
            ] {
                if base.effects.contains(&e) {
                    continue;
                }
                let spec = base.with(e);
                let st_e = State::extend(st, base, &spec, &p);
                assert_eq!(rows.joins(&p, &spec, &st_e), Some(e), "{e:?}");
                let n = n_globals(&p, &spec);
                let src = Source::of(&rows, &p, &spec, &st_e).unwrap();
                assert!(src.joined.is_some(), "{e:?}");
                for (k, fr) in d.frames.iter().enumerate() {
                    for i in 0..fr.stars.len() {
                        let mut row = Row::ZERO;
                        assert!(src.fill(&p, &spec, &st_e, k, i, &mut row).unwrap());
                        let want = predict(&p, &spec, &st_e, k, i, true).unwrap();
                        assert_eq!(bits(&row, n), bits(&want, n), "{e:?}, frame {k} star {i}");
                    }
                }
                let plain = fit(&p, &spec, Subset::All, &st_e, &o).unwrap();
                let from = fit_from(&p, &spec, Subset::All, &st_e, &o, Some(&rows)).unwrap();
                assert_eq!(plain.state, from.state, "{e:?}");
                assert_eq!(plain.chi2.to_bits(), from.chi2.to_bits(), "{e:?}");
                assert_eq!(plain.iterations, from.iterations, "{e:?}");
            }
        }
        let rows = Rows::at(&p, &trusted, &st0);
        let ext = |base: &Spec, st: &State, spec: &Spec| State::extend(st, base, spec, &p);
        assert_eq!(rows.joins(&p, &phase, &ext(&trusted, &st0, &phase)), None);
        let lin = trusted.with(Effect::Decentering);
        let st_lin = ext(&trusted, &st0, &lin);
        let two = lin.with(Effect::ThinPrism);
        assert_eq!(rows.joins(&p, &two, &ext(&trusted, &st0, &two)), None);
        let mut off = st_lin.clone();
        off.theta[0] = 1e-9;
        assert_eq!(rows.joins(&p, &lin, &off), None);
        assert_eq!(rows.joins(&p, &lin, &st_lin), Some(Effect::Decentering));
    }

    #[test]
    fn residual_jacobians_match_finite_differences() {
        // a frame scale (chain factor 1 + s) and a sub-pixel phase bias (chain I + D) together
        let d = data(Vec::new(), 3, 5);
        let p = problem(&d);
        let spec = Spec::trusted()
            .with(Effect::PixelPhaseBias)
            .with(Effect::FrameScaleVariation)
            .with(Effect::ThinPrism);
        let mut st = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
        st.theta
            .copy_from_slice(&[0.02, -0.01, 0.005, 0.003, 1e-7, -2e-7]);
        st.local = vec![1e-3, -2e-3, 5e-4];
        let ng = n_globals(&p, &spec);
        for (k, i) in [(0usize, 0usize), (1, 3), (2, 7)] {
            let row = predict(&p, &spec, &st, k, i, true).unwrap();
            // attitude: A <- (I - [d x]) A, so perturb by +h along each axis
            for c in 0..3 {
                let mut e = Vec3::zeros();
                e[c] = 1e-7;
                let mut a = st.clone();
                a.att[k] = a.att[k].perturb(&e);
                let mut b = st.clone();
                b.att[k] = b.att[k].perturb(&(-e));
                let num = (predict(&p, &spec, &a, k, i, false).unwrap().r
                    - predict(&p, &spec, &b, k, i, false).unwrap().r)
                    / 2e-7;
                let an = Vec2::new(row.ja[(0, c)], row.ja[(1, c)]);
                assert!(
                    (num - an).norm() < 1e-4 * an.norm().max(1.0),
                    "att {c}: {num} {an}"
                );
            }
            // the frame's scale
            let h = 1e-6;
            let mut a = st.clone();
            a.local[k] += h;
            let mut b = st.clone();
            b.local[k] -= h;
            let num = (predict(&p, &spec, &a, k, i, false).unwrap().r
                - predict(&p, &spec, &b, k, i, false).unwrap().r)
                / (2.0 * h);
            let an = Vec2::new(row.ja[(0, 3)], row.ja[(1, 3)]);
            assert!(
                (num - an).norm() < 1e-6 * an.norm().max(1.0),
                "scale: {num} {an}"
            );
            // the globals: f, k1, k2 and the effects' parameters
            for c in 0..ng {
                let mut a = st.clone();
                let mut b = st.clone();
                // a step that moves the star by 1e-4 px: well above the tolerance of the
                // camera's Newton inverse, well below the scale of the phase bias's curvature
                let step = 1e-4 / row.jg[c].norm().max(1e-300);
                let h = if c < p.free.len() {
                    let q = p.free[c];
                    let h = step;
                    a.camera.set(q, st.camera.get(q) + h);
                    b.camera.set(q, st.camera.get(q) - h);
                    h
                } else {
                    let j = c - p.free.len();
                    let h = step;
                    a.theta[j] += h;
                    b.theta[j] -= h;
                    h
                };
                let num = (predict(&p, &spec, &a, k, i, false).unwrap().r
                    - predict(&p, &spec, &b, k, i, false).unwrap().r)
                    / (2.0 * h);
                let an = row.jg[c];
                assert!(
                    (num - an).norm() <= 1e-4 * an.norm() + 1e-9,
                    "global {c}: {num} {an}"
                );
            }
        }
    }

    #[test]
    fn the_noise_model_is_recovered_by_reweighting() {
        // sigma_x = 2 sigma_y, and a noise growing with magnitude
        for (effects, spec) in [
            (
                vec![(Effect::AnisotropicNoise, 2.0)],
                Spec::trusted().with(Effect::AnisotropicNoise),
            ),
            (
                vec![(Effect::NoiseVsMagnitude, 1.0)],
                Spec::trusted().with(Effect::NoiseVsMagnitude),
            ),
        ] {
            let d = data(effects.clone(), 20, 9);
            let p = problem(&d);
            let init = initial_state(&p).unwrap();
            let f = fit(&p, &spec, Subset::All, &init, &FitOptions::default()).unwrap();
            let nz = f.state.noise;
            if effects[0].0 == Effect::AnisotropicNoise {
                assert!((nz.sx - 0.1).abs() < 0.005, "{nz:?}");
                assert!((nz.sy - 0.05).abs() < 0.003, "{nz:?}");
                assert_eq!(nz.beta, 0.0);
            } else {
                // sigma^2 = sigma0^2 (1/4 + 3/4 10^(0.4 (m - 5))): d ln sigma / dm = 0.46 at
                // m = 5 and less for brighter stars; the log-linear fit lands in between
                assert_eq!(nz.sx, nz.sy);
                assert!(nz.beta > 0.2 && nz.beta < 0.5, "{nz:?}");
            }
            // the fixed point: the noise of the final residuals is the model's
            let again = estimate_noise(&p, &spec, Subset::All, &f).unwrap();
            assert!((again.sx / nz.sx - 1.0).abs() < 1e-3, "{again:?} {nz:?}");
            assert!((again.beta - nz.beta).abs() < 1e-3, "{again:?} {nz:?}");
        }
    }

    #[test]
    fn the_magnitude_slope_is_the_minimum_of_its_profile() {
        let items: Vec<(f64, f64, f64, f64)> = (0..200)
            .map(|i| {
                let dm = f64::from(i % 9) - 4.0;
                let s = 0.05 * math::exp(0.3 * dm) * (1.0 + 0.1 * math::sin(f64::from(i)));
                (s * s, 0.5 * s * s, dm, 1.0)
            })
            .collect();
        let sdm: f64 = items.iter().map(|t| t.2).sum();
        for aniso in [false, true] {
            let b = profile_slope(&items, aniso, sdm, 0.0);
            let f = |b: f64| {
                let (mut ax, mut ay) = (0.0, 0.0);
                for &(x, y, dm, _) in &items {
                    ax += x * math::exp(-2.0 * b * dm);
                    ay += y * math::exp(-2.0 * b * dm);
                }
                let n = items.len() as f64;
                let l = if aniso {
                    n * math::ln(ax) + n * math::ln(ay)
                } else {
                    2.0 * n * math::ln(ax + ay)
                };
                l + 4.0 * b * sdm
            };
            for db in [-1e-4, 1e-4] {
                assert!(f(b + db) > f(b), "aniso {aniso}: {b}");
            }
            assert!((b - 0.3).abs() < 0.02, "{b}");
        }
    }

    #[test]
    fn frame_scales_are_recovered_and_weights_scale_the_likelihood() {
        let d = data(vec![(Effect::FrameScaleVariation, -1e-3)], 6, 13);
        let p = problem(&d);
        let spec = Spec::trusted().with(Effect::FrameScaleVariation);
        let init = State::extend(&initial_state(&p).unwrap(), &Spec::trusted(), &spec, &p);
        let f = fit(&p, &spec, Subset::All, &init, &FitOptions::default()).unwrap();
        // even frames at scale 0, odd ones at 1e-3; frame 0 is the reference (f is free)
        for (k, s) in f.state.local.iter().enumerate() {
            let want = if k % 2 == 0 { 0.0 } else { 1e-3 };
            assert!((s - want).abs() < 4.0 * f.sigma_local[k] + 1e-9, "{k}: {s}");
        }
        assert_eq!(f.n_local, 5);
        assert!((f.rms_px() - 0.05).abs() < 0.005, "{}", f.rms_px());
        // every star weighted 2: the same estimate, twice the chi2 and the degrees of freedom
        let q = Problem {
            weights: Some(
                d.frames
                    .iter()
                    .map(|fr| vec![2.0; fr.stars.len()])
                    .collect(),
            ),
            ..p.clone()
        };
        let g = fit(&q, &spec, Subset::All, &init, &FitOptions::default()).unwrap();
        assert!(
            (g.chi2 / f.chi2 - 2.0).abs() < 1e-6,
            "{} {}",
            g.chi2,
            f.chi2
        );
        assert!((g.w_inliers - 2.0 * f.n_inliers as f64).abs() < 1e-9);
        for k in 0..6 {
            assert!((g.state.local[k] - f.state.local[k]).abs() < 1e-9);
        }
    }
}
