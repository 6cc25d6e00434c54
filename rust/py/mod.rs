//! The bindings of the `affinetrack._core` extension module (feature `python`).
//!
//! Layers, no cycle: [`errors`] (exceptions, the one `From<TrackError>`, the panic guard)
//! and [`convert`] (every NumPy ⇄ Rust conversion) at the bottom; [`state`] (the state
//! dict) on them; [`tracker`] (`CoreTracker`) and [`pieces`] (one function per core
//! piece) and [`egomotion`] (`EgoMotion`) on top. Every binding: validate → copy small inputs / borrow the frame →
//! compute without the GIL → pack.

pub mod convert;
pub mod egomotion;
pub mod errors;
pub mod pieces;
pub mod state;
pub mod tracker;

use pyo3::prelude::*;

/// Register the exceptions, the piece functions and `CoreTracker` on `_core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    pieces::register(m)?;
    m.add_class::<egomotion::EgoMotion>()?;
    m.add_class::<tracker::CoreTracker>()
}
