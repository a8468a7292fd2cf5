//! Cross-validation of a calibration: how well the calibrated camera predicts stars it was not
//! fitted to, the measure analysts compare models by.
//!
//! - **By frame** ([`HoldOut::Frames`], leave-one-frame-out): for each frame, the camera is
//!   calibrated on the other frames; the held-out frame's attitude is then fitted to its own
//!   stars with that camera held fixed (QUEST, then the same least squares with every camera
//!   parameter fixed), and its stars' pixel residuals `x' - x` are the held-out residuals.
//! - **By star** ([`HoldOut::Stars`], leave-one-star-out, for a single frame or few frames): for
//!   each star, the camera and every attitude are calibrated on all the other stars, and the
//!   left-out star is predicted through them.
//!
//! With the robust options (as `starcal calibrate` runs by default) every fit screens and gates
//! wrong identifications ([`calibrate_robust`]); a held-out star whose residual exceeds the gate
//! times the training fit's robust noise is counted as rejected and left out of the RMS, as the
//! calibration leaves its own rejected stars out. The RMS are per axis,
//! `sqrt(mean(dx²))`, `sqrt(mean(dy²))`, and 2-D, `sqrt(mean(dx² + dy²))`, over the held-out
//! stars kept, pooled over the folds and per fold.

use super::robust::{calibrate_robust, RobustOptions};
use super::{calibrate, initial_attitudes, CalibOptions, Frame};
use crate::{math, Camera, Error, Vec2};
use alloc::vec;
use alloc::vec::Vec;

/// What is held out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldOut {
    /// One frame at a time (its attitude refitted with the camera held).
    Frames,
    /// One star at a time.
    Stars,
}

impl HoldOut {
    /// `frames` or `stars`.
    pub const fn name(self) -> &'static str {
        match self {
            HoldOut::Frames => "frames",
            HoldOut::Stars => "stars",
        }
    }

    /// The hold-out of a name.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "frames" => Some(HoldOut::Frames),
            "stars" => Some(HoldOut::Stars),
            _ => None,
        }
    }
}

/// The held-out residuals of one fold.
#[derive(Debug, Clone, PartialEq)]
pub struct Fold {
    /// The frame held out (by frame), or the frame of the star held out (by star).
    pub frame: usize,
    /// The star held out (by star; `None` by frame).
    pub star: Option<usize>,
    /// Held-out stars kept.
    pub n_stars: usize,
    /// Held-out stars rejected as wrong identifications.
    pub n_rejected: usize,
    /// RMS of `dx`, pixels.
    pub rms_x_px: f64,
    /// RMS of `dy`, pixels.
    pub rms_y_px: f64,
    /// RMS of `|d|`, pixels.
    pub rms_px: f64,
}

/// A cross-validation.
#[derive(Debug, Clone, PartialEq)]
pub struct CrossValidation {
    /// What was held out.
    pub by: HoldOut,
    /// Every fold.
    pub folds: Vec<Fold>,
    /// Held-out stars kept over all folds.
    pub n_stars: usize,
    /// Held-out stars rejected over all folds.
    pub n_rejected: usize,
    /// Pooled RMS of `dx`, pixels.
    pub rms_x_px: f64,
    /// Pooled RMS of `dy`, pixels.
    pub rms_y_px: f64,
    /// Pooled RMS of `|d|`, pixels.
    pub rms_px: f64,
}

/// Sums of squares of kept residuals: (n, Σdx², Σdy²); a fold's, or all folds' pooled
/// ([`Sums::absorb`]). Also the accumulator of the joint fit's cross-validation
/// ([`crate::diagnose::joint`]).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Sums {
    n: usize,
    rejected: usize,
    xx: f64,
    yy: f64,
}

impl Sums {
    pub(crate) fn add(&mut self, d: Vec2, kept: bool) {
        if kept {
            self.n += 1;
            self.xx += d.x * d.x;
            self.yy += d.y * d.y;
        } else {
            self.rejected += 1;
        }
    }
    fn rms(&self) -> (f64, f64, f64) {
        let n = self.n.max(1) as f64;
        (
            math::sqrt(self.xx / n),
            math::sqrt(self.yy / n),
            math::sqrt((self.xx + self.yy) / n),
        )
    }
    /// Adds a fold's sums to the pooled ones.
    pub(crate) fn absorb(&mut self, fold: &Sums) {
        self.n += fold.n;
        self.rejected += fold.rejected;
        self.xx += fold.xx;
        self.yy += fold.yy;
    }
    /// The cross-validation of these pooled sums and `folds`.
    pub(crate) fn finish(&self, by: HoldOut, folds: Vec<Fold>) -> CrossValidation {
        let (x, y, r) = self.rms();
        CrossValidation {
            by,
            folds,
            n_stars: self.n,
            n_rejected: self.rejected,
            rms_x_px: x,
            rms_y_px: y,
            rms_px: r,
        }
    }
    pub(crate) fn fold(&self, frame: usize, star: Option<usize>) -> Fold {
        let (x, y, r) = self.rms();
        Fold {
            frame,
            star,
            n_stars: self.n,
            n_rejected: self.rejected,
            rms_x_px: x,
            rms_y_px: y,
            rms_px: r,
        }
    }
}

/// A calibration of `frames` from `camera`: robust when `robust` is given. Returns the camera,
/// the attitudes of the frames, and the gate on a residual's length (infinite without the robust
/// options).
fn fit(
    camera: &Camera,
    frames: &[Frame],
    options: &CalibOptions,
    robust: Option<&RobustOptions>,
) -> Result<(Camera, Vec<crate::Quaternion>, f64), Error> {
    match robust {
        None => {
            let r = calibrate(camera, frames, options)?;
            Ok((r.camera, r.attitudes, f64::INFINITY))
        }
        Some(ro) => {
            let r = calibrate_robust(camera, frames, options, ro)?;
            // the attitudes of every input frame (a frame the robust fit dropped: QUEST through
            // the calibrated camera)
            let mut att = initial_attitudes(&r.result.camera, frames)?;
            for (j, &k) in r.frames_used.iter().enumerate() {
                att[k] = r.result.attitudes[j];
            }
            Ok((r.result.camera, att, ro.gate * r.sigma_px))
        }
    }
}

/// The pixel residual `x' - x` of each star of `frame` through `camera` and the attitude `q`
/// (`None` where its catalog direction does not reach the detector).
fn held_out(camera: &Camera, frame: &Frame, q: &crate::Quaternion) -> Vec<Option<Vec2>> {
    let cam = frame.camera(camera);
    let a = q.to_dcm();
    frame
        .stars
        .iter()
        .map(|s| {
            cam.vector_to_pixel(&(a * s.inertial))
                .ok()
                .map(|p| p - s.px)
        })
        .collect()
}

/// Cross-validates the calibration of `camera` on `frames` with `options` (and the robust
/// screen and gate when `robust` is given), holding out frames or stars.
pub fn cross_validate(
    camera: &Camera,
    frames: &[Frame],
    options: &CalibOptions,
    robust: Option<&RobustOptions>,
    by: HoldOut,
) -> Result<CrossValidation, Error> {
    let mut total = Sums::default();
    let mut folds = Vec::new();
    match by {
        HoldOut::Frames => {
            if frames.len() < 2 {
                return Err(Error::InvalidParameter {
                    name: "cross_validate",
                    reason: "holding out frames needs two or more frames (hold out stars instead)",
                });
            }
            for k in 0..frames.len() {
                let train: Vec<Frame> = frames
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != k)
                    .map(|(_, f)| f.clone())
                    .collect();
                let (cam, _, gate) = fit(camera, &train, options, robust)?;
                // the held-out frame's attitude from its own stars, the camera held
                let test = core::slice::from_ref(&frames[k]);
                let (_, att, _) = fit(&cam, test, &CalibOptions::attitude_only(), robust)?;
                let mut s = Sums::default();
                for d in held_out(&cam, &frames[k], &att[0]) {
                    // a star the camera cannot image at all is a gross wrong identification
                    match d {
                        Some(d) => s.add(d, d.norm() <= gate),
                        None => s.add(Vec2::zeros(), false),
                    }
                }
                total.absorb(&s);
                folds.push(s.fold(k, None));
            }
        }
        HoldOut::Stars => {
            for k in 0..frames.len() {
                for i in 0..frames[k].stars.len() {
                    let mut train = frames.to_vec();
                    let held = train[k].stars.remove(i);
                    if train[k].stars.len() < 2 {
                        return Err(Error::TooFewStars {
                            needed: 3,
                            got: frames[k].stars.len(),
                        });
                    }
                    let (cam, att, gate) = fit(camera, &train, options, robust)?;
                    let one = Frame {
                        stars: vec![held],
                        temp_c: frames[k].temp_c,
                    };
                    let mut s = Sums::default();
                    match held_out(&cam, &one, &att[k]).first().copied().flatten() {
                        Some(d) => s.add(d, d.norm() <= gate),
                        None => s.add(Vec2::zeros(), false),
                    }
                    total.absorb(&s);
                    folds.push(s.fold(k, Some(i)));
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
    use crate::sim::{random_frame, Rng, SimOptions};
    use crate::{Model, Param};

    fn frames(truth: &Camera, n: usize, stars: usize, noise: f64, seed: u64) -> Vec<Frame> {
        let cat = Catalog::bundled().unwrap();
        let mut rng = Rng::new(seed);
        let opts = SimOptions {
            noise_px: noise,
            max_stars: Some(stars),
            ..SimOptions::default()
        };
        (0..n)
            .map(|_| {
                let (_, st) = random_frame(truth, &cat, &opts, stars, &mut rng).unwrap();
                crate::sim::to_frame(&st, true)
            })
            .collect()
    }

    #[test]
    fn held_out_residuals_are_at_the_noise_for_the_right_model_and_above_it_for_a_wrong_one() {
        let truth = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3)
            .with(Param::K1, 3e-8)
            .with(Param::K2, -1e-13);
        let fr = frames(&truth, 6, 25, 0.05, 3);
        let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
        let all = CalibOptions::all_free(&nominal);
        let ro = RobustOptions::default();
        let cv = cross_validate(&nominal, &fr, &all, Some(&ro), HoldOut::Frames).unwrap();
        assert_eq!(cv.folds.len(), 6);
        assert_eq!(cv.n_rejected, 0);
        // held-out residuals per axis: the noise, a little more for the parameter and
        // attitude uncertainty (3 of the ~50 coordinates of a frame go to its attitude)
        assert!(cv.rms_x_px > 0.045 && cv.rms_x_px < 0.065, "{cv:?}");
        assert!((cv.rms_px - math::sqrt(cv.rms_x_px.powi(2) + cv.rms_y_px.powi(2))).abs() < 1e-12);
        // without the radial terms the held-out stars are far off
        let pinhole = all.fix(Param::K1).fix(Param::K2).fix(Param::K3);
        let bad = cross_validate(&nominal, &fr, &pinhole, Some(&ro), HoldOut::Frames).unwrap();
        assert!(
            bad.rms_px > 2.0 * cv.rms_px,
            "{} vs {}",
            bad.rms_px,
            cv.rms_px
        );
        // one frame: leave one star out
        let one = &fr[..1];
        let cs = cross_validate(&nominal, one, &all, None, HoldOut::Stars).unwrap();
        assert_eq!(cs.folds.len(), fr[0].stars.len());
        assert!(cs.folds.iter().all(|f| f.star.is_some() && f.n_stars == 1));
        assert!(cs.rms_px > 0.05 && cs.rms_px < 0.5, "{cs:?}");
        assert!(matches!(
            cross_validate(&nominal, one, &all, None, HoldOut::Frames),
            Err(Error::InvalidParameter { .. })
        ));
    }
}
