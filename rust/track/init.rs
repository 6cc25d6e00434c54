//! SPEC steps 3–4, initialisation: with ≥ M corners matched in each of the last F frames,
//! factorise (Tomasi–Kanade) the K of them nearest the fixation point, find the largest
//! set of them consistent with one rank-r motion by a consensus search (`consensus`), re-
//! factorise that set, seed its structure and switch to AFFINE mode.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};

use crate::config::Config;
use crate::core::factor::{self, Factorization};
use crate::error::TrackError;
use crate::track::background;
use crate::track::scratch::InitScratch;
use crate::track::state::{Mode, TrackState, TrackerState};
use crate::track::structure;

/// The affine origin goes under the mean structure of this many corners nearest the gaze.
pub const GAZE_NEIGHBOURS: usize = 5;

/// The consensus search's minimal hypotheses (`consensus`) are seeded at this many corners
/// nearest the gaze, each with every three of its `CONSENSUS_NEIGHBOURS` nearest neighbours
/// (8 × 35 = 280 four-corner hypotheses).
pub const CONSENSUS_SEEDS: usize = 8;
/// The neighbours of a seed (last-frame positions) its hypotheses take three of.
pub const CONSENSUS_NEIGHBOURS: usize = 7;

/// Re-fits of a minimal winner of the consensus search to its inliers, at most.
pub const CONSENSUS_REFITS: usize = 3;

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
/// re-selected against the background; `run`'s consensus search and gaze-preserving origin;
/// ids kept, structure re-seeded; rank 3 whenever the history's σ₃ is numerically
/// non-zero (degenerate ratio 1). Nothing changes when that factorisation fails or is
/// still rank 2. Only when the structure is applied (method affine): the Kalman-only
/// method's unapplied model is left as it was.
/// Returns whether the model was re-seeded (the frame's gaze is then the new model's
/// translation: the gaze itself, or the object set's corners nearest it when the gaze had
/// left them, as at any initialisation).
pub fn recheck_rank(st: &mut TrackerState, sc: &mut InitScratch, basis_residual: f64) -> bool {
    let limit = st.cfg.rank_recheck_residual;
    let misfit = st.rank == 2 && limit > 0.0 && basis_residual > limit;
    st.cfg.apply_structure && st.mode == Mode::Affine && misfit && attempt(st, sc, 1.0, true)
}

/// `run` with the rank decided at `ratio`; with `recheck`, from the object set only and
/// seeding only a rank-3 factorisation. Whether it seeded.
fn attempt(st: &mut TrackerState, sc: &mut InitScratch, ratio: f64, recheck: bool) -> bool {
    if !select(st, sc, recheck) {
        return false;
    }
    let Some(fac) = factorise(st, sc, ratio) else {
        return false;
    };
    if fac.residual_rms > st.cfg.max_affine_residual || (recheck && fac.rank != 3) {
        return false;
    }
    seed(st, sc, &fac);
    true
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

/// Factorise the eligible tracks' histories; keep the columns of the consensus search's
/// set (`consensus`: the corners the model misses by more than `max_affine_residual`, RMS
/// px over the 2F coordinates, e.g. background corners, are out) and re-factorise them.
/// None if either factorisation fails or too few are left.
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
    own_fit_inliers(&fac, &sc.w, p, cfg.max_affine_residual, &mut sc.inlier);
    consensus(cfg, sc, ratio);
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

/// The consensus search on its own (for the parity tests): the inlier mask it leaves over
/// the columns of `w` (2F × P, row-major, raw image coordinates; the columns sorted by
/// distance to the fixation point, nearest first), the factorisation of all P at `ratio`
/// being hypothesis 0, under `cfg` (`min_affine_corners`, `max_affine_residual`;
/// `history_frames` is taken as F).
pub fn consensus_of(
    w: &[f64],
    rows: usize,
    p: usize,
    cfg: &Config,
    ratio: f64,
) -> Result<Vec<bool>, TrackError> {
    let fac = factor::factorize(w, rows, p, ratio)?;
    let cfg = Config {
        history_frames: rows / 2,
        ..cfg.clone()
    };
    let mut sc = InitScratch::default();
    sc.eligible.extend(0..p);
    sc.w.extend_from_slice(w);
    own_fit_inliers(&fac, w, p, cfg.max_affine_residual, &mut sc.inlier);
    consensus(&cfg, &mut sc, ratio);
    Ok(sc.inlier)
}

/// The columns of `w` (2F × P) that `fac`, their own factorisation, fits to within `tol`
/// (RMS px over the 2F coordinates): the consensus search's hypothesis 0.
fn own_fit_inliers(fac: &Factorization, w: &[f64], p: usize, tol: f64, out: &mut Vec<bool>) {
    let rows = fac.centroid.len();
    out.clear();
    for col in 0..p {
        let mut ss = 0.0;
        for row in 0..rows {
            let m = &fac.motion[row * 3..row * 3 + 3];
            let s = &fac.structure[col * 3..col * 3 + 3];
            let fit = m[0] * s[0] + m[1] * s[1] + m[2] * s[2] + fac.centroid[row];
            ss += (w[row * p + col] - fit).powi(2);
        }
        out.push((ss / rows as f64).sqrt() <= tol);
    }
}

/// The columns of `wt` (P trajectories of 2F, contiguous) whose trajectory, less `fac`'s
/// centroid, its motion M explains to within `tol` (`explained`; M's columns are
/// orthogonal, U Σ / √P, and go into `q` normalised).
fn motion_inliers(
    fac: &Factorization,
    wt: &[f64],
    p: usize,
    tol: f64,
    q: &mut Vec<f64>,
    d: &mut Vec<f64>,
    out: &mut Vec<bool>,
) {
    let rows = fac.centroid.len();
    q.clear();
    let mut n_q = 0;
    for k in 0..fac.rank {
        let nk: f64 = (0..rows).map(|row| fac.motion[row * 3 + k].powi(2)).sum();
        if nk > 0.0 {
            let inv = 1.0 / nk.sqrt();
            q.extend((0..rows).map(|row| fac.motion[row * 3 + k] * inv));
            n_q += 1;
        }
    }
    out.clear();
    for col in 0..p {
        let traj = &wt[col * rows..(col + 1) * rows];
        out.push(explained(traj, &fac.centroid, q, n_q, tol, d));
    }
}

/// Is `traj` less `origin`, less its projection on the `n_q` orthonormal rows of `q`,
/// within `tol` (RMS px over its 2F coordinates)? `d` holds the residual.
fn explained(
    traj: &[f64],
    origin: &[f64],
    q: &[f64],
    n_q: usize,
    tol: f64,
    d: &mut Vec<f64>,
) -> bool {
    d.clear();
    d.extend(traj.iter().zip(origin).map(|(a, b)| a - b));
    project_out(q, n_q, d);
    let ss: f64 = d.iter().map(|v| v * v).sum();
    (ss / traj.len() as f64).sqrt() <= tol
}

/// The consensus search over the P eligible columns of `sc.w` (2F × P): which columns
/// share one affine motion. Hypothesis 0 is the rank-r factorisation of all P (its inliers
/// in `sc.inlier` on entry). The others are minimal: four corners, whose trajectories fix
/// a rank-3 affine motion exactly (one corner's trajectory and the three differences to
/// it). Each of the `CONSENSUS_SEEDS` corners nearest the gaze is taken with every three of
/// its `CONSENSUS_NEIGHBOURS` nearest eligible neighbours (last-frame positions, ties:
/// lower column), since corners next to each other in the image are the likeliest to lie
/// on one object. A column is an inlier of a hypothesis when the least-squares projection
/// of its trajectory onto the hypothesis' motion misses it by at most
/// `max_affine_residual` (RMS px over the 2F coordinates). The winner has ≥ M inliers
/// (`min_affine_corners`), then has most of the `GAZE_NEIGHBOURS` corners nearest the gaze
/// (the object is what the fixation point is on), then the most inliers, then is the
/// earlier hypothesis. A minimal winner is re-fitted, the rank-r factorisation of its inliers whose
/// inliers are taken, until they settle (at most `CONSENSUS_REFITS` times). The set is left
/// in `sc.inlier`. So a background or a second object that outnumbers the object under the
/// fovea does not take the model, and a clean history keeps hypothesis 0's set.
fn consensus(cfg: &Config, sc: &mut InitScratch, ratio: f64) {
    let rows = 2 * cfg.history_frames;
    let p = sc.eligible.len();
    let m = cfg.min_affine_corners;
    let tol = cfg.max_affine_residual;
    if p <= m {
        return; // no hypothesis could beat all of them
    }
    let InitScratch {
        w,
        inlier,
        pos,
        subset,
        w_sub,
        d,
        q,
        cand,
        wt,
        ..
    } = sc;
    pos.clear();
    wt.clear();
    for col in 0..p {
        pos.push([w[(rows - 2) * p + col], w[(rows - 1) * p + col]]);
        wt.extend((0..rows).map(|row| w[row * p + col]));
    }
    // the eligible columns come sorted by distance to the gaze (`select`)
    let g_n = GAZE_NEIGHBOURS.min(p);
    let score = |mask: &[bool]| {
        let n = mask.iter().filter(|&&k| k).count();
        let near = mask[..g_n].iter().filter(|&&k| k).count();
        (n >= m, 2 * near > g_n, n)
    };
    let mut best = score(inlier);
    let mut minimal = false;
    for seed in 0..CONSENSUS_SEEDS.min(p) {
        let ps = pos[seed];
        let d2 = |c: usize| (pos[c][0] - ps[0]).powi(2) + (pos[c][1] - ps[1]).powi(2);
        subset.clear();
        subset.extend((0..p).filter(|&c| c != seed));
        subset.sort_by(|&a, &b| d2(a).total_cmp(&d2(b)).then(a.cmp(&b)));
        subset.truncate(CONSENSUS_NEIGHBOURS);
        let k = subset.len();
        for i in 0..k {
            for j in i + 1..k {
                for l in j + 1..k {
                    let four = [seed, subset[i], subset[j], subset[l]];
                    let bound = Bound { best, m, g_n };
                    if !minimal_inliers(wt, p, rows, four, tol, bound, q, d, cand) {
                        continue; // it cannot beat the best
                    }
                    let s = score(cand);
                    if s > best {
                        best = s;
                        minimal = true;
                        std::mem::swap(inlier, cand);
                    }
                }
            }
        }
    }
    for _ in 0..if minimal { CONSENSUS_REFITS } else { 0 } {
        subset.clear();
        subset.extend((0..p).filter(|&c| inlier[c]));
        w_sub.clear();
        for row in 0..rows {
            w_sub.extend(subset.iter().map(|&c| w[row * p + c]));
        }
        let Ok(fac) = factor::factorize(w_sub, rows, subset.len(), ratio) else {
            break;
        };
        motion_inliers(&fac, wt, p, tol, q, d, cand);
        if *cand == *inlier || cand.iter().filter(|&&k| k).count() < m {
            break;
        }
        std::mem::swap(inlier, cand);
    }
}

/// The score to beat in `minimal_inliers`: `consensus`'s best (≥ M inliers, most of the
/// `g_n` columns nearest the gaze, inliers) so far.
#[derive(Clone, Copy)]
struct Bound {
    best: (bool, bool, usize),
    m: usize,
    g_n: usize,
}

/// The inliers (`out`) of the rank-3 motion fixed by the trajectories of the columns `four`
/// of `wt` (P trajectories of 2F, contiguous: W transposed): the first's trajectory and the span of the three differences to it,
/// orthonormalised (Gram–Schmidt, into `q`; a difference with nothing left of it is
/// skipped). A column is an inlier when its trajectory less the first's, less its
/// projection on that span, has RMS ≤ `tol` px; `d` holds one column's residual. False,
/// with `out` incomplete, as soon as the hypothesis cannot score above `bound.best` even
/// if every column left were an inlier (the columns come in `consensus`'s gaze order, so
/// the first `g_n` decide the near part of the score): the search's result is the same.
#[allow(clippy::too_many_arguments)]
fn minimal_inliers(
    wt: &[f64],
    p: usize,
    rows: usize,
    four: [usize; 4],
    tol: f64,
    bound: Bound,
    q: &mut Vec<f64>,
    d: &mut Vec<f64>,
    out: &mut Vec<bool>,
) -> bool {
    let traj = |c: usize| &wt[c * rows..(c + 1) * rows];
    let o = traj(four[0]);
    q.clear();
    let mut n_q = 0;
    for &c in &four[1..] {
        d.clear();
        d.extend(traj(c).iter().zip(o).map(|(a, b)| a - b));
        project_out(q, n_q, d);
        let nn: f64 = d.iter().map(|v| v * v).sum();
        if nn > 1e-12 {
            let inv = 1.0 / nn.sqrt();
            q.extend(d.iter().map(|v| v * inv));
            n_q += 1;
        }
    }
    out.clear();
    let (mut n, mut near) = (0usize, 0usize);
    for col in 0..p {
        let inl = explained(traj(col), o, q, n_q, tol, d);
        out.push(inl);
        n += usize::from(inl);
        if col < bound.g_n {
            near += usize::from(inl);
        }
        if col + 1 >= bound.g_n {
            let most = n + (p - col - 1);
            if (most >= bound.m, 2 * near > bound.g_n, most) <= bound.best {
                return false;
            }
        }
    }
    true
}

/// d less its projection on each of the `n` orthonormal rows of `q` in turn.
fn project_out(q: &[f64], n: usize, d: &mut [f64]) {
    let rows = d.len();
    for k in 0..n {
        let qk = &q[k * rows..(k + 1) * rows];
        let c: f64 = qk.iter().zip(d.iter()).map(|(a, b)| a * b).sum();
        for (v, a) in d.iter_mut().zip(qk) {
            *v -= c * a;
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::test_rng::Lcg;

    const F: usize = 6;

    /// Trajectories (2F × P, row-major) of `pts` (3-D) under an affine camera that turns
    /// by `spin` rad and translates by `step` px a frame, plus ±`noise` px.
    fn trajectories(
        pts: &[[f64; 3]],
        spin: f64,
        step: [f64; 2],
        noise: f64,
        rng: &mut Lcg,
    ) -> Vec<Vec<f64>> {
        pts.iter()
            .map(|p| {
                let mut col = Vec::with_capacity(2 * F);
                for k in 0..F {
                    let (a, b) = ((spin * k as f64).cos(), (spin * k as f64).sin());
                    let (c, e) = ((0.5 * spin * k as f64).cos(), (0.5 * spin * k as f64).sin());
                    // rotation about y, then about z; the first two rows project
                    let x = a * (c * p[0] + e * p[2]) - b * p[1];
                    let y = b * (c * p[0] + e * p[2]) + a * p[1];
                    col.push(200.0 + x + step[0] * k as f64 + noise * rng.next());
                    col.push(150.0 + y + step[1] * k as f64 + noise * rng.next());
                }
                col
            })
            .collect()
    }

    /// The state and scratch of an initialisation over `cols` (sorted by distance to the
    /// gaze at (200, 150)), hypothesis 0's inliers set; the cols' last-frame distances.
    fn setup(mut cols: Vec<(Vec<f64>, bool)>) -> (TrackerState, InitScratch, Vec<bool>) {
        let g = [200.0, 150.0];
        let last = |c: &Vec<f64>| (c[2 * F - 2] - g[0]).powi(2) + (c[2 * F - 1] - g[1]).powi(2);
        cols.sort_by(|a, b| last(&a.0).total_cmp(&last(&b.0)));
        let mut st = TrackerState::new(Config::default());
        st.gaze = Some(g);
        let mut sc = InitScratch::default();
        let p = cols.len();
        sc.eligible.extend(0..p);
        sc.w.resize(2 * F * p, 0.0);
        for (col, (c, _)) in cols.iter().enumerate() {
            for (row, v) in c.iter().enumerate() {
                sc.w[row * p + col] = *v;
            }
        }
        let fac = factor::factorize(&sc.w, 2 * F, p, st.cfg.degenerate_ratio).unwrap();
        own_fit_inliers(&fac, &sc.w, p, st.cfg.max_affine_residual, &mut sc.inlier);
        let truth = cols.iter().map(|(_, obj)| *obj).collect();
        (st, sc, truth)
    }

    /// 14 object corners within 25 px of the gaze (depth ±60 px: a clearly rank-3 object; a
    /// nearly planar one, depth ±20 px, leaves its rank-3 model a spare direction in which
    /// two distractor corners that move together also fit, and they join the set), 30 of a
    /// second object in a ring 35–90 px
    /// out that turns the other way and moves (−4, 3) px a frame (a drift in y that no
    /// depth on the object explains; one in x alone would be a depth): hypothesis 0
    /// (the factorisation of all 44, the rule before the consensus search) does not give
    /// the object's set; the consensus search gives it exactly (the columns the object's
    /// own factorisation explains).
    #[test]
    fn the_object_under_the_gaze_wins_over_a_more_numerous_distractor() {
        let mut rng = Lcg(7);
        let obj: Vec<[f64; 3]> = (0..14)
            .map(|_| [25.0 * rng.next(), 25.0 * rng.next(), 60.0 * rng.next()])
            .map(|p| {
                let r = (p[0] * p[0] + p[1] * p[1]).sqrt().max(1.0);
                let k = r.min(25.0) / r;
                [p[0] * k, p[1] * k, p[2]]
            })
            .collect();
        let dis: Vec<[f64; 3]> = (0..30)
            .map(|j| {
                let a = j as f64 * 0.7;
                let r = 35.0 + 55.0 * (0.5 + 0.5 * rng.next());
                [r * a.cos(), r * a.sin(), 30.0 * rng.next()]
            })
            .collect();
        let mut cols: Vec<(Vec<f64>, bool)> = Vec::new();
        for c in trajectories(&obj, 0.05, [2.0, 1.0], 0.2, &mut rng) {
            cols.push((c, true));
        }
        for c in trajectories(&dis, -0.3, [-4.0, 3.0], 0.2, &mut rng) {
            cols.push((c, false));
        }
        let (st, mut sc, truth) = setup(cols);
        // the set to find: every column the object's own motion (the factorisation of its
        // 14 corners) explains within the tolerance; a distractor corner whose 6 frames
        // that motion also explains is not told apart by any rule over this window
        let p = truth.len();
        let obj_cols: Vec<usize> = (0..p).filter(|&c| truth[c]).collect();
        let mut w_obj = Vec::new();
        for row in 0..2 * F {
            w_obj.extend(obj_cols.iter().map(|&c| sc.w[row * p + c]));
        }
        let ratio = st.cfg.degenerate_ratio;
        let fac = factor::factorize(&w_obj, 2 * F, obj_cols.len(), ratio).unwrap();
        let wt: Vec<f64> = (0..p)
            .flat_map(|c| (0..2 * F).map(move |row| (row, c)))
            .map(|(row, c)| sc.w[row * p + c])
            .collect();
        let (mut q, mut d, mut want) = (Vec::new(), Vec::new(), Vec::new());
        let tol = st.cfg.max_affine_residual;
        motion_inliers(&fac, &wt, p, tol, &mut q, &mut d, &mut want);
        assert!(
            (0..p).all(|c| !truth[c] || want[c]),
            "the object misses its own motion"
        );
        let n_dis = (0..p).filter(|&c| want[c] && !truth[c]).count();
        assert!(
            n_dis <= 3,
            "{n_dis} of 30 distractor corners fit the object's motion"
        );
        assert_ne!(
            sc.inlier, want,
            "hypothesis 0 alone already finds the object"
        );
        consensus(&st.cfg, &mut sc, ratio);
        assert_eq!(sc.inlier, want);
    }

    /// A clean history (one object, 30 corners): the consensus search keeps hypothesis 0's
    /// set, every corner.
    #[test]
    fn a_clean_history_keeps_every_corner() {
        let mut rng = Lcg(11);
        let obj: Vec<[f64; 3]> = (0..30)
            .map(|_| [60.0 * rng.next(), 60.0 * rng.next(), 20.0 * rng.next()])
            .collect();
        let cols = trajectories(&obj, 0.05, [2.0, 1.0], 0.2, &mut rng)
            .into_iter()
            .map(|c| (c, true))
            .collect();
        let (st, mut sc, truth) = setup(cols);
        assert_eq!(sc.inlier, truth);
        consensus(&st.cfg, &mut sc, st.cfg.degenerate_ratio);
        assert_eq!(sc.inlier, truth);
    }
}
