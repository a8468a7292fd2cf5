//! The diagnosis: the gap measured, where it lies, which effect causes it and how far it
//! shrinks.
//!
//! **Trusted fit.** The trusted model (camera file: model, nominal parameters, free parameters,
//! centroid noise `σ0`) is fitted to the real frames ([`engine`]) from several starting points,
//! the calibration's solution among them ([`trusted_start`]), so its cost is never above what
//! `starcal calibrate` reaches.
//!
//! **Gap.** The real `χ²/ν` is compared with that of seeded replicas of the same frames (same
//! stars, the fitted attitudes and camera, Gaussian noise `σ0`) fitted the same way;
//! `p = Q(ν/2, χ²/2)`. `Gap::significant` is this omnibus test alone.
//!
//! **Which effect.** Each candidate of the library ([`Effect`]) is added to the current model and
//! scored three ways:
//! - the likelihood-ratio statistic `Λ = -2 ln L(current) + 2 ln L(current + effect)` on all
//!   frames, with `p = Q(k/2, Λ/2)` for the effect's `k` parameters (Wilks);
//! - `ΔBIC = k ln N - Λ` (`N` = number of coordinates, `2 × stars`);
//! - the same `-2 ln L` difference on held-out data: `K`-fold by frame (the model's globals
//!   fitted on the other frames, each held-out frame's attitude, and scale for
//!   `frame_scale_variation`, fitted on the frame itself), or by star when there are too few
//!   frames. A parameter fitted on the held-out frame itself gains `χ²(1)` there by chance, so the
//!   held-out improvement is debited one per such parameter (its expected optimism, as in AIC).
//!
//! An effect *passes* when `p < α / m` (Bonferroni over the `m` candidates), `ΔBIC < 0` and
//! the held-out improvement exceeds `6 √k`, about three standard deviations of what fitting `k`
//! spurious parameters can gain on held-out data by chance. Of those that pass, the one with the
//! lowest BIC (the most probable model; with equal fits the one with fewer parameters) joins the
//! model and the search repeats (greedy forward selection) until none passes.
//!
//! **Structure first, then the noise.** An estimated noise explains any excess of `χ²` (its
//! held-out gap is near zero whatever the structure), so it is what is left, not a rival
//! explanation: the selection runs in two phases.
//! 1. *Structured effects* (every effect but the noise ones) at the trusted noise. Their
//!    statistics are quasi-likelihood ones: `Λ` and the held-out improvement are divided by the
//!    dispersion `ĉ = χ²/ν` of the model with the effect (McCullagh & Nelder, *Generalized Linear
//!    Models*, 2nd ed., 1989, §9.2; the `ĉ` of Burnham & Anderson's QAIC, *Model Selection and
//!    Multimodel Inference*, 2002, §6.2), and their 1-sigma multiplied by `√ĉ`: a centroid noise
//!    other than the camera file's then neither creates structured effects (ZY-3 with 0.05 px
//!    trusted) nor hides them.
//! 2. *Noise effects* (`centroid_noise`, `anisotropic_noise`, `noise_vs_magnitude`) on what the
//!    structured effects leave, with the plain likelihood at the trusted noise as the base.
//!
//! When the noise found is not the same for every star (anisotropic or growing with magnitude),
//! the structured phase is run again with the stars weighted by that noise's shape (at the level
//! `σ0`, so the quasi-likelihood dispersion still measures the level), and the noise phase after
//! it, until the effects chosen no longer change (at most three passes): the weights of the
//! structured fits are then those of the real noise.
//!
//! **How far it shrinks.** The held-out gap is `g = χ²_ho / ν_ho - 1`, the excess of the
//! held-out residuals over the model's own noise (`ν_ho = 2n - 3` per held-out frame for the
//! refitted attitude, one less with a frame scale; wrong identifications excluded when the model
//! has the mixture). The shrink fraction is `1 - max(g_after, 0) / g_before` (a gap below zero is
//! residuals at the noise). [`Verdict::shrink_fraction_structured`] measures both gaps at the
//! trusted noise and after the structured effects only, so it says how much of the gap physics
//! explains; [`Verdict::noise_excess`] is what is left, the RMS centroid error of the final
//! model over `σ0`. Noise alone moves `g` by `√(2/ν_ho)` ([`Verdict::gap_noise`]), so a fraction
//! is only meaningful for gaps several times that; smaller effects are still detected, by the far
//! more sensitive likelihood-ratio test ([`Gap::effect_beyond_omnibus`]).
//!
//! **Stability.** The selection is rerun on Bayesian-bootstrap resamples of the data (Rubin,
//! Ann. Statist. 9, 1981: each frame, or each star for fewer than four frames, an exponential
//! weight on its likelihood), seeded per resample, among the candidates that came near passing
//! on all data (`p < 0.01` in some round), with the likelihood-ratio and BIC tests (the held-out
//! test, five refits per candidate, is left to the full data) and the noise shape found on all
//! data: [`Step::stability`] is the fraction of resamples whose verdict has the effect (for
//! `centroid_noise`: any noise effect, all of which estimate the level), the selection
//! frequency of Meinshausen & Bühlmann's stability selection (JRSS B 72, 2010). Below
//! [`DiagnoseOptions::stability_threshold`] the effect is *tentative*: these data support it,
//! but so narrowly that data of the same kind may not.
//!
//! **Held-out failure.** When the trusted model predicts held-out stars much worse than it fits
//! its own (held-out gap above 1, above `5 √(2/ν_ho)` and above four times the in-sample excess
//! `χ²/ν - 1`), its free parameters are not determined by these stars: the verdict says so
//! ([`Overfit`]) with a smaller free set whose held-out gap is within bounds.

use super::effects::{self, Effect, Kind};
use super::engine::{self, Fit, FitOptions, Noise, Problem, Spec, State, Subset};
use super::findings::{self, Finding};
use super::stats::chi2_sf;
use super::{DataFrame, Dataset, Star};
use crate::calib::{calibrate_robust, calibrate_robust_screened, CalibOptions, RobustOptions};
use crate::sim::Rng;
use crate::{math, Camera, Error, Param, Vec2};
use alloc::string::String;
use alloc::sync::Arc;
use alloc::vec;
use alloc::vec::Vec;

pub use super::outcome::{
    DiagnoseOptions, Diagnosis, Gap, HeldOut, Overfit, ParamEstimate, Score, Step, Verdict,
    MAX_REPLICAS, MAX_RESAMPLES,
};

/// Cross-validation plan.
#[derive(Debug, Clone)]
enum Folds {
    /// Fold of each frame.
    Frames(Vec<usize>, usize),
    /// Fold of each star.
    Stars(Vec<Vec<usize>>, usize),
}

impl Folds {
    fn by(&self) -> &'static str {
        match self {
            Folds::Frames(..) => "frames",
            Folds::Stars(..) => "stars",
        }
    }
    fn k(&self) -> usize {
        match self {
            Folds::Frames(_, k) | Folds::Stars(_, k) => *k,
        }
    }
}

/// Fewest frames held out by frame; fewer are held out by star.
const MIN_FRAMES_BY_FRAME: usize = 4;

fn plan(data: &Dataset, k: usize) -> Folds {
    let nf = data.frames.len();
    if nf >= MIN_FRAMES_BY_FRAME {
        let k = k.clamp(2, nf);
        Folds::Frames((0..nf).map(|i| i % k).collect(), k)
    } else {
        let k = k.max(2);
        // stars dealt round-robin over all frames
        let mut c = 0;
        let fold = data
            .frames
            .iter()
            .map(|f| {
                f.stars
                    .iter()
                    .map(|_| {
                        c += 1;
                        (c - 1) % k
                    })
                    .collect()
            })
            .collect();
        Folds::Stars(fold, k)
    }
}

/// `-ln L` of all the stars of `p` under `spec` at `st`, from the rows made there when given
/// (every star's predicted pixel, as the residuals predict it), else predicted.
fn nll_of(p: &Problem, spec: &Spec, st: &State, rows: Option<&engine::Rows>) -> Result<f64, Error> {
    let res = engine::residuals_from(p, spec, st, rows)?;
    let area = p.ctx.width * p.ctx.height;
    let mut t = 0.0;
    for (k, f) in res.iter().enumerate() {
        for (i, r) in f.iter().enumerate() {
            let sig = engine::star_sigma(p, st, k, i);
            t += p.weight(k, i) * engine::nll_star(r, &sig, st.eps, area);
        }
    }
    Ok(t)
}

/// Held-out evaluation of `spec` starting from its all-frames fit `full` (`rows`: every star's
/// rows there, [`engine::Rows::at`]).
fn held_out(
    p: &Problem,
    spec: &Spec,
    full: &State,
    folds: &Folds,
    rows: &engine::Rows,
) -> Result<HeldOut, Error> {
    let area = p.ctx.width * p.ctx.height;
    let mut ho = HeldOut::none(0);
    let mut n_in = 0usize;
    let nf = p.data.frames.len();
    let add = |ho: &mut HeldOut, r: &Vec2, sig: &Vec2| {
        ho.chi2 += (r.x / sig.x) * (r.x / sig.x) + (r.y / sig.y) * (r.y / sig.y);
        ho.sum_sq += r.dot(r);
    };
    // the folds' fits side by side, their sums in the folds' order; each starts from `full`,
    // where the stars' rows are the same for every fold
    let train_fit =
        |train: Subset| engine::fit_from(p, spec, train, full, &FitOptions::default(), Some(rows));
    match folds {
        Folds::Frames(fold, k) => {
            let mut groups = vec![0.0; nf];
            let mut local = vec![0.0; nf];
            let idx: Vec<usize> = (0..*k).collect();
            let fitted = par_map(&idx, p.threads, |&f| -> Result<_, Error> {
                let train: Vec<bool> = fold.iter().map(|&x| x != f).collect();
                let test: Vec<bool> = fold.iter().map(|&x| x == f).collect();
                if !test.iter().any(|&t| t) {
                    return Ok(None);
                }
                let tr = train_fit(Subset::Frames(&train))?;
                let te = engine::fit(
                    p,
                    spec,
                    Subset::Frames(&test),
                    &tr.state,
                    &FitOptions {
                        globals: false,
                        ..FitOptions::default()
                    },
                )?;
                let res = engine::residuals_in(p, spec, &te.state, Subset::Frames(&test))?;
                Ok(Some((test, te.state, res)))
            })?;
            for one in fitted {
                let Some((test, st, res)) = one? else {
                    continue;
                };
                let has_local = spec.has(Kind::Local);
                for (kf, fr) in res.iter().enumerate() {
                    if !test[kf] {
                        continue;
                    }
                    let mut n_frame = 0usize;
                    for (i, r) in fr.iter().enumerate() {
                        let Some(r) = r else { continue };
                        let sig = engine::star_sigma(p, &st, kf, i);
                        groups[kf] += engine::nll_star(r, &sig, st.eps, area);
                        if !st.outlier[kf][i] {
                            add(&mut ho, r, &sig);
                            n_frame += 1;
                        }
                    }
                    n_in += n_frame;
                    let nl = if has_local && n_frame >= 2 { 1.0 } else { 0.0 };
                    local[kf] = nl;
                    ho.dof += (2 * n_frame) as f64 - 3.0 - nl;
                }
            }
            ho.groups = groups;
            ho.local = local;
        }
        Folds::Stars(fold, k) => {
            let mut groups = vec![0.0; *k];
            let idx: Vec<usize> = (0..*k).collect();
            let fitted = par_map(&idx, p.threads, |&f| -> Result<_, Error> {
                let train: Vec<Vec<bool>> = fold
                    .iter()
                    .map(|fr| fr.iter().map(|&x| x != f).collect())
                    .collect();
                let tr = train_fit(Subset::Stars(&train))?;
                let test: Vec<Vec<bool>> = train
                    .iter()
                    .map(|fr| fr.iter().map(|&t| !t).collect())
                    .collect();
                let res = engine::residuals_in(p, spec, &tr.state, Subset::Stars(&test))?;
                Ok((tr.state, res))
            })?;
            for (f, one) in fitted.into_iter().enumerate() {
                let (st, res) = one?;
                for (kf, fr) in res.iter().enumerate() {
                    for (i, r) in fr.iter().enumerate() {
                        // the fold's held-out stars (the others were not predicted)
                        let Some(r) = r else { continue };
                        let sig = engine::star_sigma(p, &st, kf, i);
                        groups[f] += engine::nll_star(r, &sig, st.eps, area);
                        // classify the held-out star by the trained mixture
                        if !engine::is_outlier(r, &sig, st.eps, area) {
                            add(&mut ho, r, &sig);
                            n_in += 1;
                            ho.dof += 2.0;
                        }
                    }
                }
            }
            ho.local = vec![0.0; groups.len()];
            ho.groups = groups;
        }
    }
    let dof = ho.dof.max(1.0);
    ho.nll = ho.groups.iter().sum();
    ho.rms_px = math::sqrt(ho.sum_sq / (2 * n_in.max(1)) as f64);
    ho.gap = ho.chi2 / dof - 1.0;
    ho.gap_trusted_noise = ho.sum_sq / (p.sigma0 * p.sigma0) / dof - 1.0;
    Ok(ho)
}

/// A model fitted to all frames with its held-out evaluation.
#[derive(Debug, Clone)]
pub(crate) struct Evaluated {
    pub(crate) spec: Spec,
    pub(crate) fit: Fit,
    pub(crate) nll: f64,
    pub(crate) held_out: HeldOut,
    /// Every star's rows at the fit ([`engine::Rows::at`] there), made with the held-out
    /// evaluation (`None` without it), for what starts from the fit: its held-out folds, the
    /// gap's replicas, and the models with a noise effect more or the outlier mixture, which
    /// predict as this one ([`Spec::predicts_as`]).
    pub(crate) rows: Option<Arc<engine::Rows>>,
}

/// [`evaluate_with`] with the held-out evaluation of `folds`.
fn evaluate(
    p: &Problem,
    spec: Spec,
    init: &State,
    folds: &Folds,
    from: Option<&Arc<engine::Rows>>,
) -> Result<Evaluated, Error> {
    evaluate_with(p, spec, init, Some(folds), from)
}

/// A model fitted to all frames, without held-out evaluation ([`super::joint`]).
pub(crate) fn evaluate_in_sample(
    p: &Problem,
    spec: Spec,
    init: &State,
) -> Result<Evaluated, Error> {
    evaluate_with(p, spec, init, None, None)
}

/// `spec` fitted to all frames from `init` (its first build from `from`, the rows of the model
/// it grows from, where they serve: [`engine::Rows::serves`]) and, with `folds`, its held-out
/// evaluation (else all zero), which starts from the rows of the fit's end (kept in the
/// result).
fn evaluate_with(
    p: &Problem,
    spec: Spec,
    init: &State,
    folds: Option<&Folds>,
    from: Option<&Arc<engine::Rows>>,
) -> Result<Evaluated, Error> {
    let o = FitOptions::default();
    let start = from.map(Arc::as_ref);
    let Some(folds) = folds else {
        let fit = engine::fit_from(p, &spec, Subset::All, init, &o, start)?;
        let nll = nll_of(p, &spec, &fit.state, start)?;
        return Ok(Evaluated {
            spec,
            fit,
            nll,
            held_out: HeldOut::none(p.data.frames.len()),
            rows: None,
        });
    };
    let (fit, kept) = engine::fit_kept(p, &spec, Subset::All, init, &o, start, true)?;
    // the rows of the fit's last build, which predicted every star at the end state (else made
    // there, or those it started from where they serve the end): their predicted pixels are
    // those of the fit's residuals
    let rows = match (kept, from) {
        (Some(r), _) => Arc::new(r),
        (None, Some(r)) if r.serves(p, &spec, &fit.state) => Arc::clone(r),
        (None, _) => Arc::new(engine::Rows::at(p, &spec, &fit.state)),
    };
    let nll = nll_of(p, &spec, &fit.state, Some(&rows))?;
    let held_out = held_out(p, &spec, &fit.state, folds, &rows)?;
    Ok(Evaluated {
        spec,
        fit,
        nll,
        held_out,
        rows: Some(rows),
    })
}

/// The parameters of effect `e` in the evaluated model, their 1-sigma multiplied by `√ĉ` (the
/// quasi-likelihood standard errors) for a model without a noise effect.
pub(crate) fn params_of(p: &Problem, ev: &Evaluated, e: Effect) -> Vec<ParamEstimate> {
    let names = e.param_names(&p.ctx);
    let j = ev.spec.effects.iter().position(|x| *x == e).unwrap_or(0);
    let off = State::theta_offset(&ev.spec, p, j);
    let st = &ev.fit.state;
    let q = if ev.spec.has(Kind::Noise) {
        1.0
    } else {
        math::sqrt(ev.fit.dispersion())
    };
    // the globals are the camera's free parameters, then the effects' (theta)
    let nf = p.free.len();
    let est = |name: &str, value: f64, sigma: f64| ParamEstimate {
        name: String::from(name),
        value,
        sigma,
        unit: String::new(),
    };
    let mut out: Vec<ParamEstimate> = names
        .iter()
        .enumerate()
        .map(|(c, n)| {
            let sg = ev
                .fit
                .sigma_globals
                .get(nf + off + c)
                .copied()
                .unwrap_or(0.0);
            est(n, st.theta[off + c], sg * q)
        })
        .collect();
    match e {
        Effect::MisidentifiedStars => {
            let n_out: usize = st.outlier.iter().flatten().filter(|&&o| o).count();
            let n = p.data.n_stars().max(1) as f64;
            out.push(est(
                "epsilon",
                st.eps,
                math::sqrt(st.eps * (1.0 - st.eps) / n),
            ));
            out.push(est("n_wrong", n_out as f64, math::sqrt(n_out as f64)));
        }
        Effect::CentroidNoise | Effect::AnisotropicNoise | Effect::NoiseVsMagnitude => {
            for (n, v, s) in engine::noise_params(p, &ev.fit, e) {
                out.push(est(n, v, s));
            }
        }
        Effect::FrameScaleVariation => {
            // the scales about their mean (the mean is the focal length's, or with it fixed
            // a static scale error), RMS by the delta method
            let idx: Vec<usize> = (0..p.data.frames.len()).collect();
            let n = idx.len().max(1) as f64;
            let mean = idx.iter().map(|&k| st.local[k]).sum::<f64>() / n;
            let dev: Vec<f64> = idx.iter().map(|&k| st.local[k] - mean).collect();
            let rms = math::sqrt(dev.iter().map(|d| d * d).sum::<f64>() / n);
            let var = idx
                .iter()
                .zip(&dev)
                .map(|(&k, d)| {
                    let s = ev.fit.sigma_local[k] * q;
                    d * d * (s * s)
                })
                .sum::<f64>();
            let s_rms = if rms > 0.0 {
                math::sqrt(var) / (n * rms)
            } else {
                0.0
            };
            out.push(est("scale_rms", rms, s_rms));
            // do the scales follow what the frames carry? (a focal length that changes with
            // temperature or time non-linearly is a scale per frame too)
            let temps: Vec<Option<f64>> = p.data.frames.iter().map(|f| f.temp_c).collect();
            let times: Vec<Option<f64>> = p.data.frames.iter().map(|f| f.time_s).collect();
            for (name, xs) in [("r2_vs_temp_c", temps), ("r2_vs_time_s", times)] {
                if let Some(r2) = quadratic_r2(&xs, &dev) {
                    out.push(est(name, r2, 0.0));
                }
            }
            for (&k, d) in idx.iter().zip(&dev) {
                let name = alloc::format!("scale[{}]", p.data.frames[k].label);
                out.push(ParamEstimate {
                    name,
                    value: *d,
                    sigma: ev.fit.sigma_local[k] * q,
                    unit: String::new(),
                });
            }
        }
        Effect::AtmosphericRefraction => {
            // report A in arc-seconds and the zenith in degrees
            for pe in &mut out {
                let k = if pe.name == "A" {
                    crate::ARCSEC_PER_RAD
                } else {
                    180.0 / core::f64::consts::PI
                };
                if pe.name == "A" {
                    pe.name = String::from("A_arcsec");
                } else {
                    pe.name.push_str("_deg");
                }
                pe.value *= k;
                pe.sigma *= k;
            }
        }
        Effect::PixelScaleAsymmetry => {
            // the basis is on the observed offset: dy_obs (1 - e) = dy_camera
            if let Some(e0) = out.first().cloned() {
                let k = 1.0 - e0.value;
                out.push(est("fy_over_fx", 1.0 / k, e0.sigma / (k * k)));
            }
        }
        Effect::FocalDriftTime => {
            for pe in &mut out {
                if pe.name == "c" {
                    pe.name = String::from("c_per_hour");
                }
            }
        }
        _ => {}
    }
    for pe in &mut out {
        pe.unit = e.param_unit(&pe.name, &p.ctx);
    }
    out
}

/// Why `e` cannot join `spec`, if a focal length per frame would be there twice: a plate scale
/// per frame contains any focal length that is a function of the frame (its temperature or
/// time), so it and `thermal_focal` or `focal_drift_time` are not fitted together.
fn overlap(spec: &Spec, e: Effect) -> Option<&'static str> {
    let has = |x: Effect| spec.effects.contains(&x);
    match e {
        Effect::FrameScaleVariation if has(Effect::ThermalFocal) || has(Effect::FocalDriftTime) => {
            Some("the model already has a focal length per frame (thermal_focal or focal_drift_time), which a scale per frame contains")
        }
        Effect::ThermalFocal | Effect::FocalDriftTime if has(Effect::FrameScaleVariation) => {
            Some("the model already has a scale per frame (frame_scale_variation), which contains it")
        }
        _ => None,
    }
}

/// The share of the variance of `ys` that a quadratic in `xs` explains (`R²` of the least
/// squares `y = a + b x + c x²` over the points with an `x`), if at least five points have one
/// and the `x` spread.
fn quadratic_r2(xs: &[Option<f64>], ys: &[f64]) -> Option<f64> {
    let pts: Vec<(f64, f64)> = xs
        .iter()
        .zip(ys)
        .filter_map(|(x, y)| x.map(|x| (x, *y)))
        .collect();
    if pts.len() < 5 {
        return None;
    }
    let n = pts.len() as f64;
    let xm = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let xs2 = pts.iter().map(|p| (p.0 - xm) * (p.0 - xm)).sum::<f64>() / n;
    if !(xs2 > 0.0) {
        return None;
    }
    let sd = math::sqrt(xs2);
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for &(x, y) in &pts {
        let u = (x - xm) / sd;
        let row = nalgebra::Vector3::new(1.0, u, u * u);
        ata += row * row.transpose();
        atb += row * y;
    }
    let c = ata.cholesky()?.solve(&atb);
    let ym = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let (mut ss_res, mut ss_tot) = (0.0, 0.0);
    for &(x, y) in &pts {
        let u = (x - xm) / sd;
        let f = c[0] + c[1] * u + c[2] * u * u;
        ss_res += (y - f) * (y - f);
        ss_tot += (y - ym) * (y - ym);
    }
    (ss_tot > 0.0).then(|| 1.0 - ss_res / ss_tot)
}

/// Parameters `e` adds to the model of `spec`.
fn added_params(p: &Problem, spec: &Spec, e: Effect) -> usize {
    if e.kind() == Kind::Noise {
        effects::noise_dof(&spec.with(e).effects) - effects::noise_dof(&spec.effects)
    } else {
        e.n_params(&p.ctx)
    }
}

/// How a selection runs: on all data with the held-out test, or on a resample without it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Every test.
    Full,
    /// The likelihood-ratio and BIC tests only (a bootstrap resample).
    InSample,
}

fn score(
    p: &Problem,
    base: &Evaluated,
    e: Effect,
    folds: &Folds,
    n_cand: usize,
    alpha: f64,
    mode: Mode,
) -> (Score, Option<Evaluated>) {
    let k = added_params(p, &base.spec, e);
    let mut sc = Score {
        effect: e,
        skipped: None,
        params: Vec::new(),
        lrt: 0.0,
        lrt_p: 1.0,
        lrt_raw: 0.0,
        dispersion: 1.0,
        delta_bic: 0.0,
        k,
        held_out: None,
        held_out_improvement: 0.0,
        held_out_z: 0.0,
        p_threshold: alpha / n_cand.max(1) as f64,
        passes: false,
    };
    if let Some(why) = e.not_applicable(&p.ctx, p.data.frames.len(), &p.free) {
        sc.skipped = Some(String::from(why));
        return (sc, None);
    }
    if k == 0 {
        sc.skipped = Some(String::from(
            "adds no parameter to the noise model already estimated",
        ));
        return (sc, None);
    }
    if let Some(why) = overlap(&base.spec, e) {
        sc.skipped = Some(String::from(why));
        return (sc, None);
    }
    let spec = base.spec.with(e);
    let init = State::extend(&base.fit.state, &base.spec, &spec, p);
    let with_folds = (mode == Mode::Full).then_some(folds);
    let ev = match evaluate_with(p, spec, &init, with_folds, base.rows.as_ref()) {
        Ok(ev) => ev,
        Err(Error::Degenerate(why)) => {
            sc.skipped = Some(String::from(why));
            return (sc, None);
        }
        Err(Error::BehindCamera) if e == Effect::AtmosphericRefraction => {
            sc.skipped = Some(String::from(
                "not a ground test: refraction toward any fitted zenith moves stars off the detector",
            ));
            return (sc, None);
        }
        Err(err) => {
            sc.skipped = Some(alloc::format!("fit failed: {err}"));
            return (sc, None);
        }
    };
    let n_obs = 2.0 * p.data.n_stars() as f64;
    // quasi-likelihood for the structured effects: over the dispersion of the model with it
    let disp = if e.is_structured() {
        ev.fit.dispersion().max(1e-12)
    } else {
        1.0
    };
    sc.dispersion = disp;
    sc.lrt_raw = base.nll - ev.nll;
    sc.lrt = (sc.lrt_raw / disp).max(0.0);
    sc.lrt_p = chi2_sf(sc.lrt, k as f64);
    sc.delta_bic = k as f64 * math::ln(n_obs) - sc.lrt;
    let d: Vec<f64> = base
        .held_out
        .groups
        .iter()
        .zip(&ev.held_out.groups)
        .zip(ev.held_out.local.iter().zip(&base.held_out.local))
        .map(|((a, b), (le, lb))| (a - b) / disp - (le - lb))
        .collect();
    sc.held_out_improvement = d.iter().sum();
    let n = d.len() as f64;
    if n >= 2.0 {
        let m = d.iter().sum::<f64>() / n;
        let v = d.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0);
        sc.held_out_z = if v > 0.0 { m / math::sqrt(v / n) } else { 0.0 };
    }
    sc.params = params_of(p, &ev, e);
    sc.passes = sc.lrt_p < sc.p_threshold
        && sc.delta_bic < 0.0
        && (mode == Mode::InSample || sc.held_out_improvement > 6.0 * math::sqrt(k as f64));
    sc.held_out = (mode == Mode::Full).then_some(ev.held_out.clone());
    // the model with the effect, for the selection to go on from if the effect is chosen
    let passing = sc.passes.then_some(ev);
    (sc, passing)
}

/// [`crate::par::map`] for the diagnosis (what a worker's panic names).
pub(crate) fn par_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(&T) -> R + Sync,
) -> Result<Vec<R>, Error> {
    crate::par::map(items, threads, "the diagnosis", f)
}

/// [`crate::par::join`] for the diagnosis (what a worker's panic names).
pub(crate) fn par_join<A: Send, B: Send>(
    threads: usize,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> Result<(A, B), Error> {
    crate::par::join(threads, "the diagnosis", a, b)
}

/// Replicas of the gap test: the same stars through the fitted model with noise `σ0`.
fn replicas(
    p: &Problem,
    trusted: &Evaluated,
    rows: Option<&engine::Rows>,
    options: &DiagnoseOptions,
    catalog: &[Vec<f64>],
) -> Result<Vec<(f64, f64, f64)>, Error> {
    // every replica's fit starts from the trusted state with the same stars: the same rows (the
    // trusted evaluation's), whose predicted pixels give the fitted pixels
    let res = engine::residuals_from(p, &trusted.spec, &trusted.fit.state, rows)?;
    let idx: Vec<usize> = (0..options.n_sim).collect();
    let out = par_map(
        &idx,
        options.threads,
        |&k| -> Result<(f64, f64, f64), Error> {
            let mut rng = Rng::for_trial(options.seed, k as u64);
            // the fitted pixels with new noise, star by star in order; without the labels,
            // which a replica's fit and interstar statistic never report (a copy of each label
            // would cost a replica of 10^5 stars as many allocations)
            let data = Dataset {
                frames: p
                    .data
                    .frames
                    .iter()
                    .zip(&res)
                    .map(|(fr, rf)| DataFrame {
                        label: String::new(),
                        stars: fr
                            .stars
                            .iter()
                            .zip(rf)
                            .map(|(s, r)| {
                                let noise = Vec2::new(rng.normal(), rng.normal()) * p.sigma0;
                                Star {
                                    px: s.px - r + noise,
                                    label: String::new(),
                                    ..*s
                                }
                            })
                            .collect(),
                        temp_c: fr.temp_c,
                        time_s: fr.time_s,
                    })
                    .collect(),
            };
            let q = Problem {
                data: &data,
                ..p.clone()
            };
            let fit = engine::fit_from(
                &q,
                &trusted.spec,
                Subset::All,
                &trusted.fit.state,
                &FitOptions::default(),
                rows,
            )?;
            let inter = interstar(&q, &fit.state, catalog)?;
            Ok((
                fit.sum_sq / (p.sigma0 * p.sigma0) / fit.dof(),
                fit.rms_px(),
                inter,
            ))
        },
    )?;
    out.into_iter().collect()
}

/// The interstar-angle statistic (seed 001 eq. 19, pairs i<j, RMS over frames' pairs) of the
/// fitted camera: observed pixels back to directions through the camera (ignoring the effects'
/// corrections, which the trusted model does not have), compared with the catalog.
///
/// `catalog` holds each frame's catalog separations in the order of
/// [`crate::calib::pairs`] ([`catalog_angles`]): the replicas of the gap test move the pixels,
/// not the catalog, so the separations are computed once.
fn interstar(p: &Problem, st: &State, catalog: &[Vec<f64>]) -> Result<f64, Error> {
    let mut sum = 0.0;
    let mut n = 0usize;
    for (fr, cat) in p.data.frames.iter().zip(catalog) {
        let cam = match fr.temp_c {
            Some(t) => st.camera.at_temperature(t),
            None => st.camera,
        };
        let dirs: Vec<_> = fr
            .stars
            .iter()
            .map(|s| cam.pixel_to_vector(&s.px))
            .collect::<Result<_, _>>()?;
        // every pair i < j (a sample of them in very large frames)
        crate::calib::pair_angles(&dirs, |k, angles| {
            for (a, b) in angles.iter().zip(cat.iter().skip(k)) {
                sum += (a - b) * (a - b);
                n += 1;
            }
        });
    }
    Ok(math::sqrt(sum / n.max(1) as f64) * crate::ARCSEC_PER_RAD)
}

/// The catalog separations of each frame's pairs, radians, in the order [`interstar`] takes them.
fn catalog_angles(data: &Dataset) -> Vec<Vec<f64>> {
    data.frames
        .iter()
        .map(|fr| {
            let v: Vec<_> = fr.stars.iter().map(|s| s.inertial).collect();
            let mut out = Vec::new();
            crate::calib::pair_angles(&v, |_, a| out.extend_from_slice(a));
            out
        })
        .collect()
}

/// The calibration options of the trusted model's free parameters.
fn calib_options(p: &Problem) -> CalibOptions {
    let mut o = CalibOptions::attitude_only();
    for q in &p.free {
        o.free[q.index()] = true;
    }
    o
}

/// The camera `calibrate` reaches from `start` (robust screen and gate, QUEST attitudes), if it
/// converges to anything.
fn calibrated(p: &Problem, start: &Camera) -> Option<Camera> {
    let frames = p.data.calib_frames();
    let (opts, robust) = (calib_options(p), RobustOptions::default());
    // the frames screened through `start` already: the same flags, not computed again
    match p.screened.as_ref().and_then(|s| s.of(p, start)) {
        Some(flags) => calibrate_robust_screened(start, &frames, &opts, &robust, flags.to_vec()),
        None => calibrate_robust(start, &frames, &opts, &robust),
    }
    .ok()
    .map(|r| r.result.camera)
}

/// The trusted model fitted from `camera` (attitudes by QUEST through it), if the fit succeeds.
fn fit_from(p: &Problem, camera: &Camera) -> Option<Fit> {
    let mut init = engine::initial_state(p).ok()?;
    init.att = crate::calib::initial_attitudes(camera, &p.data.calib_frames()).ok()?;
    init.camera = *camera;
    engine::fit(
        p,
        &Spec::trusted(),
        Subset::All,
        &init,
        &FitOptions::default(),
    )
    .ok()
}

/// The diagnosis's cost (pixel-space `Σ |r|²`, px²) of the camera `calibrate` reaches from the
/// nominal one, with each frame's attitude refitted to it and the camera held: what
/// [`trusted_start`] must never exceed.
pub fn calibrate_cost(p: &Problem) -> Option<f64> {
    let cam = calibrated(p, &p.nominal)?;
    let mut init = engine::initial_state(p).ok()?;
    init.att = crate::calib::initial_attitudes(&cam, &p.data.calib_frames()).ok()?;
    init.camera = cam;
    let o = FitOptions {
        globals: false,
        ..FitOptions::default()
    };
    engine::fit(p, &Spec::trusted(), Subset::All, &init, &o)
        .ok()
        .map(|f| f.sum_sq)
}

/// The trusted model fitted to all frames from several starting points, the lowest cost kept.
///
/// The pixel-space cost of the trusted model can have several minima when the principal point
/// and the radial terms are free and the nominal values are poor (a wide field with a principal
/// point far from the detector centre): the same parameters can bend the field around either.
/// Starts, in order (the first of equal costs wins, so the result is deterministic):
/// 1. the nominal camera with QUEST attitudes through it;
/// 2. the camera [`calibrate_robust`] reaches from the nominal one (QUEST attitudes, the
///    interstar-angle screen and the residual gate), so the trusted cost is never above what
///    `starcal calibrate` reaches on the same model and data;
/// 3. when the two end in different minima and the principal point is free: `calibrate` started
///    from principal points a quarter of the detector away from the nominal one in each of the
///    eight directions.
pub fn trusted_start(p: &Problem) -> Result<Fit, Error> {
    let nominal = p.nominal;
    // the first two starts do not depend on each other: side by side
    let (first, cal) = par_join(
        p.threads,
        || {
            let first = engine::initial_state(p)?;
            engine::fit(
                p,
                &Spec::trusted(),
                Subset::All,
                &first,
                &FitOptions::default(),
            )
        },
        || calibrated(p, &nominal),
    )?;
    let mut best = first?;
    let consider = |fit: Option<Fit>, best: &mut Fit| {
        if let Some(f) = fit {
            if f.sum_sq < best.sum_sq * (1.0 - 1e-9) {
                *best = f;
            }
        }
    };
    let from_cal = cal.and_then(|c| fit_from(p, &c));
    let several = from_cal
        .as_ref()
        .is_some_and(|f| (f.sum_sq - best.sum_sq).abs() > 1e-6 * best.sum_sq.max(1e-300));
    consider(from_cal, &mut best);
    if several && p.free.contains(&Param::X0) && p.free.contains(&Param::Y0) {
        let offsets = [
            (-1, -1),
            (0, -1),
            (1, -1),
            (-1, 0),
            (1, 0),
            (-1, 1),
            (0, 1),
            (1, 1),
        ];
        // the eight starts side by side, considered in their order
        let fits = par_map(&offsets, p.threads, |&(i, j)| {
            let mut c = nominal;
            c.set(
                Param::X0,
                nominal.get(Param::X0) + 0.25 * nominal.width * f64::from(i),
            );
            c.set(
                Param::Y0,
                nominal.get(Param::Y0) + 0.25 * nominal.height * f64::from(j),
            );
            calibrated(p, &c).and_then(|c| fit_from(p, &c))
        })?;
        for fit in fits {
            consider(fit, &mut best);
        }
    }
    Ok(best)
}

/// What one phase of the greedy selection reached.
#[derive(Debug, Clone)]
struct Phase {
    current: Evaluated,
    rounds: Vec<Vec<Score>>,
    steps: Vec<Step>,
}

/// Greedy forward selection from `start` among `cands` (those not yet in the model), until no
/// candidate passes or the model has `limit` effects.
#[allow(
    clippy::too_many_arguments,
    reason = "the selection's state: data, context, the model so far, the candidates and their limits"
)]
fn select(
    p: &Problem,
    start: Evaluated,
    cands: &[Effect],
    folds: &Folds,
    n_cand: usize,
    options: &DiagnoseOptions,
    gap_before: f64,
    threads: usize,
    limit: usize,
    mode: Mode,
) -> Result<Phase, Error> {
    let mut current = start;
    let mut rounds: Vec<Vec<Score>> = Vec::new();
    let mut steps: Vec<Step> = Vec::new();
    // a held-out gap below zero is residuals at (or, by chance, under) the noise: closed
    let shrink = |g: f64| {
        if gap_before > 0.0 {
            1.0 - g.max(0.0) / gap_before
        } else {
            0.0
        }
    };
    loop {
        let left: Vec<Effect> = cands
            .iter()
            .copied()
            .filter(|e| !current.spec.effects.contains(e))
            .collect();
        if left.is_empty() || current.spec.effects.len() >= limit {
            break;
        }
        let (scores, mut evaluated): (Vec<Score>, Vec<Option<Evaluated>>) =
            par_map(&left, threads, |&e| {
                score(p, &current, e, folds, n_cand, options.alpha, mode)
            })?
            .into_iter()
            .unzip();
        // the most probable model among those that pass: lowest BIC (fewer parameters win
        // when two explain the data alike)
        let best = scores
            .iter()
            .filter(|s| s.passes)
            .min_by(|a, b| a.delta_bic.total_cmp(&b.delta_bic));
        let alternatives: Vec<Effect> = best.map_or_else(Vec::new, |b| {
            scores
                .iter()
                .filter(|s| s.passes && s.effect != b.effect && s.delta_bic - b.delta_bic < 2.0)
                .map(|s| s.effect)
                .collect()
        });
        let best = best.map(|s| s.effect);
        rounds.push(scores);
        let Some(e) = best else { break };
        // the chosen effect's model as its score evaluated it (the same call, so the same
        // result as evaluating it again)
        let chosen = left
            .iter()
            .position(|&c| c == e)
            .and_then(|i| evaluated[i].take());
        current = if let Some(ev) = chosen {
            ev
        } else {
            let spec = current.spec.with(e);
            let init = State::extend(&current.fit.state, &current.spec, &spec, p);
            let held = (mode == Mode::Full).then_some(folds);
            evaluate_with(p, spec, &init, held, current.rows.as_ref())?
        };
        steps.push(Step {
            effect: e,
            gap_after: current.held_out.gap,
            gap_after_trusted_noise: current.held_out.gap_trusted_noise,
            shrink_fraction: shrink(current.held_out.gap),
            held_out_rms_px: current.held_out.rms_px,
            alternatives,
            stability: None,
            tentative: false,
        });
    }
    Ok(Phase {
        current,
        rounds,
        steps,
    })
}

/// The two phases of the selection (structured effects, then noise), repeated with the noise's
/// shape as weights while it is not the same for every star.
#[derive(Debug, Clone)]
struct Selection {
    structured: Phase,
    noise: Phase,
}

/// Runs the selection's two phases from the trusted model (`shape`: the noise shape the first
/// structured phase weights the stars with; `passes`: most passes).
fn two_phase(
    p: &Problem,
    trusted: &Evaluated,
    folds: &Folds,
    options: &DiagnoseOptions,
    threads: usize,
    mode: Mode,
    shape: Noise,
    passes: usize,
) -> Result<Selection, Error> {
    let n_cand = options.candidates.len().max(1);
    let structured: Vec<Effect> = options
        .candidates
        .iter()
        .copied()
        .filter(|e| e.is_structured())
        .collect();
    let noise: Vec<Effect> = options
        .candidates
        .iter()
        .copied()
        .filter(|e| !e.is_structured())
        .collect();
    let gap_before = trusted.held_out.gap;
    let mut shape = shape.at_level(p.sigma0);
    let mut last: Option<(Vec<Effect>, Vec<Effect>)> = None;
    let mut out: Option<Selection> = None;
    let held = (mode == Mode::Full).then_some(folds);
    for _pass in 0..passes.max(1) {
        let p1 = Problem {
            noise0: shape,
            ..p.clone()
        };
        let base = if shape.is_isotropic() {
            trusted.clone()
        } else {
            let from = trusted.rows.as_ref();
            evaluate_with(&p1, Spec::trusted(), &trusted.fit.state, held, from)?
        };
        let s1 = select(
            &p1,
            base,
            &structured,
            folds,
            n_cand,
            options,
            gap_before,
            threads,
            options.max_effects,
            mode,
        )?;
        // the noise phase starts from the structured model at the trusted noise
        let start = if shape.is_isotropic() {
            s1.current.clone()
        } else {
            let (spec, from) = (s1.current.spec.clone(), s1.current.rows.as_ref());
            evaluate_with(p, spec, &s1.current.fit.state, held, from)?
        };
        let limit = s1.current.spec.effects.len() + noise.len();
        let s2 = select(
            p, start, &noise, folds, n_cand, options, gap_before, threads, limit, mode,
        )?;
        let found = s2.current.fit.state.noise;
        let sets = (
            s1.current.spec.effects.clone(),
            s2.current.spec.effects.clone(),
        );
        let done = found.is_isotropic()
            || last.as_ref() == Some(&sets)
            || (!s2.current.spec.has(Kind::Noise));
        out = Some(Selection {
            structured: s1,
            noise: s2,
        });
        if done {
            break;
        }
        last = Some(sets);
        shape = found.at_level(p.sigma0);
    }
    out.ok_or(Error::Degenerate("no selection ran"))
}

/// Fewest resamples that measure a stability.
const MIN_RESAMPLES: usize = 2;

/// The weights of a Bayesian-bootstrap resample (Rubin, Ann. Statist. 9, 130, 1981): each
/// frame (for fewer than four frames, each star) an exponential weight, normalised to mean 1,
/// shared by a frame's stars. Unlike drawing frames with replacement it neither drops a frame's
/// attitude nor doubles one, so a resample of a few stars is not judged on fewer distinct stars
/// than its free parameters need; its weights have the multinomial counts' mean and variance.
fn resample_weights(data: &Dataset, folds: &Folds, rng: &mut Rng) -> Vec<Vec<f64>> {
    let mut exp1 = || -math::ln(1.0 - rng.uniform());
    let mut w: Vec<Vec<f64>> = match folds {
        Folds::Frames(..) => data
            .frames
            .iter()
            .map(|f| {
                let x = exp1();
                vec![x; f.stars.len()]
            })
            .collect(),
        Folds::Stars(..) => data
            .frames
            .iter()
            .map(|f| f.stars.iter().map(|_| exp1()).collect())
            .collect(),
    };
    let n = data.n_stars().max(1) as f64;
    let total: f64 = w.iter().flatten().sum();
    let k = if total > 0.0 { n / total } else { 1.0 };
    w.iter_mut().flatten().for_each(|x| *x *= k);
    w
}

/// The effects each bootstrap resample's selection accepts (candidates: those that came near
/// passing on all data), one list per resample.
fn stability(
    p: &Problem,
    trusted: &Evaluated,
    folds: &Folds,
    options: &DiagnoseOptions,
    near: &[Effect],
    shape: Noise,
) -> Result<Vec<Option<Vec<Effect>>>, Error> {
    let idx: Vec<u64> = (0..options.stability_resamples as u64).collect();
    // the resamples' own stream, apart from the replicas'
    let seed = options.seed ^ 0x5ab1_1e5e_ed00_0001;
    par_map(&idx, options.threads, |&b| {
        let mut rng = Rng::for_trial(seed, b);
        let q = Problem {
            weights: Some(resample_weights(p.data, folds, &mut rng)),
            ..p.clone()
        };
        let from = trusted.rows.as_ref();
        let tr = evaluate_with(&q, Spec::trusted(), &trusted.fit.state, None, from).ok()?;
        let mut o = options.clone();
        o.candidates = near.to_vec();
        let sel = two_phase(&q, &tr, folds, &o, 1, Mode::InSample, shape, 1).ok()?;

        Some(sel.noise.current.spec.effects)
    })
}

/// The trusted model fails on held-out data: held-out gap above 1, above `5 √(2/ν_ho)` and above
/// four times the in-sample excess.
fn held_out_failure(trusted: &Evaluated, chi2_dof_real: f64) -> bool {
    let g = trusted.held_out.gap_trusted_noise;
    let noise = math::sqrt(2.0 / trusted.held_out.dof.max(1.0));
    let e_in = chi2_dof_real - 1.0;
    g > 1.0 && g > 5.0 * noise && g > 4.0 * e_in.max(0.0)
}

/// The free parameters in the order they are given up when the stars cannot determine them:
/// the highest-order distortion first, the principal point and the focal length last.
const GIVE_UP: [&[Param]; 9] = [
    &[Param::K3],
    &[Param::S1, Param::S2],
    &[Param::P1, Param::P2],
    &[Param::K2],
    &[Param::Fy],
    &[Param::A1, Param::A2],
    &[Param::K1],
    &[Param::X0, Param::Y0],
    &[Param::A3, Param::A7],
];

/// A smaller free set whose trusted model predicts held-out stars (held-out gap within the
/// bounds of [`held_out_failure`]): parameters given up in the order of [`GIVE_UP`] (each held
/// at its nominal value), the first set that passes; else the smallest tried.
fn suggest_free(p: &Problem, trusted: &Evaluated, folds: &Folds) -> (Vec<Param>, f64) {
    let mut free = p.free.clone();
    let mut last = (free.clone(), trusted.held_out.gap_trusted_noise);
    for group in GIVE_UP {
        if !group.iter().any(|q| free.contains(q)) {
            continue;
        }
        free.retain(|q| !group.contains(q));
        let q = Problem::new(p.data, p.nominal, free.clone(), p.sigma0, p.ctx.site);
        let mut init = trusted.fit.state.clone();
        for g in group {
            if p.nominal.has_param(*g) {
                init.camera.set(*g, p.nominal.get(*g));
            }
        }
        // (other free parameters: other rows)
        let Ok(ev) = evaluate(&q, Spec::trusted(), &init, folds, None) else {
            continue;
        };
        last = (free.clone(), ev.held_out.gap_trusted_noise);
        if !held_out_failure(&ev, ev.fit.chi2 / ev.fit.dof()) {
            break;
        }
    }
    last
}

/// How far beyond the detector's edges, as a fraction of its width and height, a star's catalog
/// direction may land through the nominal camera before it is a gross wrong identification.
pub const GROSS_MARGIN: f64 = 0.1;

/// Stars whose catalog direction the nominal camera cannot image near the detector at the
/// frame's robust QUEST attitude (through the nominal camera, wrong identifications screened by
/// interstar-angle voting): gross wrong identifications, which no model of the library can fit
/// (the mixture of `misidentified_stars` is for stars that still land on the image). A star is
/// gross when its direction does not reach the detector or lands more than [`GROSS_MARGIN`] of
/// the detector's size beyond an edge; a frame left with fewer than two stars goes whole.
/// Returns `[frame][star]` flags. The frames, or the screen of a single large one, run on up to
/// `threads` threads (0: one a core), with the same flags on any number.
///
/// Errors: [`Error::WorkerPanicked`] (a bug).
pub fn gross_misidentifications(
    nominal: &Camera,
    data: &Dataset,
    threads: usize,
) -> Result<Flags, Error> {
    Ok(gross_and_screened(nominal, data, threads)?.0)
}

/// Per frame, per star: a flag.
type Flags = Vec<Vec<bool>>;

/// [`gross_misidentifications`], and the interstar-angle screen's flags of every frame through
/// `nominal` (those [`calibrate_robust`] starts from) when the screen ran on every frame.
pub(crate) fn gross_and_screened(
    nominal: &Camera,
    data: &Dataset,
    threads: usize,
) -> Result<(Flags, Option<Flags>), Error> {
    // several frames side by side, each on one thread; one frame's screen on them all
    let inner = if data.frames.len() == 1 { threads } else { 1 };
    let frames = par_map(&data.frames, threads, |fr| {
        gross_of_frame(nominal, fr, inner)
    })?;
    let mut gross = Vec::with_capacity(frames.len());
    let mut screens = Some(Vec::with_capacity(frames.len()));
    for f in frames {
        let (out, screened) = f?;
        gross.push(out);
        match (screened, screens.as_mut()) {
            (Some(s), Some(all)) => all.push(s),
            _ => screens = None,
        }
    }
    Ok((gross, screens))
}

/// One frame's gross wrong identifications ([`gross_misidentifications`]) and its screen's
/// flags (`None`: not screened, when a pixel has no direction or the robust QUEST fails; then
/// no star is gross). The screen runs on up to `threads` threads.
///
/// Errors: [`Error::WorkerPanicked`] only; the frame's own failures are its `None`.
fn gross_of_frame(
    nominal: &Camera,
    fr: &DataFrame,
    threads: usize,
) -> Result<(Vec<bool>, Option<Vec<bool>>), Error> {
    // a tenth of the detector beyond each edge: true stars through a nominal camera a few per
    // cent off land well inside
    let (mx, my) = (GROSS_MARGIN * nominal.width, GROSS_MARGIN * nominal.height);
    let cam = fr.temp_c.map_or(*nominal, |t| nominal.at_temperature(t));
    let body: Option<Vec<crate::Vec3>> = fr
        .stars
        .iter()
        .map(|s| cam.pixel_to_vector(&s.px).ok())
        .collect();
    let inertial: Vec<crate::Vec3> = fr.stars.iter().map(|s| s.inertial).collect();
    let mut out = vec![false; fr.stars.len()];
    let Some(body) = body else {
        return Ok((out, None));
    };
    let mut screened = vec![false; body.len()];
    let q =
        match crate::attitude::quest_robust_threads(&body, &inertial, None, &mut screened, threads)
        {
            Ok(q) => q,
            Err(e @ Error::WorkerPanicked(_)) => return Err(e),
            Err(_) => return Ok((out, None)),
        };
    let a = q.quaternion.to_dcm();
    for (o, v) in out.iter_mut().zip(&inertial) {
        *o = cam.vector_to_pixel(&(a * v)).map_or(true, |p| {
            !(p.x >= -mx && p.x <= nominal.width + mx && p.y >= -my && p.y <= nominal.height + my)
        });
    }
    if out.iter().filter(|&&x| !x).count() < 2 {
        out.fill(true);
    }
    Ok((out, Some(screened)))
}

/// [`diagnose`] of data without gross wrong identifications (`excluded`: those left out);
/// `screened`: the interstar-angle screen's flags of `data` through `nominal`, if known.
pub(crate) fn diagnose_screened(
    nominal: &Camera,
    data: &Dataset,
    options: &DiagnoseOptions,
    excluded: Vec<String>,
    screened: Option<&[Vec<bool>]>,
) -> Result<Diagnosis, Error> {
    let given = *nominal;
    if !(options.noise_px > 0.0 && options.noise_px.is_finite()) {
        return Err(Error::InvalidParameter {
            name: "noise_px",
            reason: "the trusted centroid noise must be positive",
        });
    }
    if options.n_sim > MAX_REPLICAS {
        return Err(Error::InvalidParameter {
            name: "n_sim",
            reason: "at most 10000 replicas",
        });
    }
    if options.stability_resamples > MAX_RESAMPLES {
        return Err(Error::InvalidParameter {
            name: "stability_resamples",
            reason: "at most 10000 resamples",
        });
    }
    if !(options.stability_threshold >= 0.0 && options.stability_threshold <= 1.0) {
        return Err(Error::InvalidParameter {
            name: "stability_threshold",
            reason: "a fraction in [0, 1]",
        });
    }
    nominal.validate()?;
    if data.frames.is_empty() || data.n_stars() < 6 {
        return Err(Error::TooFewStars {
            needed: 6,
            got: data.n_stars(),
        });
    }
    let mut nominal = *nominal;
    if options.free.contains(&Param::Fy) {
        // calibrating fy means non-square pixels (starting at fy = f)
        if nominal.square_pixels {
            nominal.square_pixels = false;
            nominal.set(Param::Fy, nominal.get(Param::F));
        }
    }
    let mut free: Vec<Param> = Vec::new();
    for q in &options.free {
        if nominal.has_param(*q) && !free.contains(q) {
            free.push(*q);
        }
    }
    // every held-out training set must leave more coordinates than unknowns
    let k = options.folds.max(2);
    let nf = data.frames.len();
    let unknowns = 3 * nf + free.len() + 4;
    let needed = if nf >= MIN_FRAMES_BY_FRAME {
        unknowns
    } else {
        (unknowns * k).div_ceil(k - 1)
    };
    if 2 * data.n_stars() < needed + 2 {
        return Err(Error::TooFewStars {
            needed: needed.div_ceil(2) + 1,
            got: data.n_stars(),
        });
    }
    if nf < MIN_FRAMES_BY_FRAME && k > data.n_stars() {
        return Err(Error::InvalidParameter {
            name: "folds",
            reason: "more folds than stars to hold out",
        });
    }
    let mut p = Problem::new(data, nominal, free, options.noise_px, options.site);
    p.threads = options.threads;
    p.screened = screened.map(|flags| engine::Screened {
        data,
        camera: given,
        flags,
    });
    let folds = plan(data, options.folds);
    // the catalog separations of the interstar statistics on a thread of their own while the
    // trusted model is sought, whose calibration keeps one thread busy
    let (start, catalog) = par_join(p.threads, || trusted_start(&p), || catalog_angles(p.data))?;
    let init = start?.state;
    let trusted = evaluate(&p, Spec::trusted(), &init, &folds, None)?;
    let rows = trusted.rows.as_deref();

    // the gap
    let fit = &trusted.fit;
    let dof = fit.dof() as usize;
    let chi2_real = fit.sum_sq / (p.sigma0 * p.sigma0);
    // the gap's replicas start from the trusted model's rows at its fit (which also give its
    // residuals); the real frames' interstar statistic and the breakdown of where the residuals
    // depart (one thread each) run beside them
    let trusted_residuals = engine::residuals_from(&p, &trusted.spec, &fit.state, rows)?;
    let plane = findings::Plane {
        x0: fit.state.camera.get(Param::X0),
        y0: fit.state.camera.get(Param::Y0),
        width: nominal.width,
        height: nominal.height,
    };
    let (sims, (interstar_real, mut breakdown)) = par_join(
        p.threads,
        || replicas(&p, &trusted, rows, options, &catalog),
        || {
            let inter = interstar(&p, &fit.state, &catalog);
            let residuals: Vec<Vec<Option<Vec2>>> = trusted_residuals
                .iter()
                .map(|f| f.iter().map(|r| Some(*r)).collect())
                .collect();
            let breakdown = findings::breakdown(data, &residuals, p.sigma0, &plane, options.alpha);
            (inter, breakdown)
        },
    )?;
    let (sims, interstar_real) = (sims?, interstar_real?);
    let ns = sims.len().max(1) as f64;
    let mean = sims.iter().map(|s| s.0).sum::<f64>() / ns;
    let var = sims
        .iter()
        .map(|s| (s.0 - mean) * (s.0 - mean))
        .sum::<f64>()
        / (ns - 1.0).max(1.0);
    let chi2_dof_real = chi2_real / dof as f64;
    let p_value = chi2_sf(chi2_real, dof as f64);
    let exceed = sims.iter().filter(|s| s.0 >= chi2_dof_real).count();
    let omnibus = p_value < options.alpha;
    let mut gap = Gap {
        significant: omnibus,
        omnibus_significant: omnibus,
        effect_beyond_omnibus: false,
        chi2_dof_real,
        chi2_dof_sim: mean,
        chi2_dof_sim_std: math::sqrt(var),
        chi2_real,
        dof,
        p_value,
        p_value_sim: (1 + exceed) as f64 / (sims.len() + 1) as f64,
        rms_real_px: fit.rms_px(),
        rms_sim_px: sims.iter().map(|s| s.1).sum::<f64>() / ns,
        interstar_real_arcsec: interstar_real,
        interstar_sim_arcsec: sims.iter().map(|s| s.2).sum::<f64>() / ns,
    };

    // does the trusted model predict held-out stars at all?
    let overfit = if held_out_failure(&trusted, chi2_dof_real) {
        let (suggested_free, suggested_held_out_gap) = suggest_free(&p, &trusted, &folds);
        let ho = &trusted.held_out;
        breakdown.findings.push(Finding {
            kind: super::findings::FindingKind::HeldOut,
            what: alloc::format!(
                "the trusted model predicts held-out stars with chi2/nu = {:.3} while it fits its own with {:.3}: too many free parameters for these stars",
                ho.gap_trusted_noise + 1.0,
                chi2_dof_real
            ),
            value: ho.gap_trusted_noise,
            z: (ho.gap_trusted_noise - chi2_dof_real.max(1.0) + 1.0)
                / math::sqrt(2.0 / ho.dof.max(1.0)),
            p_value: chi2_sf(ho.sum_sq / (p.sigma0 * p.sigma0), ho.dof.max(1.0)),
            significant: true,
        });
        Some(Overfit {
            held_out_gap: ho.gap_trusted_noise,
            in_sample_gap: chi2_dof_real - 1.0,
            suggested_free,
            suggested_held_out_gap,
        })
    } else {
        None
    };

    // which effect: structured effects, then the noise
    let sel = two_phase(
        &p,
        &trusted,
        &folds,
        options,
        options.threads,
        Mode::Full,
        Noise::isotropic(p.sigma0),
        3,
    )?;
    let gap_before = trusted.held_out.gap;
    let current = &sel.noise.current;
    let mut steps: Vec<Step> = sel.structured.steps.clone();
    steps.extend(sel.noise.steps.iter().cloned());
    gap.effect_beyond_omnibus = !omnibus && !steps.is_empty();

    // stability of each accepted effect on bootstrap resamples
    let mut n_resamples = 0;
    if !steps.is_empty() && options.stability_resamples >= MIN_RESAMPLES {
        let rounds = sel.structured.rounds.iter().chain(&sel.noise.rounds);
        let mut near: Vec<Effect> = Vec::new();
        for r in rounds {
            for s in r {
                if s.skipped.is_none() && s.lrt_p < 1e-2 && !near.contains(&s.effect) {
                    near.push(s.effect);
                }
            }
        }
        // in the library's order, so a resample's selection sees them as the main one does
        near.sort();
        // the resamples weight the structured fits with the noise shape found on all data
        let shape = sel.noise.current.fit.state.noise;
        let outs = stability(&p, &trusted, &folds, options, &near, shape)?;
        let done: Vec<&Vec<Effect>> = outs.iter().flatten().collect();
        n_resamples = done.len();
        if n_resamples >= MIN_RESAMPLES {
            // a noise level estimated by any noise effect supports centroid_noise, which the
            // others contain
            let supports = |v: &Vec<Effect>, e: Effect| {
                v.contains(&e)
                    || (e == Effect::CentroidNoise && v.iter().any(|x| !x.is_structured()))
            };
            for s in &mut steps {
                let c = done.iter().filter(|v| supports(v, s.effect)).count();
                let f = c as f64 / n_resamples as f64;
                s.stability = Some(f);
                s.tentative = f < options.stability_threshold;
            }
        }
    }

    let params = current
        .spec
        .effects
        .iter()
        .map(|&e| (e, params_of(&p, current, e)))
        .collect();
    let outliers = data
        .frames
        .iter()
        .zip(&current.fit.state.outlier)
        .flat_map(|(fr, o)| {
            fr.stars
                .iter()
                .zip(o)
                .filter(|(_, &o)| o)
                .map(|(s, _)| alloc::format!("{}/{}", fr.label, s.label))
        })
        .collect();
    let final_residuals = engine::residuals(&p, &current.spec, &current.fit.state)?;
    let shrink = |g: f64| {
        if gap_before > 0.0 {
            1.0 - g.max(0.0) / gap_before
        } else {
            0.0
        }
    };
    let structured_ho = &sel.structured.current.held_out;
    let shrink_structured =
        (!sel.structured.steps.is_empty() && trusted.held_out.gap_trusted_noise > 0.0).then(|| {
            1.0 - structured_ho.gap_trusted_noise.max(0.0) / trusted.held_out.gap_trusted_noise
        });
    // what is left: the RMS centroid error per axis of the final model over the trusted noise
    let fdof = current.fit.dof();
    let noise_excess = math::sqrt(current.fit.sum_sq / fdof) / p.sigma0;
    let verdict = Verdict {
        effects: current.spec.effects.clone(),
        gap_before,
        gap_after_held_out: current.held_out.gap,
        shrink_fraction: shrink(current.held_out.gap),
        shrink_fraction_structured: shrink_structured,
        gap_noise: math::sqrt(2.0 / trusted.held_out.dof.max(1.0)),
        rms_before_px: trusted.held_out.rms_px,
        rms_after_px: current.held_out.rms_px,
        tentative: steps
            .iter()
            .filter(|s| s.tentative)
            .map(|s| s.effect)
            .collect(),
        steps,
        params,
        noise_px: current.fit.state.noise.level(),
        noise: current.fit.state.noise,
        noise_excess,
        noise_excess_sigma: noise_excess / math::sqrt(2.0 * fdof),
        outliers,
        stability_resamples: n_resamples,
        overfit,
    };
    let mut effects_first: Vec<Score> = sel.structured.rounds.first().cloned().unwrap_or_default();
    effects_first.extend(sel.noise.rounds.first().cloned().unwrap_or_default());
    let mut rounds = sel.structured.rounds.clone();
    rounds.extend(sel.noise.rounds.iter().cloned());
    Ok(Diagnosis {
        n_frames: data.frames.len(),
        n_stars: data.n_stars(),
        folds_by: folds.by(),
        folds: folds.k(),
        gap,
        breakdown,
        effects: effects_first,
        rounds,
        verdict,
        trusted_camera: trusted.fit.state.camera,
        final_camera: current.fit.state.camera,
        final_theta: current.fit.state.theta.clone(),
        trusted_residuals,
        final_residuals,
        context: p.ctx,
        trusted_noise_px: p.sigma0,
        trusted_free: p.free.clone(),
        stability_threshold: options.stability_threshold,
        excluded,
        excluded_index: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::Catalog;
    use crate::diagnose::diagnose;
    use crate::diagnose::inject::{self, Scenario};

    fn data(effects: Vec<(Effect, f64)>, n_frames: usize, noise: f64, seed: u64) -> Dataset {
        let cat = Catalog::bundled().unwrap();
        let s = Scenario::new("t", effects, n_frames, 30, noise, seed);
        inject::generate(&s, &cat).unwrap()
    }

    fn opts(noise: f64) -> DiagnoseOptions {
        let mut o = DiagnoseOptions::new(noise, inject::SUITE_FREE.to_vec());
        o.n_sim = 5;
        o.threads = 1;
        o
    }

    #[test]
    fn the_engine_recovers_an_effect_from_noise_free_data() {
        let d = data(vec![(Effect::ThinPrism, 2.5e-7)], 8, 0.0, 11);
        let cam = inject::suite_camera();
        let free = inject::SUITE_FREE.to_vec();
        let p = Problem::new(&d, cam, free, 0.05, None);
        let init = engine::initial_state(&p).unwrap();
        let spec = Spec::trusted().with(Effect::ThinPrism);
        let init = State::extend(&init, &Spec::trusted(), &spec, &p);
        let fit = engine::fit(&p, &spec, Subset::All, &init, &FitOptions::default()).unwrap();
        let rms = math::sqrt(fit.sum_sq / (2 * fit.n_inliers) as f64);
        assert!(rms < 2e-3, "rms {rms}");
        approx::assert_relative_eq!(fit.state.theta[0], 2.5e-7, max_relative = 0.02);
        approx::assert_relative_eq!(fit.state.theta[1], 0.7 * 2.5e-7, max_relative = 0.02);
        // the trusted model alone cannot fit it
        let t = engine::fit(
            &p,
            &Spec::trusted(),
            Subset::All,
            &engine::initial_state(&p).unwrap(),
            &FitOptions::default(),
        )
        .unwrap();
        assert!(t.sum_sq > 100.0 * fit.sum_sq);
    }

    #[test]
    fn null_data_show_no_gap_and_a_prism_is_named_with_its_parameters() {
        let cam = inject::suite_camera();
        let d = data(Vec::new(), 12, 0.05, 21);
        let r = diagnose(&cam, &d, &opts(0.05)).unwrap();
        assert!(!r.gap.significant, "{:?}", r.verdict.effects);
        assert!(r.verdict.effects.is_empty());
        assert!((r.gap.chi2_dof_real - 1.0).abs() < 0.15);
        assert_eq!(r.folds_by, "frames");
        assert_eq!(r.effects.len(), Effect::ALL.len());
        let d = data(vec![(Effect::ThinPrism, 4e-7)], 12, 0.05, 22);
        let r = diagnose(&cam, &d, &opts(0.05)).unwrap();
        assert!(r.gap.significant);
        assert_eq!(r.verdict.effects, vec![Effect::ThinPrism]);
        let (_, ps) = &r.verdict.params[0];
        assert!((ps[0].value - 4e-7).abs() < 4.0 * ps[0].sigma, "{ps:?}");
        assert!((ps[1].value - 2.8e-7).abs() < 4.0 * ps[1].sigma, "{ps:?}");
        assert!(
            r.verdict.shrink_fraction > 0.8,
            "{}",
            r.verdict.shrink_fraction
        );
        assert!(r.breakdown.findings.iter().any(|f| f.significant));
    }

    #[test]
    fn a_drifting_principal_point_that_is_also_off_is_one_effect() {
        // truth: the principal point moves 0.25 px/C about the nominal; the lab value the
        // trusted model holds is also off by (+1, -0.5) px
        let d = data(vec![(Effect::ThermalPrincipalPoint, 0.25)], 16, 0.05, 61);
        let mut cam = inject::suite_camera();
        cam.set(Param::X0, 513.0);
        cam.set(Param::Y0, 511.5);
        let r = diagnose(&cam, &d, &opts(0.05)).unwrap();
        assert_eq!(r.verdict.effects, vec![Effect::ThermalPrincipalPoint]);
        let ps = &r.verdict.params[0].1;
        let names: Vec<&str> = ps.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["ax", "ay", "dx0", "dy0"]);
        for (p, want) in ps.iter().zip([0.25, -0.125, -1.0, 0.5]) {
            assert!(
                (p.value - want).abs() < 5.0 * p.sigma + 0.02,
                "{p:?} vs {want}"
            );
        }
    }

    #[test]
    fn the_result_does_not_depend_on_the_thread_count() {
        let cam = inject::suite_camera();
        let d = data(vec![(Effect::ThermalFocal, 1e-5)], 8, 0.05, 71);
        let mut o = opts(0.05);
        let one = diagnose(&cam, &d, &o).unwrap();
        for t in [2, 3, 0] {
            o.threads = t;
            let r = diagnose(&cam, &d, &o).unwrap();
            assert!(r == one, "threads {t}");
        }
        assert_eq!(one.verdict.effects, vec![Effect::ThermalFocal]);
    }

    #[test]
    fn wrong_identifications_are_found_by_name() {
        let cam = inject::suite_camera();
        let mut d = data(Vec::new(), 10, 0.05, 31);
        // three stars get the catalog direction of a neighbour half a degree away
        let moved = [(1usize, 3usize), (4, 0), (7, 10)];
        for &(k, i) in &moved {
            let v = d.frames[k].stars[i].inertial;
            let e = v.cross(&crate::Vec3::z()).normalize();
            d.frames[k].stars[i].inertial = (v + e * 0.009).normalize();
        }
        let r = diagnose(&cam, &d, &opts(0.05)).unwrap();
        assert_eq!(r.verdict.effects, vec![Effect::MisidentifiedStars]);
        let mut want: Vec<String> = moved
            .iter()
            .map(|&(k, i)| alloc::format!("{}/{}", d.frames[k].label, d.frames[k].stars[i].label))
            .collect();
        want.sort();
        let mut got = r.verdict.outliers.clone();
        got.sort();
        assert_eq!(got, want);
    }

    #[test]
    fn a_single_frame_is_held_out_by_star_and_bad_options_are_errors() {
        let cam = inject::suite_camera();
        let d = data(Vec::new(), 1, 0.05, 41);
        let r = diagnose(&cam, &d, &opts(0.05)).unwrap();
        assert_eq!(r.folds_by, "stars");
        assert!(r
            .effects
            .iter()
            .any(|s| s.effect == Effect::ThermalFocal && s.skipped.is_some()));
        assert!(matches!(
            diagnose(&cam, &d, &opts(0.0)),
            Err(Error::InvalidParameter { .. })
        ));
        assert!(matches!(
            diagnose(&cam, &Dataset::default(), &opts(0.05)),
            Err(Error::TooFewStars { .. })
        ));
    }
}

#[cfg(test)]
mod refraction_tests {
    use super::*;
    use crate::catalog::Catalog;
    use crate::diagnose::inject::{self, Scenario};
    use crate::diagnose::{diagnose, Site};

    #[test]
    fn refraction_finds_the_site_latitude_and_a_known_site_fits_only_the_constant() {
        let cat = Catalog::bundled().unwrap();
        let s = Scenario::new(
            "r",
            alloc::vec![(Effect::AtmosphericRefraction, 1.0)],
            12,
            40,
            0.05,
            51,
        );
        let d = inject::generate(&s, &cat).unwrap();
        let cam = inject::suite_camera();
        let mut o = DiagnoseOptions::new(0.05, inject::SUITE_FREE.to_vec());
        o.n_sim = 3;
        let r = diagnose(&cam, &d, &o).unwrap();
        assert_eq!(r.verdict.effects, vec![Effect::AtmosphericRefraction]);
        let ps = &r.verdict.params[0].1;
        let get = |n: &str| ps.iter().find(|p| p.name == n).unwrap().clone();
        // the generator's site is at 40 deg; Saemundsson's formula is ~58" tan z at these heights
        let lat = get("lat_deg");
        assert!((lat.value - 40.0).abs() < 1.0 + 4.0 * lat.sigma, "{lat:?}");
        let a = get("A_arcsec");
        assert!((a.value - 58.0).abs() < 4.0, "{a:?}");
        // the same zenith from a site: GMST(0) + lon = lst0
        let lst0 = math::deg2rad(get("lst0_deg").value);
        o.site = Some(Site {
            lat: math::deg2rad(lat.value),
            lon: lst0 - math::deg2rad(280.460_618_37),
        });
        let r2 = diagnose(&cam, &d, &o).unwrap();
        assert_eq!(r2.verdict.effects, vec![Effect::AtmosphericRefraction]);
        let ps2 = &r2.verdict.params[0].1;
        assert_eq!(ps2.len(), 1);
        assert!(
            (ps2[0].value - a.value).abs() < 3.0 * a.sigma + 0.5,
            "{ps2:?} {a:?}"
        );
    }
}
