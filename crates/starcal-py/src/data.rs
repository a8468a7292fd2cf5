//! Data in and out: the seeded simulator and the OBS.csv reader.

use crate::camera::PyCamera;
use crate::errors::{detach, err};
use numpy::ndarray::{Array1, Array2};
use numpy::IntoPyArray;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use starcal_core::catalog::Catalog;
use starcal_core::sim::{Rng, SimOptions, Sky};
use starcal_core::{io, math, Error};

/// Simulates frames at random attitudes from the bundled Hipparcos-2 catalog (or synthetic
/// stars, `starcal_core::sim::synthetic_frame`); returns a dict of arrays (one row per star) and
/// the true quaternions (F, 4).
#[pyfunction]
#[pyo3(signature = (camera, n_frames=1, n_stars=18, mag_limit=6.5, noise_px=0.05, seed=0, epoch=2000.0, synthetic=false))]
#[allow(clippy::too_many_arguments, reason = "the Python signature's keywords")]
pub(crate) fn simulate<'py>(
    py: Python<'py>,
    camera: &PyCamera,
    n_frames: usize,
    n_stars: usize,
    mag_limit: f64,
    noise_px: f64,
    seed: u64,
    epoch: f64,
    synthetic: bool,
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
        let cat = if synthetic {
            None
        } else {
            Some(Catalog::bundled()?)
        };
        let sky = cat.as_ref().map_or(Sky::Synthetic, Sky::Catalog);
        let opts = SimOptions {
            mag_limit,
            noise_px,
            max_stars: Some(n_stars),
            epoch,
            margin_px: 2.0,
        };
        let mut rng = Rng::new(seed);
        starcal_core::sim::simulate(
            &cam,
            effects.as_ref(),
            sky,
            &opts,
            n_frames,
            n_stars,
            &mut rng,
        )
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
pub(crate) fn read_obs<'py>(py: Python<'py>, path: &str) -> PyResult<Bound<'py, PyDict>> {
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
