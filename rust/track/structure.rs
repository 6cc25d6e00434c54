//! SPEC step 7, structure: each observed corner's affine coordinates (α, β, γ) by least
//! squares over the bases of every frame it was seen in, through accumulated normal
//! equations (info += Bᵀ B / r, ivec += Bᵀ (z − t) / r), solved once it has two frames.
//! `init.rs` seeds the same equations from the factorisation.

use nalgebra::{Const, DimMin, Matrix2x3, Matrix3, SMatrix, SVector, ToTypenum, Vector2, Vector3};

/// Largest |λ| of an anchor weight: beyond it the anchors are nearly degenerate and the
/// origin is left where it is.
pub const MAX_ANCHOR_WEIGHT: f64 = 10.0;
/// Frames of structure an anchor needs (its structure has settled).
pub const MIN_ANCHOR_FRAMES: usize = 20;
/// How many anchors hold the origin: more than the 5 neighbours the origin is placed by at
/// initialisation, so that one anchor's unsettled structure moves it less (least-norm λ
/// over more anchors).
pub const GAZE_ANCHORS: usize = 12;

use crate::core::lstsq::{self, BasisFit};
use crate::track::background;
use crate::track::state::{TrackState, TrackerState};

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

/// The gaze's anchors: the `GAZE_ANCHORS` admitted corners with known structure nearest
/// the previous gaze (this frame's positions; ties: lower id), and the affine weights λ
/// (Σ λ = 1, least norm) that make their structure the affine origin:
/// [Sᵀ; 1ᵀ] λ = (0, 1), λ = Aᵀ (A Aᵀ)⁻¹ b. None with fewer anchors, a singular system, or
/// a weight beyond `MAX_ANCHOR_WEIGHT` (the anchors nearly degenerate).
fn gaze_anchors(st: &TrackerState) -> Option<([usize; GAZE_ANCHORS], [f64; GAZE_ANCHORS])> {
    let g = st.gaze?;
    let s = &st.store;
    let key = |i: usize| (s.out[i][0] - g[0]).powi(2) + (s.out[i][1] - g[1]).powi(2);
    let mut best = [usize::MAX; GAZE_ANCHORS];
    let mut n = 0usize;
    for i in 0..s.len() {
        if !(s.admitted[i] && s.s_known[i] && s.s_count[i] as usize >= MIN_ANCHOR_FRAMES) {
            continue;
        }
        let before = |a: usize, b: usize| key(a).total_cmp(&key(b)).then(s.id[a].cmp(&s.id[b]));
        // insert i into the sorted best-so-far list
        let mut k = n.min(GAZE_ANCHORS);
        if k == GAZE_ANCHORS && before(i, best[k - 1]).is_ge() {
            continue;
        }
        if k == GAZE_ANCHORS {
            k -= 1;
        }
        while k > 0 && before(i, best[k - 1]).is_lt() {
            best[k] = best[k - 1];
            k -= 1;
        }
        best[k] = i;
        n += 1;
    }
    if n < GAZE_ANCHORS {
        return None;
    }
    let lam = if st.rank == 3 {
        anchor_weights::<4>(st, &best)?
    } else {
        anchor_weights::<3>(st, &best)?
    };
    lam.iter()
        .all(|w| w.is_finite() && w.abs() <= MAX_ANCHOR_WEIGHT)
        .then_some((best, lam))
}

/// The least-norm λ of [S; 1ᵀ] λ = e: A = the first N − 1 = rank structure coordinates of
/// the anchors over a row of ones, λ = Aᵀ (A Aᵀ)⁻¹ e (fixed sizes: no allocation).
fn anchor_weights<const N: usize>(
    st: &TrackerState,
    idx: &[usize; GAZE_ANCHORS],
) -> Option<[f64; GAZE_ANCHORS]>
where
    Const<N>: DimMin<Const<N>, Output = Const<N>> + ToTypenum,
{
    let mut a = SMatrix::<f64, N, GAZE_ANCHORS>::zeros();
    for (col, &i) in idx.iter().enumerate() {
        for row in 0..N - 1 {
            a[(row, col)] = st.store.s[i][row];
        }
        a[(N - 1, col)] = 1.0;
    }
    let mut e = SVector::<f64, N>::zeros();
    e[N - 1] = 1.0;
    let x = (a * a.transpose()).lu().solve(&e)?;
    let lam = a.transpose() * x;
    Some(std::array::from_fn(|k| lam[k]))
}

/// Move the affine origin to the anchors' point c = Σ λ s (their structure after this
/// frame's update): every track's normal equations re-expressed for s' = s − c (ivec −= info
/// c, zz += cᵀ info c − 2 cᵀ ivec), s −= c, and h's translation += B c, so that every
/// prediction is unchanged and the gaze (h's translation) stays on the same object point
/// while the structure estimates settle. Nothing if an anchor lost its structure.
fn reanchor(
    st: &mut TrackerState,
    anchors: ([usize; GAZE_ANCHORS], [f64; GAZE_ANCHORS]),
    h: &mut [[f64; 4]; 2],
) {
    let (idx, lam) = anchors;
    let r = st.rank;
    let s = &mut st.store;
    if idx.iter().any(|&i| !s.s_known[i]) {
        return;
    }
    let mut c = Vector3::zeros();
    for (k, &i) in idx.iter().enumerate() {
        for a in 0..r {
            c[a] += lam[k] * s.s[i][a];
        }
    }
    for i in 0..s.len() {
        if s.s_count[i] == 0 {
            continue;
        }
        let ic = s.info[i] * c;
        s.zz[i] = s.zz[i] - 2.0 * c.dot(&s.ivec[i]) + c.dot(&ic);
        s.ivec[i] -= ic;
        if s.s_known[i] {
            s.s[i] -= c;
        }
    }
    let b = linear_part(h, r);
    let bc = b * c;
    h[0][3] += bc[0];
    h[1][3] += bc[1];
}

/// Accumulate this frame's basis into every observed track (new ones included), after
/// demoting the admitted tracks that were outliers `revoke_after` frames in a row; then
/// re-anchor the affine origin on the gaze's anchors (`reanchor`); the basis becomes the
/// tracker's `h`. Nothing without a fit.
pub fn run(st: &mut TrackerState, fit: Option<&BasisFit>, weak: &[bool]) {
    let Some(fit) = fit else {
        return;
    };
    let anchors = gaze_anchors(st);
    let mut h = fit.h;
    let r = st.cfg.measurement_sigma * st.cfg.measurement_sigma;
    let rank = st.rank;
    let b = linear_part(&h, rank);
    for i in 0..st.store.len() {
        if st.store.admitted[i] && st.store.bad_run[i] >= st.cfg.revoke_after {
            demote(st, i);
        }
        // a weak searched match (still the track's observation: `matched`; a track forced
        // onto a detection after its weak match was rejected is not weak)
        let weak_match =
            st.store.state[i] == TrackState::Matched && weak.get(i).copied().unwrap_or(false);
        if !st.store.state[i].observed() || weak_match {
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
    if let Some(an) = anchors {
        reanchor(st, an, &mut h);
    }
    st.h = h;
    st.h_valid = true;
}
