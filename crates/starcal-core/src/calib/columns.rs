//! Frames from star rows given as columns: `frame, x_px, y_px, ra_deg, dec_deg[, temp_c]`, the
//! layout of an OBS file (see [`crate::io`]) and of the Python API's arrays.
//!
//! Rows with the same frame label form one [`Frame`], the frames in the order of their labels'
//! first appearance and each frame's stars in row order; rows of a frame need not be
//! consecutive. A frame's temperature is that of its first row with a finite `temp_c`.
//! [`Grouped::rows`] maps each star back to its input row, so that stars left out of a fit
//! (wrong identifications, [`super::robust`]) are reported as rows.
//!
//! Conventions are those of the crate: pixels with the origin at the corner of the first pixel,
//! catalog directions in degrees of right ascension `[0, 360)` and declination `[-90, 90]`
//! ([`radec_deg_to_vec`]).

use super::{scale_mismatch, Frame, StarObs};
use crate::catalog::radec_deg_to_vec;
use crate::diagnose::{DataFrame, Dataset, Star};
use crate::error::num_text;
use crate::{Camera, Error, Vec2};
use alloc::collections::BTreeMap;
use alloc::format;
use alloc::string::ToString;
use alloc::vec::Vec;

/// Star rows as columns of equal length (`temp_c` optional).
#[derive(Debug, Clone, Copy)]
pub struct Columns<'a> {
    /// Frame label of each row.
    pub frame: &'a [i64],
    /// Observed centroid column, pixels.
    pub x_px: &'a [f64],
    /// Observed centroid row, pixels.
    pub y_px: &'a [f64],
    /// Catalog right ascension, degrees.
    pub ra_deg: &'a [f64],
    /// Catalog declination, degrees.
    pub dec_deg: &'a [f64],
    /// Sensor temperature, °C (one per frame is used: its first finite row).
    pub temp_c: Option<&'a [f64]>,
}

/// The frames of [`Columns`], with their labels and the input row of each star.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Grouped {
    /// Frame labels, in order of first appearance.
    pub labels: Vec<i64>,
    /// One frame per label.
    pub frames: Vec<Frame>,
    /// `rows[k][j]`: the input row of star `j` of frame `k`.
    pub rows: Vec<Vec<usize>>,
}

impl Columns<'_> {
    /// A star twice in one frame: the same pixel, or the same catalog star (as the OBS.csv
    /// reader refuses them), named by its second row.
    fn check_duplicates(&self, g: &Grouped) -> Result<(), Error> {
        let repeat = |rows: &[usize], key: &dyn Fn(usize) -> (u64, u64)| {
            let mut keyed: Vec<((u64, u64), usize)> = rows.iter().map(|&i| (key(i), i)).collect();
            keyed.sort_unstable();
            keyed
                .windows(2)
                .find(|w| w[0].0 == w[1].0)
                .map(|w| (w[0].1.min(w[1].1), w[0].1.max(w[1].1)))
        };
        for (k, rows) in g.rows.iter().enumerate() {
            let label = g.labels[k];
            if let Some((a, b)) =
                repeat(rows, &|i| (self.x_px[i].to_bits(), self.y_px[i].to_bits()))
            {
                return Err(Error::Row {
                    row: b,
                    field: "x_px",
                    message: format!(
                        "frame {label} has this pixel already in row {a} (duplicated row?)"
                    ),
                });
            }
            if let Some((a, b)) = repeat(rows, &|i| {
                (self.ra_deg[i].to_bits(), self.dec_deg[i].to_bits())
            }) {
                return Err(Error::Row {
                    row: b,
                    field: "ra_deg",
                    message: format!(
                        "frame {label} has this catalog star already in row {a} (one star identified twice)"
                    ),
                });
            }
        }
        Ok(())
    }

    /// Groups the rows into frames.
    ///
    /// # Errors
    /// [`Error::LengthMismatch`] when the columns differ in length (against `frame`);
    /// [`Error::Row`] for a pixel that is not finite, a right ascension outside `[0, 360)` or
    /// a declination outside `[-90, 90]` degrees (also NaN and infinities).
    pub fn group(&self) -> Result<Grouped, Error> {
        let n = self.frame.len();
        for len in [
            self.x_px.len(),
            self.y_px.len(),
            self.ra_deg.len(),
            self.dec_deg.len(),
            self.temp_c.map_or(n, <[f64]>::len),
        ] {
            if len != n {
                return Err(Error::LengthMismatch {
                    expected: n,
                    got: len,
                });
            }
        }
        let mut out = Grouped::default();
        let mut index: BTreeMap<i64, usize> = BTreeMap::new();
        // rows of a frame are usually consecutive: the previous row's frame is tried first
        let mut last: Option<(i64, usize)> = None;
        for i in 0..n {
            let (ra, dec) = (self.ra_deg[i], self.dec_deg[i]);
            if !(0.0..360.0).contains(&ra) {
                return Err(Error::Row {
                    row: i,
                    field: "ra_deg",
                    message: format!("{} is outside [0, 360) degrees", num_text(ra)),
                });
            }
            if !(-90.0..=90.0).contains(&dec) {
                return Err(Error::Row {
                    row: i,
                    field: "dec_deg",
                    message: format!("{} is outside [-90, 90] degrees", num_text(dec)),
                });
            }
            for (field, v) in [("x_px", self.x_px[i]), ("y_px", self.y_px[i])] {
                if !v.is_finite() {
                    return Err(Error::Row {
                        row: i,
                        field,
                        message: format!("{} is not a finite number", num_text(v)),
                    });
                }
            }
            let label = self.frame[i];
            let k = match last {
                Some((l, k)) if l == label => k,
                _ => *index.entry(label).or_insert_with(|| {
                    out.labels.push(label);
                    out.frames.push(Frame::default());
                    out.rows.push(Vec::new());
                    out.labels.len() - 1
                }),
            };
            last = Some((label, k));
            let f = &mut out.frames[k];
            f.stars.push(StarObs {
                px: Vec2::new(self.x_px[i], self.y_px[i]),
                inertial: radec_deg_to_vec(ra, dec),
            });
            if let Some(t) = self.temp_c {
                if t[i].is_finite() {
                    if let Some(what) = crate::ranges::problem("temp_c", t[i]) {
                        return Err(Error::Row {
                            row: i,
                            field: "temp_c",
                            message: format!("{} is {what}", num_text(t[i])),
                        });
                    }
                    if f.temp_c.is_none() {
                        f.temp_c = Some(t[i]);
                    }
                }
            }
            out.rows[k].push(i);
        }
        self.check_duplicates(&out)?;
        Ok(out)
    }
}

impl Grouped {
    /// The units check of a calibration: in every frame of three or more stars the catalog's
    /// interstar angles and the image's through `camera` agree within a factor 1.5
    /// ([`crate::calib::scale_ratio`]). Right ascension and declination in radians (a catalog 57 times too
    /// compact), a focal length in the wrong unit or pixels of another camera fail here instead
    /// of producing a silently wrong calibration.
    ///
    /// # Errors
    /// [`Error::Row`] naming the first row of the offending frame and `ra_deg`.
    pub fn check_scale(&self, camera: &Camera) -> Result<(), Error> {
        for ((label, frame), rows) in self.labels.iter().zip(&self.frames).zip(&self.rows) {
            if let Some(m) = scale_mismatch(camera, frame) {
                return Err(Error::Row {
                    row: rows.first().copied().unwrap_or(0),
                    field: "ra_deg",
                    message: format!(
                        "frame {label}: the catalog's interstar angles are {m:.3} times those of the image through the camera (ra_deg/dec_deg in radians, or another sensor's camera?)"
                    ),
                });
            }
        }
        Ok(())
    }

    /// Checks every pixel against the detector of `camera` (`[0, width] x [0, height]`), as the
    /// CLI checks an OBS file.
    ///
    /// # Errors
    /// [`Error::Row`] naming the first pixel outside and its column.
    pub fn check_detector(&self, camera: &Camera) -> Result<(), Error> {
        for (frame, rows) in self.frames.iter().zip(&self.rows) {
            for (s, &row) in frame.stars.iter().zip(rows) {
                if let Some((field, message)) = off_detector(camera, &s.px) {
                    return Err(Error::Row {
                        row,
                        field,
                        message,
                    });
                }
            }
        }
        Ok(())
    }

    /// The frames as a diagnosis dataset, with each star's magnitude from `mag` and each
    /// frame's time (the mean of its rows' finite `time_s`) when those per-row columns are
    /// given (NaN: not known); frames labelled by their label, stars by their input row
    /// (`row12`).
    pub fn dataset(&self, mag: Option<&[f64]>, time_s: Option<&[f64]>) -> Dataset {
        let finite = |col: Option<&[f64]>, i: usize| col.map(|c| c[i]).filter(|v| v.is_finite());
        Dataset {
            frames: self
                .frames
                .iter()
                .zip(&self.rows)
                .zip(&self.labels)
                .map(|((fr, rows), label)| {
                    let times: Vec<f64> = rows.iter().filter_map(|&i| finite(time_s, i)).collect();
                    DataFrame {
                        label: label.to_string(),
                        stars: fr
                            .stars
                            .iter()
                            .zip(rows)
                            .map(|(st, &i)| Star {
                                px: st.px,
                                inertial: st.inertial,
                                mag: finite(mag, i),
                                label: format!("row{i}"),
                            })
                            .collect(),
                        temp_c: fr.temp_c,
                        time_s: (!times.is_empty())
                            .then(|| times.iter().sum::<f64>() / times.len() as f64),
                    }
                })
                .collect(),
        }
    }

    /// The input rows of the stars flagged in `flags` (`[frame][star]`, as
    /// [`super::RobustResult::rejected`]), in increasing order.
    pub fn flagged_rows(&self, flags: &[Vec<bool>]) -> Vec<usize> {
        let mut out: Vec<usize> = self
            .rows
            .iter()
            .zip(flags)
            .flat_map(|(rows, f)| rows.iter().zip(f).filter(|(_, &b)| b).map(|(&r, _)| r))
            .collect();
        out.sort_unstable();
        out
    }
}

/// The first coordinate of `px` outside the detector of `camera` (`[0, width] x [0, height]`):
/// its column and what is wrong, the one test of the OBS reader's and [`Grouped`]'s checks.
pub(crate) fn off_detector(
    camera: &Camera,
    px: &Vec2,
) -> Option<(&'static str, alloc::string::String)> {
    [
        ("x_px", px.x, camera.width, "width"),
        ("y_px", px.y, camera.height, "height"),
    ]
    .into_iter()
    .find(|(_, v, size, _)| !(0.0..=*size).contains(v))
    .map(|(field, v, size, what)| {
        (
            field,
            format!("{} is outside the detector ({what} {size})", num_text(v)),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Model;
    use alloc::vec;

    fn cols<'a>(frame: &'a [i64], ra: &'a [f64], temp: Option<&'a [f64]>) -> Columns<'a> {
        Columns {
            frame,
            x_px: &[1.0, 2.0, 3.0, 4.0][..frame.len()],
            y_px: &[5.0, 6.0, 7.0, 8.0][..frame.len()],
            ra_deg: ra,
            dec_deg: &[0.0, 10.0, 20.0, -30.0][..frame.len()],
            temp_c: temp,
        }
    }

    #[test]
    fn groups_by_label_in_order_of_appearance() {
        let g = cols(
            &[7, 3, 7, 3],
            &[0.0, 90.0, 180.0, 359.0],
            Some(&[f64::NAN, 1.0, 20.0, 2.0]),
        )
        .group()
        .unwrap();
        assert_eq!(g.labels, vec![7, 3]);
        assert_eq!(g.rows, vec![vec![0, 2], vec![1, 3]]);
        assert_eq!(g.frames[0].stars[1].px, Vec2::new(3.0, 7.0));
        // first finite temperature of the frame
        assert_eq!(g.frames[0].temp_c, Some(20.0));
        assert_eq!(g.frames[1].temp_c, Some(1.0));
        let v = radec_deg_to_vec(90.0, 10.0);
        assert_eq!(g.frames[1].stars[0].inertial, v);
        assert_eq!(
            g.flagged_rows(&[vec![false, true], vec![true, false]]),
            vec![1, 2]
        );
    }

    #[test]
    fn dataset_of_the_frames_and_without_flagged_stars() {
        let g = cols(&[7, 3, 7, 3], &[0.0, 90.0, 180.0, 359.0], None)
            .group()
            .unwrap();
        let mag = [1.0, f64::NAN, 3.0, 4.0];
        let time = [10.0, f64::NAN, 20.0, 5.0];
        let d = g.dataset(Some(&mag), Some(&time));
        assert_eq!(d.frames.len(), 2);
        assert_eq!(d.frames[0].label, "7");
        assert_eq!(d.frames[0].stars[1].label, "row2");
        assert_eq!(d.frames[1].stars[0].mag, None);
        assert_eq!(d.frames[0].stars[1].mag, Some(3.0));
        // the mean of the frame's finite times
        assert_eq!(d.frames[0].time_s, Some(15.0));
        assert_eq!(d.frames[1].time_s, Some(5.0));
        assert_eq!(d.calib_frames(), g.frames);
        assert_eq!(g.dataset(None, None).frames[0].time_s, None);
        // a frame left with no star is dropped; the others keep their label and time
        let w = d.without(&[vec![true, true], vec![false, true]]);
        assert_eq!(w.frames.len(), 1);
        assert_eq!(w.frames[0].label, "3");
        assert_eq!(w.frames[0].stars.len(), 1);
        assert_eq!(w.frames[0].stars[0].label, "row1");
        assert_eq!(w.frames[0].time_s, Some(5.0));
        assert_eq!(d.without(&[]), d);
    }

    #[test]
    fn bad_rows_are_named() {
        let e = cols(&[0, 0], &[1.0, 400.0], None).group().unwrap_err();
        assert!(matches!(
            e,
            Error::Row {
                row: 1,
                field: "ra_deg",
                ..
            }
        ));
        let e = cols(&[0, 0], &[1.0, f64::NAN], None).group().unwrap_err();
        assert!(matches!(e, Error::Row { row: 1, .. }));
        let mut c = cols(&[0, 0], &[1.0, 2.0], None);
        c.y_px = &[1.0, f64::INFINITY];
        let e = c.group().unwrap_err();
        assert!(matches!(
            e,
            Error::Row {
                row: 1,
                field: "y_px",
                ..
            }
        ));
        let cam = Camera::new(4.0, 6.5, 100.0, 2.0, 3.0, Model::Pinhole);
        c.y_px = &[1.0, 7.0];
        let g = c.group().unwrap();
        assert_eq!(
            g.check_detector(&cam).unwrap_err().to_string(),
            "row 1, field 'y_px': 7 is outside the detector (height 6.5)"
        );
        c.y_px = &[1.0, 6.0];
        c.group().unwrap().check_detector(&cam).unwrap();
        let mut c = cols(&[0, 0], &[1.0, 2.0], None);
        c.y_px = &[1.0];
        assert_eq!(
            c.group().unwrap_err(),
            Error::LengthMismatch {
                expected: 2,
                got: 1
            }
        );
    }

    #[test]
    fn radians_fail_the_units_check() {
        let cam = Camera::new(1024.0, 1024.0, 2886.5, 512.0, 512.0, Model::Pinhole);
        let px = [
            Vec2::new(100.0, 100.0),
            Vec2::new(900.0, 150.0),
            Vec2::new(500.0, 800.0),
            Vec2::new(200.0, 700.0),
        ];
        let (mut ra, mut dec) = (Vec::new(), Vec::new());
        for p in &px {
            let (a, d) = crate::vec_to_radec(&cam.pixel_to_vector(p).unwrap());
            ra.push(crate::math::rad2deg(a));
            dec.push(crate::math::rad2deg(d));
        }
        let (x, y): (Vec<f64>, Vec<f64>) = px.iter().map(|p| (p.x, p.y)).unzip();
        let frame = [4i64; 4];
        let mut c = Columns {
            frame: &frame,
            x_px: &x,
            y_px: &y,
            ra_deg: &ra,
            dec_deg: &dec,
            temp_c: None,
        };
        c.group().unwrap().check_scale(&cam).unwrap();
        let ra_rad: Vec<f64> = ra.iter().map(|a| a.to_radians()).collect();
        let dec_rad: Vec<f64> = dec.iter().map(|a| a.to_radians()).collect();
        c.ra_deg = &ra_rad;
        c.dec_deg = &dec_rad;
        let e = c.group().unwrap().check_scale(&cam).unwrap_err();
        assert!(matches!(
            e,
            Error::Row {
                row: 0,
                field: "ra_deg",
                ..
            }
        ));
        assert!(e.to_string().contains("radians"), "{e}");
    }
}
