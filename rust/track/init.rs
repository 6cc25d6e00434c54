//! SPEC steps 3–4, initialisation: with ≥ M corners matched in each of the last F frames,
//! factorise (Tomasi–Kanade) the K of them nearest the fixation point, with a robust start
//! (corners the rank-r model misses are dropped and the rest re-factorised), seed their
//! structure and switch to AFFINE mode.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};

use crate::core::factor::{self, Factorization};
use crate::track::background;
use crate::track::scratch::InitScratch;
use crate::track::state::{Mode, TrackState, TrackerState};
use crate::track::structure;

/// The affine origin goes under the mean structure of this many corners nearest the gaze.
pub const GAZE_NEIGHBOURS: usize = 5;

/// Try to initialise; on success the state is in AFFINE mode with a basis.
pub fn run(st: &mut TrackerState, sc: &mut InitScratch) {
    attempt(st, sc, st.cfg.degenerate_ratio, false);
}

/// Decide the rank again: an AFFINE rank-2 model that misfits its own basis set
/// (`basis_residual`, the median dᵀ C⁻¹ d without the fit's own variance, above
/// `rank_recheck_residual`; 0 = never) is evidence that the object is not planar. The
/// default 0.5 is about a third of that median's expected value at the assumed
/// `measurement_sigma` (the χ²₂ median 2 ln 2 ≈ 1.39): healthy models read 0.01–0.04 on
/// cmu_hotel, while the planar model the JPEG q30 cmu_hotel starts with climbs from 0.15
/// to 1.4 as the house turns, and its gate rejects 46 of the ~300 matches per frame (up
/// to 88 late in the run).
///
/// Re-initialise from the current history of the same object: the object set's
/// (admitted) corners seen in each of the last F frames, nearest the gaze, not
/// re-selected against the background; `run`'s robust start and gaze-preserving origin;
/// ids kept, structure re-seeded; rank 3 whenever the history's σ₃ is numerically
/// non-zero (degenerate ratio 1). Nothing changes when that factorisation fails or is
/// still rank 2. Only when the structure is applied (method affine): the Kalman-only
/// method's unapplied model is left as it was.
pub fn recheck_rank(st: &mut TrackerState, sc: &mut InitScratch, basis_residual: f64) {
    let limit = st.cfg.rank_recheck_residual;
    let misfit = st.rank == 2 && limit > 0.0 && basis_residual > limit;
    if st.cfg.apply_structure && st.mode == Mode::Affine && misfit {
        attempt(st, sc, 1.0, true);
    }
}

/// `run` with the rank decided at `ratio`; with `recheck`, from the object set only and
/// seeding only a rank-3 factorisation.
fn attempt(st: &mut TrackerState, sc: &mut InitScratch, ratio: f64, recheck: bool) {
    if !select(st, sc, recheck) {
        return;
    }
    let Some(fac) = factorise(st, sc, ratio) else {
        return;
    };
    if fac.residual_rms > st.cfg.max_affine_residual || (recheck && fac.rank != 3) {
        return;
    }
    seed(st, sc, &fac);
}

/// The tracks matched in each of the last F frames, the `basis_corners` nearest the
/// fixation point (ties: lower id): the object under the fovea. With `object_set`, only
/// the admitted ones and no background test (the object is already chosen). False with
/// fewer than `min_affine_corners`.
fn select(st: &TrackerState, sc: &mut InitScratch, object_set: bool) -> bool {
    let f = st.cfg.history_frames;
    let s = &st.store;
    sc.eligible.clear();
    for i in 0..s.len() {
        let seen = s.state[i] == TrackState::Matched && s.hits[i] as usize >= f;
        if seen && (!object_set || s.admitted[i]) {
            sc.eligible.push(i);
        }
    }
    if sc.eligible.len() < st.cfg.min_affine_corners {
        return false;
    }
    // corners that moved with the background over the F frames are not the object (unless
    // too few others are left: then nothing tells them apart)
    if !object_set {
        sc.moving.clear();
        sc.moving.extend(
            sc.eligible
                .iter()
                .copied()
                .filter(|&i| background::moves_with_background(st, i, f) == Some(false)),
        );
        if sc.moving.len() >= st.cfg.min_affine_corners {
            std::mem::swap(&mut sc.eligible, &mut sc.moving);
        }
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
fn factorise(st: &TrackerState, sc: &mut InitScratch, ratio: f64) -> Option<Factorization> {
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
    let fac = factor::factorize(&sc.w, 2 * f, p, ratio).ok()?;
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
    factor::factorize(&sc.w_in, 2 * f, n_in, ratio).ok()
}

/// Seed the structure of the factorised tracks (their normal equations as if accumulated
/// over the F frames, the fit residual into `zz`), all admitted; set the rank and the last
/// frame's basis with its origin moved under the gaze (`origin_under_gaze`), switch to
/// AFFINE.
fn seed(st: &mut TrackerState, sc: &mut InitScratch, fac: &Factorization) {
    let f = st.cfg.history_frames;
    let r = st.cfg.measurement_sigma * st.cfg.measurement_sigma;
    st.store.clear_structure();
    let rank = fac.rank;
    let p = sc.eligible.len();
    let w = if p == sc.inlier.len() && sc.inlier.iter().all(|&k| k) {
        &sc.w
    } else {
        &sc.w_in
    };
    let mut info = Matrix3::zeros();
    for k in 0..f {
        let row = |rr: usize| &fac.motion[rr * 3..rr * 3 + 3];
        let (mx, my) = (row(2 * k), row(2 * k + 1));
        let b = Matrix2x3::new(mx[0], mx[1], mx[2], my[0], my[1], my[2]);
        info += structure::information(&b, r);
    }
    let last = 2 * f - 2;
    let mut h = [[0.0; 4]; 2];
    for (a, row) in h.iter_mut().enumerate() {
        row[..3].copy_from_slice(&fac.motion[(last + a) * 3..(last + a) * 3 + 3]);
        row[3] = fac.centroid[last + a];
    }
    sc.pos.clear();
    for col in 0..p {
        sc.pos.push([w[last * p + col], w[(last + 1) * p + col]]);
    }
    let g = st.gaze.unwrap_or(st.com);
    let s0 = origin_under_gaze(&sc.pos, &fac.structure, &h, rank, g, st.cfg.gaze_hull_px);
    for row in &mut h {
        row[3] += row[0] * s0[0] + row[1] * s0[1] + row[2] * s0[2];
    }
    for (col, &i) in sc.eligible.iter().enumerate() {
        let sv = &fac.structure[col * 3..col * 3 + 3];
        let s = Vector3::new(sv[0] - s0[0], sv[1] - s0[1], sv[2] - s0[2]);
        // the corner's residual under the factorisation, Σ |w − fit|² / r over 2F rows
        let mut res2 = 0.0;
        for row in 0..2 * f {
            let m = &fac.motion[row * 3..row * 3 + 3];
            let fit = m[0] * sv[0] + m[1] * sv[1] + m[2] * sv[2] + fac.centroid[row];
            res2 += (w[row * p + col] - fit).powi(2);
        }
        st.store.info[i] = info;
        st.store.ivec[i] = info * s;
        st.store.s_count[i] = f as u32;
        st.store.zz[i] = st.store.ivec[i].dot(&s) + res2 / r;
        structure::solve(st, i, rank);
        if st.store.s_known[i] {
            st.store.admitted[i] = true;
        }
    }
    st.rank = rank;
    st.h = h;
    st.h_valid = true;
    st.mode = Mode::Affine;
}

/// Is `g` inside (or on) the convex hull of `pos` (Andrew's monotone chain, then the
/// sign of every edge's cross product)? False for fewer than 3 points or a degenerate hull.
fn inside_hull(pos: &[[f64; 2]], g: [f64; 2]) -> bool {
    let mut p: Vec<[f64; 2]> = pos.to_vec();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return false;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    // counter-clockwise hull: the lower chain, then the upper
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        for k in 0..p.len() {
            let q = if pass == 0 { p[k] } else { p[p.len() - 1 - k] };
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop(); // the chain's last point starts the other chain
    }
    if hull.len() < 3 {
        return false;
    }
    (0..hull.len()).all(|k| cross(hull[k], hull[(k + 1) % hull.len()], g) >= 0.0)
}

/// The structure s0 that becomes the new affine origin, h (s0, 1) = the gaze, so that the
/// gaze does not jump at the switch. Depth from the mean structure s̄ of the
/// `GAZE_NEIGHBOURS` corners nearest the gaze (last-frame positions `pos`, ties: lower
/// column); the target is the gaze when the nearest is within `hull_px` or the gaze lies
/// inside the convex hull of all the factorised corners (`inside_hull`: an object point
/// between its corners, where moving the origin would be a jump the object did not make),
/// else those corners' mean position. s0 = s̄ + Bᵀ (B Bᵀ)⁻¹ (target − t − B s̄) for rank 3,
/// s̄ + B⁻¹ (…) for rank 2 (B = the first `rank` columns of h); s̄ if that is singular.
fn origin_under_gaze(
    pos: &[[f64; 2]],
    structure: &[f64],
    h: &[[f64; 4]; 2],
    rank: usize,
    g: [f64; 2],
    hull_px: f64,
) -> [f64; 3] {
    let d2 = |k: usize| (pos[k][0] - g[0]).powi(2) + (pos[k][1] - g[1]).powi(2);
    let mut near: Vec<usize> = (0..pos.len()).collect();
    near.sort_by(|&a, &b| d2(a).total_cmp(&d2(b)).then(a.cmp(&b)));
    near.truncate(GAZE_NEIGHBOURS);
    let m = near.len() as f64;
    let mut target = g;
    if d2(near[0]) > hull_px * hull_px && !inside_hull(pos, g) {
        let (mut sx, mut sy) = (0.0, 0.0);
        for &k in &near {
            sx += pos[k][0];
            sy += pos[k][1];
        }
        target = [sx / m, sy / m];
    }
    let mut s0 = [0.0f64; 3];
    for c in 0..3 {
        let mut acc = 0.0;
        for &k in &near {
            acc += structure[k * 3 + c];
        }
        s0[c] = acc / m;
    }
    let bs = |a: usize| (0..rank).map(|c| h[a][c] * s0[c]).sum::<f64>();
    let resid = Vector2::new(target[0] - h[0][3] - bs(0), target[1] - h[1][3] - bs(1));
    if rank == 3 {
        let b = Matrix2x3::new(h[0][0], h[0][1], h[0][2], h[1][0], h[1][1], h[1][2]);
        if let Some(x) = (b * b.transpose()).lu().solve(&resid) {
            let dx = b.transpose() * x;
            for c in 0..3 {
                s0[c] += dx[c];
            }
        }
    } else {
        let b = Matrix2::new(h[0][0], h[0][1], h[1][0], h[1][1]);
        if let Some(x) = b.lu().solve(&resid) {
            s0[0] += x[0];
            s0[1] += x[1];
        }
    }
    s0
}
