//! SPEC step 7, structure: each observed corner's affine coordinates (α, β, γ) by least
//! squares over the bases of every frame it was seen in, through accumulated normal
//! equations (info += Bᵀ B / r, ivec += Bᵀ (z − t) / r), solved once it has two frames.
//! `init.rs` seeds the same equations from the factorisation.

use nalgebra::{Matrix2x3, Matrix3, Vector2};

use crate::core::lstsq::{self, BasisFit};
use crate::track::background;
use crate::track::state::TrackerState;

/// The 2 × 3 linear part B of a basis (γ column zeroed for a rank-2 structure).
pub fn linear_part(h: &[[f64; 4]; 2], rank: usize) -> Matrix2x3<f64> {
    let g = if rank == 2 { 0.0 } else { 1.0 };
    Matrix2x3::new(h[0][0], h[0][1], h[0][2] * g, h[1][0], h[1][1], h[1][2] * g)
}

/// One frame's information Bᵀ B / r.
pub fn information(b: &Matrix2x3<f64>, r: f64) -> Matrix3<f64> {
    b.transpose() * b / r
}

/// Solve track i's normal equations; structure known if they are well posed.
pub fn solve(st: &mut TrackerState, i: usize, rank: usize) {
    let s = &mut st.store;
    match lstsq::solve_structure(&s.info[i], &s.ivec[i], rank) {
        Some((v, cov)) => {
            s.s[i] = v;
            s.s_cov[i] = cov;
            s.s_known[i] = true;
        }
        None => s.s_known[i] = false,
    }
}

/// The structure fit's residual per degree of freedom, (zz − ivec·s) / (2 s_count − r).
pub fn chi2(st: &TrackerState, i: usize) -> f64 {
    let s = &st.store;
    let dof = (2 * s.s_count[i] as i64 - st.rank as i64).max(1) as f64;
    (s.zz[i] - s.ivec[i].dot(&s.s[i])).max(0.0) / dof
}

/// Admission to the object set after a solve: `admit_frames` frames of structure with a
/// good fit (chi² ≤ `admit_chi2`) and a motion that is not the background's over those
/// frames (s_count: AFFINE frames since initialisation or birth, whose background motion
/// was estimated; before initialisation it was assumed static, −u, which a panning
/// background is not); an admitted track whose fit degrades (chi² > `revoke_chi2`)
/// leaves the set.
fn admit(st: &mut TrackerState, i: usize) {
    let chi = chi2(st, i);
    if st.store.admitted[i] {
        if chi > st.cfg.revoke_chi2 {
            demote(st, i);
        }
        return;
    }
    let a = st.cfg.admit_frames;
    if st.store.s_count[i] >= a
        && chi <= st.cfg.admit_chi2
        && background::moves_with_background_within(st, i, a as usize, st.store.s_count[i] as usize)
            == Some(false)
    {
        st.store.admitted[i] = true;
    }
}

/// Out of the object set; the structure stays, for outlier rejection.
pub fn demote(st: &mut TrackerState, i: usize) {
    st.store.admitted[i] = false;
    st.store.bad_run[i] = 0;
}

/// Accumulate this frame's basis into every observed track (new ones included), after
/// demoting the admitted tracks that were outliers `revoke_after` frames in a row; the
/// basis becomes the tracker's `h`. Nothing without a fit.
pub fn run(st: &mut TrackerState, fit: Option<&BasisFit>) {
    let Some(fit) = fit else {
        return;
    };
    let h = fit.h;
    let r = st.cfg.measurement_sigma * st.cfg.measurement_sigma;
    let rank = st.rank;
    let b = linear_part(&h, rank);
    for i in 0..st.store.len() {
        if st.store.admitted[i] && st.store.bad_run[i] >= st.cfg.revoke_after {
            demote(st, i);
        }
        if !st.store.state[i].observed() {
            continue;
        }
        let z = st.store.out[i];
        let d = Vector2::new(z[0] - h[0][3], z[1] - h[1][3]);
        let s = &mut st.store;
        s.info[i] += information(&b, r);
        s.ivec[i] += b.transpose() * d / r;
        s.zz[i] += (d[0] * d[0] + d[1] * d[1]) / r;
        s.s_count[i] += 1;
        if s.s_count[i] >= 2 {
            solve(st, i, rank);
            if st.store.s_known[i] {
                admit(st, i);
            } else {
                st.store.admitted[i] = false;
            }
        }
    }
    st.h = h;
    st.h_valid = true;
}
