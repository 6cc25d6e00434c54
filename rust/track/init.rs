//! SPEC steps 3–4, initialisation: with ≥ M corners matched in each of the last F frames,
//! factorise (Tomasi–Kanade) the K of them nearest the fixation point, with a robust start
//! (corners the rank-r model misses are dropped and the rest re-factorised), seed their
//! structure and switch to AFFINE mode.

use nalgebra::{Matrix2x3, Matrix3, Vector3};

use crate::core::factor::{self, Factorization};
use crate::track::scratch::InitScratch;
use crate::track::state::{Mode, TrackState, TrackerState};
use crate::track::structure;

/// Try to initialise; on success the state is in AFFINE mode with a basis.
pub fn run(st: &mut TrackerState, sc: &mut InitScratch) {
    if !select(st, sc) {
        return;
    }
    let Some(fac) = factorise(st, sc) else {
        return;
    };
    if fac.residual_rms > st.cfg.max_affine_residual {
        return;
    }
    seed(st, &sc.eligible, &fac);
}

/// The tracks matched in each of the last F frames, the `basis_corners` nearest the
/// fixation point (ties: lower id): the object under the fovea. False with fewer than
/// `min_affine_corners`.
fn select(st: &TrackerState, sc: &mut InitScratch) -> bool {
    let f = st.cfg.history_frames;
    let s = &st.store;
    sc.eligible.clear();
    for i in 0..s.len() {
        if s.state[i] == TrackState::Matched && s.hits[i] as usize >= f {
            sc.eligible.push(i);
        }
    }
    if sc.eligible.len() < st.cfg.min_affine_corners {
        return false;
    }
    let g = st.gaze.unwrap_or(st.com);
    let d2 = |i: usize| (s.out[i][0] - g[0]).powi(2) + (s.out[i][1] - g[1]).powi(2);
    sc.eligible
        .sort_by(|&a, &b| d2(a).total_cmp(&d2(b)).then(s.id[a].cmp(&s.id[b])));
    sc.eligible.truncate(st.cfg.basis_corners);
    true
}

/// Factorise the eligible tracks' histories; drop the columns the model misses by more
/// than `max_affine_residual` (RMS px over the 2F coordinates, e.g. background corners)
/// and re-factorise the rest. None if either factorisation fails or too few are left.
fn factorise(st: &TrackerState, sc: &mut InitScratch) -> Option<Factorization> {
    let cfg = &st.cfg;
    let f = cfg.history_frames;
    let p = sc.eligible.len();
    sc.w.clear();
    sc.w.resize(2 * f * p, 0.0);
    for (col, &i) in sc.eligible.iter().enumerate() {
        for k in 0..f {
            let z = st.store.hist[i * f + k];
            sc.w[(2 * k) * p + col] = z[0];
            sc.w[(2 * k + 1) * p + col] = z[1];
        }
    }
    let fac = factor::factorize(&sc.w, 2 * f, p, cfg.degenerate_ratio).ok()?;
    sc.inlier.clear();
    for col in 0..p {
        let mut ss = 0.0;
        for row in 0..2 * f {
            let m = &fac.motion[row * 3..row * 3 + 3];
            let s = &fac.structure[col * 3..col * 3 + 3];
            let fit = m[0] * s[0] + m[1] * s[1] + m[2] * s[2] + fac.centroid[row];
            ss += (sc.w[row * p + col] - fit).powi(2);
        }
        sc.inlier
            .push((ss / (2 * f) as f64).sqrt() <= cfg.max_affine_residual);
    }
    let n_in = sc.inlier.iter().filter(|&&k| k).count();
    if n_in < cfg.min_affine_corners {
        return None;
    }
    if n_in == p {
        return Some(fac);
    }
    sc.w_in.clear();
    for row in 0..2 * f {
        for col in 0..p {
            if sc.inlier[col] {
                sc.w_in.push(sc.w[row * p + col]);
            }
        }
    }
    let mut k = 0;
    let inlier = &sc.inlier;
    sc.eligible.retain(|_| {
        k += 1;
        inlier[k - 1]
    });
    factor::factorize(&sc.w_in, 2 * f, n_in, cfg.degenerate_ratio).ok()
}

/// Seed the structure of the factorised tracks (their normal equations as if accumulated
/// over the F frames), set the rank and the last frame's basis, switch to AFFINE.
fn seed(st: &mut TrackerState, tracks: &[usize], fac: &Factorization) {
    let f = st.cfg.history_frames;
    let r = st.cfg.measurement_sigma * st.cfg.measurement_sigma;
    st.store.clear_structure();
    let rank = fac.rank;
    let mut info = Matrix3::zeros();
    for k in 0..f {
        let row = |rr: usize| &fac.motion[rr * 3..rr * 3 + 3];
        let (mx, my) = (row(2 * k), row(2 * k + 1));
        let b = Matrix2x3::new(mx[0], mx[1], mx[2], my[0], my[1], my[2]);
        info += structure::information(&b, r);
    }
    for (col, &i) in tracks.iter().enumerate() {
        let s = Vector3::new(
            fac.structure[col * 3],
            fac.structure[col * 3 + 1],
            fac.structure[col * 3 + 2],
        );
        st.store.info[i] = info;
        st.store.ivec[i] = info * s;
        st.store.s_count[i] = f as u32;
        structure::solve(st, i, rank);
    }
    st.rank = rank;
    let last = 2 * f - 2;
    for a in 0..2 {
        for c in 0..3 {
            st.h[a][c] = fac.motion[(last + a) * 3 + c];
        }
        st.h[a][3] = fac.centroid[last + a];
    }
    st.h_valid = true;
    st.mode = Mode::Affine;
}
