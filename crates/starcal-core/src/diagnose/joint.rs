//! Calibration of the camera together with chosen effects of the library (`starcal calibrate
//! --effects a,b`): the diagnosis's engine ([`engine`]) fits the camera's free parameters, every
//! frame's attitude and the effects' parameters in one least squares, from the trusted fit
//! ([`select::trusted_start`], which starts from what `calibrate` reaches), and the result is
//! the camera with the effects it carries ([`Carried`]).
//!
//! The cross-validation refits everything in each fold, the effects included, exactly as
//! [`calib::cross`](crate::calib::cross) does for the camera alone: by frame, the camera and
//! effects are fitted on the other frames and the held-out frame's attitude on its own stars with
//! them held; by star, everything is fitted on the other stars. The RMS are the same pooled
//! per-axis and 2-D RMS, so the two are compared directly.

use super::carried::Carried;
use super::effects::{Effect, Site};
use super::engine::{self, FitOptions, Problem, Spec, State, Subset};
use super::select::{self, ParamEstimate};
use super::Dataset;
use crate::calib::cross::{CrossValidation, Fold, HoldOut};
use crate::{math, Camera, Error, Param, Quaternion, Vec2};
use alloc::vec::Vec;

/// A camera calibrated with effects.
#[derive(Debug, Clone)]
pub struct JointFit {
    /// The camera (its free parameters fitted with the effects).
    pub camera: Camera,
    /// Per-frame attitudes.
    pub attitudes: Vec<Quaternion>,
    /// The effects, in the order given.
    pub effects: Vec<Effect>,
    /// Each effect's parameters with their 1-sigma (quasi-likelihood: scaled by the square
    /// root of the dispersion, as the diagnosis reports them).
    pub params: Vec<(Effect, Vec<ParamEstimate>)>,
    /// The effects a camera can carry to new frames, with their reference values.
    pub carried: Carried,
    /// The effects fitted but not carried (noise, wrong identifications, frame scales).
    pub not_carried: Vec<Effect>,
    /// RMS of the residuals per axis with the effects, pixels.
    pub rms_px: f64,
    /// The same of the camera alone (the trusted fit), pixels.
    pub rms_trusted_px: f64,
    /// Dispersion `χ²/ν` with the effects (at the given centroid noise).
    pub dispersion: f64,
    /// Per frame, per star: the residual (observed minus predicted), pixels.
    pub residuals: Vec<Vec<Vec2>>,
}

/// Fits `camera`'s `free` parameters and the `effects` to `data` (centroid noise `sigma0`
/// pixels, the site of a ground test if known).
pub fn fit(
    camera: &Camera,
    data: &Dataset,
    free: Vec<Param>,
    sigma0: f64,
    site: Option<Site>,
    effects: &[Effect],
) -> Result<JointFit, Error> {
    camera.validate()?;
    let p = Problem::new(data, *camera, free, sigma0, site);
    let spec = spec_of(&p, effects)?;
    let trusted = select::trusted_start(&p)?;
    let init = State::extend(&trusted.state, &Spec::trusted(), &spec, &p);
    let ev = select::evaluate_in_sample(&p, spec.clone(), &init)?;
    let st = &ev.fit.state;
    let (carried, not_carried) = Carried::from_fit(&p.ctx, &spec.effects, &st.theta)?;
    Ok(JointFit {
        camera: st.camera,
        attitudes: st.att.clone(),
        effects: spec.effects.clone(),
        params: spec
            .effects
            .iter()
            .map(|&e| (e, select::params_of(&p, &ev, e)))
            .collect(),
        carried,
        not_carried,
        rms_px: ev.fit.rms_px(),
        rms_trusted_px: trusted.rms_px(),
        dispersion: ev.fit.dispersion(),
        residuals: engine::residuals(&p, &spec, st)?,
    })
}

/// The spec of `effects`, each checked against the data and the free parameters.
fn spec_of(p: &Problem, effects: &[Effect]) -> Result<Spec, Error> {
    let mut spec = Spec::trusted();
    for &e in effects {
        if spec.effects.contains(&e) {
            return Err(Error::InvalidParameter {
                name: e.name(),
                reason: "the effect is given twice",
            });
        }
        if let Some(why) = e.not_applicable(&p.ctx, p.data.frames.len(), &p.free) {
            return Err(Error::InvalidParameter {
                name: e.name(),
                reason: why,
            });
        }
        spec = spec.with(e);
    }
    if spec
        .effects
        .iter()
        .map(|e| e.n_ls_params(&p.ctx))
        .sum::<usize>()
        + p.free.len()
        > engine::MAX_GLOBALS
    {
        return Err(Error::InvalidParameter {
            name: "effects",
            reason: "too many parameters for one fit",
        });
    }
    Ok(spec)
}

/// Cross-validates the joint fit of `camera`'s `free` parameters and `effects` on `data`,
/// holding out frames or stars (module docs).
pub fn cross_validate(
    camera: &Camera,
    data: &Dataset,
    free: Vec<Param>,
    sigma0: f64,
    site: Option<Site>,
    effects: &[Effect],
    by: HoldOut,
) -> Result<CrossValidation, Error> {
    camera.validate()?;
    let p = Problem::new(data, *camera, free, sigma0, site);
    let spec = spec_of(&p, effects)?;
    let trusted = select::trusted_start(&p)?;
    let init = State::extend(&trusted.state, &Spec::trusted(), &spec, &p);
    let full = engine::fit(&p, &spec, Subset::All, &init, &FitOptions::default())?;
    let nf = data.frames.len();
    let mut folds = Vec::new();
    let (mut n, mut xx, mut yy) = (0usize, 0.0, 0.0);
    let mut push = |folds: &mut Vec<Fold>, frame, star, ds: &[Vec2]| {
        let (mut fx, mut fy) = (0.0, 0.0);
        for d in ds {
            fx += d.x * d.x;
            fy += d.y * d.y;
        }
        n += ds.len();
        xx += fx;
        yy += fy;
        let m = ds.len().max(1) as f64;
        folds.push(Fold {
            frame,
            star,
            n_stars: ds.len(),
            n_rejected: 0,
            rms_x_px: math::sqrt(fx / m),
            rms_y_px: math::sqrt(fy / m),
            rms_px: math::sqrt((fx + fy) / m),
        });
    };
    match by {
        HoldOut::Frames => {
            if nf < 2 {
                return Err(Error::InvalidParameter {
                    name: "cross_validate",
                    reason: "holding out frames needs two or more frames (hold out stars instead)",
                });
            }
            for k in 0..nf {
                let train: Vec<bool> = (0..nf).map(|j| j != k).collect();
                let test: Vec<bool> = (0..nf).map(|j| j == k).collect();
                let tr = engine::fit(
                    &p,
                    &spec,
                    Subset::Frames(&train),
                    &full.state,
                    &FitOptions::default(),
                )?;
                let te = engine::fit(
                    &p,
                    &spec,
                    Subset::Frames(&test),
                    &tr.state,
                    &FitOptions {
                        globals: false,
                        ..FitOptions::default()
                    },
                )?;
                let res = engine::residuals(&p, &spec, &te.state)?;
                push(&mut folds, k, None, &res[k]);
            }
        }
        HoldOut::Stars => {
            for k in 0..nf {
                for i in 0..data.frames[k].stars.len() {
                    let mask: Vec<Vec<bool>> = data
                        .frames
                        .iter()
                        .enumerate()
                        .map(|(j, f)| (0..f.stars.len()).map(|s| (j, s) != (k, i)).collect())
                        .collect();
                    let tr = engine::fit(
                        &p,
                        &spec,
                        Subset::Stars(&mask),
                        &full.state,
                        &FitOptions::default(),
                    )?;
                    let res = engine::residuals(&p, &spec, &tr.state)?;
                    push(&mut folds, k, Some(i), &[res[k][i]]);
                }
            }
        }
    }
    let m = n.max(1) as f64;
    Ok(CrossValidation {
        by,
        folds,
        n_stars: n,
        n_rejected: 0,
        rms_x_px: math::sqrt(xx / m),
        rms_y_px: math::sqrt(yy / m),
        rms_px: math::sqrt((xx + yy) / m),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::Catalog;
    use crate::diagnose::inject::{self, Scenario};

    #[test]
    fn recovers_an_injected_effect_and_cross_validates_to_the_noise() {
        let cat = Catalog::bundled().unwrap();
        let s = Scenario::new("t", vec![(Effect::DetectorTilt, 2e-3)], 6, 30, 0.05, 11);
        let data = inject::generate(&s, &cat).unwrap();
        let cam = inject::suite_camera();
        let free = inject::SUITE_FREE.to_vec();
        let j = fit(
            &cam,
            &data,
            free.clone(),
            0.05,
            None,
            &[Effect::DetectorTilt],
        )
        .unwrap();
        assert!(j.rms_px < j.rms_trusted_px);
        assert!((j.rms_px / 0.05 - 1.0).abs() < 0.15, "{}", j.rms_px);
        assert_eq!(j.carried.terms.len(), 1);
        let cv = cross_validate(
            &cam,
            &data,
            free,
            0.05,
            None,
            &[Effect::DetectorTilt],
            HoldOut::Frames,
        )
        .unwrap();
        // 2-D RMS of held-out stars: sqrt(2) sigma, a little more for the fitted attitude
        assert!(
            cv.rms_px > 0.05 * 1.3 && cv.rms_px < 0.05 * 1.6,
            "{}",
            cv.rms_px
        );
        assert_eq!(cv.folds.len(), 6);
    }

    #[test]
    fn an_inapplicable_effect_is_an_error() {
        let cat = Catalog::bundled().unwrap();
        let s = Scenario::new("t", Vec::new(), 2, 20, 0.05, 2);
        let data = inject::generate(&s, &cat).unwrap();
        let e = fit(
            &inject::suite_camera(),
            &data,
            inject::SUITE_FREE.to_vec(),
            0.05,
            None,
            &[Effect::FrameScaleVariation],
        )
        .unwrap_err();
        assert!(matches!(
            e,
            Error::InvalidParameter {
                name: "frame_scale_variation",
                ..
            }
        ));
    }
}
