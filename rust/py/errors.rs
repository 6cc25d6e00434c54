//! Python side of the error type: the exception hierarchy, the one mapping from
//! [`TrackError`], and [`guard`], which turns a Rust panic into an exception so that no
//! panic ever crosses into Python.
//!
//! ```text
//! AffineTrackError(Exception)
//! ├── DegenerateError     ← TrackError::Degenerate
//! ├── NumericalError      ← TrackError::Numerical
//! ├── FrameError(…, ValueError)   ← TrackError::InvalidFrame
//! └── ConfigError(…, ValueError)  ← TrackError::InvalidConfig
//! ValueError              ← TrackError::InvalidInput
//! ```
//! `FrameError` and `ConfigError` are defined once, in `affinetrack.errors` (they are also
//! `ValueError`s, which `create_exception!` cannot express); their classes are looked up
//! once and cached.

use std::any::Any;
use std::panic::{catch_unwind, AssertUnwindSafe};

use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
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

static FRAME_ERROR: PyOnceLock<Option<Py<PyType>>> = PyOnceLock::new();
static CONFIG_ERROR: PyOnceLock<Option<Py<PyType>>> = PyOnceLock::new();

/// `affinetrack.errors.<name>(msg)` (cached class); a plain `ValueError` if that module
/// cannot be imported (it always can once `_core` is loaded by the package).
fn python_value_error(
    py: Python<'_>,
    cell: &PyOnceLock<Option<Py<PyType>>>,
    name: &str,
    msg: String,
) -> PyErr {
    let ty = cell.get_or_init(py, || {
        py.import("affinetrack.errors")
            .and_then(|m| m.getattr(name))
            .ok()
            .and_then(|t| t.cast_into::<PyType>().ok())
            .map(Bound::unbind)
    });
    match ty {
        Some(ty) => PyErr::from_type(ty.bind(py).clone(), msg),
        None => PyValueError::new_err(msg),
    }
}

/// `FrameError` (a `ValueError`): the frame is not a usable image for this stream.
pub fn frame_error(py: Python<'_>, msg: String) -> PyErr {
    python_value_error(py, &FRAME_ERROR, "FrameError", msg)
}

/// `ConfigError` (a `ValueError`): a configuration value is missing or out of range.
pub fn config_error(py: Python<'_>, msg: String) -> PyErr {
    python_value_error(py, &CONFIG_ERROR, "ConfigError", msg)
}

/// The one mapping: each variant to its exception (messages without the kind prefix).
impl From<TrackError> for PyErr {
    fn from(e: TrackError) -> PyErr {
        match e {
            TrackError::InvalidFrame(m) => Python::attach(|py| frame_error(py, m)),
            TrackError::InvalidConfig(m) => Python::attach(|py| config_error(py, m)),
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

/// Add the exception classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("AffineTrackError", py.get_type::<AffineTrackError>())?;
    m.add("DegenerateError", py.get_type::<DegenerateError>())?;
    m.add("NumericalError", py.get_type::<NumericalError>())?;
    Ok(())
}
