//! `calibrate` and its `CalibrationResult`.

use crate::camera::PyCamera;
use crate::convert::{column, frame_labels, metrics_dict, names, per_row};
use crate::errors::{detach, err, value_err};
use numpy::ndarray::Array2;
use numpy::IntoPyArray;
use pyo3::exceptions::{PyAttributeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use pyo3::IntoPyObjectExt;
use starcal::calibration::{calibrate_dataset, Calibrated, Failure, Settings};
use starcal::options;
use starcal_core::calib;
use starcal_core::diagnose::joint::JointFit;
use starcal_core::diagnose::Effect;
use starcal_core::Param;

/// What [`calibrate`] found, kept in Rust.
pub(crate) struct CalData {
    pub(crate) cal: Calibrated,
    /// Label of each calibrated frame (and of the joint fit's frames).
    pub(crate) labels: Vec<i64>,
    /// Input rows left out as wrong identifications.
    pub(crate) rejected: Vec<usize>,
    /// Stars used in each calibrated frame.
    pub(crate) n_stars: Vec<usize>,
    /// Label of every input frame (the folds' frames).
    pub(crate) all_labels: Vec<i64>,
}

pub(crate) enum CalState {
    /// As calibrated: each field is built into Python objects when it is read.
    Rust(Box<CalData>),
    /// Restored from a pickle: the fields themselves.
    Fields(Py<PyDict>),
}

/// The fields of a [`PyCalibration`], in the order of `to_dict()`.
pub(crate) const CAL_FIELDS: [&str; 20] = [
    "camera",
    "params",
    "sigma",
    "free",
    "correlation",
    "covariance",
    "frames",
    "quaternions",
    "attitude_sigma_arcsec",
    "n_stars",
    "before",
    "after",
    "sigma0_eq18_arcsec",
    "noise_px_estimate",
    "iterations",
    "converged",
    "rejected",
    "cross_validation",
    "warnings",
    "effects",
];

/// The result of a calibration; metric dicts have the keys of the CLI's `metrics`.
///
/// The fields stay Rust values until read: turning every field (four arrays, four dicts, the
/// optional cross-validation) into Python objects costs about 5 µs, more than the rest of the
/// call's overhead, and most callers read a few. Each read builds a new object (keep it in a variable inside loops).
#[pyclass(frozen, module = "starcal._starcal", name = "CalibrationResult")]
pub struct PyCalibration {
    pub(crate) state: CalState,
}

impl PyCalibration {
    pub(crate) fn field<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        let d = match &self.state {
            CalState::Fields(d) => {
                return d
                    .bind(py)
                    .get_item(name)?
                    .ok_or_else(|| PyAttributeError::new_err(name.to_owned()))
            }
            CalState::Rust(d) => d,
        };
        let r = &d.cal.report.result;
        let n = r.free.len();
        let sigma_of = |p: Param| r.sigma_of(p).unwrap_or(0.0);
        let per_param = |value: &dyn Fn(Param) -> f64| -> PyResult<Bound<'py, PyAny>> {
            let out = PyDict::new(py);
            for p in Param::ALL {
                if r.camera.has_param(p) {
                    out.set_item(p.name(), value(p))?;
                }
            }
            Ok(out.into_any())
        };
        let nf = r.attitudes.len();
        match name {
            "camera" => Ok(Bound::new(py, PyCamera::plain(r.camera))?.into_any()),
            "params" => per_param(&|p| r.camera.get(p)),
            "sigma" => per_param(&sigma_of),
            "free" => r
                .free
                .iter()
                .map(|p| p.name())
                .collect::<Vec<_>>()
                .into_bound_py_any(py),
            "correlation" => Ok(
                Array2::from_shape_fn((n, n), |(i, j)| r.correlation[i * n + j])
                    .into_pyarray(py)
                    .into_any(),
            ),
            "covariance" => Ok(
                Array2::from_shape_fn((n, n), |(i, j)| r.covariance[i * n + j])
                    .into_pyarray(py)
                    .into_any(),
            ),
            "frames" => d.labels.as_slice().into_bound_py_any(py),
            "quaternions" => {
                Ok(
                    Array2::from_shape_fn((nf, 4), |(i, k)| r.attitudes[i].to_array()[k])
                        .into_pyarray(py)
                        .into_any(),
                )
            }
            "attitude_sigma_arcsec" => {
                Ok(
                    Array2::from_shape_fn((nf, 3), |(i, k)| r.attitude_sigma_arcsec[i][k])
                        .into_pyarray(py)
                        .into_any(),
                )
            }
            "n_stars" => d.n_stars.as_slice().into_bound_py_any(py),
            "before" => Ok(metrics_dict(py, &d.cal.report.before)?.into_any()),
            "after" => Ok(metrics_dict(py, &d.cal.report.after)?.into_any()),
            "sigma0_eq18_arcsec" => {
                (r.sigma0_eq18 * starcal_core::ARCSEC_PER_RAD).into_bound_py_any(py)
            }
            "noise_px_estimate" => r.noise_px_estimate().into_bound_py_any(py),
            "iterations" => r.iterations.into_bound_py_any(py),
            "converged" => r.converged.into_bound_py_any(py),
            "rejected" => d.rejected.as_slice().into_bound_py_any(py),
            "warnings" => d.cal.warnings.as_slice().into_bound_py_any(py),
            "cross_validation" => match &d.cal.cross {
                None => Ok(py.None().into_bound(py)),
                Some(cv) => Ok(cross_dict(py, cv, &d.all_labels)?.into_any()),
            },
            "effects" => match &d.cal.joint {
                None => Ok(py.None().into_bound(py)),
                Some((fit, cross)) => {
                    Ok(joint_dict(py, fit, cross.as_ref(), &d.labels)?.into_any())
                }
            },
            _ => Err(PyAttributeError::new_err(name.to_owned())),
        }
    }
}

/// A `ValueError` naming the Python argument `what`, with the message of a converter of
/// [`starcal::options`].
fn arg_value_err(what: &'static str) -> impl Fn(String) -> PyErr {
    move |m| value_err(format!("{what}: {m}"))
}

/// The dict of `CalibrationResult.effects` (frames labelled by `labels`).
pub(crate) fn joint_dict<'py>(
    py: Python<'py>,
    f: &JointFit,
    cross: Option<&calib::CrossValidation>,
    labels: &[i64],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item(
        "names",
        f.effects.iter().map(|e| e.name()).collect::<Vec<_>>(),
    )?;
    let (values, sigma) = (PyDict::new(py), PyDict::new(py));
    for (e, ps) in &f.params {
        let (v, s) = (PyDict::new(py), PyDict::new(py));
        for p in ps {
            v.set_item(&p.name, p.value)?;
            s.set_item(&p.name, p.sigma)?;
        }
        values.set_item(e.name(), v)?;
        sigma.set_item(e.name(), s)?;
    }
    d.set_item("values", values)?;
    d.set_item("sigma", sigma)?;
    d.set_item(
        "camera",
        Bound::new(
            py,
            PyCamera {
                inner: f.camera,
                effects: Some(f.carried.clone()),
            },
        )?,
    )?;
    d.set_item("rms_px", f.rms_px)?;
    d.set_item("rms_px_without", f.rms_trusted_px)?;
    d.set_item("dispersion", f.dispersion)?;
    d.set_item(
        "not_carried",
        f.not_carried.iter().map(|e| e.name()).collect::<Vec<_>>(),
    )?;
    match cross {
        None => d.set_item("cross_validation", py.None())?,
        Some(cv) => d.set_item("cross_validation", cross_dict(py, cv, labels)?)?,
    }
    Ok(d)
}

#[pymethods]
impl PyCalibration {
    /// The calibrated camera.
    #[getter]
    pub(crate) fn camera<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "camera")
    }
    /// Every parameter of the camera's model, by name.
    #[getter]
    pub(crate) fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "params")
    }
    /// 1-sigma of each parameter (0 for those held fixed).
    #[getter]
    pub(crate) fn sigma<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "sigma")
    }
    /// Names of the estimated parameters, the order of `correlation` and `covariance`.
    #[getter]
    pub(crate) fn free<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "free")
    }
    /// Correlation matrix of the estimated parameters.
    #[getter]
    pub(crate) fn correlation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "correlation")
    }
    /// Covariance matrix of the estimated parameters.
    #[getter]
    pub(crate) fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "covariance")
    }
    /// Label of each calibrated frame.
    #[getter]
    pub(crate) fn frames<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "frames")
    }
    /// Attitude of each frame, scalar-first `q_body_from_inertial` (F, 4).
    #[getter]
    pub(crate) fn quaternions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "quaternions")
    }
    /// 1-sigma of each frame's attitude about the body x, y, z axes, arc-seconds (F, 3).
    #[getter]
    pub(crate) fn attitude_sigma_arcsec<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "attitude_sigma_arcsec")
    }
    /// Stars used in each frame.
    #[getter]
    pub(crate) fn n_stars<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "n_stars")
    }
    /// Metrics of the nominal camera (with its best attitudes).
    #[getter]
    pub(crate) fn before<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "before")
    }
    /// Metrics of the calibrated camera.
    #[getter]
    pub(crate) fn after<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "after")
    }
    /// Unit-weight error of seed 001 eq. 18, arc-seconds.
    #[getter]
    pub(crate) fn sigma0_eq18_arcsec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "sigma0_eq18_arcsec")
    }
    /// Centroid noise estimated from the residuals, pixels.
    #[getter]
    pub(crate) fn noise_px_estimate<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "noise_px_estimate")
    }
    /// Iterations performed.
    #[getter]
    pub(crate) fn iterations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "iterations")
    }
    /// Whether the stopping rule was met.
    #[getter]
    pub(crate) fn converged<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "converged")
    }
    /// Input rows left out as wrong identifications.
    #[getter]
    pub(crate) fn rejected<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "rejected")
    }
    /// The cross-validation asked for with `cross_validate` (else None): `by`, the pooled
    /// held-out `rms_px`, `rms_x_px`, `rms_y_px`, `n_stars`, `n_rejected`, and per fold the
    /// arrays `frame`, `star` (-1 by frame), `n_stars`, `n_rejected`, `rms_px`, `rms_x_px`,
    /// `rms_y_px` (pixels).
    #[getter]
    pub(crate) fn cross_validation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "cross_validation")
    }
    /// Warnings about a fit that may read well but is not (not converged, stars the camera
    /// cannot image, residuals far above `noise_px` or any plausible centroid noise), each
    /// saying what to try; as the CLI prints them.
    #[getter]
    pub(crate) fn warnings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "warnings")
    }
    /// With `effects=`: the effects fitted with the camera (`names`, `values` and `sigma` by
    /// effect and parameter, `camera` carrying them, `rms_px` and `rms_px_without` per axis,
    /// `dispersion`, `not_carried`, `cross_validation` refitting them in each fold); else None.
    #[getter]
    pub(crate) fn effects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "effects")
    }

    /// All fields in a dict.
    pub(crate) fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        for name in CAL_FIELDS {
            out.set_item(name, self.field(py, name)?)?;
        }
        Ok(out)
    }

    /// The result from the fields of `to_dict()` (unpickling).
    #[staticmethod]
    pub(crate) fn _from_fields(fields: Bound<'_, PyDict>) -> PyResult<Self> {
        for name in CAL_FIELDS {
            if !fields.contains(name)? {
                return Err(PyValueError::new_err(format!(
                    "CalibrationResult fields lack '{name}'"
                )));
            }
        }
        Ok(Self {
            state: CalState::Fields(fields.copy()?.unbind()),
        })
    }

    pub(crate) fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        Ok((
            slf.get_type().getattr("_from_fields")?,
            (slf.get().to_dict(py)?,),
        ))
    }

    pub(crate) fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let get =
            |name: &str| -> PyResult<String> { Ok(self.field(py, name)?.repr()?.to_string()) };
        Ok(format!(
            "CalibrationResult(frames={}, converged={}, iterations={}, free={}, params={}, after={})",
            get("frames")?,
            get("converged")?,
            get("iterations")?,
            get("free")?,
            get("params")?,
            get("after")?,
        ))
    }
}

/// The `cross_validation` dict of a [`PyCalibration`].
pub(crate) fn cross_dict<'py>(
    py: Python<'py>,
    cv: &calib::CrossValidation,
    labels: &[i64],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("by", cv.by.name())?;
    d.set_item("n_stars", cv.n_stars)?;
    d.set_item("n_rejected", cv.n_rejected)?;
    d.set_item("rms_px", cv.rms_px)?;
    d.set_item("rms_x_px", cv.rms_x_px)?;
    d.set_item("rms_y_px", cv.rms_y_px)?;
    let col = |f: &dyn Fn(&calib::cross::Fold) -> f64| {
        cv.folds
            .iter()
            .map(f)
            .collect::<Vec<f64>>()
            .into_pyarray(py)
    };
    let folds = PyDict::new(py);
    folds.set_item(
        "frame",
        cv.folds
            .iter()
            .map(|f| labels[f.frame])
            .collect::<Vec<i64>>()
            .into_pyarray(py),
    )?;
    folds.set_item(
        "star",
        cv.folds
            .iter()
            .map(|f| f.star.map_or(-1, |i| i as i64))
            .collect::<Vec<i64>>()
            .into_pyarray(py),
    )?;
    folds.set_item("n_stars", col(&|f| f.n_stars as f64))?;
    folds.set_item("n_rejected", col(&|f| f.n_rejected as f64))?;
    folds.set_item("rms_px", col(&|f| f.rms_px))?;
    folds.set_item("rms_x_px", col(&|f| f.rms_x_px))?;
    folds.set_item("rms_y_px", col(&|f| f.rms_y_px))?;
    d.set_item("folds", folds)?;
    Ok(d)
}

/// calibrate(frame, x_px, y_px, ra_deg, dec_deg, camera, fix=(), formulation="rodrigues",
/// solver="lm", temp_c=None, free=(), robust=True, cross_validate=None, noise_px=None)
/// -> CalibrationResult
///
/// Batch calibration (seed 001): one attitude per frame label, shared camera parameters.
///
/// ``frame`` (N,) integer labels; ``x_px``, ``y_px``, ``ra_deg``, ``dec_deg`` (N,) floats;
/// ``temp_c`` (N,) optional sensor temperatures (one per frame, for ``angle_thermal``).
/// ``camera`` is the nominal camera (starting point; holds the fixed values). ``fix`` holds
/// parameters, ``free`` adds ones beyond the model's default set (e.g. ``a4, a5, a6``).
/// ``robust`` (default) screens and gates wrong identifications; their input row indices are
/// in ``rejected`` (like ``starcal calibrate``; ``robust=False`` is ``--no-robust``).
/// ``noise_px`` (the camera file's centroid noise) sets when ``warnings`` says the fit does not
/// fit its frames. ``cross_validate="frames"`` (or ``"stars"``) also leaves one frame (star) out at a time,
/// refitting the held-out frame's attitude with the camera held, like ``starcal calibrate
/// --cross-validate``: ``cross_validation`` has the held-out RMS in pixels. Any array-like is
/// accepted; contiguous int64 / float64 arrays are read without conversion.
#[pyfunction]
#[pyo3(signature = (frame, x_px, y_px, ra_deg, dec_deg, camera, fix=None, formulation="rodrigues", solver="lm", temp_c=None, free=None, robust=None, cross_validate=None, noise_px=None, mag=None, time_s=None, effects=None))]
pub(crate) fn calibrate(
    py: Python<'_>,
    frame: &Bound<'_, PyAny>,
    x_px: &Bound<'_, PyAny>,
    y_px: &Bound<'_, PyAny>,
    ra_deg: &Bound<'_, PyAny>,
    dec_deg: &Bound<'_, PyAny>,
    camera: &PyCamera,
    fix: Option<&Bound<'_, PyAny>>,
    formulation: &str,
    solver: &str,
    temp_c: Option<&Bound<'_, PyAny>>,
    free: Option<&Bound<'_, PyAny>>,
    robust: Option<&Bound<'_, PyAny>>,
    cross_validate: Option<&str>,
    noise_px: Option<f64>,
    mag: Option<&Bound<'_, PyAny>>,
    time_s: Option<&Bound<'_, PyAny>>,
    effects: Option<&Bound<'_, PyAny>>,
) -> PyResult<PyCalibration> {
    let robust = robust.map_or(Ok(true), PyAnyMethods::is_truthy)?;
    // every name read by the converter the command line uses (starcal::options)
    let effects: Vec<Effect> = effects
        .map(|f| names("effects", f))
        .transpose()?
        .unwrap_or_default()
        .iter()
        .map(|n| options::effect(n).map_err(arg_value_err("effects")))
        .collect::<PyResult<_>>()?;
    if !effects.is_empty() && camera.carried().is_some() {
        return Err(PyValueError::new_err(
            "the camera already carries effects: fit effects= from camera.without_effects()",
        ));
    }
    let hold_out = cross_validate
        .map(|v| options::hold_out_name(v).map_err(arg_value_err("cross_validate")))
        .transpose()?;
    let params = |what: &'static str, f: Option<&Bound<'_, PyAny>>| -> PyResult<Vec<Param>> {
        f.map(|f| names(what, f))
            .transpose()?
            .unwrap_or_default()
            .iter()
            .map(|n| options::param(n).map_err(arg_value_err(what)))
            .collect()
    };
    let settings = Settings {
        model: None,
        formulation: options::formulation(formulation).map_err(arg_value_err("formulation"))?,
        solver: options::solver(solver).map_err(arg_value_err("solver"))?,
        fix: params("fix", fix)?,
        free: params("free", free)?,
        no_robust: !robust,
        hold_out,
        effects,
    };
    let f64s = |a: &Bound<'_, PyAny>| column::<f64>(a, "float64");
    let frame = frame_labels(frame)?;
    let (mut x, mut y, mut ra, mut dec) = (f64s(x_px)?, f64s(y_px)?, f64s(ra_deg)?, f64s(dec_deg)?);
    let temp = temp_c.map(f64s).transpose()?;
    let (mag_col, time_col) = (
        per_row("mag", mag, frame.len())?,
        per_row("time_s", time_s, frame.len())?,
    );
    // the effects the camera carries: the calibration sees camera pixels and apparent directions
    if let Some(c) = camera.carried() {
        let k = c
            .correct_columns(
                &frame,
                &x,
                &y,
                &ra,
                &dec,
                mag_col.as_deref(),
                temp.as_deref(),
                time_col.as_deref(),
            )
            .map_err(err)?;
        (x, y, ra, dec) = (k.x_px, k.y_px, k.ra_deg, k.dec_deg);
    }
    let cols = calib::Columns {
        frame: &frame,
        x_px: &x,
        y_px: &y,
        ra_deg: &ra,
        dec_deg: &dec,
        temp_c: temp.as_deref(),
    };
    let n = cols.frame.len();
    if [cols.x_px, cols.y_px, cols.ra_deg, cols.dec_deg]
        .iter()
        .chain(&cols.temp_c)
        .any(|c| c.len() != n)
    {
        return Err(PyValueError::new_err(
            "frame, x_px, y_px, ra_deg, dec_deg (and temp_c) must all have the same length",
        ));
    }
    let grouped = cols.group().map_err(err)?;
    let nominal = camera.inner;
    grouped.check_detector(&nominal).map_err(err)?;
    grouped.check_scale(&nominal).map_err(err)?;
    let data = grouped.dataset(mag_col.as_deref(), time_col.as_deref());
    // the flow of `starcal calibrate` (starcal::calibration), on the frames of the columns
    let cal = detach(py, || {
        calibrate_dataset(&nominal, &data, &settings, noise_px, None)
    })?
    .map_err(|f| match f {
        Failure::Options(m) => value_err(m),
        Failure::Data(e) | Failure::Effects(e) => err(e),
        other => value_err(other),
    })?;
    let labels = &grouped.labels;
    Ok(PyCalibration {
        state: CalState::Rust(Box::new(CalData {
            labels: cal.frames_used.iter().map(|&k| labels[k]).collect(),
            rejected: grouped.flagged_rows(&cal.rejected),
            n_stars: cal.n_stars(),
            all_labels: labels.clone(),
            cal,
        })),
    })
}
