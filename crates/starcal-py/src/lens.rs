//! `Lens`: the ray-traced thermal lens, and the angle model fitted to it.

use crate::errors::err;
use numpy::ndarray::Array1;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use starcal_core::{io, math};

/// The named tuple `ChiefRays(h_mm, beta_rad)` that [`PyLens::trace`] returns: the units in the
/// field names (it takes the field angle in degrees, `alpha_deg`, and returns the emergent angle
/// in radians, as `fit_angle_model` takes it).
pub(crate) fn chief_rays_type(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    let nt = py
        .import("collections")?
        .getattr("namedtuple")?
        .call1(("ChiefRays", ["h_mm", "beta_rad"]))?;
    nt.setattr("__module__", "starcal._starcal")?;
    nt.setattr(
        "__doc__",
        "Chief rays of Lens.trace: image height h_mm (N,), mm, and emergent angle beta_rad (N,), rad.",
    )?;
    Ok(nt)
}

/// A lens prescription with its thermal model (the ray tracer of seed 000's ZEMAX stand-in).
#[pyclass(module = "starcal._starcal", name = "Lens", from_py_object)]
#[derive(Clone)]
pub struct PyLens {
    pub(crate) inner: starcal_core::optics::Lens,
    /// The prescription's text and file name, which a pickle carries (glasses come from the
    /// bundled catalog).
    pub(crate) source: (String, String),
}

#[pymethods]
impl PyLens {
    /// Lens(path): reads a prescription TOML (glasses from the bundled SCHOTT data).
    #[new]
    pub(crate) fn new(path: &str) -> PyResult<Self> {
        let text = io::read_text_file(std::path::Path::new(path)).map_err(err)?;
        Self::_from_text(text, path.to_owned())
    }

    /// The lens from a prescription's text (`name`: the file named in errors).
    #[staticmethod]
    pub(crate) fn _from_text(text: String, name: String) -> PyResult<Self> {
        Ok(Self {
            inner: io::parse_lens(&text, &name).map_err(err)?,
            source: (text, name),
        })
    }

    pub(crate) fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (String, String))> {
        Ok((
            slf.get_type().getattr("_from_text")?,
            slf.borrow().source.clone(),
        ))
    }

    /// Nominal focal length of eq. 12, mm.
    #[getter]
    pub(crate) fn focal_mm(&self) -> f64 {
        self.inner.focal_mm
    }

    /// Paraxial focal length at temperature `temp_c`, mm.
    pub(crate) fn paraxial_efl(&self, temp_c: f64) -> f64 {
        self.inner.at(temp_c).paraxial_efl()
    }

    /// Chief rays for field angles alpha_deg (N,), degrees, at temperature temp_c, °C: a named
    /// tuple ChiefRays(h_mm, beta_rad) of the image height h_mm (N,), mm, and the emergent angle
    /// beta_rad (N,) of seed 000 eq. 12, radians (the unit fit_angle_model takes).
    pub(crate) fn trace<'py>(
        &self,
        py: Python<'py>,
        alpha_deg: PyReadonlyArray1<'_, f64>,
        temp_c: f64,
    ) -> PyResult<Bound<'py, PyAny>> {
        let tl = self.inner.at(temp_c);
        let a = alpha_deg.as_array();
        let mut h = Vec::with_capacity(a.len());
        let mut b = Vec::with_capacity(a.len());
        for &x in a {
            let cr = tl.chief_ray(math::deg2rad(x)).map_err(err)?;
            h.push(cr.h_mm);
            b.push(self.inner.beta(cr.h_mm));
        }
        py.import("starcal._starcal")?.getattr("ChiefRays")?.call1((
            Array1::from(h).into_pyarray(py),
            Array1::from(b).into_pyarray(py),
        ))
    }
}

/// Least-squares fit of the angle model (seed 000 eq. 11): returns (a (7,), rms_rad).
#[pyfunction]
#[pyo3(signature = (alpha_rad, beta_rad, temp_c, thermal=true))]
pub(crate) fn fit_angle_model<'py>(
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
