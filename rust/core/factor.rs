//! Tomasi–Kanade factorisation of a measurement matrix into affine motion and
//! affine structure (Tomasi & Kanade, IJCV 1992), with faer's thin SVD.
//!
//! W (2F × P) holds raw image coordinates, rows ordered x_f0, y_f0, x_f1, y_f1, …
//! After removing the row means (the centroid of the points in every frame),
//! W̃ = W − c 1ᵀ has rank ≤ 3 under an affine camera and W̃ ≈ M S with M (2F × 3)
//! the stacked bases and S (3 × P) the affine coordinates (α, β, γ) of the points.

use faer::Mat;

use crate::error::TrackError;

/// Result of [`factorize`]. Matrices are row-major `Vec<f64>`.
#[derive(Debug, Clone, PartialEq)]
pub struct Factorization {
    /// All min(2F, P) singular values of W̃, non-increasing, pixels.
    pub singular_values: Vec<f64>,
    /// 3, or 2 for degenerate (planar) configurations.
    pub rank: usize,
    /// M, 2F × 3 row-major, pixels: `M = U_r Σ_r / √P`; column 3 is 0 when rank 2.
    pub motion: Vec<f64>,
    /// S transposed, P × 3 row-major, one (α, β, γ) per point: `Sᵀ = √P V_r`, so
    /// each coordinate has unit RMS over the points; γ = 0 when rank 2.
    pub structure: Vec<f64>,
    /// 2F row means of W (pixels): `cᵢ = Σⱼ Wᵢⱼ / P`.
    pub centroid: Vec<f64>,
    /// RMS per coordinate of the rank-r approximation, pixels:
    /// `sqrt(Σ_{i>r} σᵢ² / (2F·P))`.
    pub residual_rms: f64,
}

/// The checks of [`factorize`]: shape, length, ratio, finite entries.
fn check_inputs(
    w: &[f64],
    rows: usize,
    cols: usize,
    degenerate_ratio: f64,
) -> Result<(), TrackError> {
    if rows < 4 || rows % 2 != 0 || cols < 4 {
        return Err(TrackError::InvalidInput(format!(
            "measurement matrix must be 2F × P with 2F ≥ 4 even and P ≥ 4; got {rows} × {cols}"
        )));
    }
    if rows.checked_mul(cols) != Some(w.len()) {
        return Err(TrackError::InvalidInput(format!(
            "measurement matrix of {rows} × {cols} needs {} entries; got {}",
            rows.saturating_mul(cols),
            w.len()
        )));
    }
    if !(degenerate_ratio.is_finite() && degenerate_ratio >= 1.0) {
        return Err(TrackError::InvalidInput(format!(
            "degenerate_ratio must be a finite number >= 1; got {degenerate_ratio}"
        )));
    }
    if let Some(pos) = w.iter().position(|v| !v.is_finite()) {
        return Err(TrackError::InvalidInput(format!(
            "measurement matrix entry ({}, {}) is not finite",
            pos / cols,
            pos % cols
        )));
    }
    Ok(())
}

/// Sign of (uᵢ, vᵢ) for the first three singular vectors: make the largest-|·| entry of uᵢ
/// positive (first on ties).
fn signs(u: faer::MatRef<'_, f64>) -> [f64; 3] {
    let mut sign = [1.0f64; 3];
    for (i, s) in sign.iter_mut().enumerate() {
        let mut best = 0.0f64;
        let mut best_val = 0.0f64;
        for &val in u.col(i).iter() {
            if val.abs() > best {
                best = val.abs();
                best_val = val;
            }
        }
        if best_val < 0.0 {
            *s = -1.0;
        }
    }
    sign
}

/// Factorise a 2F × P measurement matrix of raw image coordinates.
///
/// ```text
/// cᵢ   = (1/P) Σⱼ Wᵢⱼ                           centroid (row means)
/// W̃    = W − c 1ᵀ = U Σ Vᵀ                      thin SVD, σ₁ ≥ σ₂ ≥ …
/// sign: for i = 1..3 flip (uᵢ, vᵢ) together so that the entry of uᵢ with the
///       largest |·| is positive (first index on exact ties)
/// tol  = σ₁ · max(2F, P) · ε                    (numpy.linalg.matrix_rank's tolerance)
/// r    = 3 if σ₃ > degenerate_ratio · max(σ₄, 1e-9 σ₁) and σ₃ > tol, else 2
///        (σ₃ must stand clear of the noise floor σ₄; σ₄ = 0 for exact data)
/// M    = U_r Σ_r / √P                           (2F × 3, zero third column if r = 2)
/// S    = √P V_rᵀ                                (3 × P,  zero third row if r = 2)
/// res  = sqrt(Σ_{i>r} σᵢ² / (2F · P))
/// ```
/// so that `M S + c 1ᵀ ≈ W`.
///
/// `w` is row-major with `rows · cols` entries. Errors: `InvalidInput` when
/// rows < 4, rows is odd, cols < 4, `w.len() ≠ rows·cols`, an entry is not
/// finite, or `degenerate_ratio` is not finite and ≥ 1; `Degenerate` when σ₂ ≤ tol
/// (the points are collinear or coincide in every frame); `Numerical` when the
/// SVD does not converge.
pub fn factorize(
    w: &[f64],
    rows: usize,
    cols: usize,
    degenerate_ratio: f64,
) -> Result<Factorization, TrackError> {
    check_inputs(w, rows, cols, degenerate_ratio)?;
    // cᵢ = (1/P) Σⱼ Wᵢⱼ, summed in column order
    let centroid: Vec<f64> = w
        .chunks_exact(cols)
        .map(|row| row.iter().sum::<f64>() / cols as f64)
        .collect();
    // W̃ = W − c 1ᵀ (column-major faer matrix; indices in range by construction)
    let wt = Mat::<f64>::from_fn(rows, cols, |i, j| w[i * cols + j] - centroid[i]);
    // W̃ = U Σ Vᵀ
    let svd = wt.thin_svd().map_err(|e| {
        TrackError::Numerical(format!("SVD of the measurement matrix failed: {e:?}"))
    })?;
    let (u, v) = (svd.U(), svd.V());
    let sv = svd.S().column_vector();
    let singular_values: Vec<f64> = sv.iter().copied().collect();
    if singular_values.iter().any(|s| !s.is_finite()) {
        return Err(TrackError::Numerical(
            "SVD of the measurement matrix returned non-finite singular values".into(),
        ));
    }
    let sigma = |i: usize| singular_values.get(i).copied().unwrap_or(0.0);
    let (s1, s2, s3) = (sigma(0), sigma(1), sigma(2));
    // tol = σ₁ · max(2F, P) · ε
    let tol = s1 * rows.max(cols) as f64 * f64::EPSILON;
    if !(s1 > 0.0 && s2 > tol) {
        return Err(TrackError::Degenerate(format!(
            "measurement matrix has rank < 2 (σ₁ = {s1:e}, σ₂ = {s2:e}): the points are collinear"
        )));
    }
    // r = 3 if σ₃ > ratio · max(σ₄, 1e-9 σ₁) (and σ₃ numerically non-zero), else 2
    let floor = sigma(3).max(1e-9 * s1);
    let rank = if s3 > degenerate_ratio * floor && s3 > tol {
        3
    } else {
        2
    };

    let sign = signs(u);

    let sqrt_p = (cols as f64).sqrt();
    // M = U_r Σ_r / √P
    let mut motion = vec![0.0; rows * 3];
    for (j, m_row) in motion.chunks_exact_mut(3).enumerate() {
        for i in 0..rank {
            m_row[i] = sign[i] * u[(j, i)] * sigma(i) / sqrt_p;
        }
    }
    // Sᵀ = √P V_r
    let mut structure = vec![0.0; cols * 3];
    for (j, s_row) in structure.chunks_exact_mut(3).enumerate() {
        for i in 0..rank {
            s_row[i] = sign[i] * sqrt_p * v[(j, i)];
        }
    }
    // res = sqrt(Σ_{i>r} σᵢ² / (2F · P))
    let tail: f64 = singular_values.iter().skip(rank).map(|s| s * s).sum();
    let residual_rms = (tail / (rows * cols) as f64).sqrt();

    Ok(Factorization {
        singular_values,
        rank,
        motion,
        structure,
        centroid,
        residual_rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    use crate::core::test_rng::Lcg;

    /// W = A X + t for F random affine cameras (2×3 A, 2-vector t) and P points X.
    fn affine_scene(frames: usize, points: &[[f64; 3]], rng: &mut Lcg) -> Vec<f64> {
        let p = points.len();
        let mut w = vec![0.0; 2 * frames * p];
        for f in 0..frames {
            let a: Vec<f64> = (0..6).map(|_| rng.next() * 2.0).collect();
            let t = [rng.next() * 300.0 + 320.0, rng.next() * 200.0 + 240.0];
            for (j, x) in points.iter().enumerate() {
                for r in 0..2 {
                    w[(2 * f + r) * p + j] =
                        a[3 * r] * x[0] + a[3 * r + 1] * x[1] + a[3 * r + 2] * x[2] + t[r];
                }
            }
        }
        w
    }

    fn reconstruct(fz: &Factorization, rows: usize, cols: usize) -> Vec<f64> {
        let mut out = vec![0.0; rows * cols];
        for i in 0..rows {
            for j in 0..cols {
                let mut acc = fz.centroid[i];
                for k in 0..3 {
                    acc += fz.motion[3 * i + k] * fz.structure[3 * j + k];
                }
                out[i * cols + j] = acc;
            }
        }
        out
    }

    fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn exact_rank_three_reconstructs() {
        let mut rng = Lcg(1);
        let pts: Vec<[f64; 3]> = (0..30)
            .map(|_| [rng.next() * 50.0, rng.next() * 50.0, rng.next() * 50.0])
            .collect();
        let w = affine_scene(6, &pts, &mut rng);
        let fz = factorize(&w, 12, 30, 3.0).unwrap();
        assert_eq!(fz.rank, 3);
        assert_eq!(fz.singular_values.len(), 12);
        assert!(fz.singular_values.windows(2).all(|s| s[0] >= s[1]));
        assert!(fz.singular_values[3] < 1e-9 * fz.singular_values[0]);
        assert!(fz.residual_rms < 1e-9);
        assert!(max_abs_diff(&reconstruct(&fz, 12, 30), &w) < 1e-9);
        // Structure rows are orthogonal with S Sᵀ = P I; motion columns orthogonal.
        for a in 0..3 {
            for b in 0..3 {
                let ss: f64 = (0..30)
                    .map(|j| fz.structure[3 * j + a] * fz.structure[3 * j + b])
                    .sum();
                let want = if a == b { 30.0 } else { 0.0 };
                assert!((ss - want).abs() < 1e-9, "SSᵀ[{a}{b}] = {ss}");
                if a != b {
                    let mm: f64 = (0..12)
                        .map(|i| fz.motion[3 * i + a] * fz.motion[3 * i + b])
                        .sum();
                    assert!(mm.abs() < 1e-8, "MᵀM[{a}{b}] = {mm}");
                }
            }
        }
        // Sign convention: the largest-|·| entry of each column of M is positive.
        for k in 0..3 {
            let col: Vec<f64> = (0..12).map(|i| fz.motion[3 * i + k]).collect();
            let big = col
                .iter()
                .copied()
                .fold(0.0f64, |m, v| if v.abs() > m.abs() { v } else { m });
            assert!(big > 0.0);
        }
    }

    #[test]
    fn planar_scene_is_rank_two() {
        let mut rng = Lcg(2);
        let pts: Vec<[f64; 3]> = (0..20)
            .map(|_| [rng.next() * 50.0, rng.next() * 50.0, 0.0])
            .collect();
        let w = affine_scene(5, &pts, &mut rng);
        let fz = factorize(&w, 10, 20, 3.0).unwrap();
        assert_eq!(fz.rank, 2);
        for j in 0..20 {
            assert_eq!(fz.structure[3 * j + 2], 0.0);
        }
        for i in 0..10 {
            assert_eq!(fz.motion[3 * i + 2], 0.0);
        }
        assert!(max_abs_diff(&reconstruct(&fz, 10, 20), &w) < 1e-9);
        // The least ratio (1) still says rank 2 when σ₃ is numerically zero.
        assert_eq!(factorize(&w, 10, 20, 1.0).unwrap().rank, 2);
    }

    #[test]
    fn bad_input_is_reported() {
        let w = vec![1.0; 16];
        assert!(matches!(
            factorize(&w, 4, 4, 3.0),
            Err(TrackError::Degenerate(_))
        ));
        assert!(matches!(
            factorize(&w, 2, 8, 3.0),
            Err(TrackError::InvalidInput(_))
        ));
        assert!(matches!(
            factorize(&w, 4, 3, 3.0),
            Err(TrackError::InvalidInput(_))
        ));
        assert!(matches!(
            factorize(&w, 4, 5, 3.0),
            Err(TrackError::InvalidInput(_))
        ));
        assert!(matches!(
            factorize(&w, 4, 4, 0.5),
            Err(TrackError::InvalidInput(_))
        ));
        let mut nan = w.clone();
        nan[5] = f64::NAN;
        assert!(matches!(
            factorize(&nan, 4, 4, 3.0),
            Err(TrackError::InvalidInput(_))
        ));
        // Collinear points: rank 1.
        let line: Vec<f64> = (0..4)
            .flat_map(|r| (0..6).map(move |j| (r + 1) as f64 * j as f64))
            .collect();
        assert!(matches!(
            factorize(&line, 4, 6, 3.0),
            Err(TrackError::Degenerate(_))
        ));
    }

    proptest! {
        #[test]
        fn recovers_affine_cameras_up_to_affine_ambiguity(
            seed in any::<u64>(),
            frames in 2usize..8,
            npts in 6usize..40,
            noise in 0.0f64..0.01,
        ) {
            let mut rng = Lcg(seed);
            let pts: Vec<[f64; 3]> = (0..npts)
                .map(|_| [rng.next() * 40.0, rng.next() * 40.0, rng.next() * 40.0])
                .collect();
            let mut w = affine_scene(frames, &pts, &mut rng);
            for v in w.iter_mut() {
                *v += noise * rng.next();
            }
            let rows = 2 * frames;
            let fz = factorize(&w, rows, npts, 1.0).unwrap();
            // Random affine cameras of random 3-D points are generic: rank 3.
            prop_assert_eq!(fz.rank, 3);
            // Reprojection reproduces W to the noise level.
            let err = max_abs_diff(&reconstruct(&fz, rows, npts), &w);
            prop_assert!(err < 10.0 * noise + 1e-8, "reprojection error {}", err);
            // The structure is an affine image of the true points: X ≈ B S + d.
            // Solve the 4×4 normal equations per true coordinate.
            let mut ata = nalgebra::Matrix4::<f64>::zeros();
            let mut atb = nalgebra::Matrix4x3::<f64>::zeros();
            for (j, x) in pts.iter().enumerate() {
                let a = nalgebra::Vector4::new(
                    fz.structure[3 * j], fz.structure[3 * j + 1], fz.structure[3 * j + 2], 1.0);
                ata += a * a.transpose();
                atb += a * nalgebra::RowVector3::new(x[0], x[1], x[2]);
            }
            let sol = ata.cholesky().unwrap().solve(&atb);
            let mut worst: f64 = 0.0;
            for (j, x) in pts.iter().enumerate() {
                let a = nalgebra::RowVector4::new(
                    fz.structure[3 * j], fz.structure[3 * j + 1], fz.structure[3 * j + 2], 1.0);
                let fit = a * sol;
                for k in 0..3 {
                    worst = worst.max((fit[k] - x[k]).abs());
                }
            }
            if noise == 0.0 || frames >= 3 {
                // Noise-free (or well-constrained) data: the affine map is exact to rounding/noise.
                prop_assert!(worst < 1e-6 + 1e3 * noise, "affine ambiguity residual {}", worst);
            }
        }
    }
}
