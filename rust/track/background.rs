//! The background model of the object-selective structure: this frame's background
//! displacement, and whether a track has moved with the background over its recent frames
//! (each track keeps `bhist`, its positions relative to the background's motion). A track
//! in the object set is `admitted` (`structure.rs`); its membership is reported per frame.

use crate::track::scratch::Scratch;
use crate::track::state::{Member, Mode, TrackerState};

/// Corners outside the object set's box needed for an estimate from the surround.
pub const MIN_SURROUND: usize = 8;
/// Admitted corners needed to make the object set's box.
pub const MIN_OBJECT_BOX: usize = 4;

/// This frame's background displacement (px): `measured` when given (the image motion of
/// the surround, `EgoMotion`); else in AFFINE mode the median displacement of the
/// Kalman-matched, non-admitted corners seen in the previous frame outside the box of the
/// object's core `core` — the previous positions of the basis set (`affine::select`: the
/// `basis_corners` Kalman-matched admitted ones with the longest structure history), not
/// of every admitted one, so that corners wrongly admitted at the object's edge do not
/// swallow the surround — (≥ `MIN_SURROUND` of them, ≥ `MIN_OBJECT_BOX` in the core),
/// else the static world moved by the ego-motion, −u. `buf` is scratch.
pub fn displacement(
    st: &TrackerState,
    assign: &[i64],
    corners: &[[f64; 2]],
    u: [f64; 2],
    measured: Option<[f64; 2]>,
    buf: &mut Vec<[f64; 2]>,
    core: &[usize],
) -> [f64; 2] {
    if let Some(b) = measured {
        return b; // measured from the image (the ego-motion estimator), in every mode
    }
    let bg = [-u[0], -u[1]];
    if st.mode != Mode::Affine {
        return bg;
    }
    let s = &st.store;
    if core.len() < MIN_OBJECT_BOX {
        return bg;
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for &i in core.iter() {
        for a in 0..2 {
            lo[a] = lo[a].min(s.pos[i][a]);
            hi[a] = hi[a].max(s.pos[i][a]);
        }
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

/// Add this frame's background displacement at each track (`Scratch::background_of`) to
/// its `bsum` (the background's motion since the track was last seen; `update` zeroes it
/// when the track is observed).
pub fn accumulate(st: &mut TrackerState, sc: &Scratch) {
    for (i, v) in st.store.bsum.iter_mut().enumerate() {
        let b = sc.background_of(i);
        v[0] += b[0];
        v[1] += b[1];
    }
}

/// The median of coordinate `a` (the mean of the middle two for an even count); reorders.
pub fn median(v: &mut [[f64; 2]], a: usize) -> f64 {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::track::affine;
    use crate::track::scratch::AffineScratch;

    /// The surround is bounded by the object's core (the basis set), not by every admitted
    /// corner: ten
    /// long-structured corners in a 20 px box, six just-admitted ones far out at the edges
    /// (wrongly admitted background, say), ten non-admitted corners between them. The box
    /// of every admitted corner would contain the ten (no surround: the static fallback
    /// 0); the core's box leaves them outside, and their median displacement is measured.
    #[test]
    fn the_surround_is_outside_the_core_not_outside_every_admitted_corner() {
        let cfg = Config {
            basis_corners: 10,
            ..Config::default()
        };
        let mut st = TrackerState::new(cfg);
        st.mode = Mode::Affine;
        let dims = st.dims();
        let mut corners = Vec::new();
        let mut add =
            |st: &mut TrackerState, pos: [f64; 2], d: [f64; 2], s_count: u32, admitted: bool| {
                let i = st.store.grow(dims);
                st.store.id[i] = i as i64;
                st.store.pos[i] = pos;
                st.store.s_count[i] = s_count;
                st.store.admitted[i] = admitted;
                st.store.s_known[i] = true;
                corners.push([pos[0] + d[0], pos[1] + d[1]]);
            };
        for k in 0..10 {
            let pos = [100.0 + 2.0 * k as f64, 100.0 + 2.0 * (k % 5) as f64];
            add(&mut st, pos, [1.0, 0.0], 50, true);
        }
        for pos in [
            [50.0, 50.0],
            [200.0, 50.0],
            [50.0, 200.0],
            [200.0, 200.0],
            [125.0, 40.0],
            [125.0, 210.0],
        ] {
            add(&mut st, pos, [-2.0, 1.0], 5, true);
        }
        for k in 0..10 {
            add(
                &mut st,
                [60.0 + 13.0 * k as f64, 160.0],
                [-2.0, 1.0],
                5,
                false,
            );
        }
        let assign: Vec<i64> = (0..corners.len() as i64).collect();
        let mut buf = Vec::new();
        let mut a = AffineScratch::default();
        affine::select(&st, &mut a, &assign, &[]);
        let d = displacement(&st, &assign, &corners, [0.0; 2], None, &mut buf, &a.basis);
        assert_eq!(d, [-2.0, 1.0]);
        // with the core as large as the object set, the surround is swallowed: fallback −u
        st.cfg.basis_corners = 50;
        affine::select(&st, &mut a, &assign, &[]);
        let d = displacement(&st, &assign, &corners, [0.5, 0.0], None, &mut buf, &a.basis);
        assert_eq!(d, [-0.5, 0.0]);
    }
}
