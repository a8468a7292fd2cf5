//! What a diagnosis is asked ([`DiagnoseOptions`]) and what it finds ([`Diagnosis`]: the gap,
//! each candidate's [`Score`], the selection's [`Step`]s and the [`Verdict`]); the method that
//! fills them in is [`super::select`].

use super::effects::{Context, Effect, Site};
use super::engine::Noise;
use super::findings::Breakdown;
use crate::{Camera, Param, Vec2};
use alloc::string::String;
use alloc::vec::Vec;

/// Options of [`super::diagnose`].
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
    /// Most structured effects accepted (the noise effects come on top).
    pub max_effects: usize,
    /// Candidates (default: the whole library).
    pub candidates: Vec<Effect>,
    /// Simulated replicas of the gap test.
    pub n_sim: usize,
    /// Seed of the replicas and of the resamples.
    pub seed: u64,
    /// Worker threads (0: all cores; 1: none).
    pub threads: usize,
    /// Site of a ground test, if known.
    pub site: Option<Site>,
    /// Bootstrap resamples of the stability of each accepted effect (0: not measured).
    pub stability_resamples: usize,
    /// Fraction of resamples below which an accepted effect is tentative.
    pub stability_threshold: f64,
}

/// Most bootstrap resamples a diagnosis accepts.
pub const MAX_RESAMPLES: usize = 10_000;

/// Most simulated replicas of the gap test.
pub const MAX_REPLICAS: usize = 10_000;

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
            stability_resamples: 20,
            stability_threshold: 0.8,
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
    /// Unit of the value and the sigma ([`Effect::param_unit`]; empty for a pure number).
    pub unit: String,
}

/// Held-out evaluation of a model.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldOut {
    /// `-2 ln L` of the held-out data.
    pub nll: f64,
    /// Per group (frame or fold) `-2 ln L`.
    pub groups: Vec<f64>,
    /// Per group, parameters fitted on the held-out data themselves beyond the attitude (frame
    /// scales).
    pub local: Vec<f64>,
    /// `χ²` of the held-out inliers in units of the model's noise.
    pub chi2: f64,
    /// Unweighted `Σ |r|²` of the held-out inliers, px².
    pub sum_sq: f64,
    /// Its degrees of freedom.
    pub dof: f64,
    /// RMS of the held-out inlier residuals, pixels (per axis).
    pub rms_px: f64,
    /// Held-out gap `χ²/ν - 1` under the model's noise.
    pub gap: f64,
    /// Held-out gap under the trusted noise `σ0`: `Σ |r|² / σ0² / ν - 1`.
    pub gap_trusted_noise: f64,
}

impl HeldOut {
    /// No held-out evaluation (`groups` frames of zeros).
    pub(crate) fn none(groups: usize) -> Self {
        Self {
            nll: 0.0,
            groups: alloc::vec![0.0; groups],
            local: alloc::vec![0.0; groups],
            chi2: 0.0,
            sum_sq: 0.0,
            dof: 0.0,
            rms_px: 0.0,
            gap: 0.0,
            gap_trusted_noise: 0.0,
        }
    }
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
    /// Likelihood-ratio statistic on all frames (over the dispersion for a structured effect).
    pub lrt: f64,
    /// Its p-value.
    pub lrt_p: f64,
    /// The `-2 ln L` decrease on all frames at the model's noise, before the dispersion.
    pub lrt_raw: f64,
    /// The dispersion `ĉ = χ²/ν` of the model with the effect (1 for noise effects).
    pub dispersion: f64,
    /// `ΔBIC` (negative favours the effect).
    pub delta_bic: f64,
    /// Parameters counted.
    pub k: usize,
    /// Held-out evaluation of the model with the effect.
    pub held_out: Option<HeldOut>,
    /// Held-out `-2 ln L` decrease relative to the model without the effect (over the
    /// dispersion, less the optimism of parameters fitted on the held-out frames).
    pub held_out_improvement: f64,
    /// Paired z of the per-group decreases.
    pub held_out_z: f64,
    /// The likelihood-ratio test's threshold on `lrt_p`: `α / m` (Bonferroni over the `m`
    /// candidates of the round).
    pub p_threshold: f64,
    /// Passed every test.
    pub passes: bool,
}

impl Score {
    /// The held-out improvement an effect of `k` parameters must exceed to pass: `6 √k`.
    pub fn held_out_needed(&self) -> f64 {
        6.0 * crate::math::sqrt(self.k as f64)
    }

    /// The tests a fitted candidate fails, each in words with its figures (empty when it passes
    /// or was not fitted).
    pub fn failed_tests(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.skipped.is_some() || self.passes {
            return out;
        }
        if !(self.lrt_p < self.p_threshold) {
            out.push(alloc::format!(
                "likelihood-ratio p = {:.2e}, not below {:.2e} (alpha over the candidates)",
                self.lrt_p,
                self.p_threshold
            ));
        }
        if !(self.delta_bic < 0.0) {
            out.push(alloc::format!(
                "delta BIC = {:.1}, not below 0",
                self.delta_bic
            ));
        }
        if self.held_out.is_some() && !(self.held_out_improvement > self.held_out_needed()) {
            out.push(alloc::format!(
                "held-out improvement {:.1}, not above 6 sqrt(k) = {:.1}",
                self.held_out_improvement,
                self.held_out_needed()
            ));
        }
        out
    }
}

/// One accepted effect and what it did to the held-out gap.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The effect.
    pub effect: Effect,
    /// Held-out gap after it, under the model's noise.
    pub gap_after: f64,
    /// Held-out gap after it, under the trusted noise.
    pub gap_after_trusted_noise: f64,
    /// `1 - gap_after / gap_before` (relative to the trusted model).
    pub shrink_fraction: f64,
    /// Held-out RMS after it, pixels.
    pub held_out_rms_px: f64,
    /// Other effects that pass too and explain the data as well: BIC within 2 of the chosen
    /// one's, a difference "not worth more than a bare mention" (Kass & Raftery, JASA 90, 1995):
    /// these data cannot tell them from the chosen one.
    pub alternatives: Vec<Effect>,
    /// Fraction of bootstrap resamples whose verdict has the effect (`None`: not measured).
    pub stability: Option<f64>,
    /// Stability below the threshold.
    pub tentative: bool,
}

/// The trusted model does not predict held-out stars: too many free parameters for the stars.
#[derive(Debug, Clone, PartialEq)]
pub struct Overfit {
    /// Held-out gap of the trusted model (trusted noise).
    pub held_out_gap: f64,
    /// In-sample excess `χ²/ν - 1` of the trusted model.
    pub in_sample_gap: f64,
    /// A smaller free set whose held-out gap is within bounds (or the smallest tried).
    pub suggested_free: Vec<Param>,
    /// Held-out gap with the suggested free set.
    pub suggested_held_out_gap: f64,
}

/// The verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// Accepted effects, in order (structured effects first).
    pub effects: Vec<Effect>,
    /// Held-out gap of the trusted model.
    pub gap_before: f64,
    /// Held-out gap of the final model, under its own noise.
    pub gap_after_held_out: f64,
    /// `1 - max(after, 0) / before`, the final model under its own noise (a noise effect closes
    /// any gap: see `shrink_fraction_structured`).
    pub shrink_fraction: f64,
    /// `1 - max(after, 0) / before` of the held-out gap under the trusted noise after the
    /// structured effects (`None` without structured effects or without a gap).
    pub shrink_fraction_structured: Option<f64>,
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
    /// The final model's noise level (RMS of the axes at the mean magnitude), pixels.
    pub noise_px: f64,
    /// The final model's noise.
    pub noise: Noise,
    /// RMS centroid error per axis that the final model leaves, over the trusted noise.
    pub noise_excess: f64,
    /// Its 1-sigma.
    pub noise_excess_sigma: f64,
    /// Stars the final model takes for wrong identifications (`frame/star` labels).
    pub outliers: Vec<String>,
    /// Accepted effects whose stability is below the threshold.
    pub tentative: Vec<Effect>,
    /// Resamples the stability was measured on.
    pub stability_resamples: usize,
    /// The trusted model fails on held-out data, if it does.
    pub overfit: Option<Overfit>,
}

/// The gap test.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// The omnibus χ² test rejects the trusted model.
    pub significant: bool,
    /// The omnibus χ² test alone (the same as `significant`).
    pub omnibus_significant: bool,
    /// The omnibus test does not reject the trusted model, but the selection found an effect
    /// (its likelihood-ratio tests are far more sensitive to a specific effect: one lowering
    /// `χ²` by 50 on 5000 degrees of freedom is a 7-sigma detection but moves `χ²/ν` by 1 %).
    pub effect_beyond_omnibus: bool,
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
    /// Each candidate scored in the first round of its phase: the structured effects added to
    /// the trusted model, then the noise effects added to the structured model.
    pub effects: Vec<Score>,
    /// Every round of the selection (structured rounds, then noise rounds).
    pub rounds: Vec<Vec<Score>>,
    /// The verdict.
    pub verdict: Verdict,
    /// The trusted model fitted to all frames.
    pub trusted_camera: Camera,
    /// The final model's camera (fitted with the accepted effects, all frames).
    pub final_camera: Camera,
    /// The final model's least-squares effect parameters, concatenated in the order of
    /// `verdict.effects` ([`super::engine::State::theta`]; see [`carried::Carried::from_fit`](super::carried::Carried::from_fit)).
    pub final_theta: Vec<f64>,
    /// Per frame, per star: the trusted model's residual.
    pub trusted_residuals: Vec<Vec<Vec2>>,
    /// Per frame, per star: the final model's residual.
    pub final_residuals: Vec<Vec<Vec2>>,
    /// The constants the effects used.
    pub context: Context,
    /// The trusted centroid noise, pixels.
    pub trusted_noise_px: f64,
    /// The trusted model's free parameters.
    pub trusted_free: Vec<Param>,
    /// The stability below which an effect is tentative.
    pub stability_threshold: f64,
    /// Stars left out before the diagnosis as gross wrong identifications (`frame/star`
    /// labels): their catalog direction does not land near the detector.
    pub excluded: Vec<String>,
    /// The same as `(frame, star)` indices into the input.
    pub excluded_index: Vec<(usize, usize)>,
}
