//! Least squares of the affine tracker: the per-frame basis h from corners of
//! known structure (faer Householder QR into reusable buffers), its prediction
//! covariance, and the tiny per-corner structure solves (nalgebra Cholesky).
//!
//! Unknowns are indexed (α, β, γ, t); with rank 2 the γ unknown is inactive: its
//! coefficient in h is 0 and its row and column of every covariance are 0.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::qr::no_pivoting::{factor, solve};
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Mat, Par};
use nalgebra::{Cholesky, Matrix2, Matrix3, Matrix4, Vector2, Vector3, SVD};

use crate::error::TrackError;

/// Reciprocal condition number of AᵀA below which the basis design is rejected.
pub const MIN_RCOND: f64 = 1e-12;

/// A fitted affine basis: `(x, y)ᵀ = h (α, β, γ, 1)ᵀ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BasisFit {
    /// Rows for x and y: (h_α, h_β, h_γ, t), pixels; h_γ = 0 when rank 2.
    pub h: [[f64; 4]; 2],
    /// (AᵀA)⁻¹ over the active r + 1 unknowns embedded in 4×4 (index order
    /// α, β, γ, t; the γ row and column are 0 when rank 2). Unitless; multiply by
    /// `sigma2` for the covariance of each row of h.
    pub cov: [[f64; 4]; 4],
    /// Residual variance per coordinate, pixels²: `RSS / (2·(N − (r + 1)))`.
    pub sigma2: f64,
    /// RMS residual per corner, pixels: `sqrt(RSS / N)`.
    pub rms: f64,
}

/// Active unknowns (α, β, [γ], t) as indices into (α, β, γ, t).
fn active(rank: usize) -> &'static [usize] {
    if rank == 3 {
        &[0, 1, 2, 3]
    } else {
        &[0, 1, 3]
    }
}

/// Reusable buffers for [`BasisSolver::fit`]: after the first call with N rows,
/// later calls with at most N rows allocate nothing.
pub struct BasisSolver {
    /// Design matrix A (capacity × 4, column-major); overwritten by its QR.
    a: Mat<f64>,
    /// Right-hand sides (x, y) (capacity × 2); overwritten by Qᵀ b and the solution.
    rhs: Mat<f64>,
    /// Householder block coefficients (4 × 4).
    q_coeff: Mat<f64>,
    /// faer scratch memory and the requirement it was sized for.
    buf: MemBuffer,
    req: StackReq,
}

impl std::fmt::Debug for BasisSolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BasisSolver")
            .field("capacity", &self.a.nrows())
            .field("scratch", &self.req)
            .finish_non_exhaustive()
    }
}

impl Default for BasisSolver {
    fn default() -> Self {
        Self::new()
    }
}

impl BasisSolver {
    /// An empty solver; buffers grow on first use.
    pub fn new() -> Self {
        Self::with_capacity(0)
    }

    /// A solver with room for `rows` corners.
    pub fn with_capacity(rows: usize) -> Self {
        Self {
            a: Mat::zeros(rows, 4),
            rhs: Mat::zeros(rows, 2),
            q_coeff: Mat::zeros(4, 4),
            buf: MemBuffer::new(StackReq::EMPTY),
            req: StackReq::EMPTY,
        }
    }

    /// Least-squares basis from N corners of known structure.
    ///
    /// ```text
    /// A = [α β (γ) 1] (N × (r+1)),  b = (x | y) (N × 2)
    /// A = Q R                          Householder QR (faer)
    /// [h_xᵀ h_yᵀ] = R⁻¹ Qᵀ b            least squares for both coordinates
    /// cov   = (AᵀA)⁻¹ = R⁻¹ R⁻ᵀ
    /// e     = b − A [h_xᵀ h_yᵀ],  RSS = Σ eᵢ²  (both coordinates)
    /// sigma2 = RSS / (2 (N − (r+1))),  rms = sqrt(RSS / N)
    /// rcond = (σ_min(R) / σ_max(R))² = λ_min(AᵀA) / λ_max(AᵀA)
    /// ```
    /// `structure[i]` = (α, β, γ) of corner i (γ ignored when rank 2), `xy[i]` its
    /// image position in pixels.
    ///
    /// Errors: `InvalidInput` when rank ∉ {2, 3}, the slices differ in length or
    /// hold non-finite values; `Degenerate` when N < r + 2 or rcond < 1e-12;
    /// `Numerical` when the small SVD for rcond does not converge.
    pub fn fit(
        &mut self,
        structure: &[[f64; 3]],
        xy: &[[f64; 2]],
        rank: usize,
    ) -> Result<BasisFit, TrackError> {
        check_fit_inputs(structure, xy, rank)?;
        let n = structure.len();
        let act = active(rank);
        let k = act.len();

        // Buffers: grow only when N exceeds the capacity.
        if self.a.nrows() < n {
            self.a = Mat::zeros(n, 4);
            self.rhs = Mat::zeros(n, 2);
        }
        let bs = factor::recommended_block_size::<f64>(n, k);
        let need = factor::qr_in_place_scratch::<f64>(n, k, bs, Par::Seq, Default::default()).or(
            solve::solve_lstsq_in_place_scratch::<f64>(n, k, bs, 2, Par::Seq),
        );
        if self.req.or(need) != self.req {
            self.req = self.req.or(need);
            self.buf = MemBuffer::new(self.req);
        }

        // A = [α β (γ) 1], b = (x | y)
        let mut a = self.a.as_mut().submatrix_mut(0, 0, n, k);
        let mut rhs = self.rhs.as_mut().submatrix_mut(0, 0, n, 2);
        for (i, (s, p)) in structure.iter().zip(xy).enumerate() {
            for (c, &u) in act.iter().enumerate() {
                a[(i, c)] = if u == 3 { 1.0 } else { s[u] };
            }
            rhs[(i, 0)] = p[0];
            rhs[(i, 1)] = p[1];
        }
        // A = Q R (in place: R in the upper triangle, Householder vectors below)
        let mut q_coeff = self.q_coeff.as_mut().submatrix_mut(0, 0, bs, k);
        let stack = MemStack::new(&mut self.buf);
        factor::qr_in_place(
            a.rb_mut(),
            q_coeff.rb_mut(),
            Par::Seq,
            stack,
            Default::default(),
        );

        // R (k × k upper triangle), for rcond and (AᵀA)⁻¹
        let mut r = [[0.0f64; 4]; 4];
        for (i, row) in r.iter_mut().enumerate().take(k) {
            for (j, v) in row.iter_mut().enumerate().take(k).skip(i) {
                *v = a[(i, j)];
            }
        }
        // rcond = (σ_min(R) / σ_max(R))²
        let rcond = rcond_upper(&r, k)?;
        if rcond.is_nan() || rcond < MIN_RCOND {
            return Err(TrackError::Degenerate(format!(
                "basis design is rank-deficient or ill-conditioned (rcond(AᵀA) = {rcond:e} < {MIN_RCOND:e}): \
                 the corners' structure does not span the affine space"
            )));
        }

        // [h_xᵀ h_yᵀ] = R⁻¹ Qᵀ b
        let stack = MemStack::new(&mut self.buf);
        solve::solve_lstsq_in_place(a.rb(), q_coeff.rb(), a.rb(), rhs.rb_mut(), Par::Seq, stack);
        let mut h = [[0.0f64; 4]; 2];
        for (c, &u) in act.iter().enumerate() {
            h[0][u] = rhs[(c, 0)];
            h[1][u] = rhs[(c, 1)];
        }

        let cov = covariance_from_r(&r, act);
        let rss = residual_ss(&h, structure, xy, rank);
        let dof = 2 * (n - k);
        let fit = BasisFit {
            h,
            cov,
            sigma2: rss / dof as f64,
            rms: (rss / n as f64).sqrt(),
        };
        let all_finite = fit
            .h
            .iter()
            .flatten()
            .chain(fit.cov.iter().flatten())
            .all(|v| v.is_finite())
            && fit.sigma2.is_finite();
        if !all_finite {
            return Err(TrackError::Numerical(
                "basis fit produced non-finite values".into(),
            ));
        }
        Ok(fit)
    }
}

/// `(σ_min / σ_max)²` of the k × k upper-left block of `r` (k ∈ {3, 4}), by
/// nalgebra's fixed-size SVD (no allocation). 0 when the block is zero.
fn rcond_upper(r: &[[f64; 4]; 4], k: usize) -> Result<f64, TrackError> {
    let fail = || TrackError::Numerical("SVD of the R factor did not converge".into());
    let min_max = |vals: &mut dyn Iterator<Item = f64>| {
        vals.fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        })
    };
    let (min, max) = if k == 4 {
        let m = Matrix4::from_fn(|i, j| r[i][j]);
        let svd = SVD::try_new(m, false, false, f64::EPSILON, 1000).ok_or_else(fail)?;
        min_max(&mut svd.singular_values.iter().copied())
    } else {
        let m = Matrix3::from_fn(|i, j| r[i][j]);
        let svd = SVD::try_new(m, false, false, f64::EPSILON, 1000).ok_or_else(fail)?;
        min_max(&mut svd.singular_values.iter().copied())
    };
    if max.is_nan() || max <= 0.0 {
        return Ok(0.0);
    }
    Ok((min / max) * (min / max))
}

/// Inverse of the k × k upper-triangular block of `r` by back substitution:
/// `R⁻¹[j][j] = 1 / R[j][j]`, `R⁻¹[i][j] = −(Σ_{l=i+1..j} R[i][l] R⁻¹[l][j]) / R[i][i]`.
/// The diagonal is non-zero (checked through rcond before the call).
fn inverse_upper(r: &[[f64; 4]; 4], k: usize) -> [[f64; 4]; 4] {
    let mut inv = [[0.0f64; 4]; 4];
    for j in 0..k {
        inv[j][j] = 1.0 / r[j][j];
        for i in (0..j).rev() {
            let acc: f64 = (i + 1..=j).map(|l| r[i][l] * inv[l][j]).sum();
            inv[i][j] = -acc / r[i][i];
        }
    }
    inv
}

/// The checks of [`BasisSolver::fit`]: rank 2 or 3, as many positions as structures, at
/// least rank + 2 corners, every value finite.
fn check_fit_inputs(
    structure: &[[f64; 3]],
    xy: &[[f64; 2]],
    rank: usize,
) -> Result<(), TrackError> {
    if rank != 2 && rank != 3 {
        return Err(TrackError::InvalidInput(format!(
            "rank must be 2 or 3; got {rank}"
        )));
    }
    let n = structure.len();
    if xy.len() != n {
        return Err(TrackError::InvalidInput(format!(
            "structure has {n} corners but xy has {}",
            xy.len()
        )));
    }
    let k = active(rank).len();
    if n < k + 1 {
        return Err(TrackError::Degenerate(format!(
            "a rank-{rank} basis needs at least {} corners; got {n}",
            k + 1
        )));
    }
    let finite = structure.iter().all(|s| s.iter().all(|v| v.is_finite()))
        && xy.iter().all(|p| p[0].is_finite() && p[1].is_finite());
    if !finite {
        return Err(TrackError::InvalidInput(
            "structure and xy must be finite".into(),
        ));
    }
    Ok(())
}

/// cov = R⁻¹ R⁻ᵀ of the k × k upper triangle R, embedded at the active columns.
fn covariance_from_r(r: &[[f64; 4]; 4], act: &[usize]) -> [[f64; 4]; 4] {
    let k = act.len();
    let rinv = inverse_upper(r, k);
    let mut cov = [[0.0f64; 4]; 4];
    for i in 0..k {
        for j in 0..k {
            // Σ_l R⁻¹[i][l] R⁻¹[j][l], l ≥ max(i, j) (R⁻¹ upper triangular)
            let v: f64 = (i.max(j)..k).map(|l| rinv[i][l] * rinv[j][l]).sum();
            cov[act[i]][act[j]] = v;
        }
    }
    cov
}

/// e = b − A h, RSS over both coordinates (direct residuals).
fn residual_ss(h: &[[f64; 4]; 2], structure: &[[f64; 3]], xy: &[[f64; 2]], rank: usize) -> f64 {
    let mut rss = 0.0;
    for (s, p) in structure.iter().zip(xy) {
        let q = predict(h, if rank == 3 { *s } else { [s[0], s[1], 0.0] });
        let (ex, ey) = (p[0] - q[0], p[1] - q[1]);
        rss += ex * ex + ey * ey;
    }
    rss
}

/// [`BasisSolver::fit`] with a fresh solver: allocates O(N) buffers per call
/// (N ≤ 50 in the tracker, a few kB). Use a kept [`BasisSolver`] per frame.
pub fn fit_basis(
    structure: &[[f64; 3]],
    xy: &[[f64; 2]],
    rank: usize,
) -> Result<BasisFit, TrackError> {
    BasisSolver::with_capacity(structure.len()).fit(structure, xy, rank)
}

/// Project affine coordinates through a basis:
/// `x = h_α α + h_β β + h_γ γ + t` for each row of h (summed in that order).
pub fn predict(h: &[[f64; 4]; 2], s: [f64; 3]) -> [f64; 2] {
    let row = |r: &[f64; 4]| r[0] * s[0] + r[1] * s[1] + r[2] * s[2] + r[3];
    [row(&h[0]), row(&h[1])]
}

/// Covariance (pixels²) of a corner's predicted position under a fitted basis:
///
/// ```text
/// C = sigma2 · (aᵀ cov a) · I₂ + B Σ_s Bᵀ + r · I₂,   then C ← (C + Cᵀ)/2
/// ```
/// with `a = (α, β, [γ], 1)` over the active unknowns, `B` the 2 × r left block of
/// h (the columns h_α, h_β, [h_γ]), `Σ_s` the r × r top-left block of `s_cov`
/// (the corner's structure covariance) and `r` the measurement variance.
/// `rank` ≥ 3 is taken as 3, anything else as 2.
pub fn prediction_cov(
    fit: &BasisFit,
    s: [f64; 3],
    s_cov: &Matrix3<f64>,
    r: f64,
    rank: usize,
) -> Matrix2<f64> {
    let rank = if rank >= 3 { 3 } else { 2 };
    let act = active(rank);
    let a4 = [s[0], s[1], s[2], 1.0];
    // aᵀ cov a over the active unknowns
    let mut q = 0.0;
    for &i in act {
        for &j in act {
            q += a4[i] * fit.cov[i][j] * a4[j];
        }
    }
    // B Σ_s Bᵀ
    let mut bsb = Matrix2::zeros();
    for row in 0..2 {
        for col in 0..2 {
            let mut acc = 0.0;
            for i in 0..rank {
                for j in 0..rank {
                    acc += fit.h[row][i] * s_cov[(i, j)] * fit.h[col][j];
                }
            }
            bsb[(row, col)] = acc;
        }
    }
    // C = sigma2 (aᵀ cov a) I + B Σ_s Bᵀ + r I
    let c = Matrix2::identity() * (fit.sigma2 * q + r) + bsb;
    (c + c.transpose()) * 0.5
}

/// Solve a corner's accumulated normal equations for its affine coordinates:
///
/// ```text
/// info_r s_r = vec_r        (top-left r × r block, Cholesky)
/// s = (s_r, 0 if r = 2),    cov = info_r⁻¹ embedded in 3 × 3 (γ row/col 0 if r = 2)
/// ```
/// `info` must be symmetric (only its lower triangle is read). `None` when the
/// block is not positive definite, numerically singular (`‖info_r‖∞ ‖info_r⁻¹‖∞ >
/// 1 / MIN_RCOND`: there rounding alone decides whether the Cholesky factorisation
/// succeeds, e.g. for the rank-2 sum of two equal bases), the result is not finite, or
/// rank ∉ {2, 3}.
pub fn solve_structure(
    info: &Matrix3<f64>,
    vec: &Vector3<f64>,
    rank: usize,
) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    let (s, cov) = match rank {
        3 => {
            let chol = Cholesky::new(*info)?;
            let inv = chol.inverse();
            well_conditioned(inf_norm(info) * inf_norm(&inv))?;
            (chol.solve(vec), inv)
        }
        2 => {
            let block: Matrix2<f64> = info.fixed_view::<2, 2>(0, 0).into_owned();
            let chol = Cholesky::new(block)?;
            let c2 = chol.inverse();
            well_conditioned(inf_norm(&block) * inf_norm(&c2))?;
            let s2 = chol.solve(&Vector2::new(vec[0], vec[1]));
            let mut cov = Matrix3::zeros();
            cov.fixed_view_mut::<2, 2>(0, 0).copy_from(&c2);
            (Vector3::new(s2[0], s2[1], 0.0), cov)
        }
        _ => return None,
    };
    (s.iter().all(|v| v.is_finite()) && cov.iter().all(|v| v.is_finite())).then_some((s, cov))
}

/// Largest absolute row sum `‖m‖∞`.
fn inf_norm<const N: usize>(m: &nalgebra::SMatrix<f64, N, N>) -> f64 {
    m.row_iter()
        .map(|r| r.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// `Some(())` when the condition number `κ∞ = ‖A‖∞ ‖A⁻¹‖∞` is at most `1 / MIN_RCOND`.
fn well_conditioned(kappa: f64) -> Option<()> {
    (kappa.is_finite() && kappa * MIN_RCOND <= 1.0).then_some(())
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    use crate::core::test_rng::Lcg;

    fn scene(
        n: usize,
        h: &[[f64; 4]; 2],
        noise: f64,
        planar: bool,
        rng: &mut Lcg,
    ) -> (Vec<[f64; 3]>, Vec<[f64; 2]>) {
        let s: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                [
                    rng.next() * 2.0,
                    rng.next() * 2.0,
                    if planar { 0.0 } else { rng.next() * 2.0 },
                ]
            })
            .collect();
        let xy = s
            .iter()
            .map(|&si| {
                let p = predict(h, si);
                [p[0] + noise * rng.next(), p[1] + noise * rng.next()]
            })
            .collect();
        (s, xy)
    }

    const H: [[f64; 4]; 2] = [[30.0, -4.0, 12.0, 320.0], [5.0, 25.0, -8.0, 240.0]];

    /// (AᵀA)⁻¹ by nalgebra for comparison.
    fn normal_inverse(s: &[[f64; 3]], rank: usize) -> Matrix4<f64> {
        let mut ata = Matrix4::zeros();
        for si in s {
            let a = nalgebra::Vector4::new(si[0], si[1], if rank == 3 { si[2] } else { 0.0 }, 1.0);
            ata += a * a.transpose();
        }
        if rank == 2 {
            ata[(2, 2)] = 1.0;
        }
        let mut inv = ata.try_inverse().unwrap();
        if rank == 2 {
            inv[(2, 2)] = 0.0;
        }
        inv
    }

    #[test]
    fn exact_data_recovers_basis() {
        let mut rng = Lcg(9);
        let (s, xy) = scene(20, &H, 0.0, false, &mut rng);
        let fit = fit_basis(&s, &xy, 3).unwrap();
        for r in 0..2 {
            for c in 0..4 {
                assert!((fit.h[r][c] - H[r][c]).abs() < 1e-10, "{:?}", fit.h);
            }
        }
        assert!(fit.rms < 1e-10 && fit.sigma2 < 1e-20);
        let inv = normal_inverse(&s, 3);
        for i in 0..4 {
            for j in 0..4 {
                assert!((fit.cov[i][j] - inv[(i, j)]).abs() < 1e-12 * (1.0 + inv[(i, j)].abs()));
                assert_eq!(fit.cov[i][j], fit.cov[j][i]);
            }
        }
    }

    #[test]
    fn noisy_data_and_statistics() {
        let mut rng = Lcg(10);
        let (s, xy) = scene(50, &H, 0.5, false, &mut rng);
        let fit = fit_basis(&s, &xy, 3).unwrap();
        for r in 0..2 {
            for c in 0..4 {
                assert!((fit.h[r][c] - H[r][c]).abs() < 0.5, "{:?}", fit.h);
            }
        }
        // Direct RSS cross-check.
        let rss: f64 = s
            .iter()
            .zip(&xy)
            .map(|(si, p)| {
                let q = predict(&fit.h, *si);
                (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)
            })
            .sum();
        assert!((fit.sigma2 - rss / (2.0 * 46.0)).abs() < 1e-12);
        assert!((fit.rms - (rss / 50.0).sqrt()).abs() < 1e-12);
        // Uniform noise on [−0.5, 0.5]: variance 1/12 per coordinate.
        assert!((fit.sigma2 - 1.0 / 12.0).abs() < 0.04);
    }

    #[test]
    fn rank_two_ignores_gamma() {
        let mut rng = Lcg(11);
        let mut h2 = H;
        h2[0][2] = 0.0;
        h2[1][2] = 0.0;
        let (mut s, xy) = scene(10, &h2, 0.0, true, &mut rng);
        for si in s.iter_mut() {
            si[2] = 99.0; // must be ignored
        }
        let fit = fit_basis(&s, &xy, 2).unwrap();
        assert_eq!((fit.h[0][2], fit.h[1][2]), (0.0, 0.0));
        for i in 0..4 {
            assert_eq!(fit.cov[2][i], 0.0);
            assert_eq!(fit.cov[i][2], 0.0);
        }
        assert!((fit.h[0][3] - 320.0).abs() < 1e-10);
        let inv = normal_inverse(&s, 2);
        assert!((fit.cov[3][3] - inv[(3, 3)]).abs() < 1e-12);
    }

    #[test]
    fn degenerate_designs() {
        let mut rng = Lcg(12);
        let (s, xy) = scene(4, &H, 0.0, false, &mut rng);
        assert!(matches!(
            fit_basis(&s, &xy, 3),
            Err(TrackError::Degenerate(_))
        ));
        assert!(fit_basis(&s, &xy, 2).is_ok());
        // Planar structure with a rank-3 design: γ column all zero.
        let (s, xy) = scene(10, &H, 0.0, true, &mut rng);
        assert!(matches!(
            fit_basis(&s, &xy, 3),
            Err(TrackError::Degenerate(_))
        ));
        // Collinear structure.
        let s: Vec<[f64; 3]> = (0..8).map(|i| [i as f64, 2.0 * i as f64, 0.0]).collect();
        let xy = vec![[0.0, 0.0]; 8];
        assert!(matches!(
            fit_basis(&s, &xy, 2),
            Err(TrackError::Degenerate(_))
        ));
        assert!(matches!(
            fit_basis(&s, &xy[..7], 2),
            Err(TrackError::InvalidInput(_))
        ));
        assert!(matches!(
            fit_basis(&s, &xy, 4),
            Err(TrackError::InvalidInput(_))
        ));
        let mut bad = s.clone();
        bad[0][0] = f64::INFINITY;
        assert!(matches!(
            fit_basis(&bad, &xy, 2),
            Err(TrackError::InvalidInput(_))
        ));
    }

    #[test]
    fn solver_reuses_buffers() {
        let mut rng = Lcg(13);
        let mut solver = BasisSolver::new();
        let (s, xy) = scene(50, &H, 0.1, false, &mut rng);
        let first = solver.fit(&s, &xy, 3).unwrap();
        let ptr = solver.a.as_ptr();
        for n in [50, 30, 10, 5] {
            let f = solver.fit(&s[..n], &xy[..n], 3).unwrap();
            assert_eq!(f, fit_basis(&s[..n], &xy[..n], 3).unwrap());
            let f2 = solver.fit(&s[..n], &xy[..n], 2);
            assert!(f2.is_ok());
        }
        assert_eq!(ptr, solver.a.as_ptr());
        assert_eq!(solver.fit(&s, &xy, 3).unwrap(), first);
    }

    #[test]
    fn structure_solve() {
        let info = Matrix3::new(4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0);
        let want = Vector3::new(1.0, -2.0, 0.5);
        let vec = info * want;
        let (s, cov) = solve_structure(&info, &vec, 3).unwrap();
        assert!((s - want).norm() < 1e-14);
        assert!((cov * info - Matrix3::identity()).norm() < 1e-14);
        let (s2, cov2) = solve_structure(&info, &vec, 2).unwrap();
        assert_eq!(s2[2], 0.0);
        assert_eq!(cov2[(2, 2)], 0.0);
        let block = info.fixed_view::<2, 2>(0, 0).into_owned();
        let sol = block.try_inverse().unwrap() * Vector2::new(vec[0], vec[1]);
        assert!((s2[0] - sol[0]).abs() < 1e-14 && (s2[1] - sol[1]).abs() < 1e-14);
        assert!(solve_structure(&(-info), &vec, 3).is_none());
        assert!(solve_structure(&Matrix3::zeros(), &vec, 2).is_none());
        assert!(solve_structure(&info, &vec, 1).is_none());
    }

    fn spd3(rng: &mut Lcg) -> Matrix3<f64> {
        let m = Matrix3::from_fn(|_, _| rng.next());
        m * m.transpose() * 0.01 + Matrix3::identity() * 1e-4
    }

    proptest! {
        #[test]
        fn prediction_cov_is_symmetric_pd(seed in any::<u64>(), rank in 2usize..=3, noise in 0.0f64..2.0, r in 0.01f64..10.0) {
            let mut rng = Lcg(seed);
            let (s, xy) = scene(30, &H, noise, rank == 2, &mut rng);
            let fit = fit_basis(&s, &xy, rank).unwrap();
            let sc = spd3(&mut rng);
            let q = [rng.next() * 3.0, rng.next() * 3.0, rng.next() * 3.0];
            let c = prediction_cov(&fit, q, &sc, r, rank);
            prop_assert_eq!(c, c.transpose());
            prop_assert!(Cholesky::new(c).is_some());
            prop_assert!(c[(0, 0)] >= r && c[(1, 1)] >= r);
        }

        #[test]
        fn recovers_random_bases(seed in any::<u64>(), n in 6usize..50) {
            let mut rng = Lcg(seed);
            let h = [
                [rng.next() * 50.0, rng.next() * 50.0, rng.next() * 50.0, rng.next() * 500.0],
                [rng.next() * 50.0, rng.next() * 50.0, rng.next() * 50.0, rng.next() * 500.0],
            ];
            let (s, xy) = scene(n, &h, 0.0, false, &mut rng);
            match fit_basis(&s, &xy, 3) {
                Ok(fit) => {
                    for r in 0..2 {
                        for c in 0..4 {
                            prop_assert!((fit.h[r][c] - h[r][c]).abs() < 1e-6 * (1.0 + h[r][c].abs()));
                        }
                    }
                }
                Err(TrackError::Degenerate(_)) => {}
                Err(e) => prop_assert!(false, "unexpected {}", e),
            }
        }
    }
}
