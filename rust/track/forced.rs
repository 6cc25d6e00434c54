//! SPEC step 8, forced matches: every track with known structure that is not matched now
//! (missed now or for several frames) is correlated with the free corners near its
//! structure-predicted position, inside the prediction covariance's gate and
//! `max_force_radius`; pairs are assigned one-to-one among the free corners.

use crate::core::assign;
use crate::core::lstsq::{self, BasisFit};
use crate::track::affine::vec3;
use crate::track::gate::Gate;
use crate::track::match_::{candidates, Search};
use crate::track::scratch::Scratch;
use crate::track::state::TrackerState;

/// Forced matches under `fit` (none without one); `sc.forced.to[i]` = corner forced onto
/// track i, or −1. Returns how many.
pub fn run(
    st: &TrackerState,
    sc: &mut Scratch,
    fit: Option<&BasisFit>,
    corners: &[[f64; 2]],
) -> usize {
    let n = st.store.len();
    sc.forced.to.clear();
    sc.forced.to.resize(n, -1);
    let Some(fit) = fit.filter(|_| st.cfg.apply_structure) else {
        return 0;
    };
    let cfg = &st.cfg;
    let s = &st.store;
    let r = cfg.measurement_sigma * cfg.measurement_sigma;
    let side2 = cfg.patch_size * cfg.patch_size;
    sc.forced.pairs.clear();
    if sc.assign.owner.iter().any(|&o| o < 0) {
        for i in 0..n {
            // a track the corner budget ended this frame (`update::evict`) is forced nowhere
            let evicted = sc.evicted.get(i).copied().unwrap_or(false);
            if sc.assign.track[i] >= 0 || !s.admitted[i] || evicted {
                continue;
            }
            let si = vec3(&s.s[i]);
            let p = lstsq::predict(&fit.h, si);
            let c = lstsq::prediction_cov(fit, si, &s.s_cov[i], r, st.rank);
            let Some(g) = Gate::new(&c) else {
                continue;
            };
            let q = Search {
                track: i,
                tmpl: &s.tmpl[i * side2..(i + 1) * side2],
                centre: p,
                rad: cfg.max_force_radius,
                gate: Some((&g, cfg.structure_gate_chi2)),
            };
            let owner = Some(&sc.assign.owner[..]);
            candidates(
                &sc.det,
                corners,
                owner,
                &q,
                cfg.min_correlation,
                cfg.match_distance_weight,
                &mut sc.forced.pairs,
            );
        }
    }
    // assign among free corners only; owners of matched corners are kept
    assign::one_to_one(
        &mut sc.forced.pairs,
        &mut sc.forced.to,
        &mut sc.assign.owner,
    )
}
