//! SPEC steps 5–6 in AFFINE mode: fit the basis h over the basis set (the Kalman-matched
//! corners with known structure and the longest structure history), drop the basis set's
//! outliers and re-fit; then test every candidate under the final fit and, when the
//! structure is applied, unmatch the outliers. Without a fit, fall back to KALMAN mode.
//!
//! Model health, measured every AFFINE frame and reported: the share of the basis set
//! inside the structure gate under the first fit, and the basis set's median normalised
//! residual under it. A median above `robust_fit_residual` replaces the first fit by the
//! best local one (`regain_consensus`); a low rank-2 fit decides its rank again
//! (`init::recheck_rank`).

use nalgebra::Vector2;

use crate::core::lstsq::{self, BasisFit};
use crate::track::background;
use crate::track::gate::Gate;
use crate::track::scratch::{AffineScratch, Scratch};
use crate::track::state::{Mode, TrackerState};

/// Corners in each local group of `regain_consensus` (at least `min_basis_corners`).
pub const LOCAL_FIT_CORNERS: usize = 8;

/// A first fit under which fewer than this share of the basis set lie inside the structure
/// gate has lost consensus too, whatever its median (`regain_consensus`): a basis set is
/// the object's longest-tracked corners, nearly all inliers while the model holds.
pub const CONSENSUS_SHARE: f64 = 0.9;

/// What the affine stage found this frame.
#[derive(Debug, Default)]
pub struct AffineOutcome {
    /// The final basis fit (None: KALMAN mode, or the fit failed).
    pub fit: Option<BasisFit>,
    /// RMS px error of the structure prediction over the candidates that passed.
    pub rms_error: f64,
    pub n_rejected: usize,
    /// Model health: the share of the basis set inside the structure gate under the first
    /// fit (the corners the re-fit keeps; under a local fit that replaced it, judged
    /// without the fit's own variance, as `consensus`); NaN without a first fit.
    pub basis_inliers: f64,
    /// Model health: the basis set's median normalised residual under the first fit
    /// (`median_residual`; the local fit's when `regain_consensus` replaced it); NaN
    /// without a first fit.
    pub basis_residual: f64,
}

/// The affine stage; `sc.affine.rejected[i]` = the corner track i was unmatched from.
/// `n_real`: the frame's detected corners come first in `corners` (the searched ones after).
pub fn run(
    st: &mut TrackerState,
    sc: &mut Scratch,
    corners: &[[f64; 2]],
    n_real: usize,
) -> AffineOutcome {
    let n = st.store.len();
    let mut out = AffineOutcome {
        rms_error: f64::NAN,
        basis_inliers: f64::NAN,
        basis_residual: f64::NAN,
        ..AffineOutcome::default()
    };
    sc.affine.rejected.clear();
    sc.affine.rejected.resize(n, -1);
    sc.affine.deferred.clear(); // this frame's only (the store may have been compacted)
    if st.mode != Mode::Affine {
        return out;
    }
    // the candidates and the basis set were selected before the background stage (`select`)
    let assign = &sc.assign.track;
    let a = &mut sc.affine;
    let fit2 = match fit(st, a, assign, corners, false) {
        None => None,
        Some(fit1) => {
            // the model's health; a model that has lost consensus gets a local first fit;
            // drop the basis set's outliers under fit1, re-fit
            let res1 = median_residual(st, &fit1, a, assign, corners);
            outliers(st, &fit1, &a.basis, assign, corners, &mut a.basis_outlier);
            let (fit1, res1, replaced) = regain_consensus(st, a, assign, corners, fit1, res1);
            out.basis_residual = res1;
            if replaced {
                // the gate that chose it: a local group's own variance, extrapolated over
                // the basis set, would admit every corner far from the group
                let mut f0 = fit1;
                f0.sigma2 = 0.0;
                outliers(st, &f0, &a.basis, assign, corners, &mut a.basis_outlier);
            }
            let nb = a.basis.len();
            let n_in = a.basis_outlier.iter().filter(|&&o| !o).count();
            out.basis_inliers = n_in as f64 / nb as f64;
            fit(st, a, assign, corners, true)
        }
    };
    let Some(fit2) = fit2 else {
        st.mode = Mode::Kalman;
        st.store.clear_structure();
        return out;
    };
    // final test of every candidate under fit2
    outliers(
        st,
        &fit2,
        &a.candidates,
        assign,
        corners,
        &mut a.candidate_outlier,
    );
    // consecutive frames as a structure outlier (an admitted corner leaves the object set
    // after `revoke_after` of them, structure.rs)
    for (k, &i) in a.candidates.iter().enumerate() {
        let b = &mut st.store.bad_run[i];
        *b = if a.candidate_outlier[k] { *b + 1 } else { 0 };
    }
    out.rms_error = rms_error(st, &fit2, a, assign, corners);
    keep_background(st, a, assign, corners, n_real);
    if st.cfg.apply_structure {
        out.n_rejected = reject(sc);
    }
    out.fit = Some(fit2);
    out
}

/// Candidates (Kalman-matched, structure known, track order) and the basis set: the
/// `basis_corners` admitted ones (the object set) with the longest structure history
/// (ties: lower id). Run once per frame after matching and the search, before the
/// background stage, which bounds the surround by the basis set (the object's core).
/// A track flagged in `weak` (a searched match below `search_correlation`; shorter =
/// none beyond) fits no basis.
pub fn select(st: &TrackerState, a: &mut AffineScratch, assign: &[i64], weak: &[bool]) {
    let s = &st.store;
    a.candidates.clear();
    for (i, &j) in assign.iter().enumerate() {
        if j >= 0 && s.s_known[i] {
            a.candidates.push(i);
        }
    }
    a.basis.clear();
    a.basis.extend(
        a.candidates
            .iter()
            .copied()
            .filter(|&i| s.admitted[i] && !weak.get(i).copied().unwrap_or(false)),
    );
    a.basis
        .sort_by(|&x, &y| s.s_count[y].cmp(&s.s_count[x]).then(s.id[x].cmp(&s.id[y])));
    a.basis.truncate(st.cfg.basis_corners);
}

/// Basis least squares over the basis set (minus its flagged outliers when
/// `skip_outliers`); None with fewer than `min_basis_corners` or a failed solve.
fn fit(
    st: &TrackerState,
    a: &mut AffineScratch,
    assign: &[i64],
    corners: &[[f64; 2]],
    skip_outliers: bool,
) -> Option<BasisFit> {
    a.fit_s.clear();
    a.fit_xy.clear();
    for (k, &i) in a.basis.iter().enumerate() {
        if skip_outliers && a.basis_outlier[k] {
            continue;
        }
        let s = st.store.s[i];
        a.fit_s.push([s[0], s[1], s[2]]);
        a.fit_xy.push(corners[assign[i] as usize]);
    }
    if a.fit_s.len() < st.cfg.min_basis_corners {
        return None;
    }
    a.solver.fit(&a.fit_s, &a.fit_xy, st.rank).ok()
}

/// Model health acted on: a first fit whose basis set's median normalised residual
/// (`median_residual`) exceeds `robust_fit_residual` (0 = never), or under which fewer than
/// `CONSENSUS_SHARE` of the basis set lie inside the structure gate, has lost consensus — a
/// least-squares fit dragged by the matches that are not the object's, e.g. an occluder's
/// corners matched in place of the ones it covers, which then hides the wrong ones among
/// the outliers. Every basis-set corner, with its `LOCAL_FIT_CORNERS` − 1 nearest (this
/// frame's match positions, ties: the earlier in the basis set), is fitted alone, and of
/// those whose median over the whole basis set is within τ = `robust_fit_residual` (a
/// model with consensus by the same measure) the fit with the least truncated cost — the
/// mean of min(q, τ) over the normalised residuals q of `median_residual` (`consensus`) —
/// replaces the first if that cost is lower than the first's (ties: the earlier seed).
/// Without the median bound, in a crossing where most of the basis set is the occluder's a
/// group fitting a few corners tightly could win with the rest at τ, leaving too few
/// inliers for the re-fit (the model fell to KALMAN mode and the gaze re-initialised on
/// another part of the scene: sparse/pan seed 4 without an roi, `object_fovea`).
/// The cost counts how many corners a fit explains within τ and how well: a group away
/// from the intruders fits the object; a group that fits its neighbours tightly but the
/// rest of the object badly (a low median over a split basis set, extrapolated far off)
/// pays τ for every corner it misses; and a group with some intruders in it, which fits
/// both halves loosely, pays for the looseness. (The least median with "no fewer inside
/// the gate" lost to a first fit dragged half-way towards a displaced group, which holds
/// many corners inside a gate as wide as `structure_gate_chi2`; the least median alone
/// took such extrapolated groups.) `a.basis_outlier` holds the basis set's outliers under
/// the first fit on entry. Returns the fit, its median and whether it replaced the first;
/// the structure and the ids are untouched.
fn regain_consensus(
    st: &TrackerState,
    a: &mut AffineScratch,
    assign: &[i64],
    corners: &[[f64; 2]],
    fit1: BasisFit,
    res1: f64,
) -> (BasisFit, f64, bool) {
    let limit = st.cfg.robust_fit_residual;
    let (on, high) = (limit > 0.0, res1 > limit);
    if !on {
        return (fit1, res1, false);
    }
    let nb = a.basis.len();
    // the share inside the gate under the fit's own variance, as `basis_inliers`
    let n_in = a.basis_outlier.iter().filter(|&&o| !o).count();
    if !high && n_in as f64 >= CONSENSUS_SHARE * nb as f64 {
        return (fit1, res1, false);
    }
    let (mut best_cost, _) = consensus(st, &fit1, a, assign, corners);
    let m = LOCAL_FIT_CORNERS.max(st.cfg.min_basis_corners).min(nb);
    let mut best = (fit1, res1, false);
    for seed in 0..nb {
        let at = |k: usize| corners[assign[a.basis[k]] as usize];
        let zs = at(seed);
        let d2 = |k: usize| (at(k)[0] - zs[0]).powi(2) + (at(k)[1] - zs[1]).powi(2);
        a.local.clear();
        a.local.extend(0..nb);
        a.local
            .sort_by(|&x, &y| d2(x).total_cmp(&d2(y)).then(x.cmp(&y)));
        a.local.truncate(m);
        a.fit_s.clear();
        a.fit_xy.clear();
        for &k in &a.local {
            let i = a.basis[k];
            let s = st.store.s[i];
            a.fit_s.push([s[0], s[1], s[2]]);
            a.fit_xy.push(corners[assign[i] as usize]);
        }
        let Ok(f) = a.solver.fit(&a.fit_s, &a.fit_xy, st.rank) else {
            continue;
        };
        let (c, r) = consensus(st, &f, a, assign, corners);
        if r <= limit && c < best_cost {
            best_cost = c;
            best = (f, r, true);
        }
    }
    best
}

/// The basis set's truncated cost under `fit` — the mean of min(q, τ) over the normalised
/// residuals q of `median_residual`, τ = `robust_fit_residual` (a corner farther costs τ)
/// — and their median.
fn consensus(
    st: &TrackerState,
    fit: &BasisFit,
    a: &mut AffineScratch,
    assign: &[i64],
    corners: &[[f64; 2]],
) -> (f64, f64) {
    let median = median_residual(st, fit, a, assign, corners);
    let tau = st.cfg.robust_fit_residual;
    let cost = a.q.iter().map(|&q| q.min(tau)).sum::<f64>() / a.q.len().max(1) as f64;
    (cost, median)
}

/// The basis set's median normalised residual under `fit`: the median over the basis set
/// of dᵀ C⁻¹ d with C the prediction covariance of the corner's structure and the
/// measurement only (the fit's own residual variance left out: a fit dragged by outliers
/// is not excused by the variance they inflate); ∞ for a singular C; of an even count the
/// upper median (the element at n / 2 of the sorted values). `a.q` is its buffer.
fn median_residual(
    st: &TrackerState,
    fit: &BasisFit,
    a: &mut AffineScratch,
    assign: &[i64],
    corners: &[[f64; 2]],
) -> f64 {
    let mut f0 = *fit;
    f0.sigma2 = 0.0;
    a.q.clear();
    for &i in &a.basis {
        a.q.push(distance2(st, &f0, i, assign, corners));
    }
    let mid = a.q.len() / 2;
    let (_, m, _) = a.q.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// `flags[k]` = track `idx[k]`'s match is an outlier under `fit`: dᵀ C⁻¹ d >
/// structure_gate_chi2 with C the prediction covariance (a singular C: an outlier).
fn outliers(
    st: &TrackerState,
    fit: &BasisFit,
    idx: &[usize],
    assign: &[i64],
    corners: &[[f64; 2]],
    flags: &mut Vec<bool>,
) {
    flags.clear();
    for &i in idx {
        flags.push(distance2(st, fit, i, assign, corners) > st.cfg.structure_gate_chi2);
    }
}

/// dᵀ C⁻¹ d of track i's match under `fit`, C its prediction covariance
/// (`lstsq::prediction_cov`); ∞ for a singular C.
fn distance2(
    st: &TrackerState,
    fit: &BasisFit,
    i: usize,
    assign: &[i64],
    corners: &[[f64; 2]],
) -> f64 {
    let r = st.cfg.measurement_sigma * st.cfg.measurement_sigma;
    let s = vec3(&st.store.s[i]);
    let c = lstsq::prediction_cov(fit, s, &st.store.s_cov[i], r, st.rank);
    let p = lstsq::predict(&fit.h, s);
    let z = corners[assign[i] as usize];
    let d = Vector2::new(z[0] - p[0], z[1] - p[1]);
    match Gate::new(&c) {
        Some(g) => g.distance2(&d),
        None => f64::INFINITY,
    }
}

fn rms_error(
    st: &TrackerState,
    fit: &BasisFit,
    a: &AffineScratch,
    assign: &[i64],
    corners: &[[f64; 2]],
) -> f64 {
    let mut acc = 0.0;
    let mut cnt = 0usize;
    for (k, &i) in a.candidates.iter().enumerate() {
        if a.candidate_outlier[k] || !st.store.admitted[i] {
            continue;
        }
        let z = corners[assign[i] as usize];
        let p = lstsq::predict(&fit.h, vec3(&st.store.s[i]));
        acc += (z[0] - p[0]).powi(2) + (z[1] - p[1]).powi(2);
        cnt += 1;
    }
    if cnt > 0 {
        (acc / cnt as f64).sqrt()
    } else {
        f64::NAN
    }
}

/// A structure outlier outside the object set (not admitted) whose own recent frames do not
/// show it moving otherwise than the background (`background::moves_with_background` over
/// `admit_frames` frames before this one: false excludes it, too few frames do not), whose
/// match is a detected corner and whose displacement since it was last seen is within
/// `background_keep_px` of the background's over the same frames, |(z − p) − Σ b| ≤
/// background_keep_px (Σ b: the track's `bsum`, each frame's own displacement, so a shaking
/// camera's jumps add up),
/// is a correct match on the surround, which the object's structure cannot test: its flag
/// is cleared, so it keeps the match (after the consecutive-outlier count, which stays
/// true). A match of the direct search is deferred instead (`a.deferred`, track order):
/// unmatched now, observed after the births if the corner budget has room, else
/// `predicted` (`update::keep_deferred`), so that the surround's searched tracks never
/// take a new track's place on the object.
fn keep_background(
    st: &TrackerState,
    a: &mut AffineScratch,
    assign: &[i64],
    corners: &[[f64; 2]],
    n_real: usize,
) {
    let tol = st.cfg.background_keep_px;
    if tol <= 0.0 {
        return;
    }
    let s = &st.store;
    for (k, &i) in a.candidates.iter().enumerate() {
        let j = assign[i] as usize;
        if !a.candidate_outlier[k] || s.admitted[i] {
            continue;
        }
        let (z, b) = (corners[j], s.bsum[i]);
        let d = [z[0] - s.pos[i][0] - b[0], z[1] - s.pos[i][1] - b[1]];
        // a track whose own recent frames did not move with the background is no corner
        // of the surround (a silhouette corner that stopped on one, a track that jumped);
        // its history is read only for a match the displacement test would keep
        let a_frames = st.cfg.admit_frames as usize;
        if d[0].hypot(d[1]) <= tol
            && background::moves_with_background(st, i, a_frames) != Some(false)
        {
            if j < n_real {
                a.candidate_outlier[k] = false;
            } else {
                a.deferred.push((i, j, s.hits[i]));
            }
        }
    }
}

/// Unmatch every outlier candidate (its corner becomes free); returns how many.
fn reject(sc: &mut Scratch) -> usize {
    let (a, asg) = (&mut sc.affine, &mut sc.assign);
    let mut n = 0;
    for (k, &i) in a.candidates.iter().enumerate() {
        if a.candidate_outlier[k] {
            a.rejected[i] = asg.release(i) as i64;
            n += 1;
        }
    }
    n
}

pub(crate) fn vec3(s: &nalgebra::Vector3<f64>) -> [f64; 3] {
    [s[0], s[1], s[2]]
}
