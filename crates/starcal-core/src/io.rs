//! File formats: observations (OBS.csv) and camera files (CAMERA.toml).
//!
//! Every problem in an input file is an [`Error::Input`] naming the file, the 1-based line and
//! the field, never a panic.
//!
//! # OBS.csv
//!
//! Comma-separated, one identified star per row, a header row naming the columns. Lines starting
//! with `#` (after optional blanks) and blank lines are ignored. Required columns:
//! `frame, x_px, y_px, ra_deg, dec_deg`; optional: `star, mag, temp_c, time_s`; other columns
//! are ignored. `frame` is any label; rows of one frame need not be contiguous. Pixels follow the
//! crate's pixel convention; `ra_deg` must lie in `[0, 360)` and `dec_deg` in `[-90, 90]`
//! (apparent places, degrees).
//!
//! # CAMERA.toml
//!
//! Required: `width`, `height`, `f_px`, `x0_px`, `y0_px`. Optional: `model`
//! (`pinhole | radial3 | brown`, default `radial3`), `fy_px` (non-square pixels), `pixel_pitch_um`,
//! `noise_px` (centroid noise, 1-sigma per axis), `t_ref_c`, the distortion coefficients
//! `k1 k2 k3 p1 p2 s1 s2` (pixel units), and descriptive `name`/`description`. For the
//! diagnosis: `free` (the parameters the trusted model calibrates, a list of names such as
//! `["f_px", "x0_px", "y0_px", "k1"]`; default: all the model has) and the site of a ground test,
//! `site_lat_deg` with `site_lon_deg` (then `time_s` in OBS.csv is seconds since J2000.0 UT1).
//! Unknown keys are reported back (the CLI prints them as warnings), so typos do not pass
//! silently. The effects a camera carries (`starcal diagnose --write-camera`) are an `[effects]`
//! table of reference values with a sub-table per effect (see `parse_effects`); in them an unknown
//! effect or parameter is an error, not a warning.

use crate::calib::{Frame, StarObs};
use crate::catalog::radec_deg_to_vec;
use crate::{Camera, Error, Model, Param, Vec2};
use std::string::{String, ToString};
use std::vec::Vec;

fn input_err(file: &str, line: usize, field: &str, message: impl Into<String>) -> Error {
    Error::Input {
        file: file.to_string(),
        line,
        field: field.to_string(),
        message: message.into(),
    }
}

/// One row of an OBS.csv file.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsRow {
    /// 1-based line number in the file.
    pub line: usize,
    /// Frame label.
    pub frame: String,
    /// Star label (`star` column), if any.
    pub star: Option<String>,
    /// Observed pixel.
    pub px: Vec2,
    /// Right ascension, degrees.
    pub ra_deg: f64,
    /// Declination, degrees.
    pub dec_deg: f64,
    /// Magnitude, if given.
    pub mag: Option<f64>,
    /// Sensor temperature, °C, if given.
    pub temp_c: Option<f64>,
    /// Time, seconds, if given.
    pub time_s: Option<f64>,
}

/// The contents of an OBS.csv file, grouped by frame in order of first appearance.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observations {
    /// All rows, in file order.
    pub rows: Vec<ObsRow>,
    /// Frame labels, in order of first appearance.
    pub frame_labels: Vec<String>,
    /// Row indices (into `rows`) of each frame.
    pub frame_rows: Vec<Vec<usize>>,
}

impl Observations {
    /// The frames as calibration input (one temperature per frame: the mean of the rows that
    /// give one).
    pub fn frames(&self) -> Vec<Frame> {
        self.dataset().calib_frames()
    }

    /// The observations as a diagnosis dataset (one temperature and time per frame: the mean of
    /// the rows that give one).
    pub fn dataset(&self) -> crate::diagnose::Dataset {
        let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        crate::diagnose::Dataset {
            frames: self
                .frame_rows
                .iter()
                .zip(&self.frame_labels)
                .map(|(idx, label)| crate::diagnose::DataFrame {
                    label: label.clone(),
                    stars: idx
                        .iter()
                        .map(|&i| {
                            let r = &self.rows[i];
                            crate::diagnose::Star {
                                px: r.px,
                                inertial: radec_deg_to_vec(r.ra_deg, r.dec_deg),
                                mag: r.mag,
                                label: r.star.clone().unwrap_or_else(|| format!("line{}", r.line)),
                            }
                        })
                        .collect(),
                    temp_c: mean(idx.iter().filter_map(|&i| self.rows[i].temp_c).collect()),
                    time_s: mean(idx.iter().filter_map(|&i| self.rows[i].time_s).collect()),
                })
                .collect(),
        }
    }

    /// The observations without the rows flagged in `drop` (`[frame][star]`, as from
    /// [`Observations::frames`]); frames left empty disappear.
    #[must_use]
    pub fn without(&self, drop: &[Vec<bool>]) -> Observations {
        let mut out = Observations::default();
        for (k, (label, idx)) in self.frame_labels.iter().zip(&self.frame_rows).enumerate() {
            let keep: Vec<usize> = idx
                .iter()
                .enumerate()
                .filter(|(i, _)| {
                    !drop
                        .get(k)
                        .and_then(|d| d.get(*i))
                        .copied()
                        .unwrap_or(false)
                })
                .map(|(_, &r)| r)
                .collect();
            if keep.is_empty() {
                continue;
            }
            out.frame_labels.push(label.clone());
            let start = out.rows.len();
            for &r in &keep {
                out.rows.push(self.rows[r].clone());
            }
            out.frame_rows.push((start..out.rows.len()).collect());
        }
        out
    }

    /// Checks that the catalog directions and the pixels of each frame agree in scale through
    /// `camera` ([`crate::calib::scale_ratio`] within a factor 1.5). Wrong units (radians in `ra_deg`,
    /// a catalog 57 times too compact), a focal length in the wrong unit or pixels of another
    /// camera fail here instead of producing a silently wrong calibration.
    pub fn check_scale(&self, camera: &Camera, file: &str) -> Result<(), Error> {
        for (label, idx) in self.frame_labels.iter().zip(&self.frame_rows) {
            if idx.len() < 3 {
                continue;
            }
            let frame = Frame {
                stars: idx
                    .iter()
                    .map(|&i| StarObs {
                        px: self.rows[i].px,
                        inertial: radec_deg_to_vec(self.rows[i].ra_deg, self.rows[i].dec_deg),
                    })
                    .collect(),
                temp_c: None,
            };
            if let Some(m) = crate::calib::scale_mismatch(camera, &frame) {
                let radians = idx.iter().all(|&i| {
                    let r = &self.rows[i];
                    r.ra_deg <= core::f64::consts::TAU
                        && r.dec_deg.abs() <= core::f64::consts::FRAC_PI_2
                });
                let hint = if radians && m < 1.0 / crate::calib::SCALE_BAND {
                    " (are ra_deg/dec_deg in radians?)"
                } else {
                    " (wrong units of ra_deg/dec_deg, a camera file of another sensor, or non-square pixels without fy_px?)"
                };
                return Err(input_err(
                    file,
                    self.rows[idx[0]].line,
                    "ra_deg",
                    format!(
                        "frame '{}': the catalog's interstar angles are {m:.3} times those of the image through the camera{hint}", short(label)
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The observations as the camera model sees them through the effects it carries
    /// ([`crate::diagnose::carried`]): each pixel becomes the camera pixel of the observed one,
    /// each catalog direction the apparent one (refraction). A star whose effect needs a column
    /// it lacks (`mag`, or its frame's `temp_c` or `time_s`: the mean of the frame's rows that
    /// give one) is an error naming its line.
    pub fn corrected(
        &self,
        effects: &crate::diagnose::carried::Carried,
        file: &str,
    ) -> Result<Observations, Error> {
        let mut out = self.clone();
        let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        for idx in &self.frame_rows {
            let temp_c = mean(idx.iter().filter_map(|&i| self.rows[i].temp_c).collect());
            let time_s = mean(idx.iter().filter_map(|&i| self.rows[i].time_s).collect());
            for &i in idx {
                let r = &self.rows[i];
                let at = crate::diagnose::effects::At {
                    temp_c,
                    time_s,
                    mag: r.mag,
                };
                let named = |e: Error| match e {
                    Error::Missing { column, .. } => input_err(file, r.line, column, e.to_string()),
                    other => input_err(
                        file,
                        r.line,
                        "x_px",
                        format!("the camera's effects: {other}"),
                    ),
                };
                let h = effects.to_camera(&r.px, &at).map_err(named)?;
                let v = effects
                    .apparent(&radec_deg_to_vec(r.ra_deg, r.dec_deg), &at)
                    .map_err(named)?;
                let (ra, dec) = crate::vec_to_radec(&v);
                let o = &mut out.rows[i];
                o.px = h;
                if effects.refraction.is_some() {
                    o.ra_deg = crate::math::rad2deg(ra);
                    o.dec_deg = crate::math::rad2deg(dec);
                }
            }
        }
        Ok(out)
    }

    /// Checks every pixel against the detector of `camera`.
    pub fn check_against(&self, camera: &Camera, file: &str) -> Result<(), Error> {
        for r in &self.rows {
            if let Some((field, message)) = crate::calib::off_detector(camera, &r.px) {
                return Err(input_err(file, r.line, field, message));
            }
        }
        Ok(())
    }
}

const REQUIRED: [&str; 5] = ["frame", "x_px", "y_px", "ra_deg", "dec_deg"];

use crate::error::short;

/// Reads an OBS.csv file.
pub fn read_obs(path: &std::path::Path) -> Result<Observations, Error> {
    let name = path.display().to_string();
    let bytes =
        std::fs::read(path).map_err(|e| input_err(&name, 0, "", format!("cannot read: {e}")))?;
    parse_obs(&bytes, &name)
}

/// Parses OBS.csv content; `name` is used in error messages.
pub fn parse_obs(bytes: &[u8], name: &str) -> Result<Observations, Error> {
    let mut obs = Observations::default();
    let mut header: Option<Vec<String>> = None;
    let mut col = [usize::MAX; 9];
    // frame label -> index (a long on-orbit file has many frames)
    let mut frame_index = std::collections::HashMap::<String, usize>::new();
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let lineno = i + 1;
        let text =
            std::str::from_utf8(raw).map_err(|_| input_err(name, lineno, "", "not valid UTF-8"))?;
        let text = text.strip_suffix('\r').unwrap_or(text);
        let text = if lineno == 1 {
            text.trim_start_matches('\u{feff}')
        } else {
            text
        };
        let trimmed = text.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = trimmed.split(',').map(str::trim).collect();
        let Some(h) = &header else {
            let h: Vec<String> = fields.iter().map(|s| s.to_ascii_lowercase()).collect();
            for req in REQUIRED {
                if !h.iter().any(|c| c == req) {
                    return Err(input_err(
                        name,
                        lineno,
                        req,
                        format!(
                            "missing required column '{req}' in the header (found: {})",
                            short(&h.join(","))
                        ),
                    ));
                }
            }
            for (k, c) in [
                "frame", "x_px", "y_px", "ra_deg", "dec_deg", "star", "mag", "temp_c", "time_s",
            ]
            .iter()
            .enumerate()
            {
                let matches: Vec<usize> = h
                    .iter()
                    .enumerate()
                    .filter(|(_, x)| x == c)
                    .map(|(j, _)| j)
                    .collect();
                if matches.len() > 1 {
                    return Err(input_err(
                        name,
                        lineno,
                        c,
                        "column appears more than once in the header",
                    ));
                }
                if let Some(&j) = matches.first() {
                    col[k] = j;
                }
            }
            header = Some(h);
            continue;
        };
        if fields.len() != h.len() {
            return Err(input_err(
                name,
                lineno,
                "",
                format!(
                    "expected {} fields as in the header, found {}",
                    h.len(),
                    fields.len()
                ),
            ));
        }
        let num = |k: usize, label: &str| -> Result<Option<f64>, Error> {
            if col[k] == usize::MAX {
                return Ok(None);
            }
            let s = fields[col[k]];
            if s.is_empty() {
                return Ok(None);
            }
            let v: f64 = s.parse().map_err(|_| {
                input_err(
                    name,
                    lineno,
                    label,
                    format!("'{}' is not a number", short(s)),
                )
            })?;
            if !v.is_finite() {
                return Err(input_err(
                    name,
                    lineno,
                    label,
                    format!("'{s}' is not a finite number"),
                ));
            }
            Ok(Some(v))
        };
        let need = |k: usize, label: &str| -> Result<f64, Error> {
            num(k, label)?.ok_or_else(|| input_err(name, lineno, label, "required value is empty"))
        };
        let frame = fields[col[0]].to_string();
        if frame.is_empty() {
            return Err(input_err(name, lineno, "frame", "required value is empty"));
        }
        let x = need(1, "x_px")?;
        let y = need(2, "y_px")?;
        let ra = need(3, "ra_deg")?;
        let dec = need(4, "dec_deg")?;
        if !(0.0..360.0).contains(&ra) {
            return Err(input_err(
                name,
                lineno,
                "ra_deg",
                format!("{ra} is outside [0, 360) degrees"),
            ));
        }
        if !(-90.0..=90.0).contains(&dec) {
            return Err(input_err(
                name,
                lineno,
                "dec_deg",
                format!("{dec} is outside [-90, 90] degrees"),
            ));
        }
        let star = (col[5] != usize::MAX && !fields[col[5]].is_empty())
            .then(|| fields[col[5]].to_string());
        let row = ObsRow {
            line: lineno,
            frame: frame.clone(),
            star,
            px: Vec2::new(x, y),
            ra_deg: ra,
            dec_deg: dec,
            mag: num(6, "mag")?,
            temp_c: num(7, "temp_c")?,
            time_s: num(8, "time_s")?,
        };
        for (label, v) in [
            ("mag", row.mag),
            ("temp_c", row.temp_c),
            ("time_s", row.time_s),
        ] {
            if let Some(what) = v.and_then(|v| crate::ranges::problem(label, v)) {
                return Err(input_err(
                    name,
                    lineno,
                    label,
                    format!(
                        "{} is {what}",
                        crate::error::num_text(v.unwrap_or(f64::NAN))
                    ),
                ));
            }
        }
        let fi = match obs.frame_labels.last() {
            Some(last) if *last == frame => obs.frame_labels.len() - 1,
            _ => *frame_index.entry(frame).or_insert_with_key(|frame| {
                obs.frame_labels.push(frame.clone());
                obs.frame_rows.push(Vec::new());
                obs.frame_labels.len() - 1
            }),
        };
        obs.frame_rows[fi].push(obs.rows.len());
        obs.rows.push(row);
    }
    if header.is_none() {
        return Err(input_err(name, 0, "", "empty file: no header row"));
    }
    if obs.rows.is_empty() {
        return Err(input_err(
            name,
            0,
            "",
            "no observation rows after the header",
        ));
    }
    check_duplicates(&obs, name)?;
    Ok(obs)
}

/// The first two rows of `idx` (by line) that share `key`, if any.
fn first_repeat<'a>(
    obs: &'a Observations,
    idx: &[usize],
    key: impl Fn(&ObsRow) -> (u64, u64),
) -> Option<(&'a ObsRow, &'a ObsRow)> {
    let mut keyed: Vec<((u64, u64), usize)> = idx.iter().map(|&i| (key(&obs.rows[i]), i)).collect();
    keyed.sort_unstable();
    keyed.windows(2).find(|w| w[0].0 == w[1].0).map(|w| {
        let (a, b) = (&obs.rows[w[0].1], &obs.rows[w[1].1]);
        if a.line < b.line {
            (a, b)
        } else {
            (b, a)
        }
    })
}

/// A star twice in one frame: the same pixel, or the same catalog star (an identification
/// cannot give two image points one star).
fn check_duplicates(obs: &Observations, name: &str) -> Result<(), Error> {
    for idx in &obs.frame_rows {
        if let Some((first, second)) =
            first_repeat(obs, idx, |r| (r.px.x.to_bits(), r.px.y.to_bits()))
        {
            return Err(input_err(
                name,
                second.line,
                "x_px",
                format!(
                    "frame '{}' has this pixel already on line {} (duplicated row?)",
                    short(&second.frame),
                    first.line
                ),
            ));
        }
        if let Some((first, second)) =
            first_repeat(obs, idx, |r| (r.ra_deg.to_bits(), r.dec_deg.to_bits()))
        {
            return Err(input_err(
                name,
                second.line,
                "ra_deg",
                format!(
                    "frame '{}' has this catalog star already on line {} (one star identified twice)",
                    short(&second.frame),
                    first.line
                ),
            ));
        }
    }
    Ok(())
}

/// A parsed camera file.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFile {
    /// The camera.
    pub camera: Camera,
    /// Centroid noise, pixels (1-sigma per axis), if given.
    pub noise_px: Option<f64>,
    /// Pixel pitch, micrometres, if given.
    pub pixel_pitch_um: Option<f64>,
    /// Reference temperature, °C, if given.
    pub t_ref_c: Option<f64>,
    /// The trusted model's free parameters, if listed.
    pub free: Option<Vec<Param>>,
    /// Site of a ground test (latitude, east longitude; degrees), if given.
    pub site_deg: Option<(f64, f64)>,
    /// Effects the camera carries (`[effects]` tables written by `starcal diagnose
    /// --write-camera`), if any.
    pub effects: Option<crate::diagnose::carried::Carried>,
    /// Keys that starcal does not know (probably typos).
    pub unknown_keys: Vec<String>,
}

/// The parameter of a name as written in files and on the command line: [`Param::name`], or the
/// same without `_px` (`f`, `x0`, `y0`, `fy`).
pub fn param_from_name(name: &str) -> Option<Param> {
    Param::from_name(name).or_else(|| Param::from_name(&format!("{name}_px")))
}

/// The text of a file; errors name the file (and the line of bytes that are not UTF-8).
pub fn read_text_file(path: &std::path::Path) -> Result<String, Error> {
    let name = path.display().to_string();
    let bytes =
        std::fs::read(path).map_err(|e| input_err(&name, 0, "", format!("cannot read: {e}")))?;
    String::from_utf8(bytes).map_err(|e| {
        let bytes = e.as_bytes();
        let valid = e.utf8_error().valid_up_to();
        #[allow(
            clippy::naive_bytecount,
            reason = "once, on the error path: not worth the bytecount crate"
        )]
        let line = bytes[..valid].iter().filter(|&&b| b == b'\n').count() + 1;
        input_err(&name, line, "", "not valid UTF-8")
    })
}

/// Reads a CAMERA.toml file.
pub fn read_camera(path: &std::path::Path) -> Result<CameraFile, Error> {
    parse_camera(&read_text_file(path)?, &path.display().to_string())
}

/// 1-based line of the first `key =` in a TOML text.
fn key_line(text: &str, key: &str) -> usize {
    for (i, l) in text.lines().enumerate() {
        let t = l.trim_start();
        if let Some(rest) = t.strip_prefix(key) {
            if rest.trim_start().starts_with('=') {
                return i + 1;
            }
        }
    }
    0
}

/// Parses CAMERA.toml content; `name` is used in error messages.
pub fn parse_camera(text: &str, name: &str) -> Result<CameraFile, Error> {
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        let line = e.span().map_or(0, |s| {
            text[..s.start.min(text.len())].matches('\n').count() + 1
        });
        input_err(name, line, "", e.message().to_string())
    })?;
    let get = |key: &str, required: bool| -> Result<Option<f64>, Error> {
        match table.get(key) {
            None if required => Err(input_err(name, 0, key, "required key is missing")),
            None => Ok(None),
            Some(v) => {
                let x = match v {
                    toml::Value::Float(f) => *f,
                    toml::Value::Integer(i) => *i as f64,
                    other => {
                        return Err(input_err(
                            name,
                            key_line(text, key),
                            key,
                            format!("expected a number, found {}", other.type_str()),
                        ))
                    }
                };
                if !x.is_finite() {
                    return Err(input_err(name, key_line(text, key), key, "must be finite"));
                }
                Ok(Some(x))
            }
        }
    };
    let positive = |key: &str, v: Option<f64>| -> Result<Option<f64>, Error> {
        match v {
            Some(x) if !(x > 0.0) => Err(input_err(
                name,
                key_line(text, key),
                key,
                format!("must be positive, found {x}"),
            )),
            _ => Ok(v),
        }
    };
    let width = positive("width", get("width", true)?)?.unwrap_or(1.0);
    let height = positive("height", get("height", true)?)?.unwrap_or(1.0);
    // f_px, or focal_mm with pixel_pitch_um (the angle model's camera files give those)
    let f = match (
        get("f_px", false)?,
        get("focal_mm", false)?,
        get("pixel_pitch_um", false)?,
    ) {
        (Some(f), _, _) => positive("f_px", Some(f))?.unwrap_or(1.0),
        (None, Some(fmm), Some(pitch)) => {
            positive("focal_mm", Some(fmm))?;
            positive("pixel_pitch_um", Some(pitch))?;
            fmm * 1000.0 / pitch
        }
        _ => {
            return Err(input_err(
                name,
                0,
                "f_px",
                "required key is missing (or give focal_mm and pixel_pitch_um)",
            ))
        }
    };
    // sizes no detector has (a unit error, a typo) are errors here, not a misleading scale
    // mismatch blamed on the observations
    let plausible = |key: &str, v: f64, lo: f64, hi: f64| -> Result<(), Error> {
        if (lo..=hi).contains(&v) {
            Ok(())
        } else {
            Err(input_err(
                name,
                key_line(text, key),
                key,
                format!(
                    "{} is outside the plausible {lo:e}..{hi:e} px",
                    crate::error::num_text(v)
                ),
            ))
        }
    };
    plausible("width", width, 1.0, 1e6)?;
    plausible("height", height, 1.0, 1e6)?;
    plausible(
        if table.contains_key("f_px") {
            "f_px"
        } else {
            "focal_mm"
        },
        f,
        1.0,
        1e8,
    )?;
    let x0 = get("x0_px", true)?.unwrap_or(0.0);
    let y0 = get("y0_px", true)?.unwrap_or(0.0);
    plausible("x0_px", x0, -10.0 * width, 11.0 * width)?;
    plausible("y0_px", y0, -10.0 * height, 11.0 * height)?;
    let model = match table.get("model") {
        None => Model::Radial3,
        Some(toml::Value::String(s)) => Model::from_name(s).ok_or_else(|| {
            input_err(
                name,
                key_line(text, "model"),
                "model",
                format!(
                    "unknown model '{}' (known: pinhole, radial3, brown, angle_thermal)",
                    short(s)
                ),
            )
        })?,
        Some(other) => {
            return Err(input_err(
                name,
                key_line(text, "model"),
                "model",
                format!("expected a string, found {}", other.type_str()),
            ))
        }
    };
    let mut camera = Camera::new(width, height, f, x0, y0, model);
    if let Some(fy) = positive("fy_px", get("fy_px", false)?)? {
        plausible("fy_px", fy, 1.0, 1e8)?;
        camera.square_pixels = false;
        camera.set(Param::Fy, fy);
    }
    for p in Param::ALL
        .into_iter()
        .filter(|p| p.index() >= Param::K1.index())
    {
        if let Some(v) = get(p.name(), false)? {
            camera.set(p, v);
        }
    }
    let noise_px = positive("noise_px", get("noise_px", false)?)?;
    for (key, v) in [("noise_px", noise_px), ("t_ref_c", get("t_ref_c", false)?)] {
        if let Some(what) = v.and_then(|v| crate::ranges::problem(key, v)) {
            return Err(input_err(
                name,
                key_line(text, key),
                key,
                format!(
                    "{} is {what}",
                    crate::error::num_text(v.unwrap_or(f64::NAN))
                ),
            ));
        }
    }
    let pixel_pitch_um = positive("pixel_pitch_um", get("pixel_pitch_um", false)?)?;
    let t_ref_c = get("t_ref_c", false)?;
    if let Some(t) = t_ref_c {
        camera.temp_c = t;
    }
    let free = match table.get("free") {
        None => None,
        Some(toml::Value::Array(a)) => {
            let mut v = Vec::new();
            for x in a {
                let p = x.as_str().and_then(param_from_name).ok_or_else(|| {
                    input_err(
                        name,
                        key_line(text, "free"),
                        "free",
                        format!("{x} is not a camera parameter name (f_px, x0_px, k1, ...)"),
                    )
                })?;
                if !camera.has_param(p) {
                    return Err(input_err(
                        name,
                        key_line(text, "free"),
                        "free",
                        format!("the {} model has no parameter {}", model.name(), p.name()),
                    ));
                }
                v.push(p);
            }
            Some(v)
        }
        Some(other) => {
            return Err(input_err(
                name,
                key_line(text, "free"),
                "free",
                format!("expected a list of names, found {}", other.type_str()),
            ))
        }
    };
    let site_deg = match (get("site_lat_deg", false)?, get("site_lon_deg", false)?) {
        (None, None) => None,
        (Some(lat), Some(lon)) if (-90.0..=90.0).contains(&lat) => Some((lat, lon)),
        (Some(lat), Some(_)) => {
            return Err(input_err(
                name,
                key_line(text, "site_lat_deg"),
                "site_lat_deg",
                format!("{lat} is not a latitude in [-90, 90]"),
            ))
        }
        (Some(_), None) => {
            return Err(input_err(
                name,
                0,
                "site_lon_deg",
                "site_lat_deg needs site_lon_deg",
            ))
        }
        (None, Some(_)) => {
            return Err(input_err(
                name,
                0,
                "site_lat_deg",
                "site_lon_deg needs site_lat_deg",
            ))
        }
    };
    let site = site_deg.map(|(lat, lon)| crate::diagnose::Site {
        lat: crate::math::deg2rad(lat),
        lon: crate::math::deg2rad(lon),
    });
    let effects = match table.get("effects") {
        None => None,
        Some(toml::Value::Table(t)) => Some(parse_effects(t, text, name, site)?),
        Some(other) => {
            return Err(input_err(
                name,
                key_line(text, "effects"),
                "effects",
                format!("expected a table ([effects]), found {}", other.type_str()),
            ))
        }
    };
    const KNOWN: [&str; 31] = [
        "effects",
        "free",
        "site_lat_deg",
        "site_lon_deg",
        "a1",
        "a2",
        "a3",
        "a4",
        "a5",
        "a6",
        "a7",
        "width",
        "height",
        "f_px",
        "x0_px",
        "y0_px",
        "fy_px",
        "model",
        "pixel_pitch_um",
        "noise_px",
        "t_ref_c",
        "k1",
        "k2",
        "k3",
        "p1",
        "p2",
        "s1",
        "s2",
        "name",
        "description",
        "focal_mm",
    ];
    let unknown_keys = table
        .keys()
        .filter(|k| !KNOWN.contains(&k.as_str()))
        .cloned()
        .collect();
    Ok(CameraFile {
        camera,
        noise_px,
        pixel_pitch_um,
        t_ref_c,
        free,
        site_deg,
        effects,
        unknown_keys,
    })
}

/// Reference keys of the `[effects]` table.
const EFFECT_REFS: [&str; 9] = [
    "x0_px",
    "y0_px",
    "f_px",
    "fx_over_fy",
    "temp_ref_c",
    "mag_ref",
    "time_ref_s",
    "t0_s",
    "radial_power",
];

/// 1-based line of `key =` in the table `[header]` of a TOML text (of the header when `key` is
/// empty; 0 when not found).
fn table_key_line(text: &str, header: &str, key: &str) -> usize {
    let mut inside = false;
    for (i, l) in text.lines().enumerate() {
        let t = l.trim();
        if t.starts_with('[') {
            let h = t
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim();
            inside = h == header;
            if inside && key.is_empty() {
                return i + 1;
            }
            continue;
        }
        if inside {
            if let Some(rest) = t.strip_prefix(key) {
                if rest.trim_start().starts_with('=') {
                    return i + 1;
                }
            }
        }
    }
    0
}

/// Parses the `[effects]` table of a camera file: the reference values ([`EFFECT_REFS`]) and a
/// sub-table per carried effect, e.g.
///
/// ```toml
/// [effects]
/// x0_px = 512.0        # the bases' principal point and focal length (the diagnosis's)
/// y0_px = 512.0
/// f_px = 2886.5
/// fx_over_fy = 1.0
/// temp_ref_c = 20.0    # needed by the thermal effects
///
/// [effects.pixel_phase_bias]
/// ax = 0.012
/// ay = -0.008
/// bx = 0.0
/// by = 0.0
/// ```
///
/// Parameters are named as the diagnosis reports them ([`crate::diagnose::carried::Carried::param_names`]);
/// the optional static terms (`s0`, `dx0`, `dy0`, `dk1`) default to 0. Refraction takes `A`
/// (radians) and, without a site in the file, the fitted zenith `lat`, `lst0` (radians).
fn parse_effects(
    t: &toml::Table,
    text: &str,
    name: &str,
    site: Option<crate::diagnose::Site>,
) -> Result<crate::diagnose::carried::Carried, Error> {
    use crate::diagnose::carried::{Carried, Refraction, Refs, Term, Zenith};
    use crate::diagnose::effects::Kind;
    use crate::diagnose::Effect;
    let num = |tab: &toml::Table, header: &str, key: &str| -> Result<Option<f64>, Error> {
        let line = || table_key_line(text, header, key);
        match tab.get(key) {
            None => Ok(None),
            Some(toml::Value::Float(f)) if f.is_finite() => Ok(Some(*f)),
            Some(toml::Value::Integer(i)) => Ok(Some(*i as f64)),
            Some(toml::Value::Float(_)) => Err(input_err(name, line(), key, "must be finite")),
            Some(other) => Err(input_err(
                name,
                line(),
                key,
                format!("expected a number, found {}", other.type_str()),
            )),
        }
    };
    let need = |key: &str, why: &str| -> Result<f64, Error> {
        num(t, "effects", key)?.ok_or_else(|| {
            input_err(
                name,
                table_key_line(text, "effects", ""),
                key,
                format!("[effects] needs {key} ({why})"),
            )
        })
    };
    let x0 = need("x0_px", "the principal point the effects were fitted about")?;
    let y0 = need("y0_px", "the principal point the effects were fitted about")?;
    let f = need("f_px", "the focal length the effects were fitted with")?;
    let aspect = num(t, "effects", "fx_over_fy")?.unwrap_or(1.0);
    if !(aspect > 0.0) || !(f > 0.0) {
        return Err(input_err(
            name,
            table_key_line(text, "effects", if f > 0.0 { "fx_over_fy" } else { "f_px" }),
            if f > 0.0 { "fx_over_fy" } else { "f_px" },
            "must be positive",
        ));
    }
    let mut refs = Refs {
        x0,
        y0,
        f,
        aspect,
        temp_c: num(t, "effects", "temp_ref_c")?.unwrap_or(0.0),
        mag: num(t, "effects", "mag_ref")?.unwrap_or(0.0),
        time_s: num(t, "effects", "time_ref_s")?.unwrap_or(0.0),
        t0_s: num(t, "effects", "t0_s")?,
        radial_power: 2,
    };
    let mut out = Carried {
        refs,
        terms: Vec::new(),
        refraction: None,
    };
    for (key, v) in t {
        if EFFECT_REFS.contains(&key.as_str()) {
            continue;
        }
        let header = format!("effects.{key}");
        let line = table_key_line(text, &header, "");
        let Some(effect) = Effect::from_name(key) else {
            return Err(input_err(
                name,
                table_key_line(text, "effects", key).max(line),
                key,
                format!(
                    "'{key}' is neither a reference value ({}) nor an effect of the library",
                    EFFECT_REFS.join(", ")
                ),
            ));
        };
        let toml::Value::Table(et) = v else {
            return Err(input_err(
                name,
                table_key_line(text, "effects", key),
                key,
                format!("expected a table [effects.{key}]"),
            ));
        };
        if !Carried::carries(effect) {
            return Err(input_err(
                name,
                line,
                key,
                format!(
                    "{key} cannot be carried to new frames (the noise goes in noise_px; wrong identifications are rejected by the robust screen; frame scales belong to the diagnosed frames)"
                ),
            ));
        }
        let names: &[&str] = if effect.kind() == Kind::Refraction {
            &["A", "lat", "lst0"]
        } else {
            Carried::param_names(effect)
        };
        for k in et.keys() {
            let known = names.contains(&k.as_str())
                || (effect == Effect::RadialHighOrder && k == "power")
                || (effect == Effect::AtmosphericRefraction
                    && (k == "site_lat_deg" || k == "site_lon_deg"));
            if !known {
                return Err(input_err(
                    name,
                    table_key_line(text, &header, k),
                    k,
                    format!(
                        "[{header}] has no parameter '{k}' (its parameters: {})",
                        names.join(", ")
                    ),
                ));
            }
        }
        let optional = ["s0", "dk1", "dx0", "dy0", "lat", "lst0"];
        let mut values = [0.0; 4];
        for (c, p) in names.iter().enumerate() {
            match num(et, &header, p)? {
                Some(x) => values[c] = x,
                None if optional.contains(p) => {}
                None => return Err(input_err(name, line, p, format!("[{header}] needs {p}"))),
            }
        }
        if effect == Effect::RadialHighOrder {
            let m = num(et, &header, "power")?.ok_or_else(|| {
                input_err(
                    name,
                    line,
                    "power",
                    format!("[{header}] needs power (the m of k r^(2m))"),
                )
            })?;
            if !(1.0..=8.0).contains(&m) || m.fract() != 0.0 {
                return Err(input_err(
                    name,
                    table_key_line(text, &header, "power"),
                    "power",
                    format!("must be an integer from 1 to 8, found {m}"),
                ));
            }
            refs.radial_power = m as u32;
        }
        if effect.kind() == Kind::Refraction {
            // the table's own site (written with the effects), else the camera file's
            let own = match (
                num(et, &header, "site_lat_deg")?,
                num(et, &header, "site_lon_deg")?,
            ) {
                (Some(lat), Some(lon)) if (-90.0..=90.0).contains(&lat) => {
                    Some(crate::diagnose::Site {
                        lat: crate::math::deg2rad(lat),
                        lon: crate::math::deg2rad(lon),
                    })
                }
                (None, None) => None,
                _ => {
                    return Err(input_err(
                        name,
                        table_key_line(text, &header, "site_lat_deg").max(line),
                        "site_lat_deg",
                        format!(
                            "[{header}] needs both site_lat_deg (in [-90, 90]) and site_lon_deg"
                        ),
                    ))
                }
            };
            let zenith = match (et.get("lat"), et.get("lst0"), own.or(site)) {
                (Some(_), Some(_), _) => Zenith::Fitted {
                    lat: values[1],
                    lst0: values[2],
                },
                (None, None, Some(s)) => Zenith::Site(s),
                _ => {
                    return Err(input_err(
                        name,
                        line,
                        "lat",
                        format!("[{header}] needs the fitted zenith (lat and lst0) or a site (site_lat_deg, site_lon_deg)"),
                    ))
                }
            };
            out.refraction = Some(Refraction {
                a: values[0],
                zenith,
            });
        } else {
            out.terms.push(Term { effect, values });
        }
    }
    // the library's order, so a file's order does not change the (commuting) sum's rounding
    out.terms.sort_by_key(|t| t.effect);
    out.refs = refs;
    let needs = out.needs();
    for (need, key, what) in [
        (needs.temp_c, "temp_ref_c", "temperature"),
        (needs.mag, "mag_ref", "magnitude"),
        (needs.time_s, "time_ref_s", "time"),
    ] {
        if let Some(e) = need {
            if num(t, "effects", key)?.is_none()
                && !(key == "time_ref_s" && e == Effect::AtmosphericRefraction.name())
            {
                return Err(input_err(
                    name,
                    table_key_line(text, "effects", ""),
                    key,
                    format!("{e} needs the reference {what} {key} in [effects]"),
                ));
            }
        }
    }
    out.validate().map_err(|e| {
        input_err(
            name,
            table_key_line(text, "effects", ""),
            "effects",
            e.to_string(),
        )
    })?;
    Ok(out)
}

/// Parses a TOML text holding an `[effects]` table (as [`effects_to_toml`] writes it); `name`
/// is used in error messages. Refraction with a site's zenith cannot be read this way (the site
/// is a top-level key of a camera file).
pub fn parse_effects_toml(
    text: &str,
    name: &str,
) -> Result<crate::diagnose::carried::Carried, Error> {
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        let line = e.span().map_or(0, |s| {
            text[..s.start.min(text.len())].matches('\n').count() + 1
        });
        input_err(name, line, "", e.message().to_string())
    })?;
    match table.get("effects") {
        Some(toml::Value::Table(t)) => parse_effects(t, text, name, None),
        _ => Err(input_err(name, 0, "effects", "no [effects] table")),
    }
}

/// The `[effects]` tables of carried effects (the reference values, then a table per effect;
/// `sigmas`: a 1-sigma per parameter of each effect, written as comments).
pub fn effects_to_toml(
    c: &crate::diagnose::carried::Carried,
    sigmas: &[(crate::diagnose::Effect, Vec<(String, f64)>)],
) -> String {
    use crate::diagnose::carried::{Carried, Zenith};
    use crate::diagnose::Effect;
    use std::fmt::Write as _;
    let r = &c.refs;
    let mut s = String::from(
        "\n[effects]\n# the values the effects' bases are taken about (those of the diagnosis)\n",
    );
    let _ = writeln!(
        s,
        "x0_px = {:?}\ny0_px = {:?}\nf_px = {:?}\nfx_over_fy = {:?}",
        r.x0, r.y0, r.f, r.aspect
    );
    let needs = c.needs();
    if needs.temp_c.is_some() {
        let _ = writeln!(s, "temp_ref_c = {:?}", r.temp_c);
    }
    if needs.mag.is_some() {
        let _ = writeln!(s, "mag_ref = {:?}", r.mag);
    }
    if c.terms.iter().any(|t| t.effect == Effect::FocalDriftTime) {
        let _ = writeln!(s, "time_ref_s = {:?}", r.time_s);
    }
    if let (Some(t0), Some(rf)) = (r.t0_s, &c.refraction) {
        if matches!(rf.zenith, Zenith::Fitted { .. }) {
            let _ = writeln!(s, "t0_s = {t0:?}");
        }
    }
    let sigma = |e: Effect, p: &str| {
        sigmas
            .iter()
            .find(|(x, _)| *x == e)
            .and_then(|(_, v)| v.iter().find(|(n, _)| n == p))
            .map(|(_, v)| *v)
    };
    let line = |s: &mut String, e: Effect, p: &str, v: f64| {
        let _ = match sigma(e, p) {
            Some(sg) => writeln!(s, "{p} = {v:?}  # +- {sg:.3e}"),
            None => writeln!(s, "{p} = {v:?}"),
        };
    };
    for t in &c.terms {
        let _ = writeln!(
            s,
            "\n[effects.{}]\n# {}",
            t.effect.name(),
            t.effect.description()
        );
        if t.effect == Effect::RadialHighOrder {
            let _ = writeln!(s, "power = {}", r.radial_power);
        }
        for (k, p) in Carried::param_names(t.effect).iter().enumerate() {
            line(&mut s, t.effect, p, t.values[k]);
        }
    }
    if let Some(rf) = &c.refraction {
        let e = Effect::AtmosphericRefraction;
        let _ = writeln!(
            s,
            "\n[effects.{}]\n# {}; A in radians ({:.2} arcsec)",
            e.name(),
            e.description(),
            rf.a * crate::ARCSEC_PER_RAD
        );
        line(&mut s, e, "A", rf.a);
        if let Zenith::Site(site) = rf.zenith {
            let _ = writeln!(
                s,
                "# the zenith of the site at each frame's time_s (seconds since J2000.0 UT1)\nsite_lat_deg = {:?}\nsite_lon_deg = {:?}",
                crate::math::rad2deg(site.lat),
                crate::math::rad2deg(site.lon)
            );
        }
        if let Zenith::Fitted { lat, lst0 } = rf.zenith {
            let _ = writeln!(
                s,
                "# the fitted zenith: latitude {:.4} deg, sidereal time {:.4} deg at t0_s",
                crate::math::rad2deg(lat),
                crate::math::rad2deg(lst0)
            );
            line(&mut s, e, "lat", lat);
            line(&mut s, e, "lst0", lst0);
        }
    }
    s
}

/// Reads a lens prescription (TOML, see [`parse_prescription`]).
pub fn read_prescription(path: &std::path::Path) -> Result<crate::optics::Prescription, Error> {
    parse_prescription(&read_text_file(path)?, &path.display().to_string())
}

/// Parses a lens prescription:
///
/// ```toml
/// name = "..."; source = "..."
/// wavelength_um = 0.54          # design wavelength
/// t_ref_c = 0.0                 # temperature of the geometry below
/// medium = "vacuum"             # or "air" (with pressure_atm, default 1)
/// housing = "aluminium"         # or housing_cte_per_k = 23.6e-6
/// scale_to_efl_mm = 45.0        # optional: scale the prescription to this focal length
/// refocus = true                # optional: detector at the paraxial focus at t_ref_c
/// focal_mm = 45.0               # optional: f of eq. 12 (default: paraxial EFL)
/// f_number = 1.2                # optional, informational
/// [[surface]]                   # in order; radius_mm = inf (or 0) for a plane
/// radius_mm = 56.2
/// thickness_mm = 8.75           # to the next surface; the last one: to the detector
/// glass = "SF1"                 # glass after the surface; omit for a gap
/// stop = true                   # exactly one surface
/// ```
pub fn parse_prescription(text: &str, name: &str) -> Result<crate::optics::Prescription, Error> {
    use crate::optics::{lens::ALUMINIUM_CTE, Medium, Prescription, SurfaceSpec};
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        let line = e.span().map_or(0, |s| {
            text[..s.start.min(text.len())].matches('\n').count() + 1
        });
        input_err(name, line, "", e.message().to_string())
    })?;
    let num = |t: &toml::Table, key: &str, line: usize| -> Result<Option<f64>, Error> {
        match t.get(key) {
            None => Ok(None),
            Some(toml::Value::Float(f)) if !f.is_nan() => Ok(Some(*f)),
            Some(toml::Value::Integer(i)) => Ok(Some(*i as f64)),
            Some(other) => Err(input_err(
                name,
                line,
                key,
                format!("expected a number, found {}", other.type_str()),
            )),
        }
    };
    let string = |key: &str| -> Result<Option<String>, Error> {
        match table.get(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s.clone())),
            Some(other) => Err(input_err(
                name,
                key_line(text, key),
                key,
                format!("expected a string, found {}", other.type_str()),
            )),
        }
    };
    let wavelength_um = num(&table, "wavelength_um", key_line(text, "wavelength_um"))?
        .ok_or_else(|| input_err(name, 0, "wavelength_um", "required key is missing"))?;
    let t_ref_c = num(&table, "t_ref_c", key_line(text, "t_ref_c"))?.unwrap_or(20.0);
    let medium = match string("medium")?.as_deref() {
        None | Some("vacuum") => Medium::Vacuum,
        Some("air") => Medium::Air {
            p_rel: num(&table, "pressure_atm", key_line(text, "pressure_atm"))?.unwrap_or(1.0),
        },
        Some(other) => {
            return Err(input_err(
                name,
                key_line(text, "medium"),
                "medium",
                format!("unknown medium '{other}' (vacuum or air)"),
            ))
        }
    };
    let housing_cte_per_k = match (num(&table, "housing_cte_per_k", key_line(text, "housing_cte_per_k"))?, string("housing")?.as_deref()) {
        (Some(c), _) => c,
        (None, None | Some("aluminium" | "aluminum")) => ALUMINIUM_CTE,
        (None, Some("titanium")) => 8.6e-6,
        (None, Some("invar")) => 1.2e-6,
        (None, Some(other)) => {
            return Err(input_err(
                name,
                key_line(text, "housing"),
                "housing",
                format!("unknown housing material '{other}' (aluminium, titanium, invar, or give housing_cte_per_k)"),
            ))
        }
    };
    let refocus = match table.get("refocus") {
        None => false,
        Some(toml::Value::Boolean(b)) => *b,
        Some(_) => {
            return Err(input_err(
                name,
                key_line(text, "refocus"),
                "refocus",
                "expected true or false",
            ))
        }
    };
    let Some(toml::Value::Array(surfs)) = table.get("surface") else {
        return Err(input_err(name, 0, "surface", "no [[surface]] tables"));
    };
    // line of the k-th [[surface]] header, for messages
    let surface_lines: Vec<usize> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| l.trim_start().starts_with("[[surface]]"))
        .map(|(i, _)| i + 1)
        .collect();
    let mut surfaces = Vec::with_capacity(surfs.len());
    for (k, v) in surfs.iter().enumerate() {
        let line = surface_lines.get(k).copied().unwrap_or(0);
        let toml::Value::Table(t) = v else {
            return Err(input_err(name, line, "surface", "expected a table"));
        };
        let radius_mm = num(t, "radius_mm", line)?
            .ok_or_else(|| input_err(name, line, "radius_mm", "required key is missing"))?;
        let thickness_mm = num(t, "thickness_mm", line)?
            .ok_or_else(|| input_err(name, line, "thickness_mm", "required key is missing"))?;
        if !thickness_mm.is_finite() || thickness_mm < 0.0 {
            return Err(input_err(
                name,
                line,
                "thickness_mm",
                "must be finite and non-negative",
            ));
        }
        let glass = match t.get("glass") {
            None => None,
            Some(toml::Value::String(g)) if g.eq_ignore_ascii_case("air") || g.is_empty() => None,
            Some(toml::Value::String(g)) => Some(g.clone()),
            Some(_) => return Err(input_err(name, line, "glass", "expected a glass name")),
        };
        let stop = matches!(t.get("stop"), Some(toml::Value::Boolean(true)));
        surfaces.push(SurfaceSpec {
            radius_mm,
            thickness_mm,
            glass,
            stop,
        });
    }
    Ok(Prescription {
        name: string("name")?.unwrap_or_default(),
        source: string("source")?.unwrap_or_default(),
        wavelength_um,
        t_ref_c,
        medium,
        housing_cte_per_k,
        scale_to_efl_mm: num(&table, "scale_to_efl_mm", key_line(text, "scale_to_efl_mm"))?,
        refocus,
        focal_mm: match num(&table, "focal_mm", key_line(text, "focal_mm"))? {
            Some(f) if !(f > 0.0) => {
                return Err(input_err(
                    name,
                    key_line(text, "focal_mm"),
                    "focal_mm",
                    format!("must be positive, found {f}"),
                ))
            }
            f => f,
        },
        f_number: num(&table, "f_number", key_line(text, "f_number"))?,
        surfaces,
    })
}

/// Reads a prescription and builds the lens with the bundled glass catalog; a glass that is not
/// in the catalog is an error naming the file and the surface.
pub fn load_lens(path: &std::path::Path) -> Result<crate::optics::Lens, Error> {
    parse_lens(&read_text_file(path)?, &path.display().to_string())
}

/// [`load_lens`] from the text of a prescription (`name` is the file named in errors).
pub fn parse_lens(text: &str, name: &str) -> Result<crate::optics::Lens, Error> {
    let p = parse_prescription(text, name)?;
    let cat = crate::optics::GlassCatalog::bundled()?;
    let file = name;
    for (k, s) in p.surfaces.iter().enumerate() {
        if let Some(g) = &s.glass {
            if cat.get(g).is_none() {
                let known: Vec<&str> = cat.glasses.iter().map(|g| g.name.as_str()).collect();
                return Err(input_err(
                    file,
                    0,
                    "glass",
                    format!(
                        "surface {}: glass '{g}' is not in the bundled catalog ({})",
                        k + 1,
                        known.join(", ")
                    ),
                ));
            }
        }
    }
    crate::optics::Lens::new(p, &cat).map_err(|e| input_err(file, 0, "", e.to_string()))
}

/// Writes a camera as CAMERA.toml text.
pub fn camera_to_toml(camera: &Camera, noise_px: Option<f64>) -> String {
    let mut s = String::new();
    s.push_str(&format!("model = \"{}\"\n", camera.model.name()));
    s.push_str(&format!(
        "width = {}\nheight = {}\n",
        camera.width, camera.height
    ));
    for p in Param::ALL {
        if camera.has_param(p) {
            s.push_str(&format!("{} = {:e}\n", p.name(), camera.get(p)));
        }
    }
    if let Some(n) = noise_px {
        s.push_str(&format!("noise_px = {n}\n"));
    }
    if camera.temp_c != 0.0 {
        s.push_str(&format!("t_ref_c = {:?}\n", camera.temp_c));
    }
    s
}

/// The camera file text `original` with the values of `camera` (every parameter its model
/// has, `fy_px` for non-square pixels) and the top-level keys of `set` (`(key, TOML value)`,
/// such as `noise_px`) written in: a key the file has keeps its place, its spelling (quoted or
/// bare) and its comment, with the new value; a key it lacks is added after the last top-level
/// key. Everything else (comments, `name`, `focal_mm`, `pixel_pitch_um`, `t_ref_c`, `free`, the
/// site, the `[effects]` tables) stays as it was, so reading the result gives the file's camera
/// with the new values, and read -> write -> read gives the same camera.
///
/// The edit is made on the TOML document itself (`toml_edit`), so any spelling TOML allows is
/// kept. The result is read back and compared with `camera`; should that ever fail (a file
/// that does not parse as TOML, a key that is not a plain value), the camera is written afresh
/// rather than left unreadable or wrong, with a comment that says so.
pub fn update_camera_text(original: &str, camera: &Camera, set: &[(&str, String)]) -> String {
    let mut values: Vec<(String, String)> = Vec::new();
    let has = |key: &str| {
        original
            .parse::<toml::Table>()
            .is_ok_and(|t| t.contains_key(key))
    };
    if camera.model.name() != "radial3" || has("model") {
        values.push(("model".into(), format!("\"{}\"", camera.model.name())));
    }
    for p in Param::ALL {
        if camera.has_param(p) && (p != Param::Fy || !camera.square_pixels) {
            values.push((p.name().into(), format!("{:e}", camera.get(p))));
        }
    }
    if camera.temp_c != 0.0 || has("t_ref_c") {
        values.push(("t_ref_c".into(), format!("{:?}", camera.temp_c)));
    }
    for (k, v) in set {
        values.push(((*k).into(), v.clone()));
    }
    let edited = edit_top_level(original, &values);
    match edited {
        Some(out) if parse_camera(&out, "").is_ok_and(|f| same_camera(&f.camera, camera)) => out,
        _ => {
            let noise = set
                .iter()
                .find(|(k, _)| *k == "noise_px")
                .and_then(|(_, v)| v.parse::<f64>().ok())
                .or_else(|| parse_camera(original, "").ok().and_then(|f| f.noise_px));
            let mut fresh = String::from(
                "# written afresh: the camera file's keys could not be edited in place\n",
            );
            fresh.push_str(&camera_to_toml(camera, noise));
            for (k, v) in set.iter().filter(|(k, _)| *k != "noise_px") {
                fresh.push_str(&format!("{k} = {v}\n"));
            }
            fresh
        }
    }
}

/// `text` with the top-level keys `values` (`(key, TOML value text)`) set: an existing plain
/// value is replaced in place with its decor (the spaces and the comment around it) kept; a
/// missing key is appended to the top-level table. `None` when `text` is not TOML, a value is
/// not a TOML value, or a key names something other than a plain value (a table).
fn edit_top_level(text: &str, values: &[(String, String)]) -> Option<String> {
    let mut doc = text.parse::<toml_edit::DocumentMut>().ok()?;
    let root = doc.as_table_mut();
    for (k, v) in values {
        let mut value = v.parse::<toml_edit::Value>().ok()?;
        match root.get_mut(k) {
            Some(item) => {
                let old = item.as_value()?;
                *value.decor_mut() = old.decor().clone();
                *item = toml_edit::Item::Value(value);
            }
            None => {
                root.insert(k, toml_edit::Item::Value(value));
            }
        }
    }
    let mut out = doc.to_string();
    if !out.ends_with('\n') {
        out.push('\n');
    }
    Some(out)
}

/// Whether two cameras are the same camera: the model, detector, reference temperature and
/// every parameter the model has (`fy_px` only for non-square pixels; a square-pixel camera's
/// unused `fy` slot does not count).
pub fn same_camera(a: &Camera, b: &Camera) -> bool {
    a.model == b.model
        && a.width == b.width
        && a.height == b.height
        && a.square_pixels == b.square_pixels
        && a.temp_c == b.temp_c
        && Param::ALL
            .into_iter()
            .filter(|p| a.has_param(*p) && (*p != Param::Fy || !a.square_pixels))
            .all(|p| a.get(p) == b.get(p))
}

/// A diagnosis dataset as OBS.csv text (all optional columns that any frame has).
pub fn dataset_to_obs_csv(data: &crate::diagnose::Dataset, header_comment: &str) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    for l in header_comment.lines() {
        let _ = writeln!(s, "# {l}");
    }
    s.push_str("frame,star,x_px,y_px,ra_deg,dec_deg,mag,temp_c,time_s\n");
    let opt = |v: Option<f64>, prec: usize| v.map_or(String::new(), |x| format!("{x:.prec$}"));
    for f in &data.frames {
        for st in &f.stars {
            let (ra, dec) = crate::vec_to_radec(&st.inertial);
            let ra = crate::math::rad2deg(ra).rem_euclid(360.0);
            let ra = if ra >= 360.0 { 0.0 } else { ra };
            let _ = writeln!(
                s,
                "{},{},{:.6},{:.6},{:.9},{:.9},{},{},{}",
                f.label,
                st.label,
                st.px.x,
                st.px.y,
                ra,
                crate::math::rad2deg(dec),
                opt(st.mag, 3),
                opt(f.temp_c, 3),
                opt(f.time_s, 3)
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const EFFECTS_CAM: &str = "width = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\nk1 = -4e-9\nnoise_px = 0.1\n";

    fn carried() -> crate::diagnose::carried::Carried {
        use crate::diagnose::carried::{Carried, Refraction, Refs, Term, Zenith};
        use crate::diagnose::Effect;
        let mut refs = Refs::default_for(510.0, 515.0, 2880.0);
        refs.temp_c = 12.5;
        refs.mag = 5.25;
        refs.time_s = 3600.0;
        refs.t0_s = Some(100.0);
        refs.radial_power = 3;
        Carried {
            refs,
            terms: vec![
                Term {
                    effect: Effect::RadialHighOrder,
                    values: [1e-21, 0.0, 0.0, 0.0],
                },
                Term {
                    effect: Effect::ThermalFocal,
                    values: [2e-6, 1e-5, 0.0, 0.0],
                },
                Term {
                    effect: Effect::CentroidMagnitudeBias,
                    values: [0.01, -0.02, 3e-5, 0.0],
                },
                Term {
                    effect: Effect::PixelPhaseBias,
                    values: [0.02, -0.01, 0.003, 0.0],
                },
                Term {
                    effect: Effect::FocalDriftTime,
                    values: [1e-7, 0.0, 0.0, 0.0],
                },
            ],
            refraction: Some(Refraction {
                a: 2.8e-4,
                zenith: Zenith::Fitted {
                    lat: 0.7,
                    lst0: 2.1,
                },
            }),
        }
    }

    #[test]
    fn a_camera_file_updated_keeps_what_was_not_fitted() {
        let original = "# lab values, 2026-03\nname = \"head 2\"\nmodel = \"angle_thermal\"\nwidth = 1024\nheight = 1024\nfocal_mm = 43.3\npixel_pitch_um = 15\nx0_px = 512   # from the lab\ny0_px = 512\nt_ref_c = -40\na3 = 1.0\na6 = 1e-4\nnoise_px = 0.05\n";
        let f = parse_camera(original, "c.toml").unwrap();
        // read -> write -> read: the same camera and the same other fields
        let same = update_camera_text(original, &f.camera, &[]);
        let g = parse_camera(&same, "c.toml").unwrap();
        assert_eq!(g.camera, f.camera);
        assert_eq!(
            (g.noise_px, g.t_ref_c, g.pixel_pitch_um),
            (f.noise_px, f.t_ref_c, f.pixel_pitch_um)
        );
        assert!(
            same.contains("# lab values")
                && same.contains("name = \"head 2\"")
                && same.contains("# from the lab")
        );
        // new values written in, the rest kept
        let mut c = f.camera;
        c.set(Param::X0, 513.25);
        let text = update_camera_text(original, &c, &[("noise_px", "0.07".into())]);
        let h = parse_camera(&text, "c.toml").unwrap();
        assert_eq!(h.camera.get(Param::X0), 513.25);
        assert_eq!(h.camera.temp_c, -40.0);
        assert_eq!(h.noise_px, Some(0.07));
        assert!(text.contains("x0_px = 5.1325e2   # from the lab"), "{text}");
        // effects tables after the top-level keys stay where they are
        let with = format!("{original}\n[effects]\nx0_px = 512\ny0_px = 512\nf_px = 2886.5\n\n[effects.detector_tilt]\ntau_x = 0.001\ntau_y = 0\n");
        let k = parse_camera(
            &update_camera_text(&with, &c, &[("free", "[\"x0_px\"]".into())]),
            "c.toml",
        )
        .unwrap();
        assert_eq!(k.effects, parse_camera(&with, "c.toml").unwrap().effects);
        assert_eq!(k.free, Some(vec![Param::X0]));
    }

    #[test]
    fn a_camera_file_in_another_toml_spelling_is_edited_in_place() {
        let original = "# head 3\nwidth = 1024\nheight = 1024\n\"f_px\" = 2886.5 # lab\nx0_px = 512\ny0_px = 512\nk1 = 1e-9\n\n[site]\nlat_deg = 40.0\nlon_deg = 116.3\n";
        let f = parse_camera(original, "c.toml").unwrap();
        let mut c = f.camera;
        c.set(Param::F, 2890.0);
        let text = update_camera_text(original, &c, &[("noise_px", "0.07".into())]);
        let g = parse_camera(&text, "c.toml").unwrap();
        assert!(same_camera(&g.camera, &c), "{text}");
        assert_eq!((g.noise_px, g.site_deg), (Some(0.07), f.site_deg));
        assert!(
            text.starts_with("# head 3") && text.contains("\"f_px\" = 2.89e3 # lab"),
            "{text}"
        );
        // the new key goes with the top-level keys, before the tables
        assert!(
            text.find("noise_px").unwrap() < text.find("[site]").unwrap(),
            "{text}"
        );
    }

    #[test]
    fn a_camera_text_that_is_not_toml_is_written_afresh() {
        let c = parse_camera(EFFECTS_CAM, "c.toml").unwrap().camera;
        let text = update_camera_text("width = = 3\n", &c, &[("noise_px", "0.07".into())]);
        assert!(text.starts_with("# written afresh"), "{text}");
        let g = parse_camera(&text, "c.toml").unwrap();
        assert!(
            same_camera(&g.camera, &c) && g.noise_px == Some(0.07),
            "{text}"
        );
    }

    #[test]
    fn effects_tables_round_trip() {
        let c = carried();
        let text = format!("{EFFECTS_CAM}{}", effects_to_toml(&c, &[]));
        let f = parse_camera(&text, "c.toml").unwrap();
        assert_eq!(f.effects, Some(c));
        assert!(f.unknown_keys.is_empty(), "{:?}", f.unknown_keys);
    }

    #[test]
    fn effects_tables_with_a_site_round_trip_on_their_own() {
        use crate::diagnose::carried::Zenith;
        let mut c = carried();
        c.refraction = Some(crate::diagnose::carried::Refraction {
            a: 2.8e-4,
            zenith: Zenith::Site(crate::diagnose::Site {
                lat: crate::math::deg2rad(40.0),
                lon: crate::math::deg2rad(-105.25),
            }),
        });
        let text = effects_to_toml(&c, &[]);
        let back = parse_effects_toml(&text, "e.toml").unwrap();
        let Some(Zenith::Site(s)) = back.refraction.map(|r| r.zenith) else {
            panic!("{back:?}");
        };
        approx::assert_relative_eq!(crate::math::rad2deg(s.lat), 40.0, epsilon = 1e-12);
        approx::assert_relative_eq!(crate::math::rad2deg(s.lon), -105.25, epsilon = 1e-12);
    }

    #[test]
    fn effects_tables_errors_name_line_and_field() {
        let c = carried();
        let good = format!("{EFFECTS_CAM}{}", effects_to_toml(&c, &[]));
        let err = |t: &str| parse_camera(t, "c.toml").unwrap_err().to_string();
        // an unknown effect, a misspelled parameter, a missing one, a missing reference
        let t = format!("{good}\n[effects.lens_wobble]\na = 1\n");
        let m = err(&t);
        let line = t.lines().position(|l| l.contains("lens_wobble")).unwrap() + 1;
        assert!(
            m.contains(&format!("c.toml:{line}")) && m.contains("lens_wobble"),
            "{m}"
        );
        let t = good.replace("\nax = ", "\naxx = ");
        let m = err(&t);
        let line = t.lines().position(|l| l.starts_with("axx")).unwrap() + 1;
        assert!(
            m.contains(&format!("c.toml:{line}")) && m.contains("axx"),
            "{m}"
        );
        let t = good.replace("\nbr = ", "\n# br = ");
        assert!(err(&t).contains("needs br"), "{}", err(&t));
        let t = good.replace("\nmag_ref = ", "\n# mag_ref = ");
        assert!(err(&t).contains("mag_ref"), "{}", err(&t));
        // the noise is not carried
        let t = format!("{good}\n[effects.centroid_noise]\nsigma = 1\n");
        assert!(err(&t).contains("cannot be carried"), "{}", err(&t));
        // refraction without a zenith or a site
        let t = good
            .replace("\nlat = ", "\n# lat = ")
            .replace("\nlst0 = ", "\n# lst0 = ");
        assert!(err(&t).contains("site_lat_deg"), "{}", err(&t));
        // a phase bias too large to invert
        let t = good.replace("\nax = 0.02", "\nax = 0.2");
        assert!(err(&t).contains("pixel_phase_bias"), "{}", err(&t));
    }

    #[test]
    fn corrected_observations_need_the_columns_their_effects_use() {
        let c = carried();
        let obs = "frame,x_px,y_px,ra_deg,dec_deg,mag,temp_c,time_s\n1,500,500,120,40,5,10,200\n1,600,400,120.5,40.2,6,10,200\n";
        let o = parse_obs(obs.as_bytes(), "o.csv").unwrap();
        let k = o.corrected(&c, "o.csv").unwrap();
        assert!((k.rows[0].px - o.rows[0].px).norm() > 1e-3);
        assert!((k.rows[0].dec_deg - o.rows[0].dec_deg).abs() > 1e-6);
        let obs = "frame,x_px,y_px,ra_deg,dec_deg,temp_c,time_s\n1,500,500,120,40,10,200\n1,600,400,120.5,40.2,10,200\n";
        let o = parse_obs(obs.as_bytes(), "o.csv").unwrap();
        let m = o.corrected(&c, "o.csv").unwrap_err().to_string();
        assert!(
            m.contains("o.csv:2") && m.contains("mag") && m.contains("centroid_magnitude_bias"),
            "{m}"
        );
    }

    fn msg(r: Result<Observations, Error>) -> String {
        match r {
            Ok(_) => String::from("ok"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn parses_comments_extra_columns_and_order() {
        let t = b"# comment\nframe,star,x_px,y_px,ra_deg,dec_deg,extra\n1,a,10,20,30,40,zz\n# mid\n2,b,11,21,31,41,q\n1,c,12,22,32,42,q\n2,d,13,23,33,43,q\n";
        let o = parse_obs(t, "t.csv").unwrap_or_default();
        assert_eq!(o.rows.len(), 4);
        assert_eq!(o.frame_labels, vec!["1", "2"]);
        assert_eq!(o.frame_rows, vec![vec![0, 2], vec![1, 3]]);
        assert_eq!(o.rows[2].line, 6);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let m = msg(parse_obs(b"frame,x_px,y_px,ra_deg\n", "a.csv"));
        assert!(m.contains("a.csv:1") && m.contains("dec_deg"), "{m}");
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,abc,3,4\n",
            "b.csv",
        ));
        assert!(
            m.contains("b.csv:2") && m.contains("'y_px'") && m.contains("abc"),
            "{m}"
        );
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,2,3,NaN\n",
            "c.csv",
        ));
        assert!(m.contains("c.csv:2") && m.contains("dec_deg"), "{m}");
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,2,400,4\n",
            "d.csv",
        ));
        assert!(
            m.contains("d.csv:2") && m.contains("ra_deg") && m.contains("360"),
            "{m}"
        );
        let m = msg(parse_obs(b"", "e.csv"));
        assert!(m.contains("e.csv") && m.contains("empty"), "{m}");
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,\xff,3,4\n",
            "f.csv",
        ));
        assert!(m.contains("f.csv:2") && m.contains("UTF-8"), "{m}");
        let m = msg(parse_obs(
            b"frame,x_px,y_px,ra_deg,dec_deg\n0,1,2\n",
            "g.csv",
        ));
        assert!(
            m.contains("g.csv:2") && m.contains("expected 5 fields"),
            "{m}"
        );
    }

    #[test]
    fn camera_file_free_list_and_site() {
        let base = "width = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\n";
        let c = parse_camera(
            &format!(
                "{base}free = [\"f\", \"k1\", \"x0_px\"]\nsite_lat_deg = 40\nsite_lon_deg = -105\n"
            ),
            "c.toml",
        )
        .unwrap();
        assert_eq!(c.free, Some(vec![Param::F, Param::K1, Param::X0]));
        assert_eq!(c.site_deg, Some((40.0, -105.0)));
        let m = parse_camera(&format!("{base}\nfree = [\"f\", \"q9\"]\n"), "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("c.toml:7") && m.contains("free") && m.contains("q9"),
            "{m}"
        );
        let m = parse_camera(
            &format!("model = \"pinhole\"\n{base}free = [\"k1\"]\n"),
            "c.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(m.contains("no parameter k1"), "{m}");
        let m = parse_camera(
            &format!("{base}site_lat_deg = 95\nsite_lon_deg = 0\n"),
            "c.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(m.contains("c.toml:6") && m.contains("site_lat_deg"), "{m}");
        let m = parse_camera(&format!("{base}site_lat_deg = 45\n"), "c.toml")
            .unwrap_err()
            .to_string();
        assert!(m.contains("site_lon_deg"), "{m}");
    }

    #[test]
    fn camera_file() {
        let t = "width = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\nk1 = -4e-9\nnoise_px = 0.1\nk_1 = 3\n";
        let c = parse_camera(t, "cam.toml");
        let c = c.unwrap_or_else(|_| CameraFile {
            camera: Camera::new(1.0, 1.0, 1.0, 0.0, 0.0, Model::Pinhole),
            noise_px: None,
            pixel_pitch_um: None,
            t_ref_c: None,
            free: None,
            site_deg: None,
            effects: None,
            unknown_keys: Vec::new(),
        });
        assert_eq!(c.camera.model, Model::Radial3);
        assert_eq!(c.camera.get(Param::K1), -4e-9);
        assert_eq!(c.noise_px, Some(0.1));
        assert_eq!(c.unknown_keys, vec!["k_1".to_string()]);
        let e = parse_camera(
            "width = 1\nheight = 1\nf_px = \"x\"\nx0_px = 0\ny0_px = 0\n",
            "c.toml",
        );
        assert!(
            matches!(&e, Err(Error::Input { line: 3, field, .. }) if field == "f_px"),
            "{e:?}"
        );
        let e = parse_camera(
            "width = 1\nheight = 1\nf_px = 1\nx0_px = 0\ny0_px = 0\nmodel = \"fisheye\"\n",
            "c.toml",
        );
        assert!(
            matches!(&e, Err(Error::Input { line: 6, field, .. }) if field == "model"),
            "{e:?}"
        );
        let e = parse_camera("width = 1\nheight = 1\nx0_px = 0\ny0_px = 0\n", "c.toml");
        assert!(
            matches!(&e, Err(Error::Input { field, .. }) if field == "f_px"),
            "{e:?}"
        );
    }
}

/// Fuzzing of the readers with random and mutated inputs (a fixed number of cases, so it runs
/// in CI): they return a value or an `Error::Input` naming the file, never panic.
#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    const OBS: &str = "# c\nframe,star,x_px,y_px,ra_deg,dec_deg,mag,temp_c,time_s\n0,1,100.5,200.25,10.5,20.25,5.1,-10,0\n0,2,300,400,11,21,6,-10,0\n1,3,500,600,12,22,4.5,5,60\n";
    const CAM: &str = "model = \"brown\"\nwidth = 1024\nheight = 1024\nf_px = 2886.5\nx0_px = 512\ny0_px = 512\nk1 = 1e-9\nnoise_px = 0.05\nfree = [\"f_px\", \"k1\"]\n";

    const CAM_RICH: &str = "# head 2, lab values\nname = \"head 2\"  # the flight spare\nmodel = \"brown\"\n\"width\" = 1024\nheight = 1024\nfocal_mm = 43.3\npixel_pitch_um = 15\nf_px = 2886.5 # fitted\nx0_px = 512\ny0_px = 512\nk1 = 1e-9\np1 = 1e-7\nt_ref_c = -40\nfree = [\"f_px\", \"k1\"]\n\n[site]\nlat_deg = 40.0\nlon_deg = 116.3\n\n[effects]\nx0_px = 512\ny0_px = 512\nf_px = 2886.5\n\n[effects.detector_tilt]\ntau_x = 0.001 # 1-sigma 1e-4\ntau_y = 0\n";

    fn mutate(base: &[u8], edits: &[(usize, u8)], cut: usize) -> Vec<u8> {
        let mut v = base.to_vec();
        for &(i, b) in edits {
            if !v.is_empty() {
                let k = i % v.len();
                v[k] = b;
            }
        }
        v.truncate(cut.min(v.len()));
        v
    }

    fn named(e: &Error) -> bool {
        matches!(e, Error::Input { file, .. } if file == "fuzz")
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn obs_reader_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            if let Err(e) = parse_obs(&bytes, "fuzz") { prop_assert!(named(&e), "{e:?}"); }
        }

        #[test]
        fn mutated_obs_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8), cut in 0usize..400) {
            let b = mutate(OBS.as_bytes(), &edits, cut);
            match parse_obs(&b, "fuzz") {
                Ok(o) => {
                    let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Radial3);
                    let _ = o.check_against(&cam, "fuzz");
                    let _ = o.check_scale(&cam, "fuzz");
                    let _ = o.dataset();
                }
                Err(e) => prop_assert!(named(&e), "{e:?}"),
            }
        }

        #[test]
        fn mutated_camera_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8), cut in 0usize..300) {
            let b = mutate(CAM.as_bytes(), &edits, cut);
            if let Ok(t) = std::str::from_utf8(&b) {
                if let Err(e) = parse_camera(t, "fuzz") { prop_assert!(named(&e), "{e:?}"); }
            }
        }

        /// The camera writer: any camera text that reads, written with new values, reads back
        /// as the new camera with everything else as it was, in place (never afresh); written
        /// with its own camera it reads back the same.
        #[test]
        fn camera_write_round_trip(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in 0usize..600, scale in -1e-4..1e-4f64) {
            let b = mutate(CAM_RICH.as_bytes(), &edits, cut);
            let Ok(text) = std::str::from_utf8(&b) else { return Ok(()) };
            let Ok(f) = parse_camera(text, "fuzz") else { return Ok(()) };
            let same = parse_camera(&update_camera_text(text, &f.camera, &[]), "fuzz");
            prop_assert_eq!(same.as_ref().ok(), Some(&f), "{}", text);
            let mut c = f.camera;
            for p in Param::ALL.into_iter().filter(|p| f.camera.has_param(*p)) {
                c.set(p, c.get(p) * (1.0 + scale));
            }
            if parse_camera(&camera_to_toml(&c, None), "").is_err() {
                return Ok(());
            }
            let out = update_camera_text(text, &c, &[("noise_px", "0.07".into())]);
            prop_assert!(!out.starts_with("# written afresh"), "{}", out);
            let g = parse_camera(&out, "fuzz");
            prop_assert!(g.as_ref().is_ok_and(|g| same_camera(&g.camera, &c)), "{:?}\n{}", g, out);
            let g = g.unwrap();
            prop_assert_eq!(g.noise_px, Some(0.07));
            prop_assert_eq!(
                (&g.free, g.site_deg, &g.effects, g.pixel_pitch_um, g.t_ref_c, &g.unknown_keys),
                (&f.free, f.site_deg, &f.effects, f.pixel_pitch_um, f.t_ref_c, &f.unknown_keys)
            );
        }

        /// The model inverses: any finite parameters and pixel give a value or an error, and a
        /// value maps back.
        #[test]
        fn model_inverses_never_panic(
            model in 0usize..3, k1 in -1e-7..1e-7f64, k2 in -1e-13..1e-13f64, p1 in -1e-6..1e-6f64,
            s1 in -1e-6..1e-6f64, x in -2000.0..3000.0f64, y in -2000.0..3000.0f64,
        ) {
            let m = [Model::Pinhole, Model::Radial3, Model::Brown][model];
            let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, m)
                .with(Param::K1, k1).with(Param::K2, k2).with(Param::P1, p1).with(Param::S1, s1);
            if let Ok(v) = cam.pixel_to_vector(&Vec2::new(x, y)) {
                if let Ok(px) = cam.vector_to_pixel(&v) {
                    prop_assert!((px - Vec2::new(x, y)).norm() < 1e-6 * (1.0 + x.abs() + y.abs()));
                }
            }
        }
    }
}
