//! Motion coherence (`coherence_px` > 0; 3 px by default, 0 turns it off): a match of a track without structure
//! must move like its neighbours. The structure tests every track that has structure (the
//! Kalman-only method skips the same tracks, so that it differs from the affine method
//! only by not applying the structure); a track without it (a new one, every track in
//! KALMAN mode) is tested only by its gate,
//! which after a missed frame or for a first match (`init_search_radius`) is wide enough
//! to take a neighbouring corner several px away.
//!
//! Each Kalman-matched or searched track's velocity is v = (z − p) / g, with p its last
//! observed position and g the frames since (`missed` plus one). It is compared with the
//! velocities of its `COHERENCE_NEIGHBOURS` nearest matched tracks within
//! `COHERENCE_RADIUS` px of p (by last position; ties: lower id). A track without
//! structure whose |v − v_n| · g exceeds `coherence_px` for all but fewer than
//! `COHERENCE_AGREE` of them loses its match: it is `predicted` this frame and its corner
//! is free. With fewer than `COHERENCE_AGREE` neighbours nothing is decided. A corner that
//! moves with at least two neighbours (a small object's corners move together) is kept.

use crate::track::scratch::Scratch;
use crate::track::state::TrackerState;

/// Neighbours a match is compared with.
pub const COHERENCE_NEIGHBOURS: usize = 8;
/// Only matched tracks within this distance (px, last positions) are neighbours.
pub const COHERENCE_RADIUS: f64 = 40.0;
/// A match is kept when at least this many of its neighbours move like it.
pub const COHERENCE_AGREE: usize = 2;

/// Unmatch the incoherent matches (see the module docs); returns how many of them were
/// searched corners (index ≥ `sc.n_real`), which no longer count as searched.
pub fn run(st: &TrackerState, sc: &mut Scratch, corners: &[[f64; 2]]) -> usize {
    let tau = st.cfg.coherence_px;
    if tau <= 0.0 {
        return 0;
    }
    let s = &st.store;
    let c = &mut sc.coherence;
    c.idx.clear();
    c.xs.clear();
    c.ys.clear();
    c.vel.clear();
    c.gap.clear();
    for i in 0..s.len() {
        let j = sc.assign.track[i];
        if j < 0 {
            continue;
        }
        let p = s.pos[i];
        let z = corners[j as usize];
        let g = f64::from(s.missed[i]) + 1.0;
        c.idx.push(i);
        c.xs.push(p[0]);
        c.ys.push(p[1]);
        c.gap.push(g);
        c.vel.push([(z[0] - p[0]) / g, (z[1] - p[1]) / g]);
    }
    if c.idx.len() <= COHERENCE_AGREE {
        return 0;
    }
    c.grid.rebuild(&c.xs, &c.ys, COHERENCE_RADIUS);
    c.drop.clear();
    for a in 0..c.idx.len() {
        if s.s_known[c.idx[a]] {
            continue; // the structure tests it (method affine; method kalman alike)
        }
        let (x, y) = (c.xs[a], c.ys[a]);
        let (xs, ys) = (&c.xs, &c.ys);
        c.grid.nearest_within(
            xs,
            ys,
            x,
            y,
            COHERENCE_RADIUS,
            Some(a),
            COHERENCE_NEIGHBOURS,
            &mut c.near,
        );
        if c.near.len() < COHERENCE_AGREE {
            continue;
        }
        let (va, ga) = (c.vel[a], c.gap[a]);
        let agree = c
            .near
            .iter()
            .filter(|&&(_, b)| {
                let vb = c.vel[b];
                (va[0] - vb[0]).hypot(va[1] - vb[1]) * ga <= tau
            })
            .count();
        if agree < COHERENCE_AGREE {
            c.drop.push(c.idx[a]);
        }
    }
    let a = &mut sc.assign;
    let mut searched = 0;
    for &i in &c.drop {
        searched += usize::from(a.release(i) >= sc.n_real);
    }
    searched
}
