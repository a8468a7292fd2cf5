//! Attitude: QUEST (single and batched), the q-method, covariance, attitude matrix, yaw/pitch/roll.

use crate::convert::{column, lanes3, quat_array, quat_from, values_of, vecs3, vecs3_of};
use crate::errors::{detach, detach_if, err, shape_err, StarcalError};
use numpy::ndarray::{Array1, Array2};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyTuple;
use starcal_core::{attitude, math};

/// Optimal attitude by QUEST from body (N, 3) and inertial (N, 3) unit vectors, weights (N,) or
/// None (equal); float64 arrays go straight in, anything else numpy converts. Returns
/// `starcal.QuestResult(quaternion, lambda_max, loss)`.
///
/// This is `starcal.quest` itself (no Python wrapper): a call from Python costs little more than
/// the work. The arrays are copied out without numpy's borrow tracking (`to_vec`, the data of a
/// C-contiguous array), and the result is made as its named tuple's `__new__` makes it.
#[pyfunction]
#[pyo3(signature = (body, inertial, weights=None))]
pub(crate) fn quest<'py>(
    py: Python<'py>,
    body: &Bound<'py, PyAny>,
    inertial: &Bound<'py, PyAny>,
    weights: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let b = vecs3_of("body", body)?;
    let v = vecs3_of("inertial", inertial)?;
    let w = match weights.filter(|w| !w.is_none()) {
        Some(w) => Some(values_of("weights", w, b.len())?),
        None => None,
    };
    let s = detach_if(py, b.len(), || attitude::quest(&b, &v, w.as_deref()))?.map_err(err)?;
    static RESULT: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    static TUPLE_NEW: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    let cls = RESULT.import(py, "starcal", "QuestResult")?;
    let tuple_new = TUPLE_NEW
        .get_or_try_init(py, || {
            PyResult::Ok(
                py.import("builtins")?
                    .getattr("tuple")?
                    .getattr("__new__")?
                    .unbind(),
            )
        })?
        .bind(py);
    let q = PyArray1::from_slice(py, &s.quaternion.to_array());
    let fields = PyTuple::new(
        py,
        [
            q.into_any(),
            s.lambda_max.into_pyobject(py)?.into_any(),
            s.loss.into_pyobject(py)?.into_any(),
        ],
    )?;
    tuple_new.call1((cls, fields))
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
pub(crate) fn quest_batch<'py>(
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
pub(crate) fn qmethod<'py>(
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
pub(crate) fn attitude_covariance<'py>(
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
pub(crate) fn attitude_matrix<'py>(
    py: Python<'py>,
    q: PyReadonlyArray1<'_, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a = quat_from("q", &q)?.to_dcm();
    Ok(Array2::from_shape_fn((3, 3), |(i, j)| a[(i, j)]).into_pyarray(py))
}

/// Yaw, pitch, roll in degrees (seed 000 eq. 31).
#[pyfunction]
pub(crate) fn ypr_deg(q: PyReadonlyArray1<'_, f64>) -> PyResult<(f64, f64, f64)> {
    let (y, p, r) = quat_from("q", &q)?.to_ypr();
    Ok((math::rad2deg(y), math::rad2deg(p), math::rad2deg(r)))
}
