//! The on-orbit EKF of seed 000 (eq. 20-29) over the frames of an observation file, as
//! `starcal ekf` runs it: every frame in file order, a frame of more stars than the filter
//! holds in interleaved groups, the attitude of each frame by QUEST through the current
//! estimate, and the interstar-angle RMS before and after; attitude errors against a truth
//! file written by `starcal scenario geo`.

use starcal_core::attitude::quest;
use starcal_core::calib;
use starcal_core::{Camera, Error, Model, Param, Quaternion, Vec3, ARCSEC_PER_RAD};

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
/// `max_stars` of them, bright and well spread ([`starcal_core::ekf::spread_selection`]).
pub fn run_ekf(
    camera: &Camera,
    obs: &starcal_core::io::Observations,
    cfg: &starcal_core::ekf::EkfConfig,
    max_stars: Option<usize>,
) -> Result<EkfRun, Error> {
    use starcal_core::ekf::{spread_selection, Ekf, EkfStar};
    if camera.model != Model::AngleThermal {
        return Err(Error::InvalidParameter {
            name: "model",
            reason: "the EKF estimates the angle_thermal model's a1..a7",
        });
    }
    let x0: [f64; 7] = core::array::from_fn(|k| camera.get(Param::ANGLE[k]));
    let mut f = Ekf::<EKF_MAX_STARS>::new(x0, *cfg)?;
    let frames = obs.frames();
    let mut out = Vec::with_capacity(frames.len());
    let mut buf = Vec::with_capacity(EKF_MAX_STARS);
    for ((label, fr), rows) in obs.frame_labels.iter().zip(&frames).zip(&obs.frame_rows) {
        let t = fr.temp_c.unwrap_or(camera.temp_c);
        let line = rows.first().map_or(0, |&i| obs.rows[i].line);
        buf.clear();
        let keep: Vec<usize> = match max_stars {
            Some(k) if fr.stars.len() > k => {
                let px: Vec<_> = fr.stars.iter().map(|s| s.px).collect();
                let mag: Option<Vec<f64>> = rows.iter().map(|&i| obs.rows[i].mag).collect();
                spread_selection(&px, mag.as_deref(), k)
            }
            _ => (0..fr.stars.len()).collect(),
        };
        buf.extend(keep.iter().map(|&i| EkfStar {
            px: fr.stars[i].px,
            inertial: fr.stars[i].inertial,
        }));
        // the caller names the file (an empty name here)
        let report = f.update_many(camera, &buf, t).map_err(|e| Error::Input {
            file: String::new(),
            line,
            field: format!("frame {label}"),
            message: e.to_string(),
        })?;
        let cam = f.camera(camera).at_temperature(t);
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
            report,
            a: f.x,
            sigma: f.sigma(),
            cov: f.covariance(),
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

/// Reads the quaternions of a truth.csv written by [`write_geo`].
pub fn read_truth(path: &std::path::Path) -> Result<Vec<Quaternion>, Error> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| Error::Input {
        file: name.clone(),
        line: 0,
        field: String::new(),
        message: format!("cannot read: {e}"),
    })?;
    let mut out = Vec::new();
    let mut cols: Option<[usize; 4]> = None;
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        let Some(c) = cols else {
            let find = |n: &str| {
                f.iter()
                    .position(|x| *x == n)
                    .ok_or_else(|| Error::input(name.clone(), i + 1, n, "missing required column"))
            };
            cols = Some([find("q0")?, find("q1")?, find("q2")?, find("q3")?]);
            continue;
        };
        let mut q = [0.0; 4];
        for k in 0..4 {
            q[k] = f
                .get(c[k])
                .and_then(|s| s.parse::<f64>().ok())
                .ok_or_else(|| {
                    Error::input(name.clone(), i + 1, format!("q{k}"), "not a number")
                })?;
        }
        out.push(
            Quaternion::try_new(q[0], q[1], q[2], q[3])
                .map_err(|e| Error::input(name.clone(), i + 1, "q0", e.to_string()))?,
        );
    }
    Ok(out)
}
