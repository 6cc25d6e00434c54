//! SPEC steps 3 and 9, the gaze: the centre of mass of the Kalman-matched corners (KALMAN
//! mode), or the basis' translation, the image of the affine origin (AFFINE mode).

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

/// This frame's gaze: the translation of the fit when the structure is applied, else the
/// centre of mass.
pub fn fixate(st: &mut TrackerState, fit: Option<&BasisFit>) -> [f64; 2] {
    let gaze = match fit {
        Some(f) if st.mode == Mode::Affine && st.cfg.apply_structure => [f.h[0][3], f.h[1][3]],
        _ => st.com,
    };
    st.gaze = Some(gaze);
    gaze
}
