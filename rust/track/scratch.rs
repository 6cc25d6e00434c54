//! Per-frame buffers, each owned by one stage (kept between frames only to avoid
//! allocating; every stage clears what it owns before use, so they carry no state).

use crate::core::assign::{Assignment, Pair};
use crate::core::grid::Grid;
use crate::core::lstsq::BasisSolver;

/// The frame's corners, prepared once (`corners.rs`): normalised patches and a grid.
#[derive(Debug, Default)]
pub struct Detections {
    /// patch_size² normalised patch per corner, contiguous (grown only).
    pub patch: Vec<f64>,
    /// Whether the corner's patch lies inside the frame.
    pub valid: Vec<bool>,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub grid: Grid,
}

/// `affine.rs`: the basis fit and the outlier test.
#[derive(Debug, Default)]
pub struct AffineScratch {
    /// Kalman-matched tracks with known structure, track order.
    pub candidates: Vec<usize>,
    /// The basis set: the candidates with the longest structure history.
    pub basis: Vec<usize>,
    /// Outlier flag per basis-set entry (under the first fit).
    pub basis_outlier: Vec<bool>,
    /// Outlier flag per candidate (under the final fit).
    pub candidate_outlier: Vec<bool>,
    /// Fit inputs: structure and image position per fitted track.
    pub fit_s: Vec<[f64; 3]>,
    pub fit_xy: Vec<[f64; 2]>,
    pub solver: BasisSolver,
    /// One local group of `affine::regain_consensus` (basis-set entries).
    pub local: Vec<usize>,
    /// The basis set's normalised residuals under the first fit, sorted in place for the
    /// median.
    pub q: Vec<f64>,
    /// Corner each rejected track was Kalman-matched to, or −1.
    pub rejected: Vec<i64>,
    /// The surround's searched matches kept only if the corner budget has room after the
    /// births (`affine::keep_background`): (track, corner, its hits before this frame).
    pub deferred: Vec<(usize, usize, u32)>,
}

/// `forced.rs`: forced-match candidates and the result.
#[derive(Debug, Default)]
pub struct ForcedScratch {
    pub pairs: Vec<Pair>,
    /// Corner forced onto each track, or −1.
    pub to: Vec<i64>,
}

/// `init.rs`: the Tomasi–Kanade initialisation.
#[derive(Debug, Default)]
pub struct InitScratch {
    /// Tracks eligible for the initialisation, then the ones used.
    pub eligible: Vec<usize>,
    /// Measurement matrix (2F × P, row-major), and its inlier columns.
    pub w: Vec<f64>,
    pub w_in: Vec<f64>,
    pub inlier: Vec<bool>,
    /// The used tracks' last-frame positions.
    pub pos: Vec<[f64; 2]>,
    /// The eligible tracks that did not move with the background.
    pub moving: Vec<usize>,
    /// The consensus search (`init::consensus`): a seed's neighbours (then a re-fit's
    /// columns) and the re-fit's measurement matrix, one column's residual, a minimal
    /// hypothesis' orthonormal motion (rows of 2F) and a hypothesis' inlier columns.
    pub subset: Vec<usize>,
    pub w_sub: Vec<f64>,
    pub d: Vec<f64>,
    pub q: Vec<f64>,
    pub cand: Vec<bool>,
    /// W transposed: the P trajectories of 2F, each contiguous.
    pub wt: Vec<f64>,
}

/// `coherence.rs`: the matched tracks (track index, last position, frames since, velocity),
/// a grid over their positions, one track's neighbours (d², entry) and the dropped tracks.
#[derive(Debug, Default)]
pub struct CoherenceScratch {
    pub idx: Vec<usize>,
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    pub gap: Vec<f64>,
    pub vel: Vec<[f64; 2]>,
    pub grid: Grid,
    pub near: Vec<(f64, usize)>,
    pub drop: Vec<usize>,
}

/// `search.rs` (`search_new_tracks`): the tracks matched this frame that were seen in the
/// previous one (last position, displacement), a grid over those positions, one new
/// track's neighbours (d², entry) and their displacements, and each track's search centre.
#[derive(Debug, Default)]
pub struct NeighbourScratch {
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    pub d: Vec<[f64; 2]>,
    pub grid: Grid,
    pub near: Vec<(f64, usize)>,
    pub disp: Vec<[f64; 2]>,
    pub centre: Vec<[f64; 2]>,
}

/// Every stage's buffers.
#[derive(Debug, Default)]
pub struct Scratch {
    pub det: Detections,
    /// `predict.rs`: each track's predicted position.
    pub pred: Vec<[f64; 2]>,
    /// `match_.rs`: Kalman-matching candidate pairs.
    pub match_pairs: Vec<Pair>,
    /// `match_.rs` assigns; `affine.rs` unassigns rejected matches; `forced.rs` adds owners.
    pub assign: Assignment,
    pub affine: AffineScratch,
    pub forced: ForcedScratch,
    pub init: InitScratch,
    /// `update.rs`: which tracks survive `drop_stale`.
    pub keep: Vec<bool>,
    /// `update.rs` `evict`: the tracks the corner budget ended this frame.
    pub evicted: Vec<bool>,
    /// `background.rs`: this frame's background displacement (read by `update.rs`), and
    /// the surround's displacements it is the median of.
    pub background: [f64; 2],
    pub surround: Vec<[f64; 2]>,
    /// `mod.rs`: the background's motion field this frame (`MotionField`), as each track's
    /// offset from `background` at its last position; used for the background
    /// (`field_background`) and for the prediction (`field_ego`).
    pub delta: Vec<[f64; 2]>,
    pub field_background: bool,
    pub field_ego: bool,
    /// `search.rs`: the frame's corner count (searched corners are appended after it),
    /// the tracks to search and their climbs (each thread has its own NCC window and patch
    /// buffers); `ext` the corners and the searched ones (moved out for the step, so
    /// stages can borrow it beside `self`).
    pub n_real: usize,
    pub search_todo: Vec<usize>,
    pub search_near: NeighbourScratch,
    /// `mod.rs`: where the detector looked this frame (x0, y0, x1, y1; None: everywhere).
    pub region: Option<[f64; 4]>,
    pub search_climbs: Vec<Option<crate::track::search::Climb>>,
    /// `search.rs`: each searched track's peak correlation (`update.rs` keeps it as the
    /// track's `ncc` when the searched corner is observed).
    pub search_best: Vec<f64>,
    /// `search.rs`: tracks matched to a searched corner below `search_correlation` (the
    /// object set's lower threshold): tested by the structure, but they fit no basis
    /// (`affine.rs` `select`) and add nothing to their structure (`structure.rs`).
    pub weak: Vec<bool>,
    /// `search.rs`: per searched corner (k = corner − `n_real`), whether its track's
    /// template is refreshed from the frame (`REFRESH_MARGIN`, `REFRESH_BIRTH`), and that
    /// patch in `search_tmpl[k · side² ..]` (unused rows zero).
    pub search_refresh: Vec<bool>,
    pub search_tmpl: Vec<f64>,
    pub ext: Vec<[f64; 2]>,
    /// `refine.rs`: `capture`'s window (each alignment has its thread's own work arrays);
    /// `refined` each corner's refined position (NaN = none; empty without refinement),
    /// reported at the end of the frame.
    pub refine_buf: Vec<f64>,
    /// `refine.rs`: each matched track's alignment (track, result), track order.
    pub refine_out: Vec<(usize, Result<[f64; 2], crate::track::refine::Refusal>)>,
    pub refined: Vec<[f64; 2]>,
    pub coherence: CoherenceScratch,
}

impl Scratch {
    /// Track i's background displacement this frame: `background`, plus the motion
    /// field's offset at the track when there is one.
    pub fn background_of(&self, i: usize) -> [f64; 2] {
        let b = self.background;
        if self.field_background {
            [b[0] + self.delta[i][0], b[1] + self.delta[i][1]]
        } else {
            b
        }
    }

    /// Track i's camera displacement this frame: `u`, minus the motion field's offset at
    /// the track when the ego-motion is the field's.
    pub fn ego_of(&self, i: usize, u: [f64; 2]) -> [f64; 2] {
        if self.field_ego {
            [u[0] - self.delta[i][0], u[1] - self.delta[i][1]]
        } else {
            u
        }
    }
}
