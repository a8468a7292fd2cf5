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
use crate::calib::cross::{CrossValidation, Fold, HoldOut, Sums};
use crate::{Camera, Error, Param, Quaternion, Vec2};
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
    let (spec, trusted, init) = start(&p, effects)?;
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

/// The spec of `effects`, the trusted fit, and the joint fit's starting state (the trusted
/// one with the effects at zero): what the fit and its cross-validation both start from.
fn start(p: &Problem, effects: &[Effect]) -> Result<(Spec, engine::Fit, State), Error> {
    let spec = spec_of(p, effects)?;
    let trusted = select::trusted_start(p)?;
    let init = State::extend(&trusted.state, &Spec::trusted(), &spec, p);
    Ok((spec, trusted, init))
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
    let (spec, _, init) = start(&p, effects)?;
    let full = engine::fit(&p, &spec, Subset::All, &init, &FitOptions::default())?;
    let nf = data.frames.len();
    let mut folds = Vec::new();
    let mut total = Sums::default();
    let mut push = |folds: &mut Vec<Fold>, frame, star, ds: &[Vec2]| {
        let mut s = Sums::default();
        for d in ds {
            s.add(*d, true);
        }
        total.absorb(&s);
        folds.push(s.fold(frame, star));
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
                let res = engine::residuals_in(&p, &spec, &te.state, Subset::Frames(&test))?;
                let held: Vec<Vec2> = res[k].iter().flatten().copied().collect();
                push(&mut folds, k, None, &held);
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
                    let r = engine::residual(&p, &spec, &tr.state, k, i)?;
                    push(&mut folds, k, Some(i), &[r]);
                }
            }
        }
    }
    Ok(total.finish(by, folds))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::Catalog;
    use crate::diagnose::inject::{self, Scenario};
    use alloc::vec;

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

    /// Frames simulated through every carried effect of the library in turn (the effects'
    /// own forward model, [`crate::sim::apply_effects`], at known values): the joint fit
    /// recovers each value within 3 sigma and the leave-one-frame-out RMS reaches the noise.
    #[test]
    fn recovers_every_carried_effect_within_three_sigma() {
        use crate::diagnose::carried::{Refraction, Term, Zenith};
        use crate::diagnose::{DataFrame, Star};
        use crate::sim::{self, Rng, SimOptions};
        let cat = Catalog::bundled().unwrap();
        let cam = inject::suite_camera();
        let free = inject::SUITE_FREE.to_vec();
        let sigma = 0.05;
        let site = Site {
            lat: crate::math::deg2rad(40.0),
            lon: 0.0,
        };
        let cases: Vec<(Effect, Vec<f64>)> = vec![
            (Effect::Decentering, vec![2e-7, -1.5e-7]),
            (Effect::ThinPrism, vec![3e-7, -2e-7]),
            (Effect::RadialHighOrder, vec![2e-20]),
            (Effect::DetectorTilt, vec![2e-3, -1e-3]),
            (Effect::PixelScaleAsymmetry, vec![5e-4]),
            (Effect::ThermalFocal, vec![2e-5]),
            (Effect::ThermalPrincipalPoint, vec![0.1, -0.08, 3.0, -2.0]),
            (Effect::ThermalDistortion, vec![1e-10]),
            (Effect::CentroidMagnitudeBias, vec![0.03, -0.02, 5e-5]),
            (Effect::PixelPhaseBias, vec![0.03, -0.025, 0.02, -0.02]),
            (Effect::FocalDriftTime, vec![2e-4]),
            (
                Effect::AtmosphericRefraction,
                vec![58.0 / crate::ARCSEC_PER_RAD],
            ),
        ];
        for (e, values) in cases {
            let refraction = e == Effect::AtmosphericRefraction;
            // frames with temperatures, but for the effects of frames without
            let with_temp = !matches!(e, Effect::FocalDriftTime | Effect::AtmosphericRefraction);
            let opts = SimOptions {
                noise_px: sigma,
                max_stars: Some(30),
                // so that no effect pushes a star off the detector
                margin_px: 10.0,
                ..SimOptions::default()
            };
            let mut rng = Rng::new(7);
            // 8 frames at -10..30 C, 25 minutes apart; for refraction pointed 20-45 deg from
            // the zenith of the site
            let mut frames = Vec::new();
            for k in 0..8 {
                let temp = -10.0 + 40.0 * f64::from(k) / 7.0;
                let time = 7.0e8 + 1500.0 * f64::from(k);
                let (q, stars) = if refraction {
                    let z = site.zenith(time);
                    let alt = crate::math::deg2rad(45.0 + 3.0 * f64::from(k));
                    let az = crate::math::deg2rad(45.0 * f64::from(k));
                    let q = inject::pointing(&z, alt, az, 0.3 * f64::from(k));
                    (
                        q,
                        sim::simulate_frame(&cam, q, &cat, &opts, &mut rng).unwrap(),
                    )
                } else {
                    sim::random_frame(&cam, &cat, &opts, 30, &mut rng).unwrap()
                };
                frames.push((q, stars, with_temp.then_some(temp), time));
            }
            let dataset = |frames: &[(Quaternion, Vec<sim::SimStar>, Option<f64>, f64)]| Dataset {
                frames: frames
                    .iter()
                    .enumerate()
                    .map(|(k, (_, st, temp, time))| DataFrame {
                        label: alloc::format!("{k}"),
                        stars: st
                            .iter()
                            .map(|s| Star {
                                px: s.observed_px,
                                inertial: s.inertial,
                                mag: Some(s.mag),
                                label: alloc::format!("{}", s.hip),
                            })
                            .collect(),
                        temp_c: *temp,
                        time_s: Some(*time),
                    })
                    .collect(),
            };
            // the effect's reference values are those of the data it is fitted to
            let site_of = refraction.then_some(site);
            let ctx = dataset(&frames).context(&cam, &free, site_of);
            let mut values4 = [0.0; 4];
            values4[..values.len()].copy_from_slice(&values);
            let carried = Carried {
                refs: Carried::from_fit(&ctx, &[], &[]).unwrap().0.refs,
                terms: if refraction {
                    Vec::new()
                } else {
                    vec![Term {
                        effect: e,
                        values: values4,
                    }]
                },
                refraction: refraction.then_some(Refraction {
                    a: values[0],
                    zenith: Zenith::Site(site),
                }),
            };
            for (q, st, temp, time) in &mut frames {
                let n = st.len();
                sim::apply_effects(&cam, *q, st, &carried, *temp, Some(*time)).unwrap();
                assert_eq!(st.len(), n, "{}: a star pushed off the detector", e.name());
            }
            let data = dataset(&frames);
            let j = fit(&cam, &data, free.clone(), sigma, site_of, &[e]).unwrap();
            let ps = &j.params[0].1;
            // (pixel_scale_asymmetry also reports fy_over_fx)
            assert!(ps.len() >= values.len(), "{}", e.name());
            for (p, v) in ps.iter().zip(&values) {
                // refraction is reported in arc-seconds
                let v = if p.name == "A_arcsec" {
                    v * crate::ARCSEC_PER_RAD
                } else {
                    *v
                };
                assert!(
                    (p.value - v).abs() < 3.0 * p.sigma && p.sigma < 0.3 * v.abs().max(1e-300),
                    "{}.{}: {} +- {}, simulated {v}",
                    e.name(),
                    p.name,
                    p.value,
                    p.sigma
                );
            }
            let cv = cross_validate(
                &cam,
                &data,
                free.clone(),
                sigma,
                site_of,
                &[e],
                HoldOut::Frames,
            )
            .unwrap();
            assert!(
                cv.rms_px < 1.15 * core::f64::consts::SQRT_2 * sigma,
                "{}: held-out RMS {}",
                e.name(),
                cv.rms_px
            );
        }
    }

    /// The noise effects through the joint fit: frames with noise of a known shape (one level,
    /// two axes, a level growing with magnitude) give it back within 3 sigma.
    #[test]
    fn recovers_the_noise_effects_within_three_sigma() {
        use crate::diagnose::{DataFrame, Star};
        use crate::sim::{self, Rng, SimOptions};
        let cat = Catalog::bundled().unwrap();
        let cam = inject::suite_camera();
        let free = inject::SUITE_FREE.to_vec();
        // (effect, sigma_x, sigma_y, beta per magnitude, the parameters to check)
        type Case<'a> = (Effect, f64, f64, f64, &'a [(&'a str, f64)]);
        let cases: [Case; 3] = [
            (
                Effect::CentroidNoise,
                0.08,
                0.08,
                0.0,
                &[("sigma_px", 0.08)],
            ),
            (
                Effect::AnisotropicNoise,
                0.09,
                0.04,
                0.0,
                &[("sigma_x_px", 0.09), ("sigma_y_px", 0.04)],
            ),
            (
                Effect::NoiseVsMagnitude,
                0.06,
                0.06,
                0.4,
                &[("beta_per_mag", 0.4)],
            ),
        ];
        for (e, sx, sy, beta, want) in cases {
            let opts = SimOptions {
                noise_px: 0.0,
                max_stars: Some(40),
                ..SimOptions::default()
            };
            let mut rng = Rng::new(21);
            let mut frames = Vec::new();
            for _ in 0..8 {
                frames.push(
                    sim::random_frame(&cam, &cat, &opts, 40, &mut rng)
                        .unwrap()
                        .1,
                );
            }
            let n: f64 = frames.iter().map(|f| f.len() as f64).sum();
            let m_mean = frames.iter().flatten().map(|s| s.mag).sum::<f64>() / n;
            let data = Dataset {
                frames: frames
                    .iter()
                    .enumerate()
                    .map(|(k, st)| DataFrame {
                        label: alloc::format!("{k}"),
                        stars: st
                            .iter()
                            .map(|s| {
                                let g = crate::math::exp(beta * (s.mag - m_mean));
                                let noise = Vec2::new(rng.normal() * sx * g, rng.normal() * sy * g);
                                Star {
                                    px: s.true_px + noise,
                                    inertial: s.inertial,
                                    mag: Some(s.mag),
                                    label: alloc::format!("{}", s.hip),
                                }
                            })
                            .collect(),
                        temp_c: None,
                        time_s: None,
                    })
                    .collect(),
            };
            // the camera file's noise is 0.05 px: the fit estimates the real one
            let j = fit(&cam, &data, free.clone(), 0.05, None, &[e]).unwrap();
            assert!(
                j.carried.is_empty() && j.not_carried == vec![e],
                "{}",
                e.name()
            );
            for (name, value) in want {
                let p = j.params[0].1.iter().find(|p| p.name == *name).unwrap();
                assert!(
                    (p.value - value).abs() < 3.0 * p.sigma,
                    "{}.{name}: {} +- {}, simulated {value}",
                    e.name(),
                    p.value,
                    p.sigma
                );
            }
        }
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
