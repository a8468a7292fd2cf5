//! The sim-to-real diagnosis of files and of arrays.

use crate::camera::PyCamera;
use crate::errors::{detach, err, StarcalError};
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use starcal::report::{claim_report_dir, ReportDir};
use starcal_core::catalog::radec_deg_to_vec;
use starcal_core::Vec2;

/// The arrays of a diagnosis: per star (in dataset order) its frame index, pixel, magnitude and
/// temperature (NaN when unknown) and the residuals of the trusted and the final model.
pub(crate) fn diagnosis_arrays<'py>(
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
pub(crate) fn diagnosis_out<'py>(
    py: Python<'py>,
    d: &starcal_core::diagnose::Diagnosis,
    opts: &starcal_core::diagnose::DiagnoseOptions,
    data: &starcal_core::diagnose::Dataset,
    report: Option<&ReportDir>,
    source: &std::path::Path,
) -> PyResult<(String, Bound<'py, PyDict>)> {
    let v = starcal::diagnosis::diagnosis_json(d, opts);
    if let Some(dir) = report {
        starcal::report::write_report(dir, d, data, &v, source).map_err(err)?;
    }
    Ok((v.to_string(), diagnosis_arrays(py, d, data)?))
}

/// Sim-to-real diagnosis of an OBS.csv against a CAMERA.toml (exactly `starcal diagnose`);
/// returns the JSON text of `--json` and the per-star arrays.
#[pyfunction]
#[pyo3(signature = (obs, camera, noise_px=None, free=Vec::new(), effects=Vec::new(), folds=5, alpha=1e-4, threads=0, report=None, stability=20, force=false, self_contained=false))]
pub(crate) fn diagnose_files<'py>(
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
    self_contained: bool,
) -> PyResult<(String, Bound<'py, PyDict>)> {
    let (obs_p, cam_p) = (std::path::Path::new(obs), std::path::Path::new(camera));
    let report = report
        .map(|dir| {
            claim_report_dir(std::path::Path::new(dir), &[obs_p, cam_p], force)
                .map(|r| r.self_contained(self_contained))
        })
        .transpose()
        .map_err(err)?;
    let (d, opts, data) = detach(py, || {
        starcal::diagnosis::diagnose_files(
            obs_p, cam_p, noise_px, &free, &effects, folds, alpha, threads, stability,
        )
    })?
    .map_err(err)?;
    diagnosis_out(py, &d, &opts, &data, report.as_ref(), obs_p)
}

/// Sim-to-real diagnosis of observations given as arrays (one row per star; NaN in `mag`,
/// `temp_c`, `time_s` for unknown) against the trusted `camera` and `noise_px`.
#[pyfunction]
#[pyo3(signature = (frame, x_px, y_px, ra_deg, dec_deg, camera, noise_px, mag=None, temp_c=None, time_s=None, free=Vec::new(), effects=Vec::new(), folds=5, alpha=1e-4, threads=0, report=None, stability=20, force=false, self_contained=false))]
pub(crate) fn diagnose_arrays<'py>(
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
    self_contained: bool,
) -> PyResult<(String, Bound<'py, PyDict>)> {
    use starcal_core::diagnose::{DataFrame, Dataset, Star};
    let report = report
        .map(|dir| {
            claim_report_dir(std::path::Path::new(dir), &[], force)
                .map(|r| r.self_contained(self_contained))
        })
        .transpose()
        .map_err(err)?;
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
        report.as_ref(),
        std::path::Path::new("(arrays)"),
    )
}
