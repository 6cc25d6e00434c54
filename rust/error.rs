//! The one error type of the Rust core. Every fallible public function returns
//! `Result<_, TrackError>`; the bindings (`rust/py/errors.rs`) map each variant to one
//! Python exception: `InvalidFrame` → `FrameError`, `InvalidConfig` → `ConfigError` (both
//! `ValueError`s), `InvalidInput` → `ValueError`, `Degenerate` → `DegenerateError`,
//! `Numerical` → `NumericalError`.

use std::fmt;

/// What went wrong, by meaning. The string says what and why, for a person.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TrackError {
    /// The frame is not a usable image for this stream (too small, size changed,
    /// non-finite pixels).
    InvalidFrame(String),
    /// A configuration value is out of range.
    InvalidConfig(String),
    /// The caller passed something else malformed: wrong length, non-finite value,
    /// parameter out of range. Fix the call.
    InvalidInput(String),
    /// The data are well formed but cannot support the computation: too few
    /// points, a rank-deficient design, a singular structure. A status, not a bug.
    Degenerate(String),
    /// A numerical procedure failed on valid data (no convergence, a covariance
    /// that lost positive definiteness).
    Numerical(String),
}

impl TrackError {
    /// The message without its kind prefix.
    pub fn message(&self) -> &str {
        match self {
            TrackError::InvalidFrame(m)
            | TrackError::InvalidConfig(m)
            | TrackError::InvalidInput(m)
            | TrackError::Degenerate(m)
            | TrackError::Numerical(m) => m,
        }
    }
}

impl fmt::Display for TrackError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TrackError::InvalidFrame(m) => write!(f, "invalid frame: {m}"),
            TrackError::InvalidConfig(m) => write!(f, "invalid config: {m}"),
            TrackError::InvalidInput(m) => write!(f, "invalid input: {m}"),
            TrackError::Degenerate(m) => write!(f, "degenerate: {m}"),
            TrackError::Numerical(m) => write!(f, "numerical failure: {m}"),
        }
    }
}

impl std::error::Error for TrackError {}

#[cfg(test)]
mod tests {
    use super::TrackError;

    #[test]
    fn display_names_the_kind() {
        let e = TrackError::Degenerate("3 corners, need 5".into());
        assert_eq!(e.to_string(), "degenerate: 3 corners, need 5");
        assert_eq!(e.message(), "3 corners, need 5");
        let e: Box<dyn std::error::Error> = Box::new(TrackError::Numerical("x".into()));
        assert_eq!(e.to_string(), "numerical failure: x");
    }
}
