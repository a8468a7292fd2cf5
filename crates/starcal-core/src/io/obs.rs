//! OBS.csv: observations, one identified star per row, grouped by frame.
//!
//! Comma-separated, one identified star per row, a header row naming the columns. Lines starting
//! with `#` (after optional blanks) and blank lines are ignored. Required columns:
//! `frame, x_px, y_px, ra_deg, dec_deg`; optional: `star, mag, temp_c, time_s`; other columns
//! are ignored. `frame` is any label; rows of one frame need not be contiguous. Pixels follow the
//! crate's pixel convention; `ra_deg` must lie in `[0, 360)` and `dec_deg` in `[-90, 90]`
//! (apparent places, degrees).
//!

use super::input_err;
use crate::calib::{Frame, StarObs};
use crate::catalog::radec_deg_to_vec;
use crate::error::short;
use crate::{Camera, Error, Vec2};
use std::string::{String, ToString};
use std::vec::Vec;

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

/// Reads an OBS.csv file.
pub fn read_obs(path: &std::path::Path) -> Result<Observations, Error> {
    let name = path.display().to_string();
    let bytes =
        std::fs::read(path).map_err(|e| input_err(&name, 0, "", format!("cannot read: {e}")))?;
    parse_obs(&bytes, &name)
}

/// Parses OBS.csv content; `name` is used in error messages. The table is read by
/// [`super::csv::Table`].
pub fn parse_obs(bytes: &[u8], name: &str) -> Result<Observations, Error> {
    let table = super::csv::Table::parse(bytes, name)?;
    for req in REQUIRED {
        if !table.header().iter().any(|h| h == req) {
            return Err(table.missing(req));
        }
    }
    let mut col = [None; 9];
    for (k, c) in [
        "frame", "x_px", "y_px", "ra_deg", "dec_deg", "star", "mag", "temp_c", "time_s",
    ]
    .iter()
    .enumerate()
    {
        col[k] = table.column(c)?;
    }
    let need = |k: usize| col[k].ok_or_else(|| table.missing(REQUIRED[k]));
    let (c_frame, c_x, c_y, c_ra, c_dec) = (need(0)?, need(1)?, need(2)?, need(3)?, need(4)?);
    let mut obs = Observations::default();
    // frame label -> index (a long on-orbit file has many frames)
    let mut frame_index = std::collections::HashMap::<String, usize>::new();
    for rec in table.records() {
        let rec = rec?;
        let lineno = rec.line;
        let Some(frame) = rec.text(Some(c_frame)).map(ToString::to_string) else {
            return Err(rec.error("frame", "required value is empty"));
        };
        let x = rec.required(c_x, "x_px")?;
        let y = rec.required(c_y, "y_px")?;
        let ra = rec.required(c_ra, "ra_deg")?;
        let dec = rec.required(c_dec, "dec_deg")?;
        if !(0.0..360.0).contains(&ra) {
            return Err(rec.error("ra_deg", format!("{ra} is outside [0, 360) degrees")));
        }
        if !(-90.0..=90.0).contains(&dec) {
            return Err(rec.error("dec_deg", format!("{dec} is outside [-90, 90] degrees")));
        }
        let row = ObsRow {
            line: lineno,
            frame: frame.clone(),
            star: rec.text(col[5]).map(ToString::to_string),
            px: Vec2::new(x, y),
            ra_deg: ra,
            dec_deg: dec,
            mag: rec.number(col[6], "mag")?,
            temp_c: rec.number(col[7], "temp_c")?,
            time_s: rec.number(col[8], "time_s")?,
        };
        for (label, v) in [
            ("mag", row.mag),
            ("temp_c", row.temp_c),
            ("time_s", row.time_s),
        ] {
            if let Some(what) = v.and_then(|v| crate::ranges::problem(label, v)) {
                return Err(rec.error(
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
