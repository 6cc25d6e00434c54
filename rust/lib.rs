//! affinetrack's Rust core: per-corner Kalman filters, patch correlation,
//! Tomasi–Kanade factorisation, basis and structure least squares, and a spatial
//! index of corners, with pyo3 bindings in the `affinetrack._core` module.
//!
//! The numeric modules are plain Rust (no Python types) so they can be tested and
//! benchmarked without an interpreter; `pieces_py` binds them.

pub mod error;
pub mod factor;
pub mod grid;
pub mod kalman;
pub mod lstsq;
pub mod patch;
pub mod pieces_py;
pub mod py_errors;
pub mod state;
pub mod state_py;
#[cfg(test)]
mod test_rng;

pub mod tracker;
pub mod tracker_py;

use pyo3::prelude::*;

/// The extension module `affinetrack._core`.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // Exceptions and the per-piece functions (kalman, patch, factor, lstsq).
    pieces_py::register_pieces(m)?;

    // ─── tracker: register the CoreTracker class here ─────────────────────────
    tracker_py::register(m)?;

    Ok(())
}
