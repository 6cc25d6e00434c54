//! SPEC step 2, Kalman matching (Reid–Murray): every corner inside a track's gate
//! (S = H P Hᵀ + R; a track without a filter: within `init_search_radius`) is correlated
//! with the track's template; pairs above `min_correlation` are assigned one-to-one by
//! score.

use nalgebra::Vector2;

use crate::core::assign::{self, Pair};
use crate::core::patch;
use crate::track::gate::Gate;
use crate::track::scratch::{Detections, Scratch};
use crate::track::state::TrackerState;

/// Push `(track, j)` for every corner `j` near `centre` (within `rad` and, with a gate,
/// inside it) whose patch correlates with `tmpl` at least `min_correlation`. Corners
/// owned by another track (`owner[j] >= 0`, when `owner` is given) are skipped.
#[allow(clippy::too_many_arguments)]
pub fn candidates(
    det: &Detections,
    corners: &[[f64; 2]],
    owner: Option<&[i64]>,
    track: usize,
    tmpl: &[f64],
    centre: [f64; 2],
    rad: f64,
    gate: Option<(&Gate, f64)>,
    min_correlation: f64,
    pairs: &mut Vec<Pair>,
) {
    let side2 = tmpl.len();
    let (x0, y0, x1, y1) = (
        centre[0] - rad,
        centre[1] - rad,
        centre[0] + rad,
        centre[1] + rad,
    );
    det.grid.for_each_in_box(x0, y0, x1, y1, |j| {
        if owner.is_some_and(|o| o[j] >= 0) {
            return;
        }
        let d = Vector2::new(corners[j][0] - centre[0], corners[j][1] - centre[1]);
        if d.dot(&d) > rad * rad || !det.valid[j] {
            return;
        }
        if let Some((g, chi2)) = gate {
            if g.excludes(&d, chi2) {
                return;
            }
        }
        let sc = patch::ncc(tmpl, &det.patch[j * side2..(j + 1) * side2]);
        if sc >= min_correlation {
            pairs.push(Pair {
                score: sc,
                track: track as u32,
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
            let tmpl = &s.tmpl[i * side2..(i + 1) * side2];
            let gate = gate.as_ref().map(|g| (g, cfg.gate_chi2));
            let (pred, pairs) = (sc.pred[i], &mut sc.match_pairs);
            candidates(
                &sc.det,
                corners,
                None,
                i,
                tmpl,
                pred,
                rad,
                gate,
                cfg.min_correlation,
                pairs,
            );
        }
    }
    sc.assign.reset(n, corners.len());
    let a = &mut sc.assign;
    assign::one_to_one(&mut sc.match_pairs, &mut a.track, &mut a.owner);
}
