//! Python bindings of starcal: thin `#[pyfunction]` wrappers over `starcal-core`, numpy arrays in
//! and out. The Python package `starcal` (in `python/starcal`) re-exports these and adds typed
//! result classes and stubs.
//!
//! Conventions are those of `starcal_core` (pixels top-left origin, scalar-first
//! `q_body_from_inertial`). nalgebra is column-major and numpy row-major: every array crossing the
//! boundary is converted element by element here, never by reinterpreting memory.
#![allow(
    clippy::needless_pass_by_value,
    reason = "pyo3 extracts arguments by value"
)]

use numpy::ndarray::{Array1, Array2};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3,
};
use pyo3::exceptions::{PyAttributeError, PyException, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use pyo3::IntoPyObjectExt;
use starcal_core::calib::{self, CalibOptions, Formulation, Metrics, Solver};
use starcal_core::catalog::{radec_deg_to_vec, Catalog};
use starcal_core::diagnose::carried::{Carried, Zenith};
use starcal_core::diagnose::effects::At;
use starcal_core::diagnose::Effect;
use starcal_core::sim::{random_frame, Rng, SimOptions};
use starcal_core::{
    attitude, io, math, Camera as CoreCamera, Error, Model, Param, Quaternion, Vec2, Vec3,
};

// named by its full module path so that it pickles (a Dask worker's error reaches the client)
pyo3::create_exception!(
    starcal._starcal,
    StarcalError,
    PyException,
    "An error reported by starcal."
);

/// Runs core work with the GIL released. A panic (a bug in starcal) becomes a `StarcalError`
/// saying so, never a `PanicException`, which is not an `Exception` and escapes `except
/// Exception` handlers.
fn detach<T: Send>(py: Python<'_>, f: impl FnOnce() -> T + Send) -> PyResult<T> {
    py.detach(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)))
        .map_err(|p| {
            let what = p
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            StarcalError::new_err(format!(
                "internal error (a bug in starcal; please report it with the input): {what}"
            ))
        })
}

/// The one place where core errors become Python exceptions.
fn err(e: Error) -> PyErr {
    StarcalError::new_err(e.to_string())
}

fn shape_err(name: &str, expected: &str, got: &[usize]) -> PyErr {
    PyValueError::new_err(format!("{name} must have shape {expected}, got {got:?}"))
}

fn vecs3(name: &str, a: &PyReadonlyArray2<'_, f64>) -> PyResult<Vec<Vec3>> {
    let v = a.as_array();
    if v.ncols() != 3 {
        return Err(shape_err(name, "(N, 3)", v.shape()));
    }
    Ok(lanes3(&v))
}

/// The vectors along the last axis (of length 3) of an array of any rank, in row-major order.
fn lanes3<D: numpy::ndarray::Dimension>(a: &numpy::ndarray::ArrayView<'_, f64, D>) -> Vec<Vec3> {
    a.rows()
        .into_iter()
        .map(|r| Vec3::new(r[0], r[1], r[2]))
        .collect()
}

fn vecs2(name: &str, a: &PyReadonlyArray2<'_, f64>) -> PyResult<Vec<Vec2>> {
    let v = a.as_array();
    if v.ncols() != 2 {
        return Err(shape_err(name, "(N, 2)", v.shape()));
    }
    Ok(v.rows()
        .into_iter()
        .map(|r| Vec2::new(r[0], r[1]))
        .collect())
}

fn quat_array(py: Python<'_>, q: Quaternion) -> Bound<'_, PyArray1<f64>> {
    Array1::from(q.to_array().to_vec()).into_pyarray(py)
}

fn quat_from(name: &str, q: &PyReadonlyArray1<'_, f64>) -> PyResult<Quaternion> {
    let v = q.as_array();
    if v.len() != 4 {
        return Err(shape_err(name, "(4,)", v.shape()));
    }
    Quaternion::try_new(v[0], v[1], v[2], v[3]).map_err(err)
}

/// What a pickled camera holds: `width, height, model, square_pixels, params, temp_c` and the
/// `[effects]` tables it carries (TOML text, empty without).
type CameraState = (f64, f64, &'static str, bool, Vec<f64>, f64, String);

/// A camera: detector, pinhole parameters, a distortion model and the effects a diagnosis found
/// that it carries (`[effects.NAME]` tables of its camera file).
#[pyclass(module = "starcal._starcal", name = "Camera", from_py_object)]
#[derive(Clone)]
pub struct PyCamera {
    inner: CoreCamera,
    effects: Option<Carried>,
}

impl PyCamera {
    fn plain(inner: CoreCamera) -> Self {
        Self {
            inner,
            effects: None,
        }
    }

    /// The carried effects, if the camera has any.
    fn carried(&self) -> Option<&Carried> {
        self.effects.as_ref().filter(|e| !e.is_empty())
    }

    fn map_pixels<'py>(
        &self,
        py: Python<'py>,
        px: PyReadonlyArray2<'_, f64>,
        mag: Option<&Bound<'_, PyAny>>,
        temp_c: Option<&Bound<'_, PyAny>>,
        time_s: Option<&Bound<'_, PyAny>>,
        to_camera: bool,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p = vecs2("px", &px)?;
        let cond = Conditions::new(mag, temp_c, time_s, p.len())?;
        let mut out = Array2::<f64>::zeros((p.len(), 2));
        for (i, x) in p.iter().enumerate() {
            let y = match self.carried() {
                Some(c) => {
                    let at = cond.at(i);
                    if to_camera {
                        c.to_camera(x, &at)
                    } else {
                        c.to_observed(x, &at)
                    }
                    .map_err(|e| row_err(i, e))?
                }
                None => *x,
            };
            out[(i, 0)] = y.x;
            out[(i, 1)] = y.y;
        }
        Ok(out.into_pyarray(py))
    }
}

/// A per-row column of `n` values from an array, a scalar (every row) or None.
fn per_row(name: &str, a: Option<&Bound<'_, PyAny>>, n: usize) -> PyResult<Option<Vec<f64>>> {
    let Some(a) = a.filter(|a| !a.is_none()) else {
        return Ok(None);
    };
    if let Ok(x) = a.extract::<f64>() {
        return Ok(Some(vec![x; n]));
    }
    let v = column::<f64>(a, "float64")?;
    if v.len() != n {
        return Err(PyValueError::new_err(format!(
            "{name} has {} rows, expected {n}",
            v.len()
        )));
    }
    Ok(Some(v))
}

/// The per-row `mag`, `temp_c` and `time_s` the carried effects may need.
struct Conditions {
    mag: Option<Vec<f64>>,
    temp: Option<Vec<f64>>,
    time: Option<Vec<f64>>,
}

impl Conditions {
    /// The columns of `n` rows (arrays, one value for every row, or None).
    fn new(
        mag: Option<&Bound<'_, PyAny>>,
        temp_c: Option<&Bound<'_, PyAny>>,
        time_s: Option<&Bound<'_, PyAny>>,
        n: usize,
    ) -> PyResult<Self> {
        Ok(Self {
            mag: per_row("mag", mag, n)?,
            temp: per_row("temp_c", temp_c, n)?,
            time: per_row("time_s", time_s, n)?,
        })
    }

    /// What is known of row `i`.
    fn at(&self, i: usize) -> At {
        let get = |c: &Option<Vec<f64>>| c.as_ref().map(|v| v[i]).filter(|v| v.is_finite());
        At {
            temp_c: get(&self.temp),
            time_s: get(&self.time),
            mag: get(&self.mag),
        }
    }
}

/// An effect's error on row `i` (a missing column names it).
fn row_err(i: usize, e: Error) -> PyErr {
    match e {
        Error::Missing { column, .. } => err(Error::Row {
            row: i,
            field: column,
            message: e.to_string(),
        }),
        other => err(other),
    }
}

#[pymethods]
impl PyCamera {
    /// Camera(width, height, f_px, x0_px, y0_px, model="radial3", fy_px=None, **coefficients)
    #[new]
    #[pyo3(signature = (width, height, f_px, x0_px, y0_px, model="radial3", fy_px=None, **coefficients))]
    fn new(
        width: f64,
        height: f64,
        f_px: f64,
        x0_px: f64,
        y0_px: f64,
        model: &str,
        fy_px: Option<f64>,
        coefficients: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let m = Model::from_name(model).ok_or_else(|| {
            PyValueError::new_err(format!(
                "unknown model '{model}' (known: pinhole, radial3, brown)"
            ))
        })?;
        let mut c = CoreCamera::new(width, height, f_px, x0_px, y0_px, m);
        if let Some(fy) = fy_px {
            c.square_pixels = false;
            c.set(Param::Fy, fy);
        }
        if let Some(d) = coefficients {
            for (k, v) in d.iter() {
                let key: String = k.extract()?;
                let p = Param::from_name(&key)
                    .filter(|p| p.index() >= Param::K1.index())
                    .ok_or_else(|| PyValueError::new_err(format!("unknown coefficient '{key}'")))?;
                c.set(p, v.extract()?);
            }
        }
        c.validate().map_err(err)?;
        Ok(Self::plain(c))
    }

    /// Reads a CAMERA.toml file (with the `[effects]` tables it carries).
    #[staticmethod]
    fn from_toml(path: &str) -> PyResult<Self> {
        let f = io::read_camera(std::path::Path::new(path)).map_err(err)?;
        Ok(Self {
            inner: f.camera,
            effects: f.effects,
        })
    }

    /// The same camera at operating temperature `temp_c` (°C; used by angle_thermal).
    fn at_temperature(&self, temp_c: f64) -> Self {
        Self {
            inner: self.inner.at_temperature(temp_c),
            effects: self.effects.clone(),
        }
    }

    /// The effects the camera carries: `{name: {parameter: value}}` (empty without).
    #[getter]
    fn effects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        if let Some(c) = self.carried() {
            for t in &c.terms {
                let e = PyDict::new(py);
                for (k, name) in Carried::param_names(t.effect).iter().enumerate() {
                    e.set_item(*name, t.values[k])?;
                }
                d.set_item(t.effect.name(), e)?;
            }
            if let Some(r) = &c.refraction {
                let e = PyDict::new(py);
                e.set_item("A", r.a)?;
                if let Zenith::Fitted { lat, lst0 } = r.zenith {
                    e.set_item("lat", lat)?;
                    e.set_item("lst0", lst0)?;
                }
                d.set_item(Effect::AtmosphericRefraction.name(), e)?;
            }
        }
        Ok(d)
    }

    /// The reference values of the effects' bases, keyed like the `[effects]` table (empty
    /// without effects).
    #[getter]
    fn effect_reference<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        if let Some(c) = self.carried() {
            let r = &c.refs;
            for (k, v) in [
                ("x0_px", r.x0),
                ("y0_px", r.y0),
                ("f_px", r.f),
                ("fx_over_fy", r.aspect),
                ("temp_ref_c", r.temp_c),
                ("mag_ref", r.mag),
                ("time_ref_s", r.time_s),
            ] {
                d.set_item(k, v)?;
            }
            d.set_item("t0_s", r.t0_s)?;
            d.set_item("radial_power", r.radial_power)?;
        }
        Ok(d)
    }

    /// The same camera without the effects it carries.
    fn without_effects(&self) -> Self {
        Self::plain(self.inner)
    }

    /// Camera pixels (N, 2) of observed pixels (N, 2) through the carried effects (the same
    /// pixels without effects); `mag` per row, `temp_c` and `time_s` per row or one value
    /// (needed by the effects that use them).
    #[pyo3(signature = (px, mag=None, temp_c=None, time_s=None))]
    fn to_camera_pixels<'py>(
        &self,
        py: Python<'py>,
        px: PyReadonlyArray2<'_, f64>,
        mag: Option<&Bound<'_, PyAny>>,
        temp_c: Option<&Bound<'_, PyAny>>,
        time_s: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.map_pixels(py, px, mag, temp_c, time_s, true)
    }

    /// Observed pixels (N, 2) of camera pixels (N, 2) through the carried effects (the inverse of
    /// `to_camera_pixels`).
    #[pyo3(signature = (px, mag=None, temp_c=None, time_s=None))]
    fn to_observed_pixels<'py>(
        &self,
        py: Python<'py>,
        px: PyReadonlyArray2<'_, f64>,
        mag: Option<&Bound<'_, PyAny>>,
        temp_c: Option<&Bound<'_, PyAny>>,
        time_s: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.map_pixels(py, px, mag, temp_c, time_s, false)
    }

    /// Distortion model name.
    #[getter]
    fn model(&self) -> &'static str {
        self.inner.model.name()
    }

    /// Detector width, px.
    #[getter]
    fn width(&self) -> f64 {
        self.inner.width
    }

    /// Detector height, px.
    #[getter]
    fn height(&self) -> f64 {
        self.inner.height
    }

    /// The camera from the fields of `__reduce__` (unpickling).
    #[staticmethod]
    fn _from_state(
        width: f64,
        height: f64,
        model: &str,
        square_pixels: bool,
        params: Vec<f64>,
        temp_c: f64,
        effects: String,
    ) -> PyResult<Self> {
        let m = Model::from_name(model)
            .ok_or_else(|| PyValueError::new_err(format!("unknown model '{model}'")))?;
        let mut c = CoreCamera::new(width, height, 1.0, 0.0, 0.0, m);
        c.params = params.try_into().map_err(|p: Vec<f64>| {
            PyValueError::new_err(format!(
                "a camera has {} parameters, got {}",
                c.params.len(),
                p.len()
            ))
        })?;
        c.square_pixels = square_pixels;
        c.temp_c = temp_c;
        c.validate().map_err(err)?;
        let effects = if effects.is_empty() {
            None
        } else {
            Some(io::parse_effects_toml(&effects, "(pickled camera)").map_err(err)?)
        };
        Ok(Self { inner: c, effects })
    }

    /// Pickling: every field, bit for bit.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, CameraState)> {
        let me = slf.borrow();
        let c = me.inner;
        let effects = me
            .carried()
            .map_or_else(String::new, |e| io::effects_to_toml(e, &[]));
        Ok((
            slf.get_type().getattr("_from_state")?,
            (
                c.width,
                c.height,
                c.model.name(),
                c.square_pixels,
                c.params.to_vec(),
                c.temp_c,
                effects,
            ),
        ))
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyCamera>()
            .is_ok_and(|o| o.borrow().inner == self.inner && o.borrow().carried() == self.carried())
    }

    /// Consistent with `==` (a camera is immutable, so it can key a dict).
    fn __hash__(&self) -> u64 {
        use std::hash::{Hash, Hasher};
        let c = &self.inner;
        // 0.0 == -0.0, so both hash alike
        let bits = |v: f64| if v == 0.0 { 0 } else { v.to_bits() };
        let mut h = std::collections::hash_map::DefaultHasher::new();
        for v in [c.width, c.height, c.temp_c].iter().chain(&c.params) {
            bits(*v).hash(&mut h);
        }
        c.model.name().hash(&mut h);
        c.square_pixels.hash(&mut h);
        h.finish()
    }

    /// Parameters keyed like the camera file.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for p in Param::ALL {
            if self.inner.has_param(p) {
                d.set_item(p.name(), self.inner.get(p))?;
            }
        }
        Ok(d)
    }

    /// Body unit vectors (N, 3) of observed pixels (N, 2), through the carried effects (`mag`,
    /// `temp_c`, `time_s` as for `to_camera_pixels`).
    #[pyo3(signature = (px, mag=None, temp_c=None, time_s=None))]
    fn pixel_to_vector<'py>(
        &self,
        py: Python<'py>,
        px: PyReadonlyArray2<'_, f64>,
        mag: Option<&Bound<'_, PyAny>>,
        temp_c: Option<&Bound<'_, PyAny>>,
        time_s: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p = vecs2("px", &px)?;
        let cond = Conditions::new(mag, temp_c, time_s, p.len())?;
        let mut out = Array2::<f64>::zeros((p.len(), 3));
        for (i, x) in p.iter().enumerate() {
            let s = match self.carried() {
                Some(c) => c
                    .direction(&self.inner, x, &cond.at(i))
                    .map_err(|e| row_err(i, e))?,
                None => self.inner.pixel_to_vector(x).map_err(err)?,
            };
            for k in 0..3 {
                out[(i, k)] = s[k];
            }
        }
        Ok(out.into_pyarray(py))
    }

    /// Observed pixels (N, 2) of body directions (N, 3), through the carried effects.
    #[pyo3(signature = (v, mag=None, temp_c=None, time_s=None))]
    fn vector_to_pixel<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray2<'_, f64>,
        mag: Option<&Bound<'_, PyAny>>,
        temp_c: Option<&Bound<'_, PyAny>>,
        time_s: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let s = vecs3("v", &v)?;
        let cond = Conditions::new(mag, temp_c, time_s, s.len())?;
        let mut out = Array2::<f64>::zeros((s.len(), 2));
        for (i, x) in s.iter().enumerate() {
            let p = match self.carried() {
                Some(c) => {
                    c.project(&self.inner, x, &cond.at(i))
                        .map_err(|e| row_err(i, e))?
                        .0
                }
                None => self.inner.vector_to_pixel(x).map_err(err)?,
            };
            out[(i, 0)] = p.x;
            out[(i, 1)] = p.y;
        }
        Ok(out.into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        let effects = self.carried().map_or_else(String::new, |c| {
            format!(", effects=[{}]", c.names().join(", "))
        });
        format!(
            "Camera(model='{}', width={}, height={}, f_px={}, x0_px={}, y0_px={}{effects})",
            self.inner.model.name(),
            self.inner.width,
            self.inner.height,
            self.inner.fx(),
            self.inner.get(Param::X0),
            self.inner.get(Param::Y0)
        )
    }
}

/// QUEST: returns (quaternion (4,), lambda_max, loss).
#[pyfunction]
#[pyo3(signature = (body, inertial, weights=None))]
fn quest<'py>(
    py: Python<'py>,
    body: PyReadonlyArray2<'_, f64>,
    inertial: PyReadonlyArray2<'_, f64>,
    weights: Option<PyReadonlyArray1<'_, f64>>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, f64, f64)> {
    let b = vecs3("body", &body)?;
    let v = vecs3("inertial", &inertial)?;
    let w: Option<Vec<f64>> = weights.map(|w| w.as_array().to_vec());
    let s = detach(py, || attitude::quest(&b, &v, w.as_deref()))?.map_err(err)?;
    Ok((quat_array(py, s.quaternion), s.lambda_max, s.loss))
}

/// QUEST on many frames in one call (the batch form of `quest`, GIL released): body and
/// inertial (F, N, 3), weights (F, N) or None; returns quaternions (F, 4), lambda_max (F,) and
/// loss (F,). An error names the frame.
#[pyfunction]
#[pyo3(signature = (body, inertial, weights=None))]
#[allow(
    clippy::type_complexity,
    reason = "the tuple of numpy arrays Python receives"
)]
fn quest_batch<'py>(
    py: Python<'py>,
    body: PyReadonlyArray3<'_, f64>,
    inertial: PyReadonlyArray3<'_, f64>,
    weights: Option<PyReadonlyArray2<'_, f64>>,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
)> {
    let (b, v) = (body.as_array(), inertial.as_array());
    let (nf, ns) = (b.shape()[0], b.shape()[1]);
    if b.shape()[2] != 3 {
        return Err(shape_err("body", "(F, N, 3)", b.shape()));
    }
    if v.shape() != b.shape() {
        return Err(shape_err("inertial", "that of body (F, N, 3)", v.shape()));
    }
    let (bv, vv) = (lanes3(&b), lanes3(&v));
    let wv: Option<Vec<f64>> = match &weights {
        Some(w) => {
            let w = w.as_array();
            if w.shape() != [nf, ns] {
                return Err(shape_err("weights", "(F, N)", w.shape()));
            }
            Some(w.iter().copied().collect())
        }
        None => None,
    };
    let res = detach(py, || {
        let mut q = Vec::with_capacity(nf);
        for f in 0..nf {
            let (lo, hi) = (f * ns, (f + 1) * ns);
            let w = wv.as_ref().map(|w| &w[lo..hi]);
            match attitude::quest(&bv[lo..hi], &vv[lo..hi], w) {
                Ok(s) => q.push(s),
                Err(e) => return Err((f, e)),
            }
        }
        Ok(q)
    })?;
    let sols = res.map_err(|(f, e)| StarcalError::new_err(format!("frame {f}: {e}")))?;
    let quat = Array2::from_shape_fn((nf, 4), |(f, k)| sols[f].quaternion.to_array()[k]);
    let lam: Array1<f64> = sols.iter().map(|s| s.lambda_max).collect();
    let loss: Array1<f64> = sols.iter().map(|s| s.loss).collect();
    Ok((
        quat.into_pyarray(py),
        lam.into_pyarray(py),
        loss.into_pyarray(py),
    ))
}

/// Davenport q-method: quaternion (4,).
#[pyfunction]
#[pyo3(signature = (body, inertial, weights=None))]
fn qmethod<'py>(
    py: Python<'py>,
    body: PyReadonlyArray2<'_, f64>,
    inertial: PyReadonlyArray2<'_, f64>,
    weights: Option<PyReadonlyArray1<'_, f64>>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let b = vecs3("body", &body)?;
    let v = vecs3("inertial", &inertial)?;
    let w: Option<Vec<f64>> = weights.map(|w| w.as_array().to_vec());
    let q = attitude::qmethod(&b, &v, w.as_deref()).map_err(err)?;
    Ok(quat_array(py, q))
}

/// Attitude covariance (3, 3) rad² of QUEST's measurement model for a centroid sigma (rad),
/// one for every star or one per star (N,).
#[pyfunction]
fn attitude_covariance<'py>(
    py: Python<'py>,
    body: PyReadonlyArray2<'_, f64>,
    sigma_rad: &Bound<'_, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let b = vecs3("body", &body)?;
    let sigma = if sigma_rad.is_instance_of::<pyo3::types::PyFloat>()
        || sigma_rad.is_instance_of::<pyo3::types::PyInt>()
    {
        vec![sigma_rad.extract::<f64>()?; b.len()]
    } else {
        match column::<f64>(sigma_rad, "float64")? {
            one if one.len() == 1 => vec![one[0]; b.len()],
            per_star if per_star.len() == b.len() => per_star,
            other => {
                return Err(PyValueError::new_err(format!(
                    "sigma_rad must be one value or one per star ({}), got {}",
                    b.len(),
                    other.len()
                )))
            }
        }
    };
    let p = attitude::covariance(&b, &sigma).map_err(err)?;
    Ok(Array2::from_shape_fn((3, 3), |(i, j)| p[(i, j)]).into_pyarray(py))
}

/// Attitude matrix A(q) (3, 3) of seed 000 eq. 18.
#[pyfunction]
fn attitude_matrix<'py>(
    py: Python<'py>,
    q: PyReadonlyArray1<'_, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a = quat_from("q", &q)?.to_dcm();
    Ok(Array2::from_shape_fn((3, 3), |(i, j)| a[(i, j)]).into_pyarray(py))
}

/// Yaw, pitch, roll in degrees (seed 000 eq. 31).
#[pyfunction]
fn ypr_deg(q: PyReadonlyArray1<'_, f64>) -> PyResult<(f64, f64, f64)> {
    let (y, p, r) = quat_from("q", &q)?.to_ypr();
    Ok((math::rad2deg(y), math::rad2deg(p), math::rad2deg(r)))
}

fn metrics_dict<'py>(py: Python<'py>, m: &Metrics) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("delta_r_arcsec", m.delta_r_arcsec)?;
    d.set_item("delta_r_eq19_arcsec", m.delta_r_eq19_arcsec)?;
    d.set_item("rms_px", m.rms_px)?;
    d.set_item("mean_abs_x_px", m.mean_abs_x_px)?;
    d.set_item("mean_abs_y_px", m.mean_abs_y_px)?;
    d.set_item("max_abs_x_px", m.max_abs_x_px)?;
    d.set_item("max_abs_y_px", m.max_abs_y_px)?;
    d.set_item("n_stars", m.n_stars)?;
    d.set_item("n_pairs", m.n_pairs)?;
    Ok(d)
}

/// A column of any array-like, as numpy functions take them: a contiguous 1-D numpy array of
/// the dtype is copied as is (cheaper for a frame of stars than numpy's borrow tracking), and
/// anything else (lists, other dtypes, strided, misaligned or 2-D arrays) goes through
/// `numpy.array(a, dtype).ravel()` first.
fn column<T: numpy::Element>(a: &Bound<'_, PyAny>, dtype: &str) -> PyResult<Vec<T>> {
    if let Ok(Ok(v)) = a.cast::<PyArray1<T>>().map(PyArrayMethods::to_vec) {
        return Ok(v);
    }
    // a fresh copy: also aligned (arrays that arrive through a pickle, e.g. from Dask, can be
    // misaligned views of the message buffer)
    let np = a.py().import("numpy")?;
    let flat = np
        .call_method1("array", (a, dtype))?
        .call_method0("ravel")?
        .cast_into::<PyArray1<T>>()?;
    flat.to_vec()
        .map_err(|e| PyValueError::new_err(format!("cannot read the column: {e}")))
}

/// Integer frame labels: integer arrays as they are; float arrays only when every value is a
/// whole number (0.1, 0.2 and 0.3 are not cut to one frame 0; a NaN label is an error, not a
/// dropped row); anything else is refused.
fn frame_labels(a: &Bound<'_, PyAny>) -> PyResult<Vec<i64>> {
    let np = a.py().import("numpy")?;
    let kind: String = np
        .call_method1("asarray", (a,))?
        .getattr("dtype")?
        .getattr("kind")?
        .extract()?;
    let bad = |m: String| {
        PyValueError::new_err(format!(
            "frame: labels must be integers (calibrate_file numbers the labels of a file): {m}"
        ))
    };
    match kind.as_str() {
        "i" | "u" | "b" => column::<i64>(a, "int64").map_err(|e| bad(e.to_string())),
        "f" => {
            let v = column::<f64>(a, "float64")?;
            v.iter()
                .enumerate()
                .map(|(i, &x)| {
                    if x.is_finite() && x.fract() == 0.0 && x.abs() < 9.0e15 {
                        Ok(x as i64)
                    } else {
                        Err(bad(format!("row {i} has {x}")))
                    }
                })
                .collect()
        }
        other => Err(bad(format!("an array of dtype kind '{other}'"))),
    }
}

/// Parameter names from a sequence of strings (a string alone is refused, not split).
fn names(what: &str, a: &Bound<'_, PyAny>) -> PyResult<Vec<String>> {
    if a.is_instance_of::<pyo3::types::PyString>() {
        return Err(PyTypeError::new_err(format!(
            "{what} must be a sequence of parameter names, not a string"
        )));
    }
    a.try_iter()?
        .map(|x| x.and_then(|x| x.str().map(|s| s.to_string())))
        .collect()
}

/// What [`calibrate`] found, kept in Rust.
struct CalData {
    report: calib::Report,
    /// Label of each calibrated frame.
    labels: Vec<i64>,
    /// Input rows left out as wrong identifications.
    rejected: Vec<usize>,
    /// Stars used in each calibrated frame.
    n_stars: Vec<usize>,
    /// The cross-validation, if asked for (folds numbered as the input frames).
    cross: Option<calib::CrossValidation>,
    /// Label of every input frame (the folds' frames).
    all_labels: Vec<i64>,
    /// What the fit may hide (`calib::fit_warnings`).
    warnings: Vec<String>,
    /// The camera fitted with chosen effects (`effects=`), its cross-validation, and the labels
    /// of its frames.
    joint: Option<JointData>,
}

/// `calibrate(..., effects=...)`: the joint fit of the camera and the effects.
struct JointData {
    fit: starcal_core::diagnose::joint::JointFit,
    cross: Option<calib::CrossValidation>,
    labels: Vec<i64>,
}

enum CalState {
    /// As calibrated: each field is built into Python objects when it is read.
    Rust(Box<CalData>),
    /// Restored from a pickle: the fields themselves.
    Fields(Py<PyDict>),
}

/// The fields of a [`PyCalibration`], in the order of `to_dict()`.
const CAL_FIELDS: [&str; 20] = [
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
    state: CalState,
}

impl PyCalibration {
    fn field<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        let d = match &self.state {
            CalState::Fields(d) => {
                return d
                    .bind(py)
                    .get_item(name)?
                    .ok_or_else(|| PyAttributeError::new_err(name.to_owned()))
            }
            CalState::Rust(d) => d,
        };
        let r = &d.report.result;
        let n = r.free.len();
        let sigma_of = |p: Param| {
            r.free
                .iter()
                .position(|q| *q == p)
                .map_or(0.0, |i| r.sigma[i])
        };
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
            "before" => Ok(metrics_dict(py, &d.report.before)?.into_any()),
            "after" => Ok(metrics_dict(py, &d.report.after)?.into_any()),
            "sigma0_eq18_arcsec" => {
                (r.sigma0_eq18 * starcal_core::ARCSEC_PER_RAD).into_bound_py_any(py)
            }
            "noise_px_estimate" => r.noise_px_estimate().into_bound_py_any(py),
            "iterations" => r.iterations.into_bound_py_any(py),
            "converged" => r.converged.into_bound_py_any(py),
            "rejected" => d.rejected.as_slice().into_bound_py_any(py),
            "warnings" => d.warnings.as_slice().into_bound_py_any(py),
            "cross_validation" => match &d.cross {
                None => Ok(py.None().into_bound(py)),
                Some(cv) => Ok(cross_dict(py, cv, &d.all_labels)?.into_any()),
            },
            "effects" => match &d.joint {
                None => Ok(py.None().into_bound(py)),
                Some(j) => Ok(joint_dict(py, j)?.into_any()),
            },
            _ => Err(PyAttributeError::new_err(name.to_owned())),
        }
    }
}

/// The dict of `CalibrationResult.effects`.
fn joint_dict<'py>(py: Python<'py>, j: &JointData) -> PyResult<Bound<'py, PyDict>> {
    let f = &j.fit;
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
    match &j.cross {
        None => d.set_item("cross_validation", py.None())?,
        Some(cv) => d.set_item("cross_validation", cross_dict(py, cv, &j.labels)?)?,
    }
    Ok(d)
}

#[pymethods]
impl PyCalibration {
    /// The calibrated camera.
    #[getter]
    fn camera<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "camera")
    }
    /// Every parameter of the camera's model, by name.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "params")
    }
    /// 1-sigma of each parameter (0 for those held fixed).
    #[getter]
    fn sigma<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "sigma")
    }
    /// Names of the estimated parameters, the order of `correlation` and `covariance`.
    #[getter]
    fn free<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "free")
    }
    /// Correlation matrix of the estimated parameters.
    #[getter]
    fn correlation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "correlation")
    }
    /// Covariance matrix of the estimated parameters.
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "covariance")
    }
    /// Label of each calibrated frame.
    #[getter]
    fn frames<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "frames")
    }
    /// Attitude of each frame, scalar-first `q_body_from_inertial` (F, 4).
    #[getter]
    fn quaternions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "quaternions")
    }
    /// 1-sigma of each frame's attitude about the body x, y, z axes, arc-seconds (F, 3).
    #[getter]
    fn attitude_sigma_arcsec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "attitude_sigma_arcsec")
    }
    /// Stars used in each frame.
    #[getter]
    fn n_stars<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "n_stars")
    }
    /// Metrics of the nominal camera (with its best attitudes).
    #[getter]
    fn before<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "before")
    }
    /// Metrics of the calibrated camera.
    #[getter]
    fn after<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "after")
    }
    /// Unit-weight error of seed 001 eq. 18, arc-seconds.
    #[getter]
    fn sigma0_eq18_arcsec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "sigma0_eq18_arcsec")
    }
    /// Centroid noise estimated from the residuals, pixels.
    #[getter]
    fn noise_px_estimate<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "noise_px_estimate")
    }
    /// Iterations performed.
    #[getter]
    fn iterations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "iterations")
    }
    /// Whether the stopping rule was met.
    #[getter]
    fn converged<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "converged")
    }
    /// Input rows left out as wrong identifications.
    #[getter]
    fn rejected<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "rejected")
    }
    /// The cross-validation asked for with `cross_validate` (else None): `by`, the pooled
    /// held-out `rms_px`, `rms_x_px`, `rms_y_px`, `n_stars`, `n_rejected`, and per fold the
    /// arrays `frame`, `star` (-1 by frame), `n_stars`, `n_rejected`, `rms_px`, `rms_x_px`,
    /// `rms_y_px` (pixels).
    #[getter]
    fn cross_validation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "cross_validation")
    }
    /// Warnings about a fit that may read well but is not (not converged, stars the camera
    /// cannot image, residuals far above `noise_px` or any plausible centroid noise), each
    /// saying what to try; as the CLI prints them.
    #[getter]
    fn warnings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "warnings")
    }
    /// With `effects=`: the effects fitted with the camera (`names`, `values` and `sigma` by
    /// effect and parameter, `camera` carrying them, `rms_px` and `rms_px_without` per axis,
    /// `dispersion`, `not_carried`, `cross_validation` refitting them in each fold); else None.
    #[getter]
    fn effects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.field(py, "effects")
    }

    /// All fields in a dict.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        for name in CAL_FIELDS {
            out.set_item(name, self.field(py, name)?)?;
        }
        Ok(out)
    }

    /// The result from the fields of `to_dict()` (unpickling).
    #[staticmethod]
    fn _from_fields(fields: Bound<'_, PyDict>) -> PyResult<Self> {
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

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        Ok((
            slf.get_type().getattr("_from_fields")?,
            (slf.get().to_dict(py)?,),
        ))
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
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
fn cross_dict<'py>(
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
fn calibrate(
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
    let effects: Vec<Effect> = effects
        .map(|f| names("effects", f))
        .transpose()?
        .unwrap_or_default()
        .iter()
        .map(|n| {
            Effect::from_name(n).ok_or_else(|| {
                PyValueError::new_err(format!(
                    "unknown effect '{n}' (known: {})",
                    Effect::ALL.map(Effect::name).join(", ")
                ))
            })
        })
        .collect::<PyResult<_>>()?;
    if !effects.is_empty() && camera.carried().is_some() {
        return Err(PyValueError::new_err(
            "the camera already carries effects: fit effects= from camera.without_effects()",
        ));
    }
    let hold_out = cross_validate
        .map(|v| {
            calib::HoldOut::from_name(v).ok_or_else(|| {
                PyValueError::new_err(format!(
                    "cross_validate must be 'frames', 'stars' or None, got '{v}'"
                ))
            })
        })
        .transpose()?;
    let fix = fix
        .map(|f| names("fix", f))
        .transpose()?
        .unwrap_or_default();
    let free = free
        .map(|f| names("free", f))
        .transpose()?
        .unwrap_or_default();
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
        let (m, t) = (mag_col.clone(), time_col.clone());
        let k = c
            .correct_columns(
                &frame,
                &x,
                &y,
                &ra,
                &dec,
                m.as_deref(),
                temp.as_deref(),
                t.as_deref(),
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
    let mut opts = CalibOptions::all_free(&nominal);
    opts.formulation = match formulation {
        "rodrigues" => Formulation::Rodrigues,
        "euler" => Formulation::Euler,
        other => {
            return Err(PyValueError::new_err(format!(
                "formulation must be 'rodrigues' or 'euler', got '{other}'"
            )))
        }
    };
    opts.solver = match solver {
        "lm" => Solver::LevenbergMarquardt,
        "gn" => Solver::GaussNewton,
        other => {
            return Err(PyValueError::new_err(format!(
                "solver must be 'lm' or 'gn', got '{other}'"
            )))
        }
    };
    for (list, value) in [(&free, true), (&fix, false)] {
        for name in list {
            let p = Param::from_name(name)
                .ok_or_else(|| PyValueError::new_err(format!("unknown parameter '{name}'")))?;
            if value && !nominal.has_param(p) {
                return Err(PyValueError::new_err(format!(
                    "the {} model has no parameter {name}",
                    nominal.model.name()
                )));
            }
            opts.free[p.index()] = value;
        }
    }
    let calib::Grouped { labels, frames, .. } = &grouped;
    let cross = |robust: bool| -> Result<Option<calib::CrossValidation>, Error> {
        hold_out
            .map(|by| {
                let ro = calib::RobustOptions::default();
                calib::cross_validate(&nominal, frames, &opts, robust.then_some(&ro), by)
            })
            .transpose()
    };
    // the camera fitted with the chosen effects on the frames `used` without the `rejected`
    // stars, by the diagnosis's engine
    let rows = &grouped.rows;
    let joint_fit = |used: &[usize],
                     rejected: Option<&Vec<Vec<bool>>>,
                     estimate: f64|
     -> Result<Option<JointData>, Error> {
        if effects.is_empty() {
            return Ok(None);
        }
        use starcal_core::diagnose::{DataFrame, Dataset, Star};
        let mut data = Dataset::default();
        for &k in used {
            let fr = &frames[k];
            let keep = |j: usize| !rejected.is_some_and(|r| r[k][j]);
            let times: Vec<f64> = time_col
                .as_ref()
                .map(|t| {
                    rows[k]
                        .iter()
                        .map(|&i| t[i])
                        .filter(|v| v.is_finite())
                        .collect()
                })
                .unwrap_or_default();
            data.frames.push(DataFrame {
                label: labels[k].to_string(),
                stars: fr
                    .stars
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| keep(*j))
                    .map(|(j, st)| Star {
                        px: st.px,
                        inertial: st.inertial,
                        mag: mag_col
                            .as_ref()
                            .map(|m| m[rows[k][j]])
                            .filter(|m| m.is_finite()),
                        label: format!("row{}", rows[k][j]),
                    })
                    .collect(),
                temp_c: fr.temp_c,
                time_s: (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64),
            });
        }
        let free: Vec<Param> = Param::ALL
            .into_iter()
            .filter(|p| opts.free[p.index()] && nominal.has_param(*p))
            .filter(|p| *p != Param::Fy || !nominal.square_pixels)
            .collect();
        // the centroid noise of the dispersion (the sigmas are quasi-likelihood ones either way)
        let sigma0 = noise_px.unwrap_or(estimate.max(1e-3));
        let fit = starcal_core::diagnose::joint::fit(
            &nominal,
            &data,
            free.clone(),
            sigma0,
            None,
            &effects,
        )?;
        let cross = hold_out
            .map(|by| {
                starcal_core::diagnose::joint::cross_validate(
                    &nominal, &data, free, sigma0, None, &effects, by,
                )
            })
            .transpose()?;
        Ok(Some(JointData {
            fit,
            cross,
            labels: used.iter().map(|&k| labels[k]).collect(),
        }))
    };
    let data = detach(py, || -> Result<CalData, Error> {
        if robust {
            // wrong identifications: screened and gated (calib::robust), reported as input
            // rows; the robust fit is the calibration of the accepted stars, reported as is
            let rob =
                calib::calibrate_robust(&nominal, frames, &opts, &calib::RobustOptions::default())?;
            let accepted = rob.accepted_frames(frames);
            let joint = joint_fit(
                &rob.frames_used,
                Some(&rob.rejected),
                rob.result.noise_px_estimate(),
            )?;
            let report = calib::report_from(&nominal, &accepted, rob.result)?;
            Ok(CalData {
                joint,
                labels: rob.frames_used.iter().map(|&k| labels[k]).collect(),
                rejected: grouped.flagged_rows(&rob.rejected),
                n_stars: accepted.iter().map(|f| f.stars.len()).collect(),
                warnings: calib::fit_warnings(&report.result, &report.after, noise_px),
                report,
                cross: cross(true)?,
                all_labels: labels.clone(),
            })
        } else {
            let report = calib::calibrate_report(&nominal, frames, &opts)?;
            let all: Vec<usize> = (0..frames.len()).collect();
            Ok(CalData {
                joint: joint_fit(&all, None, report.result.noise_px_estimate())?,
                warnings: calib::fit_warnings(&report.result, &report.after, noise_px),
                report,
                labels: labels.clone(),
                rejected: Vec::new(),
                n_stars: frames.iter().map(|f| f.stars.len()).collect(),
                cross: cross(false)?,
                all_labels: labels.clone(),
            })
        }
    })?
    .map_err(err)?;
    Ok(PyCalibration {
        state: CalState::Rust(Box::new(data)),
    })
}

/// Simulates frames at random attitudes from the bundled Hipparcos-2 catalog; returns a dict of
/// arrays (one row per star) and the true quaternions (F, 4).
#[pyfunction]
#[pyo3(signature = (camera, n_frames=1, n_stars=18, mag_limit=6.5, noise_px=0.05, seed=0, epoch=2000.0))]
fn simulate<'py>(
    py: Python<'py>,
    camera: &PyCamera,
    n_frames: usize,
    n_stars: usize,
    mag_limit: f64,
    noise_px: f64,
    seed: u64,
    epoch: f64,
) -> PyResult<Bound<'py, PyDict>> {
    if !(noise_px >= 0.0 && noise_px.is_finite()) {
        return Err(PyValueError::new_err(
            "noise_px must be finite and non-negative",
        ));
    }
    starcal_core::sim::check_counts(n_frames, n_stars).map_err(err)?;
    let cam = camera.inner;
    let effects = camera.carried().cloned();
    let result = detach(py, || -> Result<_, Error> {
        let cat = Catalog::bundled()?;
        let opts = SimOptions {
            mag_limit,
            noise_px,
            max_stars: Some(n_stars),
            epoch,
            margin_px: 2.0,
        };
        let mut rng = Rng::new(seed);
        let mut out = Vec::with_capacity(n_frames);
        for _ in 0..n_frames {
            let (q, mut st) = random_frame(&cam, &cat, &opts, n_stars, &mut rng)?;
            if let Some(e) = &effects {
                let (t, tm) = e.simulation_conditions();
                starcal_core::sim::apply_effects(&cam, q, &mut st, e, t, tm)?;
            }
            out.push((q, st));
        }
        Ok(out)
    })?;
    let frames = result.map_err(err)?;
    let total: usize = frames.iter().map(|f| f.1.len()).sum();
    let mut cols: Vec<Vec<f64>> = (0..8).map(|_| Vec::with_capacity(total)).collect();
    let mut fidx = Vec::with_capacity(total);
    let mut hip = Vec::with_capacity(total);
    for (k, (_, stars)) in frames.iter().enumerate() {
        for s in stars {
            let (ra, dec) = starcal_core::vec_to_radec(&s.inertial);
            fidx.push(k as i64);
            hip.push(i64::from(s.hip));
            for (c, v) in [
                s.observed_px.x,
                s.observed_px.y,
                s.true_px.x,
                s.true_px.y,
                math::rad2deg(ra),
                math::rad2deg(dec),
                s.mag,
                0.0,
            ]
            .into_iter()
            .enumerate()
            {
                cols[c].push(v);
            }
        }
    }
    let d = PyDict::new(py);
    d.set_item("frame", Array1::from(fidx).into_pyarray(py))?;
    d.set_item("star", Array1::from(hip).into_pyarray(py))?;
    for (c, name) in [
        "x_px",
        "y_px",
        "x_true_px",
        "y_true_px",
        "ra_deg",
        "dec_deg",
        "mag",
    ]
    .iter()
    .enumerate()
    {
        d.set_item(*name, Array1::from(cols[c].clone()).into_pyarray(py))?;
    }
    if let Some(e) = &effects {
        // the frames' conditions, where an effect needs them
        let (t, tm) = e.simulation_conditions();
        for (name, v) in [("temp_c", t), ("time_s", tm)] {
            if let Some(v) = v {
                d.set_item(name, Array1::from(vec![v; total]).into_pyarray(py))?;
            }
        }
    }
    let nf = frames.len();
    d.set_item(
        "quaternions",
        Array2::from_shape_fn((nf, 4), |(i, k)| frames[i].0.to_array()[k]).into_pyarray(py),
    )?;
    Ok(d)
}

/// Reads an OBS.csv file into a dict of arrays (frame labels as given, as strings).
#[pyfunction]
fn read_obs<'py>(py: Python<'py>, path: &str) -> PyResult<Bound<'py, PyDict>> {
    let o = io::read_obs(std::path::Path::new(path)).map_err(err)?;
    let d = PyDict::new(py);
    d.set_item(
        "frame",
        o.rows.iter().map(|r| r.frame.clone()).collect::<Vec<_>>(),
    )?;
    let col =
        |f: &dyn Fn(&io::ObsRow) -> f64| Array1::from(o.rows.iter().map(f).collect::<Vec<_>>());
    d.set_item("x_px", col(&|r| r.px.x).into_pyarray(py))?;
    d.set_item("y_px", col(&|r| r.px.y).into_pyarray(py))?;
    d.set_item("ra_deg", col(&|r| r.ra_deg).into_pyarray(py))?;
    d.set_item("dec_deg", col(&|r| r.dec_deg).into_pyarray(py))?;
    d.set_item("mag", col(&|r| r.mag.unwrap_or(f64::NAN)).into_pyarray(py))?;
    d.set_item(
        "temp_c",
        col(&|r| r.temp_c.unwrap_or(f64::NAN)).into_pyarray(py),
    )?;
    d.set_item(
        "time_s",
        col(&|r| r.time_s.unwrap_or(f64::NAN)).into_pyarray(py),
    )?;
    Ok(d)
}

/// The arrays of a diagnosis: per star (in dataset order) its frame index, pixel, magnitude and
/// temperature (NaN when unknown) and the residuals of the trusted and the final model.
fn diagnosis_arrays<'py>(
    py: Python<'py>,
    d: &starcal_core::diagnose::Diagnosis,
    data: &starcal_core::diagnose::Dataset,
) -> PyResult<Bound<'py, PyDict>> {
    let mut frame = Vec::new();
    let (mut x, mut y, mut mag, mut temp) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut rt, mut rf) = (Vec::new(), Vec::new());
    for (k, f) in data.frames.iter().enumerate() {
        for (i, s) in f.stars.iter().enumerate() {
            frame.push(k as i64);
            x.push(s.px.x);
            y.push(s.px.y);
            mag.push(s.mag.unwrap_or(f64::NAN));
            temp.push(f.temp_c.unwrap_or(f64::NAN));
            rt.push(d.trusted_residuals[k][i]);
            rf.push(d.final_residuals[k][i]);
        }
    }
    let n = frame.len();
    let out = PyDict::new(py);
    out.set_item("frame", Array1::from(frame).into_pyarray(py))?;
    out.set_item(
        "frame_labels",
        data.frames
            .iter()
            .map(|f| f.label.clone())
            .collect::<Vec<_>>(),
    )?;
    out.set_item("x_px", Array1::from(x).into_pyarray(py))?;
    out.set_item("y_px", Array1::from(y).into_pyarray(py))?;
    out.set_item("mag", Array1::from(mag).into_pyarray(py))?;
    out.set_item("temp_c", Array1::from(temp).into_pyarray(py))?;
    out.set_item(
        "residual_trusted_px",
        Array2::from_shape_fn((n, 2), |(i, c)| rt[i][c]).into_pyarray(py),
    )?;
    out.set_item(
        "residual_final_px",
        Array2::from_shape_fn((n, 2), |(i, c)| rf[i][c]).into_pyarray(py),
    )?;
    Ok(out)
}

/// The JSON text of a diagnosis, its HTML report in `report` if asked, and its arrays.
fn diagnosis_out<'py>(
    py: Python<'py>,
    d: &starcal_core::diagnose::Diagnosis,
    opts: &starcal_core::diagnose::DiagnoseOptions,
    data: &starcal_core::diagnose::Dataset,
    report: Option<&str>,
    force: bool,
    source: &std::path::Path,
) -> PyResult<(String, Bound<'py, PyDict>)> {
    let v = starcal::diagnosis::diagnosis_json(d, opts);
    if let Some(dir) = report {
        starcal::report::write_report(std::path::Path::new(dir), d, data, &v, source, force)
            .map_err(err)?;
    }
    Ok((v.to_string(), diagnosis_arrays(py, d, data)?))
}

/// Sim-to-real diagnosis of an OBS.csv against a CAMERA.toml (exactly `starcal diagnose`);
/// returns the JSON text of `--json` and the per-star arrays.
#[pyfunction]
#[pyo3(signature = (obs, camera, noise_px=None, free=Vec::new(), effects=Vec::new(), folds=5, alpha=1e-4, threads=0, report=None, stability=20, force=false))]
fn diagnose_files<'py>(
    py: Python<'py>,
    obs: &str,
    camera: &str,
    noise_px: Option<f64>,
    free: Vec<String>,
    effects: Vec<String>,
    folds: usize,
    alpha: f64,
    threads: usize,
    report: Option<&str>,
    stability: usize,
    force: bool,
) -> PyResult<(String, Bound<'py, PyDict>)> {
    let (obs_p, cam_p) = (std::path::Path::new(obs), std::path::Path::new(camera));
    if let Some(dir) = report {
        starcal::report::check_report_dir(std::path::Path::new(dir), force).map_err(err)?;
    }
    let (d, opts, data) = detach(py, || {
        starcal::diagnosis::diagnose_files(
            obs_p, cam_p, noise_px, &free, &effects, folds, alpha, threads, stability,
        )
    })?
    .map_err(err)?;
    diagnosis_out(py, &d, &opts, &data, report, force, obs_p)
}

/// Sim-to-real diagnosis of observations given as arrays (one row per star; NaN in `mag`,
/// `temp_c`, `time_s` for unknown) against the trusted `camera` and `noise_px`.
#[pyfunction]
#[pyo3(signature = (frame, x_px, y_px, ra_deg, dec_deg, camera, noise_px, mag=None, temp_c=None, time_s=None, free=Vec::new(), effects=Vec::new(), folds=5, alpha=1e-4, threads=0, report=None, stability=20, force=false))]
fn diagnose_arrays<'py>(
    py: Python<'py>,
    frame: Vec<String>,
    x_px: PyReadonlyArray1<'_, f64>,
    y_px: PyReadonlyArray1<'_, f64>,
    ra_deg: PyReadonlyArray1<'_, f64>,
    dec_deg: PyReadonlyArray1<'_, f64>,
    camera: &PyCamera,
    noise_px: f64,
    mag: Option<PyReadonlyArray1<'_, f64>>,
    temp_c: Option<PyReadonlyArray1<'_, f64>>,
    time_s: Option<PyReadonlyArray1<'_, f64>>,
    free: Vec<String>,
    effects: Vec<String>,
    folds: usize,
    alpha: f64,
    threads: usize,
    report: Option<&str>,
    stability: usize,
    force: bool,
) -> PyResult<(String, Bound<'py, PyDict>)> {
    use starcal_core::diagnose::{DataFrame, Dataset, Star};
    if let Some(dir) = report {
        starcal::report::check_report_dir(std::path::Path::new(dir), force).map_err(err)?;
    }
    let n = frame.len();
    let cols = [
        ("x_px", &x_px),
        ("y_px", &y_px),
        ("ra_deg", &ra_deg),
        ("dec_deg", &dec_deg),
    ];
    for (name, a) in cols {
        if a.as_array().len() != n {
            return Err(PyValueError::new_err(format!(
                "{name} has {} rows, frame has {n}",
                a.as_array().len()
            )));
        }
    }
    let opt = |name: &str, a: &Option<PyReadonlyArray1<'_, f64>>| -> PyResult<Option<Vec<f64>>> {
        match a {
            None => Ok(None),
            Some(a) if a.as_array().len() == n => Ok(Some(a.as_array().to_vec())),
            Some(a) => Err(PyValueError::new_err(format!(
                "{name} has {} rows, frame has {n}",
                a.as_array().len()
            ))),
        }
    };
    let (mag, temp, time) = (
        opt("mag", &mag)?,
        opt("temp_c", &temp_c)?,
        opt("time_s", &time_s)?,
    );
    let (mut x, mut y, mut ra, mut dec) = (
        x_px.as_array().to_vec(),
        y_px.as_array().to_vec(),
        ra_deg.as_array().to_vec(),
        dec_deg.as_array().to_vec(),
    );
    // the effects the camera carries: the diagnosis sees camera pixels and apparent directions
    if let Some(c) = camera.carried() {
        let mut ids = std::collections::HashMap::<&str, i64>::new();
        let labels: Vec<i64> = frame
            .iter()
            .map(|l| {
                let k = ids.len() as i64;
                *ids.entry(l.as_str()).or_insert(k)
            })
            .collect();
        let k = c
            .correct_columns(
                &labels,
                &x,
                &y,
                &ra,
                &dec,
                mag.as_deref(),
                temp.as_deref(),
                time.as_deref(),
            )
            .map_err(err)?;
        (x, y, ra, dec) = (k.x_px, k.y_px, k.ra_deg, k.dec_deg);
    }
    let mut data = Dataset::default();
    // frame label -> index into data.frames
    let mut index = std::collections::HashMap::<&str, usize>::new();
    for i in 0..n {
        if !(x[i].is_finite() && y[i].is_finite()) {
            return Err(StarcalError::new_err(format!(
                "row {i}: pixel is not finite"
            )));
        }
        if !(0.0..360.0).contains(&ra[i]) || !(-90.0..=90.0).contains(&dec[i]) {
            return Err(StarcalError::new_err(format!(
                "row {i}: ra_deg {} / dec_deg {} outside [0, 360) / [-90, 90]",
                ra[i], dec[i]
            )));
        }
        let k = *index.entry(frame[i].as_str()).or_insert_with(|| {
            data.frames.push(DataFrame {
                label: frame[i].clone(),
                ..DataFrame::default()
            });
            data.frames.len() - 1
        });
        let f = &mut data.frames[k];
        let m = mag.as_ref().map(|v| v[i]).filter(|v| v.is_finite());
        f.stars.push(Star {
            px: Vec2::new(x[i], y[i]),
            inertial: radec_deg_to_vec(ra[i], dec[i]),
            mag: m,
            label: format!("row{i}"),
        });
        // one temperature and time per frame: the frame's first finite value
        if f.temp_c.is_none() {
            f.temp_c = temp.as_ref().map(|v| v[i]).filter(|v| v.is_finite());
        }
        if f.time_s.is_none() {
            f.time_s = time.as_ref().map(|v| v[i]).filter(|v| v.is_finite());
        }
    }
    let cam = camera.inner;
    let opts = starcal::diagnosis::options(
        &cam, None, noise_px, &free, &effects, folds, alpha, threads, None, stability,
    )
    .map_err(err)?;
    let d = detach(py, || starcal_core::diagnose::diagnose(&cam, &data, &opts))?.map_err(err)?;
    diagnosis_out(
        py,
        &d,
        &opts,
        &data,
        report,
        force,
        std::path::Path::new("(arrays)"),
    )
}

/// Writes a Monte Carlo result (the dict of `montecarlo`, possibly merged from a cluster) to
/// `path` with the CLI's writers: Parquet if the name ends in `.parquet`, CSV otherwise.
#[pyfunction]
fn write_montecarlo(
    path: &str,
    result: &Bound<'_, PyDict>,
    frames: usize,
    seed: u64,
) -> PyResult<()> {
    use starcal::montecarlo as mc;
    let get = |k: &str| -> PyResult<Bound<'_, PyAny>> {
        result
            .get_item(k)?
            .ok_or_else(|| PyValueError::new_err(format!("the result has no column '{k}'")))
    };
    let f64s = |k: &str| -> PyResult<Vec<f64>> { get(k)?.extract() };
    let i64s = |k: &str| -> PyResult<Vec<i64>> { get(k)?.extract() };
    let (noise, stars, t0, t1) = (
        f64s("noise_px")?,
        i64s("stars")?,
        f64s("t_min_c")?,
        f64s("t_max_c")?,
    );
    let models: Vec<String> = get("model")?.extract()?;
    let conv: Vec<bool> = get("converged")?.extract()?;
    let trial = i64s("trial")?;
    let cols = [
        f64s("f_err_px")?,
        f64s("x0_err_px")?,
        f64s("y0_err_px")?,
        f64s("interstar_arcsec")?,
        f64s("rms_px")?,
        f64s("attitude_err_arcsec")?,
    ];
    let n = trial.len();
    let lens = [
        noise.len(),
        stars.len(),
        t0.len(),
        t1.len(),
        models.len(),
        conv.len(),
    ];
    if lens
        .iter()
        .chain(cols.iter().map(Vec::len).collect::<Vec<_>>().iter())
        .any(|&l| l != n)
    {
        return Err(PyValueError::new_err(
            "the result's columns differ in length",
        ));
    }
    let mut grid = Vec::with_capacity(n);
    let mut trials = Vec::with_capacity(n);
    for i in 0..n {
        let model = Model::from_name(&models[i]).ok_or_else(|| {
            PyValueError::new_err(format!("row {i}: unknown model '{}'", models[i]))
        })?;
        grid.push(mc::Cell {
            noise_px: noise[i],
            stars: usize::try_from(stars[i]).unwrap_or(0),
            t_min_c: t0[i],
            t_max_c: t1[i],
            model,
        });
        trials.push(mc::Trial {
            cell: i,
            trial: usize::try_from(trial[i]).unwrap_or(0),
            converged: conv[i],
            f_err_px: cols[0][i],
            x0_err_px: cols[1][i],
            y0_err_px: cols[2][i],
            interstar_arcsec: cols[3][i],
            rms_px: cols[4][i],
            attitude_err_arcsec: cols[5][i],
        });
    }
    let s = mc::Settings {
        frames,
        trials: n,
        seed,
        thermal_ppm_per_c: 0.0,
    };
    mc::write(std::path::Path::new(path), &grid, &s, &trials).map_err(err)
}

/// Monte Carlo error budget (`starcal montecarlo`): trials `trial_range` (default all) of every
/// cell of the grid; returns a dict of (N,) arrays, one row per trial.
#[pyfunction]
#[pyo3(signature = (noise_px, stars, temps, models, frames=1, trials=100, seed=2017, thermal_ppm_per_c=19.0, threads=0, trial_range=None))]
fn montecarlo(
    py: Python<'_>,
    noise_px: Vec<f64>,
    stars: Vec<usize>,
    temps: Vec<(f64, f64)>,
    models: Vec<String>,
    frames: usize,
    trials: usize,
    seed: u64,
    thermal_ppm_per_c: f64,
    threads: usize,
    trial_range: Option<(usize, usize)>,
) -> PyResult<Bound<'_, PyDict>> {
    use starcal::montecarlo as mc;
    let temps_s: Vec<String> = temps.iter().map(|(a, b)| format!("{a}:{b}")).collect();
    let grid = mc::cells(
        &noise_px,
        &stars,
        &mc::parse_temps(&temps_s).map_err(err)?,
        &mc::parse_models(&models).map_err(err)?,
    );
    let s = mc::Settings {
        frames,
        trials,
        seed,
        thermal_ppm_per_c,
    };
    let res = detach(py, || mc::run(&grid, &s, trial_range, threads, false))?.map_err(err)?;
    let d = PyDict::new(py);
    let col = |f: &dyn Fn(&mc::Trial) -> f64| Array1::from(res.iter().map(f).collect::<Vec<_>>());
    d.set_item(
        "cell",
        Array1::from(res.iter().map(|r| r.cell as i64).collect::<Vec<_>>()).into_pyarray(py),
    )?;
    d.set_item(
        "trial",
        Array1::from(res.iter().map(|r| r.trial as i64).collect::<Vec<_>>()).into_pyarray(py),
    )?;
    d.set_item("noise_px", col(&|r| grid[r.cell].noise_px).into_pyarray(py))?;
    d.set_item(
        "stars",
        Array1::from(
            res.iter()
                .map(|r| grid[r.cell].stars as i64)
                .collect::<Vec<_>>(),
        )
        .into_pyarray(py),
    )?;
    d.set_item("t_min_c", col(&|r| grid[r.cell].t_min_c).into_pyarray(py))?;
    d.set_item("t_max_c", col(&|r| grid[r.cell].t_max_c).into_pyarray(py))?;
    d.set_item(
        "model",
        res.iter()
            .map(|r| grid[r.cell].model.name())
            .collect::<Vec<_>>(),
    )?;
    d.set_item(
        "converged",
        res.iter().map(|r| r.converged).collect::<Vec<_>>(),
    )?;
    d.set_item("f_err_px", col(&|r| r.f_err_px).into_pyarray(py))?;
    d.set_item("x0_err_px", col(&|r| r.x0_err_px).into_pyarray(py))?;
    d.set_item("y0_err_px", col(&|r| r.y0_err_px).into_pyarray(py))?;
    d.set_item(
        "interstar_arcsec",
        col(&|r| r.interstar_arcsec).into_pyarray(py),
    )?;
    d.set_item("rms_px", col(&|r| r.rms_px).into_pyarray(py))?;
    d.set_item(
        "attitude_err_arcsec",
        col(&|r| r.attitude_err_arcsec).into_pyarray(py),
    )?;
    Ok(d)
}

/// Two 1-D arrays returned together.
type ArrayPair<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>);

/// A lens prescription with its thermal model (the ray tracer of seed 000's ZEMAX stand-in).
#[pyclass(module = "starcal._starcal", name = "Lens", from_py_object)]
#[derive(Clone)]
pub struct PyLens {
    inner: starcal_core::optics::Lens,
    /// The prescription's text and file name, which a pickle carries (glasses come from the
    /// bundled catalog).
    source: (String, String),
}

#[pymethods]
impl PyLens {
    /// Lens(path): reads a prescription TOML (glasses from the bundled SCHOTT data).
    #[new]
    fn new(path: &str) -> PyResult<Self> {
        let text = io::read_text_file(std::path::Path::new(path)).map_err(err)?;
        Self::_from_text(text, path.to_owned())
    }

    /// The lens from a prescription's text (`name`: the file named in errors).
    #[staticmethod]
    fn _from_text(text: String, name: String) -> PyResult<Self> {
        Ok(Self {
            inner: io::parse_lens(&text, &name).map_err(err)?,
            source: (text, name),
        })
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (String, String))> {
        Ok((
            slf.get_type().getattr("_from_text")?,
            slf.borrow().source.clone(),
        ))
    }

    /// Nominal focal length of eq. 12, mm.
    #[getter]
    fn focal_mm(&self) -> f64 {
        self.inner.focal_mm
    }

    /// Paraxial focal length at temperature `temp_c`, mm.
    fn paraxial_efl(&self, temp_c: f64) -> f64 {
        self.inner.at(temp_c).paraxial_efl()
    }

    /// Chief rays: image height h_mm (N,) and emergent angle beta_rad (N,) of eq. 12 for field
    /// angles alpha_deg (N,) at temperature temp_c.
    fn trace<'py>(
        &self,
        py: Python<'py>,
        alpha_deg: PyReadonlyArray1<'_, f64>,
        temp_c: f64,
    ) -> PyResult<ArrayPair<'py>> {
        let tl = self.inner.at(temp_c);
        let a = alpha_deg.as_array();
        let mut h = Vec::with_capacity(a.len());
        let mut b = Vec::with_capacity(a.len());
        for &x in a {
            let cr = tl.chief_ray(math::deg2rad(x)).map_err(err)?;
            h.push(cr.h_mm);
            b.push(self.inner.beta(cr.h_mm));
        }
        Ok((
            Array1::from(h).into_pyarray(py),
            Array1::from(b).into_pyarray(py),
        ))
    }
}

/// Least-squares fit of the angle model (seed 000 eq. 11): returns (a (7,), rms_rad).
#[pyfunction]
#[pyo3(signature = (alpha_rad, beta_rad, temp_c, thermal=true))]
fn fit_angle_model<'py>(
    py: Python<'py>,
    alpha_rad: PyReadonlyArray1<'_, f64>,
    beta_rad: PyReadonlyArray1<'_, f64>,
    temp_c: PyReadonlyArray1<'_, f64>,
    thermal: bool,
) -> PyResult<(Bound<'py, PyArray1<f64>>, f64)> {
    let (a, rms) = starcal_core::camera::angle::fit(
        &alpha_rad.as_array().to_vec(),
        &beta_rad.as_array().to_vec(),
        &temp_c.as_array().to_vec(),
        thermal,
    )
    .map_err(err)?;
    Ok((Array1::from(a.to_vec()).into_pyarray(py), rms))
}

/// An [`starcal_core::ekf::EkfState`] in a pickle: `x, p, l_info, y_info, frames` and the
/// health `(nis_mean, locked_frames, divergences, resets)`.
type PyEkfState = (
    [f64; 7],
    [[f64; 7]; 7],
    [[f64; 7]; 7],
    [[f64; 7]; 7],
    usize,
    (f64, usize, usize, usize),
);

/// What a pickled filter holds: camera, `centroid_sigma_rad, p0_sigma, q_sigma, form, gate`
/// and the state.
type EkfReduce = (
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
fn ekf_star(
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
const PY_EKF_MAX: usize = 32;

/// The on-orbit EKF of seed 000 (fixed size, at most 32 stars per frame).
#[pyclass(module = "starcal._starcal", name = "Ekf", from_py_object)]
#[derive(Clone)]
pub struct PyEkf {
    inner: starcal_core::ekf::Ekf<PY_EKF_MAX>,
    camera: CoreCamera,
}

impl PyEkf {
    /// The settings of `Ekf(...)` before the sigmas (the default ones), checking the camera and
    /// the form.
    fn config(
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
    fn with_config(camera: &PyCamera, cfg: starcal_core::ekf::EkfConfig) -> PyResult<Self> {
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
    fn new(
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
    fn _restore(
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
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, EkfReduce)> {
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
    fn update<'py>(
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
    fn update_batch<'py>(
        &mut self,
        py: Python<'py>,
        frame: PyReadonlyArray1<'_, i64>,
        x_px: PyReadonlyArray1<'_, f64>,
        y_px: PyReadonlyArray1<'_, f64>,
        ra_deg: PyReadonlyArray1<'_, f64>,
        dec_deg: PyReadonlyArray1<'_, f64>,
        temp_c: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        use starcal_core::ekf::{EkfStar, UpdateReport};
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
        let temps: Vec<f64> = runs.iter().map(|run| t[run.1]).collect();
        let cam = self.camera;
        let ekf = &mut self.inner;
        let (reps, xs, sig, failed) = detach(py, || {
            let mut reps: Vec<UpdateReport> = Vec::with_capacity(runs.len());
            let mut xs = Vec::with_capacity(runs.len());
            let mut sig = Vec::with_capacity(runs.len());
            for (k, run) in runs.iter().enumerate() {
                match ekf.update_many(&cam, &stars[run.1..run.2], temps[k]) {
                    Ok(rep) => {
                        reps.push(rep);
                        xs.push(ekf.x);
                        sig.push(ekf.sigma());
                    }
                    Err(e) => return (reps, xs, sig, Some((run.0, e))),
                }
            }
            (reps, xs, sig, None)
        })?;
        if let Some((id, e)) = failed {
            return Err(StarcalError::new_err(format!("frame {id}: {e}")));
        }
        let nf = reps.len();
        let out = PyDict::new(py);
        let ids: Array1<i64> = runs.iter().map(|run| run.0).collect();
        out.set_item("frame", ids.into_pyarray(py))?;
        let col =
            |f: &dyn Fn(&UpdateReport) -> f64| -> Array1<f64> { reps.iter().map(f).collect() };
        let used: Array1<i64> = reps.iter().map(|r| r.pairs_used as i64).collect();
        let rejected: Array1<i64> = reps.iter().map(|r| r.pairs_rejected as i64).collect();
        out.set_item("pairs_used", used.into_pyarray(py))?;
        out.set_item("pairs_rejected", rejected.into_pyarray(py))?;
        out.set_item("nis", col(&|r| r.nis).into_pyarray(py))?;
        out.set_item(
            "rms_before_arcsec",
            col(&|r| r.rms_before * starcal_core::ARCSEC_PER_RAD).into_pyarray(py),
        )?;
        out.set_item(
            "x",
            Array2::from_shape_fn((nf, 7), |(f, k)| xs[f][k]).into_pyarray(py),
        )?;
        out.set_item(
            "sigma",
            Array2::from_shape_fn((nf, 7), |(f, k)| sig[f][k]).into_pyarray(py),
        )?;
        Ok(out)
    }

    /// Current estimate a1..a7, shape (7,).
    #[getter]
    fn x<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        Array1::from(self.inner.x.to_vec()).into_pyarray(py)
    }

    /// 1-sigma of a1..a7, shape (7,).
    #[getter]
    fn sigma<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        Array1::from(self.inner.sigma().to_vec()).into_pyarray(py)
    }

    /// Covariance of a1..a7, shape (7, 7).
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let c = self.inner.covariance();
        Array2::from_shape_fn((7, 7), |(i, j)| c[i][j]).into_pyarray(py)
    }

    /// Frames processed.
    #[getter]
    fn frames(&self) -> usize {
        self.inner.frames
    }

    /// The camera with the current coefficients.
    fn camera(&self) -> PyCamera {
        PyCamera::plain(self.inner.camera(&self.camera))
    }
}

/// The native module `starcal._starcal`.
#[pymodule]
fn _starcal(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("StarcalError", m.py().get_type::<StarcalError>())?;
    // the counts' limits, checked in Python before anything is allocated or split
    m.add("MONTECARLO_MAX_TRIALS", starcal::montecarlo::MAX_TRIALS)?;
    m.add("SIM_MAX_FRAMES", starcal_core::sim::MAX_FRAMES)?;
    m.add_class::<PyCamera>()?;
    m.add_class::<PyLens>()?;
    m.add_class::<PyEkf>()?;
    m.add_class::<PyCalibration>()?;
    m.add_function(wrap_pyfunction!(fit_angle_model, m)?)?;
    m.add_function(wrap_pyfunction!(quest, m)?)?;
    m.add_function(wrap_pyfunction!(quest_batch, m)?)?;
    m.add_function(wrap_pyfunction!(write_montecarlo, m)?)?;
    m.add_function(wrap_pyfunction!(qmethod, m)?)?;
    m.add_function(wrap_pyfunction!(attitude_covariance, m)?)?;
    m.add_function(wrap_pyfunction!(attitude_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(ypr_deg, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(diagnose_files, m)?)?;
    m.add_function(wrap_pyfunction!(diagnose_arrays, m)?)?;
    m.add_function(wrap_pyfunction!(montecarlo, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(read_obs, m)?)?;
    Ok(())
}
