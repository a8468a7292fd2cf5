//! Sim-to-real gap diagnosis: is there a gap between the real frames and the simulation the
//! analyst trusts, where does it lie, which unmodelled effect causes it, and how far does it
//! shrink on held-out frames once that effect is modelled ([`diagnose()`] is the entry point;
//! [`select`] has the method: the gap test with seeded replicas, the selection, the held-out
//! shrink; [`outcome`] what it is asked and what it finds; [`engine`] the least squares, [`effects`] the library, [`findings`] the breakdown,
//! [`inject`] the blind-suite simulator).

pub mod carried;
pub mod effects;
pub mod engine;
pub mod findings;
pub mod inject;
pub mod joint;
pub mod outcome;
pub mod select;
pub mod stats;

pub use effects::{Effect, Site};
pub use findings::{Finding, FindingKind};
pub use select::{DiagnoseOptions, Diagnosis};

use crate::calib::{Frame, StarObs};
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

    /// The dataset without the stars flagged in `drop` (per frame, per star; a frame or star
    /// beyond `drop` is kept), and without the frames left with no star; each frame keeps its
    /// label, temperature and time.
    #[must_use]
    pub fn without(&self, drop: &[Vec<bool>]) -> Dataset {
        let dropped =
            |k: usize, j: usize| drop.get(k).and_then(|d| d.get(j)).copied() == Some(true);
        Dataset {
            frames: self
                .frames
                .iter()
                .enumerate()
                .filter_map(|(k, f)| {
                    let stars: Vec<Star> = f
                        .stars
                        .iter()
                        .enumerate()
                        .filter(|(j, _)| !dropped(k, *j))
                        .map(|(_, s)| s.clone())
                        .collect();
                    (!stars.is_empty()).then(|| DataFrame {
                        label: f.label.clone(),
                        stars,
                        temp_c: f.temp_c,
                        time_s: f.time_s,
                    })
                })
                .collect(),
        }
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
        let times: Vec<f64> = self.frames.iter().filter_map(|f| f.time_s).collect();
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
            time_mean: mean(&times),
            time_spread: spread(&times),
            n_time: times.len(),
            n_frames: self.frames.len(),
            aspect: if nominal.square_pixels {
                1.0
            } else {
                nominal.fx() / nominal.fy()
            },
            radial_power: effects::next_radial_power(nominal, free),
            // the angle model's a3 is its scale
            static_f: !free.contains(&Param::F) && !free.contains(&Param::A3),
            static_pp: !(free.contains(&Param::X0) && free.contains(&Param::Y0)),
            static_k1: nominal.has_param(Param::K1) && !free.contains(&Param::K1),
            site,
        }
    }
}

/// The gap test of [`diagnose`] (trusted model against seeded replicas of the same frames).
/// Diagnoses the gap between `data` and the trusted simulation (`nominal` camera, `options`).
///
/// Gross wrong identifications ([`select::gross_misidentifications`]) are left out first and listed in
/// [`Diagnosis::excluded`]; the residual arrays keep the input's layout (NaN for those stars).
pub fn diagnose(
    nominal: &Camera,
    data: &Dataset,
    options: &DiagnoseOptions,
) -> Result<Diagnosis, Error> {
    nominal.validate()?;
    let (gross, screened) = select::gross_and_screened(nominal, data, options.threads)?;
    if !gross.iter().flatten().any(|&g| g) {
        // the frames as they are: their screen serves the trusted model's calibration
        return select::diagnose_screened(nominal, data, options, Vec::new(), screened.as_deref());
    }
    let mut kept = Dataset::default();
    let mut excluded = Vec::new();
    let mut index = Vec::new();
    // where each kept frame came from
    let mut src: Vec<usize> = Vec::new();
    for (k, (fr, g)) in data.frames.iter().zip(&gross).enumerate() {
        let mut f = fr.clone();
        f.stars = fr
            .stars
            .iter()
            .zip(g)
            .filter(|(_, &x)| !x)
            .map(|(s, _)| s.clone())
            .collect();
        for (i, (s, _)) in fr.stars.iter().zip(g).enumerate().filter(|(_, (_, &x))| x) {
            excluded.push(alloc::format!("{}/{}", fr.label, s.label));
            index.push((k, i));
        }
        if !f.stars.is_empty() {
            kept.frames.push(f);
            src.push(k);
        }
    }
    let mut d = select::diagnose_screened(nominal, &kept, options, excluded, None)?;
    // residuals back in the input's layout
    let expand = |res: &[Vec<Vec2>]| -> Vec<Vec<Vec2>> {
        let nan = Vec2::new(f64::NAN, f64::NAN);
        let mut out: Vec<Vec<Vec2>> = data
            .frames
            .iter()
            .map(|f| alloc::vec![nan; f.stars.len()])
            .collect();
        for (j, &k) in src.iter().enumerate() {
            let mut it = res[j].iter();
            for (i, g) in gross[k].iter().enumerate() {
                if !g {
                    if let Some(r) = it.next() {
                        out[k][i] = *r;
                    }
                }
            }
        }
        out
    };
    d.trusted_residuals = expand(&d.trusted_residuals);
    d.final_residuals = expand(&d.final_residuals);
    d.excluded_index = index;
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::CalibOptions;
    use crate::catalog::Catalog;
    use crate::sim::{random_frame, Rng, SimOptions};
    use crate::Model;

    fn frames(truth: &Camera, n_frames: usize, noise: f64, seed: u64) -> Dataset {
        let cat = Catalog::bundled().unwrap();
        let mut rng = Rng::new(seed);
        let opts = SimOptions {
            mag_limit: 7.0,
            noise_px: noise,
            max_stars: Some(40),
            ..SimOptions::default()
        };
        Dataset {
            frames: (0..n_frames)
                .map(|k| DataFrame {
                    label: alloc::format!("{k}"),
                    stars: random_frame(truth, &cat, &opts, 40, &mut rng)
                        .unwrap()
                        .1
                        .iter()
                        .map(|s| Star {
                            px: s.observed_px,
                            inertial: s.inertial,
                            mag: Some(s.mag),
                            label: alloc::format!("{}", s.hip),
                        })
                        .collect(),
                    ..DataFrame::default()
                })
                .collect(),
        }
    }

    fn radial(k1: f64) -> Camera {
        Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3).with(Param::K1, k1)
    }

    /// The gap of `data` against the trusted radial model (all free, noise 0.05 px) at the
    /// omnibus level 1e-3, with 20 replicas.
    fn gap(data: &Dataset) -> select::Gap {
        let nominal = radial(0.0);
        let o = CalibOptions::all_free(&nominal);
        let free = Param::ALL
            .into_iter()
            .filter(|p| o.free[p.index()] && nominal.has_param(*p) && *p != Param::Fy)
            .collect();
        let mut opts = DiagnoseOptions::new(0.05, free);
        opts.alpha = 1e-3;
        opts.threads = 1;
        diagnose(&nominal, data, &opts).unwrap().gap
    }

    #[test]
    fn no_gap_when_the_simulation_is_right() {
        let g = gap(&frames(&radial(3e-8), 20, 0.05, 7));
        assert!(
            !g.omnibus_significant,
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
        let g = gap(&frames(&truth, 20, 0.05, 8));
        assert!(
            g.omnibus_significant,
            "chi2/dof {} p {}",
            g.chi2_dof_real, g.p_value
        );
        assert!(g.chi2_dof_real > g.chi2_dof_sim + 5.0 * g.chi2_dof_sim_std);
        assert!(g.p_value < 1e-6 && g.p_value_sim <= 1.0 / 21.0 + 1e-12);
        // the trusted noise too small is a gap as well
        let g = gap(&frames(&radial(3e-8), 10, 0.08, 9));
        assert!(
            g.omnibus_significant && g.chi2_dof_real > 2.0,
            "{}",
            g.chi2_dof_real
        );
    }
}
