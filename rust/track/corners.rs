//! The frame's corners, prepared once per frame for every stage that correlates:
//! normalised patches (zeros for a patch off the frame, flagged invalid) and a grid.

use crate::config::Config;
use crate::core::patch::{self, GreyView};
use crate::track::scratch::Detections;

/// Patches and grid of `corners` in `img`.
pub fn prepare(det: &mut Detections, img: &GreyView, corners: &[[f64; 2]], cfg: &Config) {
    let half = cfg.patch_size / 2;
    let side2 = cfg.patch_size * cfg.patch_size;
    let m = corners.len();
    // grow only: extract_normalised writes every element (zeros for a flat patch)
    if det.patch.len() < m * side2 {
        det.patch.resize(m * side2, 0.0);
    }
    det.valid.clear();
    det.x.clear();
    det.y.clear();
    for (j, c) in corners.iter().enumerate() {
        let out = &mut det.patch[j * side2..(j + 1) * side2];
        let ok = patch::extract_normalised(img, c[0], c[1], half, out);
        det.valid.push(ok);
        det.x.push(c[0]);
        det.y.push(c[1]);
    }
    det.grid
        .rebuild(&det.x, &det.y, cfg.max_search_radius.max(8.0));
}
