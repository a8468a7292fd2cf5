//! The attitude of every frame of a file (`starcal attitude`): QUEST (seed 000 sec. 4, eq.
//! 14-19, [`starcal_core::attitude::quest_robust`]) after the interstar-angle screen of wrong
//! identifications, with the 1-sigma of [`starcal_core::attitude::covariance`] at the camera's
//! centroid noise (`noise_px`, else 0.05 px).

use crate::files::load;
use crate::json::label_json;
use serde::Serialize;
use serde_json::Value;
use starcal_core::{math, Error, Quaternion, ARCSEC_PER_RAD};
use std::fmt::Write as _;
use std::path::Path;

/// The attitude of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameAttitude {
    /// The frame's label, as in the file.
    pub label: String,
    /// Stars of the frame (the rejected ones included).
    pub n_stars: usize,
    /// `q_body_from_inertial`, scalar first.
    pub quaternion: Quaternion,
    /// QUEST's loss (seed 000 eq. 14).
    pub loss: f64,
    /// 1-sigma about the body x, y, z axes, arc-seconds (none when the covariance is singular).
    pub sigma_arcsec: Option<[f64; 3]>,
    /// The stars left out as wrong identifications: their `star` column and line.
    pub rejected: Vec<(Option<String>, usize)>,
}

/// Solves the attitude of every frame of `obs` with the camera of `camera`; errors name the
/// file, line and field (a frame QUEST cannot solve names the frame).
pub fn attitude_files(obs: &Path, camera: &Path) -> Result<Vec<FrameAttitude>, Error> {
    let (o, cf) = load(obs, camera, None)?;
    let frames = o.frames();
    let mut out = Vec::with_capacity(frames.len());
    for (k, (label, fr)) in o.frame_labels.iter().zip(&frames).enumerate() {
        let (w, v): (Vec<_>, Vec<_>) = fr
            .stars
            .iter()
            .enumerate()
            .map(|(i, s)| {
                cf.camera
                    .pixel_to_vector(&s.px)
                    .map(|b| (b, s.inertial))
                    .map_err(|e| {
                        Error::input(
                            obs.display().to_string(),
                            o.rows[o.frame_rows[k][i]].line,
                            "x_px",
                            format!(
                                "the camera of {} cannot take this pixel: {e}",
                                camera.display()
                            ),
                        )
                    })
            })
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .unzip();
        // wrong identifications are screened out by interstar-angle voting
        let mut wrong = vec![false; w.len()];
        let sol = starcal_core::attitude::quest_robust(&w, &v, None, &mut wrong).map_err(|e| {
            Error::input(
                obs.display().to_string(),
                0,
                format!("frame {label}"),
                e.to_string(),
            )
        })?;
        let used: Vec<_> = w
            .iter()
            .zip(&wrong)
            .filter(|(_, &x)| !x)
            .map(|(b, _)| *b)
            .collect();
        let noise = cf.noise_px.unwrap_or(0.05) / cf.camera.fx();
        let cov = starcal_core::attitude::covariance(&used, &vec![noise; used.len()]).ok();
        let rows = &o.frame_rows[k];
        let rejected = wrong
            .iter()
            .enumerate()
            .filter(|(_, &x)| x)
            .map(|(i, _)| {
                let r = &o.rows[rows[i]];
                (r.star.clone(), r.line)
            })
            .collect();
        out.push(FrameAttitude {
            label: label.clone(),
            n_stars: fr.stars.len(),
            quaternion: sol.quaternion,
            loss: sol.loss,
            sigma_arcsec: cov.map(|p| [0, 1, 2].map(|i| p[(i, i)].sqrt() * ARCSEC_PER_RAD)),
            rejected,
        });
    }
    Ok(out)
}

/// The `--json` object of `starcal attitude`.
pub fn attitudes_json(frames: &[FrameAttitude]) -> AttitudesJson<'_> {
    AttitudesJson {
        frames: frames
            .iter()
            .map(|f| {
                let q = f.quaternion;
                let (y, p, r) = q.to_ypr();
                AttitudeJson {
                    frame: label_json(&f.label),
                    loss: f.loss,
                    n_stars: f.n_stars,
                    pitch_deg: math::rad2deg(p),
                    quaternion: q.to_array(),
                    rejected: f
                        .rejected
                        .iter()
                        .map(|(star, line)| RejectedStarJson { line: *line, star })
                        .collect(),
                    roll_deg: math::rad2deg(r),
                    sigma_arcsec: f.sigma_arcsec,
                    yaw_deg: math::rad2deg(y),
                }
            })
            .collect(),
        quaternion_convention: "scalar-first q_body_from_inertial",
    }
}

/// The `--json` object of `starcal attitude` (fields in the printed, alphabetical order).
#[derive(Debug, Serialize)]
pub struct AttitudesJson<'a> {
    /// Each frame's attitude.
    pub frames: Vec<AttitudeJson<'a>>,
    /// The quaternions' convention.
    pub quaternion_convention: &'static str,
}

/// One frame's QUEST attitude.
#[derive(Debug, Serialize)]
pub struct AttitudeJson<'a> {
    /// The frame's label (a number when it is an integer).
    pub frame: Value,
    /// Wahba's loss of the solution.
    pub loss: f64,
    /// Stars used.
    pub n_stars: usize,
    /// Pitch, degrees.
    pub pitch_deg: f64,
    /// Scalar-first `q_body_from_inertial`.
    pub quaternion: [f64; 4],
    /// Stars left out by the pair screen.
    pub rejected: Vec<RejectedStarJson<'a>>,
    /// Roll, degrees.
    pub roll_deg: f64,
    /// 1-sigma about the body x, y, z axes, arc-seconds (null when not determined).
    pub sigma_arcsec: Option<[f64; 3]>,
    /// Yaw, degrees.
    pub yaw_deg: f64,
}

/// A star the pair screen left out.
#[derive(Debug, Serialize)]
pub struct RejectedStarJson<'a> {
    /// Its line in OBS.csv.
    pub line: usize,
    /// Its `star` column, if given.
    pub star: &'a Option<String>,
}

/// The text table of `starcal attitude`.
pub fn attitudes_text(frames: &[FrameAttitude]) -> String {
    let mut text = String::from("frame     n_stars   q0            q1            q2            q3            yaw_deg     pitch_deg   roll_deg    sigma_xyz_arcsec\n");
    for f in frames {
        let q = f.quaternion;
        let (y, p, r) = q.to_ypr();
        let _ = writeln!(
            text,
            "{:<9} {:<9} {:<13.10} {:<13.10} {:<13.10} {:<13.10} {:<11.6} {:<11.6} {:<11.6} {}",
            f.label,
            f.n_stars,
            q.w,
            q.x,
            q.y,
            q.z,
            math::rad2deg(y),
            math::rad2deg(p),
            math::rad2deg(r),
            f.sigma_arcsec.map_or_else(
                || "-".into(),
                |s| format!("{:.3} {:.3} {:.3}", s[0], s[1], s[2])
            )
        );
    }
    text.push_str(ATTITUDE_CONVENTION);
    text
}

/// What the columns of [`attitudes_text`] hold, printed under the table.
pub const ATTITUDE_CONVENTION: &str = "q: scalar first, q_body_from_inertial; yaw, pitch, roll: seed 000 eq. 31, the 3-1-2 sequence A = R2(pitch) R1(roll) R3(yaw), so roll (the middle rotation) lies in [-90, 90] deg and yaw and pitch in (-180, 180] (the angles of that sequence: a pitch beyond 90 deg is not an error, as it would be in the 3-2-1 sequence of aircraft); sigma_xyz: the attitude's 1-sigma about the body x, y, z axes (z the boresight), arcsec\n";
