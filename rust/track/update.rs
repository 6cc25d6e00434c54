//! SPEC steps 2 and 10, the track book-keeping: update every observed track (Kalman update
//! or filter initialisation, template, counters, history), start a track from every corner
//! no track took, and drop tracks unobserved for too long.

use crate::core::{kalman, patch};
use crate::error::TrackError;
use crate::track::scratch::Scratch;
use crate::track::search::near;
use crate::track::state::{TrackState, TrackerState};

/// Mark rejected tracks, update matched and forced ones, count misses.
pub fn observe(
    st: &mut TrackerState,
    sc: &Scratch,
    corners: &[[f64; 2]],
    u: [f64; 2],
) -> Result<(), TrackError> {
    let n = st.store.len();
    // a rejected track may still be forced elsewhere
    for i in 0..n {
        let j = sc.affine.rejected[i];
        if j >= 0 {
            st.store.state[i] = TrackState::Rejected;
            st.store.out[i] = corners[j as usize];
        }
    }
    for i in 0..n {
        let (j, state) = if sc.assign.track[i] >= 0 {
            (sc.assign.track[i], TrackState::Matched)
        } else if sc.forced.to[i] >= 0 {
            (sc.forced.to[i], TrackState::Forced)
        } else {
            continue;
        };
        observe_one(st, sc, i, j as usize, corners[j as usize], u)?;
        st.store.state[i] = state;
    }
    for i in 0..n {
        let s = st.store.state[i];
        if s == TrackState::Predicted || s == TrackState::Rejected {
            st.store.missed[i] += 1;
            st.store.hits[i] = 0;
        }
    }
    Ok(())
}

/// The corner budget, on the frame's matches (detections and searched corners, before the
/// refinement and the structure): when more tracks took a corner than `max_tracks`, the
/// ones beyond it end here — their corners are released (no birth takes one: the budget is
/// full) and the tracks are dropped at the frame's end (`drop_stale`, not reported) —, and
/// forced matches are made only while the budget has room (`cap_forced`). So no frame
/// reports more than `max_tracks` observed tracks, as a budget-filling KLT never tracks
/// more than its budget of points. (Without it, tracks unseen for a frame, whose places
/// births took, came back over the budget: cmu_hotel under the textured bar up to 370
/// observed tracks a frame at a budget of 300.) The first to end (`budget_class`): tracks
/// outside the object set that come back after a miss, then the rest outside it, then the
/// object set's that come back, then the object set's seen in the previous frame; the
/// youngest first within each. (Ending the youngest first whatever they were cost the
/// shaking-camera scene of tests/test_object_selective.py 50 correct matches a frame:
/// the tracks that come back there after frames unseen took the places of young tracks
/// followed through the shake.) Returns how many searched matches (corner index ≥
/// `n_real`) ended.
pub fn evict(st: &TrackerState, sc: &mut Scratch, n_real: usize) -> usize {
    let n = st.store.len();
    sc.evicted.clear();
    sc.evicted.resize(n, false);
    let taken = (0..n).filter(|&i| sc.assign.track[i] >= 0).count();
    let mut excess = taken.saturating_sub(st.cfg.max_tracks);
    let mut searched = 0;
    for class in 0..4u8 {
        // the store is in creation order: the youngest last
        for i in (0..n).rev() {
            if excess == 0 {
                return searched;
            }
            if sc.assign.track[i] < 0 || budget_class(st, i) != class {
                continue;
            }
            searched += usize::from(sc.assign.release(i) >= n_real);
            sc.evicted[i] = true;
            excess -= 1;
        }
    }
    searched
}

/// The order in which the corner budget ends tracks (`evict`): 2 × in the object set +
/// seen in the previous frame; the lowest first.
pub fn budget_class(st: &TrackerState, i: usize) -> u8 {
    2 * u8::from(st.store.admitted[i]) + u8::from(st.store.missed[i] == 0)
}

/// Forced matches only while the budget has room (`evict`): when the tracks holding a
/// corner after the forced matches outnumber `max_tracks`, the youngest forced matches
/// beyond it are not made (the track stays `predicted`, or `rejected` when the structure
/// refused its match). `forced`: how many `forced::run` made. Returns how many were undone.
pub fn cap_forced(st: &TrackerState, sc: &mut Scratch, forced: usize) -> usize {
    let n = st.store.len();
    let held = (0..n).filter(|&i| sc.assign.track[i] >= 0).count();
    let mut excess = (held + forced)
        .saturating_sub(st.cfg.max_tracks)
        .min(forced);
    let undone = excess;
    for i in (0..n).rev() {
        if excess == 0 {
            break;
        }
        let j = sc.forced.to[i];
        if j < 0 {
            continue;
        }
        sc.assign.owner[j as usize] = -1;
        sc.forced.to[i] = -1;
        excess -= 1;
    }
    undone
}

/// Track i observed at z (corner j): Kalman update (or initialise the filter from two
/// observations), template, counters, history.
fn observe_one(
    st: &mut TrackerState,
    sc: &Scratch,
    i: usize,
    j: usize,
    z: [f64; 2],
    u: [f64; 2],
) -> Result<(), TrackError> {
    let r = st.cfg.measurement_sigma * st.cfg.measurement_sigma;
    let side2 = st.cfg.patch_size * st.cfg.patch_size;
    let f = st.cfg.history_frames;
    let s = &mut st.store;
    if s.has_filter[i] {
        kalman::update(&mut s.x[i], &mut s.p[i], z, r)?;
    } else {
        let (x, p) = kalman::init_from_two(s.pos[i], z, sc.ego_of(i, u), r);
        s.x[i] = x;
        s.p[i] = p;
        s.has_filter[i] = true;
    }
    // position relative to the background: the run's own displacement minus the
    // background's (only differences within a run of consecutive frames are used)
    let bh = &mut s.bhist[i * f..(i + 1) * f];
    let last = bh[f - 1];
    let bg = sc.background_of(i);
    bh.copy_within(1.., 0);
    bh[f - 1] = [
        last[0] + ((z[0] - s.pos[i][0]) - bg[0]),
        last[1] + ((z[1] - s.pos[i][1]) - bg[1]),
    ];
    s.pos[i] = z;
    s.bsum[i] = [0.0; 2];
    if j < sc.n_real {
        // a detection refreshes the template
        let new = &sc.det.patch[j * side2..(j + 1) * side2];
        s.ncc[i] = patch::ncc(&s.tmpl[i * side2..(i + 1) * side2], new);
        s.tmpl[i * side2..(i + 1) * side2].copy_from_slice(new);
    } else {
        // a searched corner keeps it (no drift), unless its appearance has changed and
        // the new patch is still the birth's corner (`search::REFRESH_MARGIN`,
        // `REFRESH_BIRTH`)
        s.ncc[i] = sc.search_best[i];
        let k = j - sc.n_real;
        if sc.search_refresh[k] {
            s.tmpl[i * side2..(i + 1) * side2]
                .copy_from_slice(&sc.search_tmpl[k * side2..(k + 1) * side2]);
        }
    }
    s.hits[i] += 1;
    s.seen[i] += 1;
    s.missed[i] = 0;
    let hist = &mut s.hist[i * f..(i + 1) * f];
    hist.copy_within(1.., 0);
    hist[f - 1] = z;
    s.out[i] = z;
    Ok(())
}

/// A new track from every corner no track took and no searched corner lies on, while
/// fewer than `max_tracks` tracks are observed this frame (matched, forced or new);
/// returns how many.
pub fn spawn(st: &mut TrackerState, sc: &Scratch, corners: &[[f64; 2]]) -> usize {
    let dims = st.dims();
    let mut n_new = 0;
    // only the frame's own corners: a searched corner the structure rejected starts nothing;
    // and at most max_tracks tracks observed this frame (the corner budget: matched,
    // forced and new), strongest corners first
    let mut observed = st
        .store
        .state
        .iter()
        .filter(|&&c| c == TrackState::Matched || c == TrackState::Forced)
        .count();
    for (j, &z) in corners.iter().enumerate().take(sc.n_real) {
        if sc.assign.owner[j] >= 0 {
            continue;
        }
        if observed >= st.cfg.max_tracks {
            break;
        }
        if at_searched(st, sc, corners, z) {
            continue;
        }
        observed += 1;
        // every other column starts at zero / false (`Cell::zero`)
        let s = &mut st.store;
        let i = s.grow(dims);
        s.id[i] = st.next_id;
        st.next_id += 1;
        s.pos[i] = z;
        s.tmpl[i * dims.patch..(i + 1) * dims.patch]
            .copy_from_slice(&sc.det.patch[j * dims.patch..(j + 1) * dims.patch]);
        s.tmpl0[i * dims.patch..(i + 1) * dims.patch]
            .copy_from_slice(&sc.det.patch[j * dims.patch..(j + 1) * dims.patch]);
        s.hits[i] = 1;
        s.seen[i] = 1;
        s.hist[(i + 1) * dims.history - 1] = z;
        s.state[i] = TrackState::New;
        s.out[i] = z;
        s.ncc[i] = 1.0; // its own template
        n_new += 1;
    }
    n_new
}

/// Whether corner z lies within `DUPLICATE_PX` (`search::near`) of a searched corner a
/// track was observed at this frame (a track found there already: a new track would be its
/// duplicate, the two then taking the corner in turns).
fn at_searched(st: &TrackerState, sc: &Scratch, corners: &[[f64; 2]], z: [f64; 2]) -> bool {
    corners[sc.n_real..].iter().enumerate().any(|(k, c)| {
        let j = sc.n_real + k;
        let i = sc.assign.owner[j];
        near(*c, z)
            && i >= 0
            && sc.assign.track[i as usize] == j as i64
            && st.store.state[i as usize] == TrackState::Matched
    })
}

/// The surround's searched matches the affine stage deferred (`sc.affine.deferred`): each
/// is observed after all, while the frame's observed tracks (matched, forced, new) are
/// fewer than `max_tracks`, so that it never takes a birth's place in the corner budget;
/// one the budget has no room for is `predicted` (it took no corner; observe() counted the
/// miss), not `rejected` — the structure did not refuse it. Returns how many deferred
/// matches were not rejections after all (they were counted as rejected).
pub fn keep_deferred(
    st: &mut TrackerState,
    sc: &Scratch,
    corners: &[[f64; 2]],
    u: [f64; 2],
) -> Result<usize, TrackError> {
    if sc.affine.deferred.is_empty() {
        return Ok(0);
    }
    let mut observed = st
        .store
        .state
        .iter()
        .filter(|&&c| {
            matches!(
                c,
                TrackState::Matched | TrackState::Forced | TrackState::New
            )
        })
        .count();
    let mut n = 0;
    for &(i, j, hits) in &sc.affine.deferred {
        if st.store.state[i] != TrackState::Rejected {
            continue; // forced elsewhere
        }
        n += 1;
        if observed >= st.cfg.max_tracks {
            st.store.state[i] = TrackState::Predicted;
            st.store.out[i] = sc.pred[i];
            continue;
        }
        st.store.hits[i] = hits; // observe() counted the rejection as a miss
        observe_one(st, sc, i, j, corners[j], u)?;
        st.store.state[i] = TrackState::Matched;
        observed += 1;
    }
    Ok(n)
}

/// Drop tracks that have gone unobserved too long (a track without a filter at once) and
/// those the corner budget ended this frame (`evicted`, `evict`), compacting the store in
/// place so ids stay in creation order.
pub fn drop_stale(st: &mut TrackerState, keep: &mut Vec<bool>, evicted: &[bool]) {
    let cfg = &st.cfg;
    let s = &mut st.store;
    let n = s.len();
    keep.clear();
    for i in 0..n {
        let limit = if s.s_known[i] {
            cfg.max_missed_structured
        } else {
            cfg.max_missed
        };
        let drop = (!s.has_filter[i] && s.missed[i] >= 1)
            || s.missed[i] > limit
            || evicted.get(i).copied().unwrap_or(false);
        keep.push(!drop);
    }
    let dims = st.dims();
    let s = &mut st.store;
    let mut w = 0usize;
    for (rd, &kept) in keep.iter().enumerate() {
        if !kept {
            continue;
        }
        if w != rd {
            s.move_row(rd, w, dims);
        }
        w += 1;
    }
    s.truncate(w, dims);
}
