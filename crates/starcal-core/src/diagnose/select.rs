//! The diagnosis: the gap measured, where it lies, which effect causes it and how far it
//! shrinks.
//!
//! **Gap.** The trusted model (camera file: model, nominal parameters, free parameters, centroid
//! noise `σ0`) is fitted to the real frames ([`engine`]) and the real `χ²/ν` compared with that
//! of seeded replicas of the same frames (same stars, the fitted attitudes and camera, Gaussian
//! noise `σ0`) fitted the same way; `p = Q(ν/2, χ²/2)`.
//!
//! **Which effect.** Each candidate of the library ([`Effect`]) is added to the current model and
//! scored three ways:
//! - the likelihood-ratio statistic `Λ = -2 ln L(current) + 2 ln L(current + effect)` on all
//!   frames, with `p = Q(k/2, Λ/2)` for the effect's `k` parameters (Wilks);
//! - `ΔBIC = k ln N - Λ` (`N` = number of coordinates, `2 × stars`);
//! - the same `-2 ln L` difference on held-out data: `K`-fold by frame (the model's globals
//!   fitted on the other frames, each held-out frame's attitude fitted on the frame itself), or
//!   by star when there are too few frames.
//!
//! An effect *passes* when `p < α / m` (Bonferroni over the `m` candidates), `ΔBIC < 0` and
//! the held-out improvement exceeds `6 √k`, about three standard deviations of what fitting `k`
//! spurious parameters can gain on held-out data by chance. Of those that pass, the one with the
//! lowest BIC (the most probable model; with equal fits the one with fewer parameters) joins the
//! model and the search repeats (greedy forward selection) until none passes.
//!
//! **How far it shrinks.** The held-out gap is `g = χ²_ho / ν_ho - 1`, the excess of the
//! held-out residuals over the model's own noise (`ν_ho = 2n - 3` per held-out frame for the
//! refitted attitude; wrong identifications excluded when the model has the mixture). The
//! shrink fraction is `1 - max(g_after, 0) / g_before` (a gap below zero is residuals at the
//! noise). Noise alone moves `g` by `√(2/ν_ho)` ([`Verdict::gap_noise`]), so the fraction is only
//! meaningful for gaps several times that; smaller effects are still detected, by the far more
//! sensitive likelihood-ratio test.
//!
//! The gap is *significant* when either the omnibus `χ²` test or the selection (whose
//! likelihood-ratio tests are far more powerful against a specific effect: an effect lowering
//! `χ²` by 50 on 5000 degrees of freedom is a 7-sigma detection but moves `χ²/ν` by 1 %) rejects
//! the trusted model. The verdict's effects are empty when it is not.

use super::effects::{Context, Effect, Site};
use super::engine::{self, Fit, FitOptions, Problem, Spec, State, Subset};
use super::findings::{self, Breakdown};
use super::stats::chi2_sf;
use super::Dataset;
use crate::calib::{calibrate_robust, CalibOptions, RobustOptions};
use crate::sim::Rng;
use crate::{math, Camera, Error, Param, Vec2};
use alloc::string::String;
use alloc::vec;
use alloc::vec::Vec;

/// Options of [`diagnose`].
#[derive(Debug, Clone, PartialEq)]
pub struct DiagnoseOptions {
    /// The trusted centroid noise, pixels (1-sigma per axis).
    pub noise_px: f64,
    /// The trusted model's free camera parameters.
    pub free: Vec<Param>,
    /// Folds of the cross-validation.
    pub folds: usize,
    /// Family-wise significance level.
    pub alpha: f64,
    /// Most effects accepted.
    pub max_effects: usize,
    /// Candidates (default: the whole library).
    pub candidates: Vec<Effect>,
    /// Simulated replicas of the gap test.
    pub n_sim: usize,
    /// Seed of the replicas.
    pub seed: u64,
    /// Worker threads (0: all cores; 1: none).
    pub threads: usize,
    /// Site of a ground test, if known.
    pub site: Option<Site>,
}

impl DiagnoseOptions {
    /// Defaults for a trusted noise and free-parameter set.
    pub fn new(noise_px: f64, free: Vec<Param>) -> Self {
        Self {
            noise_px,
            free,
            folds: 5,
            alpha: 1e-4,
            max_effects: 4,
            candidates: Effect::ALL.to_vec(),
            n_sim: 20,
            seed: 1,
            threads: 0,
            site: None,
        }
    }
}

/// One estimated parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamEstimate {
    /// Name.
    pub name: String,
    /// Value.
    pub value: f64,
    /// 1-sigma.
    pub sigma: f64,
}

/// Held-out evaluation of a model.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldOut {
    /// `-2 ln L` of the held-out data.
    pub nll: f64,
    /// Per group (frame or fold) `-2 ln L`.
    pub groups: Vec<f64>,
    /// `χ²` of the held-out inliers in units of the model's noise.
    pub chi2: f64,
    /// Its degrees of freedom.
    pub dof: f64,
    /// RMS of the held-out inlier residuals, pixels (per axis).
    pub rms_px: f64,
    /// Held-out gap `χ²/ν - 1`.
    pub gap: f64,
}

/// The score of one candidate effect added to a model.
#[derive(Debug, Clone, PartialEq)]
pub struct Score {
    /// The effect.
    pub effect: Effect,
    /// Why it was not fitted, if it was not.
    pub skipped: Option<String>,
    /// Fitted parameters (all frames) with 1-sigma.
    pub params: Vec<ParamEstimate>,
    /// Likelihood-ratio statistic on all frames.
    pub lrt: f64,
    /// Its p-value.
    pub lrt_p: f64,
    /// `ΔBIC` (negative favours the effect).
    pub delta_bic: f64,
    /// Parameters counted.
    pub k: usize,
    /// Held-out evaluation of the model with the effect.
    pub held_out: Option<HeldOut>,
    /// Held-out `-2 ln L` decrease relative to the model without the effect.
    pub held_out_improvement: f64,
    /// Paired z of the per-group decreases.
    pub held_out_z: f64,
    /// Passed every test.
    pub passes: bool,
}

/// One accepted effect and what it did to the held-out gap.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The effect.
    pub effect: Effect,
    /// Held-out gap after it.
    pub gap_after: f64,
    /// `1 - gap_after / gap_before` (relative to the trusted model).
    pub shrink_fraction: f64,
    /// Held-out RMS after it, pixels.
    pub held_out_rms_px: f64,
    /// Other effects that pass too and explain the data as well: BIC within 2 of the chosen
    /// one's, a difference "not worth more than a bare mention" (Kass & Raftery, JASA 90, 1995):
    /// these data cannot tell them from the chosen one.
    pub alternatives: Vec<Effect>,
}

/// The verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// Accepted effects, in order.
    pub effects: Vec<Effect>,
    /// Held-out gap of the trusted model.
    pub gap_before: f64,
    /// Held-out gap of the final model.
    pub gap_after_held_out: f64,
    /// `1 - max(after, 0) / before`.
    pub shrink_fraction: f64,
    /// 1-sigma of a held-out gap estimate from the noise alone, `√(2/ν_ho)`: a shrink fraction
    /// is only meaningful for a gap several times this.
    pub gap_noise: f64,
    /// Held-out RMS of the trusted model, pixels.
    pub rms_before_px: f64,
    /// Held-out RMS of the final model, pixels.
    pub rms_after_px: f64,
    /// Each accepted step.
    pub steps: Vec<Step>,
    /// Final model's effect parameters (all frames), per accepted effect.
    pub params: Vec<(Effect, Vec<ParamEstimate>)>,
    /// The final model's noise, pixels.
    pub noise_px: f64,
    /// Stars the final model takes for wrong identifications (`frame/star` labels).
    pub outliers: Vec<String>,
}

/// The gap test.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// Significant (omnibus test or selection).
    pub significant: bool,
    /// The omnibus χ² test alone.
    pub omnibus_significant: bool,
    /// `χ²/ν` of the real frames.
    pub chi2_dof_real: f64,
    /// Mean `χ²/ν` of the replicas.
    pub chi2_dof_sim: f64,
    /// Standard deviation of the replicas' `χ²/ν`.
    pub chi2_dof_sim_std: f64,
    /// `χ²` of the real frames.
    pub chi2_real: f64,
    /// Degrees of freedom.
    pub dof: usize,
    /// `P(χ²(ν) >= χ²_real)`.
    pub p_value: f64,
    /// Empirical p-value from the replicas.
    pub p_value_sim: f64,
    /// RMS residual of the real frames, pixels (per axis).
    pub rms_real_px: f64,
    /// Mean RMS residual of the replicas, pixels.
    pub rms_sim_px: f64,
    /// Interstar-angle statistic of the real frames, arc-seconds (seed 001 eq. 19).
    pub interstar_real_arcsec: f64,
    /// Mean interstar-angle statistic of the replicas, arc-seconds.
    pub interstar_sim_arcsec: f64,
}

/// Everything the diagnosis found.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnosis {
    /// Frames.
    pub n_frames: usize,
    /// Stars.
    pub n_stars: usize,
    /// How the held-out data were chosen: `frames` or `stars`.
    pub folds_by: &'static str,
    /// Folds.
    pub folds: usize,
    /// The gap.
    pub gap: Gap,
    /// Where it lies (residuals of the trusted fit).
    pub breakdown: Breakdown,
    /// Each candidate added to the trusted model (first round of the selection).
    pub effects: Vec<Score>,
    /// Every round of the selection.
    pub rounds: Vec<Vec<Score>>,
    /// The verdict.
    pub verdict: Verdict,
    /// The trusted model fitted to all frames.
    pub trusted_camera: Camera,
    /// Per frame, per star: the trusted model's residual.
    pub trusted_residuals: Vec<Vec<Vec2>>,
    /// Per frame, per star: the final model's residual.
    pub final_residuals: Vec<Vec<Vec2>>,
    /// The constants the effects used.
    pub context: Context,
}

/// Cross-validation plan.
#[derive(Debug, Clone)]
enum Folds {
    /// Fold of each frame.
    Frames(Vec<usize>, usize),
    /// Fold of each star.
    Stars(Vec<Vec<usize>>, usize),
}

fn plan(data: &Dataset, k: usize) -> Folds {
    let nf = data.frames.len();
    if nf >= 4 {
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

fn nll_of(p: &Problem, spec: &Spec, st: &State, subset: Subset) -> Result<f64, Error> {
    let res = engine::residuals(p, spec, st)?;
    let area = p.ctx.width * p.ctx.height;
    let mut t = 0.0;
    for (k, f) in res.iter().enumerate() {
        for (i, r) in f.iter().enumerate() {
            let used = match subset {
                Subset::All => true,
                Subset::Frames(m) => m[k],
                Subset::Stars(m) => m[k][i],
            };
            if used {
                t += engine::nll_star(r, st, area);
            }
        }
    }
    Ok(t)
}

/// Held-out evaluation of `spec` starting from its all-frames fit `full`.
fn held_out(p: &Problem, spec: &Spec, full: &State, folds: &Folds) -> Result<HeldOut, Error> {
    let area = p.ctx.width * p.ctx.height;
    let mut ho = HeldOut {
        nll: 0.0,
        groups: Vec::new(),
        chi2: 0.0,
        dof: 0.0,
        rms_px: 0.0,
        gap: 0.0,
    };
    let mut sum_sq = 0.0;
    let mut n_in = 0usize;
    let nf = p.data.frames.len();
    match folds {
        Folds::Frames(fold, k) => {
            let mut groups = vec![0.0; nf];
            for f in 0..*k {
                let train: Vec<bool> = fold.iter().map(|&x| x != f).collect();
                let test: Vec<bool> = fold.iter().map(|&x| x == f).collect();
                let tr = engine::fit(
                    p,
                    spec,
                    Subset::Frames(&train),
                    full,
                    &FitOptions::default(),
                )?;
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
                let st = &te.state;
                let res = engine::residuals(p, spec, st)?;
                for (kf, fr) in res.iter().enumerate() {
                    if !test[kf] {
                        continue;
                    }
                    let mut n_frame = 0usize;
                    for (i, r) in fr.iter().enumerate() {
                        let l = engine::nll_star(r, st, area);
                        groups[kf] += l;
                        if !st.outlier[kf][i] {
                            ho.chi2 += r.dot(r) / (st.sigma * st.sigma);
                            sum_sq += r.dot(r);
                            n_frame += 1;
                        }
                    }
                    n_in += n_frame;
                    ho.dof += (2 * n_frame) as f64 - 3.0;
                }
            }
            ho.groups = groups;
        }
        Folds::Stars(fold, k) => {
            let mut groups = vec![0.0; *k];
            for f in 0..*k {
                let train: Vec<Vec<bool>> = fold
                    .iter()
                    .map(|fr| fr.iter().map(|&x| x != f).collect())
                    .collect();
                let tr = engine::fit(p, spec, Subset::Stars(&train), full, &FitOptions::default())?;
                let st = &tr.state;
                let res = engine::residuals(p, spec, st)?;
                for (kf, fr) in res.iter().enumerate() {
                    for (i, r) in fr.iter().enumerate() {
                        if fold[kf][i] != f {
                            continue;
                        }
                        groups[f] += engine::nll_star(r, st, area);
                        // classify the held-out star by the trained mixture
                        if !engine::is_outlier(r, st, area) {
                            ho.chi2 += r.dot(r) / (st.sigma * st.sigma);
                            sum_sq += r.dot(r);
                            n_in += 1;
                            ho.dof += 2.0;
                        }
                    }
                }
            }
            ho.groups = groups;
        }
    }
    ho.nll = ho.groups.iter().sum();
    ho.rms_px = math::sqrt(sum_sq / (2 * n_in.max(1)) as f64);
    ho.gap = ho.chi2 / ho.dof.max(1.0) - 1.0;
    Ok(ho)
}

/// A model fitted to all frames with its held-out evaluation.
#[derive(Debug, Clone)]
struct Evaluated {
    spec: Spec,
    fit: Fit,
    nll: f64,
    held_out: HeldOut,
}

fn evaluate(p: &Problem, spec: Spec, init: &State, folds: &Folds) -> Result<Evaluated, Error> {
    let fit = engine::fit(p, &spec, Subset::All, init, &FitOptions::default())?;
    let nll = nll_of(p, &spec, &fit.state, Subset::All)?;
    let held_out = held_out(p, &spec, &fit.state, folds)?;
    Ok(Evaluated {
        spec,
        fit,
        nll,
        held_out,
    })
}

fn params_of(p: &Problem, ev: &Evaluated, e: Effect) -> Vec<ParamEstimate> {
    let names = e.param_names(&p.ctx);
    let j = ev.spec.effects.iter().position(|x| *x == e).unwrap_or(0);
    let off = State::theta_offset(&ev.spec, p, j);
    let st = &ev.fit.state;
    // the globals are the camera's free parameters, then the effects' (theta)
    let nf = p.free.len();
    let mut out: Vec<ParamEstimate> = names
        .iter()
        .enumerate()
        .map(|(c, n)| ParamEstimate {
            name: String::from(*n),
            value: st.theta[off + c],
            sigma: ev
                .fit
                .sigma_globals
                .get(nf + off + c)
                .copied()
                .unwrap_or(0.0),
        })
        .collect();
    match e {
        Effect::MisidentifiedStars => {
            let n_out: usize = st.outlier.iter().flatten().filter(|&&o| o).count();
            let n = p.data.n_stars().max(1) as f64;
            out.push(ParamEstimate {
                name: String::from("epsilon"),
                value: st.eps,
                sigma: math::sqrt(st.eps * (1.0 - st.eps) / n),
            });
            out.push(ParamEstimate {
                name: String::from("n_wrong"),
                value: n_out as f64,
                sigma: math::sqrt(n_out as f64),
            });
        }
        Effect::CentroidNoise => {
            let dof = (2 * ev.fit.n_inliers)
                .saturating_sub(ev.fit.n_unknowns)
                .max(1);
            out.push(ParamEstimate {
                name: String::from("sigma_px"),
                value: st.sigma,
                sigma: st.sigma / math::sqrt(2.0 * dof as f64),
            });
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
        _ => {}
    }
    out
}

fn score(
    p: &Problem,
    base: &Evaluated,
    e: Effect,
    folds: &Folds,
    n_cand: usize,
    alpha: f64,
) -> Score {
    let k = e.n_params(&p.ctx);
    let mut sc = Score {
        effect: e,
        skipped: None,
        params: Vec::new(),
        lrt: 0.0,
        lrt_p: 1.0,
        delta_bic: 0.0,
        k,
        held_out: None,
        held_out_improvement: 0.0,
        held_out_z: 0.0,
        passes: false,
    };
    if let Some(why) = e.not_applicable(&p.ctx, p.data.frames.len(), &p.free) {
        sc.skipped = Some(String::from(why));
        return sc;
    }
    let spec = base.spec.with(e);
    let init = State::extend(&base.fit.state, &base.spec, &spec, p);
    let ev = match evaluate(p, spec, &init, folds) {
        Ok(ev) => ev,
        Err(Error::Degenerate(why)) => {
            sc.skipped = Some(String::from(why));
            return sc;
        }
        Err(err) => {
            sc.skipped = Some(alloc::format!("fit failed: {err}"));
            return sc;
        }
    };
    let n_obs = 2.0 * p.data.n_stars() as f64;
    sc.lrt = (base.nll - ev.nll).max(0.0);
    sc.lrt_p = chi2_sf(sc.lrt, k as f64);
    sc.delta_bic = k as f64 * math::ln(n_obs) - sc.lrt;
    sc.held_out_improvement = base.held_out.nll - ev.held_out.nll;
    let d: Vec<f64> = base
        .held_out
        .groups
        .iter()
        .zip(&ev.held_out.groups)
        .map(|(a, b)| a - b)
        .collect();
    let n = d.len() as f64;
    if n >= 2.0 {
        let m = d.iter().sum::<f64>() / n;
        let v = d.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0);
        sc.held_out_z = if v > 0.0 { m / math::sqrt(v / n) } else { 0.0 };
    }
    sc.params = params_of(p, &ev, e);
    sc.passes = sc.lrt_p < alpha / n_cand as f64
        && sc.delta_bic < 0.0
        && sc.held_out_improvement > 6.0 * math::sqrt(k as f64);
    sc.held_out = Some(ev.held_out);
    sc
}

/// Runs `f` over `items` on up to `threads` threads, keeping the order.
fn par_map<T: Sync, R: Send>(items: &[T], threads: usize, f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    #[cfg(feature = "std")]
    {
        let n = if threads == 0 {
            std::thread::available_parallelism().map_or(1, core::num::NonZeroUsize::get)
        } else {
            threads
        };
        if n > 1 && items.len() > 1 {
            let chunk = items.len().div_ceil(n);
            let f = &f;
            let parts: Vec<Vec<R>> = std::thread::scope(|s| {
                let hs: Vec<_> = items
                    .chunks(chunk)
                    .map(|c| s.spawn(move || c.iter().map(f).collect::<Vec<R>>()))
                    .collect();
                hs.into_iter()
                    .map(|h| h.join().unwrap_or_default())
                    .collect()
            });
            return parts.into_iter().flatten().collect();
        }
    }
    let _ = threads;
    items.iter().map(f).collect()
}

/// Replicas of the gap test: the same stars through the fitted model with noise `σ0`.
fn replicas(
    p: &Problem,
    trusted: &Evaluated,
    options: &DiagnoseOptions,
) -> Result<Vec<(f64, f64, f64)>, Error> {
    let res = engine::residuals(p, &trusted.spec, &trusted.fit.state)?;
    let idx: Vec<usize> = (0..options.n_sim).collect();
    let out = par_map(
        &idx,
        options.threads,
        |&k| -> Result<(f64, f64, f64), Error> {
            let mut rng = Rng::for_trial(options.seed, k as u64);
            let mut data = p.data.clone();
            for (fr, rf) in data.frames.iter_mut().zip(&res) {
                for (s, r) in fr.stars.iter_mut().zip(rf) {
                    let noise = Vec2::new(rng.normal(), rng.normal()) * p.sigma0;
                    s.px = s.px - r + noise;
                }
            }
            let q = Problem {
                data: &data,
                ..p.clone()
            };
            let fit = engine::fit(
                &q,
                &trusted.spec,
                Subset::All,
                &trusted.fit.state,
                &FitOptions::default(),
            )?;
            let dof = (2 * fit.n_inliers).saturating_sub(fit.n_unknowns).max(1);
            let rms = math::sqrt(fit.sum_sq / (2 * fit.n_inliers.max(1)) as f64);
            let inter = interstar(&q, &trusted.spec, &fit.state)?;
            Ok((fit.sum_sq / (p.sigma0 * p.sigma0) / dof as f64, rms, inter))
        },
    );
    out.into_iter().collect()
}

/// The interstar-angle statistic (seed 001 eq. 19, pairs i<j, RMS over frames' pairs) of the
/// fitted camera: observed pixels back to directions through the camera (ignoring the effects'
/// corrections, which the trusted model does not have), compared with the catalog.
fn interstar(p: &Problem, _spec: &Spec, st: &State) -> Result<f64, Error> {
    let mut sum = 0.0;
    let mut n = 0usize;
    for fr in &p.data.frames {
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
        for (i, j) in crate::calib::pairs(dirs.len()) {
            let a = crate::angle_between(&dirs[i], &dirs[j]);
            let b = crate::angle_between(&fr.stars[i].inertial, &fr.stars[j].inertial);
            sum += (a - b) * (a - b);
            n += 1;
        }
    }
    Ok(math::sqrt(sum / n.max(1) as f64) * crate::ARCSEC_PER_RAD)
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
    calibrate_robust(start, &frames, &calib_options(p), &RobustOptions::default())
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
    let first = engine::initial_state(p)?;
    let mut best = engine::fit(
        p,
        &Spec::trusted(),
        Subset::All,
        &first,
        &FitOptions::default(),
    )?;
    let consider = |fit: Option<Fit>, best: &mut Fit| {
        if let Some(f) = fit {
            if f.sum_sq < best.sum_sq * (1.0 - 1e-9) {
                *best = f;
            }
        }
    };
    let cal = calibrated(p, &nominal);
    let from_cal = cal.and_then(|c| fit_from(p, &c));
    let several = from_cal
        .as_ref()
        .is_some_and(|f| (f.sum_sq - best.sum_sq).abs() > 1e-6 * best.sum_sq.max(1e-300));
    consider(from_cal, &mut best);
    if several && p.free.contains(&Param::X0) && p.free.contains(&Param::Y0) {
        for (i, j) in [
            (-1, -1),
            (0, -1),
            (1, -1),
            (-1, 0),
            (1, 0),
            (-1, 1),
            (0, 1),
            (1, 1),
        ] {
            let mut c = nominal;
            c.set(
                Param::X0,
                nominal.get(Param::X0) + 0.25 * nominal.width * f64::from(i),
            );
            c.set(
                Param::Y0,
                nominal.get(Param::Y0) + 0.25 * nominal.height * f64::from(j),
            );
            let fit = calibrated(p, &c).and_then(|c| fit_from(p, &c));
            consider(fit, &mut best);
        }
    }
    Ok(best)
}

/// Diagnoses the gap between `data` and the trusted simulation (`nominal` camera, `options`).
pub fn diagnose(
    nominal: &Camera,
    data: &Dataset,
    options: &DiagnoseOptions,
) -> Result<Diagnosis, Error> {
    if !(options.noise_px > 0.0 && options.noise_px.is_finite()) {
        return Err(Error::InvalidParameter {
            name: "noise_px",
            reason: "the trusted centroid noise must be positive",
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
    let needed = if nf >= 4 {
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
    let ctx = data.context(&nominal, &free, options.site);
    let nominal = &nominal;
    let p = Problem {
        data,
        nominal: *nominal,
        free,
        sigma0: options.noise_px,
        ctx,
    };
    let folds = plan(data, options.folds);
    let init = trusted_start(&p)?.state;
    let trusted = evaluate(&p, Spec::trusted(), &init, &folds)?;

    // the gap
    let fit = &trusted.fit;
    let dof = (2 * fit.n_inliers).saturating_sub(fit.n_unknowns).max(1);
    let chi2_real = fit.sum_sq / (p.sigma0 * p.sigma0);
    let sims = replicas(&p, &trusted, options)?;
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
    let mut gap = Gap {
        significant: false,
        omnibus_significant: p_value < options.alpha,
        chi2_dof_real,
        chi2_dof_sim: mean,
        chi2_dof_sim_std: math::sqrt(var),
        chi2_real,
        dof,
        p_value,
        p_value_sim: (1 + exceed) as f64 / (sims.len() + 1) as f64,
        rms_real_px: math::sqrt(fit.sum_sq / (2 * fit.n_inliers.max(1)) as f64),
        rms_sim_px: sims.iter().map(|s| s.1).sum::<f64>() / ns,
        interstar_real_arcsec: interstar(&p, &trusted.spec, &fit.state)?,
        interstar_sim_arcsec: sims.iter().map(|s| s.2).sum::<f64>() / ns,
    };

    // where
    let trusted_residuals = engine::residuals(&p, &trusted.spec, &fit.state)?;
    let breakdown = findings::breakdown(
        data,
        &trusted_residuals
            .iter()
            .map(|f| f.iter().map(|r| Some(*r)).collect())
            .collect::<Vec<_>>(),
        p.sigma0,
        &findings::Plane {
            x0: fit.state.camera.get(Param::X0),
            y0: fit.state.camera.get(Param::Y0),
            width: nominal.width,
            height: nominal.height,
        },
        options.alpha,
    );

    // which effect: greedy forward selection
    let mut current = trusted.clone();
    let mut rounds: Vec<Vec<Score>> = Vec::new();
    let mut steps: Vec<Step> = Vec::new();
    let gap_before = trusted.held_out.gap;
    // a held-out gap below zero is residuals at (or, by chance, under) the noise: closed
    let shrink = |g: f64| {
        if gap_before > 0.0 {
            1.0 - g.max(0.0) / gap_before
        } else {
            0.0
        }
    };
    let n_cand = options.candidates.len().max(1);
    loop {
        let cands: Vec<Effect> = options
            .candidates
            .iter()
            .copied()
            .filter(|e| !current.spec.effects.contains(e))
            .collect();
        if cands.is_empty() || current.spec.effects.len() >= options.max_effects {
            break;
        }
        let scores = par_map(&cands, options.threads, |&e| {
            score(&p, &current, e, &folds, n_cand, options.alpha)
        });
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
        let spec = current.spec.with(e);
        let init = State::extend(&current.fit.state, &current.spec, &spec, &p);
        current = evaluate(&p, spec, &init, &folds)?;
        steps.push(Step {
            effect: e,
            gap_after: current.held_out.gap,
            shrink_fraction: shrink(current.held_out.gap),
            held_out_rms_px: current.held_out.rms_px,
            alternatives,
        });
    }
    gap.significant = gap.omnibus_significant || !steps.is_empty();
    let params = current
        .spec
        .effects
        .iter()
        .map(|&e| (e, params_of(&p, &current, e)))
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
    let verdict = Verdict {
        effects: current.spec.effects.clone(),
        gap_before,
        gap_after_held_out: current.held_out.gap,
        shrink_fraction: shrink(current.held_out.gap),
        gap_noise: math::sqrt(2.0 / trusted.held_out.dof.max(1.0)),
        rms_before_px: trusted.held_out.rms_px,
        rms_after_px: current.held_out.rms_px,
        steps,
        params,
        noise_px: current.fit.state.sigma,
        outliers,
    };
    let (folds_by, nfold) = match &folds {
        Folds::Frames(_, k) => ("frames", *k),
        Folds::Stars(_, k) => ("stars", *k),
    };
    Ok(Diagnosis {
        n_frames: data.frames.len(),
        n_stars: data.n_stars(),
        folds_by,
        folds: nfold,
        gap,
        breakdown,
        effects: rounds.first().cloned().unwrap_or_default(),
        rounds,
        verdict,
        trusted_camera: trusted.fit.state.camera,
        trusted_residuals,
        final_residuals,
        context: ctx,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::Catalog;
    use crate::diagnose::inject::{self, Scenario};

    fn data(effects: Vec<(Effect, f64)>, n_frames: usize, noise: f64, seed: u64) -> Dataset {
        let cat = Catalog::bundled().unwrap();
        let s = Scenario {
            name: String::from("t"),
            effects,
            n_frames,
            max_stars: 30,
            noise_px: noise,
            seed,
        };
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
        let p = Problem {
            data: &d,
            nominal: cam,
            free: free.clone(),
            sigma0: 0.05,
            ctx: d.context(&cam, &free, None),
        };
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

    #[test]
    fn refraction_finds_the_site_latitude_and_a_known_site_fits_only_the_constant() {
        let cat = Catalog::bundled().unwrap();
        let s = Scenario {
            name: String::from("r"),
            effects: alloc::vec![(Effect::AtmosphericRefraction, 1.0)],
            n_frames: 12,
            max_stars: 40,
            noise_px: 0.05,
            seed: 51,
        };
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
