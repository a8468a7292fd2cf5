//! The extended-model least-squares engine of the diagnosis.
//!
//! Unknowns: each frame's attitude (a small body-frame rotation about its current estimate,
//! `A ← (I - [δθ×]) A`, see [`Quaternion::perturb`]) and the global vector `g` = the trusted
//! model's free camera parameters followed by the parameters of each added effect. The residual
//! of star `i` of frame `k` is measured in pixels,
//!
//! ```text
//! r_i = x_i - [ h(A_k v_i'; camera) + Σ_e G_e(x_i) θ_e ],
//! ```
//!
//! with `h` the trusted camera model (its analytic Jacobians), `v_i'` the catalog direction
//! (refracted when `atmospheric_refraction` is in the model) and `G_e` the effects' bases
//! ([`Effect::basis`]). The minimiser is Levenberg-Marquardt with Marquardt's diagonal scaling
//! on the normal equations, reduced to the globals by the Schur complement over the 3×3 frame
//! blocks, so a step costs `O(n G²)` for `n` stars and `G` globals. The `misidentified_stars`
//! mixture is fitted by classification EM: a star whose posterior probability of being a wrong
//! identification exceeds ½ gets zero weight, the fit is repeated and `ε` re-estimated, until the
//! classification is stable.

use super::effects::{self, Context, Effect, Kind};
use super::Dataset;
use crate::{math, Camera, Error, Param, Quaternion, Vec2, Vec3};
use alloc::vec;
use alloc::vec::Vec;
use core::f64::consts::PI;
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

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

    fn has(&self, kind: Kind) -> bool {
        self.effects.iter().any(|e| e.kind() == kind)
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
    /// Dataset constants of the effects.
    pub ctx: Context,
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
    /// Noise of the model, pixels (the trusted one unless `centroid_noise` is in the model).
    pub sigma: f64,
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
    /// Weighted `Σ |r|²` over the used inlier stars, px².
    pub sum_sq: f64,
    /// Used stars.
    pub n_used: usize,
    /// Used stars classified inliers.
    pub n_inliers: usize,
    /// Unknowns estimated (attitudes + globals).
    pub n_unknowns: usize,
    /// Iterations.
    pub iterations: usize,
}

/// Residual of one star with its Jacobians.
struct Row {
    r: Vec2,
    ja: nalgebra::Matrix2x3<f64>,
    jg: [Vec2; 32],
}

/// Smallest noise the `centroid_noise` effect estimates, pixels.
pub const SIGMA_FLOOR_PX: f64 = 1e-4;

/// Most globals a model may have.
pub const MAX_GLOBALS: usize = 32;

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

/// Predicted pixel of star `i` of frame `k`, and optionally its Jacobians (of the residual).
fn predict(
    p: &Problem,
    spec: &Spec,
    st: &State,
    k: usize,
    i: usize,
    jac: bool,
) -> Result<Row, Error> {
    let fr = &p.data.frames[k];
    let star = &fr.stars[i];
    let mut v = star.inertial;
    let mut refr: Option<(usize, &[f64])> = None;
    for (j, e) in spec.effects.iter().enumerate() {
        if *e == Effect::AtmosphericRefraction {
            let off = State::theta_offset(spec, p, j);
            let th = &st.theta[off..off + e.n_ls_params(&p.ctx)];
            let z = zenith(p, th, k);
            v = effects::refract(&v, th[0], &z).ok_or(Error::BehindCamera)?;
            refr = Some((off, th));
        }
    }
    let cam = match fr.temp_c {
        Some(t) => st.camera.at_temperature(t),
        None => st.camera,
    };
    let a = st.att[k].to_dcm();
    let s = a * v;
    let pj = cam.vector_to_pixel_jac(&s)?;
    let mut px = pj.px;
    let mut row = Row {
        r: Vec2::zeros(),
        ja: nalgebra::Matrix2x3::zeros(),
        jg: [Vec2::zeros(); MAX_GLOBALS],
    };
    let nf = p.free.len();
    // effects' corrections; the sub-pixel phase is that of the predicted (camera) pixel, so its
    // correction also moves with the attitude and camera: chain factor (I + D)
    let mut off = nf;
    let mut basis = [Vec2::zeros(); 4];
    let mut dphase = Vec2::zeros(); // diagonal of D
    for e in &spec.effects {
        let n = e.n_ls_params(&p.ctx);
        if e.kind() == Kind::Linear {
            let at = if *e == Effect::PixelPhaseBias {
                pj.px
            } else {
                star.px
            };
            let m = e.basis(&p.ctx, &at, fr.temp_c, star.mag, &mut basis);
            let th = &st.theta[off - nf..off - nf + m];
            for c in 0..m {
                px += basis[c] * th[c];
                if jac {
                    row.jg[off + c] = -basis[c];
                }
            }
            if *e == Effect::PixelPhaseBias {
                dphase = effects::phase_gradient(&at, th);
            }
        }
        off += n;
    }
    if jac {
        let chain = nalgebra::Matrix2::new(1.0 + dphase.x, 0.0, 0.0, 1.0 + dphase.y);
        let dpx_ds = chain * pj.dpx_ds;
        row.ja = -(dpx_ds * crate::quat::skew(&s));
        for (c, q) in p.free.iter().enumerate() {
            row.jg[c] = -(chain * pj.dpx_dp.column(q.index()));
        }
        if let Some((toff, th)) = refr {
            // numerical derivative of the refracted direction (central differences)
            for c in 0..th.len() {
                let h = if c == 0 { 1e-6 } else { 1e-5 };
                let mut tp = th.to_vec();
                let mut tm = th.to_vec();
                tp[c] += h;
                tm[c] -= h;
                let vp = effects::refract(&star.inertial, tp[0], &zenith(p, &tp, k))
                    .ok_or(Error::BehindCamera)?;
                let vm = effects::refract(&star.inertial, tm[0], &zenith(p, &tm, k))
                    .ok_or(Error::BehindCamera)?;
                let dv = (vp - vm) / (2.0 * h);
                row.jg[nf + toff + c] = -(dpx_ds * (a * dv));
            }
        }
    }
    row.r = star.px - px;
    Ok(row)
}

/// Pixel residuals of every star of every frame under `st` (frames listed in `frames`, others
/// empty).
pub fn residuals(p: &Problem, spec: &Spec, st: &State) -> Result<Vec<Vec<Vec2>>, Error> {
    let mut out = Vec::with_capacity(p.data.frames.len());
    for (k, fr) in p.data.frames.iter().enumerate() {
        let mut f = Vec::with_capacity(fr.stars.len());
        for i in 0..fr.stars.len() {
            f.push(predict(p, spec, st, k, i, false)?.r);
        }
        out.push(f);
    }
    Ok(out)
}

/// `-2 ln` of the likelihood of one star's residual `r` under the model's noise and mixture.
pub fn nll_star(r: &Vec2, st: &State, area: f64) -> f64 {
    let s2 = st.sigma * st.sigma;
    let chi2 = r.dot(r) / s2;
    let ln_norm = math::ln(2.0 * PI * s2);
    if st.eps > 0.0 {
        // log-sum-exp of the two components
        let lg = math::ln(1.0 - st.eps) - 0.5 * chi2 - ln_norm;
        let lo = math::ln(st.eps / area);
        // -2 ln of the density: the Gaussian part is exp(-chi2/2) / (2 pi sigma^2)
        let m = lg.max(lo);
        -2.0 * (m + math::ln(math::exp(lg - m) + math::exp(lo - m)))
    } else {
        chi2 + 2.0 * ln_norm
    }
}

/// Whether a residual is more likely a wrong identification than a good star under the model's
/// noise and mixture (never without the mixture).
pub fn is_outlier(r: &Vec2, st: &State, area: f64) -> bool {
    if st.eps <= 0.0 {
        return false;
    }
    let s2 = st.sigma * st.sigma;
    let lg = math::ln(1.0 - st.eps) - 0.5 * r.dot(r) / s2 - math::ln(2.0 * PI * s2);
    let lo = math::ln(st.eps / area);
    lo > lg
}

/// Options of [`fit`].
#[derive(Debug, Clone, Copy)]
pub struct FitOptions {
    /// Estimate the globals (`false`: attitudes only).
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
    let mut st = init.clone();
    let mixture = spec.has(Kind::Mixture);
    let area = p.ctx.width * p.ctx.height;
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
    let mut fit = lm(p, spec, subset, &st, opts)?;
    if mixture {
        // classification EM; start by flagging gross outliers (10x the median residual, and
        // 5 sigma) so that a few wrong stars do not drag the attitudes of their frames
        st = fit.state.clone();
        let res = residuals(p, spec, &st)?;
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
        let gross = (10.0 * med).max(5.0 * st.sigma);
        for (k, f) in res.iter().enumerate() {
            for (i, r) in f.iter().enumerate() {
                st.outlier[k][i] = r.norm() > gross;
            }
        }
        for _ in 0..10 {
            fit = lm(p, spec, subset, &st, opts)?;
            st = fit.state.clone();
            let res = residuals(p, spec, &st)?;
            let mut n_out = 0usize;
            let mut n = 0usize;
            let mut changed = false;
            for (k, f) in res.iter().enumerate() {
                for (i, r) in f.iter().enumerate() {
                    let o = is_outlier(r, &st, area);
                    if subset.frame(k) && subset.star(k, i) {
                        n += 1;
                        n_out += usize::from(o);
                    }
                    changed |= o != st.outlier[k][i];
                    st.outlier[k][i] = o;
                }
            }
            if opts.globals {
                st.eps = ((n_out as f64 + 0.5) / (n as f64 + 1.0)).clamp(1e-6, 0.5);
            }
            if !changed {
                break;
            }
        }
        fit = lm(p, spec, subset, &st, opts)?;
    }
    if spec.has(Kind::Noise) && opts.globals {
        let dof = (2 * fit.n_inliers).saturating_sub(fit.n_unknowns).max(1);
        // floored at 1e-4 px: below it the residuals of noise-free data are rounding, and a
        // vanishing sigma would make rounding errors "significant" effects
        fit.state.sigma = math::sqrt(fit.sum_sq / dof as f64).max(SIGMA_FLOOR_PX);
        // the parameter sigmas scale with the noise
        let k = fit.state.sigma / init.sigma.max(1e-300);
        fit.sigma_globals.iter_mut().for_each(|s| *s *= k);
    }
    Ok(fit)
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
        for i in 0..fr.stars.len() {
            if !subset.star(k, i) || st.outlier[k][i] {
                continue;
            }
            if let Ok(row) = predict(p, spec, &st0, k, i, true) {
                f.push((row.r, row.ja, fr.stars[i].inertial));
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

/// Levenberg-Marquardt with the current outlier classification.
fn lm(
    p: &Problem,
    spec: &Spec,
    subset: Subset,
    init: &State,
    opts: &FitOptions,
) -> Result<Fit, Error> {
    let nf = p.free.len();
    let ng = if opts.globals { n_globals(p, spec) } else { 0 };
    if ng > MAX_GLOBALS {
        return Err(Error::InvalidParameter {
            name: "effects",
            reason: "too many parameters in one model",
        });
    }
    let nk = p.data.frames.len();
    let mut st = init.clone();
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let mut sys = normal_equations(p, spec, subset, &st, ng)?;
    let mut cost = sys.cost;
    for it in 0..opts.max_iterations {
        iterations = it + 1;
        // reduced system with damping
        let mut s = sys.hgg.clone();
        let mut rhs = sys.bg.clone();
        for d in 0..ng {
            s[(d, d)] += lambda * sys.hgg[(d, d)].max(1e-30);
        }
        let mut inv_blocks: Vec<Option<Matrix3<f64>>> = vec![None; nk];
        for k in 0..nk {
            if !sys.active[k] {
                continue;
            }
            let mut h = sys.haa[k];
            for d in 0..3 {
                h[(d, d)] += lambda * sys.haa[k][(d, d)].max(1e-30);
            }
            let Some(hi) = h.try_inverse() else { continue };
            if ng > 0 {
                let hag = &sys.hag[k]; // 3 x ng
                let t = hi * hag; // 3 x ng  (as DMatrix multiplication)
                s -= hag.transpose() * &t;
                rhs -= hag.transpose() * (hi * sys.ba[k]);
            }
            inv_blocks[k] = Some(hi);
        }
        let dg = if ng > 0 {
            solve_scaled(&s, &rhs)
                .ok_or(Error::NotPositiveDefinite("diagnosis normal equations"))?
        } else {
            DVector::zeros(0)
        };
        // candidate state
        let mut cand = st.clone();
        for k in 0..nk {
            if let Some(hi) = inv_blocks[k] {
                let mut b = sys.ba[k];
                if ng > 0 {
                    let v = &sys.hag[k] * &dg;
                    b -= Vector3::new(v[0], v[1], v[2]);
                }
                let da = hi * b;
                cand.att[k] = cand.att[k].perturb(&da);
            }
        }
        if ng > 0 {
            for (c, q) in p.free.iter().enumerate() {
                let v = cand.camera.get(*q) + dg[c];
                cand.camera.set(*q, v);
            }
            for c in nf..ng {
                cand.theta[c - nf] += dg[c];
            }
        }
        match normal_equations(p, spec, subset, &cand, ng) {
            Ok(nsys) if nsys.cost <= cost => {
                let rel = (cost - nsys.cost) / cost.max(1e-300);
                st = cand;
                cost = nsys.cost;
                sys = nsys;
                lambda = (lambda * 0.1).max(1e-12);
                if rel < 1e-10 {
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e12 {
                    break;
                }
            }
        }
    }
    // covariance of the globals: σ² S⁻¹ at λ = 0
    let mut sigma_globals = vec![0.0; ng];
    if ng > 0 {
        let mut s = sys.hgg.clone();
        for k in 0..nk {
            if !sys.active[k] {
                continue;
            }
            if let Some(hi) = sys.haa[k].try_inverse() {
                let hag = &sys.hag[k];
                s -= hag.transpose() * (hi * hag);
            }
        }
        if let Some(inv) = invert_scaled(&s) {
            for (c, sg) in sigma_globals.iter_mut().enumerate() {
                *sg = st.sigma * math::sqrt(inv[(c, c)].max(0.0));
            }
        }
    }
    let n_active_frames = sys.active.iter().filter(|&&a| a).count();
    Ok(Fit {
        n_unknowns: 3 * n_active_frames + ng,
        state: st,
        sigma_globals,
        sum_sq: cost,
        n_used: sys.n_used,
        n_inliers: sys.n_inliers,
        iterations,
    })
}

struct System {
    haa: Vec<Matrix3<f64>>,
    hag: Vec<DMatrix<f64>>,
    ba: Vec<Vector3<f64>>,
    hgg: DMatrix<f64>,
    bg: DVector<f64>,
    cost: f64,
    active: Vec<bool>,
    n_used: usize,
    n_inliers: usize,
}

/// Normal equations `JᵀJ`, `-Jᵀr` of the residual (frame blocks and globals).
fn normal_equations(
    p: &Problem,
    spec: &Spec,
    subset: Subset,
    st: &State,
    ng: usize,
) -> Result<System, Error> {
    let nk = p.data.frames.len();
    let mut sys = System {
        haa: vec![Matrix3::zeros(); nk],
        hag: (0..nk).map(|_| DMatrix::zeros(3, ng)).collect(),
        ba: vec![Vector3::zeros(); nk],
        hgg: DMatrix::zeros(ng, ng),
        bg: DVector::zeros(ng),
        cost: 0.0,
        active: vec![false; nk],
        n_used: 0,
        n_inliers: 0,
    };
    for (k, fr) in p.data.frames.iter().enumerate() {
        if !subset.frame(k) {
            continue;
        }
        let mut n_in = 0;
        for i in 0..fr.stars.len() {
            if !subset.star(k, i) {
                continue;
            }
            sys.n_used += 1;
            if st.outlier[k][i] {
                continue;
            }
            n_in += 1;
            let row = predict(p, spec, st, k, i, true)?;
            sys.cost += row.r.dot(&row.r);
            sys.haa[k] += row.ja.transpose() * row.ja;
            sys.ba[k] -= row.ja.transpose() * row.r;
            for c in 0..ng {
                let gc = row.jg[c];
                for d in 0..3 {
                    sys.hag[k][(d, c)] += row.ja[(0, d)] * gc.x + row.ja[(1, d)] * gc.y;
                }
                sys.bg[c] -= gc.dot(&row.r);
                for c2 in c..ng {
                    sys.hgg[(c, c2)] += gc.dot(&row.jg[c2]);
                }
            }
        }
        sys.n_inliers += n_in;
        sys.active[k] = n_in >= 2;
    }
    for c in 0..ng {
        for c2 in 0..c {
            sys.hgg[(c, c2)] = sys.hgg[(c2, c)];
        }
    }
    Ok(sys)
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
        sigma: p.sigma0,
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
