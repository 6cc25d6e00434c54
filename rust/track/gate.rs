//! The one gate: is a corner close enough to a prediction, in Mahalanobis distance under
//! the prediction's 2 × 2 covariance? Used by Kalman matching (S = H P Hᵀ + R), forced
//! matching and the structure outlier test (the structure prediction covariance).
//!
//! The distance is dᵀ C⁻¹ d with C⁻¹ the explicit 2 × 2 inverse, computed once per
//! prediction and applied to every candidate. (A Cholesky solve would be the textbook
//! choice, but it rounds differently in the last bits and so changes recorded outputs;
//! for a 2 × 2 covariance the explicit inverse is as accurate. `tests/golden` pins it.)

use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};

use crate::core::kalman;

/// A prediction's gate: the inverse of its covariance.
#[derive(Clone, Copy, Debug)]
pub struct Gate {
    inv: Matrix2<f64>,
}

impl Gate {
    /// The gate of covariance `c`; `None` if `c` is singular (no gate can be drawn).
    pub fn new(c: &Matrix2<f64>) -> Option<Gate> {
        c.try_inverse().map(|inv| Gate { inv })
    }

    /// The Kalman gate of a filter with covariance `p` and measurement variance `r`
    /// (S = H P Hᵀ + r I).
    pub fn innovation(p: &Matrix4<f64>, r: f64) -> Option<Gate> {
        Gate::new(&kalman::innovation_cov(p, r))
    }

    /// d² = dᵀ C⁻¹ d of the offset `d` = corner − prediction.
    pub fn distance2(&self, d: &Vector2<f64>) -> f64 {
        d.dot(&(self.inv * d))
    }

    /// Whether `d` lies outside the gate `chi2` (d² > chi2).
    pub fn excludes(&self, d: &Vector2<f64>, chi2: f64) -> bool {
        self.distance2(d) > chi2
    }
}

/// Squared Mahalanobis distance of a measurement `z` from the filter's prediction
/// (`d = z − H x`, S = H P Hᵀ + r I) through the tracker's [`Gate`]; `None` if S is not
/// positive definite or the result is not finite.
pub fn mahalanobis2(p: &Matrix4<f64>, r: f64, x: &Vector4<f64>, z: [f64; 2]) -> Option<f64> {
    let s = kalman::innovation_cov(p, r);
    if !(s[(0, 0)] > 0.0 && s.determinant() > 0.0) {
        return None;
    }
    let d = Vector2::new(z[0] - x[0], z[1] - x[1]);
    let d2 = Gate::new(&s)?.distance2(&d);
    d2.is_finite().then_some(d2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mahalanobis_by_hand() {
        let p = Matrix4::from_diagonal(&Vector4::new(3.0, 1.0, 1.0, 1.0));
        let x = Vector4::zeros();
        // S = diag(4, 2): d² = 4²/4 + 2²/2 = 6
        let d2 = mahalanobis2(&p, 1.0, &x, [4.0, 2.0]).unwrap();
        assert!((d2 - 6.0).abs() <= 1e-15);
        assert!(mahalanobis2(&(-p), 1.0, &x, [1.0, 1.0]).is_none());
    }

    #[test]
    fn gate_excludes_beyond_chi2_and_singular_has_none() {
        let g = Gate::new(&Matrix2::new(4.0, 0.0, 0.0, 1.0)).unwrap();
        assert!(!g.excludes(&Vector2::new(2.0, 0.0), 1.0)); // d² = 1
        assert!(g.excludes(&Vector2::new(2.0, 0.1), 1.0));
        assert!(Gate::new(&Matrix2::new(1.0, 1.0, 1.0, 1.0)).is_none());
    }
}
