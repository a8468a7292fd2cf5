//! Errors: `StarcalError`, core errors and panics turned into it, shape errors.

use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use starcal_core::Error;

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
pub(crate) fn detach<T: Send>(py: Python<'_>, f: impl FnOnce() -> T + Send) -> PyResult<T> {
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
pub(crate) fn err(e: Error) -> PyErr {
    StarcalError::new_err(e.to_string())
}

pub(crate) fn shape_err(name: &str, expected: &str, got: &[usize]) -> PyErr {
    PyValueError::new_err(format!("{name} must have shape {expected}, got {got:?}"))
}
