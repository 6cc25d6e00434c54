//! The numeric pieces, plain Rust with no Python types (no pyo3, no numpy): testable and
//! benchmarkable without an interpreter.
//!
//! - [`kalman`]: the constant-velocity corner filter (predict, update, initialise).
//! - [`patch`]: template patches and normalised cross-correlation over a grey frame.
//! - [`grid`]: a uniform-grid spatial index of the frame's corners.
//! - [`factor`]: Tomasi–Kanade factorisation of a measurement matrix.
//! - [`lstsq`]: basis and structure least squares and the prediction covariance.
//! - [`assign`]: scored (track, corner) pairs and the one-to-one assignment by score.
//! - [`egomotion`]: the camera's image motion from block matching on a small pyramid.

pub mod assign;
pub mod egomotion;
pub mod factor;
pub mod grid;
pub mod kalman;
pub mod lstsq;
pub mod patch;
#[cfg(test)]
pub(crate) mod test_rng;
