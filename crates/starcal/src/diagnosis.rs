//! The diagnosis of files as both front ends run it: its options from command-line style
//! arguments ([`options`]), the run on an OBS.csv and a CAMERA.toml ([`diagnose_files`]), its
//! JSON ([`diagnosis_json`]), text ([`diagnosis_text`]) and plain-word verdict
//! ([`verdict_sentences`]), and the camera file that carries what it found
//! ([`carried_camera_toml`]).

use crate::files::{in_file, load};
use crate::json::{effect_params, param_list, params_map, EffectParamsJson, ParamJson};
use crate::options::arg_err;
use serde::Serialize;
use serde_json::{json, Value};
use starcal_core::diagnose::select::{Diagnosis, Score};
use starcal_core::diagnose::{self, DiagnoseOptions, Effect, Site};
use starcal_core::io;
use starcal_core::{math, Error, Param};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// The diagnosis options from command-line style arguments: `free` overrides the camera file's
/// list `file_free`, which defaults to everything the model calibrates.
#[allow(
    clippy::too_many_arguments,
    reason = "one argument per option of the command line and of Python's diagnose"
)]
pub fn options(
    camera: &starcal_core::Camera,
    file_free: Option<&[Param]>,
    noise: f64,
    free: &[String],
    effects: &[String],
    folds: usize,
    alpha: f64,
    threads: usize,
    site: Option<Site>,
    stability: usize,
) -> Result<DiagnoseOptions, Error> {
    crate::options::trusted_noise(noise)?;
    let free: Vec<Param> = if free.is_empty() {
        file_free.map_or_else(
            || starcal_core::calib::CalibOptions::all_free(camera).free_params(camera),
            <[Param]>::to_vec,
        )
    } else {
        let ps = crate::options::params("--free", free)?;
        crate::options::camera_has(camera, &ps).map_err(|m| arg_err("--free", m))?;
        ps
    };
    let mut opts = DiagnoseOptions::new(noise, free);
    if !effects.is_empty() {
        opts.candidates = crate::options::effects(effects)?;
    }
    crate::options::folds(folds)?;
    crate::options::alpha(alpha)?;
    crate::options::stability(stability)?;
    crate::options::threads(threads)?;
    opts.stability_resamples = stability;
    opts.folds = folds;
    opts.alpha = alpha;
    opts.threads = threads;
    opts.site = site;
    Ok(opts)
}

/// Runs the diagnosis of files; the options it used are returned with the result.
pub fn diagnose_files(
    obs: &Path,
    camera: &Path,
    noise_px: Option<f64>,
    free: &[String],
    effects: &[String],
    folds: usize,
    alpha: f64,
    threads: usize,
    stability: usize,
) -> Result<(Diagnosis, DiagnoseOptions, diagnose::Dataset), Error> {
    let (o, cf) = load(obs, camera, None)?;
    let noise = noise_px.or(cf.noise_px).ok_or_else(|| Error::input(camera.display().to_string(), 0, "noise_px", String::from(
            "the trusted simulation needs its centroid noise: give noise_px in the camera file or --noise-px",
        )))?;
    let site = cf.site_deg.map(|(lat, lon)| Site {
        lat: math::deg2rad(lat),
        lon: math::deg2rad(lon),
    });
    let opts = options(
        &cf.camera,
        cf.free.as_deref(),
        noise,
        free,
        effects,
        folds,
        alpha,
        threads,
        site,
        stability,
    )?;
    let data = o.dataset();
    let d = diagnose::diagnose(&cf.camera, &data, &opts).map_err(|e| in_file(obs, e))?;
    Ok((d, opts, data))
}

/// The camera file `diagnose --write-camera` writes: the final model's camera (fitted with the
/// accepted effects), its noise, the trusted model's free list and site, and the carried
/// effects with their reference values ([`io::effects_to_toml`]); what cannot be carried is
/// named in comments.
pub fn carried_camera_toml(
    d: &Diagnosis,
    cf: &io::CameraFile,
    obs: &Path,
    camera: &Path,
) -> Result<String, Error> {
    use starcal_core::diagnose::carried::Carried;
    let v = &d.verdict;
    let (carried, left) = Carried::from_fit(&d.context, &v.effects, &d.final_theta)
        .map_err(|e| in_file(camera, e))?;
    if let Some(prev) = cf.effects.as_ref().filter(|e| !e.is_empty()) {
        if !carried.is_empty() {
            return Err(Error::input(camera.display().to_string(), 0, "effects", String::from(
                    "the camera already carries effects and the diagnosis found more: diagnose with the camera without its [effects] tables to write one that carries them all",
                )));
        }
        // nothing new: the camera refitted, its effects as they were
        debug_assert!(!prev.is_empty());
    }
    let has_noise_effect = v.effects.iter().any(|e| !e.is_structured());
    let noise = if has_noise_effect {
        v.noise_px
    } else {
        d.trusted_noise_px
    };
    let mut s = format!(
        "# written by starcal diagnose {} --camera {}: the final model's camera (fitted together with\n# the accepted effects) and the effects it carries; the rest of the camera file as it was\n",
        obs.display(),
        camera.display()
    );
    if has_noise_effect {
        let n = &v.noise;
        let _ = writeln!(
            s,
            "# noise_px: the diagnosis's estimate (sigma x {:.4}, y {:.4} px at the mean magnitude, ln sigma slope {:.4} per magnitude)",
            n.sx, n.sy, n.beta
        );
    }
    for e in left.iter().filter(|e| e.is_structured()) {
        let why = match e {
            Effect::FrameScaleVariation => "one plate scale per diagnosed frame",
            Effect::MisidentifiedStars => "calibrate's robust screen rejects wrong identifications",
            _ => "not a correction of new frames",
        };
        let _ = writeln!(s, "# not carried: {} ({why})", e.name());
    }
    let original = io::read_text_file(camera)?;
    s.push_str(&io::update_camera_text(
        &original,
        &d.final_camera,
        &[
            ("noise_px", format!("{noise:?}")),
            ("free", free_list(&d.trusted_free)),
        ],
    ));
    let sigmas: Vec<(Effect, Vec<(String, f64)>)> = v
        .params
        .iter()
        .map(|(e, ps)| (*e, ps.iter().map(|p| (p.name.clone(), p.sigma)).collect()))
        .collect();
    // a camera that carried effects keeps its tables as they were (nothing new was accepted)
    if cf.effects.as_ref().is_none_or(Carried::is_empty) && !carried.is_empty() {
        s.push_str(&io::effects_to_toml(&carried, &sigmas));
    }
    Ok(s)
}

/// `value +- sigma` with the sigma to two significant digits and the value to the same place.
fn pm(value: f64, sigma: f64) -> String {
    let d = if sigma > 0.0 && sigma.is_finite() {
        (1.0 - sigma.log10().floor()).clamp(0.0, 12.0) as usize
    } else {
        4
    };
    format!("{value:.d$} +- {sigma:.d$}")
}

/// [`pm`] with the unit after it; small or large values in scientific notation.
fn pm_unit(value: f64, sigma: f64, unit: &str) -> String {
    let s = if value != 0.0 && !(1e-3..1e5).contains(&value.abs()) {
        format!("{value:.2e} +- {sigma:.1e}")
    } else {
        pm(value, sigma)
    };
    format!("{s}{}", unit_suffix(unit))
}

/// ` UNIT` after a value (nothing for a pure number; the text, the verdict and the report).
pub(crate) fn unit_suffix(unit: &str) -> String {
    if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    }
}

fn free_list(free: &[Param]) -> String {
    let names: Vec<String> = free.iter().map(|p| format!("\"{}\"", p.name())).collect();
    format!("[{}]", names.join(", "))
}

/// What the verdict says, one sentence a line: the held-out failure of the trusted model, the
/// effects, how much of the gap the structured ones close, the noise that is left and which
/// effects are tentative (the text output, `verdict.summary` in JSON and the report).
pub fn verdict_sentences(d: &Diagnosis) -> Vec<String> {
    let v = &d.verdict;
    let g = &d.gap;
    let s0 = d.trusted_noise_px;
    let mut out = Vec::new();
    if let Some(o) = &v.overfit {
        out.push(format!(
            "the trusted model does not predict held-out stars (held-out chi2/nu {:.3} against {:.3} on its own stars): too many free parameters for these stars; hold some fixed with free = {} (held-out chi2/nu then {:.3})",
            o.held_out_gap + 1.0,
            o.in_sample_gap + 1.0,
            free_list(&o.suggested_free),
            o.suggested_held_out_gap + 1.0
        ));
    }
    if v.effects.is_empty() {
        if g.significant {
            out.push(String::from(
                "a significant gap that no effect of the library explains",
            ));
        } else if v.overfit.is_none() {
            out.push(String::from(
                "no significant gap: the real data are what the trusted simulation predicts",
            ));
        }
    } else {
        let names: Vec<&str> = v.effects.iter().map(|e| e.name()).collect();
        out.push(format!("effects: {}", names.join(" + ")));
        // each structured effect in words, its parameters with their units (the noise
        // effects' sentences follow below)
        for (e, ps) in v.params.iter().filter(|(e, _)| e.is_structured()) {
            // the effect's own parameters (a frame's scale and the fits of the scales to
            // temperature and time are in the table and have a sentence of their own)
            let list: Vec<String> = ps
                .iter()
                .filter(|p| !p.name.starts_with("scale[") && !p.name.starts_with("r2_vs_"))
                .take(4)
                .map(|p| format!("{} = {}", p.name, pm_unit(p.value, p.sigma, &p.unit)))
                .collect();
            out.push(format!(
                "{}: {}{}{}",
                e.name(),
                e.description(),
                if list.is_empty() { "" } else { ", " },
                list.join(", ")
            ));
        }
        if g.effect_beyond_omnibus && v.effects.iter().any(|e| e.is_structured()) {
            out.push(String::from(
                "the omnibus chi2 test does not reject the trusted model; the likelihood-ratio tests of these effects do (they are far more sensitive to a specific effect)",
            ));
        }
        if let Some(f) = v.shrink_fraction_structured {
            let structured: Vec<&str> = v
                .effects
                .iter()
                .filter(|e| e.is_structured())
                .map(|e| e.name())
                .collect();
            let after = v
                .steps
                .iter()
                .rfind(|s| s.effect.is_structured())
                .map_or(f64::NAN, |s| s.gap_after_trusted_noise);
            out.push(format!(
                "{} close{} {:.1} % of the held-out gap at the trusted noise (chi2/nu - 1 {:.4} -> {:.4}){}",
                structured.join(" + "),
                if structured.len() == 1 { "s" } else { "" },
                100.0 * f,
                v.gap_before,
                after,
                if v.gap_before > 3.0 * v.gap_noise {
                    String::new()
                } else {
                    format!(
                        "; the gap is within 3x its noise ({:.4}), so the fraction says little",
                        v.gap_noise
                    )
                }
            ));
        }
    }
    // a scale per frame that follows temperature or time is a focal length that changes with
    // it (non-linearly, or thermal_focal would have been chosen)
    if let Some((_, ps)) = v
        .params
        .iter()
        .find(|(e, _)| *e == Effect::FrameScaleVariation)
    {
        for (name, what) in [
            ("r2_vs_temp_c", "temperature (temp_c)"),
            ("r2_vs_time_s", "time (time_s)"),
        ] {
            if let Some(r2) = ps.iter().find(|p| p.name == name).map(|p| p.value) {
                if r2 >= 0.9 {
                    out.push(format!(
                        "the frame scales follow the {what} (R^2 = {r2:.5} of a quadratic in it): the focal length changes with it, beyond a linear law"
                    ));
                }
            }
        }
    }
    // the noise that is left
    let nz = v.noise;
    let param = |e: Effect, name: &str| -> Option<(f64, f64)> {
        v.params
            .iter()
            .find(|(x, _)| *x == e)
            .and_then(|(_, ps)| ps.iter().find(|p| p.name == name))
            .map(|p| (p.value, p.sigma))
    };
    let has = |e: Effect| v.effects.contains(&e);
    if has(Effect::NoiseVsMagnitude) {
        let (b, sb) = param(Effect::NoiseVsMagnitude, "beta_per_mag").unwrap_or((nz.beta, 0.0));
        let level = if has(Effect::AnisotropicNoise) {
            format!("{:.4} px along x and {:.4} px along y", nz.sx, nz.sy)
        } else {
            let (s, ss) = param(Effect::NoiseVsMagnitude, "sigma_px").unwrap_or((nz.sx, 0.0));
            format!("{} px", pm(s, ss))
        };
        out.push(format!(
            "the centroid noise grows by a factor {} per magnitude ({level} at magnitude {:.2}), not the {s0} px for every star the camera file says",
            pm(math::exp(b), math::exp(b) * sb),
            d.context.m_mean
        ));
    } else if has(Effect::AnisotropicNoise) {
        let (x, sx) = param(Effect::AnisotropicNoise, "sigma_x_px").unwrap_or((nz.sx, 0.0));
        let (y, sy) = param(Effect::AnisotropicNoise, "sigma_y_px").unwrap_or((nz.sy, 0.0));
        out.push(format!(
            "the centroid noise is {} px along x and {} px along y, not the {s0} px on both axes the camera file says",
            pm(x, sx),
            pm(y, sy)
        ));
    } else if has(Effect::CentroidNoise) {
        let (x, sx) = param(Effect::CentroidNoise, "sigma_px").unwrap_or((nz.sx, 0.0));
        out.push(format!(
            "the centroid noise is {} px, not the {s0} px the camera file says",
            pm(x, sx)
        ));
    } else {
        let e = v.noise_excess;
        let se = v.noise_excess_sigma;
        out.push(format!(
            "the centroid noise left is {} px, {} the {s0} px the camera file says",
            pm(e * s0, se * s0),
            if (e - 1.0).abs() <= 3.0 * se {
                "consistent with"
            } else {
                "not significantly modelled as other than"
            }
        ));
    }
    for s in v.steps.iter().filter(|s| s.tentative) {
        let f = s.stability.unwrap_or(0.0);
        out.push(format!(
            "tentative: {} (stability {:.2} < {}: accepted in {} of {} resamples); data of the same kind may not show it",
            s.effect.name(),
            f,
            d.stability_threshold,
            (f * v.stability_resamples as f64).round(),
            v.stability_resamples
        ));
    }
    out
}

/// The JSON object of `starcal diagnose --json` ([`DiagnosisJson`]).
pub fn diagnosis_json(d: &Diagnosis, opts: &DiagnoseOptions) -> Value {
    json!(DiagnosisJson::new(d, opts))
}

/// The phase of an effect in the selection.
fn phase(e: Effect) -> &'static str {
    if e.is_structured() {
        "structured"
    } else {
        "noise"
    }
}

fn names(es: &[Effect]) -> Vec<&'static str> {
    es.iter().map(|e| e.name()).collect()
}

/// Why candidate `s` of diagnosis `d` (scored in the first round of its phase) was not
/// accepted: the tests it fails, or, when it passes them, the effect chosen instead (lower BIC)
/// and that it was not chosen in a later round either. `None` for an accepted effect or one that
/// was not fitted (its `skipped` says why).
pub fn not_chosen(d: &Diagnosis, s: &Score) -> Option<String> {
    let v = &d.verdict;
    if s.skipped.is_some() || v.effects.contains(&s.effect) {
        return None;
    }
    let failed = s.failed_tests();
    if !failed.is_empty() {
        return Some(format!("fails: {}", failed.join("; ")));
    }
    // it passes: the effect of its phase chosen in the same round
    let chosen = v
        .steps
        .iter()
        .find(|st| st.effect.is_structured() == s.effect.is_structured());
    let score_of = |e: Effect| d.effects.iter().find(|x| x.effect == e);
    Some(match chosen {
        Some(st) if st.alternatives.contains(&s.effect) => format!(
            "passes every test and explains the data as well as {} (BIC within 2): these data cannot tell them apart; {} was chosen",
            st.effect.name(),
            st.effect.name()
        ),
        Some(st) => {
            // the last round that scored it, with the chosen effects in the model
            let later = d
                .rounds
                .iter()
                .filter_map(|r| r.iter().find(|x| x.effect == s.effect))
                .next_back()
                .filter(|x| *x != s);
            let then = match later {
                Some(x) if !x.passes => format!(
                    "; with it in the model this effect no longer passes ({})",
                    x.failed_tests().join("; ")
                ),
                Some(_) => String::from("; in later rounds other effects explained the data better"),
                None => String::new(),
            };
            format!(
                "passes every test, but {} explains the data better (delta BIC {:.1} against {:.1}) and was chosen{then}",
                st.effect.name(),
                score_of(st.effect).map_or(f64::NAN, |c| c.delta_bic),
                s.delta_bic
            )
        }
        None => String::from("passes every test, but the model reached its limit of effects"),
    })
}

impl<'a> ScoreJson<'a> {
    /// The JSON of score `s`; `first_round`: the diagnosis whose first round of a phase `s` is
    /// from, which says why it was not chosen (the later rounds' scores do not).
    fn new(s: &'a Score, first_round: Option<&Diagnosis>) -> Self {
        let ho = s.held_out.as_ref();
        let fitted = s.skipped.is_none();
        let if_fitted = |x: f64| fitted.then_some(x);
        ScoreJson {
            delta_bic: if_fitted(s.delta_bic),
            description: s.effect.description(),
            dispersion: if_fitted(s.dispersion),
            fitted,
            held_out_gap: ho.map(|h| h.gap),
            held_out_gap_trusted_noise: ho.map(|h| h.gap_trusted_noise),
            held_out_improvement: if_fitted(s.held_out_improvement),
            held_out_rms_px: ho.map(|h| h.rms_px),
            held_out_z: if_fitted(s.held_out_z),
            k: s.k,
            lrt: s.lrt,
            lrt_p: s.lrt_p,
            lrt_raw: if_fitted(s.lrt_raw),
            name: s.effect.name(),
            not_chosen: first_round.and_then(|d| not_chosen(d, s)),
            p_threshold: s.p_threshold,
            params: param_list(&s.params),
            passes: s.passes,
            phase: phase(s.effect),
            skipped: s.skipped.as_deref(),
        }
    }
}

impl<'a> DiagnosisJson<'a> {
    /// The JSON of diagnosis `d` made with `opts`.
    pub fn new(d: &'a Diagnosis, opts: &'a DiagnoseOptions) -> Self {
        let g = &d.gap;
        let v = &d.verdict;
        let mut where_: Vec<&diagnose::findings::Finding> = d
            .breakdown
            .findings
            .iter()
            .filter(|f| f.significant)
            .collect();
        where_.sort_by(|a, b| a.p_value.total_cmp(&b.p_value));
        DiagnosisJson {
            effects: d
                .effects
                .iter()
                .map(|s| ScoreJson::new(s, Some(d)))
                .collect(),
            excluded: &d.excluded,
            gap: GapJson {
                chi2_dof_real: g.chi2_dof_real,
                chi2_dof_sim: g.chi2_dof_sim,
                chi2_dof_sim_std: g.chi2_dof_sim_std,
                chi2_real: g.chi2_real,
                dof: g.dof,
                effect_beyond_omnibus: g.effect_beyond_omnibus,
                interstar_real_arcsec: g.interstar_real_arcsec,
                interstar_sim_arcsec: g.interstar_sim_arcsec,
                omnibus_significant: g.omnibus_significant,
                p_value: g.p_value,
                p_value_sim: g.p_value_sim,
                rms_real_px: g.rms_real_px,
                rms_sim_px: g.rms_sim_px,
                significant: g.significant,
            },
            held_out: HeldOutJson {
                by: d.folds_by,
                folds: d.folds,
            },
            n_frames: d.n_frames,
            n_stars: d.n_stars,
            rounds: d
                .rounds
                .iter()
                .map(|r| r.iter().map(|s| ScoreJson::new(s, None)).collect())
                .collect(),
            skipped: d
                .effects
                .iter()
                .filter_map(|s| {
                    s.skipped.as_deref().map(|why| SkippedJson {
                        name: s.effect.name(),
                        reason: why,
                    })
                })
                .collect(),
            trusted: TrustedJson {
                free: opts.free.iter().map(|p| p.name()).collect(),
                model: d.trusted_camera.model.name(),
                noise_px: opts.noise_px,
            },
            trusted_camera: params_map(&d.trusted_camera),
            verdict: VerdictJson {
                effects: names(&v.effects),
                gap_after_held_out: v.gap_after_held_out,
                gap_before: v.gap_before,
                gap_noise: v.gap_noise,
                held_out_rms_after_px: v.rms_after_px,
                held_out_rms_before_px: v.rms_before_px,
                noise: NoiseJson {
                    beta_per_mag: v.noise.beta,
                    mag_ref: d.context.m_mean,
                    sigma_x_px: v.noise.sx,
                    sigma_y_px: v.noise.sy,
                },
                noise_excess: v.noise_excess,
                noise_excess_sigma: v.noise_excess_sigma,
                noise_px: v.noise_px,
                outliers: &v.outliers,
                overfit: v.overfit.as_ref().map(|o| OverfitJson {
                    held_out_gap: o.held_out_gap,
                    in_sample_gap: o.in_sample_gap,
                    suggested_free: o.suggested_free.iter().map(|p| p.name()).collect(),
                    suggested_held_out_gap: o.suggested_held_out_gap,
                }),
                params: effect_params(&v.params),
                shrink_fraction: (!v.effects.is_empty()).then_some(v.shrink_fraction),
                shrink_fraction_structured: v.shrink_fraction_structured,
                stability_resamples: v.stability_resamples,
                stability_threshold: d.stability_threshold,
                steps: v
                    .steps
                    .iter()
                    .map(|s| StepJson {
                        alternatives: names(&s.alternatives),
                        effect: s.effect.name(),
                        gap_after_held_out: s.gap_after,
                        gap_after_held_out_trusted_noise: s.gap_after_trusted_noise,
                        held_out_rms_px: s.held_out_rms_px,
                        phase: phase(s.effect),
                        shrink_fraction: s.shrink_fraction,
                        stability: s.stability,
                        tentative: s.tentative,
                    })
                    .collect(),
                summary: verdict_sentences(d),
                tentative: names(&v.tentative),
            },
            where_: where_
                .iter()
                .map(|f| WhereJson {
                    kind: f.kind.name(),
                    p_value: f.p_value,
                    value: f.value,
                    what: &f.what,
                    z: f.z,
                })
                .collect(),
        }
    }
}

/// The JSON object of `starcal diagnose --json` (the CLI's contract, Python's `diagnose`, the
/// report's `diagnosis.json`; fields in the printed, alphabetical order; a number that is not
/// finite, and one that does not apply, is null).
#[derive(Debug, Serialize)]
pub struct DiagnosisJson<'a> {
    /// Each candidate effect's score (the last round).
    pub effects: Vec<ScoreJson<'a>>,
    /// Stars excluded as outliers before the diagnosis.
    pub excluded: &'a [String],
    /// The sim-to-real gap test.
    pub gap: GapJson,
    /// How the held-out folds are made.
    pub held_out: HeldOutJson,
    /// Frames.
    pub n_frames: usize,
    /// Stars.
    pub n_stars: usize,
    /// Every round's scores.
    pub rounds: Vec<Vec<ScoreJson<'a>>>,
    /// The effects not fitted, and why.
    pub skipped: Vec<SkippedJson<'a>>,
    /// The trusted simulation.
    pub trusted: TrustedJson,
    /// The trusted camera's parameters as calibrated.
    pub trusted_camera: BTreeMap<&'static str, f64>,
    /// The verdict.
    pub verdict: VerdictJson<'a>,
    /// Where the residuals depart from the simulation (significant findings, most significant
    /// first).
    #[serde(rename = "where")]
    pub where_: Vec<WhereJson<'a>>,
}

/// One effect's score.
#[derive(Debug, Serialize)]
pub struct ScoreJson<'a> {
    /// BIC change.
    pub delta_bic: Option<f64>,
    /// What the effect is.
    pub description: &'static str,
    /// chi2 / nu with the effect.
    pub dispersion: Option<f64>,
    /// Whether it was fitted.
    pub fitted: bool,
    /// Held-out gap with the effect.
    pub held_out_gap: Option<f64>,
    /// The same with the trusted noise.
    pub held_out_gap_trusted_noise: Option<f64>,
    /// Held-out improvement.
    pub held_out_improvement: Option<f64>,
    /// Held-out RMS with the effect, pixels.
    pub held_out_rms_px: Option<f64>,
    /// Held-out improvement's z.
    pub held_out_z: Option<f64>,
    /// Parameters.
    pub k: usize,
    /// Likelihood-ratio statistic.
    pub lrt: f64,
    /// Its p-value.
    pub lrt_p: f64,
    /// Before the dispersion's correction.
    pub lrt_raw: Option<f64>,
    /// The effect.
    pub name: &'static str,
    /// Why a fitted candidate was not accepted, in words with its figures ([`not_chosen`]).
    pub not_chosen: Option<String>,
    /// The likelihood-ratio test's threshold on `lrt_p` (alpha over the candidates).
    pub p_threshold: f64,
    /// The fitted parameters.
    pub params: Vec<ParamJson<'a>>,
    /// Whether it passes the tests.
    pub passes: bool,
    /// `structured` or `noise`.
    pub phase: &'static str,
    /// Why it was not fitted.
    pub skipped: Option<&'a str>,
}

/// The gap test.
#[derive(Debug, Serialize)]
pub struct GapJson {
    /// chi2 / dof of the real frames.
    pub chi2_dof_real: f64,
    /// Its mean over the simulated replicas.
    pub chi2_dof_sim: f64,
    /// Its spread over them.
    pub chi2_dof_sim_std: f64,
    /// chi2 of the real frames.
    pub chi2_real: f64,
    /// Degrees of freedom.
    pub dof: usize,
    /// Whether an effect is significant beyond the omnibus test.
    pub effect_beyond_omnibus: bool,
    /// Interstar RMS of the real frames, arc-seconds.
    pub interstar_real_arcsec: f64,
    /// The same of the replicas.
    pub interstar_sim_arcsec: f64,
    /// Whether the omnibus test is significant.
    pub omnibus_significant: bool,
    /// p-value of the gap.
    pub p_value: f64,
    /// p-value by the replicas.
    pub p_value_sim: f64,
    /// Residual RMS of the real frames, pixels.
    pub rms_real_px: f64,
    /// The same of the replicas.
    pub rms_sim_px: f64,
    /// Whether there is a gap.
    pub significant: bool,
}

/// The held-out folds.
#[derive(Debug, Serialize)]
pub struct HeldOutJson {
    /// What a fold holds out.
    pub by: &'static str,
    /// Folds.
    pub folds: usize,
}

/// An effect not fitted.
#[derive(Debug, Serialize)]
pub struct SkippedJson<'a> {
    /// The effect.
    pub name: &'static str,
    /// Why.
    pub reason: &'a str,
}

/// The trusted simulation.
#[derive(Debug, Serialize)]
pub struct TrustedJson {
    /// Its free parameters.
    pub free: Vec<&'static str>,
    /// Its model.
    pub model: &'static str,
    /// Its centroid noise, pixels.
    pub noise_px: f64,
}

/// The verdict.
#[derive(Debug, Serialize)]
pub struct VerdictJson<'a> {
    /// The effects accepted.
    pub effects: Vec<&'static str>,
    /// Held-out gap with them.
    pub gap_after_held_out: f64,
    /// The gap before.
    pub gap_before: f64,
    /// The gap left to the noise.
    pub gap_noise: f64,
    /// Held-out RMS with them, pixels.
    pub held_out_rms_after_px: f64,
    /// Held-out RMS before, pixels.
    pub held_out_rms_before_px: f64,
    /// The noise model.
    pub noise: NoiseJson,
    /// The noise beyond the trusted one.
    pub noise_excess: f64,
    /// Its significance.
    pub noise_excess_sigma: f64,
    /// The centroid noise found, pixels.
    pub noise_px: f64,
    /// Stars left out as outliers.
    pub outliers: &'a [String],
    /// When the trusted model overfits.
    pub overfit: Option<OverfitJson>,
    /// The accepted effects' parameters.
    pub params: Vec<EffectParamsJson<'a>>,
    /// How far the gap shrinks (null without effects).
    pub shrink_fraction: Option<f64>,
    /// The same by the structured effects.
    pub shrink_fraction_structured: Option<f64>,
    /// Resamples of the stability test.
    pub stability_resamples: usize,
    /// Its threshold.
    pub stability_threshold: f64,
    /// Each step of the selection.
    pub steps: Vec<StepJson>,
    /// The verdict in sentences.
    pub summary: Vec<String>,
    /// The tentative effects.
    pub tentative: Vec<&'static str>,
}

/// The noise model.
#[derive(Debug, Serialize)]
pub struct NoiseJson {
    /// Noise change per magnitude.
    pub beta_per_mag: f64,
    /// Reference magnitude.
    pub mag_ref: f64,
    /// Along x, pixels.
    pub sigma_x_px: f64,
    /// Along y, pixels.
    pub sigma_y_px: f64,
}

/// An overfit trusted model.
#[derive(Debug, Serialize)]
pub struct OverfitJson {
    /// Its held-out gap.
    pub held_out_gap: f64,
    /// Its in-sample gap.
    pub in_sample_gap: f64,
    /// The free list suggested.
    pub suggested_free: Vec<&'static str>,
    /// Its held-out gap.
    pub suggested_held_out_gap: f64,
}

/// A step of the selection.
#[derive(Debug, Serialize)]
pub struct StepJson {
    /// Effects that would have done as well.
    pub alternatives: Vec<&'static str>,
    /// The effect accepted.
    pub effect: &'static str,
    /// Held-out gap after it.
    pub gap_after_held_out: f64,
    /// The same with the trusted noise.
    pub gap_after_held_out_trusted_noise: f64,
    /// Held-out RMS after it, pixels.
    pub held_out_rms_px: f64,
    /// `structured` or `noise`.
    pub phase: &'static str,
    /// How far it shrinks the gap.
    pub shrink_fraction: f64,
    /// How often resamples choose it.
    pub stability: Option<f64>,
    /// Whether it is tentative.
    pub tentative: bool,
}

/// A significant finding.
#[derive(Debug, Serialize)]
pub struct WhereJson<'a> {
    /// Its kind.
    pub kind: &'static str,
    /// Its p-value.
    pub p_value: f64,
    /// Its value.
    pub value: f64,
    /// What it is.
    pub what: &'a str,
    /// Its z.
    pub z: f64,
}

fn score_table(t: &mut String, title: &str, scores: &[&Score]) {
    let _ = writeln!(t, "{title}");
    let _ = writeln!(
        t,
        "  {:<26} {:>3} {:>10} {:>9} {:>10} {:>10} {:>9}  pass",
        "effect", "k", "LRT", "dBIC", "held-out", "ho rms px", "ho gap"
    );
    for s in scores {
        if let Some(why) = &s.skipped {
            let _ = writeln!(t, "  {:<26} skipped: {why}", s.effect.name());
            continue;
        }
        let ho = s.held_out.as_ref();
        let _ = writeln!(
            t,
            "  {:<26} {:>3} {:>10.1} {:>9.1} {:>10.1} {:>10.4} {:>9.4}  {}",
            s.effect.name(),
            s.k,
            s.lrt,
            s.delta_bic,
            s.held_out_improvement,
            ho.map_or(f64::NAN, |h| h.rms_px),
            ho.map_or(f64::NAN, |h| h.gap),
            if s.passes { "yes" } else { "" }
        );
    }
}

/// Parameters printed per effect in the text output (a frame scale per frame is in `--json`).
const TEXT_PARAMS: usize = 6;

/// The text report of `starcal diagnose`.
pub fn diagnosis_text(d: &Diagnosis) -> String {
    let mut t = String::new();
    let g = &d.gap;
    let _ = writeln!(
        t,
        "{}, {}; held out by {} ({})",
        crate::text::count(d.n_frames, "frame", "frames"),
        crate::text::count(d.n_stars, "star", "stars"),
        d.folds_by,
        crate::text::count(d.folds, "fold", "folds")
    );
    let _ = writeln!(
        t,
        "gap: chi2/dof real {:.3}, simulated {:.3} +- {:.3} (p = {:.2e}, empirical {:.3}); rms {:.4} px vs {:.4} px; interstar {:.3}\" vs {:.3}\"",
        g.chi2_dof_real, g.chi2_dof_sim, g.chi2_dof_sim_std, g.p_value, g.p_value_sim,
        g.rms_real_px, g.rms_sim_px, g.interstar_real_arcsec, g.interstar_sim_arcsec
    );
    let _ = writeln!(
        t,
        "  -> {}",
        if g.significant {
            "significant gap (omnibus chi2 test)"
        } else if g.effect_beyond_omnibus {
            "no significant gap by the omnibus chi2 test, but an effect was found that it missed"
        } else {
            "no significant gap (omnibus chi2 test)"
        }
    );
    if !d.excluded.is_empty() {
        let _ = writeln!(
            t,
            "left out as gross wrong identifications (catalog direction off the detector): {}",
            d.excluded.join(", ")
        );
    }
    let mut w: Vec<_> = d
        .breakdown
        .findings
        .iter()
        .filter(|f| f.significant)
        .collect();
    w.sort_by(|a, b| a.p_value.total_cmp(&b.p_value));
    let _ = writeln!(t, "where ({} flagged findings):", w.len());
    for f in w.iter().take(12) {
        let _ = writeln!(
            t,
            "  [{}] {} (z = {:.1}, p = {:.1e})",
            f.kind, f.what, f.z, f.p_value
        );
    }
    if w.len() > 12 {
        let _ = writeln!(t, "  ... {} more (see --json)", w.len() - 12);
    }
    let structured: Vec<&Score> = d
        .effects
        .iter()
        .filter(|s| s.effect.is_structured())
        .collect();
    let noise: Vec<&Score> = d
        .effects
        .iter()
        .filter(|s| !s.effect.is_structured())
        .collect();
    score_table(
        &mut t,
        "structured effects added to the trusted model (round 1; LRT and held-out over the dispersion):",
        &structured,
    );
    score_table(
        &mut t,
        "noise effects added to the structured model (round 1):",
        &noise,
    );
    let v = &d.verdict;
    let lines = verdict_sentences(d);
    let _ = writeln!(
        t,
        "verdict: {}",
        if v.effects.is_empty() {
            lines.first().cloned().unwrap_or_default()
        } else {
            v.effects
                .iter()
                .map(|e| {
                    if v.tentative.contains(e) {
                        format!("{} (tentative)", e.name())
                    } else {
                        e.name().to_string()
                    }
                })
                .collect::<Vec<_>>()
                .join(" + ")
        }
    );
    for l in lines.iter().skip(usize::from(v.effects.is_empty())) {
        if !l.starts_with("effects: ") {
            let _ = writeln!(t, "  {l}");
        }
    }
    if !v.effects.is_empty() {
        let _ = writeln!(
            t,
            "  held-out gap (chi2/dof - 1) {:.4} -> {:.4} with the final model's noise; held-out rms {:.4} -> {:.4} px",
            v.gap_before, v.gap_after_held_out, v.rms_before_px, v.rms_after_px
        );
    }
    for s in &v.steps {
        let _ = writeln!(
            t,
            "  + {:<24} gap {:.4} ({:.4} at the trusted noise){}{}",
            s.effect.name(),
            s.gap_after,
            s.gap_after_trusted_noise,
            s.stability.map_or_else(String::new, |f| format!(
                "; stability {:.2} of {} resamples",
                f, v.stability_resamples
            )),
            if s.alternatives.is_empty() {
                String::new()
            } else {
                format!(
                    "; as well explained by {} (not separable on these data)",
                    s.alternatives
                        .iter()
                        .map(|e| e.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
        );
    }
    for (e, ps) in &v.params {
        let list: Vec<String> = ps
            .iter()
            .take(TEXT_PARAMS)
            .map(|p| {
                let unit = unit_suffix(&p.unit);
                format!("{} = {:.4e} +- {:.1e}{unit}", p.name, p.value, p.sigma)
            })
            .collect();
        let more = if ps.len() > TEXT_PARAMS {
            format!(", ... ({} more in --json)", ps.len() - TEXT_PARAMS)
        } else {
            String::new()
        };
        let _ = writeln!(t, "  {}: {}{more}", e.name(), list.join(", "));
    }
    t
}

// ---------------------------------------------------------------- blind suite

#[cfg(test)]
mod tests {
    use super::{diagnose_files, not_chosen, verdict_sentences};
    use std::path::Path;

    /// On the ZY-3 frame at a 0.05 px trusted noise: the accepted effect has no reason, a
    /// failing candidate names its failed tests with their figures, the passing alternative
    /// says it could not be told from the chosen one, and the verdict carries units.
    #[test]
    fn every_candidate_not_chosen_says_why() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let (d, _, _) = diagnose_files(
            &root.join("data/zy3/obs.csv"),
            &root.join("data/zy3/camera.toml"),
            Some(0.05),
            &[],
            &[],
            5,
            1e-4,
            1,
            0,
        )
        .unwrap();
        let why = |name: &str| {
            let s = d.effects.iter().find(|s| s.effect.name() == name).unwrap();
            not_chosen(&d, s)
        };
        assert_eq!(why("centroid_noise"), None);
        let dec = why("decentering").unwrap();
        assert!(dec.starts_with("fails: likelihood-ratio p = "), "{dec}");
        assert!(
            dec.contains("delta BIC") && dec.contains("6 sqrt(k) = 8.5"),
            "{dec}"
        );
        let aniso = why("anisotropic_noise").unwrap();
        assert!(aniso.contains("as well as centroid_noise"), "{aniso}");
        // skipped candidates say why in `skipped`, not here
        assert_eq!(why("thermal_focal"), None);
        let v = verdict_sentences(&d).join("\n");
        assert!(v.contains("0.125 +- 0.019 px"), "{v}");
    }
}
