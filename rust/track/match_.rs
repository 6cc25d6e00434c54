//! SPEC step 2, Kalman matching (Reid–Murray): every corner inside a track's gate
//! (S = H P Hᵀ + R; a track without a filter: within `init_search_radius`) is correlated
//! with the track's template; pairs above `min_correlation` are assigned one-to-one by
//! score: the correlation minus `match_distance_weight` times the normalised distance
//! from the prediction, so that among near-equal correlations (a repeated texture, the
//! diagonal neighbours of a checker's X-junction) the corner nearer the prediction wins.
//!
//! When the object set's tracks fail to match as a whole (fewer than `STILL_FRACTION` of
//! the admitted tracks seen in the previous frame took a corner), the failure is the motion
//! model's, not the corners': the object stopped or reversed (a constant-velocity
//! prediction then misses every corner by up to twice a frame's motion). Those unmatched
//! tracks are matched again, among the corners still free, with the same gate centred on
//! their last position moved by the ego-motion (the prediction less one frame's velocity).
//! Method affine only (the Kalman-only method does not act on the object set).

use nalgebra::Vector2;

use crate::core::assign::{self, Pair};
use crate::core::patch;
use crate::track::gate::Gate;
use crate::track::scratch::{Detections, Scratch};
use crate::track::state::TrackerState;

/// Below this fraction of the object set's tracks seen in the previous frame matched, the
/// unmatched ones are matched again at their last position (module doc).
pub const STILL_FRACTION: f64 = 0.5;

/// One track's search for candidate corners.
pub struct Search<'a> {
    pub track: usize,
    /// The track's template patch.
    pub tmpl: &'a [f64],
    /// The predicted position and the search radius (px).
    pub centre: [f64; 2],
    pub rad: f64,
    /// The prediction's gate and its χ² bound, if any.
    pub gate: Option<(&'a Gate, f64)>,
}

/// Push `(track, j)` for every corner `j` near the search centre (within `rad` and, with a
/// gate, inside it) whose patch correlates with the template at least `min_correlation`,
/// scored ncc − `distance_weight` · q with q = d²/χ² (gate) or |d|²/rad² (no gate).
/// Corners owned by another track (`owner[j] >= 0`, when `owner` is given) are skipped.
/// Kalman matching and forced matching both search through here.
pub fn candidates(
    det: &Detections,
    corners: &[[f64; 2]],
    owner: Option<&[i64]>,
    q: &Search,
    min_correlation: f64,
    distance_weight: f64,
    pairs: &mut Vec<Pair>,
) {
    let side2 = q.tmpl.len();
    let (c, rad) = (q.centre, q.rad);
    det.grid
        .for_each_in_box(c[0] - rad, c[1] - rad, c[0] + rad, c[1] + rad, |j| {
            if owner.is_some_and(|o| o[j] >= 0) {
                return;
            }
            let d = Vector2::new(corners[j][0] - c[0], corners[j][1] - c[1]);
            let e2 = d.dot(&d);
            if e2 > rad * rad || !det.valid[j] {
                return;
            }
            let near = match q.gate {
                Some((g, chi2)) => {
                    let m2 = g.distance2(&d);
                    if m2 > chi2 {
                        return;
                    }
                    m2 / chi2
                }
                None => e2 / (rad * rad),
            };
            let sc = patch::ncc(q.tmpl, &det.patch[j * side2..(j + 1) * side2]);
            if sc >= min_correlation {
                pairs.push(Pair {
                    score: sc - distance_weight * near,
                    track: q.track as u32,
                    det: j as u32,
                });
            }
        });
}

/// Kalman-match every track; fills `sc.assign` (track → corner, corner → track).
pub fn run(st: &TrackerState, sc: &mut Scratch, corners: &[[f64; 2]]) {
    let cfg = &st.cfg;
    let s = &st.store;
    let r = cfg.measurement_sigma * cfg.measurement_sigma;
    let side2 = cfg.patch_size * cfg.patch_size;
    let n = s.len();
    sc.match_pairs.clear();
    if !corners.is_empty() {
        for i in 0..n {
            let filtered = s.has_filter[i];
            let (rad, gate) = if filtered {
                match Gate::innovation(&s.p[i], r) {
                    Some(g) => (cfg.max_search_radius, Some(g)),
                    None => continue,
                }
            } else {
                (cfg.init_search_radius, None)
            };
            let q = Search {
                track: i,
                tmpl: &s.tmpl[i * side2..(i + 1) * side2],
                centre: sc.pred[i],
                rad,
                gate: gate.as_ref().map(|g| (g, cfg.gate_chi2)),
            };
            candidates(
                &sc.det,
                corners,
                None,
                &q,
                cfg.min_correlation,
                cfg.match_distance_weight,
                &mut sc.match_pairs,
            );
        }
    }
    sc.assign.reset(n, corners.len());
    let a = &mut sc.assign;
    assign::one_to_one(&mut sc.match_pairs, &mut a.track, &mut a.owner);
    rematch_still(st, sc, corners);
}

/// The object set's tracks that were seen in the previous frame: admitted, filtered, not
/// missed.
fn object_seen(s: &crate::track::store::Store, i: usize) -> bool {
    s.admitted[i] && s.has_filter[i] && s.missed[i] == 0
}

/// The second matching of the object set's unmatched tracks at their last position when
/// fewer than `STILL_FRACTION` of them matched (module doc); ≥ `min_basis_corners` of them
/// seen, else nothing. Only when the structure is applied (method affine): the Kalman-only
/// method's object set is not acted on.
fn rematch_still(st: &TrackerState, sc: &mut Scratch, corners: &[[f64; 2]]) {
    let cfg = &st.cfg;
    let s = &st.store;
    let n = s.len();
    let (mut seen, mut hit) = (0usize, 0usize);
    for i in (0..n).filter(|&i| object_seen(s, i)) {
        seen += 1;
        hit += usize::from(sc.assign.track[i] >= 0);
    }
    if !cfg.apply_structure
        || corners.is_empty()
        || seen < cfg.min_basis_corners
        || hit as f64 >= STILL_FRACTION * seen as f64
    {
        return;
    }
    let r = cfg.measurement_sigma * cfg.measurement_sigma;
    let side2 = cfg.patch_size * cfg.patch_size;
    sc.match_pairs.clear();
    for i in (0..n).filter(|&i| object_seen(s, i) && sc.assign.track[i] < 0) {
        let Some(g) = Gate::innovation(&s.p[i], r) else {
            continue;
        };
        let x = &s.x[i];
        let q = Search {
            track: i,
            tmpl: &s.tmpl[i * side2..(i + 1) * side2],
            centre: [x[0] - x[2], x[1] - x[3]],
            rad: cfg.max_search_radius,
            gate: Some((&g, cfg.gate_chi2)),
        };
        candidates(
            &sc.det,
            corners,
            Some(&sc.assign.owner[..]),
            &q,
            cfg.min_correlation,
            cfg.match_distance_weight,
            &mut sc.match_pairs,
        );
    }
    let a = &mut sc.assign;
    assign::one_to_one(&mut sc.match_pairs, &mut a.track, &mut a.owner);
}
