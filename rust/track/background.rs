//! The background model of the object-selective structure: this frame's background
//! displacement, and whether a track has moved with the background over its recent frames
//! (each track keeps `bhist`, its positions relative to the background's motion). A track
//! in the object set is `admitted` (`structure.rs`); its membership is reported per frame.

use crate::track::state::{Member, Mode, TrackerState};

/// Corners outside the object set's box needed for an estimate from the surround.
pub const MIN_SURROUND: usize = 8;
/// Admitted corners needed to make the object set's box.
pub const MIN_OBJECT_BOX: usize = 4;

/// This frame's background displacement (px): `measured` when given (the image motion of
/// the surround, `EgoMotion`); else in AFFINE mode the median displacement of
/// the Kalman-matched, non-admitted corners seen in the previous frame outside the box of the admitted
/// ones' previous positions (≥ `MIN_SURROUND` of them, ≥ `MIN_OBJECT_BOX` admitted),
/// else the static world moved by the ego-motion, −u. `buf` is scratch.
pub fn displacement(
    st: &TrackerState,
    assign: &[i64],
    corners: &[[f64; 2]],
    u: [f64; 2],
    measured: Option<[f64; 2]>,
    buf: &mut Vec<[f64; 2]>,
) -> [f64; 2] {
    if let Some(b) = measured {
        return b; // measured from the image (the ego-motion estimator), in every mode
    }
    let bg = [-u[0], -u[1]];
    if st.mode != Mode::Affine {
        return bg;
    }
    let s = &st.store;
    let (mut lo, mut hi, mut n_obj) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2], 0usize);
    for (i, &j) in assign.iter().enumerate() {
        if j >= 0 && s.admitted[i] {
            for a in 0..2 {
                lo[a] = lo[a].min(s.pos[i][a]);
                hi[a] = hi[a].max(s.pos[i][a]);
            }
            n_obj += 1;
        }
    }
    if n_obj < MIN_OBJECT_BOX {
        return bg;
    }
    buf.clear();
    for (i, &j) in assign.iter().enumerate() {
        if j < 0 || s.admitted[i] || s.missed[i] != 0 {
            continue;
        }
        let p = s.pos[i];
        if p[0] < lo[0] || p[1] < lo[1] || p[0] > hi[0] || p[1] > hi[1] {
            let z = corners[j as usize];
            buf.push([z[0] - p[0], z[1] - p[1]]);
        }
    }
    if buf.len() < MIN_SURROUND {
        return bg;
    }
    [median(buf, 0), median(buf, 1)]
}

/// The median of coordinate `a` (the mean of the middle two for an even count); reorders.
fn median(v: &mut [[f64; 2]], a: usize) -> f64 {
    v.sort_by(|p, q| p[a].total_cmp(&q[a]));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2][a]
    } else {
        (v[n / 2 - 1][a] + v[n / 2][a]) / 2.0
    }
}

/// Has track i stayed within `background_px` of the background's motion over its last
/// n = min(hits, F) consecutive frames? None with fewer than `min_frames` of them.
pub fn moves_with_background(st: &TrackerState, i: usize, min_frames: usize) -> Option<bool> {
    moves_with_background_within(st, i, min_frames, usize::MAX)
}

/// [`moves_with_background`] over at most the last `max_frames` frames.
pub fn moves_with_background_within(
    st: &TrackerState,
    i: usize,
    min_frames: usize,
    max_frames: usize,
) -> Option<bool> {
    let f = st.cfg.history_frames;
    let n = (st.store.hits[i] as usize).min(f).min(max_frames);
    if n < min_frames {
        return None;
    }
    let b = &st.store.bhist[i * f..(i + 1) * f];
    let b0 = b[f - n];
    let mut worst = 0.0f64;
    for z in &b[f - n..] {
        worst = worst.max((z[0] - b0[0]).hypot(z[1] - b0[1]));
    }
    Some(worst <= st.cfg.background_px)
}

/// Track i's membership: admitted, or moving with the background over `admit_frames`.
pub fn member(st: &TrackerState, i: usize) -> Member {
    if st.store.admitted[i] {
        Member::Object
    } else if moves_with_background(st, i, st.cfg.admit_frames as usize) == Some(true) {
        Member::Background
    } else {
        Member::Unknown
    }
}

/// Every track's membership after the step.
pub fn classify(st: &mut TrackerState) {
    for i in 0..st.store.len() {
        st.store.member[i] = member(st, i);
    }
}
