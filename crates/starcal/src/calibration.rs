//! The calibration of files (`starcal calibrate`): the batch least-squares fit of seed 001
//! (eq. 2-18, [`calib`]) on an OBS.csv with its CAMERA.toml, with the screen of wrong
//! identifications ([`calib::calibrate_robust`]), the cross-validation
//! ([`calib::cross_validate`]), the joint fit of chosen effects of the diagnosis's library
//! ([`starcal_core::diagnose::joint`]), and the report of it all as JSON and text tables.

use crate::files::{in_file, in_obs, load};
use crate::json::{label_json, metrics_json, params_json};
use serde_json::{json, Map, Value};
use starcal_core::calib::{self, CalibOptions, CalibResult, Formulation, Frame, Metrics, Solver};
use starcal_core::diagnose::joint::JointFit;
use starcal_core::diagnose::Effect;
use starcal_core::io::{self, Observations};
use starcal_core::{math, Camera, Error, Model, Param, Quaternion, ARCSEC_PER_RAD};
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

/// A calibration of files: the report of the accepted stars, the cross-validation and the
/// joint fit with the chosen effects.
pub struct FileCalibration {
    /// The observations as read (every star; the cross-validation's folds).
    pub all: Observations,
    /// The observations calibrated: without the stars left out as wrong identifications.
    pub obs: Observations,
    /// The calibration and its before/after metrics.
    pub report: CalibReport,
    /// The cross-validation, if asked for.
    pub cross: Option<calib::CrossValidation>,
    /// The joint fit with the chosen effects and its cross-validation.
    pub joint: Option<(JointFit, Option<calib::CrossValidation>)>,
}

/// Calibrates the camera of `camera` on the stars of `obs` ([`Settings`]); errors name the
/// file, line and field (an effect that does not apply names `--effects`).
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
    let all_frames = o.frames();
    let o_all = o.clone();
    let mut opts = CalibOptions::all_free(&cf.camera);
    opts.formulation = s.formulation;
    opts.solver = s.solver;
    crate::options::free_and_fix(&mut opts, &cf.camera, &s.free, &s.fix)
        .map_err(|m| crate::options::arg_err("--free", m))?;
    // wrong identifications: screened and gated, reported by frame, star and line
    let mut rms_all = None;
    let (o, rejected, result) = if s.no_robust {
        (o, Vec::new(), None)
    } else {
        let rob = calib::calibrate_robust(
            &cf.camera,
            &o.frames(),
            &opts,
            &calib::RobustOptions::default(),
        )
        .map_err(|e| in_file(obs, e))?;
        let mut rejected = Vec::new();
        for (k, flags) in rob.rejected.iter().enumerate() {
            for (i, &r) in flags.iter().enumerate() {
                if r {
                    rejected.push(o.rows[o.frame_rows[k][i]].clone());
                }
            }
        }
        rms_all = Some((rob.rms_accepted_px, rob.rms_all_px));
        (o.without(&rob.rejected), rejected, Some(rob.result))
    };
    // the robust fit is the calibration of the accepted stars: report it, do not redo it
    let mut rep = match result {
        Some(r) => report_from(&cf.camera, &o, &opts, r),
        None => calibrate_report(&cf.camera, &o, &opts),
    }
    .map_err(|e| in_obs(obs, &o, e))?;
    rep.rejected = rejected;
    rep.rms_accepted_all = rms_all;
    rep.warnings = calib::fit_warnings(&rep.result, &rep.after, cf.noise_px);
    let cross = s
        .hold_out
        .map(|by| {
            let robust = (!s.no_robust).then(calib::RobustOptions::default);
            calib::cross_validate(&cf.camera, &all_frames, &opts, robust.as_ref(), by)
                .map_err(|e| in_file(obs, e))
        })
        .transpose()?;
    // the camera fitted with chosen effects of the diagnosis's library
    let joint = if s.effects.is_empty() {
        None
    } else {
        let free = opts.free_params(&cf.camera);
        let sigma0 = cf
            .noise_px
            .unwrap_or((rep.result.noise_px_estimate()).max(1e-3));
        let site = cf.site_deg.map(|(lat, lon)| starcal_core::diagnose::Site {
            lat: math::deg2rad(lat),
            lon: math::deg2rad(lon),
        });
        let data = o.dataset();
        let jf = starcal_core::diagnose::joint::fit(
            &cf.camera,
            &data,
            free.clone(),
            sigma0,
            site,
            &s.effects,
        )
        .map_err(|e| effect_err(obs, e))?;
        let jcv = s
            .hold_out
            .map(|by| {
                starcal_core::diagnose::joint::cross_validate(
                    &cf.camera, &data, free, sigma0, site, &s.effects, by,
                )
                .map_err(|e| effect_err(obs, e))
            })
            .transpose()?;
        Some((jf, jcv))
    };
    Ok(FileCalibration {
        all: o_all,
        obs: o,
        report: rep,
        cross,
        joint,
    })
}

impl FileCalibration {
    /// The camera file `text` (as read) with the fitted values written in, and the fitted
    /// effects as `[effects.NAME]` tables (`--write-camera`).
    pub fn camera_toml(&self, text: &str) -> String {
        let cam = self
            .joint
            .as_ref()
            .map_or(self.report.result.camera, |(j, _)| j.camera);
        let mut text = io::update_camera_text(text, &cam, &[]);
        if let Some((j, _)) = &self.joint {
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
    pub fn to_json(&self) -> Value {
        let mut v = self.report.to_json(&self.obs);
        if let Some(cv) = &self.cross {
            v["cross_validation"] = cross_json(cv, &self.all);
        }
        if let Some((j, jcv)) = &self.joint {
            v["effects"] = joint_json(j, jcv.as_ref(), &self.obs);
        }
        v
    }

    /// The text tables of `starcal calibrate`.
    pub fn to_text(&self) -> String {
        let mut t = self.report.to_text(&self.obs);
        if let Some(cv) = &self.cross {
            t.push_str(&cross_text(cv, &self.all));
        }
        if let Some((j, jcv)) = &self.joint {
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

/// A calibration with its before/after metrics and the options used.
pub struct CalibReport {
    /// Nominal camera.
    pub nominal: Camera,
    /// Best attitudes with the nominal camera.
    pub before_attitudes: Vec<Quaternion>,
    /// Metrics of the nominal camera.
    pub before: Metrics,
    /// The calibration.
    pub result: CalibResult,
    /// Metrics of the calibrated camera.
    pub after: Metrics,
    /// Options used.
    pub options: CalibOptions,
    /// Rows left out as wrong identifications.
    pub rejected: Vec<io::ObsRow>,
    /// With the robust screen: the 2-D RMS over the accepted stars and over all stars, pixels.
    pub rms_accepted_all: Option<(f64, f64)>,
    /// What the fit may hide ([`calib::fit_warnings`]).
    pub warnings: Vec<String>,
}

/// Calibrates and evaluates before/after ([`calib::calibrate_report`]).
pub fn calibrate_report(
    nominal: &Camera,
    o: &Observations,
    opts: &CalibOptions,
) -> Result<CalibReport, Error> {
    let frames: Vec<Frame> = o.frames();
    Ok(wrap_report(
        nominal,
        opts,
        calib::calibrate_report(nominal, &frames, opts)?,
    ))
}

/// The report of a calibration `result` already made on the frames of `o`
/// ([`calib::report_from`]).
pub fn report_from(
    nominal: &Camera,
    o: &Observations,
    opts: &CalibOptions,
    result: CalibResult,
) -> Result<CalibReport, Error> {
    Ok(wrap_report(
        nominal,
        opts,
        calib::report_from(nominal, &o.frames(), result)?,
    ))
}

fn wrap_report(nominal: &Camera, opts: &CalibOptions, r: calib::Report) -> CalibReport {
    CalibReport {
        nominal: *nominal,
        before_attitudes: r.before_attitudes,
        before: r.before,
        result: r.result,
        after: r.after,
        options: *opts,
        rejected: Vec::new(),
        rms_accepted_all: None,
        warnings: Vec::new(),
    }
}

/// JSON object of a cross-validation (`frame`: the input's frame label; `star`: the star's
/// `star` column or its line, for leave-one-star-out).
pub fn cross_json(cv: &calib::CrossValidation, o: &Observations) -> Value {
    json!({
        "by": cv.by.name(),
        "n_stars": cv.n_stars,
        "n_rejected": cv.n_rejected,
        "rms_x_px": cv.rms_x_px,
        "rms_y_px": cv.rms_y_px,
        "rms_px": cv.rms_px,
        "folds": cv.folds.iter().map(|f| {
            let star = f.star.map(|i| {
                let row = &o.rows[o.frame_rows[f.frame][i]];
                json!({"star": row.star, "line": row.line})
            });
            json!({
                "frame": label_json(&o.frame_labels[f.frame]),
                "held_out_star": star,
                "n_stars": f.n_stars,
                "n_rejected": f.n_rejected,
                "rms_x_px": f.rms_x_px,
                "rms_y_px": f.rms_y_px,
                "rms_px": f.rms_px,
            })
        }).collect::<Vec<_>>(),
    })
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
pub fn joint_json(j: &JointFit, cv: Option<&calib::CrossValidation>, o: &Observations) -> Value {
    let mut v = json!({
        "names": j.effects.iter().map(|e| e.name()).collect::<Vec<_>>(),
        "params": j.params.iter().map(|(e, ps)| json!({
            "effect": e.name(),
            "params": ps.iter().map(|p| json!({"name": p.name, "value": p.value, "sigma": p.sigma})).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
        "camera": params_json(&j.camera),
        "rms_px": j.rms_px,
        "rms_px_without": j.rms_trusted_px,
        "dispersion": j.dispersion,
        "not_carried": j.not_carried.iter().map(|e| e.name()).collect::<Vec<_>>(),
    });
    if let Some(cv) = cv {
        v["cross_validation"] = cross_json(cv, o);
    }
    v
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

impl CalibReport {
    /// The `--json` object of `starcal calibrate`.
    pub fn to_json(&self, o: &Observations) -> Value {
        let r = &self.result;
        let mut sigma = Map::new();
        for p in Param::ALL {
            if r.camera.has_param(p) {
                let s = r
                    .free
                    .iter()
                    .position(|q| *q == p)
                    .map_or(0.0, |i| r.sigma[i]);
                sigma.insert(p.name().into(), json!(s));
            }
        }
        let n = r.free.len();
        let corr: Vec<Vec<f64>> = (0..n)
            .map(|i| r.correlation[i * n..(i + 1) * n].to_vec())
            .collect();
        let frames: Vec<Value> = o
            .frame_labels
            .iter()
            .enumerate()
            .map(|(i, label)| {
                let q = r.attitudes[i];
                let (y, p, rr) = q.to_ypr();
                json!({
                    "frame": label_json(label),
                    "quaternion": q.to_array(),
                    "n_stars": o.frame_rows[i].len(),
                    "yaw_deg": math::rad2deg(y),
                    "pitch_deg": math::rad2deg(p),
                    "roll_deg": math::rad2deg(rr),
                    "attitude_sigma_arcsec": [r.attitude_sigma_arcsec[i].x, r.attitude_sigma_arcsec[i].y, r.attitude_sigma_arcsec[i].z],
                })
            })
            .collect();
        json!({
            "model": r.camera.model.name(),
            "formulation": self.options.formulation.name(),
            "solver": self.options.solver.name(),
            "quaternion_convention": "scalar-first q_body_from_inertial",
            "params": params_json(&r.camera),
            "nominal": params_json(&self.nominal),
            "sigma": sigma,
            "free": r.free.iter().map(|p| p.name()).collect::<Vec<_>>(),
            "correlation": { "names": r.free.iter().map(|p| p.name()).collect::<Vec<_>>(), "matrix": corr },
            "frames": frames,
            "metrics": { "before": metrics_json(&self.before), "after": metrics_json(&self.after) },
            "sigma0_eq18_arcsec": r.sigma0_eq18 * ARCSEC_PER_RAD,
            "sigma0_arcsec": r.sigma0 * ARCSEC_PER_RAD,
            "noise_px_estimate": r.noise_px_estimate(),
            "dof": r.dof,
            "n_stars": self.after.n_stars,
            "iterations": r.iterations,
            "converged": r.converged,
            "rejected": self.rejected.iter().map(|row| json!({
                "frame": label_json(&row.frame), "star": row.star, "line": row.line,
            })).collect::<Vec<_>>(),
            "n_rejected": self.rejected.len(),
            "warnings": self.warnings,
            "rms_px_all_stars": self.rms_accepted_all.map(|r| r.1),
        })
    }

    /// Human-readable tables.
    pub fn to_text(&self, o: &Observations) -> String {
        let r = &self.result;
        let mut t = String::new();
        let _ = writeln!(
            t,
            "starcal calibrate: {} frame(s), {} stars, model {}, {:?} / {:?}",
            o.frame_labels.len(),
            self.after.n_stars,
            r.camera.model.name(),
            self.options.formulation,
            self.options.solver
        );
        let _ = writeln!(
            t,
            "{} after {} iterations; unit-weight error (eq. 18) {:.4}\"; centroid noise estimate {:.4} px\n",
            if r.converged { "converged" } else { "NOT converged" },
            r.iterations,
            r.sigma0_eq18 * ARCSEC_PER_RAD,
            r.noise_px_estimate()
        );
        for w in &self.warnings {
            let _ = writeln!(t, "warning: {w}");
        }
        if !self.warnings.is_empty() {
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
                list.len() + self.after.n_stars,
                list.join(", ")
            );
            if let Some((acc, all)) = self.rms_accepted_all {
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
                .free
                .iter()
                .position(|q| *q == p)
                .map_or_else(|| "fixed".to_string(), |i| format!("{:.4e}", r.sigma[i]));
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
                f(&self.before),
                f(&self.after)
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
