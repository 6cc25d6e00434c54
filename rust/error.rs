//! The one error type of the Rust core. Every fallible public function returns
//! `Result<_, TrackError>`; the bindings map each variant to a Python exception
//! (`InvalidInput` → `ValueError`, `Degenerate` → `DegenerateError`,
//! `Numerical` → `NumericalError`).

use std::fmt;

/// What went wrong, by meaning. The string says what and why, for a person.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TrackError {
    /// The caller passed something malformed: wrong length, non-finite value,
    /// parameter out of range. Fix the call.
    InvalidInput(String),
    /// The data are well formed but cannot support the computation: too few
    /// points, a rank-deficient design, a singular structure. A status, not a bug.
    Degenerate(String),
    /// A numerical procedure failed on valid data (no convergence, a covariance
    /// that lost positive definiteness).
    Numerical(String),
}

impl fmt::Display for TrackError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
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
        let e: Box<dyn std::error::Error> = Box::new(TrackError::Numerical("x".into()));
        assert_eq!(e.to_string(), "numerical failure: x");
    }
}
