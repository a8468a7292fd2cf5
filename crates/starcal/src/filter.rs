//! The on-orbit EKF of seed 000 (eq. 20-29) over the frames of an observation file, as
//! `starcal ekf` runs it: every frame in file order, a frame of more stars than the filter
//! holds in interleaved groups, the attitude of each frame by QUEST through the current
//! estimate, and the interstar-angle RMS before and after; attitude errors against a truth
//! file written by `starcal scenario geo`.

use crate::files::{in_file, load};
use crate::json::label_json;
use serde::Serialize;
use serde_json::Value;
use starcal_core::attitude::quest;
use starcal_core::calib;
use starcal_core::ekf::{EkfConfig, UpdateForm};
use starcal_core::{math, Camera, Error, Model, Param, Quaternion, Vec3, ARCSEC_PER_RAD};
use std::collections::BTreeMap;
use std::path::Path;

/// Per-frame result of [`run_ekf`].
#[derive(Debug, Clone)]
pub struct EkfFrame {
    /// Frame label.
    pub label: String,
    /// Temperature used, °C.
    pub temp_c: f64,
    /// QUEST attitude with the estimate after this frame's update.
    pub q: Quaternion,
    /// NIS of the update and pairs used / rejected.
    pub report: starcal_core::ekf::UpdateReport,
    /// Estimate after the update.
    pub a: [f64; 7],
    /// Its 1-sigma.
    pub sigma: [f64; 7],
    /// Its covariance.
    pub cov: [[f64; 7]; 7],
}

/// Result of [`run_ekf`].
pub struct EkfRun {
    /// Final coefficients.
    pub a: [f64; 7],
    /// Final 1-sigma.
    pub sigma: [f64; 7],
    /// Frames.
    pub frames: Vec<EkfFrame>,
    /// Interstar-angle RMS over all frames with the initial coefficients, arcsec.
    pub interstar_before: f64,
    /// Same with the final coefficients, arcsec.
    pub interstar_after: f64,
}

/// Compile-time maximum of stars per frame of the CLI's filter.
pub const EKF_MAX_STARS: usize = 32;

/// Runs the EKF over the frames of `obs` in file order: every star of a frame (a frame of more
/// than [`EKF_MAX_STARS`] in interleaved groups, [`starcal_core::ekf::Ekf::update_many`]), or
/// `max_stars` of them, bright and well spread ([`starcal_core::ekf::spread_selection`]), in
/// one call of the core's [`starcal_core::ekf::Ekf::filter_inplace`]; then each frame's
/// attitude by QUEST through the estimate after its update.
pub fn run_ekf(
    camera: &Camera,
    obs: &starcal_core::io::Observations,
    cfg: &starcal_core::ekf::EkfConfig,
    max_stars: Option<usize>,
) -> Result<EkfRun, Error> {
    use starcal_core::ekf::{
        angle_camera, spread_selection, Ekf, EkfStar, FrameEstimate, FrameSpan,
    };
    if camera.model != Model::AngleThermal {
        return Err(Error::InvalidParameter {
            name: "model",
            reason: "the EKF estimates the angle_thermal model's a1..a7",
        });
    }
    let x0: [f64; 7] = core::array::from_fn(|k| camera.get(Param::ANGLE[k]));
    let mut f = Ekf::<EKF_MAX_STARS>::new(x0, *cfg)?;
    let frames = obs.frames();
    // the stars each frame gives the filter, one after the other, and each frame's span
    let mut stars = Vec::with_capacity(obs.rows.len());
    let mut spans = Vec::with_capacity(frames.len());
    for (fr, rows) in frames.iter().zip(&obs.frame_rows) {
        let keep: Vec<usize> = match max_stars {
            Some(k) if fr.stars.len() > k => {
                let px: Vec<_> = fr.stars.iter().map(|s| s.px).collect();
                let mag: Option<Vec<f64>> = rows.iter().map(|&i| obs.rows[i].mag).collect();
                spread_selection(&px, mag.as_deref(), k)
            }
            _ => (0..fr.stars.len()).collect(),
        };
        let start = stars.len();
        stars.extend(keep.iter().map(|&i| EkfStar {
            px: fr.stars[i].px,
            inertial: fr.stars[i].inertial,
        }));
        spans.push(FrameSpan {
            start,
            end: stars.len(),
            temp_c: fr.temp_c.unwrap_or(camera.temp_c),
        });
    }
    let mut est = vec![FrameEstimate::default(); frames.len()];
    let failed = f.filter_inplace(camera, &stars, &spans, &mut est).err();
    let done = failed.as_ref().map_or(frames.len(), |e| e.frame);
    let mut out = Vec::with_capacity(frames.len());
    for (k, (label, fr)) in obs.frame_labels.iter().zip(&frames).enumerate().take(done) {
        // the attitude by QUEST through the estimate after this frame's update
        let (e, t) = (&est[k], spans[k].temp_c);
        let cam = angle_camera(camera, &e.x).at_temperature(t);
        let w: Vec<Vec3> = fr
            .stars
            .iter()
            .map(|s| cam.pixel_to_vector(&s.px))
            .collect::<Result<_, _>>()?;
        let v: Vec<Vec3> = fr.stars.iter().map(|s| s.inertial).collect();
        let q = quest(&w, &v, None)?.quaternion;
        out.push(EkfFrame {
            label: label.clone(),
            temp_c: t,
            q,
            report: e.report,
            a: e.x,
            sigma: e.sigma,
            cov: e.covariance,
        });
    }
    if let Some(e) = failed {
        // the caller names the file (an empty name here)
        let line = obs.frame_rows[e.frame]
            .first()
            .map_or(0, |&i| obs.rows[i].line);
        return Err(Error::Input {
            file: String::new(),
            line,
            field: format!("frame {}", obs.frame_labels[e.frame]),
            message: e.error.to_string(),
        });
    }
    let rms = |c: &Camera| -> Result<f64, Error> {
        let e = calib::interstar_errors(c, &frames)?;
        let (s, n) = e
            .iter()
            .flatten()
            .fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
        Ok((s / n.max(1) as f64).sqrt() * ARCSEC_PER_RAD)
    };
    Ok(EkfRun {
        a: f.x,
        sigma: f.sigma(),
        interstar_before: rms(camera)?,
        interstar_after: rms(&f.camera(camera))?,
        frames: out,
    })
}

/// Attitude error of an EKF run against a truth file's quaternions: RMS over the frames after
/// convergence (the last 80 % of the sequence), total angle and per yaw/pitch/roll, arcsec.
pub fn attitude_errors(run: &EkfRun, truth: &[Quaternion]) -> Result<[f64; 4], Error> {
    if truth.len() != run.frames.len() {
        return Err(Error::LengthMismatch {
            expected: run.frames.len(),
            got: truth.len(),
        });
    }
    let start = run.frames.len() / 5;
    let mut acc = [0.0f64; 4];
    let mut n = 0.0f64;
    let wrap = |x: f64| {
        (x + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
    };
    for (f, qt) in run.frames.iter().zip(truth).skip(start) {
        let (y, p, r) = f.q.to_ypr();
        let (yt, pt, rt) = qt.to_ypr();
        let e = [f.q.angle_to(*qt), wrap(y - yt), wrap(p - pt), wrap(r - rt)];
        for k in 0..4 {
            acc[k] += e[k] * e[k];
        }
        n += 1.0;
    }
    Ok(acc.map(|s| (s / n.max(1.0)).sqrt() * ARCSEC_PER_RAD))
}

/// Reads the quaternions of a truth.csv written by [`crate::scenario::write_geo`].
pub fn read_truth(path: &std::path::Path) -> Result<Vec<Quaternion>, Error> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path)
        .map_err(|e| Error::input(name.clone(), 0, "", format!("cannot read: {e}")))?;
    let table = starcal_core::io::csv::Table::parse(&bytes, &name)?;
    let cols = [
        table.required_column("q0")?,
        table.required_column("q1")?,
        table.required_column("q2")?,
        table.required_column("q3")?,
    ];
    let mut out = Vec::new();
    for rec in table.records() {
        let rec = rec?;
        let mut q = [0.0; 4];
        for (k, c) in cols.iter().enumerate() {
            q[k] = rec.required(*c, ["q0", "q1", "q2", "q3"][k])?;
        }
        out.push(
            Quaternion::try_new(q[0], q[1], q[2], q[3])
                .map_err(|e| rec.error("q0", e.to_string()))?,
        );
    }
    Ok(out)
}

/// What `starcal ekf` is asked to do.
#[derive(Debug, Clone, Copy)]
pub struct Settings {
    /// Process noise, per frame, as a fraction of the initial sigmas.
    pub q_frac: f64,
    /// The covariance update form.
    pub form: UpdateForm,
    /// Reset the covariance on a detected divergence.
    pub auto_reset: bool,
    /// At most this many stars of a frame, bright and well spread.
    pub max_stars: Option<usize>,
}

/// The EKF over the frames of a file with what its output says (`starcal ekf`).
pub struct EkfReport {
    /// The run.
    pub run: EkfRun,
    /// Attitude errors against the truth file (total, yaw, pitch, roll; arcsec), if given.
    pub attitude_errors: Option<[f64; 4]>,
    /// What the text must say as well as the JSON.
    pub warnings: Vec<String>,
}

/// The names of the angle model's coefficients, in the filter's state order.
const NAMES: [&str; 7] = ["a1", "a2", "a3", "a4", "a5", "a6", "a7"];

/// Runs the EKF of [`run_ekf`] over the frames of `obs` from the camera of `camera` (model
/// `angle_thermal`; its centroid noise `noise_px`, else 0.05 px), with the attitude errors
/// against `truth` when given; errors name the file, line and field.
pub fn ekf_files(
    obs: &Path,
    camera: &Path,
    truth: Option<&Path>,
    s: &Settings,
) -> Result<EkfReport, Error> {
    let (o, cf) = load(obs, camera, None)?;
    let mut cfg = EkfConfig {
        centroid_sigma_rad: cf.noise_px.unwrap_or(0.05) / cf.camera.fx(),
        form: s.form,
        auto_reset: s.auto_reset,
        ..EkfConfig::default()
    };
    cfg.q_sigma = core::array::from_fn(|k| cfg.p0_sigma[k] * s.q_frac);
    if cf.camera.model != Model::AngleThermal {
        return Err(Error::input(
            camera.display().to_string(),
            0,
            "model",
            format!(
                "is '{}'; the EKF estimates the a1..a7 of model = \"angle_thermal\"",
                cf.camera.model.name()
            ),
        ));
    }
    let run = run_ekf(&cf.camera, &o, &cfg, s.max_stars).map_err(|e| match e {
        Error::Input {
            file,
            line,
            field,
            message,
        } if file.is_empty() => Error::Input {
            file: obs.display().to_string(),
            line,
            field,
            message,
        },
        other => in_file(obs, other),
    })?;
    let errs = match truth {
        Some(t) => Some(attitude_errors(&run, &read_truth(t)?).map_err(|e| in_file(t, e))?),
        None => None,
    };
    let divergences = run.frames.iter().filter(|f| f.report.diverged).count();
    let resets = run.frames.iter().filter(|f| f.report.reset).count();
    let mut warnings = Vec::new();
    let untimed = o
        .frame_rows
        .iter()
        .filter(|rows| rows.iter().all(|&i| o.rows[i].temp_c.is_none()))
        .count();
    if untimed > 0 {
        warnings.push(format!(
            "{untimed} of {} frames have no temp_c: they are taken at the camera's t_ref_c = {} C, and the thermal terms a4..a6 are not observed from them",
            o.frame_rows.len(),
            cf.camera.temp_c
        ));
    }
    if divergences > 0 {
        warnings.push(format!(
            "the filter diverged {divergences} times ({resets} covariance resets{}); see --auto-reset",
            if cfg.auto_reset { "" } else { ", --auto-reset is off" }
        ));
    }
    Ok(EkfReport {
        run,
        attitude_errors: errs,
        warnings,
    })
}

impl EkfReport {
    fn nis_pairs(&self) -> (f64, usize) {
        let nis: f64 = self.run.frames.iter().map(|f| f.report.nis).sum();
        let pairs: usize = self.run.frames.iter().map(|f| f.report.pairs_used).sum();
        (nis, pairs)
    }

    /// The `--json` object of `starcal ekf`.
    pub fn to_json(&self) -> EkfJson<'_> {
        let run = &self.run;
        let (nis, pairs) = self.nis_pairs();
        let named = |x: [f64; 7]| NAMES.into_iter().zip(x).collect();
        EkfJson {
            attitude_error_arcsec: self.attitude_errors.map(|e| AttitudeErrorJson {
                frames: "RMS over the last 80% of the frames",
                pitch: e[2],
                roll: e[3],
                total: e[0],
                yaw: e[1],
            }),
            coefficients: named(run.a),
            divergences: run.frames.iter().filter(|f| f.report.diverged).count(),
            frames: run
                .frames
                .iter()
                .map(|f| {
                    let (y, p, r) = f.q.to_ypr();
                    EkfFrameJson {
                        diverged: f.report.diverged,
                        frame: label_json(&f.label),
                        nis: f.report.nis,
                        pairs_rejected: f.report.pairs_rejected,
                        pairs_used: f.report.pairs_used,
                        pitch_deg: math::rad2deg(p),
                        quaternion: f.q.to_array(),
                        reset: f.report.reset,
                        roll_deg: math::rad2deg(r),
                        stars_rejected: f.report.stars_rejected,
                        temp_c: f.temp_c,
                        yaw_deg: math::rad2deg(y),
                    }
                })
                .collect(),
            interstar_rms_arcsec: InterstarJson {
                after: run.interstar_after,
                before: run.interstar_before,
            },
            nis_mean_per_pair: nis / pairs.max(1) as f64,
            resets: run.frames.iter().filter(|f| f.report.reset).count(),
            sigma: named(run.sigma),
            stars_rejected: run.frames.iter().map(|f| f.report.stars_rejected).sum(),
            warnings: &self.warnings,
        }
    }

    /// The text summary of `starcal ekf`.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let run = &self.run;
        let (nis, pairs) = self.nis_pairs();
        let mut t = String::new();
        let _ = writeln!(
            t,
            "starcal ekf: {}, {} used; mean NIS per pair {:.3}",
            crate::text::count(run.frames.len(), "frame", "frames"),
            crate::text::count(pairs, "pair", "pairs"),
            nis / pairs.max(1) as f64
        );
        let _ = writeln!(
            t,
            "interstar RMS: {:.4}\" with the initial coefficients, {:.4}\" with the final ones",
            run.interstar_before, run.interstar_after
        );
        for (k, n) in NAMES.iter().enumerate() {
            let _ = writeln!(t, "{n} = {:>22.12e}  ± {:.3e}", run.a[k], run.sigma[k]);
        }
        if let Some(e) = self.attitude_errors {
            let _ = writeln!(t, "attitude error (RMS over the last 80% of frames): total {:.4}\", yaw {:.4}\", pitch {:.4}\", roll {:.4}\"", e[0], e[1], e[2], e[3]);
        }
        for w in &self.warnings {
            let _ = writeln!(t, "warning: {w}");
        }
        t
    }
}

/// The `--json` object of `starcal ekf` (fields in the printed, alphabetical order).
#[derive(Debug, Serialize)]
pub struct EkfJson<'a> {
    /// Attitude errors against the truth file (`--truth`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub attitude_error_arcsec: Option<AttitudeErrorJson>,
    /// The final coefficients a1..a7 of seed 000 eq. 15.
    pub coefficients: BTreeMap<&'static str, f64>,
    /// Frames whose update diverged.
    pub divergences: usize,
    /// Each frame's estimate.
    pub frames: Vec<EkfFrameJson>,
    /// The interstar RMS with the initial and the final coefficients, arc-seconds.
    pub interstar_rms_arcsec: InterstarJson,
    /// Mean NIS per star pair used.
    pub nis_mean_per_pair: f64,
    /// Frames after which the filter was reset.
    pub resets: usize,
    /// 1-sigma of the final coefficients.
    pub sigma: BTreeMap<&'static str, f64>,
    /// Stars left out by the screen, over all frames.
    pub stars_rejected: usize,
    /// What the text says as well.
    pub warnings: &'a [String],
}

/// Attitude errors against the truth, arc-seconds.
#[derive(Debug, Serialize)]
pub struct AttitudeErrorJson {
    /// The frames they are taken over.
    pub frames: &'static str,
    /// About pitch.
    pub pitch: f64,
    /// About roll.
    pub roll: f64,
    /// Total.
    pub total: f64,
    /// About yaw.
    pub yaw: f64,
}

/// The interstar RMS before and after.
#[derive(Debug, Serialize)]
pub struct InterstarJson {
    /// With the final coefficients, arc-seconds.
    pub after: f64,
    /// With the initial coefficients, arc-seconds.
    pub before: f64,
}

/// One frame of the filter.
#[derive(Debug, Serialize)]
pub struct EkfFrameJson {
    /// Whether the update diverged.
    pub diverged: bool,
    /// The frame's label (a number when it is an integer).
    pub frame: Value,
    /// Normalised innovation squared of the update.
    pub nis: f64,
    /// Star pairs gated out.
    pub pairs_rejected: usize,
    /// Star pairs used.
    pub pairs_used: usize,
    /// Pitch, degrees.
    pub pitch_deg: f64,
    /// Scalar-first `q_body_from_inertial` (QUEST through the updated camera).
    pub quaternion: [f64; 4],
    /// Whether the filter was reset after it.
    pub reset: bool,
    /// Roll, degrees.
    pub roll_deg: f64,
    /// Stars left out by the screen.
    pub stars_rejected: usize,
    /// Sensor temperature, °C.
    pub temp_c: f64,
    /// Yaw, degrees.
    pub yaw_deg: f64,
}
