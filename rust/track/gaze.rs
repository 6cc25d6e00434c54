//! SPEC steps 3 and 9, the gaze: in AFFINE mode the basis' translation, the image of the
//! affine origin; in KALMAN mode the affine method's fixation point moves with the corners
//! around it (`follow`), the Kalman method's is the centre of mass of its matches.

use crate::core::lstsq::BasisFit;
use crate::track::state::{Mode, TrackerState};

/// Start of a frame: the previous gaze, or for a stream's first frame the mean of the
/// corners (the frame centre without corners), which also becomes the centre of mass.
pub fn previous(st: &mut TrackerState, dim: (usize, usize), corners: &[[f64; 2]]) -> [f64; 2] {
    if let Some(g) = st.gaze {
        return g;
    }
    let (h, w) = dim;
    let g = if corners.is_empty() {
        [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0]
    } else {
        let mut s = [0.0; 2];
        for z in corners {
            s[0] += z[0];
            s[1] += z[1];
        }
        [s[0] / corners.len() as f64, s[1] / corners.len() as f64]
    };
    st.com = g;
    g
}

/// The centre of mass of the Kalman-matched corners (unchanged when none matched).
pub fn centre_of_mass(st: &mut TrackerState, assign: &[i64], corners: &[[f64; 2]]) {
    let mut n = 0usize;
    let mut sum = [0.0f64; 2];
    for &j in assign {
        if j >= 0 {
            let z = corners[j as usize];
            sum[0] += z[0];
            sum[1] += z[1];
            n += 1;
        }
    }
    if n > 0 {
        st.com = [sum[0] / n as f64, sum[1] / n as f64];
    }
}

/// The previous gaze `g` moved with the Kalman-matched corners around it that were seen in
/// the previous frame:
/// g + Σ w d / Σ w, d = a corner's displacement, w = exp(−|pos − g|² / (2 gaze_sigma²)) on
/// its previous position; `g` when the weights vanish.
pub fn follow(st: &TrackerState, assign: &[i64], corners: &[[f64; 2]], g: [f64; 2]) -> [f64; 2] {
    let s = &st.store;
    let sig2 = st.cfg.gaze_sigma * st.cfg.gaze_sigma;
    let mut wsum = 0.0;
    let mut acc = [0.0f64; 2];
    for (i, &j) in assign.iter().enumerate() {
        if j < 0 || s.missed[i] != 0 {
            continue;
        }
        let p = s.pos[i];
        let dp = [p[0] - g[0], p[1] - g[1]];
        let w = (-(dp[0] * dp[0] + dp[1] * dp[1]) / (2.0 * sig2)).exp();
        let z = corners[j as usize];
        wsum += w;
        acc = [acc[0] + w * (z[0] - p[0]), acc[1] + w * (z[1] - p[1])];
    }
    if wsum.is_nan() || wsum <= 1e-300 {
        return g;
    }
    [g[0] + acc[0] / wsum, g[1] + acc[1] / wsum]
}

/// This frame's gaze: the translation of the fit when the structure is applied; else, for
/// the affine method, `follow` (the KALMAN-mode fixation point); for the Kalman method the
/// centre of mass.
pub fn fixate(st: &mut TrackerState, fit: Option<&BasisFit>, follow: [f64; 2]) -> [f64; 2] {
    let gaze = match fit {
        // the translation of the fit, re-anchored by the structure stage (st.h)
        Some(_) if st.mode == Mode::Affine && st.cfg.apply_structure => [st.h[0][3], st.h[1][3]],
        _ if st.cfg.apply_structure => follow,
        _ => st.com,
    };
    st.gaze = Some(gaze);
    gaze
}
