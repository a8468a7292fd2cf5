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
        .map_err(internal)
}

/// Inputs below this many items run with the GIL held ([`detach_if`]): releasing and taking it
/// back costs about 0.2 µs, more than QUEST on ten stars.
pub(crate) const DETACH_MIN_ITEMS: usize = 1000;

/// [`detach`] for `n` items of work: with the GIL held below [`DETACH_MIN_ITEMS`] (the same
/// panic handling).
pub(crate) fn detach_if<T: Send>(
    py: Python<'_>,
    n: usize,
    f: impl FnOnce() -> T + Send,
) -> PyResult<T> {
    if n >= DETACH_MIN_ITEMS {
        return detach(py, f);
    }
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(internal)
}

/// The `StarcalError` of a panic's payload.
#[allow(
    clippy::needless_pass_by_value,
    reason = "the payload catch_unwind gives"
)]
fn internal(p: Box<dyn std::any::Any + Send>) -> PyErr {
    let what = p
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_default();
    StarcalError::new_err(format!(
        "internal error (a bug in starcal; please report it with the input): {what}"
    ))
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
