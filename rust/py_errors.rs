//! Python side of the error type: the exception hierarchy, the mapping from
//! [`TrackError`], and [`guard`], which turns a Rust panic into an exception so
//! that no panic ever crosses into Python.
//!
//! ```text
//! AffineTrackError(Exception)
//! ├── DegenerateError     ← TrackError::Degenerate
//! ├── NumericalError      ← TrackError::Numerical
//! ├── FrameError(…, ValueError)   ← InvalidInput about a frame (CoreTracker.step)
//! └── ConfigError(…, ValueError)  ← InvalidInput about the config (CoreTracker(config))
//! ValueError              ← any other TrackError::InvalidInput
//! ```
//! `FrameError` and `ConfigError` are defined once, in `affinetrack.errors` (they are also
//! `ValueError`s); [`frame_error`] and [`config_error`] raise those classes.

use std::any::Any;
use std::panic::{catch_unwind, AssertUnwindSafe};

use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyType;

use crate::error::TrackError;

create_exception!(
    affinetrack,
    AffineTrackError,
    PyException,
    "Base class of the errors raised by affinetrack's core."
);
create_exception!(
    affinetrack,
    DegenerateError,
    AffineTrackError,
    "The data cannot support the computation (too few corners, planar or collinear structure, singular design)."
);
create_exception!(
    affinetrack,
    NumericalError,
    AffineTrackError,
    "A numerical procedure failed on valid data (no convergence, loss of positive definiteness)."
);

impl From<TrackError> for PyErr {
    fn from(e: TrackError) -> PyErr {
        match e {
            TrackError::InvalidInput(m) => PyValueError::new_err(m),
            TrackError::Degenerate(m) => DegenerateError::new_err(m),
            TrackError::Numerical(m) => NumericalError::new_err(m),
        }
    }
}

/// Text of a panic payload (`panic!` with a literal or a formatted message).
fn panic_message(payload: &(dyn Any + Send)) -> &str {
    if let Some(s) = payload.downcast_ref::<&str>() {
        s
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s
    } else {
        "panic with a non-string payload"
    }
}

/// Run `f`, turning a panic into `AffineTrackError("internal error: …")`.
///
/// Every binding wraps its body in `guard`, so a bug in the core surfaces as a
/// catchable exception and the interpreter survives. (Requires `panic =
/// "unwind"`, which the release profile sets.)
pub fn guard<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(result) => result,
        Err(payload) => Err(AffineTrackError::new_err(format!(
            "internal error: {}",
            panic_message(payload.as_ref())
        ))),
    }
}

/// `affinetrack.errors.<name>(msg)`, the Python-defined errors that are also
/// `ValueError`s (`FrameError`, `ConfigError`); a plain `ValueError` if that module
/// cannot be imported (it always can once `_core` is loaded by the package).
fn python_value_error(py: Python<'_>, name: &str, msg: String) -> PyErr {
    let ty = py
        .import("affinetrack.errors")
        .and_then(|m| m.getattr(name))
        .ok()
        .and_then(|t| t.cast_into::<PyType>().ok());
    match ty {
        Some(ty) => PyErr::from_type(ty, msg),
        None => PyValueError::new_err(msg),
    }
}

/// `FrameError` (a `ValueError`): the frame is not a usable image for this stream.
pub fn frame_error(py: Python<'_>, msg: String) -> PyErr {
    python_value_error(py, "FrameError", msg)
}

/// `ConfigError` (a `ValueError`): a configuration value is missing or out of range.
pub fn config_error(py: Python<'_>, msg: String) -> PyErr {
    python_value_error(py, "ConfigError", msg)
}

/// The message of a [`TrackError`] without its kind prefix.
pub fn message(e: &TrackError) -> &str {
    match e {
        TrackError::InvalidInput(m) | TrackError::Degenerate(m) | TrackError::Numerical(m) => m,
    }
}

/// Add the exception classes to the module.
pub fn register_exceptions(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("AffineTrackError", py.get_type::<AffineTrackError>())?;
    m.add("DegenerateError", py.get_type::<DegenerateError>())?;
    m.add("NumericalError", py.get_type::<NumericalError>())?;
    Ok(())
}
