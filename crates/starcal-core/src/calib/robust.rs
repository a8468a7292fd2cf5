//! Calibration that survives wrong identifications (misidentified stars are common on orbit).
//!
//! 1. **Screening.** Each frame's stars are voted on by interstar-angle consistency through the
//!    nominal camera ([`crate::attitude::screen_pairs`]): a wrong star disagrees with the catalog
//!    on its angles to every correct one.
//! 2. **Gating.** The camera is calibrated on the remaining stars, every star's pixel residual is
//!    recomputed (those left out too, so a good star wrongly screened by a poor nominal camera
//!    comes back), the noise is estimated robustly per axis from the stars in use, `σ̂_x` = the
//!    median of `|r_x|` over 0.6745 (that of a Gaussian; robust to half the stars wrong),
//!    likewise `σ̂_y`, and a star is rejected when `(r_x/σ_x)² + (r_y/σ_y)² > g²`
//!    ([`RobustOptions::gate`], default 8). The fit is repeated until the set of rejected stars
//!    no longer changes.
//!
//!    Real centroid errors are neither Gaussian nor isotropic (interlaced read-out, elongated
//!    images, faint stars): per axis, at 8 sigma, the gate rejects no good star of Gaussian noise
//!    in 10⁵, 0.07 % of Student-t noise with 5 degrees of freedom and 0.5 % with 3, where an
//!    isotropic `5 σ` gate rejected 0.7 % and 2.3 % (simulated, 10⁵ stars); a wrong
//!    identification, a star's catalog neighbour at least several pixels away, lies far beyond
//!    it at any real noise.
//!
//! A frame left with fewer than [`RobustOptions::min_stars`] accepted stars is dropped whole
//! (its stars are all reported rejected).

use super::{calibrate, CalibOptions, CalibResult, Frame};
use crate::{attitude, math, Camera, Error, Vec2};
use alloc::vec;
use alloc::vec::Vec;

/// Options of [`calibrate_robust`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustOptions {
    /// Rejection threshold on the residual in units of the robust per-axis noise.
    pub gate: f64,
    /// Most calibrate-and-gate rounds.
    pub max_rounds: usize,
    /// Fewest accepted stars a frame must keep.
    pub min_stars: usize,
    /// Smallest noise estimate used for the gate, pixels (noise-free data).
    pub sigma_floor_px: f64,
}

impl Default for RobustOptions {
    fn default() -> Self {
        Self {
            gate: 8.0,
            max_rounds: 10,
            min_stars: 3,
            sigma_floor_px: 1e-4,
        }
    }
}

/// Result of [`calibrate_robust`].
#[derive(Debug, Clone, PartialEq)]
pub struct RobustResult {
    /// The calibration on the accepted stars of the frames used.
    pub result: CalibResult,
    /// Indices (into the input) of the frames used; `result.attitudes` follows this order.
    pub frames_used: Vec<usize>,
    /// Per input frame, per star: rejected.
    pub rejected: Vec<Vec<bool>>,
    /// Robust noise estimate of the accepted stars, pixels (RMS of the two axes').
    pub sigma_px: f64,
    /// The same per axis, pixels.
    pub sigma_xy_px: Vec2,
    /// 2-D residual RMS of the accepted stars, pixels.
    pub rms_accepted_px: f64,
    /// 2-D residual RMS of every star of the frames used that the camera can image, the
    /// rejected ones included, pixels.
    pub rms_all_px: f64,
    /// Rounds performed.
    pub rounds: usize,
}

impl RobustResult {
    /// The accepted stars of the frames used (the input of `result`).
    pub fn accepted_frames(&self, frames: &[Frame]) -> Vec<Frame> {
        subset(frames, &self.frames_used, &self.rejected)
    }

    /// Number of rejected stars.
    pub fn n_rejected(&self) -> usize {
        self.rejected.iter().flatten().filter(|&&r| r).count()
    }
}

/// The median of `|z|` for a standard normal `z`.
const MEDIAN_ABS_GAUSS: f64 = 0.674_489_750_196;

/// One star's pixel residual `x' - x` (`None` when its catalog direction does not reach the
/// detector).
struct StarResidual {
    frame: usize,
    star: usize,
    r: Option<Vec2>,
}

fn star_residuals(
    camera: &Camera,
    frames: &[Frame],
    attitudes: &[crate::Quaternion],
) -> Vec<StarResidual> {
    let mut out = Vec::new();
    for (f, (fr, q)) in frames.iter().zip(attitudes).enumerate() {
        let cam = fr.camera(camera);
        let a = q.to_dcm();
        for (i, s) in fr.stars.iter().enumerate() {
            let r = cam
                .vector_to_pixel(&(a * s.inertial))
                .ok()
                .map(|p| p - s.px);
            out.push(StarResidual {
                frame: f,
                star: i,
                r,
            });
        }
    }
    out
}

fn subset(frames: &[Frame], used: &[usize], rejected: &[Vec<bool>]) -> Vec<Frame> {
    used.iter()
        .map(|&k| Frame {
            stars: frames[k]
                .stars
                .iter()
                .zip(&rejected[k])
                .filter(|(_, &r)| !r)
                .map(|(s, _)| *s)
                .collect(),
            temp_c: frames[k].temp_c,
        })
        .collect()
}

/// Calibrates like [`calibrate`] while screening and gating wrong identifications.
pub fn calibrate_robust(
    camera: &Camera,
    frames: &[Frame],
    options: &CalibOptions,
    robust: &RobustOptions,
) -> Result<RobustResult, Error> {
    check(robust)?;
    // 1. screening through the nominal camera
    let mut rejected: Vec<Vec<bool>> = Vec::with_capacity(frames.len());
    for fr in frames {
        let cam = fr.camera(camera);
        let body: Vec<_> = fr
            .stars
            .iter()
            .map(|s| cam.pixel_to_vector(&s.px))
            .collect::<Result<_, _>>()?;
        let inertial: Vec<_> = fr.stars.iter().map(|s| s.inertial).collect();
        let mut out = vec![false; fr.stars.len()];
        attitude::screen_pairs(&body, &inertial, &mut out)?;
        rejected.push(out);
    }
    gate_rounds(camera, frames, options, robust, rejected)
}

/// [`calibrate_robust`] with its first step's flags given: `screened[k][i]` as
/// [`attitude::screen_pairs`] flags star `i` of frame `k` through `camera` at the frame's
/// temperature (for a caller that has screened the frames already, as `diagnose` does for its
/// gross wrong identifications); the same result from the same flags.
///
/// Errors: flags not of the frames' shape, and those of [`calibrate_robust`].
pub fn calibrate_robust_screened(
    camera: &Camera,
    frames: &[Frame],
    options: &CalibOptions,
    robust: &RobustOptions,
    screened: Vec<Vec<bool>>,
) -> Result<RobustResult, Error> {
    check(robust)?;
    if screened.len() != frames.len() {
        return Err(Error::LengthMismatch {
            expected: frames.len(),
            got: screened.len(),
        });
    }
    for (f, s) in frames.iter().zip(&screened) {
        if s.len() != f.stars.len() {
            return Err(Error::LengthMismatch {
                expected: f.stars.len(),
                got: s.len(),
            });
        }
    }
    gate_rounds(camera, frames, options, robust, screened)
}

fn check(robust: &RobustOptions) -> Result<(), Error> {
    if robust.gate > 0.0 && robust.sigma_floor_px > 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidParameter {
            name: "gate",
            reason: "the gate and the noise floor must be positive",
        })
    }
}

/// 2. The calibrate-and-gate rounds of [`calibrate_robust`] from the screen's flags.
fn gate_rounds(
    camera: &Camera,
    frames: &[Frame],
    options: &CalibOptions,
    robust: &RobustOptions,
    mut rejected: Vec<Vec<bool>>,
) -> Result<RobustResult, Error> {
    let usable = |rej: &[Vec<bool>]| -> Vec<usize> {
        (0..frames.len())
            .filter(|&k| rej[k].iter().filter(|&&r| !r).count() >= robust.min_stars.max(2))
            .collect()
    };
    let mut rounds = 0;
    loop {
        rounds += 1;
        let used = usable(&rejected);
        if used.is_empty() {
            // the most stars any frame has left
            let got = rejected
                .iter()
                .map(|r| r.iter().filter(|&&x| !x).count())
                .max()
                .unwrap_or(0);
            return Err(Error::TooFewStars {
                needed: robust.min_stars.max(2),
                got,
            });
        }
        let fit = calibrate(camera, &subset(frames, &used, &rejected), options)?;
        // residuals of every star of the used frames under this fit; a star whose catalog
        // direction the camera cannot image (a gross wrong identification) has none and stays
        // rejected
        let all: Vec<Frame> = used.iter().map(|&k| frames[k].clone()).collect();
        let res = star_residuals(&fit.camera, &all, &fit.attitudes);
        let in_fit = |r: &StarResidual| !rejected[used[r.frame]][r.star];
        let scale = |pick: fn(&Vec2) -> f64| {
            let mut a: Vec<f64> = res
                .iter()
                .filter(|r| in_fit(r))
                .filter_map(|r| r.r.as_ref().map(pick))
                .collect();
            a.sort_by(f64::total_cmp);
            let q = a.get(a.len() / 2).copied().unwrap_or(0.0);
            (q / MEDIAN_ABS_GAUSS).max(robust.sigma_floor_px)
        };
        let sig = Vec2::new(scale(|r| r.x.abs()), scale(|r| r.y.abs()));
        let g2 = robust.gate * robust.gate;
        let mut next: Vec<Vec<bool>> = frames.iter().map(|f| vec![true; f.stars.len()]).collect();
        for r in &res {
            let Some(d) = r.r else { continue };
            let z2 = (d.x / sig.x) * (d.x / sig.x) + (d.y / sig.y) * (d.y / sig.y);
            next[used[r.frame]][r.star] = !(z2 <= g2);
        }
        // frames not used stay as they were (all or mostly rejected)
        for k in 0..frames.len() {
            if !used.contains(&k) {
                next[k].clone_from(&rejected[k]);
            }
        }
        let stable = next == rejected;
        rejected = next;
        if stable || rounds >= robust.max_rounds {
            let used = usable(&rejected);
            let result = if stable && used.len() == all.len() {
                fit
            } else {
                calibrate(camera, &subset(frames, &used, &rejected), options)?
            };
            // frames dropped: report all their stars
            for k in 0..frames.len() {
                if !used.contains(&k) {
                    rejected[k].iter_mut().for_each(|r| *r = true);
                }
            }
            // the 2-D RMS over the accepted stars and over every star the camera can image
            let used_frames: Vec<Frame> = used.iter().map(|&k| frames[k].clone()).collect();
            let (mut acc, mut n_acc, mut every, mut n_every) = (0.0, 0usize, 0.0, 0usize);
            for r in star_residuals(&result.camera, &used_frames, &result.attitudes) {
                if let Some(d) = r.r {
                    every += d.dot(&d);
                    n_every += 1;
                    if !rejected[used[r.frame]][r.star] {
                        acc += d.dot(&d);
                        n_acc += 1;
                    }
                }
            }
            return Ok(RobustResult {
                result,
                frames_used: used,
                rejected,
                sigma_px: math::sqrt(0.5 * (sig.x * sig.x + sig.y * sig.y)),
                sigma_xy_px: sig,
                rounds,
                rms_accepted_px: math::sqrt(acc / n_acc.max(1) as f64),
                rms_all_px: math::sqrt(every / n_every.max(1) as f64),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::Catalog;
    use crate::sim::{random_frame, Rng, SimOptions};
    use crate::{Model, Param, Vec3};

    /// Frames with 10 % of the stars given a neighbour's catalog direction (0.2-0.6 deg away).
    fn frames(seed: u64, wrong: f64) -> (Vec<Frame>, Vec<Vec<bool>>) {
        let truth =
            Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3).with(Param::K1, 3e-8);
        let cat = Catalog::bundled().unwrap();
        let mut rng = Rng::new(seed);
        let opts = SimOptions {
            noise_px: 0.05,
            max_stars: Some(30),
            ..SimOptions::default()
        };
        let mut out = Vec::new();
        let mut bad = Vec::new();
        for _ in 0..10 {
            let (_, st) = random_frame(&truth, &cat, &opts, 20, &mut rng).unwrap();
            let mut f = crate::sim::to_frame(&st, true);
            let mut b = vec![false; f.stars.len()];
            for (s, bb) in f.stars.iter_mut().zip(b.iter_mut()) {
                if rng.uniform() < wrong {
                    let v = s.inertial;
                    let e1 = v.cross(&Vec3::z()).normalize();
                    let e2 = v.cross(&e1);
                    let d = math::deg2rad(rng.uniform_in(0.2, 0.6));
                    let a = rng.uniform_in(0.0, core::f64::consts::TAU);
                    s.inertial = (v * math::cos(d)
                        + (e1 * math::cos(a) + e2 * math::sin(a)) * math::sin(d))
                    .normalize();
                    *bb = true;
                }
            }
            out.push(f);
            bad.push(b);
        }
        (out, bad)
    }

    #[test]
    fn the_screen_given_gives_the_result_of_the_screen_computed() {
        let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
        let opts = CalibOptions::all_free(&nominal);
        let (dirty, _) = frames(11, 0.1);
        let robust = RobustOptions::default();
        let flags: Vec<Vec<bool>> = dirty
            .iter()
            .map(|f| {
                let cam = f.camera(&nominal);
                let body: Vec<Vec3> = f
                    .stars
                    .iter()
                    .map(|s| cam.pixel_to_vector(&s.px).unwrap())
                    .collect();
                let inertial: Vec<Vec3> = f.stars.iter().map(|s| s.inertial).collect();
                let mut out = vec![false; body.len()];
                attitude::screen_pairs(&body, &inertial, &mut out).unwrap();
                out
            })
            .collect();
        assert!(
            flags.iter().flatten().any(|&f| f),
            "the screen flags some star"
        );
        let computed = calibrate_robust(&nominal, &dirty, &opts, &robust).unwrap();
        let given =
            calibrate_robust_screened(&nominal, &dirty, &opts, &robust, flags.clone()).unwrap();
        assert_eq!(computed, given);
        // flags of another shape are an error, not a guess
        let mut short = flags.clone();
        short[3].pop();
        assert!(matches!(
            calibrate_robust_screened(&nominal, &dirty, &opts, &robust, short),
            Err(Error::LengthMismatch { .. })
        ));
        assert!(matches!(
            calibrate_robust_screened(&nominal, &dirty[1..], &opts, &robust, flags),
            Err(Error::LengthMismatch { .. })
        ));
    }

    #[test]
    fn ten_percent_wrong_stars_are_found_and_the_accuracy_is_that_of_clean_data() {
        let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
        let opts = CalibOptions::all_free(&nominal);
        let (dirty, bad) = frames(7, 0.1);
        let n_bad: usize = bad.iter().flatten().filter(|&&b| b).count();
        assert!(n_bad > 15, "{n_bad}");
        let r = calibrate_robust(&nominal, &dirty, &opts, &RobustOptions::default()).unwrap();
        assert_eq!(r.rejected, bad, "rejected stars are the wrong ones");
        // the same frames without the wrong stars
        let clean: Vec<Frame> = dirty
            .iter()
            .zip(&bad)
            .map(|(f, b)| Frame {
                stars: f
                    .stars
                    .iter()
                    .zip(b)
                    .filter(|(_, &x)| !x)
                    .map(|(s, _)| *s)
                    .collect(),
                temp_c: None,
            })
            .collect();
        let c = calibrate(&nominal, &clean, &opts).unwrap();
        for p in [Param::F, Param::X0, Param::Y0, Param::K1] {
            assert_eq!(r.result.camera.get(p), c.camera.get(p), "{p:?}");
        }
        assert!((r.sigma_px - 0.05).abs() < 0.01, "{}", r.sigma_px);
        // the plain fit is ruined by them
        let plain = calibrate(&nominal, &dirty, &opts).unwrap();
        let err = |cam: &Camera| (cam.get(Param::F) - 2886.5).abs();
        assert!(err(&plain.camera) > 5.0 * err(&r.result.camera) + 0.5);
    }

    #[test]
    fn heavy_tailed_anisotropic_noise_loses_no_good_star() {
        // Student-t noise with 5 degrees of freedom, twice as wide along x as along y, on 450
        // stars and no wrong identification: the gate keeps them all
        let truth =
            Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3).with(Param::K1, 3e-8);
        let cat = Catalog::bundled().unwrap();
        let mut rng = Rng::new(17);
        let opts = SimOptions {
            noise_px: 0.0,
            max_stars: Some(30),
            ..SimOptions::default()
        };
        let t5 = |rng: &mut Rng| {
            let z = rng.normal();
            let c: f64 = (0..5).map(|_| rng.normal().powi(2)).sum();
            z / (c / 5.0).sqrt()
        };
        let mut frames = Vec::new();
        for _ in 0..15 {
            let (_, st) = random_frame(&truth, &cat, &opts, 20, &mut rng).unwrap();
            let mut f = crate::sim::to_frame(&st, true);
            for s in &mut f.stars {
                s.px.x += 0.1 * t5(&mut rng);
                s.px.y += 0.05 * t5(&mut rng);
            }
            frames.push(f);
        }
        let n: usize = frames.iter().map(|f| f.stars.len()).sum();
        assert!(n >= 400, "{n}");
        let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
        let r = calibrate_robust(
            &nominal,
            &frames,
            &CalibOptions::all_free(&nominal),
            &RobustOptions::default(),
        )
        .unwrap();
        assert!(r.n_rejected() <= 1, "{} of {n} rejected", r.n_rejected());
        // the per-axis scale sees the anisotropy
        assert!(
            r.sigma_xy_px.x > 1.6 * r.sigma_xy_px.y,
            "{:?}",
            r.sigma_xy_px
        );
    }

    #[test]
    fn clean_data_lose_no_star() {
        let nominal = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
        let (clean, _) = frames(9, 0.0);
        let r = calibrate_robust(
            &nominal,
            &clean,
            &CalibOptions::all_free(&nominal),
            &RobustOptions::default(),
        )
        .unwrap();
        assert_eq!(r.n_rejected(), 0);
        assert_eq!(r.frames_used.len(), clean.len());
    }
}
