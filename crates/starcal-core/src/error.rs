//! The error type of starcal.
//!
//! Errors are values: degenerate geometry, a non-finite input, a fit that does not converge or a
//! malformed input file are each an [`Error`], never a panic.

#[cfg(feature = "alloc")]
use alloc::string::String;
use core::fmt;

/// Everything that can go wrong in starcal-core.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// Fewer observations than the problem needs.
    TooFewStars {
        /// How many are needed.
        needed: usize,
        /// How many were given.
        got: usize,
    },
    /// The geometry does not determine the answer (parallel vectors, all stars on a line, ...).
    Degenerate(&'static str),
    /// A NaN or infinite value where a finite number is required.
    NonFinite(&'static str),
    /// A direction that does not reach the detector (at or behind the image plane).
    BehindCamera,
    /// An iteration (a model inverse, a fit) did not converge.
    NoConvergence {
        /// What was being iterated.
        what: &'static str,
        /// Iterations spent.
        iterations: usize,
    },
    /// A matrix that must be symmetric positive definite is not.
    NotPositiveDefinite(&'static str),
    /// A parameter is out of its valid range.
    InvalidParameter {
        /// Parameter name as in the camera file.
        name: &'static str,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// Two inputs that must have the same length do not.
    LengthMismatch {
        /// Expected length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// One star cannot be used: its frame and index within the frame (the caller names the
    /// input line).
    Star {
        /// Frame index (position in the input).
        frame: usize,
        /// Star index within the frame.
        star: usize,
        /// What is wrong with it.
        what: &'static str,
    },
    /// A carried effect needs a value the star does not have (its magnitude, the frame's
    /// temperature or time); the caller names the input line.
    Missing {
        /// The column it would come from (`mag`, `temp_c`, `time_s`).
        column: &'static str,
        /// The effect that needs it.
        effect: &'static str,
    },
    /// A worker thread of a parallel computation panicked: a bug, reported as an error rather
    /// than a result computed without that worker's share.
    WorkerPanicked(&'static str),
    /// Bad content in an input file: names the file, the 1-based line and the field.
    #[cfg(feature = "alloc")]
    Input {
        /// File name as given by the user.
        file: String,
        /// 1-based line number (0 when the problem is the whole file).
        line: usize,
        /// Column or key name (empty when none applies).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// Bad content in a row of in-memory columns (arrays from Python, [`crate::calib::Columns`]):
    /// names the 0-based row index and the column.
    #[cfg(feature = "alloc")]
    Row {
        /// 0-based row index into the columns.
        row: usize,
        /// Column name.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::TooFewStars { needed, got } => {
                write!(f, "too few stars: need at least {needed}, got {got}")
            }
            Error::Degenerate(what) => write!(f, "degenerate geometry: {what}"),
            Error::NonFinite(what) => write!(f, "non-finite value in {what}"),
            Error::BehindCamera => write!(f, "direction does not reach the detector"),
            Error::Missing { column, effect } => write!(
                f,
                "the camera's effect '{effect}' needs '{column}', which is missing"
            ),
            Error::WorkerPanicked(what) => {
                write!(f, "internal error: a worker thread of {what} panicked")
            }
            Error::NoConvergence { what, iterations } => {
                write!(f, "{what} did not converge in {iterations} iterations")
            }
            Error::NotPositiveDefinite(what) => write!(f, "not positive definite: {what}"),
            Error::InvalidParameter { name, reason } => write!(f, "invalid {name}: {reason}"),
            Error::LengthMismatch { expected, got } => {
                write!(f, "length mismatch: expected {expected}, got {got}")
            }
            Error::Star { frame, star, what } => {
                write!(f, "star {star} of frame {frame}: {what}")
            }
            #[cfg(feature = "alloc")]
            Error::Input {
                file,
                line,
                field,
                message,
            } => {
                write!(f, "{file}")?;
                if *line > 0 {
                    write!(f, ":{line}")?;
                }
                if !field.is_empty() {
                    write!(f, ": field '{field}'")?;
                }
                write!(f, ": {message}")
            }
            #[cfg(feature = "alloc")]
            Error::Row {
                row,
                field,
                message,
            } => write!(f, "row {row}, field '{field}': {message}"),
        }
    }
}

#[cfg(feature = "alloc")]
impl Error {
    /// An [`Error::Input`]: bad content of `file` at its 1-based `line` (0: the whole file) in
    /// `field` (empty: none applies).
    pub fn input(
        file: impl Into<String>,
        line: usize,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Input {
            file: file.into(),
            line,
            field: field.into(),
            message: message.into(),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}

/// Longest input text an error message quotes, bytes.
pub const QUOTE_MAX: usize = 60;

/// `s` as an error message quotes it: whole up to [`QUOTE_MAX`] bytes, else its start and its
/// length (a 10 MB field or a header of two million columns is not echoed whole).
#[cfg(feature = "alloc")]
pub fn short(s: &str) -> String {
    if s.len() <= QUOTE_MAX {
        return String::from(s);
    }
    let mut end = QUOTE_MAX;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    alloc::format!("{}... ({} bytes)", &s[..end], s.len())
}

/// A number as error messages quote it: plain from 10^-4 to 10^7, in exponent form outside
/// (`1e300` and `1e-160`, not three hundred digits).
#[cfg(feature = "alloc")]
pub fn num_text(x: f64) -> String {
    if x == 0.0 || !x.is_finite() || (1e-4..1e7).contains(&x.abs()) {
        alloc::format!("{x}")
    } else {
        alloc::format!("{x:e}")
    }
}

/// Result alias used across the crate.
pub type Result<T> = core::result::Result<T, Error>;
