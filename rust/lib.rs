//! affinetrack's Rust core: per-corner Kalman filters, patch correlation, Tomasi–Kanade
//! factorisation, basis and structure least squares (Manku et al. 1997).
//!
//! - [`core`]: the numeric pieces, plain Rust (no pyo3, no numpy).
//! - [`track`]: the per-frame tracker, one stage per module over one persistent state.
//! - [`config`], [`error`]: the parameters and the one error type.
//! - `py` (feature `python`): the bindings of the `affinetrack._core` extension module.
//!
//! `cargo test` and `cargo bench` build the core without Python; maturin builds the
//! extension with `--features python,extension-module` (pyproject.toml).

pub mod config;
pub mod core;
pub mod error;
pub mod track;

#[cfg(feature = "python")]
mod py;

pub use crate::core::{assign, egomotion, factor, grid, kalman, lstsq, patch};

/// The extension module `affinetrack._core`.
#[cfg(feature = "python")]
#[pyo3::pymodule]
fn _core(m: &pyo3::Bound<'_, pyo3::types::PyModule>) -> pyo3::PyResult<()> {
    py::register(m)
}
