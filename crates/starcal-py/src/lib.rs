//! Python bindings of starcal: thin `#[pyfunction]` wrappers over `starcal-core` and the
//! `starcal` library, numpy arrays in and out, one module per area (`errors`, `convert`,
//! `camera`, `attitude`, `calibrate`, `data`, `diagnose`, `montecarlo`, `lens`, `ekf`). The
//! Python package `starcal` (in `python/starcal`) re-exports these and adds typed result classes
//! and stubs.
//!
//! Conventions are those of `starcal_core` (pixels top-left origin, scalar-first
//! `q_body_from_inertial`). nalgebra is column-major and numpy row-major: every array crossing the
//! boundary is converted element by element here, never by reinterpreting memory.
#![allow(
    clippy::needless_pass_by_value,
    reason = "pyo3 extracts arguments by value"
)]

mod attitude;
mod calibrate;
mod camera;
mod convert;
mod data;
mod diagnose;
mod ekf;
mod errors;
mod lens;
mod montecarlo;

use pyo3::prelude::*;

/// The native module `starcal._starcal`.
#[pymodule]
fn _starcal(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("StarcalError", m.py().get_type::<errors::StarcalError>())?;
    // the workspace's version, which maturin also gives the wheel (an attribute, not in __all__)
    m.setattr("__version__", env!("CARGO_PKG_VERSION"))?;
    // the counts' limits, checked in Python before anything is allocated or split
    m.add("MONTECARLO_MAX_TRIALS", starcal::montecarlo::MAX_TRIALS)?;
    m.add("SIM_MAX_FRAMES", starcal_core::sim::MAX_FRAMES)?;
    m.add_class::<camera::PyCamera>()?;
    m.add_class::<lens::PyLens>()?;
    m.add("ChiefRays", lens::chief_rays_type(m.py())?)?;
    m.add_class::<ekf::PyEkf>()?;
    m.add_class::<calibrate::PyCalibration>()?;
    m.add_function(wrap_pyfunction!(lens::fit_angle_model, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::quest, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::quest_batch, m)?)?;
    m.add_function(wrap_pyfunction!(montecarlo::write_montecarlo, m)?)?;
    m.add_class::<montecarlo::PyTrialWriter>()?;
    m.add_function(wrap_pyfunction!(attitude::qmethod, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::attitude_covariance, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::attitude_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(attitude::ypr_deg, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate::calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(diagnose::diagnose_files, m)?)?;
    m.add_function(wrap_pyfunction!(diagnose::diagnose_arrays, m)?)?;
    m.add_function(wrap_pyfunction!(montecarlo::montecarlo, m)?)?;
    m.add_function(wrap_pyfunction!(data::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(data::read_obs, m)?)?;
    Ok(())
}
