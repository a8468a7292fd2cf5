//! Sim-to-real gap diagnosis (first part): is there a gap at all?
//!
//! The analyst trusts a simulation: a camera model with its free parameters and a centroid noise
//! `σ`. [`measure_gap`] calibrates that model on the real frames, then simulates the *same* frames
//! (same stars, the calibrated attitudes and camera, Gaussian noise `σ`) and calibrates those the
//! same way. If the trusted simulation explains the real data, the real residuals follow the
//! simulated ones:
//!
//! ```text
//! χ²_real = Σ |Δx_i|² / σ²  ~  χ²(ν),   ν = 2n - u   (n stars, u unknowns)
//! ```
//!
//! The gap is significant when the χ² survival probability `p = Q(ν/2, χ²_real/2)` falls below
//! [`GapOptions::alpha`]; the simulated replicas check the pipeline itself (their `χ²/ν` must be
//! near 1) and give an empirical p-value that needs no distributional assumption.
//!
//! Later parts of the diagnosis (where the gap lies, which effect causes it, how far it shrinks)
//! build on this.

pub mod effects;
pub mod engine;
pub mod findings;
pub mod inject;
pub mod select;
pub mod stats;

pub use effects::{Effect, Site};
pub use select::{diagnose, DiagnoseOptions, Diagnosis};

use crate::calib::{self, CalibOptions, CalibResult, Frame, Residual, StarObs};
use crate::sim::Rng;
use crate::{Camera, Error, Param, Vec2, Vec3};
use alloc::string::String;
use alloc::vec::Vec;

/// One observed star with what is known about it.
#[derive(Debug, Clone, PartialEq)]
pub struct Star {
    /// Observed pixel.
    pub px: Vec2,
    /// Catalog unit vector (inertial).
    pub inertial: Vec3,
    /// Magnitude, if known.
    pub mag: Option<f64>,
    /// Label for reports (the star column or the file line).
    pub label: String,
}

/// One frame of observations.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DataFrame {
    /// Frame label.
    pub label: String,
    /// Its stars.
    pub stars: Vec<Star>,
    /// Sensor temperature, °C, if known.
    pub temp_c: Option<f64>,
    /// Time, seconds, if known (seconds since J2000.0 UT1 when a [`Site`] is given).
    pub time_s: Option<f64>,
}

/// The observations a diagnosis works on.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Dataset {
    /// Frames.
    pub frames: Vec<DataFrame>,
}

impl Dataset {
    /// Total number of stars.
    pub fn n_stars(&self) -> usize {
        self.frames.iter().map(|f| f.stars.len()).sum()
    }

    /// The frames as calibration input.
    pub fn calib_frames(&self) -> Vec<Frame> {
        self.frames
            .iter()
            .map(|f| Frame {
                stars: f
                    .stars
                    .iter()
                    .map(|s| StarObs {
                        px: s.px,
                        inertial: s.inertial,
                    })
                    .collect(),
                temp_c: f.temp_c,
            })
            .collect()
    }

    /// The constants of the effect library for this dataset and trusted model.
    pub fn context(
        &self,
        nominal: &Camera,
        free: &[Param],
        site: Option<Site>,
    ) -> effects::Context {
        let temps: Vec<f64> = self.frames.iter().filter_map(|f| f.temp_c).collect();
        let mags: Vec<f64> = self
            .frames
            .iter()
            .flat_map(|f| f.stars.iter().filter_map(|s| s.mag))
            .collect();
        let mean = |v: &[f64]| {
            if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let spread = |v: &[f64]| {
            if v.is_empty() {
                0.0
            } else {
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                    - v.iter().copied().fold(f64::INFINITY, f64::min)
            }
        };
        effects::Context {
            x0: nominal.get(Param::X0),
            y0: nominal.get(Param::Y0),
            f: nominal.get(Param::F),
            width: nominal.width,
            height: nominal.height,
            t_mean: mean(&temps),
            t_spread: spread(&temps),
            n_temp: temps.len(),
            m_mean: mean(&mags),
            m_spread: spread(&mags),
            n_mag: mags.len(),
            t0: self.frames.iter().find_map(|f| f.time_s).unwrap_or(0.0),
            radial_power: effects::next_radial_power(nominal, free),
            // the angle model's a3 is its scale
            static_f: !free.contains(&Param::F) && !free.contains(&Param::A3),
            static_pp: !(free.contains(&Param::X0) && free.contains(&Param::Y0)),
            static_k1: nominal.has_param(Param::K1) && !free.contains(&Param::K1),
            site,
        }
    }
}

/// Options of [`measure_gap`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapOptions {
    /// Centroid noise the trusted simulation assumes, pixels (1-sigma per axis).
    pub noise_px: f64,
    /// Simulated replicas of the real frames.
    pub n_sim: usize,
    /// Seed of the replicas' noise.
    pub seed: u64,
    /// Significance level of the χ² test.
    pub alpha: f64,
}

impl Default for GapOptions {
    fn default() -> Self {
        Self {
            noise_px: 0.05,
            n_sim: 20,
            seed: 1,
            alpha: 1e-3,
        }
    }
}

/// Result of [`measure_gap`].
#[derive(Debug, Clone, PartialEq)]
pub struct GapResult {
    /// χ² of the real residuals in units of the assumed noise.
    pub chi2_real: f64,
    /// Degrees of freedom `2n - u`.
    pub dof: usize,
    /// `χ²_real / ν`.
    pub chi2_dof_real: f64,
    /// Mean `χ² / ν` of the simulated replicas.
    pub chi2_dof_sim: f64,
    /// Standard deviation of the replicas' `χ² / ν`.
    pub chi2_dof_sim_std: f64,
    /// `P(χ²(ν) >= χ²_real)`.
    pub p_value: f64,
    /// Empirical p-value from the replicas, `(1 + #{sim >= real}) / (n_sim + 1)`.
    pub p_value_sim: f64,
    /// `p_value < alpha`.
    pub significant: bool,
    /// The calibration of the trusted model on the real frames.
    pub calibration: CalibResult,
    /// Its pixel residuals.
    pub residuals: Vec<Residual>,
}

fn chi2(res: &[Residual], sigma: f64) -> f64 {
    res.iter().map(|r| r.delta.dot(&r.delta)).sum::<f64>() / (sigma * sigma)
}

/// Measures the gap between real `frames` and the trusted simulation (`nominal` camera with
/// `calib_options`, noise `options.noise_px`).
pub fn measure_gap(
    nominal: &Camera,
    frames: &[Frame],
    calib_options: &CalibOptions,
    options: &GapOptions,
) -> Result<GapResult, Error> {
    if !(options.noise_px > 0.0 && options.noise_px.is_finite()) {
        return Err(Error::InvalidParameter {
            name: "noise_px",
            reason: "the trusted centroid noise must be positive",
        });
    }
    let real = calib::calibrate(nominal, frames, calib_options)?;
    let residuals = calib::residuals(&real.camera, frames, &real.attitudes, None)?;
    let chi2_real = chi2(&residuals, options.noise_px);
    let dof = real.dof.max(1);
    // replicas: the same stars through the calibrated camera and attitudes, fresh noise
    let mut sims = Vec::with_capacity(options.n_sim);
    for k in 0..options.n_sim {
        let mut rng = Rng::for_trial(options.seed, k as u64);
        let mut sim_frames = Vec::with_capacity(frames.len());
        for (fr, q) in frames.iter().zip(&real.attitudes) {
            let cam = fr.camera(&real.camera);
            let a = q.to_dcm();
            let mut stars = Vec::with_capacity(fr.stars.len());
            for s in &fr.stars {
                let px = cam.vector_to_pixel(&(a * s.inertial))?;
                let noise = Vec2::new(rng.normal(), rng.normal()) * options.noise_px;
                stars.push(StarObs {
                    px: px + noise,
                    inertial: s.inertial,
                });
            }
            sim_frames.push(Frame {
                stars,
                temp_c: fr.temp_c,
            });
        }
        let fit = calib::calibrate(nominal, &sim_frames, calib_options)?;
        let res = calib::residuals(&fit.camera, &sim_frames, &fit.attitudes, None)?;
        sims.push(chi2(&res, options.noise_px) / fit.dof.max(1) as f64);
    }
    let n = sims.len().max(1) as f64;
    let mean = sims.iter().sum::<f64>() / n;
    let var = sims.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0).max(1.0);
    let chi2_dof_real = chi2_real / dof as f64;
    let exceed = sims.iter().filter(|&&x| x >= chi2_dof_real).count();
    let p_value = stats::chi2_sf(chi2_real, dof as f64);
    Ok(GapResult {
        chi2_real,
        dof,
        chi2_dof_real,
        chi2_dof_sim: mean,
        chi2_dof_sim_std: crate::math::sqrt(var),
        p_value,
        p_value_sim: (1 + exceed) as f64 / (sims.len() + 1) as f64,
        significant: p_value < options.alpha,
        calibration: real,
        residuals,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::Catalog;
    use crate::sim::{random_frame, to_frame, SimOptions};
    use crate::{Model, Param};

    fn frames(truth: &Camera, n_frames: usize, noise: f64, seed: u64) -> Vec<Frame> {
        let cat = Catalog::bundled().unwrap();
        let mut rng = Rng::new(seed);
        let opts = SimOptions {
            mag_limit: 7.0,
            noise_px: noise,
            max_stars: Some(40),
            ..SimOptions::default()
        };
        (0..n_frames)
            .map(|_| {
                to_frame(
                    &random_frame(truth, &cat, &opts, 40, &mut rng).unwrap().1,
                    true,
                )
            })
            .collect()
    }

    fn radial(k1: f64) -> Camera {
        Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3).with(Param::K1, k1)
    }

    #[test]
    fn no_gap_when_the_simulation_is_right() {
        let fr = frames(&radial(3e-8), 20, 0.05, 7);
        let nominal = radial(0.0);
        let g = measure_gap(
            &nominal,
            &fr,
            &CalibOptions::all_free(&nominal),
            &GapOptions::default(),
        )
        .unwrap();
        assert!(
            !g.significant,
            "chi2/dof {} p {}",
            g.chi2_dof_real, g.p_value
        );
        assert!((g.chi2_dof_real - 1.0).abs() < 0.1, "{}", g.chi2_dof_real);
        assert!((g.chi2_dof_sim - 1.0).abs() < 0.05, "{}", g.chi2_dof_sim);
        assert!(g.p_value_sim > 0.01);
    }

    #[test]
    fn unmodelled_distortion_is_a_significant_gap() {
        // truth with thin-prism and decentering terms the trusted radial model does not have;
        // (a weaker decentering alone is absorbed by the principal point, see the gap's chi2)
        let truth = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Brown)
            .with(Param::K1, 3e-8)
            .with(Param::P1, 4e-7)
            .with(Param::S2, -3e-7);
        let fr = frames(&truth, 20, 0.05, 8);
        let nominal = radial(0.0);
        let g = measure_gap(
            &nominal,
            &fr,
            &CalibOptions::all_free(&nominal),
            &GapOptions::default(),
        )
        .unwrap();
        assert!(
            g.significant,
            "chi2/dof {} p {}",
            g.chi2_dof_real, g.p_value
        );
        assert!(g.chi2_dof_real > g.chi2_dof_sim + 5.0 * g.chi2_dof_sim_std);
        assert!(g.p_value < 1e-6 && g.p_value_sim <= 1.0 / 21.0 + 1e-12);
        // the trusted noise too small is a gap as well
        let fr = frames(&radial(3e-8), 10, 0.08, 9);
        let g = measure_gap(
            &nominal,
            &fr,
            &CalibOptions::all_free(&nominal),
            &GapOptions::default(),
        )
        .unwrap();
        assert!(
            g.significant && g.chi2_dof_real > 2.0,
            "{}",
            g.chi2_dof_real
        );
    }
}
