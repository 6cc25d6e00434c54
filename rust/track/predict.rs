//! SPEC step 2, predict: x' = F x − u, P' = F P Fᵀ + Q; a track without a filter is
//! predicted by ego-motion alone (pos − u). Every track starts the frame `Predicted` at
//! its prediction.

use crate::core::kalman;
use crate::track::scratch::Scratch;
use crate::track::state::{TrackState, TrackerState};

/// Predict every track with its camera displacement (`Scratch::ego_of`: u, or u minus the
/// motion field at the track); `sc.pred[i]` = track i's predicted position.
pub fn run(st: &mut TrackerState, sc: &mut Scratch, u0: [f64; 2]) {
    let q = kalman::process_noise(st.cfg.process_noise);
    let s = &mut st.store;
    let mut pred = std::mem::take(&mut sc.pred);
    pred.clear();
    for i in 0..s.len() {
        let u = sc.ego_of(i, u0);
        let p = if s.has_filter[i] {
            kalman::predict(&mut s.x[i], &mut s.p[i], &q, u);
            [s.x[i][0], s.x[i][1]]
        } else {
            [s.pos[i][0] - u[0], s.pos[i][1] - u[1]]
        };
        pred.push(p);
        s.state[i] = TrackState::Predicted;
        s.out[i] = p;
    }
    sc.pred = pred;
}
