//! Per-corner constant image-velocity Kalman filter (Reid & Murray 1996).
//!
//! State x = (x, y, vx, vy) in pixels and pixels/frame, Δt = 1 frame:
//! x(k+1) = F x(k) + v(k) − u(k), z(k) = H x(k) + w(k), with H selecting (x, y),
//! v ~ N(0, Q) white acceleration, w ~ N(0, r I₂) and u(k) = (u_x, u_y, 0, 0) the
//! camera's ego-motion in pixels since the last frame. Fixed-size nalgebra
//! types: nothing here allocates.

use nalgebra::{Cholesky, Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2, Vector4};

use crate::error::TrackError;

/// Process noise of the white-acceleration (piecewise-constant acceleration)
/// model with Δt = 1, per axis `Q_axis = q² [[1/4, 1/2], [1/2, 1]]` (= q² G Gᵀ,
/// G = (Δt²/2, Δt)), arranged for the state order (x, y, vx, vy):
///
/// ```text
/// Q = q² [[1/4, 0,   1/2, 0  ],
///         [0,   1/4, 0,   1/2],
///         [1/2, 0,   1,   0  ],
///         [0,   1/2, 0,   1  ]]
/// ```
/// `q` is the standard deviation of the acceleration in pixels/frame².
pub fn process_noise(q: f64) -> Matrix4<f64> {
    let q2 = q * q;
    // Q = q² G Gᵀ per axis, G = (1/2, 1)
    Matrix4::new(
        0.25 * q2,
        0.0,
        0.5 * q2,
        0.0, //
        0.0,
        0.25 * q2,
        0.0,
        0.5 * q2, //
        0.5 * q2,
        0.0,
        q2,
        0.0, //
        0.0,
        0.5 * q2,
        0.0,
        q2,
    )
}

/// State transition of the constant-velocity model with Δt = 1:
/// `F = [[1,0,1,0],[0,1,0,1],[0,0,1,0],[0,0,0,1]]`.
pub fn transition() -> Matrix4<f64> {
    Matrix4::new(
        1.0, 0.0, 1.0, 0.0, //
        0.0, 1.0, 0.0, 1.0, //
        0.0, 0.0, 1.0, 0.0, //
        0.0, 0.0, 0.0, 1.0,
    )
}

/// Measurement matrix H (2×4) selecting the position (x, y).
fn measurement() -> Matrix2x4<f64> {
    Matrix2x4::new(
        1.0, 0.0, 0.0, 0.0, //
        0.0, 1.0, 0.0, 0.0,
    )
}

/// Time update by one frame, in place:
///
/// `x' = F x − (u_x, u_y, 0, 0)`, `P' = F P Fᵀ + Q`.
///
/// `u` is the ego-motion in pixels since the last frame (the image moves by −u).
pub fn predict(x: &mut Vector4<f64>, p: &mut Matrix4<f64>, q: &Matrix4<f64>, u: [f64; 2]) {
    let f = transition();
    // x' = F x − u
    *x = f * *x - Vector4::new(u[0], u[1], 0.0, 0.0);
    // P' = F P Fᵀ + Q
    *p = f * *p * f.transpose() + q;
}

/// Innovation covariance `S = H P Hᵀ + r I₂` (2×2, pixels²), `r` the measurement
/// noise variance in pixels².
pub fn innovation_cov(p: &Matrix4<f64>, r: f64) -> Matrix2<f64> {
    // S = H P Hᵀ + R = top-left 2×2 block of P + r I
    p.fixed_view::<2, 2>(0, 0).into_owned() + Matrix2::identity() * r
}

/// Measurement update, in place (the standard equations in Joseph form, as
/// filterpy's `KalmanFilter.update` computes them):
///
/// ```text
/// S  = H P Hᵀ + R,         R = r I₂
/// K  = P Hᵀ S⁻¹            (solved with the Cholesky factor of S: S Kᵀ = H P)
/// x' = x + K (z − H x)
/// P' = (I − K H) P (I − K H)ᵀ + K R Kᵀ
/// P' ← (P' + P'ᵀ) / 2
/// ```
///
/// Errors: `InvalidInput` if `r` is not positive and finite or `z` is not
/// finite; `Numerical` if S is not positive definite or the result is not
/// finite. On error `x` and `p` are left unchanged.
pub fn update(
    x: &mut Vector4<f64>,
    p: &mut Matrix4<f64>,
    z: [f64; 2],
    r: f64,
) -> Result<(), TrackError> {
    if !(r.is_finite() && r > 0.0) {
        return Err(TrackError::InvalidInput(format!(
            "measurement variance r must be positive and finite; got {r}"
        )));
    }
    if !(z[0].is_finite() && z[1].is_finite()) {
        return Err(TrackError::InvalidInput(format!(
            "measurement z must be finite; got ({}, {})",
            z[0], z[1]
        )));
    }
    let h = measurement();
    // S = H P Hᵀ + R
    let s = innovation_cov(p, r);
    let chol = Cholesky::new(s).ok_or_else(|| {
        TrackError::Numerical("innovation covariance S is not positive definite".into())
    })?;
    // K = P Hᵀ S⁻¹  ⇔  Kᵀ = S⁻¹ (H P)   (S and P symmetric)
    let hp: Matrix2x4<f64> = h * *p;
    let kt: Matrix2x4<f64> = chol.solve(&hp);
    let k: Matrix4x2<f64> = kt.transpose();
    // x' = x + K (z − H x)
    let innov = Vector2::new(z[0], z[1]) - h * *x;
    let x_new = *x + k * innov;
    // P' = (I − K H) P (I − K H)ᵀ + K R Kᵀ
    let i_kh = Matrix4::identity() - k * h;
    let p_joseph = i_kh * *p * i_kh.transpose() + (k * k.transpose()) * r;
    // P' ← (P' + P'ᵀ) / 2
    let p_new = (p_joseph + p_joseph.transpose()) * 0.5;
    if !(x_new.iter().all(|v| v.is_finite()) && p_new.iter().all(|v| v.is_finite())) {
        return Err(TrackError::Numerical(
            "Kalman update produced a non-finite state or covariance".into(),
        ));
    }
    *x = x_new;
    *p = p_new;
    Ok(())
}

/// Initialise a filter from two consecutive measurements of the same corner:
///
/// ```text
/// x = (z_x, z_y, z_x − z_prev_x + u_x, z_y − z_prev_y + u_y)
/// P = [[r,  0,  r,  0 ],
///      [0,  r,  0,  r ],
///      [r,  0,  2r, 0 ],
///      [0,  r,  0,  2r]]
/// ```
/// i.e. var(x) = var(y) = r, var(vx) = var(vy) = 2r (difference of two
/// measurements), cov(x, vx) = cov(y, vy) = r. The velocity adds back the
/// ego-motion `u` because the model is `z = z_prev + v − u`.
pub fn init_from_two(
    z_prev: [f64; 2],
    z: [f64; 2],
    u: [f64; 2],
    r: f64,
) -> (Vector4<f64>, Matrix4<f64>) {
    // v = z − z_prev + u
    let x = Vector4::new(z[0], z[1], z[0] - z_prev[0] + u[0], z[1] - z_prev[1] + u[1]);
    let p = Matrix4::new(
        r,
        0.0,
        r,
        0.0, //
        0.0,
        r,
        0.0,
        r, //
        r,
        0.0,
        2.0 * r,
        0.0, //
        0.0,
        r,
        0.0,
        2.0 * r,
    );
    (x, p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn process_noise_layout() {
        let q = process_noise(2.0);
        assert_eq!(q[(0, 0)], 1.0);
        assert_eq!(q[(1, 1)], 1.0);
        assert_eq!(q[(0, 2)], 2.0);
        assert_eq!(q[(2, 0)], 2.0);
        assert_eq!(q[(1, 3)], 2.0);
        assert_eq!(q[(2, 2)], 4.0);
        assert_eq!(q[(3, 3)], 4.0);
        assert_eq!(q[(0, 1)], 0.0);
        assert_eq!(q[(0, 3)], 0.0);
        assert_eq!(q, q.transpose());
    }

    #[test]
    fn predict_by_hand() {
        let mut x = Vector4::new(10.0, 20.0, 1.0, -2.0);
        let mut p = Matrix4::from_diagonal(&Vector4::new(1.0, 2.0, 3.0, 4.0));
        let q = process_noise(1.0);
        predict(&mut x, &mut p, &q, [0.5, -0.5]);
        // x' = (10 + 1 − 0.5, 20 − 2 + 0.5, 1, −2)
        assert_eq!(x, Vector4::new(10.5, 18.5, 1.0, -2.0));
        // F P Fᵀ for diagonal P: [[p0+p2, 0, p2, 0], [0, p1+p3, 0, p3], [p2, 0, p2, 0], [0, p3, 0, p3]]
        let expect = Matrix4::new(
            4.0 + 0.25,
            0.0,
            3.0 + 0.5,
            0.0, //
            0.0,
            6.0 + 0.25,
            0.0,
            4.0 + 0.5, //
            3.0 + 0.5,
            0.0,
            3.0 + 1.0,
            0.0, //
            0.0,
            4.0 + 0.5,
            0.0,
            4.0 + 1.0,
        );
        assert_eq!(p, expect);
    }

    #[test]
    fn update_by_hand() {
        // Diagonal P: each coordinate is a scalar filter; position gain p/(p + r).
        let mut x = Vector4::new(0.0, 0.0, 1.0, 1.0);
        let mut p = Matrix4::from_diagonal(&Vector4::new(3.0, 1.0, 5.0, 5.0));
        update(&mut x, &mut p, [4.0, 2.0], 1.0).unwrap();
        // K_x = 3/4, K_y = 1/2; velocities uncorrelated with position stay.
        assert!(close(x[0], 3.0, 1e-15));
        assert!(close(x[1], 1.0, 1e-15));
        assert_eq!((x[2], x[3]), (1.0, 1.0));
        // P_xx = (1 − K)² p + K² r = p r / (p + r)
        assert!(close(p[(0, 0)], 0.75, 1e-15));
        assert!(close(p[(1, 1)], 0.5, 1e-15));
        assert_eq!((p[(2, 2)], p[(3, 3)]), (5.0, 5.0));
    }

    #[test]
    fn update_with_correlation_by_hand() {
        // x-axis only matters: P_axis = [[2, 1], [1, 2]], r = 2.
        let mut x = Vector4::new(0.0, 0.0, 0.0, 0.0);
        let mut p = Matrix4::new(
            2.0, 0.0, 1.0, 0.0, //
            0.0, 2.0, 0.0, 1.0, //
            1.0, 0.0, 2.0, 0.0, //
            0.0, 1.0, 0.0, 2.0,
        );
        update(&mut x, &mut p, [4.0, 0.0], 2.0).unwrap();
        // S = 4, K = (2/4, 1/4) = (0.5, 0.25); x = K·4 = (2, 1)
        assert!(close(x[0], 2.0, 1e-15));
        assert!(close(x[2], 1.0, 1e-15));
        // P' = P − K S Kᵀ = [[2 − 1, 1 − 0.5], [1 − 0.5, 2 − 0.25]]
        assert!(close(p[(0, 0)], 1.0, 1e-14));
        assert!(close(p[(0, 2)], 0.5, 1e-14));
        assert!(close(p[(2, 2)], 1.75, 1e-14));
    }

    #[test]
    fn update_rejects_bad_input_and_leaves_state() {
        let mut x = Vector4::new(1.0, 2.0, 3.0, 4.0);
        let mut p = Matrix4::identity();
        let (x0, p0) = (x, p);
        assert!(matches!(
            update(&mut x, &mut p, [0.0, 0.0], 0.0),
            Err(TrackError::InvalidInput(_))
        ));
        assert!(matches!(
            update(&mut x, &mut p, [f64::NAN, 0.0], 1.0),
            Err(TrackError::InvalidInput(_))
        ));
        let mut bad = -Matrix4::identity() * 10.0;
        assert!(matches!(
            update(&mut x, &mut bad, [0.0, 0.0], 1.0),
            Err(TrackError::Numerical(_))
        ));
        assert_eq!((x, p), (x0, p0));
    }

    #[test]
    fn init_from_two_by_hand() {
        let (x, p) = init_from_two([1.0, 2.0], [4.0, 6.0], [0.5, -1.0], 2.0);
        assert_eq!(x, Vector4::new(4.0, 6.0, 3.5, 3.0));
        assert_eq!(p[(0, 0)], 2.0);
        assert_eq!(p[(2, 2)], 4.0);
        assert_eq!(p[(0, 2)], 2.0);
        assert_eq!(p[(2, 0)], 2.0);
        assert_eq!(p[(0, 1)], 0.0);
        assert!(Cholesky::new(p).is_some());
    }

    fn is_spd(p: &Matrix4<f64>) -> bool {
        p == &p.transpose() && Cholesky::new(*p).is_some()
    }

    proptest! {
        #[test]
        fn covariance_stays_symmetric_positive_definite(
            q in 0.01f64..5.0,
            r in 0.1f64..10.0,
            z0 in prop::array::uniform2(-500.0f64..500.0),
            steps in prop::collection::vec(
                (prop::array::uniform2(-30.0f64..30.0), prop::array::uniform2(-5.0f64..5.0), any::<bool>()),
                1..200,
            ),
        ) {
            let qm = process_noise(q);
            let (mut x, mut p) = init_from_two(z0, z0, [0.0, 0.0], r);
            let mut z = z0;
            for (dz, u, observed) in steps {
                predict(&mut x, &mut p, &qm, u);
                // F P Fᵀ + Q is symmetric only up to rounding; symmetrise to test PD.
                let sym = (p + p.transpose()) * 0.5;
                prop_assert!((p - p.transpose()).abs().max() <= 1e-12 * p.abs().max());
                prop_assert!(Cholesky::new(sym).is_some(), "P not PD after predict: {}", p);
                if observed {
                    z = [z[0] + dz[0], z[1] + dz[1]];
                    update(&mut x, &mut p, z, r).unwrap();
                    prop_assert!(is_spd(&p), "P not SPD after update: {}", p);
                    prop_assert!(Cholesky::new(innovation_cov(&p, r)).is_some());
                }
            }
        }
    }
}
