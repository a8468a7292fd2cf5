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

/// The one place where core errors become Python exceptions (options named as Python's
/// arguments, [`python_names`]).
pub(crate) fn err(e: Error) -> PyErr {
    StarcalError::new_err(python_names(&e.to_string()))
}

/// A `ValueError` from a message of the library (options named as Python's arguments).
pub(crate) fn value_err(m: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(python_names(&m.to_string()))
}

/// A library message with each command-line option (`--noise-px`) named as the Python argument
/// that sets it (`noise_px=`): the functions take the options' names with `_` for `-`, and the
/// switch `--force` is `force=True`. The library's messages name the CLI's options (the CLI
/// prints them as they are).
pub(crate) fn python_names(m: &str) -> String {
    let b = m.as_bytes();
    let mut out = String::with_capacity(m.len());
    let mut i = 0;
    while i < b.len() {
        let option_start = b[i] == b'-'
            && b.get(i + 1) == Some(&b'-')
            && b.get(i + 2).is_some_and(u8::is_ascii_lowercase)
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'-'));
        if !option_start {
            let c = m[i..].chars().next().unwrap_or_default();
            out.push(c);
            i += c.len_utf8().max(1);
            continue;
        }
        let end = (i + 2..b.len())
            .find(|&k| !(b[k].is_ascii_lowercase() || b[k].is_ascii_digit() || b[k] == b'-'))
            .unwrap_or(b.len());
        let name = m[i + 2..end].replace('-', "_");
        out.push_str(&name);
        out.push_str(if name == "force" { "=True" } else { "=" });
        i = end;
    }
    out
}

pub(crate) fn shape_err(name: &str, expected: &str, got: &[usize]) -> PyErr {
    PyValueError::new_err(format!("{name} must have shape {expected}, got {got:?}"))
}
