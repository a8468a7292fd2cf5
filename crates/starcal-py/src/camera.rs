//! `Camera`: the camera model with the effects it carries, pickled as its state.

use crate::convert::{row_err, vecs2, vecs3, Conditions};
use crate::errors::err;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use starcal_core::diagnose::carried::{Carried, Zenith};
use starcal_core::diagnose::Effect;
use starcal_core::{io, Camera as CoreCamera, Model, Param};

/// What a pickled camera holds: `width, height, model, square_pixels, params, temp_c` and the
/// `[effects]` tables it carries (TOML text, empty without).
pub(crate) type CameraState = (f64, f64, &'static str, bool, Vec<f64>, f64, String);

/// A camera: detector, pinhole parameters, a distortion model and the effects a diagnosis found
/// that it carries (`[effects.NAME]` tables of its camera file).
#[pyclass(module = "starcal._starcal", name = "Camera", from_py_object)]
#[derive(Clone)]
pub struct PyCamera {
    pub(crate) inner: CoreCamera,
    pub(crate) effects: Option<Carried>,
}

impl PyCamera {
    pub(crate) fn plain(inner: CoreCamera) -> Self {
        Self {
            inner,
            effects: None,
        }
    }

    /// The carried effects, if the camera has any.
    pub(crate) fn carried(&self) -> Option<&Carried> {
        self.effects.as_ref().filter(|e| !e.is_empty())
    }

    pub(crate) fn map_pixels<'py>(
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

#[pymethods]
impl PyCamera {
    /// Camera(width, height, f_px, x0_px, y0_px, model="radial3", fy_px=None, **coefficients)
    #[new]
    #[pyo3(signature = (width, height, f_px, x0_px, y0_px, model="radial3", fy_px=None, **coefficients))]
    pub(crate) fn new(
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
    pub(crate) fn from_toml(path: &str) -> PyResult<Self> {
        let f = io::read_camera(std::path::Path::new(path)).map_err(err)?;
        Ok(Self {
            inner: f.camera,
            effects: f.effects,
        })
    }

    /// The same camera at operating temperature `temp_c` (°C; used by angle_thermal).
    pub(crate) fn at_temperature(&self, temp_c: f64) -> Self {
        Self {
            inner: self.inner.at_temperature(temp_c),
            effects: self.effects.clone(),
        }
    }

    /// The effects the camera carries: `{name: {parameter: value}}` (empty without).
    #[getter]
    pub(crate) fn effects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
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
    pub(crate) fn effect_reference<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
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
    pub(crate) fn without_effects(&self) -> Self {
        Self::plain(self.inner)
    }

    /// Camera pixels (N, 2) of observed pixels (N, 2) through the carried effects (the same
    /// pixels without effects); `mag` per row, `temp_c` and `time_s` per row or one value
    /// (needed by the effects that use them).
    #[pyo3(signature = (px, mag=None, temp_c=None, time_s=None))]
    pub(crate) fn to_camera_pixels<'py>(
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
    pub(crate) fn to_observed_pixels<'py>(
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
    pub(crate) fn model(&self) -> &'static str {
        self.inner.model.name()
    }

    /// Detector width, px.
    #[getter]
    pub(crate) fn width(&self) -> f64 {
        self.inner.width
    }

    /// Detector height, px.
    #[getter]
    pub(crate) fn height(&self) -> f64 {
        self.inner.height
    }

    /// The camera from the fields of `__reduce__` (unpickling).
    #[staticmethod]
    pub(crate) fn _from_state(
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
    pub(crate) fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, CameraState)> {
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

    pub(crate) fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyCamera>()
            .is_ok_and(|o| o.borrow().inner == self.inner && o.borrow().carried() == self.carried())
    }

    /// Consistent with `==` (a camera is immutable, so it can key a dict).
    pub(crate) fn __hash__(&self) -> u64 {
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
    pub(crate) fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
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
    pub(crate) fn pixel_to_vector<'py>(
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
    pub(crate) fn vector_to_pixel<'py>(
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

    pub(crate) fn __repr__(&self) -> String {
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
