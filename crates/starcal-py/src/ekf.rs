//! `Ekf`: the on-orbit filter of seed 000, frame by frame or a batch at once.

use crate::camera::PyCamera;
use crate::errors::{detach, err, shape_err, StarcalError};
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use starcal_core::catalog::radec_deg_to_vec;
use starcal_core::{Camera as CoreCamera, Error, Model, Param, Vec2, Vec3};

/// An [`starcal_core::ekf::EkfState`] in a pickle: `x, p, l_info, y_info, frames` and the
/// health `(nis_mean, locked_frames, divergences, resets)`.
pub(crate) type PyEkfState = (
    [f64; 7],
    [[f64; 7]; 7],
    [[f64; 7]; 7],
    [[f64; 7]; 7],
    usize,
    (f64, usize, usize, usize),
);

/// What a pickled filter holds: camera, `centroid_sigma_rad, p0_sigma, q_sigma, form, gate`
/// and the state.
pub(crate) type EkfReduce = (
    PyCamera,
    f64,
    [f64; 7],
    [f64; 7],
    &'static str,
    f64,
    PyEkfState,
);

/// A star of an EKF frame (row `row`) from its pixel and catalog right ascension and
/// declination (degrees), checked as every reader of catalog columns checks them.
pub(crate) fn ekf_star(
    row: usize,
    x_px: f64,
    y_px: f64,
    ra_deg: f64,
    dec_deg: f64,
) -> PyResult<starcal_core::ekf::EkfStar> {
    if let Some((field, what)) = starcal_core::catalog::radec_deg_problem(ra_deg, dec_deg) {
        let v = if field == "ra_deg" { ra_deg } else { dec_deg };
        return Err(err(Error::Row {
            row,
            field,
            message: format!("{v} is {what}"),
        }));
    }
    Ok(starcal_core::ekf::EkfStar {
        px: Vec2::new(x_px, y_px),
        inertial: radec_deg_to_vec(ra_deg, dec_deg),
    })
}

/// Maximum stars per frame of the Python EKF.
pub(crate) const PY_EKF_MAX: usize = 32;

/// The on-orbit EKF of seed 000 (fixed size, at most 32 stars per frame).
#[pyclass(module = "starcal._starcal", name = "Ekf", from_py_object)]
#[derive(Clone)]
pub struct PyEkf {
    pub(crate) inner: starcal_core::ekf::Ekf<PY_EKF_MAX>,
    pub(crate) camera: CoreCamera,
}

impl PyEkf {
    /// The settings of `Ekf(...)` before the sigmas (the default ones), checking the camera and
    /// the form.
    pub(crate) fn config(
        camera: &PyCamera,
        centroid_sigma_rad: f64,
        form: &str,
        gate: f64,
    ) -> PyResult<starcal_core::ekf::EkfConfig> {
        use starcal_core::ekf::{EkfConfig, UpdateForm};
        if camera.inner.model != Model::AngleThermal {
            return Err(PyValueError::new_err(
                "the EKF needs a camera with model='angle_thermal'",
            ));
        }
        if camera.carried().is_some() {
            return Err(PyValueError::new_err(
                "the camera carries effects, which Ekf does not apply: pass camera.without_effects() and pixels from camera.to_camera_pixels(...)",
            ));
        }
        let form = match form {
            "joseph" => UpdateForm::SequentialJoseph,
            "information" => UpdateForm::Information,
            other => {
                return Err(PyValueError::new_err(format!(
                    "form must be 'joseph' or 'information', got '{other}'"
                )))
            }
        };
        Ok(EkfConfig {
            centroid_sigma_rad,
            gate,
            form,
            ..EkfConfig::default()
        })
    }

    /// The filter with settings `cfg`, started at the camera's a1..a7.
    pub(crate) fn with_config(
        camera: &PyCamera,
        cfg: starcal_core::ekf::EkfConfig,
    ) -> PyResult<Self> {
        let x0: [f64; 7] = core::array::from_fn(|k| camera.inner.get(Param::ANGLE[k]));
        Ok(Self {
            inner: starcal_core::ekf::Ekf::new(x0, cfg).map_err(err)?,
            camera: camera.inner,
        })
    }
}

#[pymethods]
impl PyEkf {
    /// Ekf(camera, centroid_sigma_rad, p0_sigma=None, q_sigma=None, form="joseph", gate=25):
    /// starts at the camera's a1..a7.
    #[new]
    #[pyo3(signature = (camera, centroid_sigma_rad, p0_sigma=None, q_sigma=None, form="joseph", gate=25.0))]
    pub(crate) fn new(
        camera: &PyCamera,
        centroid_sigma_rad: f64,
        p0_sigma: Option<PyReadonlyArray1<'_, f64>>,
        q_sigma: Option<PyReadonlyArray1<'_, f64>>,
        form: &str,
        gate: f64,
    ) -> PyResult<Self> {
        let seven = |name: &str, a: &PyReadonlyArray1<'_, f64>| -> PyResult<[f64; 7]> {
            let v = a.as_array();
            if v.len() != 7 {
                return Err(shape_err(name, "(7,)", v.shape()));
            }
            Ok(core::array::from_fn(|k| v[k]))
        };
        let mut cfg = Self::config(camera, centroid_sigma_rad, form, gate)?;
        if let Some(p) = &p0_sigma {
            cfg.p0_sigma = seven("p0_sigma", p)?;
        }
        if let Some(q) = &q_sigma {
            cfg.q_sigma = seven("q_sigma", q)?;
        }
        Self::with_config(camera, cfg)
    }

    /// The filter from the fields of `__reduce__` (unpickling): its settings and [`EkfState`].
    #[staticmethod]
    #[allow(
        clippy::large_types_passed_by_value,
        reason = "pyo3 extracts arguments by value"
    )]
    pub(crate) fn _restore(
        camera: PyCamera,
        centroid_sigma_rad: f64,
        p0_sigma: [f64; 7],
        q_sigma: [f64; 7],
        form: &str,
        gate: f64,
        state: PyEkfState,
    ) -> PyResult<Self> {
        use starcal_core::ekf::{EkfState, Health};
        let mut cfg = Self::config(&camera, centroid_sigma_rad, form, gate)?;
        cfg.p0_sigma = p0_sigma;
        cfg.q_sigma = q_sigma;
        let mut f = Self::with_config(&camera, cfg)?;
        let (x, p, l_info, y_info, frames, (nis_mean, locked_frames, divergences, resets)) = state;
        f.inner
            .restore(&EkfState {
                x,
                p,
                l_info,
                y_info,
                frames,
                health: Health {
                    nis_mean,
                    locked_frames,
                    divergences,
                    resets,
                },
            })
            .map_err(err)?;
        Ok(f)
    }

    /// Pickling: the settings and the whole state, so that a restored filter continues bit for
    /// bit.
    pub(crate) fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, EkfReduce)> {
        use starcal_core::ekf::UpdateForm;
        let f = slf.borrow();
        let c = f.inner.config();
        let s = f.inner.state();
        let h = s.health;
        let form = match c.form {
            UpdateForm::SequentialJoseph => "joseph",
            UpdateForm::Information => "information",
        };
        Ok((
            slf.get_type().getattr("_restore")?,
            (
                PyCamera::plain(f.camera),
                c.centroid_sigma_rad,
                c.p0_sigma,
                c.q_sigma,
                form,
                c.gate,
                (
                    s.x,
                    s.p,
                    s.l_info,
                    s.y_info,
                    s.frames,
                    (h.nis_mean, h.locked_frames, h.divergences, h.resets),
                ),
            ),
        ))
    }

    /// Processes one frame: pixels x_px, y_px (N,), catalog ra_deg, dec_deg (N,), temperature.
    /// Returns a dict with pairs_used, pairs_rejected, nis, rms_before_arcsec.
    pub(crate) fn update<'py>(
        &mut self,
        py: Python<'py>,
        x_px: PyReadonlyArray1<'_, f64>,
        y_px: PyReadonlyArray1<'_, f64>,
        ra_deg: PyReadonlyArray1<'_, f64>,
        dec_deg: PyReadonlyArray1<'_, f64>,
        temp_c: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        use starcal_core::ekf::EkfStar;
        let (x, y, r, d) = (
            x_px.as_array(),
            y_px.as_array(),
            ra_deg.as_array(),
            dec_deg.as_array(),
        );
        let n = x.len();
        if y.len() != n || r.len() != n || d.len() != n {
            return Err(PyValueError::new_err(
                "x_px, y_px, ra_deg, dec_deg must have the same length",
            ));
        }
        // a frame of more stars than the filter's N: interleaved groups (`update_many`)
        let cam = self.camera;
        let rep = if n <= PY_EKF_MAX {
            let mut stars = [EkfStar {
                px: Vec2::zeros(),
                inertial: Vec3::z(),
            }; PY_EKF_MAX];
            for i in 0..n {
                stars[i] = ekf_star(i, x[i], y[i], r[i], d[i])?;
            }
            self.inner.update(&cam, &stars[..n], temp_c)
        } else {
            let stars: Vec<EkfStar> = (0..n)
                .map(|i| ekf_star(i, x[i], y[i], r[i], d[i]))
                .collect::<PyResult<_>>()?;
            self.inner.update_many(&cam, &stars, temp_c)
        }
        .map_err(err)?;
        let out = PyDict::new(py);
        out.set_item("pairs_used", rep.pairs_used)?;
        out.set_item("pairs_rejected", rep.pairs_rejected)?;
        out.set_item("nis", rep.nis)?;
        out.set_item(
            "rms_before_arcsec",
            rep.rms_before * starcal_core::ARCSEC_PER_RAD,
        )?;
        Ok(out)
    }

    /// Processes many frames in one call (the batch form of `update`, GIL released): rows of
    /// stars with their frame id (M,), pixels, catalog ra_deg, dec_deg (M,) and temp_c (M,);
    /// the rows of a frame are consecutive and its temperature is that of its first row. Returns
    /// a dict of arrays, one entry per frame: frame, pairs_used, pairs_rejected, nis,
    /// rms_before_arcsec, and x, sigma (F, 7) after each frame. On an error the frames before it
    /// stay applied and the error names the frame.
    #[allow(
        clippy::too_many_arguments,
        reason = "the Python signature: one argument per column and option"
    )]
    pub(crate) fn update_batch<'py>(
        &mut self,
        py: Python<'py>,
        frame: PyReadonlyArray1<'_, i64>,
        x_px: PyReadonlyArray1<'_, f64>,
        y_px: PyReadonlyArray1<'_, f64>,
        ra_deg: PyReadonlyArray1<'_, f64>,
        dec_deg: PyReadonlyArray1<'_, f64>,
        temp_c: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        use starcal_core::ekf::{EkfStar, FrameEstimate, FrameSpan, UpdateReport};
        let (fr, x, y, r, d, t) = (
            frame.as_array(),
            x_px.as_array(),
            y_px.as_array(),
            ra_deg.as_array(),
            dec_deg.as_array(),
            temp_c.as_array(),
        );
        let m = fr.len();
        if [x.len(), y.len(), r.len(), d.len(), t.len()] != [m; 5] {
            return Err(PyValueError::new_err(
                "frame, x_px, y_px, ra_deg, dec_deg, temp_c must have the same length",
            ));
        }
        // frames as runs of equal ids; an id seen again later is an error (unsorted rows)
        let mut runs: Vec<(i64, usize, usize)> = Vec::new();
        let mut seen = std::collections::HashSet::new();
        for i in 0..m {
            match runs.last_mut() {
                Some(last) if last.0 == fr[i] => last.2 = i + 1,
                _ => {
                    if !seen.insert(fr[i]) {
                        return Err(PyValueError::new_err(format!(
                            "row {i}: frame {} appears again after other frames (the rows of a frame must be consecutive)",
                            fr[i]
                        )));
                    }
                    runs.push((fr[i], i, i + 1));
                }
            }
        }
        let stars: Vec<EkfStar> = (0..m)
            .map(|i| ekf_star(i, x[i], y[i], r[i], d[i]))
            .collect::<PyResult<_>>()?;
        let spans: Vec<FrameSpan> = runs
            .iter()
            .map(|run| FrameSpan {
                start: run.1,
                end: run.2,
                temp_c: t[run.1],
            })
            .collect();
        let cam = self.camera;
        let ekf = &mut self.inner;
        // the filter over the frames in one call of the core, its output in place
        let (est, failed) = detach(py, || {
            let mut est = vec![FrameEstimate::default(); spans.len()];
            let failed = ekf.filter_inplace(&cam, &stars, &spans, &mut est).err();
            (est, failed)
        })?;
        if let Some(e) = failed {
            return Err(StarcalError::new_err(format!(
                "frame {}: {}",
                runs[e.frame].0, e.error
            )));
        }
        let nf = est.len();
        let out = PyDict::new(py);
        let ids: Array1<i64> = runs.iter().map(|run| run.0).collect();
        out.set_item("frame", ids.into_pyarray(py))?;
        let col = |f: &dyn Fn(&UpdateReport) -> f64| -> Array1<f64> {
            est.iter().map(|e| f(&e.report)).collect()
        };
        let used: Array1<i64> = est.iter().map(|e| e.report.pairs_used as i64).collect();
        let rejected: Array1<i64> = est.iter().map(|e| e.report.pairs_rejected as i64).collect();
        out.set_item("pairs_used", used.into_pyarray(py))?;
        out.set_item("pairs_rejected", rejected.into_pyarray(py))?;
        out.set_item("nis", col(&|r| r.nis).into_pyarray(py))?;
        out.set_item(
            "rms_before_arcsec",
            col(&|r| r.rms_before * starcal_core::ARCSEC_PER_RAD).into_pyarray(py),
        )?;
        out.set_item(
            "x",
            Array2::from_shape_fn((nf, 7), |(f, k)| est[f].x[k]).into_pyarray(py),
        )?;
        out.set_item(
            "sigma",
            Array2::from_shape_fn((nf, 7), |(f, k)| est[f].sigma[k]).into_pyarray(py),
        )?;
        Ok(out)
    }

    /// Current estimate a1..a7, shape (7,).
    #[getter]
    pub(crate) fn x<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        Array1::from(self.inner.x.to_vec()).into_pyarray(py)
    }

    /// 1-sigma of a1..a7, shape (7,).
    #[getter]
    pub(crate) fn sigma<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        Array1::from(self.inner.sigma().to_vec()).into_pyarray(py)
    }

    /// Covariance of a1..a7, shape (7, 7).
    #[getter]
    pub(crate) fn covariance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let c = self.inner.covariance();
        Array2::from_shape_fn((7, 7), |(i, j)| c[i][j]).into_pyarray(py)
    }

    /// Frames processed.
    #[getter]
    pub(crate) fn frames(&self) -> usize {
        self.inner.frames
    }

    /// The camera with the current coefficients.
    pub(crate) fn camera(&self) -> PyCamera {
        PyCamera::plain(self.inner.camera(&self.camera))
    }
}
