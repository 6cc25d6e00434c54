//! The parameters the tracker core reads, with their defaults and validation (meanings:
//! `affinetrack.config.TrackerConfig`, docs/algorithm.md).

use crate::error::TrackError;

/// The parameters the core reads (see `affinetrack.config.TrackerConfig` for meanings).
#[derive(Clone, Debug)]
pub struct Config {
    pub patch_size: usize,
    pub min_correlation: f64,
    pub measurement_sigma: f64,
    pub process_noise: f64,
    pub gate_chi2: f64,
    pub init_search_radius: f64,
    pub max_search_radius: f64,
    pub max_missed: u32,
    pub max_missed_structured: u32,
    pub history_frames: usize,
    pub min_affine_corners: usize,
    pub basis_corners: usize,
    pub min_basis_corners: usize,
    pub degenerate_ratio: f64,
    /// A rank-2 model whose basis median normalised residual exceeds this decides its rank
    /// again (`init::recheck_rank`; ≥ 0, 0 = never).
    pub rank_recheck_residual: f64,
    /// Motion coherence of matches without structure (`coherence.rs`; px, ≥ 0, 0 = off;
    /// 3 by default).
    pub coherence_px: f64,
    /// A structure outlier outside the object set keeps its match when its displacement is
    /// within this (px) of the background's over as many frames; 0 = every outlier rejected.
    pub background_keep_px: f64,
    /// The basis set's median normalised residual under the first fit above which the
    /// model has lost consensus and the first fit is replaced by the best local one
    /// (`affine::regain_consensus`; ≥ 0, 0 = never).
    pub robust_fit_residual: f64,
    pub max_affine_residual: f64,
    pub structure_gate_chi2: f64,
    pub max_force_radius: f64,
    pub admit_frames: u32,
    pub admit_chi2: f64,
    pub revoke_chi2: f64,
    pub revoke_after: u32,
    pub background_px: f64,
    pub gaze_sigma: f64,
    pub gaze_hull_px: f64,
    pub search_radius: usize,
    pub search_correlation: f64,
    /// The floor of a track of the object set's threshold while the structure tests its
    /// match (AFFINE mode): its last match's correlation less `CORRELATION_DROP`, within
    /// [this, `search_correlation`] (`search.rs` `least_correlation`; equal = off).
    pub search_correlation_object: f64,
    /// Search for a new track too (born the frame before, no filter yet) that took no
    /// corner, with no gate but the search radius, inside the frame's detection region,
    /// from where its neighbours moved (`search.rs` `new_track_centres`; on by default).
    pub search_new_tracks: bool,
    /// Search with the running mean of the track's aligned windows (the centre of its
    /// refinement template, `refine.rs`) instead of its last detection's patch
    /// (`search.rs`; off by default; needs `refine_window` ≥ `patch_size`).
    pub search_running_mean: bool,
    /// A candidate's score is its correlation minus this times its normalised distance
    /// from the prediction (d²/χ² inside a gate, |d|²/radius² without one; 0..1).
    pub match_distance_weight: f64,
    pub max_tracks: usize,
    pub apply_structure: bool,
    /// Side of the sub-pixel refinement window of the reported positions (odd, px; 0 = no
    /// refinement; `refine.rs`).
    pub refine_window: usize,
    /// Weight of the aligned position against the match's (0..1).
    pub refine_weight: f64,
    /// Weight of the new window in a matched track's refinement template (0..1]; 1 = the
    /// template is the last window alone, the default 0.5 a running mean (`refine.rs`
    /// `capture`).
    pub refine_blend: f64,
    /// A match of a track outside the object set whose alignment to its own refinement
    /// template is refused for its correlation or its distance is not taken: the track is
    /// predicted this frame (`refine.rs`; on by default, needs `refine_window` > 0).
    pub refine_drop: bool,
    /// With `refine_drop`, the side of the refinement window of a track outside the object
    /// set (the tracks whose refused alignment drops the match; odd, px; the larger of this
    /// and `refine_window` is used, so 0 = `refine_window`): a wider window refuses more of
    /// the matches that slid off their corner. The object set keeps `refine_window`
    /// (`refine.rs`).
    pub refine_drop_window: usize,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            patch_size: 9,
            min_correlation: 0.8,
            measurement_sigma: 1.5,
            process_noise: 1.0,
            gate_chi2: 9.21,
            init_search_radius: 10.0,
            max_search_radius: 25.0,
            max_missed: 5,
            max_missed_structured: 25,
            history_frames: 6,
            min_affine_corners: 8,
            basis_corners: 50,
            min_basis_corners: 6,
            degenerate_ratio: 2.0,
            rank_recheck_residual: 0.5,
            coherence_px: 3.0,
            background_keep_px: 1.0,
            robust_fit_residual: 3.0,
            max_affine_residual: 1.5,
            structure_gate_chi2: 9.21,
            max_force_radius: 20.0,
            admit_frames: 3,
            admit_chi2: 1.0,
            revoke_chi2: 4.0,
            revoke_after: 3,
            background_px: 1.0,
            gaze_sigma: 30.0,
            gaze_hull_px: 20.0,
            search_radius: 2,
            search_correlation: 0.95,
            search_correlation_object: 0.95,
            search_new_tracks: true,
            search_running_mean: false,
            match_distance_weight: 0.1,
            max_tracks: 300,
            apply_structure: true,
            refine_window: 11,
            refine_weight: 0.9,
            refine_blend: 0.5,
            refine_drop: true,
            refine_drop_window: 15,
        }
    }
}

impl Config {
    /// The refinement window of a track outside the object set (`refine_drop_window`, with
    /// `refine_drop`) and of one in it (`refine_window`); 0 = no refinement.
    pub fn refine_windows(&self) -> (usize, usize) {
        let w = self.refine_window;
        if w == 0 || !self.refine_drop {
            (w, w)
        } else {
            (w.max(self.refine_drop_window), w)
        }
    }

    /// The side of the stored refinement template (the larger window; 0 = none).
    pub fn template_window(&self) -> usize {
        self.refine_windows().0
    }

    /// Reject values the algorithm cannot run with (the Python front checks ranges too).
    pub fn validate(&self) -> Result<(), TrackError> {
        let bad = |name: &str, why: &str| Err(TrackError::InvalidConfig(format!("{name} {why}")));
        if self.patch_size < 3 || self.patch_size % 2 == 0 || self.patch_size > 31 {
            return bad("patch_size", "must be odd and in [3, 31]");
        }
        let positive = [
            ("min_correlation", self.min_correlation),
            ("measurement_sigma", self.measurement_sigma),
            ("process_noise", self.process_noise),
            ("gate_chi2", self.gate_chi2),
            ("init_search_radius", self.init_search_radius),
            ("max_search_radius", self.max_search_radius),
            ("max_affine_residual", self.max_affine_residual),
            ("structure_gate_chi2", self.structure_gate_chi2),
            ("max_force_radius", self.max_force_radius),
            ("admit_chi2", self.admit_chi2),
            ("revoke_chi2", self.revoke_chi2),
            ("gaze_sigma", self.gaze_sigma),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, "must be a finite number > 0");
            }
        }
        if self.min_correlation >= 1.0 {
            // the NCC of identical patches is 1 only up to rounding: 1 would match at random
            return bad("min_correlation", "must be < 1 (e.g. 0.999)");
        }
        if !(self.degenerate_ratio.is_finite() && self.degenerate_ratio >= 1.0) {
            return bad("degenerate_ratio", "must be a finite number >= 1");
        }
        for (name, v) in [
            ("rank_recheck_residual", self.rank_recheck_residual),
            ("coherence_px", self.coherence_px),
            ("background_keep_px", self.background_keep_px),
            ("robust_fit_residual", self.robust_fit_residual),
            ("background_px", self.background_px),
            ("gaze_hull_px", self.gaze_hull_px),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, "must be a finite number >= 0");
            }
        }
        if self.max_tracks < 1 {
            return bad("max_tracks", "must be >= 1");
        }
        if self.search_radius > 16 {
            return bad("search_radius", "must be in [0, 16] px");
        }
        if !(self.search_correlation > 0.0 && self.search_correlation < 1.0) {
            return bad("search_correlation", "must be in (0, 1)");
        }
        if !(self.search_correlation_object > 0.0 && self.search_correlation_object < 1.0) {
            return bad("search_correlation_object", "must be in (0, 1)");
        }
        if !(self.match_distance_weight >= 0.0 && self.match_distance_weight <= 1.0) {
            return bad("match_distance_weight", "must be in [0, 1]");
        }
        if self.refine_window != 0
            && (self.refine_window < 3 || self.refine_window % 2 == 0 || self.refine_window > 31)
        {
            return bad("refine_window", "must be 0 (off) or odd and in [3, 31]");
        }
        if self.refine_drop_window != 0
            && (self.refine_drop_window % 2 == 0 || self.refine_drop_window > 31)
        {
            return bad(
                "refine_drop_window",
                "must be 0 (= refine_window) or odd and at most 31",
            );
        }
        if !(self.refine_weight >= 0.0 && self.refine_weight <= 1.0) {
            return bad("refine_weight", "must be in [0, 1]");
        }
        if self.search_running_mean && self.refine_window < self.patch_size {
            return bad(
                "search_running_mean",
                "needs refine_window >= patch_size (the refinement template holds the running mean)",
            );
        }
        if !(self.refine_blend > 0.0 && self.refine_blend <= 1.0) {
            return bad("refine_blend", "must be in (0, 1]");
        }
        if self.admit_frames < 2 || self.admit_frames > 100 {
            return bad("admit_frames", "must be in [2, 100]");
        }
        if self.revoke_after < 1 {
            return bad("revoke_after", "must be >= 1");
        }
        if self.history_frames < 2 || self.history_frames > 100 {
            return bad("history_frames", "must be in [2, 100]");
        }
        if self.min_affine_corners < 4 || self.min_basis_corners < 4 {
            return bad("min_affine_corners/min_basis_corners", "must be >= 4");
        }
        if self.basis_corners < self.min_affine_corners {
            return bad("basis_corners", "must be >= min_affine_corners");
        }
        Ok(())
    }
}
