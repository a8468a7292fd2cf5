//! Conversions between numpy arrays and the core types, per-row conditions and labels.

use crate::errors::{err, shape_err};
use numpy::ndarray::Array1;
use numpy::{
    IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use starcal_core::calib::Metrics;
use starcal_core::diagnose::effects::At;
use starcal_core::{Error, Quaternion, Vec2, Vec3};

pub(crate) fn vecs3(name: &str, a: &PyReadonlyArray2<'_, f64>) -> PyResult<Vec<Vec3>> {
    let v = a.as_array();
    if v.ncols() != 3 {
        return Err(shape_err(name, "(N, 3)", v.shape()));
    }
    Ok(lanes3(&v))
}

/// The vectors along the last axis (of length 3) of an array of any rank, in row-major order.
pub(crate) fn lanes3<D: numpy::ndarray::Dimension>(
    a: &numpy::ndarray::ArrayView<'_, f64, D>,
) -> Vec<Vec3> {
    a.rows()
        .into_iter()
        .map(|r| Vec3::new(r[0], r[1], r[2]))
        .collect()
}

pub(crate) fn vecs2(name: &str, a: &PyReadonlyArray2<'_, f64>) -> PyResult<Vec<Vec2>> {
    let v = a.as_array();
    if v.ncols() != 2 {
        return Err(shape_err(name, "(N, 2)", v.shape()));
    }
    Ok(v.rows()
        .into_iter()
        .map(|r| Vec2::new(r[0], r[1]))
        .collect())
}

pub(crate) fn quat_array(py: Python<'_>, q: Quaternion) -> Bound<'_, PyArray1<f64>> {
    Array1::from(q.to_array().to_vec()).into_pyarray(py)
}

pub(crate) fn quat_from(name: &str, q: &PyReadonlyArray1<'_, f64>) -> PyResult<Quaternion> {
    let v = q.as_array();
    if v.len() != 4 {
        return Err(shape_err(name, "(4,)", v.shape()));
    }
    Quaternion::try_new(v[0], v[1], v[2], v[3]).map_err(err)
}

/// A per-row column of `n` values from an array, a scalar (every row) or None.
pub(crate) fn per_row(
    name: &str,
    a: Option<&Bound<'_, PyAny>>,
    n: usize,
) -> PyResult<Option<Vec<f64>>> {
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
pub(crate) struct Conditions {
    pub(crate) mag: Option<Vec<f64>>,
    pub(crate) temp: Option<Vec<f64>>,
    pub(crate) time: Option<Vec<f64>>,
}

impl Conditions {
    /// The columns of `n` rows (arrays, one value for every row, or None).
    pub(crate) fn new(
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
    pub(crate) fn at(&self, i: usize) -> At {
        let get = |c: &Option<Vec<f64>>| c.as_ref().map(|v| v[i]).filter(|v| v.is_finite());
        At {
            temp_c: get(&self.temp),
            time_s: get(&self.time),
            mag: get(&self.mag),
        }
    }
}

/// An effect's error on row `i` (a missing column names it).
pub(crate) fn row_err(i: usize, e: Error) -> PyErr {
    match e {
        Error::Missing { column, .. } => err(Error::Row {
            row: i,
            field: column,
            message: e.to_string(),
        }),
        other => err(other),
    }
}

pub(crate) fn metrics_dict<'py>(py: Python<'py>, m: &Metrics) -> PyResult<Bound<'py, PyDict>> {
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

/// The data (C order) and the shape of any array-like, as numpy functions take them: a
/// C-contiguous numpy array of the dtype with `ndim` dimensions is copied as is (cheaper for a
/// frame of stars than numpy's borrow tracking), and anything else (lists, other dtypes,
/// strided, Fortran-ordered, misaligned arrays or another number of dimensions) goes through a
/// fresh `numpy.array(a, dtype, order="C")` first (a fresh copy is also aligned: arrays that
/// arrive through a pickle, e.g. from Dask, can be misaligned views of the message buffer).
pub(crate) fn array_data<T: numpy::Element>(
    a: &Bound<'_, PyAny>,
    dtype: &str,
    ndim: usize,
) -> PyResult<(Vec<T>, Vec<usize>)> {
    if let Ok(arr) = a.cast::<PyArrayDyn<T>>() {
        // (`to_vec` copies the memory of any contiguous array: C order is checked here)
        if arr.ndim() == ndim && arr.is_c_contiguous() {
            if let Ok(v) = arr.to_vec() {
                return Ok((v, arr.shape().to_vec()));
            }
        }
    }
    let np = a.py().import("numpy")?;
    let order = PyDict::new(a.py());
    order.set_item("order", "C")?;
    let fresh = np
        .call_method("array", (a, dtype), Some(&order))?
        .cast_into::<PyArrayDyn<T>>()?;
    let v = fresh
        .to_vec()
        .map_err(|e| PyValueError::new_err(format!("cannot read the array: {e}")))?;
    Ok((v, fresh.shape().to_vec()))
}

/// A column of any array-like ([`array_data`]): its values in C order, whatever its shape.
pub(crate) fn column<T: numpy::Element>(a: &Bound<'_, PyAny>, dtype: &str) -> PyResult<Vec<T>> {
    Ok(array_data(a, dtype, 1)?.0)
}

/// The `n` values of a one-dimensional array-like ([`array_data`]); another shape is a
/// `ValueError` naming `name`.
pub(crate) fn values_of(name: &str, a: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<f64>> {
    let (v, shape) = array_data(a, "float64", 1)?;
    if shape.len() != 1 || shape[0] != n {
        return Err(shape_err(name, &format!("({n},)"), &shape));
    }
    Ok(v)
}

/// Vectors from an (N, 3) array-like ([`array_data`]); another shape is a `ValueError` naming
/// `name`. ([`vecs3`] takes a float64 array through numpy's borrow tracking.)
pub(crate) fn vecs3_of(name: &str, a: &Bound<'_, PyAny>) -> PyResult<Vec<Vec3>> {
    let (v, shape) = array_data(a, "float64", 2)?;
    if shape.len() != 2 || shape[1] != 3 {
        return Err(shape_err(name, "(N, 3)", &shape));
    }
    Ok(v.chunks_exact(3)
        .map(|r| Vec3::new(r[0], r[1], r[2]))
        .collect())
}

/// Integer frame labels: integer arrays as they are; float arrays only when every value is a
/// whole number (0.1, 0.2 and 0.3 are not cut to one frame 0; a NaN label is an error, not a
/// dropped row); anything else is refused.
pub(crate) fn frame_labels(a: &Bound<'_, PyAny>) -> PyResult<Vec<i64>> {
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
pub(crate) fn names(what: &str, a: &Bound<'_, PyAny>) -> PyResult<Vec<String>> {
    if a.is_instance_of::<pyo3::types::PyString>() {
        return Err(PyTypeError::new_err(format!(
            "{what} must be a sequence of parameter names, not a string"
        )));
    }
    a.try_iter()?
        .map(|x| x.and_then(|x| x.str().map(|s| s.to_string())))
        .collect()
}
