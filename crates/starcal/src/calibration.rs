//! The calibration of a dataset (`starcal calibrate`, Python's `calibrate`): the batch
//! least-squares fit of seed 001 (eq. 2-18, [`calib`]) with the screen of wrong
//! identifications ([`calib::calibrate_robust`]), the cross-validation
//! ([`calib::cross_validate`]), the joint fit of chosen effects of the diagnosis's library
//! ([`starcal_core::diagnose::joint`]): [`calibrate_dataset`], the one flow both front ends
//! call (the CLI on an OBS.csv with its CAMERA.toml through [`calibrate_files`], Python on
//! columns), and the report of a calibration of files as JSON and text tables.

use crate::files::{in_file, in_obs, load};
use crate::json::{effect_params, label_json, params_map, EffectParamsJson, MetricsJson};
use serde::Serialize;
use serde_json::Value;
use starcal_core::calib::{self, CalibOptions, Formulation, Metrics, Solver};
use starcal_core::diagnose::joint::{self, JointFit};
use starcal_core::diagnose::{Dataset, Effect, Site};
use starcal_core::io::{self, Observations};
use starcal_core::{math, Camera, Error, Model, Param, ARCSEC_PER_RAD};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// What a calibration of files is asked to do (the options of `starcal calibrate`).
#[derive(Debug, Clone, Default)]
pub struct Settings {
    /// The distortion model, overriding the camera file's.
    pub model: Option<Model>,
    /// The attitude parameterisation.
    pub formulation: Formulation,
    /// The least-squares method.
    pub solver: Solver,
    /// Parameters held at their camera-file values.
    pub fix: Vec<Param>,
    /// Parameters estimated beyond the model's default set.
    pub free: Vec<Param>,
    /// Every star used as given: no screen of wrong identifications.
    pub no_robust: bool,
    /// The cross-validation's hold-out, if asked for.
    pub hold_out: Option<calib::HoldOut>,
    /// Effects of the diagnosis's library fitted together with the camera.
    pub effects: Vec<Effect>,
}

impl Settings {
    /// The options of the fit of `camera`: every parameter of its model free, then `free`
    /// and `fix` applied ([`crate::options::free_and_fix`]).
    pub fn calib_options(&self, camera: &Camera) -> Result<CalibOptions, String> {
        let mut opts = CalibOptions::all_free(camera);
        opts.formulation = self.formulation;
        opts.solver = self.solver;
        crate::options::free_and_fix(&mut opts, camera, &self.free, &self.fix)?;
        Ok(opts)
    }
}

/// Why [`calibrate_dataset`] failed: each front end names its own option or input.
#[derive(Debug)]
#[non_exhaustive]
pub enum Failure {
    /// `fix`/`free` do not fit the camera's model ([`Settings::calib_options`]).
    Options(String),
    /// The data: the screen, the fit or the cross-validation (a star's error numbered as the
    /// input's frames and stars).
    Data(Error),
    /// The joint fit of the effects (an effect that does not apply to these data is an
    /// [`Error::InvalidParameter`]).
    Effects(Error),
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Failure::Options(m) => f.write_str(m),
            Failure::Data(e) | Failure::Effects(e) => write!(f, "{e}"),
        }
    }
}

/// A calibration of a dataset: the one flow of `starcal calibrate` and Python's `calibrate`.
#[derive(Debug, Clone)]
pub struct Calibrated {
    /// The options of the fit.
    pub options: CalibOptions,
    /// The calibration of the accepted stars of the frames used, with its before/after
    /// metrics.
    pub report: calib::Report,
    /// Indices of the input frames calibrated (every frame without the screen);
    /// `report.result.attitudes` follows this order.
    pub frames_used: Vec<usize>,
    /// Per input frame, per star: left out as a wrong identification (none without the
    /// screen; every star of a frame not used).
    pub rejected: Vec<Vec<bool>>,
    /// With the screen: the 2-D RMS over the accepted stars and over all stars, pixels.
    pub rms_accepted_all: Option<(f64, f64)>,
    /// What the fit may hide ([`calib::fit_warnings`]).
    pub warnings: Vec<String>,
    /// The cross-validation, if asked for (folds numbered as the input's frames and stars).
    pub cross: Option<calib::CrossValidation>,
    /// The joint fit with the chosen effects (on the accepted stars) and its cross-validation.
    pub joint: Option<(JointFit, Option<calib::CrossValidation>)>,
}

impl Calibrated {
    /// Stars calibrated in each frame used.
    pub fn n_stars(&self) -> Vec<usize> {
        self.frames_used
            .iter()
            .map(|&k| self.rejected[k].iter().filter(|&&r| !r).count())
            .collect()
    }
}

/// Calibrates `nominal` on the stars of `data` as [`Settings`] asks (the model of `nominal`:
/// [`Settings::model`] is applied by [`calibrate_files`]): the screen of wrong identifications
/// ([`calib::calibrate_robust`], unless `no_robust`), the batch fit of seed 001 on the
/// accepted stars and its before/after metrics ([`calib::report_from`]), the warnings judged
/// against the centroid noise `noise_px` (the camera file's, if known), the cross-validation
/// ([`calib::cross_validate`]) and the joint fit of the chosen effects
/// ([`starcal_core::diagnose::joint::fit`], with the dispersion's noise `noise_px` or the
/// fit's estimate, and the observing `site` of the effects that need one).
pub fn calibrate_dataset(
    nominal: &Camera,
    data: &Dataset,
    s: &Settings,
    noise_px: Option<f64>,
    site: Option<Site>,
) -> Result<Calibrated, Failure> {
    let opts = s.calib_options(nominal).map_err(Failure::Options)?;
    let frames = data.calib_frames();
    let (report, frames_used, rejected, rms_accepted_all) = if s.no_robust {
        let report = calib::calibrate_report(nominal, &frames, &opts).map_err(Failure::Data)?;
        let rejected = frames.iter().map(|f| vec![false; f.stars.len()]).collect();
        (report, (0..frames.len()).collect(), rejected, None)
    } else {
        // wrong identifications screened and gated; the robust fit is the calibration of the
        // accepted stars: reported, not redone
        let rob =
            calib::calibrate_robust(nominal, &frames, &opts, &calib::RobustOptions::default())
                .map_err(Failure::Data)?;
        let accepted = rob.accepted_frames(&frames);
        let rms = (rob.rms_accepted_px, rob.rms_all_px);
        let report = calib::report_from(nominal, &accepted, rob.result)
            .map_err(|e| Failure::Data(star_in_input(e, &rob.frames_used, &rob.rejected)))?;
        (report, rob.frames_used, rob.rejected, Some(rms))
    };
    let warnings = calib::fit_warnings(&report.result, &report.after, noise_px);
    let cross = s
        .hold_out
        .map(|by| {
            let robust = (!s.no_robust).then(calib::RobustOptions::default);
            calib::cross_validate(nominal, &frames, &opts, robust.as_ref(), by)
        })
        .transpose()
        .map_err(Failure::Data)?;
    // the camera fitted with the chosen effects of the diagnosis's library
    let joint = if s.effects.is_empty() {
        None
    } else {
        let free = opts.free_params(nominal);
        let sigma0 = noise_px.unwrap_or((report.result.noise_px_estimate()).max(1e-3));
        let data = data.without(&rejected);
        let jf = joint::fit(nominal, &data, free.clone(), sigma0, site, &s.effects)
            .map_err(Failure::Effects)?;
        let jcv = s
            .hold_out
            .map(|by| joint::cross_validate(nominal, &data, free, sigma0, site, &s.effects, by))
            .transpose()
            .map_err(Failure::Effects)?;
        Some((jf, jcv))
    };
    Ok(Calibrated {
        options: opts,
        report,
        frames_used,
        rejected,
        rms_accepted_all,
        warnings,
        cross,
        joint,
    })
}

/// An error of one star of the accepted frames ([`calib::RobustResult::accepted_frames`]) with
/// the star numbered as the input's frames and stars.
fn star_in_input(e: Error, used: &[usize], rejected: &[Vec<bool>]) -> Error {
    if let Error::Star { frame, star, what } = e {
        let input = used.get(frame).and_then(|&k| {
            let j = rejected[k]
                .iter()
                .enumerate()
                .filter(|(_, &r)| !r)
                .nth(star)?
                .0;
            Some((k, j))
        });
        if let Some((frame, star)) = input {
            return Error::Star { frame, star, what };
        }
    }
    e
}

/// A calibration of files: the calibration of the accepted stars, the cross-validation and
/// the joint fit with the chosen effects, with the observations they were made on.
pub struct FileCalibration {
    /// The observations as read (every star; the cross-validation's folds).
    pub all: Observations,
    /// The observations calibrated: without the stars left out as wrong identifications.
    pub obs: Observations,
    /// The nominal camera (the camera file's, with `--model` applied).
    pub nominal: Camera,
    /// The calibration.
    pub cal: Calibrated,
    /// Rows left out as wrong identifications.
    pub rejected: Vec<io::ObsRow>,
}

/// Calibrates the camera of `camera` on the stars of `obs` ([`Settings`],
/// [`calibrate_dataset`]); errors name the file, line and field (an effect that does not
/// apply names `--effects`).
pub fn calibrate_files(obs: &Path, camera: &Path, s: &Settings) -> Result<FileCalibration, Error> {
    let (o, cf) = load(obs, camera, s.model)?;
    if !s.effects.is_empty() && cf.effects.as_ref().is_some_and(|e| !e.is_empty()) {
        return Err(Error::input(
            camera.display().to_string(),
            0,
            "effects",
            String::from(
                "the camera already carries effects: fit --effects from a camera file without [effects] tables",
            ),
        ));
    }
    let site = cf.site_deg.map(|(lat, lon)| Site {
        lat: math::deg2rad(lat),
        lon: math::deg2rad(lon),
    });
    let cal =
        calibrate_dataset(&cf.camera, &o.dataset(), s, cf.noise_px, site).map_err(|f| match f {
            Failure::Options(m) => crate::options::arg_err("--free", m),
            Failure::Data(e) => in_obs(obs, &o, e),
            Failure::Effects(e) => effect_err(obs, e),
        })?;
    let mut rejected = Vec::new();
    for (k, flags) in cal.rejected.iter().enumerate() {
        for (i, &r) in flags.iter().enumerate() {
            if r {
                rejected.push(o.rows[o.frame_rows[k][i]].clone());
            }
        }
    }
    Ok(FileCalibration {
        obs: o.without(&cal.rejected),
        all: o,
        nominal: cf.camera,
        cal,
        rejected,
    })
}

impl FileCalibration {
    /// The camera file `text` (as read) with the fitted values written in, and the fitted
    /// effects as `[effects.NAME]` tables (`--write-camera`).
    pub fn camera_toml(&self, text: &str) -> String {
        let cam = self
            .cal
            .joint
            .as_ref()
            .map_or(self.cal.report.result.camera, |(j, _)| j.camera);
        let mut text = io::update_camera_text(text, &cam, &[]);
        if let Some((j, _)) = &self.cal.joint {
            for e in &j.not_carried {
                let _ = writeln!(
                    text,
                    "# not carried: {} (not a correction of new frames)",
                    e.name()
                );
            }
            if !j.carried.is_empty() {
                text.push_str(&io::effects_to_toml(&j.carried, &joint_sigmas(j)));
            }
        }
        text
    }

    /// The `--json` object of `starcal calibrate`.
    pub fn to_json(&self) -> CalibrateJson<'_> {
        let (o, r, c) = (&self.obs, &self.cal.report.result, &self.cal);
        let sigma = Param::ALL
            .into_iter()
            .filter(|p| r.camera.has_param(*p))
            .map(|p| (p.name(), r.sigma_of(p).unwrap_or(0.0)))
            .collect();
        let n = r.free.len();
        let names: Vec<&'static str> = r.free.iter().map(|p| p.name()).collect();
        let frames = o
            .frame_labels
            .iter()
            .enumerate()
            .map(|(i, label)| {
                let q = r.attitudes[i];
                let (y, p, rr) = q.to_ypr();
                let s = r.attitude_sigma_arcsec[i];
                FrameJson {
                    attitude_sigma_arcsec: [s.x, s.y, s.z],
                    frame: label_json(label),
                    n_stars: o.frame_rows[i].len(),
                    pitch_deg: math::rad2deg(p),
                    quaternion: q.to_array(),
                    roll_deg: math::rad2deg(rr),
                    yaw_deg: math::rad2deg(y),
                }
            })
            .collect();
        CalibrateJson {
            converged: r.converged,
            correlation: CorrelationJson {
                matrix: (0..n).map(|i| &r.correlation[i * n..(i + 1) * n]).collect(),
                names: names.clone(),
            },
            cross_validation: c.cross.as_ref().map(|cv| cross_json(cv, &self.all)),
            dof: r.dof,
            effects: c
                .joint
                .as_ref()
                .map(|(j, jcv)| joint_json(j, jcv.as_ref(), &self.obs)),
            formulation: c.options.formulation.name(),
            frames,
            free: names,
            iterations: r.iterations,
            metrics: BeforeAfter {
                after: (&c.report.after).into(),
                before: (&c.report.before).into(),
            },
            model: r.camera.model.name(),
            n_rejected: self.rejected.len(),
            n_stars: c.report.after.n_stars,
            noise_px_estimate: r.noise_px_estimate(),
            nominal: params_map(&self.nominal),
            params: params_map(&r.camera),
            quaternion_convention: "scalar-first q_body_from_inertial",
            rejected: self
                .rejected
                .iter()
                .map(|row| RejectedJson {
                    frame: label_json(&row.frame),
                    line: row.line,
                    star: row.star.as_deref(),
                })
                .collect(),
            rms_px_all_stars: c.rms_accepted_all.map(|r| r.1),
            sigma,
            sigma0_arcsec: r.sigma0 * ARCSEC_PER_RAD,
            sigma0_eq18_arcsec: r.sigma0_eq18 * ARCSEC_PER_RAD,
            solver: c.options.solver.name(),
            warnings: &c.warnings,
        }
    }

    /// The text tables of `starcal calibrate`.
    pub fn to_text(&self) -> String {
        let mut t = self.report_text();
        if let Some(cv) = &self.cal.cross {
            t.push_str(&cross_text(cv, &self.all));
        }
        if let Some((j, jcv)) = &self.cal.joint {
            t.push_str(&joint_text(j));
            if let Some(cv) = jcv {
                t.push_str(&cross_text(cv, &self.obs).replacen(
                    "cross-validation",
                    "cross-validation of the camera with the effects (refitted in each fold)",
                    1,
                ));
            }
        }
        t
    }
}

/// JSON object of a cross-validation (`frame`: the input's frame label; `star`: the star's
/// `star` column or its line, for leave-one-star-out).
pub fn cross_json<'a>(cv: &calib::CrossValidation, o: &'a Observations) -> CrossJson<'a> {
    CrossJson {
        by: cv.by.name(),
        folds: cv
            .folds
            .iter()
            .map(|f| FoldJson {
                frame: label_json(&o.frame_labels[f.frame]),
                held_out_star: f.star.map(|i| {
                    let row = &o.rows[o.frame_rows[f.frame][i]];
                    HeldOutJson {
                        line: row.line,
                        star: row.star.as_deref(),
                    }
                }),
                held_out: HeldOutRmsJson {
                    n_rejected: f.n_rejected,
                    n_stars: f.n_stars,
                    rms_px: f.rms_px,
                    rms_x_px: f.rms_x_px,
                    rms_y_px: f.rms_y_px,
                },
            })
            .collect(),
        held_out: HeldOutRmsJson {
            n_rejected: cv.n_rejected,
            n_stars: cv.n_stars,
            rms_px: cv.rms_px,
            rms_x_px: cv.rms_x_px,
            rms_y_px: cv.rms_y_px,
        },
    }
}

/// An error of the joint fit: an effect that does not apply names the option.
fn effect_err(obs: &Path, e: Error) -> Error {
    match e {
        Error::InvalidParameter { name, reason } => Error::input(
            "(command line)",
            0,
            "--effects",
            format!("{name}: {reason} ({})", obs.display()),
        ),
        other => in_file(obs, other),
    }
}

fn joint_sigmas(j: &JointFit) -> Vec<(Effect, Vec<(String, f64)>)> {
    j.params
        .iter()
        .map(|(e, ps)| (*e, ps.iter().map(|p| (p.name.clone(), p.sigma)).collect()))
        .collect()
}

/// JSON of a joint fit (`calibrate --effects`).
pub fn joint_json<'a>(
    j: &'a JointFit,
    cv: Option<&calib::CrossValidation>,
    o: &'a Observations,
) -> JointJson<'a> {
    JointJson {
        camera: params_map(&j.camera),
        cross_validation: cv.map(|cv| cross_json(cv, o)),
        dispersion: j.dispersion,
        names: j.effects.iter().map(|e| e.name()).collect(),
        not_carried: j.not_carried.iter().map(|e| e.name()).collect(),
        params: effect_params(&j.params),
        rms_px: j.rms_px,
        rms_px_without: j.rms_trusted_px,
    }
}

/// Text of a joint fit (`calibrate --effects`).
pub fn joint_text(j: &JointFit) -> String {
    let mut t = String::new();
    let names: Vec<&str> = j.effects.iter().map(|e| e.name()).collect();
    let _ = writeln!(
        t,
        "\nwith the effects {} fitted together with the camera: residual RMS per axis {:.4} px (camera alone {:.4} px), chi2/nu {:.3}",
        names.join(" + "),
        j.rms_px,
        j.rms_trusted_px,
        j.dispersion
    );
    for (e, ps) in &j.params {
        let vals: Vec<String> = ps
            .iter()
            .map(|p| format!("{} = {:.4e} +- {:.2e}", p.name, p.value, p.sigma))
            .collect();
        let _ = writeln!(t, "  {}: {}", e.name(), vals.join(", "));
    }
    let _ = writeln!(
        t,
        "  camera: {}",
        Param::ALL
            .into_iter()
            .filter(|p| j.camera.has_param(*p))
            .map(|p| format!("{} = {:.6e}", p.name(), j.camera.get(p)))
            .collect::<Vec<_>>()
            .join(", ")
    );
    t
}

/// The text table of a cross-validation.
pub fn cross_text(cv: &calib::CrossValidation, o: &Observations) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "\ncross-validation, leave one {} out: held-out RMS {:.4} px (x {:.4}, y {:.4}) over {} stars{}",
        if cv.by == calib::HoldOut::Frames { "frame" } else { "star" },
        cv.rms_px,
        cv.rms_x_px,
        cv.rms_y_px,
        cv.n_stars,
        if cv.n_rejected > 0 {
            format!(", {} held-out stars rejected as wrong identifications", cv.n_rejected)
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        t,
        "{:<12} {:<14} {:>6} {:>9} {:>10} {:>10} {:>10}",
        "frame", "held out", "stars", "rejected", "rms px", "rms x", "rms y"
    );
    for f in &cv.folds {
        let held = f.star.map_or_else(
            || String::from("frame"),
            |i| {
                let row = &o.rows[o.frame_rows[f.frame][i]];
                row.star
                    .clone()
                    .unwrap_or_else(|| format!("line {}", row.line))
            },
        );
        let _ = writeln!(
            t,
            "{:<12} {:<14} {:>6} {:>9} {:>10.4} {:>10.4} {:>10.4}",
            o.frame_labels[f.frame],
            held,
            f.n_stars,
            f.n_rejected,
            f.rms_px,
            f.rms_x_px,
            f.rms_y_px
        );
    }
    t
}

impl FileCalibration {
    /// The calibration's tables.
    fn report_text(&self) -> String {
        let (o, r, c) = (&self.obs, &self.cal.report.result, &self.cal);
        let mut t = String::new();
        let _ = writeln!(
            t,
            "starcal calibrate: {} frame(s), {} stars, model {}, {:?} / {:?}",
            o.frame_labels.len(),
            c.report.after.n_stars,
            r.camera.model.name(),
            c.options.formulation,
            c.options.solver
        );
        let _ = writeln!(
            t,
            "{} after {} iterations; unit-weight error (eq. 18) {:.4}\"; centroid noise estimate {:.4} px\n",
            if r.converged { "converged" } else { "NOT converged" },
            r.iterations,
            r.sigma0_eq18 * ARCSEC_PER_RAD,
            r.noise_px_estimate()
        );
        for w in &c.warnings {
            let _ = writeln!(t, "warning: {w}");
        }
        if !c.warnings.is_empty() {
            let _ = writeln!(t);
        }
        if !self.rejected.is_empty() {
            let list: Vec<String> = self
                .rejected
                .iter()
                .map(|r| {
                    format!(
                        "frame {} star {} (line {})",
                        r.frame,
                        r.star.as_deref().unwrap_or("-"),
                        r.line
                    )
                })
                .collect();
            let _ = writeln!(
                t,
                "left out as wrong identifications ({} of {} stars): {}",
                list.len(),
                list.len() + c.report.after.n_stars,
                list.join(", ")
            );
            if let Some((acc, all)) = c.rms_accepted_all {
                let _ = writeln!(
                    t,
                    "residual RMS {acc:.4} px over the accepted stars, {all:.4} px over all the stars the camera images"
                );
            }
            let _ = writeln!(t);
        }
        let _ = writeln!(
            t,
            "{:<10} {:>16} {:>18} {:>12}",
            "parameter", "nominal", "calibrated", "1-sigma"
        );
        for p in Param::ALL {
            if !r.camera.has_param(p) {
                continue;
            }
            let s = r
                .sigma_of(p)
                .map_or_else(|| "fixed".to_string(), |s| format!("{s:.4e}"));
            let _ = writeln!(
                t,
                "{:<10} {:>16.6e} {:>18.9e} {:>12}",
                p.name(),
                self.nominal.get(p),
                r.camera.get(p),
                s
            );
        }
        let _ = writeln!(t, "\n{:<36} {:>12} {:>12}", "metric", "before", "after");
        type Pick = fn(&Metrics) -> f64;
        let rows: [(&str, Pick); 7] = [
            ("interstar RMS over pairs (\")", |m| m.delta_r_arcsec),
            ("interstar eq. 19, i<j (\")", |m| m.delta_r_eq19_arcsec),
            ("pixel residual RMS (px)", |m| m.rms_px),
            ("mean |dx| (px)", |m| m.mean_abs_x_px),
            ("mean |dy| (px)", |m| m.mean_abs_y_px),
            ("max |dx| (px)", |m| m.max_abs_x_px),
            ("max |dy| (px)", |m| m.max_abs_y_px),
        ];
        for (name, f) in rows {
            let _ = writeln!(
                t,
                "{:<36} {:>12.4} {:>12.4}",
                name,
                f(&c.report.before),
                f(&c.report.after)
            );
        }
        let _ = writeln!(t, "\n{:<9} {:>7}  quaternion q_body_from_inertial (scalar first)          sigma x y z (\")", "frame", "stars");
        for (i, label) in o.frame_labels.iter().enumerate() {
            let q = r.attitudes[i];
            let s = r.attitude_sigma_arcsec[i];
            let _ = writeln!(
                t,
                "{:<9} {:>7}  {:>12.9} {:>12.9} {:>12.9} {:>12.9}   {:.2} {:.2} {:.2}",
                label,
                o.frame_rows[i].len(),
                q.w,
                q.x,
                q.y,
                q.z,
                s.x,
                s.y,
                s.z
            );
        }
        if r.free.len() > 1 {
            let n = r.free.len();
            let _ = write!(t, "\ncorrelation\n{:<8}", "");
            for p in &r.free {
                let _ = write!(t, "{:>8}", p.name());
            }
            let _ = writeln!(t);
            for i in 0..n {
                let _ = write!(t, "{:<8}", r.free[i].name());
                for j in 0..n {
                    let _ = write!(t, "{:>8.3}", r.correlation[i * n + j]);
                }
                let _ = writeln!(t);
            }
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_star_of_the_accepted_frames_is_numbered_as_the_input() {
        // frame 0 dropped; frame 1's star 0 rejected: its accepted star 1 is input star 2
        let rejected = vec![vec![true, true], vec![true, false, false]];
        let e = star_in_input(
            Error::Star {
                frame: 0,
                star: 1,
                what: "x",
            },
            &[1],
            &rejected,
        );
        assert!(matches!(
            e,
            Error::Star {
                frame: 1,
                star: 2,
                ..
            }
        ));
        // out of range, or another error: as it was
        let e = star_in_input(
            Error::Star {
                frame: 3,
                star: 0,
                what: "x",
            },
            &[1],
            &rejected,
        );
        assert!(matches!(e, Error::Star { frame: 3, .. }));
        assert!(matches!(
            star_in_input(Error::BehindCamera, &[1], &rejected),
            Error::BehindCamera
        ));
    }
}

/// The `--json` object of `starcal calibrate` (the CLI's contract; fields in the printed order,
/// alphabetical like every JSON object starcal prints).
#[derive(Debug, Serialize)]
pub struct CalibrateJson<'a> {
    /// Whether the stopping rule was met.
    pub converged: bool,
    /// Correlation of the estimated parameters.
    pub correlation: CorrelationJson<'a>,
    /// The cross-validation, with `--cross-validate`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cross_validation: Option<CrossJson<'a>>,
    /// Degrees of freedom of the fit.
    pub dof: usize,
    /// The joint fit, with `--effects`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub effects: Option<JointJson<'a>>,
    /// Attitude parameterisation.
    pub formulation: &'static str,
    /// Each calibrated frame's attitude.
    pub frames: Vec<FrameJson>,
    /// The estimated parameters.
    pub free: Vec<&'static str>,
    /// Iterations performed.
    pub iterations: usize,
    /// Metrics of the nominal and the calibrated camera.
    pub metrics: BeforeAfter,
    /// Distortion model.
    pub model: &'static str,
    /// Stars left out as wrong identifications.
    pub n_rejected: usize,
    /// Stars calibrated.
    pub n_stars: usize,
    /// Centroid noise estimated from the residuals, pixels.
    pub noise_px_estimate: f64,
    /// The nominal camera's parameters.
    pub nominal: BTreeMap<&'static str, f64>,
    /// The calibrated camera's parameters.
    pub params: BTreeMap<&'static str, f64>,
    /// The quaternions' convention.
    pub quaternion_convention: &'static str,
    /// Each star left out as a wrong identification.
    pub rejected: Vec<RejectedJson<'a>>,
    /// With the screen: the 2-D residual RMS over all stars the camera images, pixels.
    pub rms_px_all_stars: Option<f64>,
    /// 1-sigma of each parameter (0 for those held).
    pub sigma: BTreeMap<&'static str, f64>,
    /// Unit-weight error, arc-seconds.
    pub sigma0_arcsec: f64,
    /// Unit-weight error of seed 001 eq. 18, arc-seconds.
    pub sigma0_eq18_arcsec: f64,
    /// Least-squares method.
    pub solver: &'static str,
    /// What the fit may hide.
    pub warnings: &'a [String],
}

/// A correlation matrix with the names of its rows.
#[derive(Debug, Serialize)]
pub struct CorrelationJson<'a> {
    /// Rows.
    pub matrix: Vec<&'a [f64]>,
    /// Parameter of each row and column.
    pub names: Vec<&'static str>,
}

/// Metrics before and after a calibration.
#[derive(Debug, Serialize)]
pub struct BeforeAfter {
    /// Of the calibrated camera.
    pub after: MetricsJson,
    /// Of the nominal camera.
    pub before: MetricsJson,
}

/// One frame's attitude.
#[derive(Debug, Serialize)]
pub struct FrameJson {
    /// 1-sigma about the body x, y, z axes, arc-seconds.
    pub attitude_sigma_arcsec: [f64; 3],
    /// The frame's label (a number when it is an integer).
    pub frame: Value,
    /// Stars used.
    pub n_stars: usize,
    /// Pitch, degrees.
    pub pitch_deg: f64,
    /// Scalar-first `q_body_from_inertial`.
    pub quaternion: [f64; 4],
    /// Roll, degrees.
    pub roll_deg: f64,
    /// Yaw, degrees.
    pub yaw_deg: f64,
}

/// A star left out as a wrong identification.
#[derive(Debug, Serialize)]
pub struct RejectedJson<'a> {
    /// Its frame's label.
    pub frame: Value,
    /// Its line in OBS.csv.
    pub line: usize,
    /// Its `star` column, if given.
    pub star: Option<&'a str>,
}

/// A cross-validation.
#[derive(Debug, Serialize)]
pub struct CrossJson<'a> {
    /// `frames` or `stars`.
    pub by: &'static str,
    /// Each fold.
    pub folds: Vec<FoldJson<'a>>,
    /// Pooled over the folds.
    #[serde(flatten)]
    pub held_out: HeldOutRmsJson,
}

/// What a cross-validation, or one fold, holds out, and its residuals.
#[derive(Debug, Serialize)]
pub struct HeldOutRmsJson {
    /// Held-out stars rejected as wrong identifications.
    pub n_rejected: usize,
    /// Held-out stars.
    pub n_stars: usize,
    /// Held-out 2-D RMS, pixels.
    pub rms_px: f64,
    /// Held-out RMS of x, pixels.
    pub rms_x_px: f64,
    /// Held-out RMS of y, pixels.
    pub rms_y_px: f64,
}

/// One fold of a cross-validation.
#[derive(Debug, Serialize)]
pub struct FoldJson<'a> {
    /// The held-out frame's label.
    pub frame: Value,
    /// The held-out star (leave-one-star-out).
    pub held_out_star: Option<HeldOutJson<'a>>,
    /// This fold's.
    #[serde(flatten)]
    pub held_out: HeldOutRmsJson,
}

/// The star a fold holds out.
#[derive(Debug, Serialize)]
pub struct HeldOutJson<'a> {
    /// Its line in OBS.csv.
    pub line: usize,
    /// Its `star` column, if given.
    pub star: Option<&'a str>,
}

/// A joint fit of the camera with effects.
#[derive(Debug, Serialize)]
pub struct JointJson<'a> {
    /// The camera fitted with the effects.
    pub camera: BTreeMap<&'static str, f64>,
    /// The cross-validation refitting the effects in each fold.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cross_validation: Option<CrossJson<'a>>,
    /// chi2 / nu.
    pub dispersion: f64,
    /// The effects fitted.
    pub names: Vec<&'static str>,
    /// The effects not carried to new frames.
    pub not_carried: Vec<&'static str>,
    /// Each effect's parameters.
    pub params: Vec<EffectParamsJson<'a>>,
    /// Residual RMS per axis, pixels.
    pub rms_px: f64,
    /// The same of the camera alone, pixels.
    pub rms_px_without: f64,
}
